#!/usr/bin/env bash
# Remove the Fathom service installed by deploy/install.sh. The config (/etc/fathom), the
# state and recordings (/var/lib/fathom), the logs and the user stay unless --purge is given.
set -eu

usage() {
    cat <<'EOF'
usage: deploy/uninstall.sh [--dry-run] [--root DIR] [--purge]

  --dry-run   print what would be done, change nothing
  --root DIR  remove from DIR instead of / (no live systemctl)
  --purge     also delete /etc/fathom, /var/lib/fathom (recordings!), /var/log/fathom and
              the fathom user
EOF
}

DRY=0 ROOT="" PURGE=0
while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) DRY=1 ;;
        --root) ROOT=${2:?--root needs a directory}; shift ;;
        --purge) PURGE=1 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "uninstall.sh: unknown option: $1" >&2; usage >&2; exit 2 ;;
    esac
    shift
done
if [ -n "$ROOT" ]; then ROOT=$(realpath -m "$ROOT"); fi

UNITDIR="$ROOT/etc/systemd/system"
SCRIPT=uninstall
# shellcheck source=deploy/common.sh
. "$(cd "$(dirname "$0")" && pwd)/common.sh"

if live_systemd; then
    if systemctl list-unit-files fathom.service >/dev/null 2>&1; then
        run systemctl disable --now fathom.service || true
    fi
    LIVE=1
else
    LIVE=0
fi
run rm -f "$UNITDIR/multi-user.target.wants/fathom.service" "$UNITDIR/fathom.service"
run rm -rf "$UNITDIR/fathom.service.d" "$ROOT/opt/fathom"
if [ "$LIVE" = 1 ]; then
    run systemctl daemon-reload
    run systemctl reset-failed fathom.service || true
fi

if [ "$PURGE" = 1 ]; then
    run rm -rf "$ROOT/etc/fathom" "$ROOT/var/lib/fathom" "$ROOT/var/lib/private/fathom" \
        "$ROOT/var/log/fathom"
    run rm -f "$ROOT/etc/sysusers.d/fathom.conf"
    if [ -z "$ROOT" ]; then
        if getent passwd fathom >/dev/null 2>&1; then run userdel fathom; fi
    elif [ -f "$ROOT/etc/passwd" ] && grep -q '^fathom:' "$ROOT/etc/passwd"; then
        run userdel --root "$ROOT" fathom
    fi
else
    say "kept /etc/fathom, /var/lib/fathom, /var/log/fathom and the fathom user (--purge removes them)"
fi
say "done"
