"""The safety rules, in plain Python: one implementation for the plant node, the
CAN driver and the controller (no rclpy; every rule takes the time as an argument,
so a test drives it by hand with a fixed period).

What each block guarantees (docs/safety.md has the bounds as measured):

* ``CommandWatchdog`` - zero torque from at most ``timeout_s`` + one period after
  the last valid command, counted in plant time (periods) and in wall time,
  whichever trips first.
* ``ArmingGate`` - torque only after a valid command has answered the first
  state of a run (the loop is proven end to end), and only from the writer that
  armed it (``SingleWriter``).
* ``CommanderStandby`` - the controller's side of ``SingleWriter``: a controller
  whose states name another one (the one the actuator follows) stands by: no law
  runs, nothing is commanded.
* ``RunEpoch`` - a restarted plant or driver starts a new run id; the nodes
  that follow it drop the old run's messages and restart with the new one.
* ``malformed_state`` - a state that says it is valid but carries a non-finite
  deflection or torque is no sample at all: it is dropped before it can take its
  sample number, start a run or reach a filter, so the genuine state of that
  sample (from the plant the loop follows) is still used.
* ``InputAge`` - an input (the DOB estimate, the reference) is used only while it
  is at most a few periods older than the sample it serves.
* ``OnTimeMonitor`` - the share of periods whose command was on time over a
  sliding window; below a bound, timing is lost (a fault).
* ``TorqueEnvelope`` - a spring torque outside the envelope latches zero torque
  (safe torque off) until reset.
* ``DegradeSupervisor`` - the controller's effective mode from the requested one
  and the health of its inputs: without a fresh estimate a DOB mode continues
  without the DOB; while timing is lost, the configured fallback mode.
"""
from __future__ import annotations

import collections
import enum
import math
import os
import random
from dataclasses import dataclass
from typing import Callable

from sea_control.force_controller import SolverStatus
from sea_control.periods import MAX_PLANNED_PERIODS, missed_periods_for, planned_periods

__all__ = ["Level", "CommandWatchdog", "ArmingGate", "SingleWriter", "CommanderStandby",
           "RunEpoch", "InputAge",
           "sole_publisher", "malformed_state",
           "OnTimeMonitor", "StarvationStop", "TorqueEnvelope", "DegradeSupervisor", "new_run_id",
           "without_dob", "timing_fallback", "modes_run_for", "writer_identity", "is_valid_answer", "missed_periods_for",
           "late_command_torque", "planned_periods", "MAX_PLANNED_PERIODS"]


def is_valid_answer(solver_status: int) -> bool:
    """Whether a command may arm a run and feed the watchdog: not the zero torque a
    controller sends for want of a state (or while inactive) or for a bad input."""
    return solver_status not in (SolverStatus.STALE_STATE, SolverStatus.INVALID_INPUT)


class Level(enum.IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels (OK, WARN, ERROR)."""
    OK = 0
    WARN = 1
    ERROR = 2


def new_run_id() -> int:
    """A non-zero 32-bit run id, different on every (re)start (0 means 'none')."""
    return random.SystemRandom().randrange(1, 2**32)


def writer_identity(node_name: str) -> str:
    """What a controller puts in ``MotorTorqueCommand.controller_id``: its fully
    qualified name plus a per-process token, so two controllers started under
    the same name are still told apart."""
    return f"{node_name}#{os.getpid():x}{random.SystemRandom().randrange(16**4):04x}"


def late_command_torque(torque_nm: float, planned_nm, periods_late: int,
                        policy: str) -> float:
    """The motor torque [N m] for a period whose own command has not come, while
    the watchdog still allows the newest one (``torque_nm``, with the torques
    ``planned_nm`` its controller planned for the periods after it).

    ``periods_late``: periods since the one that command was for (1: the next).
    ``policy`` (``safety.late_command``): "hold" keeps ``torque_nm``; "plan"
    applies the plan's move for this period, its last move past its end, and
    holds when there is no plan (FF+PID sends none). One rule for the plant
    node, the CAN driver and the in-process starvation replay."""
    if policy == "plan" and periods_late >= 1 and len(planned_nm):
        return float(planned_nm[min(periods_late, len(planned_nm)) - 1])
    return torque_nm


class CommandWatchdog:
    """Zero torque when no valid command came for ``timeout_s``.

    ``feed(now_s, sample)`` on each valid command (``sample``: the period it
    answers); ``expired(now_s, sample)`` before applying a torque for the period
    that starts at ``sample``. It expires when ``timeout_s`` has passed in wall
    time since the last valid command, or in plant time since the period that
    command was for (after an overrun a simulator catches up back to back, and
    wall time says little). Checked once per period, so torque is zero from at
    most ``timeout_s`` + one period after the last valid command.
    """

    def __init__(self, timeout_s: float, period_s: float):
        self.timeout_s, self.period_s = float(timeout_s), float(period_s)
        self._fed_at: float | None = None
        self._fed_sample: int | None = None
        self.trips = 0
        self.tripped = False

    def feed(self, now_s: float, sample: int) -> None:
        self._fed_at, self._fed_sample = now_s, sample
        self.tripped = False

    def expired(self, now_s: float, sample: int) -> bool:
        if self._fed_at is None:
            return True
        late_wall = now_s - self._fed_at >= self.timeout_s - 1e-9
        late_plant = (sample - self._fed_sample) * self.period_s >= self.timeout_s - 1e-9
        if late_wall or late_plant:
            if not self.tripped:
                self.trips += 1
            self.tripped = True
            return True
        return False


class SingleWriter:
    """One writer of ``command``: the plant or driver follows the controller it
    armed with (``owner``) and counts every other writer."""

    def __init__(self):
        self.owner: str | None = None
        self.others: dict[str, int] = {}

    def adopt(self, writer: str) -> None:
        self.owner = writer

    def accept(self, writer: str) -> bool:
        """True when ``writer`` may drive the motor (it is the owner, or no owner
        is chosen yet); otherwise it is counted as another writer."""
        if self.owner is None or writer == self.owner:
            return True
        self.others[writer] = self.others.get(writer, 0) + 1
        return False

    def release(self) -> None:
        """The run ended or the node was deactivated: the next arming picks again."""
        self.owner = None


class ArmingGate:
    """Torque only once a valid command answered sample 0 of the run."""

    def __init__(self):
        self.armed = False
        self.writer = SingleWriter()

    def offer(self, sample: int, valid: bool, writer: str) -> bool:
        """A command came; returns True if it armed the gate just now."""
        if self.armed or sample != 0 or not valid:
            return False
        self.armed = True
        self.writer.adopt(writer)
        return True

    def disarm(self) -> None:
        self.armed = False
        self.writer.release()


class CommanderStandby:
    """Whether this controller (``own_id``, its ``MotorTorqueCommand.controller_id``)
    drives the actuator, from the controller each state names
    (``ActuatorState.controller_id``: the one the guard's ``SingleWriter`` follows,
    empty while no run is armed).

    * named, or nobody named in a run it has not stood by in (the run is arming):
      it drives (answers every state);
    * another named: it stands by (``standing_by``; ``followed`` is that one): no law
      runs and nothing is commanded, so a second controller costs the one driving,
      and the actuator, nothing but its own share of the host. The guard keeps the
      controller it armed with for the whole run, silent or not (its watchdog gives
      zero torque): nobody takes a run over half-way;
    * nobody named in the run it stood by in (the run was closed): it stays standing by;
    * nobody named in a new run (the actuator restarted or re-activated): it answers
      only as the sole publisher of ``command`` (``sole_writer``, the graph's count
      of publishers, its own included, is 1). While the controller it stood by for is
      in the graph, that one arms the new run, whichever answers first; once it is
      gone (killed, stopped), this one arms it, its laws from zero torque as at any
      new run. Two left standing by each see the other: the new run stays unarmed
      (zero torque), both say why, until one is stopped.
    """

    def __init__(self, own_id: str):
        self.own_id = str(own_id)
        self.followed: str | None = None   # the other controller the states name
        self._run_id: int | None = None    # the run they named it in
        self._waiting: int | None = None   # a new run not answered: not the sole writer

    @property
    def standing_by(self) -> bool:
        return self.followed is not None

    def drives(self, run_id: int, named: str, sole_writer: Callable[[], bool]) -> bool:
        """One state's verdict: True to answer it, False to stand by (the state is
        not used). ``sole_writer()`` is asked only when a new run names nobody while
        standing by."""
        self._waiting = None
        if named == self.own_id:
            self.followed = None
            return True
        if named:
            self.followed, self._run_id = named, run_id
            return False
        if self.followed is None:
            return True
        if run_id == self._run_id:
            return False
        if not sole_writer():
            self._waiting = run_id
            return False
        self.followed = None
        return True

    def health(self) -> tuple[Level, str] | None:
        """ERROR while standing by (naming the controller that drives, or, in a new
        run nobody armed yet, why this one does not answer it); None otherwise."""
        if self.followed is None:
            return None
        if self._waiting is not None:
            return Level.ERROR, (
                f"standing by in run {self._waiting:08x}, not armed yet: another publisher "
                f"of command ({self.followed}, or another) is in the graph; this "
                "controller arms a run only as the sole publisher of command")
        return Level.ERROR, (f"another controller drives this actuator ({self.followed}): "
                             "standing by, no law run, nothing commanded")


class RunEpoch:
    """Which run a follower (controller, DOB, reference) is in.

    A message of another run id than the current one starts a new run, unless that
    id was retired (an earlier run: a late message of a dead plant); id 0 is
    "no run" and belongs to every run (a standalone reference generator).

    ``hold_s`` > 0 (real time, ``safety.run_takeover_s``): a follower follows one plant. A
    new run is taken only once the current one has been silent for ``hold_s`` (its
    plant stopped or restarted); while the current one is live, states of another
    run are refused ('other', counted in ``others``): a second plant or driver
    publishing ``state`` does not take the loop over (sole_publisher reports it).

    Silence is judged on the follower's clock, when it takes each state, so a
    follower that was itself held up (a busy core) takes its queued states in a
    burst: the first of them may be another run's while the followed plant's are
    queued right behind it. So the first state of another run after the silence
    only makes that run the candidate ('pending': dropped, not counted as
    refused); it is taken ('new') at one of its states ``hold_s`` or more after
    that, if no state of the followed run came in between (any clears the
    candidate). A restarted plant, which resends its state 0 until it is answered,
    is followed that much later; a burst that a held-up follower takes in a
    moment never holds states of another run ``hold_s`` apart.
    """

    def __init__(self, hold_s: float = 0.0):
        self.run_id: int | None = None
        self.hold_s = float(hold_s)
        self._retired: collections.deque[int] = collections.deque(maxlen=16)
        self._heard_s: float | None = None   # when the current run was last heard
        self.changes = 0
        self.stale = 0
        self.others: dict[int, int] = {}     # refused run id -> its messages
        self._candidate: tuple[int, float] | None = None  # (run id, first taken at [s])

    def classify(self, run_id: int, now_s: float | None = None) -> str:
        """'same', 'new' (adopted: the caller restarts its state), 'stale' (a retired
        run's: drop it), 'other' (a run not taken while the current one is live:
        drop it) or 'pending' (another run, the current one silent, not yet taken:
        drop it, it is no refusal). ``now_s``: the follower's clock [s], for
        ``hold_s``."""
        if run_id == self.run_id:
            self._heard_s, self._candidate = now_s, None
            return "same"
        if run_id in self._retired:
            self.stale += 1
            return "stale"
        held = self.run_id is not None and self.hold_s > 0 and now_s is not None \
            and self._heard_s is not None
        if held and now_s - self._heard_s < self.hold_s - 1e-9:
            self.others[run_id] = self.others.get(run_id, 0) + 1
            return "other"
        if held:   # the followed run silent: take the other only once it is seen to last
            if self._candidate is None or self._candidate[0] != run_id:
                self._candidate = (run_id, now_s)
                return "pending"
            if now_s - self._candidate[1] < self.hold_s - 1e-9:
                return "pending"
        self._candidate = None
        if self.run_id is not None:
            self._retired.append(self.run_id)
            self.changes += 1
        self.run_id, self._heard_s = run_id, now_s
        return "new"

    def refused(self, count: int) -> tuple[Level, str] | None:
        """What a follower reports for ``count`` states of another run refused over a
        report's window: ERROR (a second plant or driver publishes state, and this
        follower stays with the run it follows); None for none. One rule for the
        controller, the DOB and the reference."""
        if not count:
            return None
        others = ", ".join(f"{r:08x}" for r in sorted(self.others))
        return Level.ERROR, (f"{count} states of another run ({others}) refused, following "
                             f"run {self.run_id or 0:08x}: a second plant or driver "
                             "publishes state")

    @property
    def pending_run(self) -> int | None:
        """The run id that is the candidate ('pending'), None if none."""
        return None if self._candidate is None else self._candidate[0]

    def is_retired(self, run_id: int) -> bool:
        return run_id in self._retired

    def matches(self, run_id: int) -> bool:
        """For inputs that follow the state's run (reference, estimate)."""
        return run_id == 0 or run_id == self.run_id


def sole_publisher(count: int, topic: str, consequence: str) -> tuple[Level, str] | None:
    """The rule for a topic that must have one writer (``command``: one controller
    drives the motor; ``state``: one plant or driver is measured; the reference):
    ``count`` publishers [graph] of ``topic`` beyond one is an ERROR, ``consequence``
    saying what the node does about it. One rule for every node that checks it."""
    if count > 1:
        return Level.ERROR, f"{count} publishers on {topic}: {consequence}"
    return None


def malformed_state(valid: bool, deflection_rad: float, applied_torque_prev_nm: float) -> bool:
    """Whether a state is malformed: flagged valid, with a non-finite deflection [rad]
    or applied torque [N m]. A plant or driver says a sample has no measurement by
    ``valid`` False (that state is the sample, answered with zero torque); a
    malformed one contradicts itself and may come from another writer, so the
    nodes drop it (counted invalid_state) without letting it take the sample's
    number: taken as the sample, it would make the genuine state of that sample a
    duplicate, and cost the controller a period of zero torque and its DOB for
    ``safety.dob_warmup_s`` each time."""
    return bool(valid) and not (math.isfinite(deflection_rad)
                                and math.isfinite(applied_torque_prev_nm))


class InputAge:
    """An input is fresh while its sample is at most ``max_age_s`` behind the one it
    serves (``max_age_s`` = 0: it must be the same sample)."""

    def __init__(self, max_age_s: float, period_s: float):
        self.max_age_samples = int(math.floor(max_age_s / period_s + 1e-9))

    def fresh(self, input_sample: int, sample: int) -> bool:
        return input_sample >= 0 and 0 <= sample - input_sample <= self.max_age_samples


class OnTimeMonitor:
    """Share of on-time periods over the last ``window`` periods.

    ``lost`` is set when the share falls below ``min_share`` over a full window,
    and cleared once ``recover`` periods in a row were on time (default: one
    window) with the share back above it: quick to declare, slow to clear, so a
    loop that is starved in bursts does not return to the law it cannot hold in
    each good burst."""

    def __init__(self, window: int, min_share: float, recover: int | None = None):
        self.window = max(int(window), 1)
        self.recover = self.window if recover is None else max(int(recover), 1)
        self.min_share = float(min_share)
        self._ring = collections.deque(maxlen=self.window)
        self._on_time = 0
        self.lost = False
        self.losses = 0
        self._good_run = 0

    def reset(self) -> None:
        self._ring.clear()
        self._on_time, self._good_run, self.lost = 0, 0, False

    @property
    def share(self) -> float:
        return self._on_time / len(self._ring) if self._ring else 1.0

    def health(self) -> tuple[Level, str] | None:
        """What the monitor says of the loop now, judged on its own window of periods
        (not on whether timing was lost at some moment of a report's window): ERROR
        while lost with the share below the bound; WARN while lost but the share back
        above it (not yet ``recover`` periods on time in a row); None otherwise. One
        rule for the plant, the CAN driver and the controller."""
        if not self.lost:
            return None
        if self.share < self.min_share:
            return Level.ERROR, (f"timing lost: on-time share {self.share:.2f} < "
                                 f"{self.min_share:g} over the last {len(self._ring)} periods")
        return Level.WARN, (f"timing recovering: on-time share {self.share:.2f}, "
                            f"{self._good_run} of {self.recover} periods on time in a row")

    def update(self, on_time: bool) -> bool:
        """Record one period; returns ``lost``."""
        if len(self._ring) == self.window:
            self._on_time -= self._ring[0]
        self._ring.append(on_time)
        self._on_time += on_time
        full = len(self._ring) == self.window
        if not self.lost and full and self.share < self.min_share:
            self.lost, self._good_run = True, 0
            self.losses += 1
        elif self.lost:
            self._good_run = self._good_run + 1 if on_time else 0
            if self._good_run >= self.recover and self.share >= self.min_share:
                self.lost = False
        return self.lost


class StarvationStop:
    """Latched zero torque when the command watchdog tripped ``max_trips`` times or
    more within the last ``window`` periods: the torque is pulsing between the
    watchdog's zero and commands built from old states, which a controller that gets
    the CPU only now and then does (seen on a starved host: 800-960 trips per 5 s
    run) and which the spring's resonance answers (docs/safety.md, "Starvation").
    One long stall is one trip: the watchdog holds zero torque and the loop resumes
    when the controller does.

    Fed every armed period with ``live`` (the torque came from a command, not the
    watchdog's zero); a trip is a live period followed by a zero one. A fault, once
    latched, stays until ``reset`` (the reset_fault service), like the envelope's.
    ``max_trips`` 0: never."""

    def __init__(self, window: int, max_trips: int):
        self.window = max(int(window), 1)
        self.max_trips = int(max_trips)
        self._ring = collections.deque(maxlen=self.window)
        self._trips = 0
        self._live = True
        self.fault: str | None = None

    @property
    def trips(self) -> int:
        """Watchdog trips within the window."""
        return self._trips

    def update(self, live: bool) -> bool:
        """Record one period; True while the fault is latched."""
        trip = self._live and not live
        self._live = bool(live)
        if len(self._ring) == self.window:
            self._trips -= self._ring[0]
        self._ring.append(trip)
        self._trips += trip
        if self.fault is None and self.max_trips > 0 and self._trips >= self.max_trips:
            self.fault = (f"starved: the command watchdog tripped {self._trips}x within "
                          f"{self.window} periods (the torque pulsing), the stop is "
                          f"{self.max_trips}")
        return self.fault is not None

    def reset(self) -> None:
        """Clear the fault and start a new window."""
        self._ring.clear()
        self._trips, self._live, self.fault = 0, True, None


class TorqueEnvelope:
    """|spring torque| above ``limit_nm`` (or not finite) latches a fault."""

    def __init__(self, limit_nm: float):
        self.limit_nm = float(limit_nm)
        self.fault: str | None = None

    def check(self, spring_torque_nm: float) -> str | None:
        """The latched fault (None while inside the envelope and never outside)."""
        if self.fault is None and not (abs(spring_torque_nm) <= self.limit_nm):
            self.fault = (f"spring torque {spring_torque_nm:.2f} N m outside the envelope "
                          f"+-{self.limit_nm:g} N m")
        return self.fault

    def reset(self, spring_torque_nm: float) -> bool:
        """Clear the fault if the spring is back inside the envelope."""
        if abs(spring_torque_nm) <= self.limit_nm:
            self.fault = None
            return True
        return False


_WITHOUT_DOB = {"mpc_dob": "mpc", "ff_pid_dob": "ff_pid", "pid_dob": "pid"}


def without_dob(mode: str) -> str:
    """The mode's law without DOB compensation (the mode itself if it has none)."""
    return _WITHOUT_DOB.get(mode, mode)


def timing_fallback(mode: str, fallback_mode: str) -> str:
    """The mode run for ``mode`` while timing is lost (``safety.timing_fallback_mode``:
    a mode, or ``without_dob``: the requested one without its DOB)."""
    return without_dob(mode) if fallback_mode == "without_dob" else fallback_mode


def modes_run_for(mode: str, fallback_mode: str) -> tuple[str, ...]:
    """Every mode ``DegradeSupervisor.decide`` may run for the requested ``mode``: it,
    it without its DOB (estimate stale), the timing fallback and that without its
    DOB; each once, in that order. The stability gate checks all of them."""
    fallback = timing_fallback(mode, fallback_mode)
    return tuple(dict.fromkeys((mode, without_dob(mode), fallback, without_dob(fallback))))


@dataclass
class Health:
    """What the supervisor decided for one period (reported in the diagnostics)."""
    mode: str
    level: Level
    reason: str
    cold: bool = False   # switch to ``mode`` cold (ForceController.set_mode): timing lost


class DegradeSupervisor:
    """The controller's effective mode for the requested ``mode``.

    * timing lost (``OnTimeMonitor`` on the plant's answered commands): the
      fallback mode, at level ERROR (its DOB dropped too if the estimate is stale);
    * the DOB estimate stale (``InputAge``): the mode without DOB, at WARN, until
      the estimate has been fresh for ``take_back_samples`` in a row (so a DOB
      that is only just keeping up does not toggle the compensation every period);
    * otherwise the requested mode, OK.
    The caller switches its ForceController with ``set_mode`` whenever the
    effective mode changes: bumplessly, except into the fallback for lost timing
    (``Health.cold``: the fallback law does not inherit the failing law's torque).
    """

    @classmethod
    def from_params(cls, safety, period_s: float) -> "DegradeSupervisor":
        """The controller's supervisor from the ``safety`` section (SafetyParams)."""
        return cls(InputAge(safety.estimate_max_age_s, period_s),
                   OnTimeMonitor(round(safety.timing_window_s / period_s),
                                 safety.min_fresh_share,
                                 round(safety.timing_recover_s / period_s)),
                   safety.timing_fallback_mode,
                   take_back_samples=max(1, round(safety.dob_warmup_s / period_s)))

    def __init__(self, estimate_age: InputAge, on_time: OnTimeMonitor, fallback_mode: str,
                 take_back_samples: int = 1):
        self.estimate_age, self.on_time, self.fallback_mode = estimate_age, on_time, fallback_mode
        self.take_back_samples = max(int(take_back_samples), 1)
        self.estimate_dropouts = 0
        self._fresh_run = self.take_back_samples  # start trusting the estimate
        self._fresh_sample: int | None = None  # the sample last counted in the run

    def decide(self, mode: str, uses_dob: bool, sample: int, estimate_sample: int,
               estimate_valid: bool, answered_on_time: bool | None,
               missed: int = 0) -> Health:
        """``answered_on_time``: whether the state says our last command was applied in
        its own period (None when there is nothing to judge yet, e.g. sample 0);
        ``missed``: states before this one that were never answered (real time: the
        controller takes the newest only). Each is a period without a fresh command:
        judged per answer only, a controller answering one state in five took five
        times the window to see its timing lost, and a starved MPC crossed the
        envelope first (sea_sim.bench.starvation)."""
        for _ in range(min(max(int(missed), 0), self.on_time.window)):
            self.on_time.update(False)
        lost = self.on_time.update(answered_on_time) if answered_on_time is not None \
            else self.on_time.lost
        target = mode
        if lost:
            target = timing_fallback(mode, self.fallback_mode)
        reason = "timing lost: running the fallback mode" if lost else ""
        level = Level.ERROR if lost else Level.OK
        fresh = estimate_valid and self.estimate_age.fresh(estimate_sample, sample)
        if fresh:
            # samples, not calls: a state resent while the plant arms (sample 0, each
            # with the DOB's estimate for it) once counted as many fresh samples, and
            # the DOB came back 3 samples into the first edge (30 N m, docs/safety.md)
            if sample != self._fresh_sample:
                self._fresh_run += 1
                self._fresh_sample = sample
        else:
            if self._fresh_run >= self.take_back_samples and (uses_dob or target in _WITHOUT_DOB):
                self.estimate_dropouts += 1
            self._fresh_run, self._fresh_sample = 0, None
        if target in _WITHOUT_DOB and self._fresh_run < self.take_back_samples:
            target = without_dob(target)
            if not lost:
                level, reason = Level.WARN, "DOB estimate stale: running without it"
        return Health(target, level, reason, cold=lost)
