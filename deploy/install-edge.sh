#!/usr/bin/env bash
# Install or upgrade the semlink edge agent on a robot over ssh.
#
#   deploy/install-edge.sh [--binary PATH] [--config PATH] [--token-file PATH]
#                          [--port N] [--force-config] [--dry-run] user@robot
#
# Copies the aarch64 binary, deploy/semlink-edge.service, the config and (if
# given) the token into a private temp dir on the robot with scp, then one
# `sudo bash` there installs them:
#   /usr/local/bin/semlink-edge                  0755 root:root
#   /etc/systemd/system/semlink-edge.service     0644 root:root
#   /etc/semlink/edge.toml                       0644 root:root  (kept if present, unless --force-config)
#   /etc/semlink/edge.token                      0640 root:semlink
# creates the `semlink` system user (groups video, plugdev) if missing, runs
# `systemctl daemon-reload && systemctl enable --now semlink-edge` (restart
# instead when it was already running, so an upgrade takes effect) and prints
# `systemctl status semlink-edge`.
#
# The token only ever travels as a file (scp); it never appears on a command line.
# --dry-run prints every ssh/scp command (and the script that would run as root on
# the robot) instead of running it; the local checks still run. deploy/verify.sh
# uses it to test this script without a robot.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(dirname "$here")
target_rel=aarch64-unknown-linux-musl/release/semlink-edge

usage() {
  cat <<EOF
usage: deploy/install-edge.sh [options] user@robot

  --binary PATH      aarch64 semlink-edge binary
                     (default: target/$target_rel; also looked up under
                     \$CARGO_TARGET_DIR and ~/.cache/semlink/target, where scripts/ build)
  --config PATH      config installed as /etc/semlink/edge.toml (default: deploy/edge.toml);
                     an existing one on the robot is kept unless --force-config
  --token-file PATH  file holding the cloud bearer token, installed as
                     /etc/semlink/edge.token; required unless the robot already has one
  --port N           ssh port of the robot (default: ssh's own)
  --force-config     overwrite an existing /etc/semlink/edge.toml
  --dry-run          print the ssh/scp commands instead of running them
  -h, --help         this help
EOF
}

die() {
  echo "install-edge: error: $*" >&2
  exit 1
}

binary="" config="$here/edge.toml" token_file="" port="" host=""
force_config=0 dry_run=0

need_value() { [[ $# -ge 2 && -n $2 ]] || die "$1 needs a value (see --help)"; }

while [[ $# -gt 0 ]]; do
  case $1 in
    --binary) need_value "$@"; binary=$2; shift 2 ;;
    --binary=*) binary=${1#*=}; shift ;;
    --config) need_value "$@"; config=$2; shift 2 ;;
    --config=*) config=${1#*=}; shift ;;
    --token-file) need_value "$@"; token_file=$2; shift 2 ;;
    --token-file=*) token_file=${1#*=}; shift ;;
    --port) need_value "$@"; port=$2; shift 2 ;;
    --port=*) port=${1#*=}; shift ;;
    --force-config) force_config=1; shift ;;
    --dry-run) dry_run=1; shift ;;
    -h | --help) usage; exit 0 ;;
    --) shift; break ;;
    -*) usage >&2; die "unknown option: $1" ;;
    *)
      [[ -z $host ]] || die "more than one robot given: '$host' and '$1'"
      host=$1; shift ;;
  esac
done
if [[ $# -gt 0 ]]; then
  [[ -z $host && $# -eq 1 ]] || die "exactly one user@robot expected"
  host=$1
fi
[[ -n $host ]] || { usage >&2; die "no robot given (user@robot)"; }
[[ $host != -* && $host != *[[:space:]]* ]] || die "bad robot address: '$host'"
if [[ -n $port ]]; then
  if ! [[ $port =~ ^[0-9]{1,5}$ ]] || ((10#$port < 1 || 10#$port > 65535)); then
    die "bad --port: '$port'"
  fi
fi

# run CMD...: runs CMD, or with --dry-run prints it (shell-quoted) instead.
run() {
  if ((dry_run)); then
    printf '+'
    printf ' %q' "$@"
    printf '\n'
  else
    "$@"
  fi
}

# --- Local checks: all before touching the robot -------------------------------
if [[ -z $binary ]]; then
  candidates=()
  [[ -n ${CARGO_TARGET_DIR:-} ]] && candidates+=("$CARGO_TARGET_DIR/$target_rel")
  candidates+=("$repo/target/$target_rel" "$HOME/.cache/semlink/target/$target_rel")
  for c in "${candidates[@]}"; do
    if [[ -e $c ]]; then binary=$c; break; fi
  done
  [[ -n $binary ]] || die "no semlink-edge binary found; looked for:$(printf '\n    %s' "${candidates[@]}")
  build it with: cargo build --release -p semlink-edge --target aarch64-unknown-linux-musl
  or pass --binary PATH"
fi
[[ -f $binary ]] || die "binary not found: $binary (build it with: cargo build --release -p semlink-edge --target aarch64-unknown-linux-musl, or pass --binary PATH)"
command -v file >/dev/null 2>&1 || die "the 'file' command is needed to check the binary (apt-get install file)"
desc=$(file -bL -- "$binary")
[[ $desc == *"ARM aarch64"* ]] ||
  die "$binary is not an aarch64 ELF binary; file says: $desc
  the robot needs: cargo build --release -p semlink-edge --target aarch64-unknown-linux-musl"
echo "binary: $binary"
echo "        $desc"

unit="$here/semlink-edge.service"
[[ -f $unit ]] || die "unit file not found: $unit"
[[ -f $config && -r $config ]] || die "config not found or unreadable: $config (pass --config PATH)"
if [[ -n $token_file ]]; then
  [[ -f $token_file && -r $token_file ]] || die "token file not found or unreadable: $token_file"
  [[ -s $token_file ]] || die "token file is empty: $token_file"
  with_token=1
else
  with_token=0
  echo "note: no --token-file: the robot must already have /etc/semlink/edge.token (checked there before any change)"
fi

# --- ssh plumbing ----------------------------------------------------------------
# One master connection: a single password/key prompt for every ssh and scp below.
ctl_dir=$(mktemp -d "${TMPDIR:-/tmp}/semlink-ssh.XXXXXX")
ssh_opts=(-o ControlMaster=auto -o "ControlPath=$ctl_dir/%C" -o ControlPersist=120)
scp_opts=("${ssh_opts[@]}")
if [[ -n $port ]]; then
  ssh_opts+=(-p "$port")
  scp_opts+=(-P "$port")
fi
# A fresh, private dir on the robot: mkdir fails rather than reuse an existing path.
remote_tmp="/tmp/semlink-install.$(date +%Y%m%d%H%M%S).$$.$RANDOM"
remote_created=0

cleanup() {
  local rc=$?
  if ((remote_created)); then
    run ssh "${ssh_opts[@]}" "$host" "rm -rf -- '$remote_tmp'" || true
  fi
  if ((!dry_run)); then
    ssh "${ssh_opts[@]}" -O exit "$host" >/dev/null 2>&1 || true
  fi
  rm -rf -- "$ctl_dir" "${script_file:-}"
  exit "$rc"
}
trap cleanup EXIT

# The part that runs as root on the robot: every check first, then the changes.
script_file=$(mktemp "${TMPDIR:-/tmp}/semlink-remote.XXXXXX")
cat >"$script_file" <<'REMOTE'
# Runs as root on the robot: bash install.sh DIR FORCE_CONFIG WITH_TOKEN
set -euo pipefail
dir=$1 force_config=$2 with_token=$3
say() { echo "robot: $*"; }
die() { echo "robot: error: $*" >&2; exit 1; }

command -v systemctl >/dev/null 2>&1 || die "systemd is required"
ver=$(systemctl --version | awk 'NR == 1 { print $2 }')
[[ $ver =~ ^[0-9]+$ ]] || die "cannot read the systemd version: $(systemctl --version | head -n 1)"
((ver >= 247)) || die "systemd $ver is too old: semlink-edge.service needs >= 247 (LoadCredential=, ProtectProc=)"
[[ $(uname -m) == aarch64 ]] || die "this robot is $(uname -m), the binary is aarch64"
if [[ $with_token != 1 && ! -s /etc/semlink/edge.token ]]; then
  die "no /etc/semlink/edge.token on this robot: run install-edge.sh with --token-file PATH"
fi

for g in video plugdev; do
  if ! getent group "$g" >/dev/null; then
    say "group $g is missing, creating it (camera device nodes are normally owned by it)"
    groupadd --system "$g"
  fi
done
getent group semlink >/dev/null || groupadd --system semlink
if ! id -u semlink >/dev/null 2>&1; then
  say "creating system user semlink"
  useradd --system --no-create-home --home-dir /var/lib/semlink-edge \
    --shell /usr/sbin/nologin --gid semlink --groups video,plugdev semlink
else
  usermod --append --groups video,plugdev semlink
fi

install -d -m 0755 -o root -g root /etc/semlink
install -m 0755 -o root -g root "$dir/semlink-edge" /usr/local/bin/semlink-edge
install -m 0644 -o root -g root "$dir/semlink-edge.service" /etc/systemd/system/semlink-edge.service
if [[ -e /etc/semlink/edge.toml && $force_config != 1 ]]; then
  if cmp -s "$dir/edge.toml" /etc/semlink/edge.toml; then
    say "/etc/semlink/edge.toml is already up to date"
  else
    say "keeping the existing /etc/semlink/edge.toml (it differs from the one shipped; --force-config replaces it)"
  fi
else
  install -m 0644 -o root -g root "$dir/edge.toml" /etc/semlink/edge.toml
  say "installed /etc/semlink/edge.toml"
fi
if [[ $with_token == 1 ]]; then
  install -m 0640 -o root -g semlink "$dir/edge.token" /etc/semlink/edge.token
  say "installed /etc/semlink/edge.token"
else
  chown root:semlink /etc/semlink/edge.token
  chmod 0640 /etc/semlink/edge.token
fi

state=$(systemctl is-active semlink-edge 2>/dev/null || true)
systemctl daemon-reload
say "starting semlink-edge; it reports ready once its first cloud session is up (start timeout 90 s)"
rc=0
if [[ $state == active || $state == activating || $state == reloading ]]; then
  # enable --now would leave the old binary running.
  systemctl enable semlink-edge && systemctl restart semlink-edge || rc=$?
else
  systemctl enable --now semlink-edge || rc=$?
fi
systemctl --no-pager --full status semlink-edge || true
if ((rc != 0)); then
  echo "robot: semlink-edge did not start; last log lines:" >&2
  journalctl -u semlink-edge -n 30 --no-pager >&2 || true
  exit "$rc"
fi
REMOTE

if ((dry_run)); then
  echo "dry run: nothing is copied or run; the commands would be:"
fi

# --- Upload ------------------------------------------------------------------
run ssh "${ssh_opts[@]}" "$host" "umask 077 && mkdir -m 0700 -- '$remote_tmp'"
remote_created=1
run scp -q "${scp_opts[@]}" -- "$binary" "$host:$remote_tmp/semlink-edge"
run scp -q "${scp_opts[@]}" -- "$unit" "$host:$remote_tmp/semlink-edge.service"
run scp -q "${scp_opts[@]}" -- "$config" "$host:$remote_tmp/edge.toml"
if ((with_token)); then
  run scp -q "${scp_opts[@]}" -- "$token_file" "$host:$remote_tmp/edge.token"
fi
run scp -q "${scp_opts[@]}" -- "$script_file" "$host:$remote_tmp/install.sh"

# --- Install as root ------------------------------------------------------------
# -t gives sudo a terminal to ask for a password, when we have one to offer.
tty_opt=()
[[ -t 0 ]] && tty_opt=(-t)
remote_cmd="if [ \"\$(id -u)\" -eq 0 ]; then s=; else s=sudo; fi; \$s bash '$remote_tmp/install.sh' '$remote_tmp' $force_config $with_token"
if ((dry_run)); then
  run ssh "${tty_opt[@]}" "${ssh_opts[@]}" "$host" "$remote_cmd"
  echo "# $remote_tmp/install.sh, run as root on $host:"
  sed 's/^/#   /' "$script_file"
  echo "dry run done: nothing was copied or run"
else
  run ssh "${tty_opt[@]}" "${ssh_opts[@]}" "$host" "$remote_cmd" || die "installation on $host failed (see above)"
  echo "semlink-edge installed on $host; logs: ssh $host journalctl -u semlink-edge -f"
fi
