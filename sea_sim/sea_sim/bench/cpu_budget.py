"""Where a real-time period's CPU goes: the arithmetic of ``bench_ros``'s
``cpu_us_per_period`` and ``cpu_breakdown_us_per_period`` (plain Python, no rclpy).

Input: bringup's ``cpu_window`` (the CPU time of every process of the graph and of
each of its threads, read from /proc when the plant armed and when its run was
done: ``sea_control.processes.cpu_snapshot`` / ``window_cpu``). Per period:

- ``total``: CPU of every process of the graph over the window / the periods in it;
- ``middleware_threads``: the processes' non-main threads (Fast DDS's receive,
  event and shared-memory threads, and any other), listed by thread name;
- ``main_thread``: the executor thread: rclpy's executor and wait sets, the
  callbacks, the runner's loop, the core's steps, serialisation; split into
  - ``compute``: the core's step calls (plant step, DOB step, controller step) as
    they cost in-process (``sea_sim.sim.inprocess.simulate`` of the same scenario
    and mode, CPU time per sample in the bench's process);
  - ``serialisation``: ``codec_us`` (per message type, measured in the bench's
    process) times the messages each period publishes and takes
    (``messages_per_period``);
  - ``main_thread_other``: the rest (executor, wait sets, callback dispatch,
    guard and loop bookkeeping, message construction beyond the codec).

``compute + serialisation + main_thread_other + middleware_threads = total``
(each rounded to 0.1 us: the sum within rounding).
"""
from __future__ import annotations

import math

__all__ = ["WIRING_MESSAGES", "messages_per_period", "serialisation_us", "per_period",
           "breakdown", "median_run", "profile_top", "NOTES"]

# per wiring: messages published and taken per period, per type (a DOB mode; the
# recorder not started). The state goes to the DOB, the controller and the
# reference node (not with --reference-from-plant: the plant publishes the
# reference itself, so the reference is still one message, published in the plant).
_PLAIN = {"publish": {"ActuatorState": 1, "ForceReference": 1, "DisturbanceEstimate": 1,
                      "MotorTorqueCommand": 1},
          "take": {"ActuatorState": 3, "ForceReference": 1, "DisturbanceEstimate": 1,
                   "MotorTorqueCommand": 1}}
# with local delivery (sea_control.nodes.intra, SEA_INTRA=on) a one-process wiring
# moves its messages as objects: nothing to serialise while no outside subscriber
# (recorder, tool) is matched
_LOCAL = {"publish": {}, "take": {}}
ONE_PROCESS_WIRINGS = ("composed", "robot")
WIRING_MESSAGES = {
    "separate": _PLAIN, "composed": _PLAIN, "robot": _PLAIN, "robot_reference_outside": _PLAIN,
    "separate_reference_from_plant": {
        "publish": dict(_PLAIN["publish"]),
        "take": {**_PLAIN["take"], "ActuatorState": 2}},
}

NOTES = {
    "window": "CPU time read from /proc/<pid>/stat and /proc/<pid>/task/<tid>/stat "
              "(utime + stime) when the plant armed and when its run was done; periods "
              "= the window's wall time / the sample time; resolution one clock tick "
              "(1/SC_CLK_TCK, 10 ms here) per thread over the window (over 10 s: 1 us "
              "per period)",
    "compute": "the core's steps (plant, DOB, controller) as they cost in-process: CPU "
               "time per sample of sea_sim.sim.inprocess.simulate of the same scenario, "
               "mode and duration in the bench's process, less a 20-sample run's (the "
               "set-up); not measured in the nodes",
    "serialisation": "estimated: codec_us (typed serialise per publish, typed deserialise "
                     "per take; with --wire raw: raw encode and take) x the messages per "
                     "period of messages_per_period (JointState at 100 Hz and diagnostics "
                     "at 1 Hz left out)",
    "main_thread_other": "the main thread less compute and serialisation: rclpy's "
                         "executor and wait sets, callback dispatch, the runner's loop, "
                         "the guard and the control loop's bookkeeping",
    "middleware_threads": "every non-main thread (Fast DDS's), by thread name (comm) with "
                          "numbers as N; '(ended)': threads that ended in the window; a "
                          "thread the middleware did not name carries its process's name; "
                          "processes.<p>.middleware_threads_each: each thread, largest first",
}


def messages_per_period(wiring: str, intra: str = "off") -> dict:
    """{"publish": {type: n}, "take": {type: n}} serialised per period for ``wiring``
    (``intra``: local delivery on or off in the graph's processes)."""
    if intra == "on" and wiring in ONE_PROCESS_WIRINGS:
        return _LOCAL
    return WIRING_MESSAGES.get(wiring, _PLAIN)


def serialisation_us(codec_us: dict, messages: dict, wire: str = "typed") -> float:
    """CPU [us] per period of turning messages into bytes and back: per type the
    publishes x the serialise cost plus the takes x the deserialise cost."""
    ser, de = (("raw_encode_us", "raw_take_us") if wire == "raw"
               else ("typed_serialize_us", "typed_deserialize_us"))
    total = 0.0
    for kind, key in (("publish", ser), ("take", de)):
        for cls, n in messages.get(kind, {}).items():
            total += n * codec_us[cls][key]
    return total


def per_period(window: dict) -> dict:
    """bringup's ``cpu_window`` as CPU [us] per period: {"periods", "total",
    "main_thread", "middleware_threads", "threads" {name: us}, "processes" {label:
    {"total", "main_thread", "middleware_threads", "threads" (how many, alive at the end),
    "middleware_threads_each" [us of each that ran, largest first]}}}; {} when the
    window has none."""
    periods = window.get("periods") or 0
    procs = window.get("processes") or {}
    if periods <= 0 or not procs:
        return {}
    us = 1e6 / periods
    threads: dict = {}
    for p in procs.values():
        for name, s in p["threads_s"].items():
            threads[name] = threads.get(name, 0.0) + s * us
    return {
        "periods": periods,
        "total": sum(p["cpu_s"] for p in procs.values()) * us,
        "main_thread": sum(p["main_thread_s"] for p in procs.values()) * us,
        "middleware_threads": sum(p["other_threads_s"] for p in procs.values()) * us,
        "threads": dict(sorted(threads.items(), key=lambda kv: -kv[1])),
        "processes": {label: {"total": p["cpu_s"] * us, "main_thread": p["main_thread_s"] * us,
                              "middleware_threads": p["other_threads_s"] * us,
                              "threads": 1 + len(p.get("other_threads_each_s", [])),
                              "middleware_threads_each": [
                                  s * us for s in p.get("other_threads_each_s", []) if s > 0]}
                      for label, p in procs.items()},
    }


def _r(x: float) -> float:
    return round(float(x), 1)


def breakdown(pp: dict, compute_us: float, serialisation: float) -> dict:
    """The breakdown of one run's ``per_period`` figures [us per period], rounded to
    0.1 us; ``main_thread_other`` may come out negative when the in-process and
    codec estimates exceed what the main threads used (then they overstate)."""
    other = pp["main_thread"] - compute_us - serialisation
    return {"total": _r(pp["total"]), "compute": _r(compute_us),
            "serialisation": _r(serialisation), "main_thread_other": _r(other),
            "main_thread": _r(pp["main_thread"]),
            "middleware_threads": _r(pp["middleware_threads"]),
            "middleware_threads_by_name": {k: _r(v) for k, v in pp["threads"].items()},
            "processes": {label: {k: [_r(x) for x in v] if isinstance(v, list) else
                                  v if isinstance(v, int) else _r(v) for k, v in p.items()}
                          for label, p in pp["processes"].items()}}


def median_run(values: list) -> int | None:
    """Index of the run whose value is the (lower) median of the finite ones."""
    finite = [(v, i) for i, v in enumerate(values) if v is not None and math.isfinite(v)]
    if not finite:
        return None
    finite.sort()
    return finite[(len(finite) - 1) // 2][1]


def profile_top(raw: str, n: int = 10) -> list:
    """The ``n`` functions with the most own time in py-spy's raw (collapsed-stack)
    output: lines "frame;frame;...;leaf count"; the leaf is where the sample was.
    [[function, share of the samples], ...] best first; [] when there are none."""
    own: dict = {}
    total = 0
    for line in raw.splitlines():
        stack, _, count = line.rstrip().rpartition(" ")
        if not stack or not count.isdigit():
            continue
        leaf = stack.rsplit(";", 1)[-1].strip()
        own[leaf] = own.get(leaf, 0) + int(count)
        total += int(count)
    if not total:
        return []
    best = sorted(own.items(), key=lambda kv: -kv[1])[:n]
    return [[name, round(c / total, 4)] for name, c in best]
