#!/usr/bin/env bash
# Install Fathom as a systemd service: /opt/fathom (a venv per release), /etc/fathom, state in
# /var/lib/fathom, logs in /var/log/fathom, the unit enabled. Idempotent; see docs/deploy.md.
set -eu

usage() {
    cat <<'EOF'
usage: deploy/install.sh [options]

  --dry-run               print what would be done, change nothing
  --root DIR              install into DIR instead of / (staging or tests: no live systemctl,
                          no host user; the unit is enabled by its wants/ link)
  --wheel FILE            install this wheel instead of building one from the source tree
  --wheels DIR            offline: take every dependency from DIR (pip --no-index --find-links)
  --system-site-packages  let the venv see the interpreter's packages (distro numpy/scipy)
  --no-deps               install the wheel only; dependencies must already be visible
  --python PY             interpreter for the venv (default: python3; needs >= 3.11)
  --no-start              enable the unit but do not (re)start it
  --rollback              switch back to the previous release and restart
  -h, --help              this text
EOF
}

DRY=0 ROOT="" WHEEL="" WHEELS="" SITE=0 NODEPS=0 PY=python3 START=1 ROLLBACK=0
while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) DRY=1 ;;
        --root) ROOT=${2:?--root needs a directory}; shift ;;
        --wheel) WHEEL=${2:?--wheel needs a file}; shift ;;
        --wheels) WHEELS=${2:?--wheels needs a directory}; shift ;;
        --system-site-packages) SITE=1 ;;
        --no-deps) NODEPS=1 ;;
        --python) PY=${2:?--python needs an interpreter}; shift ;;
        --no-start) START=0 ;;
        --rollback) ROLLBACK=1 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "install.sh: unknown option: $1" >&2; usage >&2; exit 2 ;;
    esac
    shift
done
if [ -n "$ROOT" ]; then ROOT=$(realpath -m "$ROOT"); fi

SRC=$(cd "$(dirname "$0")/.." && pwd)
OPT="$ROOT/opt/fathom"
RELEASES="$OPT/releases"
ETC="$ROOT/etc/fathom"
CONF="$ETC/fathom.toml"
STATE="$ROOT/var/lib/fathom"
LOGS="$ROOT/var/log/fathom"
UNITDIR="$ROOT/etc/systemd/system"
UNIT="$UNITDIR/fathom.service"
SYSUSERS="$ROOT/etc/sysusers.d/fathom.conf"

SCRIPT=install
# shellcheck source=deploy/common.sh
. "$SRC/deploy/common.sh"
run_quiet() { show "$@"; if [ "$DRY" = 0 ]; then "$@" >/dev/null; fi; }
# "uid:gid" of the service user as this root knows it (empty: unknown, or we may not chown).
owner() {
    if [ "$DRY" = 1 ]; then echo fathom:fathom
    elif [ "$(id -u)" != 0 ]; then echo ""
    elif [ -z "$ROOT" ]; then
        if getent passwd fathom >/dev/null 2>&1; then echo fathom:fathom; fi
    elif [ -f "$ROOT/etc/passwd" ]; then
        awk -F: '$1 == "fathom" { print $3 ":" $4 }' "$ROOT/etc/passwd"
    fi
}

restart_or_start() {
    if live_systemd; then
        if systemctl is-active --quiet fathom.service; then
            run systemctl restart fathom.service
        elif [ "$START" = 1 ]; then
            run systemctl start fathom.service
        fi
    else
        say "systemd is not running here: start it with 'systemctl start fathom' on the vehicle"
    fi
}

# Refuse to switch to a release that rejects the config (it would crash-loop).
check_config() {
    if [ "$DRY" = 1 ]; then
        show "check that $CONF loads with $(basename "$1")"
        return 0
    fi
    "$1/bin/python" -I -c '
import sys
from config.load import load
try:
    load(sys.argv[1])
except Exception as exc:
    sys.exit(f"install.sh: {exc}")' "$CONF" \
        || { echo "install.sh: $CONF does not load with $(basename "$1"); not switching" >&2
             exit 1; }
}

# --system-site-packages with a venv's interpreter as --python: a venv made by it sees the
# *base* interpreter's packages, not that venv's, so a .pth file in the release adds the
# venv's site-packages (plain directories: their own .pth files, an editable checkout's among
# them, are not processed, so the release still imports its own wheel).
parent_site() {
    dirs=$("$PY" -c 'import site, sys
if sys.prefix != sys.base_prefix: print("\n".join(site.getsitepackages()))')
    [ -n "$dirs" ] || return 0
    say "$PY is a venv's interpreter: the release also sees that venv's site-packages"
    if [ "$DRY" = 1 ]; then
        show "write $1/lib/.../site-packages/fathom-parent-venv.pth"
        return 0
    fi
    purelib=$("$1/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
    show "write $purelib/fathom-parent-venv.pth"
    printf '%s\n' "$dirs" >"$purelib/fathom-parent-venv.pth"
}

if [ "$DRY" = 0 ] && [ -z "$ROOT" ] && [ "$(id -u)" != 0 ]; then
    echo "install.sh: installing into / needs root (sudo), or use --root DIR / --dry-run" >&2
    exit 1
fi

if [ "$ROLLBACK" = 1 ]; then
    [ -L "$OPT/previous" ] || { echo "install.sh: no previous release to roll back to" >&2; exit 1; }
    prev=$(readlink "$OPT/previous"); cur=$(readlink "$OPT/venv")
    say "rolling back: $(basename "$cur") -> $(basename "$prev")"
    if [ -e "$CONF" ]; then check_config "$prev"; fi
    run ln -sfn "$prev" "$OPT/venv"
    run ln -sfn "$cur" "$OPT/previous"
    restart_or_start
    exit 0
fi

PY=$(command -v "$PY") || { echo "install.sh: no interpreter $PY" >&2; exit 1; }
"$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
    || { echo "install.sh: $PY is older than Python 3.11" >&2; exit 1; }

WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

# pip runs from the interpreter when it has one, else from a scratch venv (ensurepip): stock
# Debian and Raspberry Pi OS ship python3-venv without python3-pip.
PIP_PY="$PY"
if ! "$PY" -m pip --version >/dev/null 2>&1; then
    say "$PY has no pip: using a scratch venv's"
    run "$PY" -m venv "$WORK/pip"
    PIP_PY="$WORK/pip/bin/python"
fi

# 1. The wheel: built from a clean copy of the source tree (keeps build/ out of the checkout).
if [ -z "$WHEEL" ]; then
    say "building the wheel from $SRC"
    if [ "$DRY" = 1 ]; then
        printf '+ %s\n' "$PIP_PY -m pip wheel . --no-deps -w $WORK/dist (in a copy of $SRC)"
        WHEEL="$WORK/dist/fathom-<version>-<python>-<platform>.whl"
    else
        mkdir -p "$WORK/src" "$WORK/dist"
        tar -C "$SRC" --exclude=./.git --exclude=./build --exclude=./dist --exclude=./out \
            --exclude='*.egg-info' --exclude=__pycache__ --exclude=.venv --exclude=.pytest_cache \
            --exclude=.mypy_cache --exclude=.ruff_cache --exclude=.hypothesis \
            --exclude='*.so' --exclude=./config/native.json -cf - . \
            | tar -C "$WORK/src" -xf -
        (cd "$WORK/src" && "$PIP_PY" -m pip wheel . --no-deps -q -w "$WORK/dist")
        WHEEL=$(ls "$WORK"/dist/fathom-*.whl)
    fi
fi
[ "$DRY" = 1 ] || [ -f "$WHEEL" ] || { echo "install.sh: no wheel at $WHEEL" >&2; exit 1; }

# A release is named by version and content (the wheel's RECORD lists every file's hash, so
# rebuilding the same source gives the same release and a re-run installs nothing).
if [ "$DRY" = 1 ] && [ ! -f "$WHEEL" ]; then
    RELEASE="fathom-<version>-<content-hash>"
else
    RELEASE=$("$PY" - "$WHEEL" "$SRC/constraints.txt" "$SITE$NODEPS" <<'EOF'
import hashlib, sys, zipfile
wheel, constraints, opts = sys.argv[1:]
with zipfile.ZipFile(wheel) as z:
    record = next(n for n in z.namelist() if n.endswith(".dist-info/RECORD"))
    h = hashlib.sha256(z.read(record))
    version = record.split("/")[0].removesuffix(".dist-info").split("-")[1]
h.update(open(constraints, "rb").read())
h.update(opts.encode())
print(f"fathom-{version}-{h.hexdigest()[:12]}")
EOF
)
fi
REL="$RELEASES/$RELEASE"
say "release $RELEASE into ${ROOT:-/}"

# 2. The service user (systemd-sysusers where it exists, so --root works too).
if [ -f "$SYSUSERS" ] && cmp -s "$SRC/deploy/fathom.sysusers" "$SYSUSERS"; then
    say "sysusers entry unchanged"
else
    run install -D -m 0644 "$SRC/deploy/fathom.sysusers" "$SYSUSERS"
fi
if [ -n "$ROOT" ] && { [ "$(id -u)" != 0 ] || ! command -v systemd-sysusers >/dev/null; }; then
    say "the fathom user is created when the staged system boots (systemd-sysusers.service)"
elif command -v systemd-sysusers >/dev/null; then
    if [ -n "$ROOT" ]; then
        run systemd-sysusers --root="$ROOT" "$SYSUSERS"
    else
        run systemd-sysusers "$SYSUSERS"
    fi
elif [ -z "$ROOT" ] && ! getent passwd fathom >/dev/null 2>&1; then
    run useradd --system --user-group --home-dir /var/lib/fathom --no-create-home \
        --shell /usr/sbin/nologin --comment "Fathom depth hold" fathom
fi

# 3. Directories. systemd re-owns State/LogsDirectory at start; we set them up front anyway.
run mkdir -p "$RELEASES" "$ETC" "$OPT/share/doc"
run install -d -m 0750 "$STATE" "$LOGS"
OWNER=$(owner)
if [ -n "$OWNER" ]; then run chown "$OWNER" "$STATE" "$LOGS"; fi

# 4. The release's own venv; only a complete one is ever switched to.
if [ -f "$REL/.complete" ]; then
    say "release $RELEASE already installed"
else
    venv_opts=()
    if [ "$SITE" = 1 ]; then venv_opts+=(--system-site-packages); fi
    pip_opts=(-q -c "$SRC/constraints.txt")
    if [ "$NODEPS" = 1 ]; then pip_opts+=(--no-deps); fi
    if [ -n "$WHEELS" ]; then pip_opts+=(--no-index --find-links "$WHEELS"); fi
    run rm -rf "$REL"  # a release without .complete is an interrupted install
    if "$PIP_PY" -m pip --python "$PY" --version >/dev/null 2>&1; then
        # pip >= 22.3 installs into another interpreter: the release needs no pip of its own
        # (releases are immutable; a change is a new release), and skipping ensurepip is
        # most of a venv's creation time on a slow board.
        run "$PY" -m venv --without-pip "${venv_opts[@]}" "$REL"
        pip=("$PIP_PY" -m pip --python "$REL/bin/python")
    else
        run "$PY" -m venv "${venv_opts[@]}" "$REL"
        pip=("$REL/bin/python" -m pip)
    fi
    if [ "$SITE" = 1 ]; then parent_site "$REL"; fi
    run env PIP_DISABLE_PIP_VERSION_CHECK=1 "${pip[@]}" install "${pip_opts[@]}" "$WHEEL"
    run cp "$SRC/constraints.txt" "$REL/constraints.txt"
    run_quiet "$REL/bin/fathom" run --help
    run touch "$REL/.complete"
fi

# 5. The config: never overwrite the operator's; the example is always current beside it.
run install -m 0644 "$SRC/deploy/fathom.toml.example" "$ETC/fathom.toml.example"
if [ -e "$CONF" ]; then
    say "keeping existing $CONF"
else
    run install -m 0640 "$SRC/deploy/fathom.toml.example" "$CONF"
    if [ -n "$OWNER" ]; then run chgrp "${OWNER#*:}" "$CONF"; fi
fi
check_config "$REL"

# 6. Switch: venv -> this release, previous -> the one before (for --rollback); prune others.
cur=""
[ -L "$OPT/venv" ] && cur=$(readlink "$OPT/venv")
if [ "$cur" = "$REL" ]; then
    say "release $RELEASE is already current"
    SWITCHED=0
else
    [ -n "$cur" ] && run ln -sfn "$cur" "$OPT/previous"
    run ln -sfn "$REL" "$OPT/venv"
    SWITCHED=1
fi
if [ -d "$RELEASES" ]; then
    keep_prev=""
    [ -L "$OPT/previous" ] && keep_prev=$(readlink "$OPT/previous")
    [ "$DRY" = 1 ] && [ -n "$cur" ] && keep_prev="$cur"
    for old in "$RELEASES"/*; do
        [ -d "$old" ] || continue
        case "$old" in "$REL"|"$keep_prev") continue ;; esac
        run rm -rf "$old"
    done
fi
[ -f "$SRC/docs/deploy.md" ] && run install -m 0644 "$SRC/docs/deploy.md" "$OPT/share/doc/deploy.md"

# 7. The unit, enabled.
UNIT_CHANGED=0
if [ -f "$UNIT" ] && cmp -s "$SRC/deploy/fathom.service" "$UNIT"; then
    say "unit unchanged"
else
    run install -D -m 0644 "$SRC/deploy/fathom.service" "$UNIT"
    UNIT_CHANGED=1
fi
if live_systemd; then
    if [ "$UNIT_CHANGED" = 1 ]; then run systemctl daemon-reload; fi
    run systemctl enable fathom.service
    if [ "$SWITCHED" = 1 ] || [ "$UNIT_CHANGED" = 1 ] || ! systemctl is-active --quiet fathom
    then
        restart_or_start
    fi
else
    run mkdir -p "$UNITDIR/multi-user.target.wants"
    run ln -sfn /etc/systemd/system/fathom.service \
        "$UNITDIR/multi-user.target.wants/fathom.service"
    if [ -z "$ROOT" ]; then restart_or_start; fi
fi
say "done: $RELEASE"
