"""sea_sim/README.md's parameter tables are generated from the schema and current."""
from sea_control.params import stack_keys
from sea_sim.param_docs import SEA_SIM_README, sea_sim_blocks
from sea_control.param_docs import update_file


def test_the_readme_parameter_tables_are_current():
    assert update_file(SEA_SIM_README, sea_sim_blocks(), check=True), \
        "sea_sim/README.md: run python -m sea_sim.param_docs"


def test_the_simulator_section_and_the_plant_node_are_listed():
    text = SEA_SIM_README.read_text()
    for key in [k for k in stack_keys() if k.startswith("simulator.")] + [
            "clock_mode", "duration_s", "joint_state_rate_hz", "autostart"]:
        assert f"| `{key}` |" in text, key


def test_a_changed_default_makes_the_table_stale(tmp_path):
    text = SEA_SIM_README.read_text()
    row = "| `simulator.integration_substeps` | integer | `10` |"
    assert row in text
    stale = tmp_path / "README.md"
    stale.write_text(text.replace(row, row.replace("`10`", "`20`")))
    assert not update_file(stale, sea_sim_blocks(), check=True)
