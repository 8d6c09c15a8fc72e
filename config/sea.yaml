# SEA force-control stack: the one source of every plant and controller parameter.
# Written as a ROS 2 parameters file, so the same file feeds `--params-file` of
# every node and the in-process core (sea_control.params.load_stack_config).
# SI units throughout; the paper's symbols are given beside each key.
# Ranges and the rules across keys (cut-offs below Nyquist, M <= P, timeouts of
# at least one period): sea_control/sea_control/params.py, the only place they live.
# A file of your own is complete, or layered on this one explicitly:
#   load_layered([config/sea.yaml, mine.yaml]) in Python,
#   --params-file config/sea.yaml --params-file mine.yaml for a node.
/**:
  ros__parameters:
    sample_time_s: 0.001          # control period T_s [s] (1 kHz)

    plant:                        # the nominal model, Table I (controllers, DOB, CAN driver)
      motor_inertia: 1.2927e-04   # J_m [kg m^2]
      motor_damping: 6.233e-05    # B_m [N m s/rad]
      spring_stiffness: 5000.0    # K [N m/rad]
      gear_ratio: 100.0           # N [-]
      link_inertia: 0.03          # J_l [kg m^2]
      link_damping: 5.0           # B_l [N m s/rad]
      motor_torque_limit: 10.0    # u_L = -u_H [N m], Table II input saturation

    dob:                          # disturbance observer, eq. (12)
      q1_cutoff_hz: 150.0         # omega_c of the Butterworth Q1 [Hz] (paper: 150 Hz)
      form: previous_torque       # discretisation (docs/robust-loops.md): previous_torque | current_torque | zoh_previous_torque

    ff_pid:                       # FF+PID of Oh & Kong, Table II
      kp: 3.0                     # K_p [N m/rad] on deflection error
      ki: 0.1                     # K_i [N m/(rad s)]
      kd: 0.5                     # K_d [N m s/rad]
      derivative_filter_hz: 200.0 # first-order roll-off of the D term [Hz] (our choice)
      q2_cutoff_hz: 30.0          # Q2 low-pass, Table II: 60*pi rad/s = 30 Hz
      q2_form: critically_damped  # critically_damped (double real pole) | butterworth

    mpc:                          # eq. (6)-(11), Table II
      sample_time_s: 0.003        # the MPC's own sample time [s], a whole number of control periods (docs/reproduction.md: reading #10)
      prediction_horizon: 30      # P [MPC samples]
      control_horizon: 10         # M [samples]
      output_weight: 225.0        # W_e
      input_weight: 0.03          # W_u
      # The paper leaves the next five open; docs/reproduction.md, "Choices the paper leaves open", gives each one's effect.
      input_weight_on: delta_u    # delta_u (MATLAB MPC Toolbox rate weight) | u (eq. 6 literally)
      output_unit: rad            # rad: error weighed as deflection (the paper's theta_d_ref) | nm
      squared_weights: true       # true: MATLAB convention, cost (w*e)^2
      reference_preview: false    # true: the future reference is known over the horizon
      estimator_disturbance_variance: 1.0e-04  # output-disturbance noise (MATLAB default 1):
                                               # 1e-4 reproduces the paper's MPC vs MPC+DOB gap
      estimator_measurement_variance: 1.0   # measurement noise (MATLAB default 1)
      estimator_state_variance: 0.0         # process noise on the model states, entering at its input (Q = this B B^T)
      osqp_eps_abs: 1.0e-07
      osqp_eps_rel: 1.0e-07
      osqp_max_iter: 200

    safety:                       # fault detection and reaction (docs/safety.md)
      command_timeout_s: 0.005    # plant / driver: zero torque this long after the last valid command
      state_timeout_s: 0.005      # controller: zero torque this long after the last state
      run_takeover_s: 0.2         # controller, DOB, reference: another run (a restarted plant) followed once the followed one is this long silent (docs/safety.md)
      reference_max_age_s: 0.005  # controller: an older reference gives zero torque (its source is gone)
      estimate_max_age_s: 0.003   # controller: older DOB estimates unused (DOB modes continue without)
      dob_restart_gap_s: 0.01     # DOB: shorter gaps are interpolated, longer ones restart the observer
      dob_warmup_s: 0.02          # DOB: estimate invalid this long after a (re)start (~3 Q1 time constants)
      dob_standby: true           # controller, real time: a stale DOB estimate is replaced by the controller's own
      dob_ramp_in_s: 0.02         # controller: the DOB's compensation enters and leaves the loop over this long (docs/safety.md)
      timing_window_s: 0.05       # window of the on-time share (short: a starved MPC leaves the envelope within ~60 ms)
      timing_recover_s: 0.25      # timing lost cleared after this long on time in a row (docs/safety.md: with the plan, 0.25 s is safe)
      min_fresh_share: 0.65       # on-time share below this: timing lost -> fallback mode, ERROR
      late_command: plan          # plant / driver, a late command: its MPC's move for the period (plan), or its torque again (hold)
      stop_watchdog_trips: 10     # plant / driver: this many watchdog trips in stop_window_s (torque pulsing): latched zero torque
      stop_window_s: 1.0          # window of stop_watchdog_trips
      timing_fallback_mode: ff_pid  # the law that stays inside the envelope when starved (docs/safety.md)
      degraded_late_share: 0.05   # late share in the 1 s diagnostics window above this: WARN
      spring_torque_limit_nm: 30.0  # |K theta_d| above: latched zero torque (3x the references' 10 N m)
      deflection_check_window_s: 0.02          # plant / driver: the deflection's residuals are averaged over this long (docs/safety.md)
      deflection_kinematic_tolerance_nm: 0.5   # |K (theta_d - theta_m/N + theta_l)| above: deflection sensor fault; 0: off (no independent third angle)
      deflection_motor_side_tolerance_nm: 2.0  # |K theta_d - what the motor side transmits| above: fault; above D_s (the scenarios' 1 N m); 0: off
      deflection_check_reaction: latch         # latch (zero torque until reset, ERROR) | warn
      stability_min_gain_margin_db: 3.0    # controller: a run-time change or mode switch leaving less is refused (docs/safety.md)
      stability_min_phase_margin_deg: 30.0  # ... and for the phase margin
      setpoint_timeout_s: 0.25    # controller, setpoints: none this long -> the reference ramps to zero (WARN)
      setpoint_stale_ramp_s: 0.2  # ... over this long
      setpoint_start_ramp_s: 0.2  # at arming (and after a stale episode) the reference reaches the first setpoint over this long
      setpoint_torque_share: 0.8  # |setpoint| limited to this share of spring_torque_limit_nm (24 N m)
      setpoint_max_slew_nm_per_s: 2000.0  # the reference follows a setpoint at most this fast (10 N m in 5 ms)
      setpoint_between: hold      # between force setpoints: the newest (linear: on along the last two; smooth streams only)
      setpoint_max_stiffness_share: 0.05  # impedance: virtual stiffness <= this x K (inside the linear limits on the nominal and the sweep's plants: docs/ros-host.md, section 5)
      setpoint_max_damping_nm_s_per_rad: 1.0   # impedance: virtual damping <= this (the same)

    simulator:                    # only the simulated plant reads these (a robot needs none)
      link_length: 0.3            # l_l [m], eq. (13); not given in the paper (our choice)
      link_mass: 1.0              # m_l [kg], eq. (13); not given in the paper (our choice)
      gravity: 9.81               # g [m/s^2]
      integration_substeps: 10    # plant integration steps per control period
