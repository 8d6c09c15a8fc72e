"""Offline closed-loop runs at batch speed: many lanes (plants, modes, scenarios) in
numpy at once, equal to the scalar loop (``sea_sim.sim.inprocess``) run by run.

    from sea_sim.batch import Lane, run_lanes
    res = run_lanes([Lane(cfg, scenario, mode) for mode in MODES])

Modules: ``lanes`` (what a lane is, the objects lanes share), ``plant`` (the
SeaPlant and its port), ``filters`` (DiscreteFilter over lanes), ``dob``,
``pid`` (FF+PID and PID), ``mpc`` and ``qp`` (the MPC, its exact box QP),
``engine`` (the loop), ``runs`` (results as the scalar loop's objects).
"""
from sea_sim.batch.engine import LaneResults, run_lanes
from sea_sim.batch.lanes import Lane

__all__ = ["Lane", "LaneResults", "run_lanes"]
