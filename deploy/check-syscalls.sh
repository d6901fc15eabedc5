#!/usr/bin/env bash
# Run a command under an emulation of the unit's SystemCallFilter= without systemd: every
# system call outside @system-service minus @privileged and @resources fails with EPERM
# (SystemCallErrorNumber=EPERM), and the refused calls are listed at the end.
#   deploy/check-syscalls.sh [--seconds S] -- fathom run --config test.toml
# Needs strace and systemd-analyze. Exit status: the command's (124 when stopped by --seconds).
set -eu

SECONDS_LIMIT=""
if [ "${1:-}" = "--seconds" ]; then SECONDS_LIMIT=$2; shift 2; fi
if [ "${1:-}" = "--" ]; then shift; fi
[ $# -gt 0 ] || { echo "usage: $0 [--seconds S] -- COMMAND..." >&2; exit 2; }
for tool in strace systemd-analyze; do
    command -v "$tool" >/dev/null || { echo "check-syscalls: $tool is missing" >&2; exit 2; }
done

expand() {  # the system calls of a filter group, groups expanded recursively
    systemd-analyze syscall-filter "$1" | tail -n +2 | sed 's/^ *//; /^#/d; /^$/d' |
        while read -r item; do
            case "$item" in @*) expand "$item" ;; *) echo "$item" ;; esac
        done
}
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
expand @system-service | sort -u > "$WORK/service"
{ expand @privileged; expand @resources; } | sort -u > "$WORK/denied"
allowed=""
for call in $(comm -23 "$WORK/service" "$WORK/denied"); do
    # strace knows only this architecture's calls; the filter's others cannot happen here
    if strace -qq -o /dev/null -e trace="$call" true 2>/dev/null; then
        allowed="$allowed${allowed:+,}$call"
    fi
done

status=0
if [ -n "$SECONDS_LIMIT" ]; then
    timeout -s INT "$SECONDS_LIMIT" strace -f -qq -o "$WORK/trace" -e trace="!$allowed" \
        -e inject="!$allowed:error=EPERM" "$@" || status=$?
else
    strace -f -qq -o "$WORK/trace" -e trace="!$allowed" -e inject="!$allowed:error=EPERM" \
        "$@" || status=$?
fi
echo "check-syscalls: refused by the filter (count, call):"
sed -n 's/^[0-9]* *\([a-z0-9_]*\)(.*/\1/p' "$WORK/trace" | sort | uniq -c | sed 's/^/  /'
exit "$status"
