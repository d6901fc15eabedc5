"""The ground-station microservices of component 191 bundled for the runtime's GCS link.

One object the runtime plugs in with three calls: `handle(msg, now)` for every message from
the ground-station link (True when one of ours took it; MAVLink FTP gets its prompt NAK),
`command(cmd, params, now)` from its COMMAND_LONG dispatch for the mission commands, and
`poll(now, record)` each tick (upload timeouts, mission progress, stale setpoint streams,
NAMED_VALUE_FLOAT telemetry).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

from config.settings import Settings
from config.types import Severity
from protocol.mavlink.control_port import Refusal, VehicleControl
from protocol.mavlink.ftp import FtpRefusal
from protocol.mavlink.gcs_telemetry import GcsTelemetry
from protocol.mavlink.mission import MissionServer, ProfileControl, default_profile_file
from protocol.mavlink.params import ParamService, Persister, apply_persisted, default_param_file
from protocol.mavlink.setpoints import SetpointStream
from protocol.mavlink.signing import SigningGuard, key_file_is_private, load_key

log = logging.getLogger("fathom.gcs")


def signing_guard(settings: Settings) -> SigningGuard | None:
    """The guard for `[mavlink].signing_key_file`, or None when signing is off."""
    path = settings.mavlink.signing_key_file
    if not path:
        return None
    guard = SigningGuard(load_key(path))
    if not key_file_is_private(path):
        log.warning("signing key file %s is readable by group or others (chmod 600 it)", path)
    return guard


def load_parameters(settings: Settings) -> tuple[Settings, dict[str, object], list[str]]:
    """Settings with the persisted parameter sets laid over them (call once at start)."""
    return apply_persisted(settings, default_param_file(settings))


class GcsServices:
    """Parameters, mission/profile, setpoints and telemetry for one ground-station link."""

    def __init__(self, mav: Any, send: Callable[[Any], None], control: VehicleControl,
                 profile: ProfileControl, persisted: dict[str, object] | None = None,
                 guard: SigningGuard | None = None) -> None:
        s = control.settings()
        ids = {"system_id": s.mavlink.system_id, "component_id": s.mavlink.component_id}
        self.guard = guard
        self.params = ParamService(mav, send, control, default_param_file(s), persisted,
                                   s.mavlink.system_id, s.mavlink.component_id)
        self.mission = MissionServer(mav, send, control, profile, **ids,
                                     store=Persister(default_profile_file(s)))
        self.mission.restore()  # the profile uploaded before a restart, READY
        self.setpoints = SetpointStream(control, **ids)
        self.ftp = FtpRefusal(mav, send, **ids)
        self.telemetry = GcsTelemetry(mav, send, s.mavlink.telemetry_hz, self._extra)
        self._control = control

    COMMANDS = MissionServer.COMMANDS

    def _extra(self) -> dict[str, float]:
        """Signing drop counter in telemetry, when signing is on (both links' refusals)."""
        if self.guard is None:
            return {}
        return {"FTH_SIGDRP": float(self.guard.dropped)}

    def counters(self) -> dict[str, int]:
        """For status: refused parameter sets, failed uploads, setpoints, signing drops."""
        out = {"param_refused": self.params.refused, "param_accepted": self.params.accepted,
               "profile_upload_failed": self.mission.failed_uploads,
               "setpoint_refused": self.setpoints.refused, "ftp_refused": self.ftp.answered}
        if self.guard is not None:
            out.update({f"signing_{k}": v for k, v in self.guard.counters().items()})
        return out

    def handle(self, msg: Any, now: float) -> bool:
        """Offer one ground-station message; True when a microservice here took it."""
        return (self.params.handle(msg) or self.mission.handle(msg, now)
                or self.setpoints.handle(msg, now) or self.ftp.handle(msg))

    def command(self, command: int, params: Sequence[float], now: float) -> Refusal | None:
        """MAV_CMD_MISSION_START / MAV_CMD_DO_PAUSE_CONTINUE (see `COMMANDS`)."""
        return self.mission.command(command, params, now)

    def poll(self, now: float, record: Any) -> None:
        """Per tick: timeouts, progress messages, stale streams, telemetry, and the
        rate-limited notice of frames refused for their signature."""
        if self.guard is not None:
            notice = self.guard.report(now)
            if notice is not None:
                self._control.status_text(notice, Severity.WARNING)
        self.telemetry.rate_hz = self._control.settings().mavlink.telemetry_hz
        self.mission.poll(now)
        self.setpoints.poll(now)
        self.telemetry.poll(now, record)

