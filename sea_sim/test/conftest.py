# The shared fixtures (cfg, scenario, domain, new_domain_id) live in
# sea_control/test/shared_fixtures.py (on sys.path through pytest.ini's pythonpath),
# so that sea_control's, sea_sim's and the repository's tests/ use one definition.
from shared_fixtures import cfg, domain, new_domain_id, ros, scenario  # noqa: F401
