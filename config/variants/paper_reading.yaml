# The reading of the paper closest to its Table III that keeps its conclusions,
# found by python -m sea_sim.paper.readings (docs/reproduction.md, "The search over the
# readings"): the MPC at 3 ms (P = 30 samples = 90 ms, M = 10), the tracking error
# weighed in N m with MATLAB's squared weights; everything else as config/sea.yaml.
# For reproducing the paper, not for a robot: with the error in N m the MPC does
# not survive missed states (docs/reproduction.md, "Why the default is reading #10").
# Layered on sea.yaml, never complete by itself:
#   load_layered([config/sea.yaml, config/variants/paper_reading.yaml])
#   python -m sea_sim.paper.readings_figures --config config/variants/paper_reading.yaml
#   python -m sea_sim.paper.table3 --set mpc.sample_time_s=0.003 --set mpc.output_unit=nm
/**:
  ros__parameters:
    mpc:
      sample_time_s: 0.003
      output_unit: nm
