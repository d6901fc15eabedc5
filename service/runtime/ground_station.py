"""Plug-ins of the ground-station link: the MAVLink microservices (parameters, profiles,
setpoints, NAMED_VALUE_FLOAT telemetry, mission commands) and the reference profile's
stepping after each tick."""

from __future__ import annotations

from config.types import Severity
from protocol.mavlink.commands import CommandRequest
from protocol.mavlink.control_port import Refusal
from protocol.mavlink.gcs_services import GcsServices
from protocol.mavlink.identity import fit
from service.core.profile import FormationJoin
from service.core.tick import TickOutput
from service.runtime.host import Host, PluginBase


class GroundStation(PluginBase):
    """`GcsServices` on the ground-station link; its counters under "gcs" in status."""

    name = "gcs"

    def __init__(self) -> None:
        self.services: GcsServices | None = None

    def install(self, host: Host) -> None:
        """Serve every ground-station message, the mission commands, and poll per tick."""
        assert host.gcs is not None
        svc = self.services = GcsServices(host.gcs.mav, host.gcs.send, host.port, host.profile,
                                          host.persisted, host.guard)
        host.on_message("*", svc.handle)

        def mission_command(req: CommandRequest) -> Refusal | None:
            refusal: Refusal | None = svc.command(req.command, req.params, host.now())
            return refusal

        for cmd in svc.COMMANDS:
            host.commands.register(cmd, mission_command)
        host.add_tick_hook("ground station", lambda now, out: svc.poll(now, out.record))

    def status(self) -> object | None:
        """Refused parameter sets, failed uploads, setpoints, signing drops."""
        return None if self.services is None else self.services.counters()


class Profile(PluginBase):
    """The uploaded reference profile's next setpoint, after each tick."""

    name = "profile"

    def install(self, host: Host) -> None:
        """A tick hook stepping `host.profile`."""

        def step(now: float, out: TickOutput) -> None:
            sp = host.profile.step(now, out.record)
            if isinstance(sp, FormationJoin):
                refusal = host.port.join_formation(sp.leader, sp.offset_m)
                if refusal is not None:
                    host.say(fit(f"profile: {refusal.text}"), Severity.WARNING, "profile")
            elif sp is not None:
                refusal = host.port.set_target(sp.frame, sp.value, sp.velocity)
                if refusal is not None:
                    host.say(fit(f"profile: {refusal.text}"), Severity.WARNING,
                             "profile")

        host.add_tick_hook("profile", step)
