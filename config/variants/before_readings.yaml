# The defaults of config/sea.yaml before the search over the paper's readings moved
# them (2026-12-22; python -m sea_sim.paper.readings, docs/reproduction.md): the MPC at the control period
# (it tracks 20-25 % closer on squares, twice as close on sines; 13 of Table III's cells),
# no preview, MATLAB's squared weights, the error in rad, W_u on du, a slow
# output-disturbance estimator. Layered on sea.yaml, never complete by itself:
#   load_layered([config/sea.yaml, config/variants/before_readings.yaml])
#   python -m sea_sim.paper.readings_figures --config config/variants/before_readings.yaml
/**:
  ros__parameters:
    mpc:
      sample_time_s: 0.001
      reference_preview: false
      squared_weights: true
      output_unit: rad
      input_weight_on: delta_u
      estimator_disturbance_variance: 1.0e-04
    ff_pid:
      q2_form: critically_damped
    dob:
      form: previous_torque
