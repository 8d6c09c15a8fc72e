"""Excitation signals on the motor torque for identification, as data.

An excitation file (``config/scenarios/excitation_*.yaml``) has one key
``excitation``; see ``config/scenarios/excitation_multisine.yaml``. Every number is
checked by the parameter schema's own rule (``sea_control.params.check_value``),
with finite bounds, and a bad file raises ConfigError naming the file and key.

Signals (``amplitude_nm`` is the peak motor torque, motor side):

- ``multisine``: ``lines`` sines on the grid k f_min_hz, log-spaced from f_min_hz
  to f_max_hz, seeded random phases, scaled to the peak. Periodic in 1 / f_min_hz,
  so a whole number of periods gives leakage-free spectra.
- ``prbs``: a maximum-length binary sequence +-A, clocked at the fastest sample
  rate whose band (about 0.4 of the clock) still reaches f_max_hz; the register is
  long enough that one sequence lasts at least 1 / f_min_hz.
- ``chirp``: a logarithmic sweep from f_min_hz to f_max_hz over the duration.

``ramp_s`` fades the signal in and out linearly, so the motor torque does not
step at the start or the end. The identification fits whatever torque was
applied, so the shape only decides how well each frequency is seen.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sea_control.params import ConfigError, check_value, config_dir, load_section

__all__ = ["Excitation", "load_excitation", "excitation_path", "SIGNALS"]

SIGNALS = ("multisine", "prbs", "chirp")

# key -> the schema metadata check_value reads (bounds: a SEA from a finger joint
# to a leg, records from a second to an hour)
_FIELDS = {
    "name": dict(type=str, description="name of the excitation"),
    "description": dict(type=str, description="what it is for"),
    "signal": dict(type=str, description="signal shape", choices=SIGNALS),
    "amplitude_nm": dict(type=float, unit="N m", description="peak motor torque", gt=0.0,
                         le=1000.0),
    "f_min_hz": dict(type=float, unit="Hz", description="lowest excited frequency",
                     ge=0.01, le=1e4),
    "f_max_hz": dict(type=float, unit="Hz", description="highest excited frequency "
                     "(below Nyquist)", ge=0.01, le=1e4),
    "duration_s": dict(type=float, unit="s", description="length of the record", ge=1.0,
                       le=3600.0),
    "lines": dict(type=int, description="number of sines (a multisine's only)", ge=1,
                  le=2000),
    "ramp_s": dict(type=float, unit="s", description="linear fade-in and fade-out", ge=0.0,
                   le=60.0),
    "seed": dict(type=int, description="seed of the phases / PRBS register", ge=0,
                 le=2**31 - 1),
}

# maximum-length LFSR taps (Fibonacci, bits numbered from 1) for registers of 5..20 bits
_PRBS_TAPS = {5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5), 10: (10, 7),
              11: (11, 9), 12: (12, 11, 10, 4), 13: (13, 12, 11, 8), 14: (14, 13, 12, 2),
              15: (15, 14), 16: (16, 15, 13, 4), 17: (17, 14), 18: (18, 11), 19: (19, 18, 17, 14),
              20: (20, 17)}
# a PRBS clocked at f_c has 3 dB less power than at DC at about 0.44 f_c
_PRBS_BAND = 0.4


@dataclass(frozen=True)
class Excitation:
    """A motor-torque excitation [N m] of time [s]; see the module docstring."""
    name: str
    description: str
    signal: str
    amplitude_nm: float
    f_min_hz: float
    f_max_hz: float
    duration_s: float
    lines: int
    ramp_s: float
    seed: int
    source: str = ""

    def steps(self, dt: float) -> int:
        return int(round(self.duration_s / dt))

    def check_sample_time(self, dt: float) -> None:
        """f_max_hz below Nyquist and the ramps inside the record, else ConfigError."""
        where = self.source or "excitation"
        if self.f_max_hz >= 0.5 / dt:
            raise ConfigError(f"{where}: 'excitation.f_max_hz' = {self.f_max_hz!r} Hz must be "
                              f"below the Nyquist frequency 0.5 / 'sample_time_s' = "
                              f"{0.5 / dt:g} Hz")
        if 2.0 * self.ramp_s >= self.duration_s:
            raise ConfigError(f"{where}: 'excitation.ramp_s' = {self.ramp_s!r} s leaves nothing "
                              f"of 'excitation.duration_s' = {self.duration_s!r} s")

    def samples(self, dt: float) -> np.ndarray:
        """The torque held over [k dt, (k+1) dt) for every sample k of the record [N m]."""
        self.check_sample_time(dt)
        n = self.steps(dt)
        t = np.arange(n) * dt
        if self.signal == "multisine":
            u = self._multisine(t)
        elif self.signal == "prbs":
            u = self._prbs(n, dt)
        else:
            u = self._chirp(t)
        if self.ramp_s > 0.0:
            u = u * np.clip(np.minimum(t, self.duration_s - dt - t) / self.ramp_s, 0.0, 1.0)
        return u

    def frequencies_hz(self) -> np.ndarray:
        """Multisine: the excited lines [Hz] (multiples of f_min_hz)."""
        grid = np.unique(np.round(np.geomspace(1.0, self.f_max_hz / self.f_min_hz,
                                               self.lines)))
        return grid * self.f_min_hz

    def _multisine(self, t: np.ndarray) -> np.ndarray:
        f = self.frequencies_hz()
        phases = np.random.default_rng(self.seed).uniform(0.0, 2.0 * math.pi, len(f))
        u = np.zeros_like(t)
        for fi, ph in zip(f, phases):
            u += np.sin(2.0 * math.pi * fi * t + ph)
        return self.amplitude_nm * u / np.max(np.abs(u))

    def _prbs(self, n: int, dt: float) -> np.ndarray:
        hold = max(1, int(math.floor(_PRBS_BAND / (self.f_max_hz * dt))))
        clock_s = hold * dt
        bits = next((b for b in sorted(_PRBS_TAPS)
                     if (2**b - 1) * clock_s * self.f_min_hz >= 1.0), max(_PRBS_TAPS))
        taps = _PRBS_TAPS[bits]
        state = (self.seed % (2**bits - 1)) + 1   # any non-zero register
        chips = np.empty(-(-n // hold))
        for i in range(len(chips)):
            chips[i] = 1.0 if state & 1 else -1.0
            fb = 0
            for tap in taps:
                fb ^= (state >> (tap - 1)) & 1
            state = ((state << 1) | fb) & (2**bits - 1)
        return self.amplitude_nm * np.repeat(chips, hold)[:n]

    def _chirp(self, t: np.ndarray) -> np.ndarray:
        ratio = self.f_max_hz / self.f_min_hz
        rate = math.log(ratio) / self.duration_s
        phase = 2.0 * math.pi * self.f_min_hz * (np.exp(rate * t) - 1.0) / rate
        return self.amplitude_nm * np.sin(phase)


def load_excitation(path: Path | str) -> Excitation:
    """Load and check an excitation file; errors name the file and the key."""
    source = str(path)
    raw = load_section(path, "excitation")
    unknown = sorted(set(raw) - set(_FIELDS))
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) "
                          f"{', '.join('excitation.' + u for u in unknown)}")
    signal_kind = raw.get("signal")
    if signal_kind in SIGNALS and signal_kind != "multisine" and "lines" in raw:
        raise ConfigError(f"{source}: 'excitation.lines' is for a multisine only, not a "
                          f"{signal_kind!r}")
    values = {"lines": 1}
    for name, meta in _FIELDS.items():
        if name == "lines" and signal_kind != "multisine":
            continue
        if name not in raw:
            raise ConfigError(f"{source}: missing key 'excitation.{name}' ({meta['description']})")
        try:
            values[name] = check_value(f"excitation.{name}", raw[name], meta)
        except ValueError as err:
            raise ConfigError(f"{source}: {err}") from None
    if values["f_min_hz"] >= values["f_max_hz"]:
        raise ConfigError(f"{source}: 'excitation.f_min_hz' = {values['f_min_hz']!r} Hz must be "
                          f"below 'excitation.f_max_hz' = {values['f_max_hz']!r} Hz")
    if values["duration_s"] * values["f_min_hz"] < 1.0:
        raise ConfigError(f"{source}: 'excitation.duration_s' = {values['duration_s']!r} s is "
                          f"shorter than one period of 'excitation.f_min_hz' = "
                          f"{values['f_min_hz']!r} Hz")
    return Excitation(source=source, **values)


def excitation_path(name: str) -> Path:
    """config/scenarios/excitation_<name>.yaml, or ``name`` itself if it is a YAML path."""
    path = Path(name)
    if path.suffix in (".yaml", ".yml"):
        return path
    path = config_dir() / "scenarios" / f"excitation_{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem.removeprefix("excitation_")
                       for p in (config_dir() / "scenarios").glob("excitation_*.yaml"))
        raise ConfigError(f"no excitation {name!r} (looked for {path}); known: "
                          f"{', '.join(known) or 'none'}")
    return path
