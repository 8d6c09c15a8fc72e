"""The ``sea_run`` metadata that makes a recording self-describing.

Keys (all strings, as MCAP metadata requires):

``scenario``, ``mode``
    Table III row name (e.g. ``"5.2"``) and controller mode (e.g. ``"mpc_dob"``).
``parameters``
    The full YAML text of the stack parameter file the run used (``config/sea.yaml``
    or the ``--params-file`` given; for files layered in order, one file's text
    merged from them, ``sea_control.params.merged_parameters``), so a recording can
    be re-run offline with exactly its parameters.
``parameters_file``
    Where that text was read from (informative only; layered files joined by
    `` + ``).
``git_revision``
    ``git rev-parse HEAD`` of the source tree, with ``-dirty`` if it had local
    changes; ``unknown`` outside a git checkout.
``created_utc``, ``recorder``
    When and by what the file was written.
"""
from __future__ import annotations

import datetime
import subprocess
from pathlib import Path
from typing import Mapping, Sequence

import yaml

from sea_control.params import (ConfigError, StackConfig, config_dir, load_stack_config,
                                merged_parameters, parse_yaml)

__all__ = ["run_metadata", "git_revision", "config_from_metadata", "upgrade_parameters"]


def git_revision(start: Path | None = None) -> str:
    """HEAD of the git checkout holding ``start`` (default: this package), or 'unknown'."""
    where = Path(start or __file__).resolve()
    where = where if where.is_dir() else where.parent
    try:
        head = subprocess.run(["git", "-C", str(where), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(where), "status", "--porcelain",
                                "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "") if head else "unknown"


def run_metadata(scenario: str, mode: str,
                 parameters_file: Path | str | Sequence[Path | str] | None = None,
                 recorder: str = "sea_control") -> dict[str, str]:
    """The ``sea_run`` record for a run of ``scenario`` under ``mode``.

    ``parameters_file``: a file, or files layered in order (their merged text is
    stored); default ``config/sea.yaml`` (:func:`config_dir`). A file that cannot
    be read is recorded as an empty text, not an error: the recording itself
    matters more than its description.
    """
    files = [parameters_file] if isinstance(parameters_file, (str, Path)) \
        else list(parameters_file or ())
    paths = [Path(f) for f in files if f] or [config_dir() / "sea.yaml"]
    try:
        text = paths[0].read_text() if len(paths) == 1 else merged_parameters(paths)
    except (OSError, ConfigError):
        text = ""
    return {
        "scenario": str(scenario),
        "mode": str(mode),
        "parameters": text,
        "parameters_file": " + ".join(map(str, paths)),
        "git_revision": git_revision(),
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "recorder": recorder,
    }


def config_from_metadata(meta: Mapping[str, str], source: str) -> StackConfig:
    """The StackConfig a recording was made with, parsed from its ``parameters`` text.

    Raises
    ------
    ConfigError
        If the recording holds no parameters or they do not validate.
    """
    import tempfile
    text = meta.get("parameters", "")
    if not text.strip():
        raise ConfigError(f"{source}: the recording holds no parameters (sea_run.parameters); "
                          "pass --config")
    text = upgrade_parameters(text, f"{source} (sea_run.parameters)")
    # load_stack_config validates a file; a temporary copy keeps one validation path.
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=True) as tmp:
        tmp.write(text)
        tmp.flush()
        try:
            return load_stack_config(tmp.name)
        except ConfigError as err:
            raise ConfigError(f"{source} (sea_run.parameters): "
                              f"{str(err).split(': ', 1)[-1]}") from None


# Keys that left `plant` for `simulator` when the nominal model was split from what only
# the simulated plant reads.
_MOVED_TO_SIMULATOR = ("link_length", "link_mass", "gravity", "integration_substeps")


def upgrade_parameters(text: str, source: str) -> str:
    """Parameters written by an earlier schema, as today's schema spells the same run:
    the simulator-only keys move from ``plant`` to ``simulator``; ``dob.form`` is
    ``previous_torque`` and ``mpc.sample_time_s`` the control period, the only
    discretisation and MPC rate that existed before those keys, and
    ``safety.stop_watchdog_trips`` 0 (no starvation stop), ``safety.timing_recover_s``
    the timing window (the only recovery there was) and
    ``safety.dob_ramp_in_s`` 0 (the DOB's compensation entered at once, and the
    law took up the last one when it was dropped) and
    ``safety.dob_standby`` false (a stale estimate dropped the DOB), the deflection
    check off (``safety.deflection_*_tolerance_nm`` 0) and, beside the other setpoint
    keys, ``safety.setpoint_start_ramp_s`` one period (there was no start ramp; a
    scenario's run, which a recording replays, never reads it). A file that has them
    is returned unchanged, so a recording is never re-read with other values."""
    doc = parse_yaml(text, source)
    try:
        params = next(iter(doc.values()))["ros__parameters"]
    except (AttributeError, KeyError, StopIteration, TypeError):
        return text  # not a parameter file: load_stack_config says what is wrong
    changed = False
    plant = params.get("plant")
    if isinstance(plant, dict) and "simulator" not in params \
            and any(k in plant for k in _MOVED_TO_SIMULATOR):
        params["simulator"] = {k: plant.pop(k) for k in _MOVED_TO_SIMULATOR if k in plant}
        changed = True
    dob = params.get("dob")
    if isinstance(dob, dict) and "form" not in dob:
        dob["form"] = "previous_torque"
        changed = True
    mpc = params.get("mpc")
    if isinstance(mpc, dict) and "sample_time_s" not in mpc and "sample_time_s" in params:
        mpc["sample_time_s"] = params["sample_time_s"]
        changed = True
    safety = params.get("safety")
    if isinstance(safety, dict) and "stop_watchdog_trips" not in safety:
        safety["stop_watchdog_trips"] = 0  # the starvation stop did not exist: never
        safety.setdefault("stop_window_s", 1.0)
        changed = True
    if isinstance(safety, dict) and "late_command" not in safety:
        safety["late_command"] = "hold"  # the only behaviour before the key
        changed = True
    if isinstance(safety, dict) and "dob_standby" not in safety:
        safety["dob_standby"] = False  # a stale estimate dropped the DOB
        changed = True
    if isinstance(safety, dict) and "dob_ramp_in_s" not in safety:
        safety["dob_ramp_in_s"] = 0.0  # the compensation entered at once
        changed = True
    if isinstance(safety, dict) and "deflection_check_reaction" not in safety:
        # the deflection was not checked: both checks off
        safety.setdefault("deflection_check_window_s", params.get("sample_time_s", 0.02))
        safety.setdefault("deflection_kinematic_tolerance_nm", 0.0)
        safety.setdefault("deflection_motor_side_tolerance_nm", 0.0)
        safety["deflection_check_reaction"] = "latch"
        changed = True
    if isinstance(safety, dict) and "setpoint_timeout_s" in safety \
            and "setpoint_start_ramp_s" not in safety and "sample_time_s" in params:
        safety["setpoint_start_ramp_s"] = params["sample_time_s"]   # the shortest there is
        changed = True
    if isinstance(safety, dict) and "timing_recover_s" not in safety \
            and "timing_window_s" in safety:
        safety["timing_recover_s"] = safety["timing_window_s"]  # it was one window
        changed = True
    return yaml.safe_dump(doc, sort_keys=False) if changed else text

