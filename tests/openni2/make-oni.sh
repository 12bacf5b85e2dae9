#!/usr/bin/env bash
# tests/openni2/make-oni.sh OUT_DIR [N=30]
#
# Builds the semlink synthetic OpenNI2 driver and the record/play helpers
# (into OUT_DIR/build), installs the driver into OpenNI2's driver directory
# (only if the installed copy differs), records N frames of colour + N frames
# of depth to OUT_DIR/synthetic.oni, verifies the recording with play_oni
# (log: OUT_DIR/play_oni.log) and prints the .oni path as the last stdout line.
# Progress and errors go to stderr.
#
# Exit codes: 0 ok, 2 usage, 3 libopenni2-dev missing, 1 any other failure.
# Needs root or sudo (the driver goes under /usr/lib; Debian's libOpenNI2
# ignores OPENNI2_DRIVERS_PATH).  Override the driver directory with
# SEMLINK_OPENNI2_DRIVERS_DIR if OpenNI2 lives elsewhere.
set -euo pipefail

usage() { echo "usage: $0 OUT_DIR [N=30]" >&2; exit 2; }
[[ $# -ge 1 && $# -le 2 ]] || usage
out_dir=$1
n=${2:-30}
if ! [[ $n =~ ^[0-9]+$ ]] || (( n < 1 || n > 6400 )); then
  echo "make-oni: N must be an integer in 1..6400, got '$n'" >&2
  exit 2
fi

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
self=$here/$(basename "${BASH_SOURCE[0]}")
inc=/usr/include/openni2

if [[ ! -f $inc/OpenNI.h || ! -f $inc/Driver/OniDriverAPI.h ]] \
   || ! compgen -G '/usr/lib/*/libOpenNI2.so' >/dev/null; then
  echo "make-oni: libopenni2-dev is not installed (need $inc/OpenNI.h, $inc/Driver/OniDriverAPI.h" \
       "and libOpenNI2.so); install it with: apt-get install libopenni2-dev" >&2
  exit 3
fi
command -v g++ >/dev/null || { echo "make-oni: g++ not found" >&2; exit 1; }

if [[ -n ${SEMLINK_OPENNI2_DRIVERS_DIR:-} ]]; then
  drivers_dir=$SEMLINK_OPENNI2_DRIVERS_DIR
else
  multiarch=$(g++ -print-multiarch 2>/dev/null || true)
  drivers_dir=/usr/lib/${multiarch:-x86_64-linux-gnu}/OpenNI2/Drivers
fi
if [[ ! -d $drivers_dir ]]; then
  echo "make-oni: OpenNI2 driver directory $drivers_dir not found (is libopenni2-0 installed?)" >&2
  exit 3
fi

mkdir -p "$out_dir"
out_dir=$(cd "$out_dir" && pwd)
build=$out_dir/build
mkdir -p "$build"

# One run per OUT_DIR at a time (tests may call this concurrently).
exec 9>"$out_dir/.make-oni.lock"
flock 9

cxx=(g++ -O2 -std=c++14 -Wall -I"$inc")
# Rebuild a target only when its source (or this script) is newer.
build_if_stale() { # target source cmd...
  local target=$1 src=$2
  shift 2
  if [[ ! -f $target || $src -nt $target || $self -nt $target ]]; then
    "$@" || { rm -f "$target"; return 1; }
  fi
}
pids=()
build_if_stale "$build/libSemlinkSynthetic.so.0" "$here/synthetic_driver.cpp" \
  "${cxx[@]}" -shared -fPIC -Wl,-soname,libSemlinkSynthetic.so.0 "$here/synthetic_driver.cpp" \
  -o "$build/libSemlinkSynthetic.so.0" -lpthread &
pids+=($!)
build_if_stale "$build/record_oni" "$here/record_oni.cpp" \
  "${cxx[@]}" "$here/record_oni.cpp" -o "$build/record_oni" -lOpenNI2 -lpthread &
pids+=($!)
build_if_stale "$build/play_oni" "$here/play_oni.cpp" \
  "${cxx[@]}" "$here/play_oni.cpp" -o "$build/play_oni" -lOpenNI2 -lpthread &
pids+=($!)
failed=0
for pid in "${pids[@]}"; do wait "$pid" || failed=1; done
(( failed == 0 )) || { echo "make-oni: compilation failed" >&2; exit 1; }

# Install the driver where libOpenNI2 looks (it loads every *.so.0 there).
# Copy to a hidden temporary name and rename, so that an OpenNI process
# starting meanwhile never sees a half-written library.
sudo_cmd=()
if [[ $(id -u) != 0 ]]; then
  command -v sudo >/dev/null || { echo "make-oni: need root or sudo to install into $drivers_dir" >&2; exit 1; }
  sudo_cmd=(sudo)
fi
installed=$drivers_dir/libSemlinkSynthetic.so.0
if ! cmp -s "$build/libSemlinkSynthetic.so.0" "$installed"; then
  tmp_so=$drivers_dir/.libSemlinkSynthetic.$$.tmp
  "${sudo_cmd[@]}" install -m 0644 "$build/libSemlinkSynthetic.so.0" "$tmp_so"
  "${sudo_cmd[@]}" mv -f "$tmp_so" "$installed"
  echo "make-oni: installed $installed" >&2
fi
if [[ $(readlink "$drivers_dir/libSemlinkSynthetic.so" 2>/dev/null || true) != libSemlinkSynthetic.so.0 ]]; then
  "${sudo_cmd[@]}" ln -sfn libSemlinkSynthetic.so.0 "$drivers_dir/libSemlinkSynthetic.so"
fi

oni=$out_dir/synthetic.oni
tmp=$out_dir/.synthetic.oni.tmp
log=$out_dir/play_oni.log
# A second try covers the (so far unobserved) case of the recorder missing
# the first frame on a badly overloaded machine.
for attempt in 1 2; do
  rm -f "$tmp" "$log"
  if "$build/record_oni" "$tmp" "$n" >&2 && "$build/play_oni" "$tmp" >"$log" 2>&1; then
    grep '^summary' "$log" >&2
    mv -f "$tmp" "$oni"
    echo "$oni"
    exit 0
  fi
  [[ -f $log ]] && tail -n 20 "$log" >&2
  echo "make-oni: attempt $attempt: recording or its verification failed (log: $log)" >&2
done
rm -f "$tmp"
exit 1
