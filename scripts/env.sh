# Sourced by the scripts: one cargo target dir outside the clone, so that repeat
# runs (and CI on the same machine) build incrementally; a fresh machine still
# builds everything from scratch.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/semlink/target}"
mkdir -p "$CARGO_TARGET_DIR"
# libtorch (CPU) for the cloud's networks, installed once into the same cache;
# LIBTORCH for the build, LD_LIBRARY_PATH for the test binaries (semlink-cloud
# itself carries an rpath to it).
eval "$(bash "$(dirname "${BASH_SOURCE[0]}")/libtorch.sh" --env)"
