"""CAN bus access to real SEA modules: DBC codec, driver core, bus helpers (no rclpy).

``codec``   frames of config/sea_module.dbc as typed records (cantools)
``config``  the ``can`` parameters (config/can.yaml)
``bus``     opening a python-can bus from those parameters
``driver``  the driver core: watchdog, alive counters, limits, bus-fault recovery
``cia402``  the same core for a CANopen CiA 402 drive (``can.protocol: cia402``), with
            ``cia402_config`` (config/cia402.yaml, the PDO layout) and ``cia402_state``
            (the power state machine)

The ROS adapter is ``sea_control.nodes.can_driver_node``; the simulated module
on the bus is ``sea_sim.sim.can_module`` (a CiA 402 drive: ``sea_sim.sim.cia402_drive``);
the benchmark (results/bench_can.json) is ``sea_sim.bench.can_bus``.
"""
