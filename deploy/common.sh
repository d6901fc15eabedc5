# Shared by install.sh and uninstall.sh (sourced, not run): say, show and run a step,
# honouring $DRY (1: print only) and naming the script in messages ($SCRIPT).
# shellcheck shell=bash

say() { printf '%s: %s\n' "$SCRIPT" "$*"; }
show() {
    printf '+'
    for a in "$@"; do
        case "$a" in *[[:space:]]*|'') printf " '%s'" "$a" ;; *) printf ' %s' "$a" ;; esac
    done
    printf '\n'
}
run() { show "$@"; if [ "$DRY" = 0 ]; then "$@"; fi; }
live_systemd() { [ -z "$ROOT" ] && [ -d /run/systemd/system ] && command -v systemctl >/dev/null; }
