#!/usr/bin/env bash
# The real-footage benchmark's data (benchmarks/bench_real.py): videos and photographs from Debian's
# opencv-doc (OpenCV's sample data), installed with apt-get if missing, copied into the user cache dir
# ($TAR_GCS_BENCH_DATA, else <user cache>/tar-gcs/bench-data). Idempotent; not part of `make setup`.
set -euo pipefail
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python3
DEST="${TAR_GCS_BENCH_DATA:-$("$PY" -c 'import platformdirs; print(platformdirs.user_cache_dir("tar-gcs"))')/bench-data}"
DOC=/usr/share/doc/opencv-doc
if ! dpkg-query -W -f='${Status}' opencv-doc 2>/dev/null | grep -q "install ok installed"; then
  command -v apt-get >/dev/null 2>&1 || { echo "bench-data: opencv-doc is not installed and there is no apt-get" >&2; exit 1; }
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  echo "bench-data: installing opencv-doc (about 95 MB download)"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get install -y -qq --no-install-recommends opencv-doc >/dev/null 2>&1 \
    || { $SUDO apt-get update -qq && $SUDO apt-get install -y -qq --no-install-recommends opencv-doc >/dev/null; } \
    || { echo "bench-data: apt-get could not install opencv-doc" >&2; exit 1; }
fi
mkdir -p "$DEST"
for f in vtest.avi box.png box_in_scene.png graf1.png graf3.png H1to3p.xml aero1.jpg aero3.jpg \
  leuvenA.jpg leuvenB.jpg building.jpg; do
  src="$DOC/examples/data/$f"
  [ -f "$src" ] || { echo "bench-data: $src is missing from opencv-doc" >&2; exit 1; }
  cmp -s "$src" "$DEST/$f" || cp "$src" "$DEST/$f"
done
# the two hand-held clips of OpenCV's tracking tutorial ship gzipped with the HTML docs
for f in box.mp4 cup.mp4; do
  src="$DOC/opencv4/html/$f.gz"
  [ -f "$src" ] || { echo "bench-data: $src is missing from opencv-doc" >&2; exit 1; }
  [ -f "$DEST/$f" ] || { gzip -dc "$src" > "$DEST/$f.part" && mv "$DEST/$f.part" "$DEST/$f"; }
done
echo "bench-data: ready in $DEST"
