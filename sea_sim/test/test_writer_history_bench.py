"""The writer-history benchmark's command line: bad arguments get one line and exit 2,
before any process starts (the runs themselves are `make bench-writer-history`)."""
import pytest

from sea_sim.bench import writer_history


@pytest.mark.parametrize("argv", [["--depths", "x"], ["--depths", "0,10"],
                                  ["--stall-s", "0"], ["--stall-s", "2"]])
def test_bad_arguments_exit_2_with_one_line(argv, capsys, tmp_path):
    out = tmp_path / "wh.json"
    assert writer_history.main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --depths")
    assert not out.exists()
