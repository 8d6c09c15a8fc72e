"""The generated parameter tables of sea_sim/README.md (see sea_control.param_docs).

``python -m sea_sim.param_docs`` rewrites them from the schema (``--check``: exit 1
if one is not current, as the package tests do).
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable

from sea_control.node_params import NODES
from sea_control.param_docs import cli, node_table, stack_table, table
from sea_control.params import field_specs
from sea_sim.analysis.sweep import DistributionParams, SweepParams, UnstableParams
from sea_sim.analysis.tuning import (_DURATION, _WEIGHT, Constraints, OptimizerParams,
                                     RangeParams, RobustTuningParams)

__all__ = ["SEA_SIM_README", "sea_sim_blocks", "main"]

SEA_SIM_README = Path(__file__).resolve().parents[1] / "README.md"


def _keys(cls, prefix: str):
    return [(prefix + name, meta) for name, meta in field_specs(cls).items()]


def _rows(keys):
    return [(key, meta, None) for key, meta in keys]


def sea_sim_blocks() -> dict[str, Callable[[], str]]:
    return {
        "simulator": lambda: stack_table(["simulator"], with_sample_time=False),
        "node.plant": lambda: node_table(NODES["plant"]),
        "sweep": lambda: table(_rows([
            *_keys(SweepParams, "sweep."), *_keys(UnstableParams, "sweep.unstable."),
            *_keys(DistributionParams, "sweep.parameters.NAME.")]), ros=False),
        "tuning": lambda: table(_rows([
            ("tuning.training.SCENARIO", _WEIGHT), ("tuning.duration_s", _DURATION),
            *_keys(Constraints, "tuning.constraints."),
            *_keys(OptimizerParams, "tuning.optimizer."),
            *_keys(RobustTuningParams, "tuning.robust."),
            *_keys(RangeParams, "tuning.modes.MODE.SECTION.KEY.")]), ros=False),
    }


def main(argv=None) -> int:
    return cli("python -m sea_sim.param_docs", SEA_SIM_README, sea_sim_blocks, argv)


if __name__ == "__main__":
    sys.exit(main())
