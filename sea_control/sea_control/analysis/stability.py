"""The stability gate: may the controller run these parameters in these modes?

Every loop the controller may run for a requested mode
(``sea_control.safety.modes_run_for``: the mode, it without its DOB, the timing
fallback) is closed around the nominal plant (``cfg.plant``) by
``linearize.build_loop``, once with the command in its own period and once one
period late (``GATE_DELAYS``: what real time on a busy host adds). The gate
passes when every such loop

* is stable: every eigenvalue of the discrete closed loop (every characteristic
  multiplier of an MPC solving every n periods) strictly inside the unit circle;
* leaves at the plant input (``margins``) a gain margin, up and down (a
  gain-reduction margin, where the loop has one), of at least
  ``safety.stability_min_gain_margin_db`` and a phase margin of at least
  ``safety.stability_min_phase_margin_deg``. A margin that does not exist (no
  phase crossover, no gain crossover) is not a shortfall.

The loops are linear: gravity off, the torque limit inactive, and the MPC's
unconstrained law (its QP's limits inactive). The gate guards against
parameters that destabilise the loop on the model; it says nothing of a plant
far from the nominal one.

``check`` returns the verdict; ``require`` raises ``UnstableChange`` (a
ValueError) with one line naming the change and the margin it would leave.
``ControlLoop.reconfigure`` and ``ControlLoop.request_mode`` call it before
anything changes, and the DOB node on its own ``dob.*``, ``plant.*`` and
``sample_time_s`` (``observer_modes``); the nodes turn the error into a refused
SetParameters. Verdicts are cached per mode on what that mode's loop is built
from (``loop_inputs``): switching back and forth, re-checking what was checked,
or changing one law's gains while another law's loops stand, costs nothing for
the loops that did not change.

Where it runs: a node judges a run-time change ahead on its parameter services'
thread (``sea_control.nodes.parameter_service``; ``ControlLoop.prepare``), so its
executor thread, which steps the 1 kHz loop, finds the verdicts cached when it
applies the change; the cache is shared by the threads (a lock guards its order).
The gate itself is kept short: the loop gain's margins are searched on its Schur
form (``margins.margins``, ``lti.Transfer``) rather than one solve per frequency,
and what does not depend on a changed gain (the plant, the DOB, each filter, the
wiring, the MPC's design) is reused (docs/safety.md, "The stability gate").
"""
from __future__ import annotations

import collections
import dataclasses
import math
import threading
from dataclasses import dataclass

from sea_control.analysis.linearize import ClosedLoop, build_loop, law_blocks
from sea_control.analysis.lti import STABLE_WITHIN
from sea_control.analysis.margins import frequency_grid, margins
from sea_control.force_controller import MODES, ForceController, check_mode
from sea_control.params import ConfigError, StackConfig
from sea_control.safety import modes_run_for

__all__ = ["GATE_DELAYS", "GRID_POINTS", "LoopVerdict", "GateVerdict", "UnstableChange",
           "gate_inputs", "loop_inputs", "modes_to_check", "observer_inputs",
           "observer_modes", "judge", "check", "require", "describe_change", "clear_cache"]

GATE_DELAYS = (0, 1)   # extra samples of command delay: in its own period, one late
GRID_POINTS = 400      # log-spaced frequencies of the margin search (and Nyquist)
_DELAY_TEXT = {0: "with the command in its own period", 1: "one period late"}
_CACHE_SIZE = 64

GAIN_KEY = "safety.stability_min_gain_margin_db"
PHASE_KEY = "safety.stability_min_phase_margin_deg"


class UnstableChange(ConfigError):
    """A change the gate refuses; the text is the one line a caller reports."""


@dataclass(frozen=True)
class LoopVerdict:
    """One mode's loop at one delay. Margins in dB / deg, None where none exists
    (or, for an MPC solving every n periods, none within the minimum asked for)."""
    mode: str
    extra_delay: int
    stable: bool
    spectral_radius: float
    gain_margin_db: float | None
    gain_reduction_margin_db: float | None
    phase_margin_deg: float | None
    shortfall: str   # "" when the loop passes; else what it leaves, in words

    @property
    def ok(self) -> bool:
        return not self.shortfall


@dataclass(frozen=True)
class GateVerdict:
    loops: tuple[LoopVerdict, ...]

    @property
    def ok(self) -> bool:
        return all(v.ok for v in self.loops)

    @property
    def failed(self) -> LoopVerdict | None:
        """The first loop that does not pass (modes in order, then delays)."""
        return next((v for v in self.loops if not v.ok), None)

    def reason(self, change: str = "") -> str:
        """One line: ``change`` (e.g. "ff_pid.kp = 30000") would leave <mode> <what>
        <when>; empty when the gate passes."""
        bad = self.failed
        if bad is None:
            return ""
        head = change or "the configuration"
        return (f"refused by the stability gate: {head} would leave {bad.mode} "
                f"{bad.shortfall} {_DELAY_TEXT.get(bad.extra_delay, '')}".rstrip())


def gate_inputs(cfg: StackConfig) -> tuple:
    """What the gate's verdict depends on: the period, the nominal plant, the laws'
    sections, the minimum margins and the timing fallback (which modes are run)."""
    s = cfg.safety
    return (cfg.sample_time_s, cfg.plant, cfg.dob, cfg.ff_pid, cfg.mpc,
            s.stability_min_gain_margin_db, s.stability_min_phase_margin_deg,
            s.timing_fallback_mode)


def loop_inputs(cfg: StackConfig, mode: str) -> tuple:
    """What one mode's verdict depends on: the period, the nominal plant, the
    sections its loop is built from (its law's; the DOB's in a DOB mode) and the
    minimum margins. A change of one law's gains leaves the others' verdicts
    standing (a change of ``ff_pid.kp`` re-judges no MPC loop)."""
    spec = check_mode(mode)
    s = cfg.safety
    law = cfg.mpc if spec.law == "mpc" else cfg.ff_pid
    return (mode, cfg.sample_time_s, cfg.plant, law, cfg.dob if spec.use_dob else None,
            s.stability_min_gain_margin_db, s.stability_min_phase_margin_deg)


def modes_to_check(cfg: StackConfig, mode: str) -> tuple[str, ...]:
    """The modes the controller may run for the requested ``mode`` under ``cfg``."""
    check_mode(mode)
    return modes_run_for(mode, cfg.safety.timing_fallback_mode)


def observer_inputs(cfg: StackConfig) -> tuple:
    """What a DOB node's part of the verdict depends on: the period, the nominal
    plant, the DOB's section and the minimum margins."""
    s = cfg.safety
    return (cfg.sample_time_s, cfg.plant, cfg.dob, s.stability_min_gain_margin_db,
            s.stability_min_phase_margin_deg)


def observer_modes(cfg: StackConfig) -> tuple[str, ...]:
    """The modes a DOB node's estimate may serve: every DOB mode, with what each may
    fall back to. A DOB node does not know the controller's mode (nor its run-time
    gains: it judges the laws of its own parameter files), so its changes are judged
    on all of them."""
    out: list[str] = []
    for mode, spec in MODES.items():
        if spec.use_dob:
            out += [m for m in modes_to_check(cfg, mode) if m not in out]
    return tuple(out)


def judge(cfg: StackConfig, loop: ClosedLoop, extra_delay: int, grid,
          response=None) -> LoopVerdict:
    """The verdict on one loop (``build_loop(cfg, mode, extra_delay=...)``) with the
    minimum margins of ``cfg``, its margins searched over ``grid``. ``response``:
    as ``margins.margins`` (default: the loop's Schur form)."""
    s = cfg.safety
    min_gm, min_pm = s.stability_min_gain_margin_db, s.stability_min_phase_margin_deg
    mode = loop.mode
    radius = loop.closed.spectral_radius()
    if not radius < 1.0 - STABLE_WITHIN:   # loop.is_stable(), its eigenvalues once
        return LoopVerdict(mode, extra_delay, False, radius, None, None, None,
                           f"unstable (a closed-loop pole at |z| = {radius:.4g}, the gate "
                           "needs every one inside the unit circle)")
    # a periodic loop's margins are searched only as far as the minimum (its search
    # is a sweep of the closed loop's stability, the costly part of the gate)
    m = margins(loop, grid, gain_range_db=min_gm, phase_range_deg=min_pm, response=response)
    gm, gr, pm = m["gain_margin_db"], m["gain_reduction_margin_db"], m["phase_margin_deg"]
    shortfall = ""
    if gm is not None and gm < min_gm:
        shortfall = f"a gain margin of {gm:.2f} dB, below {GAIN_KEY} = {min_gm:g} dB"
    elif gr is not None and -gr < min_gm:
        shortfall = (f"a gain-reduction margin of {gr:.2f} dB, less than {GAIN_KEY} = "
                     f"{min_gm:g} dB below the nominal gain")
    elif pm is not None and pm < min_pm:
        shortfall = f"a phase margin of {pm:.1f} deg, below {PHASE_KEY} = {min_pm:g} deg"
    return LoopVerdict(mode, extra_delay, True, radius, gm, gr, pm, shortfall)


_cache: collections.OrderedDict = collections.OrderedDict()
# a node may judge a change ahead on another thread (nodes/parameter_service.py); the
# lock guards the cache's order, not the judging (two threads may judge one loop twice)
_cache_lock = threading.Lock()


def clear_cache() -> None:
    """Forget every verdict (a benchmark measuring the gate itself)."""
    with _cache_lock:
        _cache.clear()


def check(cfg: StackConfig, modes, controller: ForceController | None = None) -> GateVerdict:
    """The verdict on running ``modes`` (each checked as is: see ``modes_to_check``)
    with ``cfg``. ``controller``: a ForceController already built from ``cfg`` (the
    one about to take over), read instead of building another."""
    grid = None
    loops: list[LoopVerdict] = []
    for mode in modes:
        key = loop_inputs(cfg, mode)
        with _cache_lock:
            hit = _cache.get(key)
            if hit is not None:
                _cache.move_to_end(key)
        if hit is None:
            if controller is None:
                controller = ForceController(cfg, mode)
            if grid is None:
                grid = frequency_grid(cfg.sample_time_s, points=GRID_POINTS)
            law = law_blocks(cfg, mode, controller=controller)
            hit = tuple(judge(cfg, build_loop(cfg, mode, extra_delay=d, law=law), d, grid)
                        for d in GATE_DELAYS)
            with _cache_lock:
                _cache[key] = hit
                while len(_cache) > _CACHE_SIZE:
                    _cache.popitem(last=False)
        loops.extend(hit)
    return GateVerdict(tuple(loops))


def describe_change(old: StackConfig | None, new: StackConfig) -> str:
    """The keys of ``new`` that differ from ``old``, as "section.key = value, ..."
    (the gate's keys first); "" if none or no ``old``."""
    if old is None:
        return ""
    out = []
    if old.sample_time_s != new.sample_time_s:
        out.append(f"sample_time_s = {new.sample_time_s!r}")
    for section in ("plant", "dob", "ff_pid", "mpc", "safety"):
        a, b = getattr(old, section), getattr(new, section)
        if a == b:
            continue
        for f in dataclasses.fields(b):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            if va != vb:
                out.append(f"{section}.{f.name} = {_fmt(vb)}")
    return ", ".join(out)


def _fmt(v) -> str:
    if isinstance(v, float) and math.isfinite(v):
        return f"{v:g}"
    return str(v)


def require(cfg: StackConfig, modes, controller: ForceController | None = None,
            change: str = "") -> GateVerdict:
    """``check``, raising UnstableChange (one line, ``change`` named) if it fails."""
    verdict = check(cfg, modes, controller)
    if not verdict.ok:
        raise UnstableChange(verdict.reason(change))
    return verdict

