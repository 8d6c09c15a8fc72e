"""The actuator guard: what an actuator does with a controller's commands and which
motor torque it applies in each control period. Plain Python, no rclpy.

One implementation for every actuator of the stack: the simulated plant node
(sea_sim), the DBC CAN driver and the CiA 402 driver (sea_control.can) and the
in-process starvation replay all hand their commands to ``command()`` and take
each period's torque from ``period()``; nothing else decides a torque. Its rules
are the blocks of ``sea_control.safety``, with the values of the ``safety``
section of config/sea.yaml:

* **Command checks** (``command``), in this order, each refusal counted under its
  own name: a non-finite torque or plan (``nonfinite_commands``), a command of
  another run (``other_run_commands``; ``RunEpoch`` on the followers' side), of
  another writer than the controller that armed the run (``other_writer_commands``,
  ``SingleWriter``), while no run is open (``stopped_commands``), before arming
  and not arming (``unarmed_commands``, ``ArmingGate``: a valid answer to sample 0
  arms), older than the command already held (``superseded_commands``). A torque
  beyond ``torque_limit_nm`` is clipped (``clamped_commands``), its plan too.
* **The torque of a period** (``period(now_s, sample)``, ``sample``: the state
  sample that opens the period): zero while a fault is latched or the run is not
  open or not armed; the command answering ``sample`` if it came (fresh); else the
  newest command, held or with the move its MPC planned for this period
  (``safety.late_command``, ``late_command_torque``) until the ``CommandWatchdog``
  gives zero torque, ``safety.command_timeout_s`` + at most one period after the
  last valid command. The ``StarvationStop`` is fed every armed period with
  whether the torque came from a command (not the watchdog's zero) and latches
  zero torque when the watchdog keeps tripping. The ``OnTimeMonitor`` tracks the
  share of fresh periods.
* **Limits**: ``spring_torque(nm)`` with each measured spring torque latches zero
  torque outside the ``TorqueEnvelope``; ``latch(reason)`` latches any other fault
  the actuator detects (a module fault, a sensor at its range); ``reset`` clears
  a latched fault once the spring is back inside the envelope.
* **A plausible but wrong deflection** (``measured``, with the nominal ``plant``
  given): each state's deflection checked against the motor and link encoders
  and against the motor side (``sea_control.deflection_check``); an inconsistency
  latches zero torque (``safety.deflection_check_reaction: latch``: the force loop
  and the envelope both read that sensor, so nothing that reads it can be trusted
  to stop the spring; zero motor torque needs no sensor) or, for commissioning,
  only warns; ``reset`` is refused while it persists.

The guard keeps no clock of its own: every call takes the time [s] and the sample,
so a test drives it by hand with a fixed period. It is not thread-safe; a driver
that takes commands on another thread holds its own lock around the calls.
"""
from __future__ import annotations

import collections
import enum
import math
from dataclasses import dataclass

from sea_control.deflection_check import DeflectionCheck
from sea_control.safety import (ArmingGate, CommandWatchdog, Level, OnTimeMonitor,
                                StarvationStop, TorqueEnvelope, late_command_torque)

__all__ = ["ActuatorGuard", "Verdict", "Source", "Period", "COUNTERS"]


class Verdict(enum.Enum):
    """What ``ActuatorGuard.command`` did with a command (the value: its counter)."""
    ACCEPTED = "commands"
    ARMED = "arms"                         # accepted, and it armed the run just now
    NONFINITE = "nonfinite_commands"
    OTHER_RUN = "other_run_commands"
    OTHER_WRITER = "other_writer_commands"
    STOPPED = "stopped_commands"
    UNARMED = "unarmed_commands"
    SUPERSEDED = "superseded_commands"

    @property
    def accepted(self) -> bool:
        return self in (Verdict.ACCEPTED, Verdict.ARMED)


class Source(enum.Enum):
    """Where a period's torque came from."""
    FRESH = "fresh"          # the command answering the period's own sample
    LATE = "late"            # the newest command, for an older sample (held or planned)
    WATCHDOG = "watchdog"    # zero: no valid command within the timeout
    FAULT = "fault"          # zero: a latched fault (envelope, starvation stop, latch())
    DISARMED = "disarmed"    # zero: no run open, or not armed yet


@dataclass(frozen=True)
class Period:
    """The guard's decision for one period."""
    torque_nm: float    # the motor torque to apply over the period [N m]
    source: Source
    command_seq: int    # seq of the command the torque comes from (the newest held, for zeros)

    @property
    def enabled(self) -> bool:
        """Whether the torque comes from a command (a drive's Enable bit)."""
        return self.source in (Source.FRESH, Source.LATE)

    @property
    def fresh(self) -> bool:
        return self.source is Source.FRESH


# faults kept beside a latched one (``ActuatorGuard.also``): each is said once; a
# cause that keeps changing its text cannot grow the list without bound
MAX_ALSO = 4

# Every counter the guard keeps, in the order the diagnostics list them.
COUNTERS = ("commands", "arms", "invalid_commands", "clamped_commands", "nonfinite_commands",
            "other_run_commands", "other_writer_commands", "stopped_commands",
            "unarmed_commands", "superseded_commands", "armed_periods", "fresh_periods",
            "late_commands", "held_commands", "watchdog_periods", "watchdog_trips",
            "fault_periods", "timing_losses", "faults_latched", "inconsistent_deflection")


class ActuatorGuard:
    """Parameters
    ----------
    safety : SafetyParams
        The ``safety`` section (watchdog, late-command policy, starvation stop,
        envelope, timing monitor).
    period_s : float
        The control period [s] (``sample_time_s``).
    envelope_limit_nm : float, optional
        The spring-torque envelope [N m]; default ``safety.spring_torque_limit_nm``
        (a driver passes the tighter of that and its module's mechanical limit).
    torque_limit_nm : float, optional
        Commands beyond +-this [N m] are clipped (a module's rated torque); default
        no clip.
    run_id : int, optional
        The first run's id (``start_run`` draws none for it); None: no run open.
    plant : PlantParams, optional
        The nominal model (``plant.*``) for the deflection check of ``measured``;
        None: no such check (the envelope alone).
    """

    def __init__(self, safety, period_s: float, *, envelope_limit_nm: float | None = None,
                 torque_limit_nm: float = math.inf, run_id: int | None = None,
                 plant=None):
        self.period_s = float(period_s)
        self.safety = safety
        self.plant = plant
        self.deflection = DeflectionCheck.from_params(plant, safety, self.period_s) \
            if plant is not None else None
        self._deflection_fault = False   # the latched fault is the deflection check's
        self._unlatched_inconsistent = 0  # states found wrong that latched nothing
        self.torque_limit_nm = float(torque_limit_nm)
        self.envelope = TorqueEnvelope(safety.spring_torque_limit_nm
                                       if envelope_limit_nm is None else envelope_limit_nm)
        self.gate = ArmingGate()
        self.counts: dict[str, int] = collections.defaultdict(int)
        self.fault: str | None = None
        # faults found while one was latched (distinct, in order, at most MAX_ALSO):
        # each said and reported beside it, all cleared by the same reset
        self.also: list[str] = []
        self.latest: str | None = None   # the fault latched last (``fault`` or one of ``also``)
        self.run_id: int | None = None
        self.running = False
        self._build_monitors(safety)
        self._open(run_id)

    # -- runs ------------------------------------------------------------------------------
    def _build_monitors(self, safety) -> None:
        dt = self.period_s
        self.watchdog = CommandWatchdog(safety.command_timeout_s, dt)
        self.starved = StarvationStop(round(safety.stop_window_s / dt),
                                      safety.stop_watchdog_trips)
        self.on_time = OnTimeMonitor(round(safety.timing_window_s / dt),
                                     safety.min_fresh_share)

    def _open(self, run_id: int | None) -> None:
        self.gate.disarm()
        self.run_id = run_id
        self.running = run_id is not None
        self._seq, self._torque, self._plan, self._new = 0, 0.0, (), False
        self.watchdog = CommandWatchdog(self.safety.command_timeout_s, self.period_s)
        self.on_time.reset()
        if self.starved.fault is None:   # a latched stop stays latched until reset
            self.starved = StarvationStop(self.starved.window, self.starved.max_trips)
        if self.deflection is not None:
            self.deflection.reset()

    def start_run(self, run_id: int) -> None:
        """Open a new run (a lifecycle activate, a restart): disarmed until a valid
        command answers its sample 0; commands of any other run are dropped."""
        self._open(run_id)

    def stop_run(self) -> None:
        """Close the run (deactivate, shutdown, end of run): zero torque, disarmed;
        commands are refused until the next ``start_run``."""
        self.gate.disarm()
        self.running = False

    @property
    def armed(self) -> bool:
        return self.gate.armed

    @property
    def command_seq(self) -> int:
        """seq of the newest accepted command (0 before any)."""
        return self._seq

    @property
    def owner(self) -> str | None:
        """The controller being followed (None before arming)."""
        return self.gate.writer.owner

    @property
    def other_writers(self) -> dict[str, int]:
        return self.gate.writer.others

    def update(self, safety, envelope_limit_nm: float | None = None,
               torque_limit_nm: float | None = None) -> None:
        """New run-time values; a latched fault stays latched (``reset`` clears it)."""
        old, self.safety = self.safety, safety
        self.watchdog.timeout_s = safety.command_timeout_s
        self.envelope.limit_nm = safety.spring_torque_limit_nm \
            if envelope_limit_nm is None else float(envelope_limit_nm)
        if torque_limit_nm is not None:
            self.torque_limit_nm = float(torque_limit_nm)
        window = round(safety.stop_window_s / self.period_s)
        if (self.starved.window, self.starved.max_trips) != (window, safety.stop_watchdog_trips) \
                and self.starved.fault is None:
            self.starved = StarvationStop(window, safety.stop_watchdog_trips)
        timing = round(safety.timing_window_s / self.period_s)
        if (self.on_time.window, self.on_time.min_share) != (timing, safety.min_fresh_share):
            self.on_time = OnTimeMonitor(timing, safety.min_fresh_share)
        if self.plant is not None and _deflection_keys(safety) != _deflection_keys(old):
            self.deflection = DeflectionCheck.from_params(self.plant, safety, self.period_s)

    # -- commands in -----------------------------------------------------------------------
    def command(self, now_s: float, seq: int, motor_torque_nm: float, planned_nm=(),
                run_id: int | None = None, controller_id: str = "",
                valid: bool = True) -> Verdict:
        """Offer the controller's command answering state ``seq``.

        ``run_id``: the run it answers (None: an in-process caller that owns the
        actuator); ``controller_id``: its writer; ``valid``: False for a
        controller's zero answer for want of a state or an input (it neither arms
        nor feeds the watchdog); ``planned_nm``: the torques its law planned for
        the periods after this one."""
        verdict = self._check(now_s, seq, motor_torque_nm, planned_nm, run_id,
                              controller_id, valid)
        self.counts[verdict.value] += 1
        if verdict is Verdict.ARMED:
            self.counts["commands"] += 1
        return verdict

    def _check(self, now_s, seq, motor_torque_nm, planned_nm, run_id, controller_id,
               valid) -> Verdict:
        try:
            torque = float(motor_torque_nm)
            plan = tuple(float(p) for p in planned_nm)
        except (TypeError, ValueError):
            return Verdict.NONFINITE
        if not (math.isfinite(torque) and all(map(math.isfinite, plan))):
            return Verdict.NONFINITE
        if run_id is not None and run_id != self.run_id:
            return Verdict.OTHER_RUN
        writer = str(controller_id)
        if not self.gate.writer.accept(writer):
            return Verdict.OTHER_WRITER
        if not self.running:
            return Verdict.STOPPED
        seq = int(seq)
        verdict = Verdict.ACCEPTED
        if not self.gate.armed:
            if not self.gate.offer(seq, bool(valid), writer):
                return Verdict.UNARMED
            verdict = Verdict.ARMED
        elif seq < self._seq:
            return Verdict.SUPERSEDED   # reordered, or a resent answer to an older state
        lim = self.torque_limit_nm
        if not -lim <= torque <= lim:
            self.counts["clamped_commands"] += 1
            torque = min(max(torque, -lim), lim)
            plan = tuple(min(max(p, -lim), lim) for p in plan)
        self._seq, self._torque, self._plan, self._new = seq, torque, plan, True
        if valid:
            self.watchdog.feed(now_s, seq)
        else:
            self.counts["invalid_commands"] += 1
        return verdict

    # -- one period --------------------------------------------------------------------------
    def period(self, now_s: float, sample: int) -> Period:
        """The torque for the period opened by state ``sample`` (``now_s``: the
        actuator's clock [s]). Call once per period, before applying the torque."""
        if self.fault is not None:
            self.counts["fault_periods"] += 1
            return Period(0.0, Source.FAULT, self._seq)
        if not self.running or not self.gate.armed:
            return Period(0.0, Source.DISARMED, self._seq)
        c = self.counts
        c["armed_periods"] += 1
        fresh = self._new and self._seq >= sample
        was_tripped = self.watchdog.tripped
        expired = not fresh and self.watchdog.expired(now_s, sample)
        if self.starved.update(not expired):
            # the trip the stop latches on is a fault period, not a watchdog one
            self.latch(self.starved.fault)
            c["fault_periods"] += 1
            return Period(0.0, Source.FAULT, self._seq)
        if self.on_time.update(fresh) and self.on_time.losses > c["timing_losses"]:
            c["timing_losses"] = self.on_time.losses
        if expired:
            c["watchdog_periods"] += 1
            c["watchdog_trips"] += not was_tripped
            return Period(0.0, Source.WATCHDOG, self._seq)
        if fresh:
            c["fresh_periods"] += 1
            torque = self._torque
        else:
            c["late_commands" if self._new else "held_commands"] += 1
            torque = late_command_torque(self._torque, self._plan, sample - self._seq,
                                         self.safety.late_command)
        self._new = False
        return Period(torque, Source.FRESH if fresh else Source.LATE, self._seq)

    # -- limits and faults ---------------------------------------------------------------------
    def spring_torque(self, spring_torque_nm: float) -> str | None:
        """Check a measured spring torque [N m] against the envelope; latches zero
        torque outside it. Returns the latched fault (None: none)."""
        if self.envelope.fault is None and self.envelope.check(spring_torque_nm):
            self.latch(self.envelope.fault)
        return self.fault

    def measured(self, sample: int, deflection_rad: float, spring_torque_nm: float,
                 motor_velocity_rad_s: float, applied_motor_torque_nm: float,
                 motor_angle_rad: float | None = None,
                 link_angle_rad: float | None = None) -> str | None:
        """Check one measured state (sample ``sample``): the spring torque [N m]
        against the envelope (``spring_torque``) and the deflection [rad] against the
        motor velocity [rad/s, motor side], the motor torque [N m] applied over the
        period that ended at this sample and, when measured independently (not
        derived from the deflection), the motor and link angles [rad]
        (``sea_control.deflection_check``). An inconsistency latches zero torque or,
        with ``safety.deflection_check_reaction: warn``, is counted
        (``inconsistent_deflection``) and reported at WARN. Returns the latched
        fault (None: none)."""
        self.spring_torque(spring_torque_nm)
        check = self.deflection
        if check is None:
            return self.fault
        why = check.update(sample, deflection_rad, motor_velocity_rad_s,
                           applied_motor_torque_nm, motor_angle_rad, link_angle_rad)
        if why is not None:
            self.counts["inconsistent_deflection"] += 1
            # its own count below says an inconsistency while another fault is latched
            if self.safety.deflection_check_reaction == "latch" and self.latch(why, also=False):
                self._deflection_fault = True
            if not self._deflection_fault:
                self._unlatched_inconsistent += 1
        return self.fault

    def latch(self, reason: str, also: bool = True) -> bool:
        """Latch a fault: zero torque until ``reset``. True if it latched just now.

        A different fault found while one is latched (a bus-off while starved) holds
        nothing more, zero torque is already held, but it is not swallowed: with
        ``also`` it joins ``also`` (counted in ``faults_latched``, said by the caller
        as ``latest``, reported beside the first, cleared by the same reset). False
        then, as for a repeat of a latched fault."""
        first = self.fault is None
        if first:
            self.fault = reason
        elif not also or reason == self.fault or reason in self.also \
                or len(self.also) >= MAX_ALSO:
            return False
        else:
            self.also.append(reason)
        self.latest = reason
        self.counts["faults_latched"] += 1
        return first

    def reset(self, spring_torque_nm: float | None = None) -> tuple[bool, str]:
        """Clear a latched fault (a reset_fault service); refused while the spring
        torque [N m] last measured is outside the envelope."""
        if self.fault is None:
            return True, "no fault latched"
        if spring_torque_nm is not None and self.envelope.fault is not None \
                and not self.envelope.reset(spring_torque_nm):
            return False, (f"not reset: spring torque {spring_torque_nm:+.2f} N m outside "
                           f"the envelope +-{self.envelope.limit_nm:g} N m")
        check = self.deflection
        if check is not None and check.inconsistent is not None \
                and self.safety.deflection_check_reaction == "latch":
            return False, f"not reset: {check.inconsistent}"
        if check is not None and self._deflection_fault and not check.settled:
            return False, ("not reset: the deflection not yet judged consistent over a "
                           f"full window ({check.window} periods of states)")
        self._deflection_fault = False
        self.envelope.fault = None
        self.starved.reset()
        reason = "; ".join([self.fault] + self.also)
        self.fault, self.also = None, []
        return True, f"fault cleared (was: {reason})"

    # -- reporting ---------------------------------------------------------------------------
    def faults(self) -> list[str]:
        """Every safety bound crossed since start, one line each (empty: none)."""
        c, out = self.counts, []
        if c["watchdog_trips"]:
            out.append(f"command watchdog tripped {c['watchdog_trips']}x "
                       f"({c['watchdog_periods']} zero-torque periods)")
        if self.fault:
            out.append(self.fault)
        out += [f"{f} (while latched)" for f in self.also]
        if c["timing_losses"]:
            out.append(f"timing lost {c['timing_losses']}x (on-time share below "
                       f"{self.on_time.min_share:g} over {self.on_time.window} periods)")
        if self._unlatched_inconsistent:
            out.append(f"deflection sensor inconsistent in {self._unlatched_inconsistent} "
                       "states (" + ("warned, not latched" if
                                     self.safety.deflection_check_reaction == "warn"
                                     else "another fault latched first") + ")")
        if self.other_writers:
            out.append("commands from other writers ignored: " + ", ".join(
                f"{w} ({n})" for w, n in sorted(self.other_writers.items())))
        return out

    def health(self, window: dict[str, int]) -> list[tuple[Level, str]]:
        """What the guard has to say over a diagnostics window (``window``: its counts
        since the previous report, see ``since``), most severe first: ERROR for a
        latched fault, a watchdog trip, another writer, a deflection found
        inconsistent while another fault was latched; WARN for late or held
        commands above ``safety.degraded_late_share`` of the armed periods, rejected
        commands, not armed, a deflection found inconsistent (reaction warn). (Timing lost, ``on_time``, is the plant's to report: a
        CAN module's answer lands a period late by design whenever the bus is slower
        than the controller.)"""
        out: list[tuple[Level, str]] = []
        if self.fault is not None:
            also = "".join(f"; also {f}" for f in self.also)
            out.append((Level.ERROR, f"{self.fault}: zero torque (latched){also}"))
        if window.get("watchdog_trips") or (self.armed and self.watchdog.tripped):
            out.append((Level.ERROR, f"command watchdog: no valid command for "
                        f"{self.watchdog.timeout_s * 1e3:.1f} ms, zero torque "
                        f"({window.get('watchdog_periods', 0)} zero-torque periods)"))
        if window.get("other_writer_commands"):
            out.append((Level.ERROR, f"{window['other_writer_commands']} commands from "
                        f"other writers ignored ({', '.join(sorted(self.other_writers))}); "
                        f"following {self.owner!r}"))
        armed = window.get("armed_periods", 0)
        late = window.get("late_commands", 0) + window.get("held_commands", 0)
        if armed and late / armed > self.safety.degraded_late_share:
            out.append((Level.WARN, f"{late} of {armed} periods with a late or held command"))
        inconsistent = window.get("inconsistent_deflection", 0)
        if inconsistent and not self._deflection_fault:
            # warn; or latch with another fault latched first (a starved loop's stop):
            # the sensor is still said to be wrong, at the level its reaction has
            latest = self.deflection.inconsistent if self.deflection is not None else None
            warn = self.safety.deflection_check_reaction == "warn"
            out.append((Level.WARN if warn else Level.ERROR,
                        f"{inconsistent} states with the deflection sensor inconsistent"
                        + (f" ({latest})" if latest else "")
                        + ("; not latched (warn)" if warn else "")))
        rejected = window.get("nonfinite_commands", 0) + window.get("other_run_commands", 0)
        if rejected:
            out.append((Level.WARN, f"{rejected} commands rejected (non-finite or another run)"))
        if not self.running:
            out.append((Level.WARN, "stopped: zero torque, disabled"))
        elif not self.armed and self.fault is None:
            out.append((Level.WARN, "arming: no valid command answers state 0 yet (zero torque)"))
        out.sort(key=lambda lm: -lm[0])
        return out

    def since(self, previous: dict[str, int]) -> dict[str, int]:
        """The counts since ``previous`` (a copy of ``counts`` taken earlier)."""
        return {k: v - previous.get(k, 0) for k, v in self.counts.items()
                if v != previous.get(k, 0)}


def _deflection_keys(safety) -> tuple:
    """What ``DeflectionCheck`` is built from, of the ``safety`` section."""
    return (safety.deflection_check_window_s, safety.deflection_kinematic_tolerance_nm,
            safety.deflection_motor_side_tolerance_nm)
