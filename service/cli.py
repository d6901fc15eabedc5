"""The `fathom` command line (INTERFACES §1): one subcommand per module, imported on demand.

Each subcommand module defines `add_arguments(parser)` and `run(args) -> int` (a
`Subcommand`); each is reached through a small function that imports it statically inside
(lazy: `fathom --help` stays fast, and every edge is visible to mypy, ruff and the import
test). Exit codes: 0 ok, 1 runtime failure, 2 usage or configuration error (one line, no
traceback).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Protocol

from config.schema import ConfigError


class Subcommand(Protocol):
    """What a subcommand module provides."""

    def add_arguments(self, parser: argparse.ArgumentParser, /) -> None:
        """Its options."""

    def run(self, args: argparse.Namespace, /) -> int:
        """Do it; the exit code."""


def _run() -> Subcommand:
    from service.runtime import cli
    return cli


def _demo() -> Subcommand:
    from service.demo import cli
    return cli


def _sitl() -> Subcommand:
    from sim import autopilot
    return autopilot


def _sim() -> Subcommand:
    from service.offline import sim_cli
    return sim_cli


def _gains() -> Subcommand:
    from service.offline import design
    return design


def _identify() -> Subcommand:
    from service.offline import identify
    return identify


def _replay() -> Subcommand:
    from service.offline import replay
    return replay


def _gcs() -> Subcommand:
    from service.gcs import cli
    return cli


def _console() -> Subcommand:
    from service.console import cli
    return cli


# name → (its module, imported on demand; one-line help)
COMMANDS: dict[str, tuple[Callable[[], Subcommand], str]] = {
    "run": (_run, "the onboard service (the daemon systemd starts)"),
    "demo": (_demo,
             "SITL vehicle + service + console view on the default profile; summary and plot"),
    "sitl": (_sitl, "the simulated vehicle behind a MAVLink endpoint (ArduSub-like)"),
    "sim": (_sim, "in-process closed-loop simulation with metrics"),
    "gains": (_gains, "LQR gain design: gains, closed-loop poles, margins"),
    "identify": (_identify,
                 "least-squares model identification from a trial log (.tlog or CSV)"),
    "replay": (_replay, "re-run observer and controller over a recorded flight"),
    "gcs": (_gcs, "operator commands over MAVLink from shore"),
    "console": (_console, "live view of the vehicles' telemetry over Zenoh"),
}


class _Parser(argparse.ArgumentParser):
    """argparse with exit status 2 and a one-line message for usage errors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser; only `command`'s module is imported (keeps start-up fast)."""
    parser = _Parser(prog="fathom", description="Fathom: depth and altitude hold for AUVs.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            module().add_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `fathom` console script. Ctrl-C at any point before the command
    takes SIGINT over (the subcommand's imports included) is one line and exit 130."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    try:
        return _dispatch(args_list)
    except KeyboardInterrupt:
        command = next((a for a in args_list if a in COMMANDS), None)
        sys.stderr.write(f"fathom{' ' + command if command else ''}: interrupted\n")
        return 130


def _dispatch(args_list: list[str]) -> int:
    """Parse, import the subcommand's module, run it."""
    command = next((a for a in args_list if not a.startswith("-")), None)
    if command not in COMMANDS:
        command = None
    parser = build_parser(command)
    args = parser.parse_args(args_list)
    if args.command is None:
        parser.print_help()
        return 2
    module = COMMANDS[args.command][0]()
    try:
        return int(module.run(args))
    except ConfigError as exc:
        sys.stderr.write(f"fathom {args.command}: config error: {exc}\n")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
