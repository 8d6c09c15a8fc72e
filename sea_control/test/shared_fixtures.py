"""pytest fixtures shared by the packages' tests: sea_control/test, sea_sim/test and the
repository's tests/ (each conftest.py imports them, so there is one definition).

Test code, not the robot's: it lives beside sea_control's tests and needs only
sea_control. ``pythonpath`` in pytest.ini puts this folder on sys.path for the
other two test folders (sea_control's own conftest finds it without that).
"""
import itertools
import os

import pytest

from sea_control.params import load_stack_config
from sea_control.scenario import load_scenario, scenario_path


@pytest.fixture(scope="session")
def cfg():
    return load_stack_config()


@pytest.fixture(scope="session")
def scenario():
    return lambda name: load_scenario(scenario_path(name))


# ROS_DOMAIN_ID 1..101 only: on Linux the higher ones put Fast DDS's ports inside
# the ephemeral range (32768-60999), where another socket may hold them. One
# counter for the whole session, so no two tests share a domain; the offset keeps
# concurrent sessions apart. Under pytest-xdist each worker cycles through its own
# block of the range (a common stride would let two workers meet after a wrap).
_worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
_block = max(1, 101 // _workers)
_offset = int(os.environ.get("PYTEST_XDIST_TESTRUNUID", "")[:8] or "0", 16) if _workers > 1 \
    else os.getpid()
_domains = itertools.count(_offset)


def next_domain_id() -> int:
    return (_worker % _workers) * _block + next(_domains) % _block + 1


@pytest.fixture
def domain():
    return next_domain_id()


@pytest.fixture(scope="session")
def new_domain_id():
    """For fixtures wider than a test: call it for a fresh domain id."""
    return next_domain_id


@pytest.fixture
def ros(domain):
    """(executor, nodes): rclpy started on this test's domain, a single-threaded
    executor, and a list the test appends its nodes to (removed and destroyed at the
    end, then rclpy shut down). rclpy is imported here: the fixture is shared by test
    folders that also run without a ROS environment."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    rclpy.init(args=["--ros-args"], domain_id=domain)
    ex = SingleThreadedExecutor()
    nodes = []
    yield ex, nodes
    for n in nodes:
        ex.remove_node(n)
        n.destroy_node()
    rclpy.try_shutdown()


def installed_script(package: str, exe: str) -> str:
    """The path of ``package``'s console script ``exe`` in the colcon install (what
    ``ros2 run package exe`` runs); fails the test when it is not there."""
    import os

    from ament_index_python.packages import get_package_prefix
    path = os.path.join(get_package_prefix(package), "lib", package, exe)
    assert os.path.isfile(path), f"{exe} not installed: run make setup"
    return path
