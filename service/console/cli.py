"""`fathom console`: the shore's live view of every vehicle's telemetry over Zenoh.

Discovers vehicles by their liveliness tokens; per vehicle shows mode, engaged, depth or
altitude against the reference, thrust, link health, the last events and a braille plot of the
last minutes, and marks stale data and lost vehicles. `--once --json` prints one snapshot for
scripts; `--record FILE` appends everything received as JSON lines; `--headless` receives
(and records) without drawing.
"""

from __future__ import annotations

import argparse
import contextlib
import curses
import os
import re
import signal
import sys
import threading
import time

from config.load import load
from protocol.zenoh_session import binds_port_zero
from service.console.model import FleetView
from service.console.render import Line, plain, snapshot_lines
from service.console.subscriber import (
    ConsoleSubscriber,
    Recording,
    console_config,
    dumps_strict,
    session_warning,
)

STATUS_PERIOD_S = 5.0
CLOSE_TIMEOUT_S = 5.0  # the longest Ctrl-C waits for zenoh to close the session
FRAME_S = 0.25
ENDPOINT_FORM = "PROTOCOL/ADDRESS[?METADATA][#CONFIG], e.g. tcp/192.168.2.2:7447"
_ENDPOINT = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*/[^?#]+(\?[^#]*)?(#.*)?")
_HOST_PORT = ("tcp", "udp", "tls", "quic", "ws")  # the protocols whose address is HOST:PORT


def run(args: argparse.Namespace) -> int:
    """Open the session and show, print or record until told to stop."""
    if args.json and not args.once:
        sys.stderr.write("fathom console: --json needs --once\n")
        return 2
    bad = _bad_endpoint(args.connect, args.listen)
    if bad:
        sys.stderr.write(f"fathom console: {bad}\n")
        return 2
    settings = load(args.config)
    view = FleetView(window_s=args.window, stale_s=args.stale,
                     warning=session_warning(settings.telemetry, args.mode, args.listen,
                                             args.connect))
    try:
        conf = console_config(settings.telemetry, args.mode, args.listen, args.connect)
    except Exception as exc:  # zenoh refused the config (an endpoint of the config file)
        sys.stderr.write(f"fathom console: bad zenoh configuration: {_zenoh_reason(exc)}\n")
        return 2
    rec = Recording(args.record) if args.record else None
    sub = ConsoleSubscriber(view, conf, args.vehicle, rec)
    try:
        sub.open()
    except Exception as exc:
        sys.stderr.write(f"fathom console: cannot open zenoh session: {exc}\n")
        return 1
    if args.listen and any(binds_port_zero(ep) for ep in args.listen):
        # the ports the OS picked, for whoever started us (as `fathom sitl` prints its own)
        sys.stderr.write(f"fathom console: listening on {' '.join(sub.listening())}\n")
        sys.stderr.flush()
    _stop_on_signals()
    rc = 0
    try:
        if args.once:
            rc = _once(sub, view, args)
            return rc
        stop = threading.Event()
        poller = threading.Thread(target=_poll_status, args=(sub, stop), daemon=True)
        poller.start()
        end = time.monotonic() + args.duration if args.duration else None
        try:
            if args.headless or not sys.stdout.isatty():
                while end is None or time.monotonic() < end:
                    time.sleep(0.2)
            else:
                curses.wrapper(_dashboard, view, args, end)
        finally:
            stop.set()
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        if not _shutdown(sub, rec):
            # the recording is closed and flushed; do not let the native runtime keep the
            # operator's Ctrl-C waiting (or a script's SIGINT) at interpreter teardown either
            sys.stderr.write(f"fathom console: zenoh did not close its session within "
                             f"{CLOSE_TIMEOUT_S:g} s; exiting\n")
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(rc)


def _bad_endpoint(connect: list[str] | None, listen: list[str] | None) -> str | None:
    """What is wrong with the first malformed --connect/--listen endpoint, or None."""
    for flag, endpoints in (("--connect", connect), ("--listen", listen)):
        for ep in endpoints or []:
            if not _ENDPOINT.fullmatch(ep):
                return f"{flag} {ep!r} is not a zenoh endpoint; expected {ENDPOINT_FORM}"
            proto, _, rest = ep.partition("/")
            host, sep, port = re.split(r"[?#]", rest, maxsplit=1)[0].rpartition(":")
            if proto in _HOST_PORT and not (sep and host and port.isdigit()
                                            and int(port) <= 65535):
                return (f"{flag} {ep!r}: {proto} needs HOST:PORT (port 0..65535); "
                        f"expected {ENDPOINT_FORM}")
    return None


def _zenoh_reason(exc: Exception) -> str:
    """zenoh's own sentence from its error, without the Rust source locations."""
    text = str(exc)
    found = re.search(r'msg: "(.*?)"', text)
    reason = found.group(1) if found else text.splitlines()[0] if text else type(exc).__name__
    return re.sub(r" at /\S+\.rs:\d+\.?", "", reason)


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM ends the console like Ctrl-C."""
    raise KeyboardInterrupt


def _stop_on_signals() -> None:
    """Ctrl-C (SIGINT) and SIGTERM end the console cleanly, also when it was started as a
    background job, whose shell hands it SIGINT ignored (Python then never raises
    KeyboardInterrupt, and a script's `kill -INT` would be lost)."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)


def _shutdown(sub: ConsoleSubscriber, rec: Recording | None) -> bool:
    """Close the session within CLOSE_TIMEOUT_S, then the recording; False when zenoh's close
    did not return in time (a native call the operator's Ctrl-C must not wait on)."""
    closer = threading.Thread(target=sub.close, name="console-close", daemon=True)
    closer.start()
    closer.join(CLOSE_TIMEOUT_S)
    if rec:
        rec.close()
    return not closer.is_alive()


def _once(sub: ConsoleSubscriber, view: FleetView, args: argparse.Namespace) -> int:
    """Listen for `--wait` seconds, ask the status queryables, print one snapshot."""
    time.sleep(max(0.0, args.wait))
    sub.query_status()
    now = time.monotonic()
    snap = view.snapshot(now)
    if args.json:
        snap["time"] = time.time()
        print(dumps_strict(snap, indent=2, ensure_ascii=False))
    else:
        hist = {n: view.history(n) for n in view.names()}
        print(plain(snapshot_lines(snap, hist, 100, 4, args.window)))
    if not view.names():  # the (empty) snapshot is printed all the same, for scripts
        sys.stdout.flush()
        sys.stderr.write(f"fathom console: no vehicle seen in {args.wait:g} s\n")
        return 1
    return 0


def _poll_status(sub: ConsoleSubscriber, stop: threading.Event) -> None:
    """Refresh every vehicle's status queryable now and then (off the drawing thread)."""
    while not stop.is_set():
        sub.query_status()
        stop.wait(STATUS_PERIOD_S)


def _dashboard(scr: curses.window, view: FleetView, args: argparse.Namespace,
               end: float | None) -> None:
    """The curses loop: redraw every frame, q or Ctrl-C to leave."""
    curses.curs_set(0)
    scr.nodelay(True)
    styles = _styles()
    while end is None or time.monotonic() < end:
        if scr.getch() in (ord("q"), ord("Q"), 27):
            return
        height, width = scr.getmaxyx()
        snap = view.snapshot(time.monotonic())
        hist = {n: view.history(n) for n in view.names()}
        lines: list[Line] = [[("title", f"fathom console — {len(hist)} vehicle(s)   "
                                        f"{time.strftime('%H:%M:%S')}   q quits")], []]
        lines += snapshot_lines(snap, hist, width - 1, 4, args.window)
        scr.erase()
        for y, line in enumerate(lines[:height - 1]):
            x = 0
            for style, text in line:
                if x >= width - 1:
                    break
                with contextlib.suppress(curses.error):
                    scr.addstr(y, x, text[:width - 1 - x], styles.get(style, 0))
                x += len(text)
        scr.refresh()
        time.sleep(FRAME_S)


def _styles() -> dict[str, int]:
    """Curses attributes per render style (colours where the terminal has them)."""
    plain_styles = {"title": curses.A_BOLD, "bad": curses.A_REVERSE | curses.A_BOLD,
                    "warn": curses.A_BOLD, "dim": curses.A_DIM, "ref": curses.A_DIM}
    if not curses.has_colors():
        return plain_styles
    curses.start_color()
    curses.use_default_colors()
    for i, colour in enumerate((curses.COLOR_GREEN, curses.COLOR_YELLOW, curses.COLOR_RED,
                                curses.COLOR_CYAN), start=1):
        curses.init_pair(i, colour, -1)
    return {"title": curses.color_pair(1) | curses.A_BOLD,
            "warn": curses.color_pair(2) | curses.A_BOLD,
            "bad": curses.color_pair(3) | curses.A_BOLD | curses.A_REVERSE,
            "ref": curses.color_pair(4), "dim": curses.A_DIM}
