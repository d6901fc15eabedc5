"""`fathom gcs`: operator commands to the Fathom component (191) over MAVLink from shore.

Every action goes through the project's one ground-station client (`client.py`, pymavlink):
commands, parameters, profiles (MAVSDK's MissionRaw only addresses the autopilot, component
1) and signing (MAVSDK's Python API has none). MAVSDK's role is a test that a plain MAVSDK
program commands Fathom (tests/test_gcs_mavsdk_e2e.py). Exit codes: 0 done, 1 the vehicle
is not there, did not answer or refused (the reason is printed), 2 usage or configuration
error.
"""

from __future__ import annotations

import argparse
import asyncio
import sys

from config.schema import ConfigError
from protocol.mavlink.dialect import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_DO_PAUSE_CONTINUE,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_MISSION_START,
    MAV_CMD_USER_1,
    MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV_FRAME_LOCAL_NED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
)
from protocol.mavlink.url import parse_url
from service.gcs.arguments import MODE_NUMBERS
from service.gcs.client import (
    MISSION_RESULT_NAMES,
    MISSION_STATES,
    CommandResult,
    NoAnswer,
    PymavlinkClient,
    VehicleAbsent,
    describe_heartbeat,
    fmt_value,
)


def _command_of(args: argparse.Namespace) -> tuple[str, int, list[float]] | None:
    """(label, MAV_CMD, params) for the plain command actions, None for the others."""
    act = args.action
    if act == "engage":
        return "engage", MAV_CMD_COMPONENT_ARM_DISARM, [1.0]
    if act == "disengage":
        return "disengage", MAV_CMD_COMPONENT_ARM_DISARM, [0.0]
    if act == "depth":
        return f"depth {args.value:g}", MAV_CMD_DO_CHANGE_ALTITUDE, [args.value,
                                                                      MAV_FRAME_LOCAL_NED]
    if act == "altitude":
        return (f"altitude {args.value:g}", MAV_CMD_DO_CHANGE_ALTITUDE,
                [args.value, MAV_FRAME_GLOBAL_TERRAIN_ALT])
    if act == "mode":
        return (f"mode {args.mode}", MAV_CMD_DO_SET_MODE,
                [MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_NUMBERS[args.mode]])
    if act == "command":
        return f"command {args.id}", args.id, list(args.params)[:7]
    if act == "manoeuvre" and args.manoeuvre_action == "start":
        return (f"manoeuvre {args.kind} {args.duration:g} s", MAV_CMD_USER_1,
                [1.0 if args.kind == "prbs" else 2.0, args.duration, *args.band, *args.level,
                 float(args.seed)])
    if act == "manoeuvre":
        return "manoeuvre stop", MAV_CMD_USER_1, [0.0]
    if act == "profile" and args.profile_action == "start":
        return "profile start", MAV_CMD_MISSION_START, [0.0, 0.0]
    if act == "profile" and args.profile_action in ("pause", "resume"):
        return (f"profile {args.profile_action}", MAV_CMD_DO_PAUSE_CONTINUE,
                [0.0 if args.profile_action == "pause" else 1.0])
    return None


def _report(label: str, result: CommandResult) -> int:
    if result.result == 0:
        print(f"{label}: ACCEPTED")
        return 0
    reason = f": {result.text}" if result.text else ""
    print(f"{label}: {result.name}{reason}")
    return 1


def _say(line: str) -> None:
    print(line, flush=True)  # a watch's lines must reach a pipe or a log as they happen


def _print_status(heartbeat: str, values: dict[str, float], texts: list[str],
                  extra: str = "") -> None:
    print(f"vehicle: {heartbeat}{extra}")
    for name in sorted(values):
        print(f"  {name:<10} {fmt_value(values[name])}")
    for text in texts[-5:]:
        print(f"  says: {text}")


async def _run(args: argparse.Namespace, key: bytes | None) -> int:
    from service.gcs.profile_file import load_profile
    from service.gcs.watch import watch

    items = load_profile(args.file) if args.action == "profile" \
        and args.profile_action == "upload" else None
    async with PymavlinkClient(args.url, args.system_id, key, args.timeout) as client:
        if args.action == "watch":  # it waits for the vehicle as long as it watches
            return await watch(client, args.every, _say)
        await client.wait_vehicle()
        cmd = _command_of(args)
        if cmd is not None:
            label, command, params = cmd
            return _report(label, await client.command(command, params))
        if args.action == "status":
            snap = await client.status(args.listen)
            mc = snap.mission_current
            extra = "" if mc is None or not mc.total else \
                f", profile item {mc.seq} of {mc.total - 1} " \
                f"({MISSION_STATES.get(mc.mission_state, mc.mission_state)})"
            _print_status(describe_heartbeat(snap.heartbeat), snap.values, snap.texts, extra)
            return 0
        if args.action == "param":
            return await _param(args, client)
        if args.profile_action == "show":
            held = await client.download()
            if not held:
                print("no profile on the vehicle")
            for it in held:
                print(f"{it.seq:3d} frame {it.frame:2d} cmd {it.command:3d} "
                      f"hold {it.param1:g} s z {it.z:g}")
            return 0
        assert items is not None
        result, text = await client.upload(items)
        name = MISSION_RESULT_NAMES.get(result, str(result))
        if result != 0:
            print(f"profile upload: {name}{': ' + text if text else ''}")
            return 1
        print(f"profile upload: ACCEPTED ({len([i for i in items if not i.home])} items)")
        if args.start:
            return _report("profile start",
                           await client.command(MAV_CMD_MISSION_START, [0.0, 0.0]))
        return 0


async def _param(args: argparse.Namespace, client: PymavlinkClient) -> int:
    if args.param_action == "list":
        for name, value in (await client.param_list()).items():
            print(f"{name:<16} {value:g}")
        return 0
    if args.param_action == "get":
        print(f"{args.name} = {await client.param_get(args.name):g}")
        return 0
    echoed, text = await client.param_set(args.name, args.value)
    if abs(echoed - args.value) <= 1e-6 * max(1.0, abs(args.value)):
        print(f"{args.name} = {echoed:g}")
        return 0
    # the vehicle's reason when it gave one (as `fathom gcs` always printed it), else the
    # value that stayed
    print(f"{args.name}: refused: {text}" if text else f"{args.name}: refused (still "
          f"{echoed:g})")
    return 1


def run(args: argparse.Namespace) -> int:
    """Carry out one operator action; see the module doc for exit codes."""
    from protocol.mavlink.signing import load_key

    key = load_key(args.signing_key_file) if args.signing_key_file else None
    try:
        parse_url(args.url)  # before anything opens: a bad --url is a usage error
    except ValueError as exc:
        sys.stderr.write(f"fathom gcs: --url: {exc}\n")
        return 2
    if args.backend == "mavsdk":
        sys.stderr.write("fathom gcs: --backend mavsdk: MAVSDK is no longer a backend (every "
                         "action uses the one client, which also signs); use auto\n")
        return 2
    if args.action == "watch" and not args.every > 0:
        sys.stderr.write(f"fathom gcs watch: --every {args.every:g}: need a positive number "
                         "of seconds\n")
        return 2
    if args.action == "manoeuvre" and args.manoeuvre_action == "start" \
            and not 0.0 < args.band[0] < args.band[1]:
        sys.stderr.write(f"fathom gcs: --band {args.band[0]:g} {args.band[1]:g}: need "
                         "0 < top < bottom (the surface is not in the model)\n")
        return 2
    try:
        return asyncio.run(_run(args, key))
    except VehicleAbsent as exc:
        sys.stderr.write(f"fathom gcs: vehicle not there: {exc}\n")
        return 1
    except NoAnswer as exc:
        hint = "" if key is not None else " (a vehicle that signs drops unsigned requests: " \
            "--signing-key-file)"
        sys.stderr.write(f"fathom gcs: {exc}{hint}\n")
        return 1
    except OSError as exc:  # the link would not open: no such address or device here
        sys.stderr.write(f"fathom gcs: cannot open {args.url}: {exc.strerror or exc}\n")
        return 1
    except ConfigError as exc:  # a profile file that cannot be read or is malformed
        sys.stderr.write(f"fathom gcs: {exc}\n")
        return 2

