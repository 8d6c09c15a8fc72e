"""The batched engine's lanes as the scalar loop's results: ``RunResult`` (what
``simulate`` returns, for Table III and its plots) and ``LoopResult`` (what
``perturbed.run`` returns, for the sweep), so callers keep one code path."""
from __future__ import annotations

import math

import numpy as np

from sea_control.scoring import RunResult
from sea_sim.analysis.perturbed import LoopResult
from sea_sim.batch.engine import LaneResults, run_lanes
from sea_sim.batch.lanes import Lane

__all__ = ["run_results", "loop_results", "simulate_lanes", "perturbed_runs", "by_length"]

MAX_LANES = 400  # lanes of one batch: memory (a lane's noise, signals and state)
_SERIES = ("time_s", "reference_torque", "spring_torque", "motor_torque", "controller_output",
           "disturbance_estimate")


def run_results(lanes: list[Lane], res: LaneResults) -> list[RunResult]:
    """One ``RunResult`` per lane from a ``record`` run, its series cut where it stopped."""
    out = []
    for i, lane in enumerate(lanes):
        n = int(res.steps[i])
        out.append(RunResult(lane.scenario.name, lane.mode,
                             *(np.array(res.series[s][i, :n]) for s in _SERIES),
                             fallbacks=0, saturated_steps=int(res.saturated_steps[i]),
                             diverged=bool(res.diverged[i])))
    return out


def by_length(lanes: list[Lane], max_lanes: int = MAX_LANES) -> list[list[int]]:
    """The lanes' indices in batches the engine can run together: one run length
    (control period and samples) each, at most ``max_lanes`` (memory), in order."""
    groups: dict = {}
    for i, lane in enumerate(lanes):
        groups.setdefault((lane.cfg.sample_time_s,
                           lane.scenario.steps(lane.cfg.sample_time_s)), []).append(i)
    return [idx[a:a + max_lanes] for idx in groups.values()
            for a in range(0, len(idx), max_lanes)]


def simulate_lanes(lanes: list[Lane]) -> list[RunResult]:
    """``simulate`` of every lane (one batch per run length), in the lanes' order."""
    out: list = [None] * len(lanes)
    for idx in by_length(lanes):
        batch = [lanes[i] for i in idx]
        for i, r in zip(idx, run_results(batch, run_lanes(batch, record=True))):
            out[i] = r
    return out


def perturbed_runs(lanes: list[Lane], force_bound_nm: float = math.inf,
                   record: bool = False) -> list[LoopResult]:
    """``perturbed.run`` of every lane (one batch per run length), in the lanes' order;
    ``record``: with its series, cut where the lane stopped."""
    out: list = [None] * len(lanes)
    for idx in by_length(lanes):
        res = run_lanes([lanes[i] for i in idx], force_bound_nm=force_bound_nm,
                        record=record)
        for i, r in zip(idx, loop_results(res)):
            out[i] = r
    return out


def loop_results(res: LaneResults) -> list[LoopResult]:
    """One ``LoopResult`` per lane, as ``perturbed.run`` scores it (a diverged lane:
    RMS and peak inf); from a ``record`` run with its series, cut where it stopped."""
    out = []
    for i in range(len(res.rms_nm)):
        diverged = bool(res.diverged[i])
        rms = math.inf if diverged else float(res.rms_nm[i])
        peak = math.inf if diverged else float(res.max_abs_force_nm[i])
        n = int(res.steps[i])
        series = () if res.series is None else tuple(
            np.array(res.series[s][i, :n])
            for s in ("reference_torque", "spring_torque", "motor_torque"))
        out.append(LoopResult(rms, peak, diverged, n, 0, *series))
    return out
