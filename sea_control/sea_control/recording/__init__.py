"""MCAP recording, replay and offline scoring of SEA runs (issue 4).

Modules, one job each:

``schemas``    ROS 2 message definitions (with dependencies) from the ament index
``writer``     :class:`~.writer.McapWriter`: ros2-profile MCAP, chunked, crash-safe
``run_info``   the ``sea_run`` metadata (scenario, mode, parameters, git revision)
``reader``     :class:`~.reader.Recording`: our, foreign and damaged files
``cdr``        fast decoder for flat messages (the scorer's hot path)
``from_run``   an in-process RunResult written as the nodes' messages
``score``      console script ``score``: RMS per run, Table III per folder
``offline``    open-loop re-run of a recording through a controller / DOB
``replay``     console script ``replay``: republish like ``ros2 bag play``, or ``--offline``
``bench``      recorder CPU and bytes/s at 1 kHz, scoring time

The recorder node is ``sea_control.nodes.recorder_node`` (console script ``recorder``).
Submodules are not imported here: ``import sea_control.recording`` stays cheap and
ROS-free.
"""
