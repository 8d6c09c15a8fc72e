"""Parameter tables for the READMEs, generated from the schema (so they cannot drift).

A Markdown file carries generated blocks between marker lines::

    <!-- BEGIN generated: stack -->
    ...
    <!-- END generated: stack -->

``python -m sea_control.param_docs`` rewrites the blocks of sea_control/README.md
(``--check``: exit 1 if one is not current, as the package tests do). The tables
are built from the dataclasses' metadata (unit, description, bounds, choices,
read_only) with the defaults of the shipped files; sea_sim renders its own
README with the same functions.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path
from typing import Callable, Iterable, Mapping

from sea_control.can.cia402_config import load_cia402_config
from sea_control.can.config import CanParams, Cia402Params, load_can_config
from sea_control.node_params import NODES
from sea_control.params import (SAMPLE_TIME_SPEC, SECTIONS, ConfigError, field_specs,
                                load_stack_config)

__all__ = ["table", "dataclass_rows", "stack_table", "node_table", "render", "update_file", "main",
           "SEA_CONTROL_README", "sea_control_blocks"]

_BLOCK = re.compile(r"(<!-- BEGIN generated: (?P<name>[\w.-]+) -->\n)(?P<body>.*?)"
                    r"(<!-- END generated: (?P=name) -->)", re.S)


def _number(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if v == 0.0:
            return "0.0"
        if math.isinf(v):
            return "inf"
        text = f"{v:g}"
        return text if any(c in text for c in ".e") else f"{text}.0"
    return str(v)


def _value(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, str):
        return f'`"{v}"`' if v == "" else f"`{v}`"
    if isinstance(v, (tuple, list)):
        return "`[" + ", ".join(_number(x) if not isinstance(x, str) else x for x in v) + "]`"
    return f"`{_number(v)}`"


def _range(meta: Mapping) -> str:
    if meta.get("choices"):
        return " \\| ".join(f"`{c}`" for c in meta["choices"])
    lo = ("(", meta["gt"]) if meta.get("gt") is not None else \
        ("[", meta["ge"]) if meta.get("ge") is not None else None
    hi = (meta["lt"], ")") if meta.get("lt") is not None else \
        (meta["le"], "]") if meta.get("le") is not None else None
    if lo is None and hi is None:
        return ""
    left = f"{lo[0]}{_number(lo[1])}" if lo else "(-inf"
    right = f"{_number(hi[0])}{hi[1]}" if hi else "inf)"
    return f"{left}, {right}"


def _type(meta: Mapping) -> str:
    name = {float: "double", int: "integer", str: "string", bool: "bool"}[meta["type"]]
    if meta.get("sequence"):
        name += " list"
    return name + (" or null" if meta.get("nullable") else "")


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def table(rows: Iterable[tuple[str, Mapping, object]], ros: bool = True) -> str:
    """A Markdown table of (key, metadata, default) rows; ``ros``: ROS parameters
    (their default and whether one may change at run time), else keys of a file
    (whose values are in the file itself)."""
    head = ["Parameter", "Type", *(["Default"] if ros else []), "Range", "Unit",
            *(["Run time"] if ros else []), "Description"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, meta, default in rows:
        lines.append("| " + " | ".join([
            f"`{key}`", _type(meta),
            *([("" if default is _NONE else _value(default))] if ros else []),
            _range(meta), _cell(meta.get("unit", "")),
            *(["read-only" if meta.get("read_only") else "yes"] if ros else []),
            _cell(meta["description"])]) + " |")
    return "\n".join(lines) + "\n"


_NONE = object()  # no default to show


def dataclass_rows(cls, prefix: str = "", defaults=None):
    """Rows of schema dataclass ``cls``: defaults from the instance ``defaults`` (a
    loaded file), else the fields' own (blank when there is none)."""
    for name, meta in field_specs(cls).items():
        default = getattr(defaults, name) if defaults is not None \
            else meta.get("default", _NONE)
        yield prefix + name, meta, default


def stack_table(sections: Iterable[str], with_sample_time: bool = True) -> str:
    """The table of ``sections`` of config/sea.yaml, defaults as shipped."""
    cfg = load_stack_config()
    rows = [("sample_time_s", SAMPLE_TIME_SPEC, cfg.sample_time_s)] if with_sample_time else []
    for section in sections:
        rows += dataclass_rows(SECTIONS[section], f"{section}.", getattr(cfg, section))
    return table(rows)


def node_table(classes: Iterable[type]) -> str:
    """The table of node-local parameters (sea_control.node_params classes)."""
    return table(row for cls in classes for row in dataclass_rows(cls))


def render(text: str, blocks: Mapping[str, Callable[[], str]], source: str) -> str:
    """``text`` with every generated block replaced; a block without a renderer, or a
    renderer without its block, is a ConfigError naming ``source``."""
    found = {m.group("name") for m in _BLOCK.finditer(text)}
    missing = sorted(set(blocks) - found)
    if missing:
        raise ConfigError(f"{source}: no generated block {', '.join(missing)} "
                          f"(<!-- BEGIN generated: NAME --> ... <!-- END generated: NAME -->)")
    unknown = sorted(found - set(blocks))
    if unknown:
        raise ConfigError(f"{source}: unknown generated block(s) {', '.join(unknown)}")
    return _BLOCK.sub(lambda m: m.group(1) + blocks[m.group("name")]() + m.group(4), text)


def update_file(path: Path, blocks: Mapping[str, Callable[[], str]], check: bool) -> bool:
    """Rewrite ``path``'s generated blocks (``check``: only compare); True if current."""
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror}") from None
    new = render(text, blocks, str(path))
    if new == text:
        return True
    if not check:
        path.write_text(new)
    return False


# -- sea_control's README ------------------------------------------------------------
SEA_CONTROL_README = Path(__file__).resolve().parents[1] / "README.md"


def sea_control_blocks() -> dict[str, Callable[[], str]]:
    blocks = {
        "stack": lambda: stack_table(s for s in SECTIONS if s != "simulator"),
        "can": lambda: table(dataclass_rows(CanParams, "can.", load_can_config())),
        "cia402": lambda: table(dataclass_rows(Cia402Params, "cia402.",
                                               load_cia402_config())),
    }
    for node in ("controller", "dob", "reference", "can_driver", "recorder"):
        blocks[f"node.{node}"] = (lambda n=node: node_table(NODES[n]))
    return blocks


def cli(prog: str, readme: Path, blocks, argv=None) -> int:
    """The command line of a package's table generator (``python -m <pkg>.param_docs``):
    rewrite ``readme``'s generated blocks, or with ``--check`` exit 1 if one is stale."""
    ap = argparse.ArgumentParser(
        prog=prog, description=f"Rewrite the generated parameter tables of {readme.parent.name}"
                               "/README.md from the schema.")
    ap.add_argument("--check", action="store_true",
                    help="change nothing; exit 1 if a table is not current")
    ap.add_argument("--readme", type=Path, default=readme,
                    help=f"the README (default: {readme})")
    args = ap.parse_args(argv)
    try:
        current = update_file(args.readme, blocks(), args.check)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.check and not current:
        print(f"{args.readme}: parameter tables are not current: run {prog}", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    return cli("python -m sea_control.param_docs", SEA_CONTROL_README, sea_control_blocks, argv)


if __name__ == "__main__":
    sys.exit(main())
