"""MCAP recording, replay and offline scoring of SEA runs.

Modules, one job each:

``schemas``    ROS 2 message definitions (with dependencies) from the ament index
``writer``     :class:`~.writer.McapWriter`: ros2-profile MCAP, chunked, crash-safe
``run_info``   the ``sea_run`` metadata (scenario, mode, parameters, git revision)
``reader``     :class:`~.reader.Recording`: our, foreign and damaged files
``cdr``        fast decoder for flat messages (the scorer's hot path)
``score``      console script ``score``: RMS per run (Table III of a folder:
               ``sea_sim.paper.score_table``)
``offline``    open-loop re-run of a recording through a controller / DOB
``replay``     console script ``replay``: republish like ``ros2 bag play``, or ``--offline``

The recorder node is ``sea_control.nodes.recorder_node`` (console script ``recorder``).
Simulator-side (sea_sim): ``from_run`` (an in-process run written as the nodes'
messages) and ``bench_recording`` (recorder CPU and bytes/s at 1 kHz, scoring time).
Submodules are not imported here: ``import sea_control.recording`` stays cheap and
ROS-free.
"""
