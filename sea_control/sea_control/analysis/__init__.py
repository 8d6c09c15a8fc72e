"""Linear analysis of the controller's loops on the nominal plant (numpy/scipy only).

Modules
-------
lti          discrete state-space blocks and their interconnection
linearize    LTI models of the core's plant, DOB, feedforward, PID and MPC law
margins      gain and phase margins of a loop broken at the plant input
stability    the stability gate on run-time parameter changes and mode switches
impedance    the impedance mode's loop: its stability, its port's passivity, gain limits

The simulator's analysis (``sea_sim.analysis``: frequency responses, sweeps,
tuning) builds on these; nothing here imports the simulator.
"""
