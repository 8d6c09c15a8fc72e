"""The controller's and the DOB's parameter services (nodes/parameter_service.py):
a set request is prepared (the stability gate judged, the laws built) on the
services' own thread, and applied on the thread that spins the node; the answers
are rclpy's; a request the node's executor never takes is refused and never
applied."""
import os
import threading
import time

import pytest

if not os.environ.get("SEA_ENV"):
    pytest.skip("ROS env not sourced (use scripts/run.sh or make test)", allow_module_level=True)

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

from sea_control.analysis import stability  # noqa: E402
from sea_control.nodes import parameter_service  # noqa: E402
from sea_control.nodes.controller_node import ControllerNode  # noqa: E402
from sea_control.nodes.dob_node import DobNode  # noqa: E402

pytestmark = pytest.mark.ros


class Spied:
    """The threads on which the gate judged a loop."""

    def __init__(self, monkeypatch):
        self.judged = []
        judge = stability.judge

        def spy_judge(*args, **kwargs):
            self.judged.append(threading.get_native_id())
            return judge(*args, **kwargs)
        monkeypatch.setattr(stability, "judge", spy_judge)


def _client(ex, nodes, name, ns):
    import rclpy
    io = rclpy.create_node(f"io_{name}", namespace=ns)
    nodes.append(io)
    ex.add_node(io)
    cli = AsyncParameterClient(io, name)
    deadline = time.monotonic() + 20
    while not cli.services_are_ready():
        assert time.monotonic() < deadline, "the parameter services never appeared"
        ex.spin_once(timeout_sec=0.05)
    return cli


def _call(ex, future, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while not future.done():
        assert time.monotonic() < deadline, "no answer"
        ex.spin_once(timeout_sec=0.01)
    return future.result()


def test_a_change_is_judged_off_the_executor_thread_and_applied_on_it(ros, monkeypatch):
    ex, nodes = ros
    ns = f"/param_srv_{os.getpid()}"
    ctl = ControllerNode(namespace=ns, parameter_overrides=[Parameter("mode", value="mpc_dob")])
    nodes.append(ctl)
    ex.add_node(ctl)
    spy = Spied(monkeypatch)
    applied = []
    reconfigure = ctl.loop.reconfigure
    monkeypatch.setattr(ctl.loop, "reconfigure",
                        lambda cfg: (applied.append(threading.get_native_id()), reconfigure(cfg)))
    cli = _client(ex, nodes, "controller", ns)
    spinning = threading.get_native_id()
    weight = ctl.params.config.mpc.output_weight * 1.07
    answer = _call(ex, cli.set_parameters([Parameter("mpc.output_weight", value=weight)]))
    assert [r.successful for r in answer.results] == [True]
    assert ctl.loop.controller.cfg.mpc.output_weight == weight
    # judged (every loop of mpc_dob, its no-DOB and its fallback modes, both delays) on
    # the services' thread only: the executor thread's own check found the verdicts
    assert spy.judged and spinning not in spy.judged, spy.judged
    assert applied == [spinning]
    # a change the gate refuses is refused through the service with its one line, the
    # running laws untouched
    answer = _call(ex, cli.set_parameters([Parameter("ff_pid.kp", value=3e4)]))
    assert not answer.results[0].successful
    assert "refused by the stability gate: ff_pid.kp = 30000" in answer.results[0].reason
    assert ctl.params.config.ff_pid.kp != 3e4
    # the reads answer as rclpy's would
    got = _call(ex, cli.get_parameters(["mpc.output_weight", "mode"]))
    assert [v.double_value for v in got.values[:1]] == [weight]
    assert got.values[1].string_value == "mpc_dob"
    listed = _call(ex, cli.list_parameters(["mpc"], 0))
    assert "mpc.output_weight" in listed.result.names


def test_the_dob_judges_its_change_off_the_executor_thread(ros, monkeypatch):
    ex, nodes = ros
    ns = f"/param_srv_dob_{os.getpid()}"
    dob = DobNode(namespace=ns)
    nodes.append(dob)
    ex.add_node(dob)
    spy = Spied(monkeypatch)
    cli = _client(ex, nodes, "dob", ns)
    cutoff = dob.cfg.dob.q1_cutoff_hz * 0.9
    answer = _call(ex, cli.set_parameters_atomically(
        [Parameter("dob.q1_cutoff_hz", value=cutoff)]))
    assert answer.result.successful, answer.result.reason
    assert dob.observer.q1_cutoff_hz == pytest.approx(cutoff)
    assert spy.judged and threading.get_native_id() not in spy.judged


def test_a_request_the_executor_never_takes_is_refused_and_never_applied(ros, monkeypatch):
    ex, nodes = ros
    ns = f"/param_srv_stall_{os.getpid()}"
    ctl = ControllerNode(namespace=ns)
    nodes.append(ctl)
    cli = _client(ex, nodes, "controller", ns)   # the controller is not spun: stalled
    monkeypatch.setattr(parameter_service, "ANSWER_TIMEOUT_S", 0.3)
    before = ctl.params.config.ff_pid.kp
    answer = _call(ex, cli.set_parameters([Parameter("ff_pid.kp", value=before * 1.1)]))
    assert not answer.results[0].successful
    assert "did not take the request within 0.3 s" in answer.results[0].reason
    ex.add_node(ctl)   # it runs again: the refused request stays refused
    deadline = time.monotonic() + 3 * parameter_service.HANDOFF_S + 0.2
    while time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    assert ctl.params.config.ff_pid.kp == before
    assert ctl.get_parameter("ff_pid.kp").value == before


def test_the_services_thread_prepares_below_the_executor_thread():
    """SCHED_FIFO 1 below a SCHED_FIFO executor (above every normal task, below the
    stack's real-time threads); a normal thread below a normal executor."""
    import os
    executor = threading.get_native_id()
    seen = []

    def prepare_like_the_helper(start_fifo):
        if start_fifo:   # as middleware_above_executor leaves the threads made before it
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(51))
        parameter_service.below_executor(executor)
        seen.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    except PermissionError:
        pytest.skip("SCHED_FIFO not permitted here")
    try:
        for start_fifo in (False, True):
            t = threading.Thread(target=prepare_like_the_helper, args=(start_fifo,))
            t.start()
            t.join()
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    t = threading.Thread(target=prepare_like_the_helper, args=(True,))
    t.start()
    t.join()
    assert seen == [(os.SCHED_FIFO, 1), (os.SCHED_FIFO, 1), (os.SCHED_OTHER, 0)]


def test_the_helper_serves_the_nodes_parameter_services_and_nothing_of_its_own(ros):
    """The helper node's services are the node's six parameter services, under the
    node's name (an SROS2 policy names those); it has no service of its own."""
    ex, nodes = ros
    ns = f"/param_srv_names_{os.getpid()}"
    ctl = ControllerNode(namespace=ns)
    nodes.append(ctl)
    helper = ctl._parameters_off_loop._helper
    names = sorted(n for n, _ in helper.get_service_names_and_types_by_node(
        helper.get_name(), helper.get_namespace()))
    assert names == sorted(f"{ns}/controller/{s}" for s in (
        "describe_parameters", "get_parameter_types", "get_parameters", "list_parameters",
        "set_parameters", "set_parameters_atomically")), names
