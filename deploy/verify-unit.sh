#!/usr/bin/env bash
# CI check of deploy/fathom.service: installs systemd's tools when missing (apt-get), runs
# `systemd-analyze verify` and fails when the `systemd-analyze security` exposure is above 2.5.
# systemd need not be running (containers): the unit is analysed offline.
set -eu
cd "$(dirname "$0")/.."
TARGET=2.5

if ! command -v systemd-analyze >/dev/null 2>&1; then
    echo "verify-unit: systemd-analyze missing; installing systemd"
    SUDO=""
    if [ "$(id -u)" != 0 ]; then SUDO=sudo; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends systemd \
        >/dev/null
fi

# verify insists that ExecStart exists: point a copy at a launcher of this checkout in a
# scratch root (tests/test_deploy.py verifies the unit against a real install as well).
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
mkdir -p "$WORK/opt/fathom/venv/bin"
printf '#!/bin/sh\nexec python3 -m service "$@"\n' > "$WORK/opt/fathom/venv/bin/fathom"
chmod +x "$WORK/opt/fathom/venv/bin/fathom"
sed "s#/opt/fathom/#$WORK/opt/fathom/#g" deploy/fathom.service > "$WORK/fathom.service"

systemd-analyze verify "$WORK/fathom.service"
report=$(systemd-analyze security --offline=true "$WORK/fathom.service")
score=$(printf '%s\n' "$report" | sed -n 's/.*Overall exposure level for fathom\.service: \([0-9.]*\).*/\1/p')
echo "verify-unit: fathom.service verified; systemd-analyze security exposure $score (target <= $TARGET)"
awk -v s="$score" -v t="$TARGET" 'BEGIN { exit !(s != "" && s + 0 <= t + 0) }' || {
    printf '%s\n' "$report" | grep '✗' >&2
    echo "verify-unit: exposure $score is above $TARGET" >&2
    exit 1
}
