"""Open-loop re-run: a recording's states and references through a controller in-process.

Each recorded sample k is fed, in seq order, to a DisturbanceObserver
(theta_d[k] and the applied torque tau[k-1] the state reports) and to a
ForceController (reference k, theta_d[k], the DOB's d_hat[k]); the outputs are
compared with what the recording says was commanded (and estimated).

Open loop: the plant does not react to the new commands, so this answers "what
would controller X have commanded in exactly these situations", not "how would
X have tracked" (that needs the closed loop: ``sea_sim.sim.inprocess`` or the nodes).
The same mode and parameters as the recording reproduce its commands to
rounding; a lockstep recording does so exactly. Any sample gap (a lost or
invalid state) is reported: the observer and the controller run through it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sea_control.dob import DisturbanceObserver
from sea_control.force_controller import ForceController, check_mode
from sea_control.nominal_model import NominalPlant
from sea_control.params import StackConfig
from sea_control.recording.reader import Recording, RecordingError
from sea_control.recording.run_info import config_from_metadata

__all__ = ["RecordedSamples", "OfflineReport", "load_samples", "open_loop", "rerun"]

_STATE_FIELDS = ["seq", "deflection", "applied_motor_torque", "valid"]
_TYPES = {
    "sea_msgs/msg/ActuatorState": ("state", _STATE_FIELDS),
    "sea_msgs/msg/ForceReference": ("reference", ["seq", "deflection"]),
    "sea_msgs/msg/MotorTorqueCommand": ("command", ["seq", "motor_torque",
                                                    "controller_output", "mode"]),
    "sea_msgs/msg/DisturbanceEstimate": ("estimate", ["seq", "disturbance_torque", "valid"]),
}


@dataclass
class RecordedSamples:
    """The samples of one run that have a valid state and a reference, in seq order.
    Arrays of equal length; NaN where the recording has no command/estimate."""
    seq: np.ndarray
    deflection: np.ndarray            # theta_d[k] [rad]
    applied_torque: np.ndarray        # tau[k-1] as the state reports it [N m]
    reference: np.ndarray             # theta_d_ref[k] [rad]
    command: np.ndarray               # recorded tau[k] [N m]
    controller_output: np.ndarray     # recorded u_c[k] [N m]
    estimate: np.ndarray              # recorded d_hat[k] [N m]
    mode: str                         # the recording's mode
    metadata: dict = field(default_factory=dict)   # sea_run
    problems: list = field(default_factory=list)


@dataclass
class OfflineReport:
    """How a re-run's output differs from the recorded one [N m]."""
    mode: str                  # the mode re-run ('dob' for the observer alone)
    recorded_mode: str
    samples: int               # samples fed
    compared: int              # of them, with a recorded command (estimate for 'dob')
    rms_diff: float            # RMS of (re-run - recorded) motor torque (d_hat for 'dob')
    max_diff: float            # max |re-run - recorded|
    controller_output_rms_diff: float   # u_c; NaN for 'dob'
    estimate_rms_diff: float   # d_hat of the re-run DOB vs recorded; NaN if none recorded
    gaps: int                  # breaks in the seq sequence
    output: np.ndarray = field(repr=False, default=None)   # the re-run's tau (or d_hat)
    problems: list = field(default_factory=list)

    def summary(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "output"}


def load_samples(path, namespace: str = "", warn: bool = True) -> RecordedSamples:
    """Read one run (topics under ``namespace``) of the recording ``path``."""
    rec = Recording(path, warn=warn)
    tables: dict[str, dict[int, tuple]] = {kind: {} for kind, _ in _TYPES.values()}
    readers: dict[int, tuple] = {}
    for raw in rec.messages():
        cid = raw.channel.id
        if cid not in readers:
            kind, names = _TYPES.get(raw.channel.schema_name, (None, None))
            ns = raw.topic.rsplit("/", 1)[0] if "/" in raw.topic else ""
            readers[cid] = (kind, rec.field_reader(raw.channel, names)
                            if kind and ns == namespace else None)
        kind, read = readers[cid]
        if read is not None:
            values = read(raw)
            tables[kind].setdefault(values[0], values)   # a resend: the first one counts
    states, refs = tables["state"], tables["reference"]
    seqs = sorted(k for k, s in states.items() if s[3] and k in refs)
    if not seqs:
        raise RecordingError(f"{path}: no samples with both a valid ActuatorState and a "
                             f"ForceReference under namespace {namespace or '/'!r}")
    cmds, ests = tables["command"], tables["estimate"]
    nan = math.nan
    meta = rec.metadata.get("sea_run", {})
    modes = [c[3] for c in cmds.values()]
    mode = meta.get("mode") or (max(set(modes), key=modes.count) if modes else "unknown")
    return RecordedSamples(
        seq=np.array(seqs, dtype=np.int64),
        deflection=np.array([states[k][1] for k in seqs]),
        applied_torque=np.array([states[k][2] for k in seqs]),
        reference=np.array([refs[k][1] for k in seqs]),
        command=np.array([cmds[k][1] if k in cmds else nan for k in seqs]),
        controller_output=np.array([cmds[k][2] if k in cmds else nan for k in seqs]),
        estimate=np.array([ests[k][1] if k in ests and ests[k][2] else nan for k in seqs]),
        mode=mode, metadata=meta, problems=list(rec.problems))


def _diff(new: np.ndarray, old: np.ndarray) -> tuple[int, float, float]:
    ok = np.isfinite(old) & np.isfinite(new)
    if not ok.any():
        return 0, math.nan, math.nan
    d = new[ok] - old[ok]
    return int(ok.sum()), float(np.sqrt(np.mean(d * d))), float(np.max(np.abs(d)))


def open_loop(samples: RecordedSamples, controller: ForceController | None,
              observer: DisturbanceObserver, use_recorded_estimate: bool = False,
              preview_horizon: int = 0, preview_stride: int = 1) -> OfflineReport:
    """Feed ``samples`` through ``observer`` and ``controller`` (None: observer alone).

    Parameters
    ----------
    controller : ForceController or None
        Used as given (a fresh one starts from rest, like a run).
    observer : DisturbanceObserver
    use_recorded_estimate : bool
        Give the controller the recorded d_hat instead of the re-run observer's,
        to look at the control law alone.
    preview_horizon : int
        P, when the MPC previews the reference: r at its P prediction instants is
        taken from the recording (the last reference repeated past its end).
    preview_stride : int
        Control periods per MPC sample (r[k+s], r[k+2s], .., r[k+Ps]).
    """
    n = len(samples.seq)
    gaps = int(np.sum(np.diff(samples.seq) != 1))
    d_new = np.empty(n)
    tau = np.empty(n)
    u_c = np.empty(n)
    refs = samples.reference
    for i in range(n):
        d_new[i] = observer.step(float(samples.deflection[i]), float(samples.applied_torque[i]))
        if controller is None:
            continue
        d_in = float(samples.estimate[i]) if use_recorded_estimate else d_new[i]
        preview = None
        if preview_horizon:
            idx = np.minimum(i + preview_stride * np.arange(1, 1 + preview_horizon), n - 1)
            preview = refs[idx]
        out = controller.step(float(refs[i]), float(samples.deflection[i]), d_in, preview)
        tau[i], u_c[i] = out.motor_torque, out.controller_output
    _, est_rms, _ = _diff(d_new, samples.estimate)
    problems = list(samples.problems)
    if gaps:
        problems.append(f"{gaps} gap(s) in the sample sequence: the re-run steps across them")
    if controller is None:
        compared, rms, worst = _diff(d_new, samples.estimate)
        return OfflineReport("dob", samples.mode, n, compared, rms, worst, math.nan, est_rms,
                             gaps, d_new, problems)
    compared, rms, worst = _diff(tau, samples.command)
    _, uc_rms, _ = _diff(u_c, samples.controller_output)
    return OfflineReport(controller.mode, samples.mode, n, compared, rms, worst, uc_rms,
                         est_rms, gaps, tau, problems)


def rerun(path, mode: str, cfg: StackConfig | None = None, namespace: str = "",
          use_recorded_estimate: bool = False, warn: bool = True) -> OfflineReport:
    """Re-run recording ``path`` open loop under ``mode`` (a controller mode, or
    ``'dob'`` for the observer alone) with ``cfg`` (default: the parameters stored
    in the recording)."""
    samples = load_samples(path, namespace, warn=warn)
    if cfg is None:
        cfg = config_from_metadata(samples.metadata, str(path))
    observer = DisturbanceObserver.from_params(NominalPlant.from_params(cfg.plant), cfg.dob,
                                               cfg.sample_time_s)
    controller = None
    if mode != "dob":
        check_mode(mode)
        controller = ForceController(cfg, mode)
    horizon = cfg.mpc.prediction_horizon if cfg.mpc.reference_preview else 0
    stride = controller.mpc.periods_per_sample if controller is not None else 1
    return open_loop(samples, controller, observer, use_recorded_estimate, horizon, stride)
