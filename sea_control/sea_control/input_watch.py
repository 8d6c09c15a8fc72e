"""The "has not arrived for a second" rule: which inputs a node needs are silent.

A node that waits for an input it needs says so: a throttled warning while the
input has not arrived for ``after_s`` (1 s), from the start of watching if it
never came, else from its last message; and one line when it is back. The rule
is plain Python (no rclpy), so it is tested without ROS; the nodes feed it from
their callbacks (:meth:`InputSilence.heard`: one clock read and one store, cheap
enough for a 1 kHz callback) and poll it from a timer
(``sea_control.nodes.announce.watch_inputs``).

    watch = InputSilence(["/state", "/reference"])
    watch.heard("/state")            # in the subscription callback
    report = watch.check()           # in a timer: what to log now, if anything
    if report.warning: log.warn(report.warning)
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Iterable

__all__ = ["InputSilence", "SilenceReport", "DEFAULT_AFTER_S", "DEFAULT_REPEAT_S"]

DEFAULT_AFTER_S = 1.0    # an input silent this long is worth a warning [s]
DEFAULT_REPEAT_S = 5.0   # while it stays silent, the warning again this often [s]


@dataclass(frozen=True)
class SilenceReport:
    """What to log now: ``warning`` (inputs silent for ``after_s`` or longer, one
    line) and ``resumed`` (inputs back after a warning, one line); None: nothing."""
    warning: str | None = None
    resumed: str | None = None
    silent: tuple[str, ...] = ()


class InputSilence:
    """Tracks when each needed input last arrived.

    Parameters
    ----------
    names : iterable of str
        The inputs (topic names: they appear in the messages as given).
    after_s : float
        An input silent for at least this long is reported [s, > 0].
    repeat_s : float
        While any input stays silent, the warning is repeated at most this often [s, > 0].
    clock : callable
        Monotonic clock [s] (injectable for tests).
    started : bool
        Watch from now on; False: nothing is reported until :meth:`start`
        (a node that needs its inputs only once a run is under way).
    """

    def __init__(self, names: Iterable[str], after_s: float = DEFAULT_AFTER_S,
                 repeat_s: float = DEFAULT_REPEAT_S, clock: Callable[[], float] = time.monotonic,
                 started: bool = True):
        for label, value in (("after_s", after_s), ("repeat_s", repeat_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"InputSilence: {label} must be a finite number > 0, "
                                 f"got {value!r}")
        self.names = tuple(names)
        if not self.names or len(set(self.names)) != len(self.names):
            raise ValueError(f"InputSilence: give distinct input names, got {self.names!r}")
        self.after_s, self.repeat_s = float(after_s), float(repeat_s)
        self._clock = clock
        self._last: dict[str, float | None] = dict.fromkeys(self.names)
        self._needed = dict.fromkeys(self.names, True)
        self._reported: set[str] = set()   # warned about and not back since
        self._warned_at = -math.inf
        self._since: float | None = None
        if started:
            self.start()

    # -- fed by the node ----------------------------------------------------------
    def heard(self, name: str) -> None:
        """``name`` arrived now (call from its subscription callback)."""
        self._last[name] = self._clock()

    def need(self, name: str, needed: bool = True) -> None:
        """Whether ``name`` is needed now (the controller needs the DOB's estimate in
        a DOB mode only); an input not needed is never reported."""
        if name not in self._needed:
            raise KeyError(f"InputSilence: unknown input {name!r} (known: "
                           f"{', '.join(self.names)})")
        self._needed[name] = bool(needed)
        if not needed:
            self._reported.discard(name)

    def start(self) -> None:
        """Watch from now on (again): silence counts from now for inputs not yet heard."""
        self._since = self._clock()
        self._last = dict.fromkeys(self.names)
        self._reported.clear()
        self._warned_at = -math.inf

    def stop(self) -> None:
        """Report nothing until :meth:`start` (the run ended, the node is inactive)."""
        self._since = None
        self._reported.clear()

    @property
    def watching(self) -> bool:
        return self._since is not None

    # -- polled by the node ----------------------------------------------------------
    def silent_for(self, name: str, now: float | None = None) -> float:
        """How long ``name`` has not arrived [s] (since the start if it never did);
        0 while not watching."""
        if self._since is None:
            return 0.0
        now = self._clock() if now is None else now
        last = self._last[name]
        return now - (self._since if last is None else last)

    def check(self, now: float | None = None) -> SilenceReport:
        """What to log now. The warning names every needed input silent for at least
        ``after_s``, how long, and whether any message came at all; it is given at
        most every ``repeat_s`` while the silence lasts (and at once when another
        input falls silent). ``resumed`` names the inputs back since their warning."""
        if self._since is None:
            return SilenceReport()
        now = self._clock() if now is None else now
        silent = [n for n in self.names
                  if self._needed[n] and self.silent_for(n, now) >= self.after_s]
        back = sorted(self._reported - set(silent), key=self.names.index)
        self._reported -= set(back)
        resumed = ("back: " + ", ".join(back)) if back else None
        warning = None
        new = set(silent) - self._reported
        if silent and (new or now - self._warned_at >= self.repeat_s):
            parts = []
            for n in silent:
                never = self._last[n] is None
                parts.append(f"{n} for {self.silent_for(n, now):.1f} s"
                             + (" (none yet)" if never else ""))
            warning = "waiting for input: nothing on " + "; ".join(parts)
            self._warned_at = now
            self._reported |= set(silent)
        return SilenceReport(warning, resumed, tuple(silent))
