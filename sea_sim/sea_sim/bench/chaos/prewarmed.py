"""A node process that imports its node's module at once but starts the node only
when a file appears: the second node of an intrusion fault (duplicate_controller's
controller, second_plant's plant), whose start-up costs seconds of imports on a
loaded machine, must appear at the injection.

    python -m sea_sim.bench.chaos.prewarmed GO_FILE MODULE --ros-args ...

``MODULE``: the node's module (``sea_sim.sim.bringup.NODES``), whose ``main`` it runs.
"""
import importlib
import os
import sys
import time


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    go_file, module, rest = argv[0], argv[1], argv[2:]
    node_main = importlib.import_module(module).main
    while not os.path.exists(go_file):
        time.sleep(0.005)
    return node_main([module] + rest)


if __name__ == "__main__":
    sys.exit(main())
