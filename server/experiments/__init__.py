"""Experiments: headless flights of a whole Mission against tar-sim processes (`tar-gcs fly` / `eval`).

Above the mission in the layers (docs/architecture.md): it drives a Mission through MissionLike and starts
the simulator as a child process (sim_process), never importing it. The metrics it reports are
server.evaluation's.
"""
