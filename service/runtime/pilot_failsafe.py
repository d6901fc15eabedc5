"""The autopilot's own pilot-input failsafe, read each time the autopilot is (re)heard.

FS_PILOT_INPUT / FS_PILOT_TIMEOUT (PARAM_REQUEST_READ) decide what the thrusters do after
Fathom died (kill -9, power loss): nothing else would stop our last command. Said loudly when
they would leave it on; warn only, never refuse to engage (docs/safety.md says why). ArduSub's
BARO_SPEC_GRAV (how its depth is made from pressure) is asked along with them, not awaited.
"""

from __future__ import annotations

import asyncio
import logging

from config.types import Severity
from protocol.mavlink.autopilot import DEPTH_PARAMS, PILOT_FAILSAFE_PARAMS, pilot_failsafe_problem
from service.runtime.host import Host
from service.runtime.links import autopilot_heard

log = logging.getLogger("fathom.runtime")

PARAM_RETRY_S = 1.0  # the autopilot's FS_PILOT_* are asked again this often ...
PARAM_ATTEMPTS = 5  # ... this many times before the operator is told they are unknown


class PilotFailsafeCheck:
    """Reads the parameters, says what they mean once per (re)heard autopilot."""

    def __init__(self, host: Host) -> None:
        self.host = host
        self.attempts = 0  # requests since the autopilot was last (re)heard
        self.done = False
        self.result: dict[str, object] = {"checked": False}

    def again(self) -> None:
        """The autopilot came back (a reboot may have changed them): check once more."""
        self.attempts, self.done = 0, False
        self.host.inputs.decoder.autopilot_params.clear()

    async def run(self) -> None:
        """The check, forever (a supervised task)."""
        host = self.host
        while True:
            await asyncio.sleep(PARAM_RETRY_S)
            link = host.autopilot
            if self.done or link is None or not autopilot_heard(host, host.now()):
                continue
            params = host.inputs.decoder.autopilot_params
            missing = [n for n in PILOT_FAILSAFE_PARAMS if n not in params]
            if not missing or self.attempts >= PARAM_ATTEMPTS:
                self.done = True
                problem = pilot_failsafe_problem(params) if not missing else \
                    ("cannot read autopilot FS_PILOT_INPUT/TIMEOUT", Severity.WARNING)
                self.result = {"checked": True, **dict(params),
                               "problem": problem[0] if problem else None}
                if problem is not None:
                    host.say(problem[0], problem[1], "autopilot_failsafe")
                else:
                    log.info("autopilot pilot-input failsafe: %s", params,
                             extra={"event": "autopilot_failsafe", "fields": dict(params)})
                continue
            self.attempts += 1
            m = host.settings.mavlink
            depth = [n for n in DEPTH_PARAMS if n not in params]  # asked along, not awaited
            for name in missing + depth:
                link.send(link.mav.param_request_read_encode(
                    m.system_id, m.autopilot_component_id, name.encode(), -1))
