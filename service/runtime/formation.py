"""The formation plug-in ([formation].enabled, docs/formation.md): hands the leader's newest
formation state into each tick's inputs and publishes this vehicle's own at
`[formation].publish_hz`, both through protocol's `FormationLink` (never blocking the tick).

The translation between the wire (`FormationMessage`, wall-clock stamps) and the core
(`LeaderState`, the tick's clock plus the measured delay) lives here, the one place that
knows both.
"""

from __future__ import annotations

import asyncio
import time
import uuid

from protocol.formation_link import FormationLink, Heard
from protocol.telemetry_schema import FormationMessage
from service.core.formation import LeaderState, Plan, Published, Schedule
from service.core.reference import Limits
from service.core.tick import TickOutput
from service.runtime.host import Host, PluginBase


def leader_state(name: str, heard: Heard) -> LeaderState:
    """The core's view of a fleet member's message: arrival on the tick clock, the delay
    (our wall clock at arrival − its stamp, skew included)."""
    m = heard.message
    r, r_dot, r_ddot, p, p_dot, p_ddot, target, speed, accel, smoothing, dt = m.plan
    plan = Plan(r, r_dot, r_ddot, p, p_dot, p_ddot, target, speed, accel, smoothing, dt,
                None if m.limits is None else Limits(*m.limits))
    return LeaderState(
        vehicle=name, seq=m.seq, received=heard.mono, delay_s=heard.wall - m.wall,
        frame="altitude" if m.frame_altitude else "depth",
        plan=plan, z=m.z,
        floor=m.floor, engaged=m.engaged, failsafe=m.failsafe, holding=m.holding,
        chain=m.chain)


def own_message(p: Published, seq: int, wall: float, run: str) -> FormationMessage:
    """What this vehicle tells the fleet after a tick, on the wire."""
    plan = p.plan
    return FormationMessage(
        seq=seq, wall=wall, frame_altitude=p.frame == "altitude",
        plan=(plan.r, plan.r_dot, plan.r_ddot, plan.p, plan.p_dot, plan.p_ddot, plan.target,
              plan.max_speed_mps, plan.max_accel_mps2, plan.smoothing_s, plan.dt),
        z=p.z, floor=p.floor, engaged=p.engaged, failsafe=p.failsafe, holding=p.holding,
        leader=p.leader, chain=p.chain, error=p.error, run=run,
        limits=None if plan.limits is None else plan.limits.as_tuple())


class Formation(PluginBase):
    """Leader in, own state out, over the fleet's Zenoh router."""

    name = "formation"

    def __init__(self) -> None:
        self.link: FormationLink | None = None
        self.schedule: Schedule | None = None
        self._seq = 0
        self._run = uuid.uuid4().hex[:8]

    def install(self, host: Host) -> None:
        """Open the link (when enabled), feed the tick, publish after it."""
        if not host.settings.formation.enabled:
            return
        link = self.link = FormationLink(host.settings)
        link.start()
        schedule = self.schedule = Schedule(1.0 / host.settings.formation.publish_hz)

        def leader(now: float) -> LeaderState | None:
            name = host.settings.formation.leader_name
            heard = link.latest(name) if name is not None else None
            return None if heard is None or name is None else leader_state(name, heard)

        def publish(now: float, out: TickOutput) -> None:
            schedule.period = 1.0 / host.settings.formation.publish_hz
            if not schedule.now_due(now, host.core.plan_target()):
                return
            state = host.core.published(out.record.estimate)
            wall = time.time() - (host.now() - now)  # when the tick stood, on the wall clock
            link.offer(own_message(state, self._seq, wall, self._run))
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
