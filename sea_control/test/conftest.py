# The shared fixtures (cfg, scenario, domain, new_domain_id) live in shared_fixtures.py
# beside this file, so that sea_control's, sea_sim's and the repository's tests/ use
# one definition (the other two reach this folder through pytest.ini's pythonpath).
from shared_fixtures import cfg, domain, new_domain_id, ros, scenario  # noqa: F401
