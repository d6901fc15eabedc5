"""`fathom run`: its options, the settings they make, and the service until SIGINT/SIGTERM.

Shutdown (SIGINT/SIGTERM): the thrusters are released, the links closed, exit 0. SIGHUP
re-reads the config (`service.runtime.reloading`): safe changes apply, the rest are refused.
A link that cannot be opened is exit 1; a bad config exit 2 (`service.cli`); a state
directory another service holds (`config.state.StateLock`) is one line and exit 2.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
import tomllib
from collections.abc import Sequence

from config.load import load, with_overrides
from config.schema import ConfigError
from config.settings import Settings
from config.state import StateLock, StateLocked, legacy_note, state_dir
from protocol.mavlink.url import parse_url
from service.runtime import journal
from service.runtime.app import Runtime
from service.runtime.host import Plugin

log = logging.getLogger("fathom.runtime")


async def serve(settings: Settings, config_path: str | None = None,
                overrides: dict[str, object] | None = None,
                plugins: Sequence[Plugin] | None = None) -> int:
    """Run the service until SIGINT/SIGTERM; SIGHUP reloads."""
    runtime = Runtime(settings, config_path, overrides, plugins)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, runtime.request_stop)
    reloads: set[asyncio.Task[None]] = set()

    def on_hup() -> None:
        task = loop.create_task(runtime.reload())
        reloads.add(task)
        task.add_done_callback(reloads.discard)

    loop.add_signal_handler(signal.SIGHUP, on_hup)
    try:
        await runtime.start()
        await runtime.wait()
    finally:
        await runtime.close()
    return 0


def parse_overrides(items: list[str]) -> dict[str, object]:
    """`KEY=VALUE` pairs; VALUE is a TOML value when it parses as one, else a string."""
    out: dict[str, object] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set: got {item!r}; expected KEY=VALUE")
        try:
            value: object = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key.strip()] = value
    return out


def settings_from_args(args: argparse.Namespace) -> Settings:
    """The config file (shipped default without --config) with `--set` overrides, and the
    link URLs checked (ConfigError naming the key)."""
    settings = load(args.config)
    if args.set:
        settings = with_overrides(settings, parse_overrides(args.set))
    for key in ("autopilot_url", "gcs_url"):
        try:
            parse_url(getattr(settings.mavlink, key))
        except ValueError as exc:
            raise ConfigError(f"mavlink.{key}: {exc}") from None
    return settings


def run(args: argparse.Namespace, plugins: Sequence[Plugin] | None = None) -> int:
    """`fathom run`: the onboard service until SIGINT/SIGTERM (exit 0); `plugins` replace
    the shipped ones (`app.default_plugins`) — a test's entry point adds its own."""
    settings = settings_from_args(args)
    journal.setup(settings.service.log_level)
    lock = StateLock(state_dir(settings))  # one service per state directory, held to exit
    try:
        lock.acquire()
    except StateLocked as exc:
        sys.stderr.write(f"fathom run: {exc}\n")
        return 2
    except OSError as exc:
        sys.stderr.write(f"fathom run: cannot lock {lock.path}: {exc.strerror or exc}\n")
        return 2
    note = legacy_note(settings)
    if note:
        log.warning("%s", note)
    try:
        return asyncio.run(serve(settings, args.config, parse_overrides(args.set), plugins))
    except OSError as exc:
        log.error("cannot open a link: %s", exc)
        sys.stderr.write(f"fathom run: cannot open a link: {exc.strerror or exc}\n")
        return 1
