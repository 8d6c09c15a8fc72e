import pytest

from sea_control.params import load_stack_config
from sea_sim.scenario import load_scenario, scenario_path


@pytest.fixture(scope="session")
def cfg():
    return load_stack_config()


@pytest.fixture(scope="session")
def scenario():
    return lambda name: load_scenario(scenario_path(name))
