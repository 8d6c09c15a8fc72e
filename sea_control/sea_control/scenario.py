"""Scenarios of Table III as data: reference, disturbances and plant variation.

A scenario file (``config/scenarios/s<name>.yaml``) has one key ``scenario``; see
``config/scenarios/s1.yaml``. Signals are pure functions of time, so the same
scenario drives the in-process run, the plant node and the reference node.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from sea_control.params import ConfigError, check_value, config_dir, load_section

__all__ = ["Signal", "Scenario", "load_scenario", "scenario_path", "list_scenarios",
           "load_scenario_param"]

_SIGNAL_KEYS = {
    "none": (),
    "step": ("amplitude_nm", "start_s"),
    "square": ("amplitude_nm", "period_s"),
    "sine": ("amplitude_nm", "frequency_hz"),
}
_NUMBER = {"type": float}


@dataclass(frozen=True)
class Signal:
    """A torque signal [N m] of time [s]: none, step (0 before start_s), square
    (+A for the first half period from t = 0, then -A) or sine A sin(2 pi f t)."""
    shape: str
    amplitude_nm: float = 0.0
    start_s: float = 0.0
    period_s: float = 1.0
    frequency_hz: float = 0.0

    def __call__(self, t: float) -> float:
        if self.shape == "none":
            return 0.0
        if self.shape == "step":
            return self.amplitude_nm if t >= self.start_s else 0.0
        if self.shape == "square":
            # round so that the edge at t = k T/2 falls on the sample, not a ulp off
            phase = round(t / self.period_s, 9) % 1.0
            return self.amplitude_nm if phase < 0.5 else -self.amplitude_nm
        return self.amplitude_nm * math.sin(2.0 * math.pi * self.frequency_hz * t)

    def value_if_constant(self, first_s: float, last_s: float) -> float | None:
        """The value the signal takes at every time from ``first_s`` to ``last_s`` [s]
        (closed), when it is one value there; else None. A step and a square change
        only at their edges, so equal values at both ends of a span shorter than half
        a square's period mean no edge in between; a sine is not constant."""
        if self.shape == "none":
            return 0.0
        if self.shape == "sine" or \
                (self.shape == "square" and last_s - first_s >= 0.5 * self.period_s):
            return None
        first = self(first_s)
        return first if self(last_s) == first else None

    def sample(self, times: np.ndarray) -> np.ndarray:
        """The signal at every time of ``times`` [s], equal to calling it at each.

        'none' and 'step' in one numpy expression (the same comparison as the
        call, so the same values); the others call it per time."""
        t = np.asarray(times, dtype=float)
        if self.shape == "none":
            return np.zeros(t.shape)
        if self.shape == "step":
            return np.where(t >= self.start_s, self.amplitude_nm, 0.0)
        return np.array([self(v) for v in t.ravel().tolist()]).reshape(t.shape)


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    reference: Signal             # desired spring torque [N m]
    link_disturbance: Signal      # D_l [N m]
    spring_disturbance: Signal    # D_s [N m]
    gravity: bool
    link_inertia_scale: float     # plant J_l / nominal J_l
    link_damping_scale: float     # plant B_l / nominal B_l
    source: str = ""

    def steps(self, dt: float) -> int:
        return int(round(self.duration_s / dt))


def _signal(raw, source: str, key: str) -> Signal:
    if not isinstance(raw, Mapping) or "shape" not in raw:
        raise ConfigError(f"{source}: missing key 'scenario.{key}.shape'")
    shape = raw["shape"]
    if shape not in _SIGNAL_KEYS:
        raise ConfigError(f"{source}: 'scenario.{key}.shape' = {shape!r} is not one of "
                          f"{', '.join(_SIGNAL_KEYS)}")
    needed = _SIGNAL_KEYS[shape]
    unknown = sorted(set(raw) - set(needed) - {"shape"})
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) "
                          f"{', '.join(f'scenario.{key}.{u}' for u in unknown)}")
    values = {}
    for name in needed:
        if name not in raw:
            raise ConfigError(f"{source}: missing key 'scenario.{key}.{name}' for a {shape}")
        meta = dict(_NUMBER, gt=0.0) if name in ("period_s", "frequency_hz") else \
            dict(_NUMBER, ge=0.0) if name == "start_s" else _NUMBER
        try:
            values[name] = check_value(f"scenario.{key}.{name}", raw[name], meta)
        except ValueError as err:
            raise ConfigError(f"{source}: {err}") from None
    return Signal(shape=shape, **values)


def load_scenario(path: Path | str) -> Scenario:
    """Load and validate a scenario file; errors name the file and key."""
    source = str(path)
    raw = load_section(path, "scenario")
    fields = {"name": {"type": str}, "description": {"type": str},
              "duration_s": dict(_NUMBER, gt=0.0), "gravity": {"type": bool},
              "link_inertia_scale": dict(_NUMBER, gt=0.0),
              "link_damping_scale": dict(_NUMBER, gt=0.0)}
    signals = ("reference", "link_disturbance", "spring_disturbance")
    unknown = sorted(set(raw) - set(fields) - set(signals))
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join('scenario.' + u for u in unknown)}")
    values = {}
    for name, meta in fields.items():
        if name not in raw:
            raise ConfigError(f"{source}: missing key 'scenario.{name}'")
        try:
            values[name] = check_value(f"scenario.{name}", raw[name], meta)
        except ValueError as err:
            raise ConfigError(f"{source}: {err}") from None
    for name in signals:
        if name not in raw:
            raise ConfigError(f"{source}: missing key 'scenario.{name}'")
        values[name] = _signal(raw[name], source, name)
    return Scenario(source=source, **values)


def scenario_path(name: str) -> Path:
    """config/scenarios/s<name>.yaml for a Table III row name such as '5.2', else
    config/scenarios/<name>.yaml for another shipped scenario ('check_1nm')."""
    folder = config_dir() / "scenarios"
    for path in (folder / f"s{name}.yaml", folder / f"{name}.yaml"):
        if path.is_file():
            return path
    others = sorted(p.stem for p in folder.glob("*.yaml")
                    if p.stem[1:] not in list_scenarios())
    raise ConfigError(f"no scenario {name!r} in {folder}; Table III rows: "
                      f"{', '.join(list_scenarios())}; others: {', '.join(others)}; "
                      f"or a path to a scenario .yaml")


def list_scenarios() -> list[str]:
    """Table III row names present under config/scenarios, in table order."""
    names = [p.stem[1:] for p in (config_dir() / "scenarios").glob("s*.yaml")]
    return sorted(names, key=lambda n: tuple(int(x) for x in n.split(".")))


def load_scenario_param(value: str) -> Scenario:
    """A Table III row name ('5.2') or a path to a scenario YAML file."""
    path = Path(value)
    return load_scenario(path if path.suffix in (".yaml", ".yml") else scenario_path(value))
