"""A controller process that imports its modules at once but creates its node only
when a file appears (duplicate_controller: the second controller's start-up costs
seconds of imports on a loaded machine; its node must appear at the injection).

    python -m sea_sim.bench.chaos.prewarmed_controller GO_FILE --ros-args ...
"""
import os
import sys
import time

from sea_control.nodes import controller_node


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    go_file, rest = argv[0], argv[1:]
    while not os.path.exists(go_file):
        time.sleep(0.005)
    return controller_node.main(["controller"] + rest)


if __name__ == "__main__":
    sys.exit(main())
