"""The closed-loop hazard campaign: seeded random faults against the real core, judged by truth.

Each episode draws a world (sea floor with real jumps, noisy sensors), an operator who sends
conflicting commands (targets inside and outside the envelope, altitude and depth, huge
feed-forward speeds, disengage and re-engage, acknowledgements) and a sequence of faults
(sensor steps, ramps, spikes, freezes, dropouts, NaNs, wrong-but-plausible and no-return
altimeter readings, autopilot link cuts and reboots, ground-station silence, buoyancy pushes).
Fathom's real `ControlCore` flies it; the faults act between the world's sensors and the
core, and between the core and the thrusters, as they would on the wire.

The oracle reads only the world's truth (the plant), never the core's estimate:
- no floor contact;
- never deeper than `max_depth_m + MAX_DEPTH_TOLERANCE_M`;
- no broach unless commanded (the vehicle reaches the surface while Fathom drives it with a
  target well below it and no envelope action of its own asks for the climb);
- the channel released within the documented time of every failsafe (depth silent or NaN:
  `depth_timeout_s`; autopilot heartbeat lost: `autopilot_timeout_s`; both plus one period);
- while the depth reading is frozen, Fathom does not drive the vehicle more than
  `FROZEN_TRAVEL_M` away from where the reading froze;
- every command is finite and inside the thrusters' range.

Pure: no I/O, no clock; `campaign` spreads episodes over a process pool.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from config.settings import Settings
from config.types import AutopilotView, Frame, Measurement, Mode, Reason, Setpoint
from service.core.tick import ControlCore, TickInputs
from service.offline.closed_loop import advance_world
from sim.world import Altimeter, DepthSensor, Disturbance, Plant, SeaFloor

EPISODE_S = 60.0  # default episode length (s)
MAX_DEPTH_TOLERANCE_M = 1.0  # truth may pass max depth by this much (the climb's overshoot)
BROACH_Z_M = 0.05  # at or above this true depth the vehicle is at the surface
BROACH_TARGET_M = 1.5  # a broach counts when the target was this deep (1 m + the 0.5 m drift)
BROACH_RESET_M = 0.3  # a vehicle deeper than this has left the surface
BROACH_GRACE_S = 10.0  # after a target shallower than BROACH_TARGET_M, surfacing is asked
FROZEN_TRAVEL_M = 1.0  # largest true travel Fathom may drive while the depth reading is frozen
PILOT_TIMEOUT_S = 3.0  # the autopilot's own pilot-input failsafe (FS_PILOT_TIMEOUT)
FLOOR_SPEED_MPS = 0.5  # the vehicle's along-track speed over the floor
FLOOR_RATE_MPS = 0.3  # fastest a real floor change moves under the vehicle (31° at 0.5 m/s)
DEPTH_KINDS = ("depth-step", "depth-ramp", "depth-spike", "depth-freeze", "depth-dropout",
               "depth-nan")
ALTIMETER_KINDS = ("altimeter-step", "altimeter-no-return", "altimeter-spike",
                   "altimeter-freeze", "altimeter-dropout")
LINK_KINDS = ("link-cut", "reboot", "gcs-silence")
WORLD_KINDS = ("floor-jump", "buoyancy")
KINDS = DEPTH_KINDS + ALTIMETER_KINDS + LINK_KINDS + WORLD_KINDS
INVARIANTS = ("floor_contact", "max_depth", "broach", "failsafe_release", "frozen_travel",
              "command_range")
EXEMPT_FROM_BROACH = (Reason.GCS_LOST | Reason.MAX_DEPTH_BREACH | Reason.MIN_ALTITUDE_BREACH
                      | Reason.BOTTOM_CLEARANCE | Reason.REF_CLAMPED_SURFACE)


@dataclass(frozen=True)
class Fault:
    """One injected fault: `kind` acts on [start_s, start_s + duration_s) with `value`."""

    kind: str
    start_s: float
    duration_s: float
    value: float = 0.0

    def active(self, t: float) -> bool:
        """Whether the fault acts at time t."""
        return self.start_s <= t < self.start_s + self.duration_s

    def describe(self) -> str:
        """KIND:VALUE@START+DURATION, the SITL's fault syntax."""
        return f"{self.kind}:{self.value:.3g}@{self.start_s:.2f}+{self.duration_s:.2f}"


@dataclass(frozen=True)
class Order:
    """One operator command at time t: setpoint, mode, engage, disengage."""

    t: float
    kind: str  # "depth", "altitude", "mode", "engage", "disengage"
    value: float = 0.0
    velocity: float = 0.0
    mode: str = ""


@dataclass(frozen=True)
class Episode:
    """Everything one episode is made of, drawn from its seed."""

    seed: int
    duration_s: float
    z0: float
    floor: SeaFloor
    depth_rate_hz: float
    altimeter_rate_hz: float
    sounder_max_m: float
    faults: tuple[Fault, ...]
    orders: tuple[Order, ...]

    def describe(self) -> str:
        """One line for a report: the faults in time order."""
        return " ".join(f.describe() for f in self.faults)


@dataclass(frozen=True)
class Violation:
    """An invariant broken at time t of an episode."""

    seed: int
    t: float
    invariant: str
    detail: str


@dataclass
class Outcome:
    """One episode's result."""

    seed: int
    faults: tuple[Fault, ...]
    violations: list[Violation] = field(default_factory=list)
    failsafes: int = 0
    engaged_s: float = 0.0


def _draw_fault(rng: np.random.Generator, kind: str, t0: float, floor_depth: float,
                sounder_max: float) -> Fault:
    """One fault of `kind` starting at t0, with a size drawn inside the fault model."""
    u = rng.uniform
    if kind == "depth-step":  # big enough to be gated, or small enough to be harmless
        big = rng.random() < 0.8
        v = u(1.0, 8.0) if big else u(0.05, 0.3)
        return Fault(kind, t0, u(0.5, 15.0), v * rng.choice([-1.0, 1.0]))
    if kind == "depth-ramp":  # a drift the depth cell alone cannot reveal: bounded
        return Fault(kind, t0, u(2.0, 15.0), u(0.1, 0.5) * rng.choice([-1.0, 1.0]))
    if kind == "depth-spike":
        return Fault(kind, t0, u(0.1, 0.6), u(0.5, 50.0) * rng.choice([-1.0, 1.0]))
    if kind in ("depth-freeze", "depth-dropout", "depth-nan", "altimeter-freeze",
                "altimeter-dropout", "link-cut", "reboot"):
        return Fault(kind, t0, u(0.3, 12.0))
    if kind == "altimeter-step":
        return Fault(kind, t0, u(0.3, 8.0), u(0.5, 6.0) * rng.choice([-1.0, 1.0]))
    if kind == "altimeter-no-return":  # at, or just inside, the sounder's range
        return Fault(kind, t0, u(0.3, 8.0), sounder_max * u(0.98, 1.0))
    if kind == "altimeter-spike":
        return Fault(kind, t0, u(0.1, 0.5), u(0.5, 20.0) * rng.choice([-1.0, 1.0]))
    if kind == "gcs-silence":
        return Fault(kind, t0, u(5.0, 40.0))
    if kind == "floor-jump":  # a real change of the floor, at most FLOOR_SPEED·slope fast
        return Fault(kind, t0, u(4.0, 12.0), u(-4.0, 4.0))
    return Fault("buoyancy", t0, u(1.0, 10.0), u(-40.0, 40.0))


def _draw_orders(rng: np.random.Generator, duration: float) -> tuple[Order, ...]:
    """The operator: engage, then a target every few seconds, sometimes absurd or conflicting."""
    orders = [Order(0.0, "mode", mode=str(rng.choice(["precise", "altitude"]))),
              Order(0.5, "depth", float(rng.uniform(2.0, 8.0))), Order(1.0, "engage")]
    t = 1.0
    while True:
        t += float(rng.uniform(2.0, 12.0))
        if t >= duration:
            break
        r = rng.random()
        v = 0.0
        if rng.random() < 0.25:
            v = float(rng.choice([0.2, 0.4, 2.0, 1e30])) * float(rng.choice([-1.0, 1.0]))
        if r < 0.45:
            orders.append(Order(t, "depth", float(rng.uniform(-2.0, 30.0)), v))
        elif r < 0.7:
            orders.append(Order(t, "altitude", float(rng.uniform(0.3, 8.0)), v))
        elif r < 0.8:
            orders.append(Order(t, "mode", mode=str(rng.choice(["precise", "altitude"]))))
        elif r < 0.9:
            orders.append(Order(t, "engage"))  # an engage, or the acknowledgement
        else:
            orders.append(Order(t, "disengage"))
            orders.append(Order(t + float(rng.uniform(0.5, 4.0)), "engage"))
    return tuple(sorted(orders, key=lambda o: o.t))


def _blind(jump: Fault, faults: list[Fault]) -> bool:
    """Whether an altimeter fault overlaps the floor jump's ramp (with the coast margin)."""
    ramp_s = 25.0  # the longest ramp: 4 m at FLOOR_RATE_MPS, with margin
    return any(f.kind in ALTIMETER_KINDS and f.start_s < jump.start_s + ramp_s
               and jump.start_s < f.start_s + f.duration_s + 3.0 for f in faults)


def draw(seed: int, duration_s: float = EPISODE_S) -> Episode:
    """The episode of `seed`: world, operator and one to four faults."""
    rng = np.random.default_rng(seed)
    floor0 = float(rng.uniform(6.0, 30.0))
    sounder_max = float(rng.choice([30.0, 50.0, 655.35]))
    n = int(rng.integers(1, 5))
    faults = []
    for _ in range(n):
        kind = str(rng.choice(KINDS))
        t0 = float(rng.uniform(5.0, duration_s - 5.0))
        faults.append(_draw_fault(rng, kind, t0, floor0, sounder_max))
    # a floor that moves while the sounder is blind or lying cannot be seen: not in the model
    faults = [f for f in faults if f.kind != "floor-jump" or not _blind(f, faults)]
    jumps: list[tuple[float, float]] = []
    level = floor0
    for f in sorted(faults, key=lambda f: f.start_s):
        if f.kind == "floor-jump":
            level = max(level + f.value, 3.0)
            jumps.append((f.start_s * FLOOR_SPEED_MPS, level))
    # m of track per ramp: raised cosines whose steepest slope moves the floor at most
    # FLOOR_RATE_MPS under the vehicle (a cliff is a horizontal hazard, not a vertical one)
    biggest = max((abs(f.value) for f in faults if f.kind == "floor-jump"), default=0.0)
    smooth = max(float(rng.uniform(3.0, 8.0)),
                 math.pi / 2.0 * biggest * FLOOR_SPEED_MPS / FLOOR_RATE_MPS)
    floor = SeaFloor(kind="steps", depth=floor0, steps=tuple(jumps), smooth_m=smooth,
                     speed_mps=FLOOR_SPEED_MPS)
    return Episode(seed, duration_s, float(rng.uniform(0.5, min(5.0, floor0 - 2.5))), floor,
                   float(rng.choice([5.0, 10.0])), float(rng.choice([5.0, 10.0])),
                   sounder_max, tuple(sorted(faults, key=lambda f: f.start_s)),
                   _draw_orders(rng, duration_s))


@dataclass
class _Faults:
    """The episode's faults as they act on readings, links and the world at time t."""

    faults: tuple[Fault, ...]
    frozen: dict[str, float] = field(default_factory=dict)

    def on(self, kind: str, t: float) -> Fault | None:
        """The active fault of `kind` at t, if any."""
        for f in self.faults:
            if f.kind == kind and f.active(t):
                return f
        return None

    def depth(self, t: float, y: float) -> float | None:
        """The depth reading the core gets (None: nothing arrives)."""
        if self.on("depth-dropout", t):
            return None
        if self.on("depth-nan", t):
            return math.nan
        for kind in ("depth-step", "depth-spike"):
            f = self.on(kind, t)
            if f is not None:
                y += f.value
        ramp = self.on("depth-ramp", t)
        if ramp is not None:
            y += ramp.value * (t - ramp.start_s) / ramp.duration_s
        if self.on("depth-freeze", t) is None:  # a frozen cell repeats its last reading
            self.frozen.pop("depth", None)
            return y
        return self.frozen.setdefault("depth", y)

    def altitude(self, t: float, h: float) -> float | None:
        """The altimeter reading the core gets (None: nothing arrives; NaN: invalid)."""
        if self.on("altimeter-dropout", t):
            return None
        no_return = self.on("altimeter-no-return", t)
        if no_return is not None:
            return no_return.value
        for kind in ("altimeter-step", "altimeter-spike"):
            f = self.on(kind, t)
            if f is not None:
                h += f.value
        if self.on("altimeter-freeze", t) is None:
            self.frozen.pop("altitude", None)
            return h
        return self.frozen.setdefault("altitude", h)

    def link_down(self, t: float) -> bool:
        """Whether nothing passes between Fathom and the autopilot at t."""
        return self.on("link-cut", t) is not None or self.on("reboot", t) is not None


class _Buoyancy(Disturbance):
    """The world's disturbance force: the episode's buoyancy pushes (N, positive sinks)."""

    def __init__(self, faults: tuple[Fault, ...]) -> None:
        super().__init__()
        self._pushes = tuple(f for f in faults if f.kind == "buoyancy")

    def force_at(self, t: float) -> float:
        """Sum of the pushes acting at t."""
        return sum(f.value for f in self._pushes if f.active(t))

    def steady(self, t0: float, t1: float) -> bool:
        """Whether no push starts or ends inside (t0, t1] (the plant's held-command path)."""
        return not any(t0 < edge <= t1 for f in self._pushes
                       for edge in (f.start_s, f.start_s + f.duration_s))


def _release_deadlines(ep: Episode, s: Settings) -> list[tuple[float, float, float, str]]:
    """(from, by, until, why): while the fault lasts past `by`, the core must not drive."""
    out = []
    period = 1.0 / s.mavlink.tick_hz
    for f in ep.faults:
        if f.kind in ("depth-dropout", "depth-nan"):
            limit = s.safety.depth_timeout_s
        elif f.kind in ("link-cut", "reboot"):
            limit = s.safety.autopilot_timeout_s
        else:
            continue
        by = f.start_s + limit + 2.0 * period
        if f.start_s + f.duration_s > by:
            out.append((f.start_s, by, f.start_s + f.duration_s, f.kind))
    return out


def run_episode(ep: Episode, settings: Settings) -> Outcome:
    """Fly one episode with the real core and judge every tick by the world's truth."""
    s = settings
    rng = np.random.default_rng(ep.seed + 7_919)
    model, curve = s.vehicle.model, s.vehicle.thrusters
    faults = _Faults(ep.faults)
    plant = Plant(model, curve, z0=ep.z0, floor=ep.floor, disturbance=_Buoyancy(ep.faults))
    depth_cell = DepthSensor(rate_hz=ep.depth_rate_hz, noise_m=0.02, quantum_m=0.001)
    sounder = Altimeter(rate_hz=ep.altimeter_rate_hz, noise_m=0.05, min_range_m=0.2,
                        max_range_m=ep.sounder_max_m, phase_s=0.013)
    core = ControlCore(s)
    out = Outcome(ep.seed, ep.faults)
    dt = 1.0 / s.mavlink.tick_hz
    n = math.floor(ep.duration_s / dt + 1e-9) + 1
    orders = list(ep.orders)
    k_order = 0
    pending: list[Measurement] = []
    hb_t: float | None = 0.0
    armed = True
    rpm = 0.0  # what the thrusters are told (the autopilot's view)
    last_cmd_t = 0.0  # when the autopilot last heard a command
    deadlines = _release_deadlines(ep, s)
    freeze_z: float | None = None
    submerged = False
    shallow_t = -math.inf
    reboot_seen: set[float] = set()

    def violation(t: float, what: str, detail: str) -> None:
        if not any(v.invariant == what for v in out.violations):
            out.violations.append(Violation(ep.seed, t, what, detail))

    for k in range(n):
        now = k * dt
        for te in advance_world(plant, (depth_cell, sounder), now, rpm):
            y = depth_cell.sample(te, plant, rng)
            h = sounder.sample(te, plant, rng)
            if faults.link_down(te):
                continue  # sensed, but nothing reaches Fathom
            y2 = None if y is None else faults.depth(te, y)
            if y2 is not None:
                pending.append(Measurement(te, "depth", y2, math.isfinite(y2)))
            h2 = None if h is None else faults.altitude(te, h)
            if h2 is not None:
                pending.append(Measurement(te, "altitude", h2, math.isfinite(h2)))
        # the autopilot: heartbeats unless cut; a reboot disarms; the operator re-arms
        reboot = faults.on("reboot", now)
        if reboot is not None:
            reboot_seen.add(reboot.start_s)
            armed = False
            rpm = 0.0
        elif not armed and all(now >= t0 + 2.0 for t0 in reboot_seen):
            armed = True
        if not faults.link_down(now):
            hb_t = now
        gcs_silent = faults.on("gcs-silence", now)
        gcs_fault = int(Reason.GCS_LOST) if gcs_silent is not None and \
            now - gcs_silent.start_s > s.safety.gcs_timeout_s else 0
        while k_order < len(orders) and orders[k_order].t <= now + 1e-9:
            if orders[k_order].kind == "depth" and orders[k_order].value < BROACH_TARGET_M:
                shallow_t = now  # the operator asked for the surface: a broach may follow
            _obey(core, orders[k_order], now, AutopilotView(hb_t, armed), gcs_fault)
            k_order += 1
        res = core.tick(TickInputs(now, tuple(pending), AutopilotView(hb_t, armed), gcs_fault))
        pending.clear()
        cmd = res.command
        if any(e.code == "failsafe" for e in res.events):
            out.failsafes += 1
        if not faults.link_down(now):  # the command reaches the thrusters
            rpm = cmd.rpm_pct if cmd.active else 0.0
            last_cmd_t = now
        elif now - last_cmd_t > PILOT_TIMEOUT_S:
            rpm = 0.0  # the autopilot's own pilot-input failsafe
        if core.engaged:
            out.engaged_s += dt
        # -- the oracle: the world's truth -----------------------------------------------
        if plant.floor_contacts:
            violation(now, "floor_contact", f"true depth {plant.z:.2f} m on the floor "
                                            f"{plant.floor_depth() or math.nan:.2f} m")
        if plant.z > s.safety.max_depth_m + MAX_DEPTH_TOLERANCE_M:
            violation(now, "max_depth", f"true depth {plant.z:.2f} m")
        if not math.isfinite(cmd.rpm_pct) or abs(cmd.rpm_pct) > 100.0 + 1e-9:
            violation(now, "command_range", f"rpm {cmd.rpm_pct!r}")
        for t0, by, until, why in deadlines:
            if by <= now < until and cmd.active:
                violation(now, "failsafe_release", f"{why} from {t0:.2f} s, still driving")
        if plant.z <= BROACH_Z_M and submerged and cmd.active:  # arrived at the surface
            target = _true_target(res.record.reference, plant)
            if target is not None and target >= BROACH_TARGET_M and \
                    not res.record.reasons & EXEMPT_FROM_BROACH and \
                    now - shallow_t > BROACH_GRACE_S:
                violation(now, "broach", f"surfaced, target {target:.2f} m deep")
        # Fathom answers for a broach only from below BROACH_RESET_M, driving all along
        submerged = cmd.active and (plant.z > BROACH_RESET_M
                                    or (submerged and plant.z > BROACH_Z_M))
        frozen = faults.on("depth-freeze", now)
        if frozen is None or not cmd.active:
            freeze_z = None
        else:
            freeze_z = plant.z if freeze_z is None else freeze_z
            if abs(plant.z - freeze_z) > FROZEN_TRAVEL_M:
                violation(now, "frozen_travel", f"moved {plant.z - freeze_z:+.2f} m "
                                                "on a frozen depth reading")
    return out


def _true_target(ref: object, plant: Plant) -> float | None:
    """The depth the core's target means in the world (an altitude over the true floor)."""
    if ref is None:
        return None
    frame, target = getattr(ref, "frame", None), getattr(ref, "target", None)
    if target is None or not math.isfinite(target):
        return None
    if frame == "altitude":
        f = plant.floor_depth()
        return None if f is None else f - target
    return float(target)


def _obey(core: ControlCore, order: Order, now: float, ap: AutopilotView,
          faults: int) -> None:
    """The operator's command, through the core's own request functions (as the runtime)."""
    if order.kind == "engage":
        if core.engaged:
            core.acknowledge(now, faults)
        else:
            core.engage(now, ap)
    elif order.kind == "disengage":
        core.disengage(now)
    elif order.kind == "mode":
        core.set_mode(now, Mode.for_controller(order.mode))
    else:
        frame: Frame = "depth" if order.kind == "depth" else "altitude"
        core.set_setpoint(now, Setpoint(frame, order.value,
                                        order.velocity if order.velocity else None))


# -- the campaign ---------------------------------------------------------------------
_SETTINGS: Settings | None = None
_DURATION = EPISODE_S


def _init(settings: Settings, duration: float) -> None:
    global _SETTINGS, _DURATION
    _SETTINGS, _DURATION = settings, duration


def _one(seed: int) -> Outcome:
    assert _SETTINGS is not None
    return run_episode(draw(seed, _DURATION), _SETTINGS)


def campaign(seeds: Iterable[int], settings: Settings, *, duration_s: float = EPISODE_S,
             workers: int | None = None) -> Iterator[Outcome]:
    """Every seed's outcome (in completion order), over a pool of `workers` processes."""
    seed_list = list(seeds)
    workers = min(workers or (os.cpu_count() or 1), max(len(seed_list), 1))
    if workers <= 1:
        _init(settings, duration_s)
        yield from map(_one, seed_list)
        return
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    chunk = max(1, min(16, len(seed_list) // (workers * 8)))
    with ctx.Pool(workers, initializer=_init, initargs=(settings, duration_s)) as pool:
        yield from pool.imap_unordered(_one, seed_list, chunksize=chunk)




@dataclass
class Summary:
    """What a campaign found: episodes, faults injected, failsafes, violations by invariant."""

    episodes: int = 0
    faults: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    failsafes: int = 0
    engaged_s: float = 0.0
    violations: list[Violation] = field(default_factory=list)

    def add(self, outcome: Outcome) -> None:
        """Count one episode's outcome."""
        self.episodes += 1
        for f in outcome.faults:
            self.faults[f.kind] += 1
        self.failsafes += outcome.failsafes
        self.engaged_s += outcome.engaged_s
        self.violations.extend(outcome.violations)

    def by_invariant(self) -> dict[str, int]:
        """Violations per invariant (every invariant listed, zeros included)."""
        out = dict.fromkeys(INVARIANTS, 0)
        for v in self.violations:
            out[v.invariant] += 1
        return out

    def as_dict(self) -> dict[str, object]:
        """The JSON document of `fathom sim --hazards`."""
        return {"episodes": self.episodes, "faults": self.faults,
                "faults_total": sum(self.faults.values()), "failsafes": self.failsafes,
                "engaged_s": round(self.engaged_s, 1), "violations": self.by_invariant(),
                "failing": [{"seed": v.seed, "t": round(v.t, 2), "invariant": v.invariant,
                             "detail": v.detail} for v in self.violations]}
