"""The formation plug-in ([formation].enabled, docs/formation.md): hands the leader's newest
formation state into each tick's inputs and publishes this vehicle's own at
`[formation].publish_hz`, both through protocol's `FormationLink` (never blocking the tick).

The translation between the wire (`FormationMessage`, wall-clock stamps) and the core
(`LeaderState`, the tick's clock plus the measured delay) lives here, the one place that
knows both.
"""

from __future__ import annotations

import asyncio
import math
import time
import uuid

from config.settings import Settings
from config.types import Mode
from protocol.formation_link import FormationLink, Heard
from protocol.telemetry_schema import FormationMessage
from service.core import formation
from service.core.formation import LeaderState, Plan
from service.core.tick import ControlCore, TickOutput
from service.runtime.host import Host, PluginBase


def leader_state(name: str, heard: Heard) -> LeaderState:
    """The core's view of a fleet member's message: arrival on the tick clock, the delay
    (our wall clock at arrival − its stamp, skew included)."""
    m = heard.message
    return LeaderState(
        vehicle=name, seq=m.seq, received=heard.mono, delay_s=heard.wall - m.wall,
        frame="altitude" if m.frame_altitude else "depth", plan=Plan(*m.plan), z=m.z,
        floor=m.floor, engaged=m.engaged, failsafe=m.failsafe, holding=m.holding,
        chain=m.chain)


def own_message(settings: Settings, core: ControlCore, out: TickOutput, seq: int, wall: float,
                run: str) -> FormationMessage:
    """What this vehicle tells the fleet after a tick: its plan (the desired trajectory while
    it follows), its estimate and floor, its flags, its leaders and its offset error."""
    st = core.state
    fs = st.formation
    in_formation = st.mode is Mode.FORMATION
    target = fs.hold if in_formation and fs.hold is not None else st.target()
    plan = formation.published(settings.formation, fs, st.reference, in_formation, target,
                               1.0 / settings.mavlink.tick_hz)
    est = out.record.estimate
    error = None
    if in_formation and fs.following and fs.last_d is not None and est is not None:
        y = est.z if st.frame == "depth" else est.altitude
        error = None if y is None else y - fs.last_d[0]
    return FormationMessage(
        seq=seq, wall=wall, frame_altitude=st.frame == "altitude",
        plan=(plan.r, plan.r_dot, plan.r_ddot, plan.p, plan.p_dot, plan.p_ddot, plan.target,
              plan.max_speed_mps, plan.max_accel_mps2, plan.smoothing_s, plan.dt),
        z=est.z if est is not None else math.nan,
        floor=est.floor if est is not None else None, engaged=st.engaged,
        failsafe=st.latched, holding=in_formation and st.engaged and not fs.following,
        leader=(settings.formation.leader_name or "") if in_formation else "",
        chain=formation.chain_of(settings.vehicle.name, fs.leader) if in_formation else (),
        error=error, run=run)


class Formation(PluginBase):
    """Leader in, own state out, over the fleet's Zenoh router."""

    name = "formation"

    def __init__(self) -> None:
        self.link: FormationLink | None = None
        self._due = -math.inf
        self._seq = 0
        self._run = uuid.uuid4().hex[:8]

    def install(self, host: Host) -> None:
        """Open the link (when enabled), feed the tick, publish after it."""
        if not host.settings.formation.enabled:
            return
        link = self.link = FormationLink(host.settings)
        link.start()

        def leader(now: float) -> LeaderState | None:
            name = host.settings.formation.leader_name
            heard = link.latest(name) if name is not None else None
            return None if heard is None or name is None else leader_state(name, heard)

        def publish(now: float, out: TickOutput) -> None:
            if now < self._due:
                return
            period = 1.0 / host.settings.formation.publish_hz
            self._due = self._due + period if now - self._due < period else now + period
            wall = time.time() - (host.now() - now)  # when the tick stood, on the wall clock
            link.offer(own_message(host.settings, host.core, out, self._seq, wall, self._run))
            self._seq += 1

        host.step.leader = leader
        host.add_tick_hook("formation", publish)

    def status(self) -> object | None:
        """The link's counters and the fleet it hears."""
        if self.link is None:
            return None
        st = self.link.stats
        return {"published": st.published, "heard": st.heard, "refused": dict(st.refused),
                "fleet": sorted(self.link.fleet())}

    async def close(self) -> None:
        """Close the session off the loop."""
        if self.link is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.link.close)
