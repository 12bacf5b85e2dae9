# Sourced by the scripts: one cargo target dir outside the clone, so that repeat
# runs (and CI on the same machine) build incrementally; a fresh machine still
# builds everything from scratch.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/semlink/target}"
mkdir -p "$CARGO_TARGET_DIR"
