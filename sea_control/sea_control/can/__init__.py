"""CAN bus access to real SEA modules: DBC codec, driver core, bus helpers (no rclpy).

``codec``   frames of config/sea_module.dbc as typed records (cantools)
``config``  the ``can`` parameters (config/can.yaml)
``bus``     opening a python-can bus from those parameters
``driver``  the driver core: watchdog, alive counters, limits, bus-fault recovery

The ROS adapter is ``sea_control.nodes.can_driver_node``; the simulated module
on the bus is ``sea_sim.can_module``; the benchmark (results/bench_can.json) is
``sea_sim.bench_can``.
"""
