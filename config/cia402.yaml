# CANopen CiA 402 drive behind the CAN driver (sea_control can_driver with can.protocol: cia402),
# a ROS 2 parameters file layered on sea.yaml and can.yaml:
#   can_driver --ros-args --params-file config/sea.yaml --params-file config/can.yaml \
#       --params-file config/cia402.yaml -p can.protocol:=cia402
# The bus, node id, timeouts and limits are the can section's; the safety values sea.yaml's.
# Loaded and validated by sea_control.can.cia402_config.load_cia402_config; ranges there.
# Bringing up a real drive step by step: docs/can.md, "CANopen CiA 402 drives".
/**:
  ros__parameters:
    cia402:
      eds_file: ""                  # "" = config/sea_cia402.eds (the simulated drive's)
      reset_communication: true     # NMT reset communication, then wait for the boot-up
      boot_timeout_s: 2.0           # ...this long
      sdo_timeout_s: 0.5            # one SDO answer during bring-up
      heartbeat_period_ms: 20       # written to the drive's 0x1017
      heartbeat_timeout_s: 0.1      # consumer: no heartbeat for 100 ms (5 periods): latched fault
      host_node_id: 127             # the host's heartbeat: 0x700 + 127, every...
      host_heartbeat_period_ms: 20  # ...20 ms while the bus is open
      sync_cob_id: 128              # 0x080, CANopen's SYNC; a second drive on the bus: its
                                    # own, e.g. 0x500 + its node id (docs/can.md)
      drive_consumer_time_ms: 100   # written to the drive's 0x1016:01: no host heartbeat for
                                    # 100 ms -> the drive's reaction (0x6007); 0: leave the drive's
      disable_timeout_s: 0.1        # a stop: quick stop until disabled (at most 100 ms), NMT pre-op
      enable_timeout_s: 0.05        # OPERATION ENABLED within 50 ms of asking, else latched fault
      # PDO mappings, objects in order (sizes from the EDS); transmission type 1 (every SYNC)
      rpdo1_mapping: "0x6040 0x6071"          # controlword, target torque [per mille of 0x6076]
      tpdo1_mapping: "0x6041 0x6077 0x6064"   # statusword, torque actual, position [increments]
      tpdo2_mapping: "0x606C 0x2001"          # velocity [units], second encoder
      tpdo3_mapping: ""                       # unused
      second_encoder_object: "0x2001"         # the simulated drive: 0x2001 deflection, 0x2002 link
      second_encoder: deflection              # deflection | link
      second_encoder_increments_per_rad: 1.0e8  # 1e-8 rad: 5e-5 N m of spring torque at K = 5000
      motor_increments_per_rev: 0             # 0: read 0x608F from the drive
      velocity_rad_s_per_unit: 0.0            # 0: 0x606C in increments/s of the motor encoder
