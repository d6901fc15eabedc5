"""The autopilot link decoded: sensor messages → `Measurement`s, and the autopilot view.

`AutopilotDecoder.decode(msg, now)` turns one message of the autopilot link into at most one
measurement (INTERFACES §2 "From the autopilot"): depth from the configured `depth_source`
message, altitude from a downward DISTANCE_SENSOR tilt-compensated with the latest fresh
ATTITUDE, both with `valid=False` when the reading is not usable. Along the way it keeps what
the core and the runtime need to know of the autopilot — last heartbeat, armed, mode (its
`view()`, the `AutopilotView` the tick takes), the pilot-input failsafe parameters it
answered — and watches for a reboot (a heartbeat gap, `time_boot_ms` going backwards), after
which the sensor rates must be asked again (`rate_requests`). No clock, no socket: the
caller passes `now`.

The decode stage's output is the tick's buffer, `MeasurementBuffer`: `AutopilotTap` (the
autopilot link's first stop) decodes each message and `put`s its measurement there, and the
runtime's step `take`s the batch for the next tick. A flood cannot starve the tick: at most
`keep_per_tick` measurements of each kind wait (the newest; older ones are dropped and
counted in `InputStats`), usable and unusable ones (invalid, or outside the core's plausible
range) apart, so garbage never crowds out a good sample. A sustained flood is said at most
every `FLOOD_NOTICE_S` ("depth flood: N/s dropped", WARNING).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from config.settings import MavlinkSettings
from config.types import AutopilotView, Measurement, MeasurementKind, Severity, plausible
from protocol.mavlink import messages
from protocol.mavlink.dialect import MAV_CMD_SET_MESSAGE_INTERVAL

REBOOT_GAP_S = 2.5  # autopilot heartbeat (1 Hz) silent this long: treat it as a reboot
BOOT_BACKWARDS_MS = 1000  # time_boot_ms going back by more than this: the autopilot restarted
ATTITUDE_STALE_S = 1.0  # older roll/pitch are not used for tilt compensation
PILOT_FAILSAFE_PARAMS = ("FS_PILOT_INPUT", "FS_PILOT_TIMEOUT")
DEPTH_PARAMS = ("BARO_SPEC_GRAV",)  # how ArduSub turns its pressure into depth
AUTOPILOT_PARAMS = PILOT_FAILSAFE_PARAMS + DEPTH_PARAMS
ARDUSUB_PA_PER_M = 9800.0  # ArduSub's depth: (p − p₀) / (9800 Pa/m · BARO_SPEC_GRAV)
AUTOPILOT_DEPTHS = ("VFR_HUD", "GLOBAL_POSITION_INT")  # the autopilot's own depth estimate
PILOT_TIMEOUT_MAX_S = 3.0  # ArduSub's default FS_PILOT_TIMEOUT, the top of its documented range
FS_PILOT_INPUT_DISABLED = 0.0
KEEP_MIN = 4  # measurements of one kind kept per tick, at least
KEEP_HEADROOM = 2.0  # ... and this many times the asked sensor rate's share of a tick
FLOOD_NOTICE_S = 10.0  # a flood is said at most this often
FLOOD_WINDOW_S = 1.0  # the dropped rate is measured over at least this
SENSOR_MESSAGES = ("SCALED_PRESSURE2", "VFR_HUD", "GLOBAL_POSITION_INT", "DISTANCE_SENSOR",
                   "ATTITUDE")

Notice = Callable[[str, int], None]  # (text, Severity) → the operator


@dataclass
class InputStats:
    """Counters for status and tests (the buffer's and the calibration's included)."""

    depth: int = 0
    depth_invalid: int = 0
    altitude: int = 0
    altitude_invalid: int = 0
    attitude: int = 0
    heartbeats: int = 0
    reboots: int = 0
    calibrations: int = 0
    depth_dropped: int = 0  # beyond keep_per_tick within one tick (a flood)
    altitude_dropped: int = 0


def pilot_failsafe_problem(params: dict[str, float]) -> tuple[str, int] | None:
    """(text, severity) when the autopilot's pilot-input failsafe would leave our last
    command on the thrusters after Fathom died — disabled (CRITICAL) or slower than
    `PILOT_TIMEOUT_MAX_S` (WARNING); None when it stops them in time or is unknown."""
    action, timeout = params.get("FS_PILOT_INPUT"), params.get("FS_PILOT_TIMEOUT")
    if action == FS_PILOT_INPUT_DISABLED:
        return "autopilot FS_PILOT_INPUT=0: thrust stays if we die", Severity.CRITICAL
    if timeout is not None and not timeout <= PILOT_TIMEOUT_MAX_S:
        return f"autopilot FS_PILOT_TIMEOUT {timeout:g} s > {PILOT_TIMEOUT_MAX_S:g} s", \
            Severity.WARNING
    return None


def autopilot_depth_scale(spec_grav: float, density: float, gravity: float) -> float | None:
    """Factor that turns ArduSub's depth (pressure over 9800 Pa/m · BARO_SPEC_GRAV) into
    ours (over ρ g of `[mavlink]`); None for a specific gravity that is not a number > 0."""
    if not (math.isfinite(spec_grav) and spec_grav > 0.0):
        return None
    return ARDUSUB_PA_PER_M * spec_grav / (density * gravity)


def rate_requests(mav: Any, settings: MavlinkSettings) -> list[Any]:
    """The COMMAND_LONG SET_MESSAGE_INTERVAL messages that ask the autopilot for the sensor
    streams the tick needs (`messages.sensor_intervals_us`), encoded with `mav`."""
    return [mav.command_long_encode(settings.system_id, settings.autopilot_component_id,
                                    MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us,
                                    0, 0, 0, 0, 0)
            for msg_id, interval_us in messages.sensor_intervals_us(settings).items()]


def is_rate_ack(msg: Any, settings: MavlinkSettings) -> bool:
    """A COMMAND_ACK of a SET_MESSAGE_INTERVAL from the configured autopilot component."""
    return bool(msg.get_type() == "COMMAND_ACK"
                and msg.command == MAV_CMD_SET_MESSAGE_INTERVAL
                and msg.get_srcComponent() == settings.autopilot_component_id)


class AutopilotDecoder:
    """Autopilot messages → measurements; heartbeat view, attitude, reboots, failsafe params.

    `on_back()` is called when the autopilot must be asked for its rates again: at its first
    heartbeat and after a reboot. `on_reboot` (optional) hears of a reboot first, so a caller
    can forget what the old boot told it (the surface watch of the calibration).
    `on_pressure(now, hPa)` hears every usable pressure sample of a pressure depth source and
    `on_autopilot_depth(now, depth)` the autopilot's own depth (VFR_HUD, None when unusable)
    while ours comes from another message: both feed the surface calibration.
    """

    def __init__(self, settings: MavlinkSettings, surface_hpa: Callable[[], float],
                 notice: Notice, on_back: Callable[[], None],
                 stats: InputStats | None = None) -> None:
        self.settings = settings
        self.surface_hpa = surface_hpa
        self.notice = notice
        self.on_back = on_back
        self.on_reboot: Callable[[], None] | None = None
        self.on_pressure: Callable[[float, float], None] | None = None
        self.on_autopilot_depth: Callable[[float, float | None], None] | None = None
        self.stats = stats if stats is not None else InputStats()
        self.depth_message = messages.DEPTH_MESSAGES[settings.depth_source]
        self.autopilot_params: dict[str, float] = {}  # AUTOPILOT_PARAMS as answered
        # the autopilot's own depth (VFR_HUD, GLOBAL_POSITION_INT): ArduSub sends exactly 0
        # until its EKF has an origin (~17 s after boot), a placeholder and not a depth;
        # its first non-zero reading of a boot makes it live, and it is then scaled by
        # `depth_scale` (BARO_SPEC_GRAV against our density and gravity, once answered)
        self.depth_placeholder = False
        self._autopilot_depth_live = False
        self.depth_scale = 1.0
        self.last_heartbeat_t: float | None = None
        self.armed = False
        self.mode: int | None = None
        self.last_valid_t: dict[MeasurementKind, float] = {}  # when each kind was last usable
        self.reboot_t = -math.inf  # when the last reboot was seen
        self._roll_pitch: tuple[float, float] | None = None
        self._attitude_t = -math.inf
        self._boot_ms: dict[str, int] = {}

    @property
    def last_depth_t(self) -> float | None:
        """When the last valid depth sample came (None: never)."""
        return self.last_valid_t.get("depth")

    @property
    def last_altitude_valid_t(self) -> float | None:
        """When the last valid altitude sample came (None: never)."""
        return self.last_valid_t.get("altitude")

    def view(self) -> AutopilotView:
        """What the core needs to know of the autopilot, as its heartbeats told it."""
        return AutopilotView(self.last_heartbeat_t, self.armed, self.mode)

    def _from_autopilot(self, msg: Any) -> bool:
        s = self.settings
        return bool(msg.get_srcSystem() == s.system_id
                    and msg.get_srcComponent() == s.autopilot_component_id)

    def decode(self, msg: Any, now: float) -> Measurement | None:
        """Take one message of the autopilot link; the measurement it carries, if any
        (others, and messages from other components, only update the view or are ignored)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if messages.is_autopilot_heartbeat(msg, self.settings):
                self._heartbeat(msg, now)
            return None
        if kind == "PARAM_VALUE":
            name = str(msg.param_id)
            if name in AUTOPILOT_PARAMS and self._from_autopilot(msg):
                self.autopilot_params[name] = float(msg.param_value)
                if name in DEPTH_PARAMS:
                    self._spec_grav(float(msg.param_value))
            return None
        if kind not in SENSOR_MESSAGES or not self._from_autopilot(msg):
            return None
        self._watch_boot(kind, msg, now)
        if kind == "ATTITUDE":
            rp = messages.attitude_from(msg)
            if rp is not None:
                self._roll_pitch, self._attitude_t = rp, now
                self.stats.attitude += 1
            return None
        if kind == "DISTANCE_SENSOR":
            return self._distance(msg, now)
        if kind == "VFR_HUD" and self.depth_message != "VFR_HUD" and \
                self.on_autopilot_depth is not None:
            self.on_autopilot_depth(now, messages.depth_from_vfr_hud(msg))
        if kind == self.depth_message:
            return self._depth(msg, now)
        return None

    def _heartbeat(self, msg: Any, now: float) -> None:
        self.stats.heartbeats += 1
        last = self.last_heartbeat_t
        first = last is None
        gap = math.inf if last is None else now - last  # (was `last or now`: 0 at t = 0)
        self.last_heartbeat_t = now
        self.armed = messages.is_armed(msg)
        self.mode = int(msg.custom_mode)
        if first:
            self.on_back()  # the first sight of the autopilot: ask for our rates
        elif gap > REBOOT_GAP_S:
            self._rebooted(now, f"autopilot back after {gap:.1f} s: rates requested")

    def _watch_boot(self, kind: str, msg: Any, now: float) -> None:
        boot = getattr(msg, "time_boot_ms", None)
        if not isinstance(boot, int):
            return
        last = self._boot_ms.get(kind)
        self._boot_ms[kind] = boot
        if last is not None and boot + BOOT_BACKWARDS_MS < last:
            self._boot_ms = {kind: boot}
            self._rebooted(now, "autopilot rebooted (boot time): rates requested")

    def _rebooted(self, now: float, text: str) -> None:
        if now - self.reboot_t < REBOOT_GAP_S:
            return  # one reboot, seen by several messages
        self.reboot_t = now
        self._autopilot_depth_live = False  # a new boot: its zero is a placeholder again
        self.stats.reboots += 1
        if self.on_reboot is not None:
            self.on_reboot()
        self.notice(text, Severity.WARNING)
        self.on_back()

    def _depth(self, msg: Any, now: float) -> Measurement:
        if msg.get_type() == "SCALED_PRESSURE2" and self.on_pressure is not None:
            press = getattr(msg, "press_abs", math.nan)
            if isinstance(press, int | float) and math.isfinite(press) and press > 0:
                self.on_pressure(now, float(press))
        depth = messages.depth_from(msg, self.settings, self.surface_hpa())
        if msg.get_type() in AUTOPILOT_DEPTHS and depth is not None:
            depth = self._autopilot_depth(depth)
        return self._measured("depth", now, depth)

    def _autopilot_depth(self, depth: float) -> float | None:
        """The autopilot's own depth in our units, or None while it is the boot placeholder
        (exactly 0 before the first non-zero reading of this boot), said once each way."""
        if depth == 0.0 and not self._autopilot_depth_live:
            if not self.depth_placeholder:
                self.depth_placeholder = True
                self.notice("autopilot depth 0: no EKF origin yet, waiting",
                            Severity.WARNING)
            return None
        self._autopilot_depth_live = True
        if self.depth_placeholder:
            self.depth_placeholder = False
            self.notice("autopilot depth valid: EKF origin set", Severity.NOTICE)
        return depth * self.depth_scale

    def _spec_grav(self, spec_grav: float) -> None:
        """ArduSub's BARO_SPEC_GRAV answered: our depth from its depth, said when it moves it."""
        s = self.settings
        scale = autopilot_depth_scale(spec_grav, s.water_density, s.gravity)
        if scale is None or scale == self.depth_scale:
            return
        self.depth_scale = scale
        if self.depth_message in AUTOPILOT_DEPTHS:
            self.notice(f"autopilot depth x{scale:.3f}: BARO_SPEC_GRAV {spec_grav:g}, "
                        f"rho {s.water_density:g}", Severity.NOTICE)

    def _distance(self, msg: Any, now: float) -> Measurement | None:
        if getattr(msg, "orientation", None) != messages.ORIENTATION_DOWN:
            return None  # another rangefinder (forward sonar…): not ours
        roll, pitch = (0.0, 0.0)
        if self._roll_pitch is not None and now - self._attitude_t <= ATTITUDE_STALE_S:
            roll, pitch = self._roll_pitch
        return self._measured("altitude", now,
                              messages.altitude_from_distance_sensor(msg, roll, pitch))

    def _measured(self, kind: MeasurementKind, now: float, value: float | None) -> Measurement:
        """The measurement of one decoded reading, counted (None: the reading is unusable)."""
        counter = kind if value is not None else f"{kind}_invalid"
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        if value is None:
            return Measurement(now, kind, math.nan, valid=False)
        self.last_valid_t[kind] = now
        return Measurement(now, kind, value)


class AutopilotTap:
    """The autopilot link's `on_message`, the first stop of every message it carries: decoded
    here, the measurement goes to `measured` (the tick's buffer) and the message on to
    `served` (recording, commands to 191, ACKs); a message that breaks the decoder goes to
    `failed` instead — our view of the vehicle is broken, and that is a fault."""

    def __init__(self, decoder: AutopilotDecoder, clock: Callable[[], float],
                 measured: Callable[[Measurement], None],
                 served: Callable[[Any, float], None],
                 failed: Callable[[Any, BaseException], None]) -> None:
        self.decoder, self.clock = decoder, clock
        self.measured, self.served, self.failed = measured, served, failed

    def __call__(self, msg: Any) -> None:
        """Decode one message, then hand on what it carries."""
        now = self.clock()
        try:
            m = self.decoder.decode(msg, now)
        except Exception as exc:  # any decoder failure: the caller's fault to handle
            self.failed(msg, exc)
            return
        if m is not None:
            self.measured(m)
        self.served(msg, now)


def keep_per_tick(settings: MavlinkSettings) -> int:
    """Measurements of one kind a tick takes at most: twice what the asked sensor rate
    delivers per tick, at least `KEEP_MIN` (10 Hz sensors, 10 Hz tick: 4)."""
    share = settings.sensor_rate_hz / settings.tick_hz
    return max(KEEP_MIN, math.ceil(KEEP_HEADROOM * share))


class MeasurementBuffer:
    """The decoded measurements waiting for the next tick: per kind and usability at most
    `keep` (the newest), the dropped ones counted in `stats` and a flood said to `notice`."""

    def __init__(self, keep: int, stats: InputStats, notice: Notice) -> None:
        self.keep_per_tick = keep
        self.stats, self.notice = stats, notice
        # per kind, usable and unusable apart: a flood of garbage cannot crowd out the one
        # good sample of a tick (the core still sees enough bad ones to flag them)
        self._pending: dict[tuple[str, bool], deque[Measurement]] = {
            (kind, good): deque(maxlen=keep)
            for kind in ("depth", "altitude") for good in (True, False)}
        self._flood: dict[str, tuple[float, int]] = {}  # kind → (window start, dropped)
        self._flood_said = -math.inf

    def put(self, m: Measurement) -> None:
        """Buffer one decoded measurement for the next tick, dropping (and counting) the
        oldest of its kind and usability when the tick's share is full."""
        q = self._pending[m.kind, m.valid and plausible(m.kind, m.value)]
        if len(q) == q.maxlen:
            self._dropped(m.kind, m.t)
        q.append(m)

    def take(self) -> tuple[Measurement, ...]:
        """The measurements since the last call (the next tick's): per kind at most
        `keep_per_tick`, the newest."""
        out = tuple(m for q in self._pending.values() for m in q)
        for q in self._pending.values():
            q.clear()
        return out

    def _dropped(self, kind: str, now: float) -> None:
        setattr(self.stats, f"{kind}_dropped", getattr(self.stats, f"{kind}_dropped") + 1)
        start, n = self._flood.get(kind, (now, 0))
        n += 1
        if now - start < FLOOD_WINDOW_S:
            self._flood[kind] = (start, n)
            return
        self._flood[kind] = (now, 0)
        if now - self._flood_said >= FLOOD_NOTICE_S:
            self._flood_said = now
            self.notice(f"{kind} flood: {n / (now - start):.0f}/s dropped", Severity.WARNING)
