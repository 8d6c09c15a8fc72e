"""The generated parameter tables of sea_sim/README.md (see sea_control.param_docs).

``python -m sea_sim.param_docs`` rewrites them from the schema (``--check``: exit 1
if one is not current, as the package tests do).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable

from sea_control.node_params import NODES
from sea_control.param_docs import node_table, stack_table, update_file
from sea_control.params import ConfigError

__all__ = ["SEA_SIM_README", "sea_sim_blocks", "main"]

SEA_SIM_README = Path(__file__).resolve().parents[1] / "README.md"


def sea_sim_blocks() -> dict[str, Callable[[], str]]:
    return {
        "simulator": lambda: stack_table(["simulator"], with_sample_time=False),
        "node.plant": lambda: node_table(NODES["plant"]),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m sea_sim.param_docs",
        description="Rewrite the generated parameter tables of sea_sim/README.md from the "
                    "schema.")
    ap.add_argument("--check", action="store_true",
                    help="change nothing; exit 1 if a table is not current")
    ap.add_argument("--readme", type=Path, default=SEA_SIM_README,
                    help=f"the README (default: {SEA_SIM_README})")
    args = ap.parse_args(argv)
    try:
        current = update_file(args.readme, sea_sim_blocks(), args.check)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.check and not current:
        print(f"{args.readme}: parameter tables are not current: run "
              "python -m sea_sim.param_docs", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
