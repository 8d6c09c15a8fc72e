"""Beyond the paper: robustness sweeps, frequency analysis, automatic tuning.

Everything here is built on the in-process core (``sea_control`` controllers and
``sea_sim.sim.plant.SeaPlant``); nothing re-implements a control law or the plant.
The linear loops and their margins are the controller's own
(``sea_control.analysis``: lti, linearize, margins), shared with its stability gate.

Modules
-------
perturbed    one closed-loop run with plant variation, sensor noise, extra delay
parallel     local / Ray / Dask map with a progress bar
sweep        ``python -m sea_sim.analysis.sweep``: Monte-Carlo or grid robustness sweep
frequency    ``python -m sea_sim.analysis.frequency``: bandwidth, |S|, margins, Bode
tuning       ``python -m sea_sim.analysis.tuning``: scipy.optimize tuning to a params YAML
impedance_limits  the impedance mode's limits over the sweep's plants, the shipped ones
"""
