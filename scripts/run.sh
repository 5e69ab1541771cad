#!/usr/bin/env bash
# The main job. For now: track a bundled sample clip; later: the simulator + the GCS.
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/tar-gcs track --help
