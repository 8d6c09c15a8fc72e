"""pytest fixtures shared by the packages' tests (imported by each test/conftest.py)."""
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
# counter for the whole session, so no two tests share a domain; the pid offset
# keeps concurrent sessions apart.
_domains = itertools.count(os.getpid() % 101)


def next_domain_id() -> int:
    return next(_domains) % 101 + 1


@pytest.fixture
def domain():
    return next_domain_id()


@pytest.fixture(scope="session")
def new_domain_id():
    """For fixtures wider than a test: call it for a fresh domain id."""
    return next_domain_id
