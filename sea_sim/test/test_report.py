"""sea_sim.bench.report: a page per results JSON with its figures, the absent ones skipped
with a line, a malformed one a single line and exit 2 with nothing written."""
import json
import subprocess
import sys

from sea_sim.bench import report

TABLE3 = {"rows": {"1": {"mpc": 1.2, "mpc_dob": 1.1, "ff_pid_dob": 1.6}},
          "paper": {"1": {"mpc": 1.5567, "mpc_dob": 1.4626, "ff_pid_dob": 1.6509}},
          "config": {"mpc": {"sample_time_s": 0.003}, "dob": {"form": "previous_torque"},
                     "sample_time_s": 0.001, "overrides": []},
          "wall_s": 12.5, "mpc_fallbacks": 0}
BENCH = {"step_us": {"mpc_dob": {"median": 24.5, "p99": 48.1}},
         "qp_solve_us": {"median": 10.2, "p99": 17.3}, "scenario": "1", "cpu_count": 2,
         "table3_wall_s": 13.3}
CHAOS = {"faults": {"dob_kill/mpc_dob": {"passed": True, "max_force_error_nm": 1.0,
                                         "baseline_max_force_error_nm": 0.7, "orphans": 0,
                                         "detail": "ok"},
                    "reference_kill/mpc_dob": {"passed": False, "zero_torque_ms": 8.0,
                                               "orphans": 0, "detail": "late"}},
         "machine_on_time_ratio": 0.997, "can_layout": "robot", "plant_layout": "separate"}


def run(results, out):
    return subprocess.run([sys.executable, "-m", "sea_sim.bench.report", "--results", str(results),
                           "--out", str(out)], capture_output=True, text=True, timeout=120)


def test_each_json_gets_a_page_with_its_figures_and_the_index_lists_them(tmp_path):
    results, out = tmp_path / "results", tmp_path / "pages"
    results.mkdir()
    (results / "table3.json").write_text(json.dumps(TABLE3))
    (results / "bench.json").write_text(json.dumps(BENCH))
    (results / "chaos.json").write_text(json.dumps(CHAOS))
    (results / "mystery.json").write_text(json.dumps({"a": {"b": 3.25}}))
    assert report.main(["--results", str(results), "--out", str(out)]) == 0
    table3 = (out / "table3.md").read_text()
    assert "1.1000 (1.4626, x0.75)" in table3 and "**3 of 3**" in table3  # cells within 30 %
    assert "`make table3`" in table3 and "host at the time of the report" in table3
    assert "| mpc_dob | 24.5 | 48.1 |" in (out / "bench.md").read_text()
    assert "**1 of 2**" in (out / "chaos.md").read_text()
    assert "scheduling (`rt`): normal priority" in (out / "chaos.md").read_text()
    assert "CAN path's processes (`can_layout`): robot" in (out / "chaos.md").read_text()
    assert "plant path's processes (`plant_layout`): separate" in (out / "chaos.md").read_text()
    assert "| `a.b` | 3.25 |" in (out / "mystery.md").read_text()
    index = (out / "README.md").read_text()
    assert "[table3.md](table3.md)" in index and "[mystery.md](mystery.md)" in index
    assert "no `results/starvation.json`" in index and "skipped" in index
    assert "history.md" in index


def test_a_page_of_an_earlier_report_is_kept_when_its_json_is_absent(tmp_path):
    results, out = tmp_path / "results", tmp_path / "pages"
    results.mkdir()
    out.mkdir()
    (out / "chaos.md").write_text("earlier\n")
    (results / "bench.json").write_text(json.dumps(BENCH))
    assert report.main(["--results", str(results), "--out", str(out)]) == 0
    assert (out / "chaos.md").read_text() == "earlier\n"
    assert "from an earlier report" in (out / "README.md").read_text()


def test_a_malformed_json_is_one_line_and_exit_2_and_nothing_is_written(tmp_path):
    results, out = tmp_path / "results", tmp_path / "pages"
    results.mkdir()
    (results / "bench.json").write_text(json.dumps(BENCH))
    (results / "table3.json").write_text('{"rows": {"1": ')
    proc = run(results, out)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "table3.json" in lines[0] and "not JSON" in lines[0], lines
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_a_json_without_the_keys_its_page_needs_is_one_line_and_exit_2(tmp_path, capsys):
    results = tmp_path / "results"
    results.mkdir()
    (results / "bench.json").write_text(json.dumps({"step_us": {}}))
    assert report.main(["--results", str(results), "--out", str(tmp_path / "pages")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bench.json" in err[0] and "qp_solve_us" in err[0], err


def test_the_interaction_page_shows_the_impedance_limits_where_the_json_has_them():
    render_interaction = report.render_interaction
    base = {"setpoint_tracking": {}, "impedance": {}, "transparency": {}}
    assert not any("Impedance limits" in line for line in render_interaction(base))
    doc = {**base,
           "impedance_limits": {"mpc_dob": {"nominal": {
               "damping": {"0": {"stable_max_nm_per_rad": 1068.0,
                                 "passive_max_nm_per_rad": None}},
               "stable_max_damping_nm_s_per_rad": {"0": 14.87}}}},
           "shipped_limits": {"mpc_dob": {"sweep": {"inside": False, "why": "below"}}},
           "passivity": {"mpc_dob": {"max_energy_out_j": 3.446, "runs": 120}}}
    text = "\n".join(render_interaction(doc))
    assert "| mpc_dob | nominal | 1068 | - | 14.87 |" in text
    assert "| mpc_dob | sweep | no | below |" in text and "| mpc_dob | 3.446 | 120 |" in text
