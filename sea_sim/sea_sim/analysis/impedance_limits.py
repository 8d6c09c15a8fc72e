"""The impedance mode's gain limits on the nominal plant and the sweep's plants,
and whether the shipped setpoint limits lie inside them.

The limits are the controller's linear analysis
(``sea_control.analysis.impedance``: ``stiffness_limit``, ``damping_limit``):
on the nominal plant with the command in its own period and one period late
(the stability gate's ``GATE_DELAYS``), and on the first ``samples`` plants of
the robustness sweep (``sweep.draw_samples`` of config/sweep.yaml: J_l, B_l, K,
J_m, B_m and each one's own extra delay; its deflection noise has no place in a
linear loop). A sweep plant on which the inner force loop itself is unstable
(K_v = D_v = 0: the sweep's ``linear_stable`` false) bounds no impedance and is
left out (``inner_unstable_plants`` counts them).

A requested mode runs, by the supervisor's rules, also without its DOB and as
the timing fallback (``sea_control.safety.modes_run_for``): the shipped limits
are safe for a mode when the box 0 <= K_v <= ``setpoint_max_stiffness_share`` K,
0 <= D_v <= ``setpoint_max_damping_nm_s_per_rad`` is stable for every mode it
may run, on every plant, at every delay. Checked on a grid: the largest stable
D_v at K_v = 0 and at the shipped K_v is at least the shipped D_v, and at each
D_v of the grid up to the shipped one the largest stable K_v is at least the
shipped K_v.
"""
from __future__ import annotations

from sea_control.analysis.impedance import damping_limit, judge, stiffness_limit
from sea_control.analysis.linearize import law_blocks
from sea_control.analysis.stability import GATE_DELAYS
from sea_control.params import StackConfig
from sea_sim.analysis.perturbed import Perturbation
from sea_sim.analysis.sweep import draw_samples, load_sweep_config

__all__ = ["DAMPINGS", "sweep_plants", "mode_limits", "shipped_inside"]

DAMPINGS = (0.0, 1.0, 2.0, 5.0, 10.0)   # D_v [N m s/rad] of the table (and the shipped one)


def sweep_plants(samples: int) -> list[Perturbation]:
    """The first ``samples`` plants of the robustness sweep (config/sweep.yaml)."""
    return draw_samples(load_sweep_config())[:samples]


def _round(x):
    return None if x is None else round(float(x), 3)


def _min(values):
    """The smallest, None (no stable gain at all) winning."""
    values = list(values)
    return None if any(v is None for v in values) else min(values)


def _stiffness_grid(cfg: StackConfig) -> tuple[float, ...]:
    """K_v of the damping limits: 0 and the shipped maximum [N m/rad]."""
    return (0.0, cfg.safety.setpoint_max_stiffness_share * cfg.plant.spring_stiffness)


def _plant_limits(cfg, mode, law, dampings, plant, delays) -> dict:
    out = {"damping_max": {f"{k:g}": _min(damping_limit(cfg, mode, k, plant, d, law)
                                          for d in delays) for k in _stiffness_grid(cfg)}}
    for dv in dampings:
        out[f"{dv:g}"] = {
            "stable_max_nm_per_rad": _min(stiffness_limit(cfg, mode, dv, plant, d, law,
                                                          passive=False) for d in delays),
            "passive_max_nm_per_rad": _min(stiffness_limit(cfg, mode, dv, plant, d, law,
                                                           passive=True) for d in delays)}
    return out


def _format(table: dict, dampings, k_nom: float) -> dict:
    out = {"stable_max_damping_nm_s_per_rad": {k: _round(v)
                                               for k, v in table["damping_max"].items()},
           "damping": {}}
    for dv in dampings:
        row = table[f"{dv:g}"]
        k = row["stable_max_nm_per_rad"]
        out["damping"][f"{dv:g}"] = {
            "stable_max_nm_per_rad": _round(k),
            "stable_max_share": None if k is None else round(k / k_nom, 4),
            "passive_max_nm_per_rad": _round(row["passive_max_nm_per_rad"])}
    return out


def mode_limits(cfg: StackConfig, mode: str, dampings, plants: list[Perturbation]) -> dict:
    """``mode``'s limits (module docstring) on the nominal plant and, the smallest
    over it and them, on ``plants``: per D_v of ``dampings`` the largest stable K_v
    [N m/rad] (and as a share of the nominal K) and the largest stable and passive
    one; the largest stable D_v [N m s/rad] at K_v = 0 and at the shipped maximum
    K_v. None where not even zero gain passes."""
    law = law_blocks(cfg, mode)
    nominal = _plant_limits(cfg, mode, law, dampings, cfg.plant, GATE_DELAYS)
    tables, inner_unstable = [nominal], 0
    for p in plants:
        plant, delay = p.plant_params(cfg.plant), p.extra_delay_samples
        if not judge(cfg, mode, 0.0, 0.0, plant, delay, law, check_port=False).stable:
            inner_unstable += 1
            continue
        tables.append(_plant_limits(cfg, mode, law, dampings, plant, (delay,)))
    swept = {"damping_max": {k: _min(t["damping_max"][k] for t in tables)
                             for k in nominal["damping_max"]}}
    for dv in dampings:
        key = f"{dv:g}"
        swept[key] = {k: _min(t[key][k] for t in tables)
                      for k in ("stable_max_nm_per_rad", "passive_max_nm_per_rad")}
    k_nom = cfg.plant.spring_stiffness
    return {"nominal": _format(nominal, dampings, k_nom),
            "sweep": _format(swept, dampings, k_nom) | {
                "plants": len(plants), "inner_unstable_plants": inner_unstable}}


def shipped_inside(cfg: StackConfig, limits: dict, modes_run, where: str = "sweep") -> dict:
    """Whether the shipped box (module docstring) lies inside the stability limits
    ``limits[mode][where]`` of every mode in ``modes_run``; ``why``: the first
    shortfall found, in words ("" when inside)."""
    s = cfg.safety
    k_max = s.setpoint_max_stiffness_share * cfg.plant.spring_stiffness
    d_max = s.setpoint_max_damping_nm_s_per_rad
    why = ""
    for mode in modes_run:
        table = limits[mode][where]
        for k, d_lim in table["stable_max_damping_nm_s_per_rad"].items():
            if d_lim is None or d_lim < d_max:
                why = (f"{mode}: the largest stable D_v at K_v = {k} N m/rad is "
                       f"{_text(d_lim)} N m s/rad, below the shipped {d_max:g}")
                break
        if why:
            break
        short = [(float(dv), row["stable_max_nm_per_rad"])
                 for dv, row in table["damping"].items() if float(dv) <= d_max
                 and (row["stable_max_nm_per_rad"] is None
                      or row["stable_max_nm_per_rad"] < k_max)]
        if short:
            dv, k = short[0]
            why = (f"{mode}: at D_v = {dv:g} N m s/rad the largest stable K_v is "
                   f"{_text(k)} N m/rad, below the shipped {k_max:g}")
            break
    return {"max_stiffness_nm_per_rad": k_max, "max_damping_nm_s_per_rad": d_max,
            "inside": not why, "why": why}


def _text(x) -> str:
    return "none" if x is None else f"{x:.4g}"
