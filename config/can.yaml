# CAN driver of one SEA module (sea_control can_driver), a ROS 2 parameters file:
#   can_driver --ros-args --params-file config/sea.yaml --params-file config/can.yaml
# (sea.yaml gives sample_time_s, plant.spring_stiffness / plant.gear_ratio, and the
# safety rules' values: safety.command_timeout_s, safety.spring_torque_limit_nm,
# safety.degraded_late_share; they are not repeated here.)
# Loaded and validated by sea_control.can.config.load_can_config; ranges there.
# Frames, IDs and scaling: config/sea_module.dbc. A second module on the same bus:
# another node_id (and e.g. --ros-args -r __ns:=/knee for its topics).
/**:
  ros__parameters:
    can:
      protocol: sea_dbc           # sea_dbc | cia402 (a CANopen drive: config/cia402.yaml)
      interface: socketcan        # socketcan | virtual | udp_multicast (tests, simulation)
      channel: can0               # SocketCAN device; virtual: any name; udp_multicast: group
      udp_port: 43113             # udp_multicast only
      bitrate: 1000000            # [bit/s]; SocketCAN takes it from `ip link` (README)
      node_id: 1                  # 1..127; frame ID = DBC base ID + node_id
      dbc_file: ""                # "" = config/sea_module.dbc
      response_timeout_s: 0.0008  # wait per 1 ms period for the module's answer [s]
      status_timeout_s: 0.02      # no status frame for 20 ms: module lost (diagnostics)
      deflection_limit_rad: 0.01  # the module's limit: envelope = min(K * this = 50 N m at
                                  # K = 5000, safety.spring_torque_limit_nm = 30 N m): latched
      torque_limit_nm: 10.0       # commands clipped here; |applied| above: latched fault
      max_counter_jump: 3         # alive-counter step 2..3: lost frames; more: out of order
      backoff_initial_s: 0.01     # bus error: pause transmission, doubling per error...
      backoff_max_s: 0.5          # ...up to this
      reopen_after_errors: 20     # consecutive bus errors before the bus is reopened (0: never)
      max_delay_s: 0.005          # answer delay p99 in the diagnostics window above: WARN
      max_loss_share: 0.01        # lost samples above 1 % of the window: WARN
