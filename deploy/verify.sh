#!/usr/bin/env bash
# Offline checks of the files in deploy/. Needs no robot, no root and no running
# systemd; writes only to a temp dir. Exits non-zero if anything is off.
#
#   deploy/verify.sh
#
# 1. systemd-analyze verify on both units: any output at all counts as a failure,
#    because it reports unknown keys and unparsable values as warnings on stderr
#    and still exits 0 (only e.g. a missing ExecStart binary changes the exit code).
# 2. systemd-analyze security --offline: exposure must stay <= 3.0 (information,
#    plus a guard against hardening lines being dropped by accident).
# 3. bash -n and (if installed) shellcheck on the scripts, including the part of
#    install-edge.sh that runs as root on the robot.
# 4. install-edge.sh --dry-run against a real (tiny) aarch64 ELF, plus the cases
#    it must refuse. ssh/scp are replaced by stubs that fail, so a dry run that
#    tried to reach a robot would be caught.
#
# How verify is made to work without installing anything (found by experiment with
# systemd 252 on Debian 12):
#  - Plain `systemd-analyze verify deploy/x.service` fails: "Command
#    /usr/local/bin/semlink-edge is not executable" (it checks ExecStart= exists).
#  - `--root=DIR` does work: ExecStart= paths are then resolved inside DIR, so stub
#    executables at DIR/usr/local/bin/ satisfy it. But then units are also looked up
#    only inside DIR: unit files named by a path outside DIR give "Unit ... not
#    found", and default dependencies give "Unit sysinit.target not found". So the
#    temp root gets a copy of the distro's units (/usr/lib/systemd/system, <1 MB)
#    and ours in DIR/etc/systemd/system, and verify is called with unit names.
#  - User=/Group=/SupplementaryGroups= are not resolved by verify in 252 (a unit
#    with a nonexistent User= passes); the root still gets a minimal passwd/group
#    with the users and groups the units name, in case a later version checks.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
units=(semlink-edge.service semlink-cloud.service)
failures=0

step() { printf '\n== %s\n' "$*"; }
ok() { echo "ok:   $*"; }
bad() {
  echo "FAIL: $*"
  failures=$((failures + 1))
}
indent() { sed 's/^/    | /'; }

command -v systemd-analyze >/dev/null 2>&1 || {
  echo "verify: systemd-analyze not found (apt-get install systemd)" >&2
  exit 1
}

tmp=$(mktemp -d "${TMPDIR:-/tmp}/semlink-verify.XXXXXX")
trap 'rm -rf -- "$tmp"' EXIT

# --- Temp root for systemd-analyze ---------------------------------------------
root=$tmp/root
mkdir -p "$root/usr/lib/systemd" "$root/etc/systemd/system" "$root/usr/local/bin"
cp -a /usr/lib/systemd/system "$root/usr/lib/systemd/"
# Non-merged-/usr systems keep (some) units in /lib/systemd/system.
if [[ -d /lib/systemd/system && ! /lib -ef /usr/lib ]]; then
  mkdir -p "$root/lib/systemd"
  cp -a /lib/systemd/system "$root/lib/systemd/"
fi
for b in semlink-edge semlink-cloud; do
  printf '#!/bin/sh\nexit 0\n' >"$root/usr/local/bin/$b"
  chmod 0755 "$root/usr/local/bin/$b"
done
cat >"$root/etc/passwd" <<'EOF'
root:x:0:0:root:/root:/bin/sh
semlink:x:999:999:semlink edge agent:/var/lib/semlink-edge:/usr/sbin/nologin
EOF
cat >"$root/etc/group" <<'EOF'
root:x:0:
video:x:44:semlink
plugdev:x:46:semlink
semlink:x:999:
EOF
for u in "${units[@]}"; do
  cp "$here/$u" "$root/etc/systemd/system/$u"
done

# verify_units ROOT OUTFILE: 0 when systemd-analyze exits 0 and prints nothing.
verify_units() {
  local vroot=$1 out=$2 rc=0
  (cd "$tmp" && systemd-analyze verify --root="$vroot" --man=no "${units[@]}") >"$out" 2>&1 || rc=$?
  [[ $rc -eq 0 && ! -s $out ]]
}

step "systemd-analyze verify  ($(systemd-analyze --version | head -n 1))"
echo "run: systemd-analyze verify --root=\$TMP/root --man=no ${units[*]}"
if verify_units "$root" "$tmp/verify.out"; then
  ok "both units verify with no output"
else
  bad "systemd-analyze verify reported problems:"
  indent <"$tmp/verify.out"
  if ! grep -qE 'semlink-(edge|cloud)' "$tmp/verify.out"; then
    echo "      (none of these lines names our units: check the distro units copied from the host)"
  fi
fi

# Self-test: the check above must catch what verify only warns about.
broken=$tmp/broken
cp -a "$root" "$broken"
sed -i 's/^\[Service\]$/[Service]\nNoSuchKey=1/' "$broken/etc/systemd/system/semlink-edge.service"
if verify_units "$broken" "$tmp/broken.out"; then
  bad "self-test: a unit with an unknown key was not caught"
else
  ok "self-test: an unknown key is caught ($(head -n 1 "$tmp/broken.out" | sed "s|$broken||"))"
fi

step "systemd-analyze security --offline (exposure must be <= 3.0)"
for u in "${units[@]}"; do
  rc=0
  systemd-analyze security --offline=yes --root="$root" --threshold=30 --no-pager "$u" >"$tmp/sec.out" 2>&1 || rc=$?
  line=$(grep -m1 'Overall exposure' "$tmp/sec.out" || true)
  if [[ $rc -eq 0 && -n $line ]]; then
    ok "${line#→ }"
  else
    bad "security check of $u (rc=$rc): ${line:-no result}"
    tail -n 5 "$tmp/sec.out" | indent
  fi
done

step "shell syntax"
remote=$tmp/remote-install.sh
sed -n "/^cat >\"\$script_file\" <<'REMOTE'\$/,/^REMOTE\$/p" "$here/install-edge.sh" | sed '1d;$d' >"$remote"
[[ -s $remote ]] || bad "could not extract the robot-side script from install-edge.sh"
for s in "$here/install-edge.sh" "$here/verify.sh" "$remote"; do
  name=${s#"$here/"}
  [[ $s == "$remote" ]] && name="install-edge.sh (robot-side part)"
  if bash -n "$s"; then ok "bash -n $name"; else bad "bash -n $name"; fi
  if command -v shellcheck >/dev/null 2>&1; then
    if shellcheck -s bash "$s" >"$tmp/sc.out" 2>&1; then
      ok "shellcheck $name"
    else
      bad "shellcheck $name"
      indent <"$tmp/sc.out"
    fi
  fi
done
command -v shellcheck >/dev/null 2>&1 || echo "note: shellcheck not installed, skipped"

step "install-edge.sh --dry-run"
# A real aarch64 ELF: compiled if the cross gcc is there, else a bare ELF header
# (enough for `file` to say "ARM aarch64").
elf=$tmp/semlink-edge
if command -v aarch64-linux-gnu-gcc >/dev/null 2>&1; then
  echo 'int main(void) { return 0; }' >"$tmp/main.c"
  aarch64-linux-gnu-gcc -static -Os -s -o "$elf" "$tmp/main.c"
  echo "test binary: compiled with aarch64-linux-gnu-gcc -static"
else
  printf '\177ELF\2\1\1\0\0\0\0\0\0\0\0\0\2\0\267\0\1\0\0\0' >"$elf"
  head -c 40 /dev/zero >>"$elf"
  chmod 0755 "$elf"
  echo "test binary: hand-made ELF header (no aarch64-linux-gnu-gcc)"
fi
echo "    $(file -b "$elf")"

# ssh/scp stubs: a dry run must never call them.
mkdir -p "$tmp/bin"
for c in ssh scp; do
  printf '#!/bin/sh\necho "%s was called" >>"%s"\nexit 1\n' "$c" "$tmp/called" >"$tmp/bin/$c"
  chmod 0755 "$tmp/bin/$c"
done
config=$here/edge.toml
if [[ ! -f $config ]]; then
  config=$tmp/edge.toml
  echo '# placeholder: deploy/edge.toml is not there yet' >"$config"
  echo "note: deploy/edge.toml does not exist (yet); the dry runs use a placeholder config"
fi
secret="not-a-real-token-$RANDOM$RANDOM"
printf '%s\n' "$secret" >"$tmp/edge.token"

# expect WHAT RC_WANTED PATTERN -- ARGS...: run install-edge.sh, check status and output.
expect() {
  local what=$1 want=$2 pattern=$3 rc=0
  shift 4
  PATH="$tmp/bin:$PATH" "$here/install-edge.sh" "$@" </dev/null >"$tmp/out" 2>&1 || rc=$?
  if [[ $want == 0 && $rc -ne 0 ]] || [[ $want != 0 && $rc -eq 0 ]]; then
    bad "$what: exit status $rc"
    indent <"$tmp/out"
  elif ! grep -qF -- "$pattern" "$tmp/out"; then
    bad "$what: output lacks '$pattern'"
    indent <"$tmp/out"
  elif grep -qF -- "$secret" "$tmp/out"; then
    bad "$what: the token's contents appear in the output"
  elif [[ -e $tmp/called ]]; then
    bad "$what: ssh/scp were really called: $(cat "$tmp/called")"
    rm -f "$tmp/called"
  else
    ok "$what (exit $rc)"
  fi
}

common=(--dry-run --binary "$elf" --config "$config")
expect "dry run with --token-file" 0 "/edge.token" -- \
  "${common[@]}" --token-file "$tmp/edge.token" --port 2222 semlink@robot.local
cp "$tmp/out" "$tmp/dry-run.out"
expect "dry run without --token-file (token already on the robot)" 0 "must already have /etc/semlink/edge.token" -- \
  "${common[@]}" semlink@robot.local
if grep -E '^\+ scp ' "$tmp/out" | grep -q 'edge\.token$'; then
  bad "without --token-file a token is still copied"
fi
expect "--force-config reaches the robot-side script" 0 '\ 1\ 0' -- \
  "${common[@]}" --force-config semlink@robot.local
expect "refuses an x86-64 binary" 1 "is not an aarch64 ELF binary" -- \
  --dry-run --binary "$(command -v bash)" --config "$config" semlink@robot.local
expect "refuses a missing binary" 1 "binary not found" -- \
  --dry-run --binary "$tmp/nope" --config "$config" semlink@robot.local
expect "refuses a missing config" 1 "config not found" -- \
  --dry-run --binary "$elf" --config "$tmp/nope.toml" semlink@robot.local
: >"$tmp/empty.token"
expect "refuses an empty token file" 1 "token file is empty" -- \
  "${common[@]}" --token-file "$tmp/empty.token" semlink@robot.local
expect "refuses a bad --port" 1 "bad --port" -- "${common[@]}" --port 70000 semlink@robot.local
expect "needs a robot" 1 "no robot given" -- "${common[@]}"

echo
echo "commands of the first dry run (--token-file, --port 2222):"
grep -E '^\+ ' "$tmp/dry-run.out" | sed "s|$tmp|\$TMP|g" | indent

echo
if ((failures)); then
  echo "verify: $failures check(s) FAILED"
  exit 1
fi
echo "verify: all checks passed"
