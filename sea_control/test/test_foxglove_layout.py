"""docs/foxglove-force.json stays current: every plotted path names a topic the
stack publishes and a field its message has; the layout shows only panels it
defines. (Opening it in Foxglove is untried here: no Foxglove on this machine.)"""
import json
import os
import re
from pathlib import Path

import pytest

from sea_control.topics import TOPIC_TYPES

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = ROOT / "docs" / "foxglove-force.json"


def fields(type_name):
    """Field names of ``pkg/msg/Type`` from its .msg file (this repo's, or the ROS
    prefix's share/ for standard ones); None if it cannot be found."""
    pkg, _, name = type_name.split("/")
    for base in (ROOT, Path(os.environ.get("VIRTUAL_ENV", ROOT / ".venv")) / "share"):
        path = base / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            out = set()
            for line in path.read_text().splitlines():
                line = line.split("#", 1)[0].strip()
                if line and "=" not in line.split()[-1] and len(line.split()) >= 2:
                    out.add(line.split()[1])
            return out
    return None


def panels(node):
    if isinstance(node, str):
        return [node]
    return panels(node["first"]) + panels(node["second"])


def test_every_plotted_path_is_a_published_field():
    layout = json.loads(LAYOUT.read_text())
    assert sorted(panels(layout["layout"])) == sorted(layout["configById"])
    types = {"/" + t: ty for t, ty in TOPIC_TYPES.items()}
    types["/joint_states"] = "sensor_msgs/msg/JointState"
    paths = [p["value"] for c in layout["configById"].values() for p in c["paths"]]
    assert "/state.spring_torque" in paths and "/reference.spring_torque" in paths
    for path in paths:
        m = re.fullmatch(r"(/[a-z_]+)\.([a-z_]+)(\[\d+\])?", path)
        assert m, path
        known = fields(types[m.group(1)])
        if known is None:
            pytest.skip(f"no .msg for {types[m.group(1)]} here")
        assert m.group(2) in known, (path, sorted(known))
