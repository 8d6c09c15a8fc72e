"""Identification against what a real module and a real-time record give: a module
that answers only commands still yields a first sample; a parameter the record does
not determine gives an unbounded interval, not an OverflowError."""
import math

import pytest

from sea_control.sysid.excite import excite
from sea_control.sysid.fit import intervals
from sea_control.sysid.model import FREE


class _Record:
    def __init__(self, seq):
        self.seq, self.run_id = seq, 7


class _AnswersOnlyCommands:
    """A driver whose module sends a sample only in answer to a command frame."""

    def __init__(self):
        self.frames, self.commands, self._owed = 0, [], 0

    def tick(self):
        self.frames += 1
        self._owed += 1
        return True

    def command(self, seq, torque, run_id=None, controller_id=""):
        self.commands.append((seq, torque, run_id))

    def poll(self, timeout=0.0):
        out = [_Record(self.frames - 1)] if self._owed else []
        self._owed = 0
        return out


def test_a_module_that_answers_only_commands_gives_its_first_sample():
    driver = _AnswersOnlyCommands()
    records = excite(driver, [0.0, 0.1, 0.2], timeout_s=0.001, first_timeout_s=0.5)
    assert records and records[0].seq == 0
    assert driver.frames == 4                    # one to ask, then one per period
    assert [c[0] for c in driver.commands] == [0, 1, 2] and driver.commands[0][2] == 7


def test_a_module_that_never_answers_is_one_clear_error():
    class Silent(_AnswersOnlyCommands):
        def poll(self, timeout=0.0):
            return []
    with pytest.raises(RuntimeError, match="no answer from the module within 0.05 s"):
        excite(Silent(), [0.0], timeout_s=0.001, first_timeout_s=0.05)


def test_an_undetermined_parameter_has_an_unbounded_interval():
    values = [1.0] * len(FREE)
    std = [0.1, 1e6, math.nan, math.inf, 0.0]
    rel, low, high = intervals(values, std)
    a, b, c, d, e = FREE
    assert low[a] == pytest.approx(math.exp(-1.959963984540054 * 0.1))
    assert rel[a] == pytest.approx(math.expm1(0.1))
    for n in (b, c, d):
        assert (rel[n], low[n], high[n]) == (math.inf, 0.0, math.inf)
    assert low[e] == high[e] == 1.0
