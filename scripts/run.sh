#!/usr/bin/env bash
# The main job: the simulator (PX4-like vehicle, camera over RTSP, truth stream) and the GCS against it.
# SCENARIO=turtle_obstruction make run   picks another scenario (configs/scenarios/). Ctrl-C stops both.
set -euo pipefail
cd "$(dirname "$0")/.."
scenario="${SCENARIO:-apriltag_sine}"
.venv/bin/tar-sim --scenario "$scenario" --rtsp-port 8554 --mavlink udpout:127.0.0.1:14540 \
  --truth-udp 127.0.0.1:14600 &
sim=$!
trap 'kill "$sim" 2>/dev/null; wait "$sim" 2>/dev/null' EXIT INT TERM
sleep 1
kill -0 "$sim" 2>/dev/null || { echo "tar-sim failed to start" >&2; exit 1; }
.venv/bin/tar-gcs serve --config configs/sim.yaml
