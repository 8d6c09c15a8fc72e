"""The plant's console-script entry point: a Ctrl-C during its imports ends it
quietly (see sea_control.nodes.entry)."""
from sea_control.nodes.entry import run_main

__all__ = ["plant"]


def plant() -> int:
    return run_main("sea_sim.sim.nodes.plant_node")
