# The shared fixtures (cfg, scenario, domain, new_domain_id) live in the package so
# that sea_control's, sea_sim's and the repository's tests/ use one definition.
from sea_control.pytest_fixtures import cfg, domain, new_domain_id, scenario  # noqa: F401
