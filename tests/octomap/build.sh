#!/usr/bin/env bash
# Builds the OctoMap reference tools against Debian's liboctomap-dev (1.9.x):
#   check_ot      reads a .ot file, asserts it is a ColorOcTree, prints JSON
#                 (tests/tests/octomap_ot.rs runs it on a map written by semlink)
#   bench_insert  OcTree::insertPointCloud over the clouds `semlink-cloud
#                 bench-octree` writes, single-threaded, prints JSON
# Usage: tests/octomap/build.sh [OUT_DIR]
#   (default: ${CARGO_TARGET_DIR:-$HOME/.cache/semlink/target}/octomap); prints OUT_DIR.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-${CARGO_TARGET_DIR:-$HOME/.cache/semlink/target}/octomap}
if [ ! -f /usr/include/octomap/octomap.h ]; then
  echo "liboctomap-dev is not installed (apt-get install liboctomap-dev)" >&2
  exit 1
fi
mkdir -p "$out"
for tool in check_ot bench_insert; do
  # Rebuild only when the source is newer than the binary.
  if [ ! -x "$out/$tool" ] || [ "$here/$tool.cpp" -nt "$out/$tool" ] || [ "$0" -nt "$out/$tool" ]; then
    g++ -std=c++17 -O2 -Wall -Wextra -o "$out/$tool" "$here/$tool.cpp" -loctomap -loctomath
  fi
done
echo "$out"
