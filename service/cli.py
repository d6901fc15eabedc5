"""The `fathom` command line (INTERFACES §1): one subcommand per module, imported on demand.

Each subcommand has a light module of options (`add_arguments(parser)`, standard library
only) and an implementation module with `run(args) -> int` (a `Subcommand`); each is reached
through a small function that imports it statically inside (lazy: `fathom … --help` imports
no implementation, and every edge is visible to mypy, ruff and the import test).
Exit codes: 0 ok, 1 runtime failure, 2 usage or configuration error (one line, no
traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from config import __version__, native
from config.schema import ConfigError


class Subcommand(Protocol):
    """What a subcommand's implementation module provides."""

    def run(self, args: argparse.Namespace, /) -> int:
        """Do it; the exit code."""


AddArguments = Callable[[argparse.ArgumentParser], None]


@dataclass(frozen=True)
class Command:
    """One subcommand: its options (a light module: standard library only), its
    implementation (imported only to run it) and its one-line help."""

    arguments: Callable[[], AddArguments]
    implementation: Callable[[], Subcommand]
    help: str


def _run_arguments() -> AddArguments:
    from service.runtime import arguments
    return arguments.add_arguments


def _run() -> Subcommand:
    from service.runtime import cli
    return cli


def _demo_arguments() -> AddArguments:
    from service.demo import arguments
    return arguments.add_arguments


def _demo() -> Subcommand:
    from service.demo import cli
    return cli


def _sitl_arguments() -> AddArguments:
    from sim import sitl_arguments
    return sitl_arguments.add_arguments


def _sitl() -> Subcommand:
    from sim import autopilot
    return autopilot


def _sim_arguments() -> AddArguments:
    from service.offline import arguments
    return arguments.sim


def _sim() -> Subcommand:
    from service.offline import sim_cli
    return sim_cli


def _gains_arguments() -> AddArguments:
    from service.offline import arguments
    return arguments.gains


def _gains() -> Subcommand:
    from service.offline import design
    return design


def _identify_arguments() -> AddArguments:
    from service.offline import arguments
    return arguments.identify


def _identify() -> Subcommand:
    from service.offline import identify
    return identify


def _replay_arguments() -> AddArguments:
    from service.offline import arguments
    return arguments.replay


def _replay() -> Subcommand:
    from service.offline import replay
    return replay


def _gcs_arguments() -> AddArguments:
    from service.gcs import arguments
    return arguments.add_arguments


def _gcs() -> Subcommand:
    from service.gcs import cli
    return cli


def _console_arguments() -> AddArguments:
    from service.console import arguments
    return arguments.add_arguments


def _console() -> Subcommand:
    from service.console import cli
    return cli


COMMANDS: dict[str, Command] = {
    "run": Command(_run_arguments, _run, "the onboard service (the daemon systemd starts)"),
    "demo": Command(_demo_arguments, _demo, "SITL vehicle + service + console view on the "
                    "default profile; summary and plot"),
    "sitl": Command(_sitl_arguments, _sitl,
                    "the simulated vehicle behind a MAVLink endpoint (ArduSub-like)"),
    "sim": Command(_sim_arguments, _sim, "in-process closed-loop simulation with metrics"),
    "gains": Command(_gains_arguments, _gains,
                     "LQR gain design: gains, closed-loop poles, margins"),
    "identify": Command(_identify_arguments, _identify,
                        "least-squares model identification from a trial log (.tlog or CSV)"),
    "replay": Command(_replay_arguments, _replay,
                      "re-run observer and controller over a recorded flight"),
    "gcs": Command(_gcs_arguments, _gcs, "operator commands over MAVLink from shore"),
    "console": Command(_console_arguments, _console,
                       "live view of the vehicles' telemetry over Zenoh"),
}


class _Parser(argparse.ArgumentParser):
    """argparse with exit status 2 and a one-line message for usage errors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser with `command`'s options; no implementation module is imported
    (`fathom … --help` stays fast)."""
    parser = _Parser(prog="fathom", description="Fathom: depth and altitude hold for AUVs.")
    parser.add_argument("--version", action="version",
                        version=f"fathom {__version__} (control core: {native.status()})",
                        help="the version, and whether the control core runs compiled")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        if name == command:
            cmd.arguments()(p)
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
    except BrokenPipeError:
        # the reader closed our stdout (`fathom sim --list | head`): stop quietly, as a Unix
        # tool killed by SIGPIPE does, and keep the interpreter's exit flush from raising again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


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
    module = COMMANDS[args.command].implementation()
    try:
        return int(module.run(args))
    except ConfigError as exc:
        sys.stderr.write(f"fathom {args.command}: config error: {exc}\n")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
