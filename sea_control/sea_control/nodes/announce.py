"""What a node says about itself: one INFO line at start, a warning while an input
it needs is silent (the rule: ``sea_control.input_watch.InputSilence``).

    announce(node, clock_mode, inputs=[sub, ...], outputs=[pub, ...],
             **{"mode": "mpc_dob", "sample_time_s": 0.001})
    watch = watch_inputs(node, [state_sub, reference_sub])   # InputSilence by topic name
    ...  watch.heard(STATE_NAME) in the callback

Topic names are the resolved ones (namespace and remapping applied), so the line
says where the node really listens.
"""
from __future__ import annotations

from typing import Iterable


from sea_control.input_watch import InputSilence
from sea_control.nodes.timers import steady_timer

__all__ = ["start_line", "announce", "watch_inputs", "topic_names"]


def topic_names(endpoints: Iterable) -> list[str]:
    """The resolved topic names of publishers / subscriptions."""
    return [e.topic_name for e in endpoints]


def _value(v) -> str:
    if isinstance(v, bool):   # as ROS spells it (-p autostart:=false)
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def start_line(clock_mode: str | None, inputs: Iterable[str], outputs: Iterable[str],
               params: dict) -> str:
    """``clock realtime; in /state, /reference; out /command; mode mpc_dob, ...``."""
    parts = []
    if clock_mode:
        parts.append(f"clock {clock_mode}")
    inputs, outputs = list(inputs), list(outputs)
    parts.append("in " + (", ".join(inputs) if inputs else "-"))
    parts.append("out " + (", ".join(outputs) if outputs else "-"))
    if params:
        parts.append(", ".join(f"{k} {_value(v)}" for k, v in params.items()))
    return "; ".join(parts)


def announce(node, clock_mode: str | None, inputs=(), outputs=(), **params) -> str:
    """Log the node's one start line (INFO) and return it."""
    line = "started: " + start_line(clock_mode, topic_names(inputs), topic_names(outputs),
                                    params)
    node.get_logger().info(line)
    return line


def watch_inputs(node, inputs, *, started: bool = True, period_s: float = 0.25,
                 **options) -> InputSilence:
    """An InputSilence over the resolved names of ``inputs`` (subscriptions), polled
    every ``period_s`` by a timer of ``node`` that logs its warnings (WARN) and
    the inputs that came back (INFO). ``options`` go to InputSilence."""
    watch = InputSilence(topic_names(inputs), started=started, **options)
    log = node.get_logger()

    def poll() -> None:
        report = watch.check()
        if report.resumed:
            log.info(report.resumed)
        if report.warning:
            log.warn(report.warning)

    # the steady clock: a simulated /clock stops exactly when the inputs do
    steady_timer(node, period_s, poll)
    return watch
