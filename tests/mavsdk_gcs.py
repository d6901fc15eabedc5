"""A plain MAVSDK program commanding Fathom: no project import, only MAVSDK 4's blocking API
as any third-party ground station would use it (LIBRARIES.md).

Run as `python tests/mavsdk_gcs.py udpout://127.0.0.1:PORT`. It waits for system 1 with
component 191, then prints one line per step: the parameter count, a parameter set and read
back, a refused set (out of bounds), and a COMMAND_LONG to 191 with its COMMAND_ACK result.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from typing import Any

from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.param import Param, ParamError, ProtocolVersion

# Written out on purpose, not taken from protocol.mavlink.dialect: this is a plain MAVSDK
# program that imports nothing of the project, as a third-party ground station would be.
FATHOM = 191
MAV_CMD_DO_SET_MODE = 176


def main(url: str) -> int:
    """Connect, find 191, exercise parameters and a command; 0 when all answered."""
    log_subscribe(lambda *_: True)  # keep MAVSDK's own log lines out of the output
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        if int(sdk.add_any_connection(url)) != 0:
            print(f"cannot open {url}")
            return 1
        system: Any = None
        deadline = time.monotonic() + 20.0
        while system is None and time.monotonic() < deadline:
            system = next((s for s in sdk.get_systems() if s.get_system_id() == 1
                           and FATHOM in s.component_ids()), None)
            time.sleep(0.05)
        if system is None:
            print("no component 191")
            return 1
        param = Param(system)
        with contextlib.suppress(ParamError):  # raises UNKNOWN, yet the selection applies
            param.select_component(FATHOM, ProtocolVersion.V1)  # (LIBRARIES.md)
        print(f"params {len(param.get_all_params().float_params)}")
        param.set_param_float("FTH_P_KP", 0.5)
        print(f"FTH_P_KP {param.get_param_float('FTH_P_KP'):g}")
        try:
            param.set_param_float("FTH_MAX_DEPTH", 9000.0)
            print("FTH_MAX_DEPTH accepted")
        except ParamError:
            print(f"FTH_MAX_DEPTH refused, still {param.get_param_float('FTH_MAX_DEPTH'):g}")
        fields = {"target_system": 1, "target_component": FATHOM,
                  "command": MAV_CMD_DO_SET_MODE, "confirmation": 0, "param1": 1.0,
                  "param2": 1.0, "param3": 0.0, "param4": 0.0, "param5": 0.0, "param6": 0.0,
                  "param7": 0.0}
        ack = MavlinkDirect(system).send_command(MavlinkMessage(
            "COMMAND_LONG", 0, 0, 1, FATHOM, json.dumps(fields)))
        print(f"mode result {json.loads(ack.fields_json)['result']}")
        return 0
    finally:
        sdk.destroy()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
