"""The autopilot's messages as the control core's inputs (INTERFACES §2 "From the autopilot").

`Inputs.handle(msg, now)` turns each sensor message into a `Measurement` buffered for the next
tick (`take()`), keeps roll/pitch for tilt compensation, the autopilot's HEARTBEAT as an
`AutopilotView`, and watches for an autopilot reboot (heartbeat gap, `time_boot_ms` going
backwards) so the runtime asks for its message rates again.

A flood cannot starve the tick: at most `keep_per_tick` measurements of each kind wait for
the next tick (the newest; older ones are dropped and counted in `InputStats`), usable and
unusable ones (invalid, or outside the core's plausible range) apart, so garbage never crowds
out a good sample. The observer gets a bounded batch whatever the autopilot link delivers,
and a sustained flood is said at most every `FLOOD_NOTICE_S` ("depth flood: N/s dropped",
WARNING).

The autopilot's pilot-input failsafe parameters (ArduSub FS_PILOT_INPUT, FS_PILOT_TIMEOUT),
read by the runtime at start, are kept from their PARAM_VALUE answers (`autopilot_params`);
`pilot_failsafe_problem` says whether they would leave the thrusters on after Fathom died.

Surface calibration (depth from pressure): the surface pressure lives in
`<state_dir>/surface.json`, written atomically, loaded at start and never re-zeroed by a
restart — a service restarted mid-dive keeps believing the depth it had. It is set
- on command: `MAV_CMD_PREFLIGHT_CALIBRATION` with param3 = 1 (ArduPilot's "ground pressure"
  calibration, the one ArduSub itself uses to zero depth), refused while engaged or without a
  fresh pressure sample — the mean of the last second of samples becomes the surface;
- automatically, when the autopilot's own depth (`VFR_HUD.alt`) has said "at the surface"
  (|depth| ≤ `AUTO_SURFACE_BAND_M`) for `AUTO_SURFACE_HOLD_S` while not engaged, the pressure
  was steady meanwhile, and — once a calibration exists — our own depth is within
  `AUTO_MAX_SHIFT_M` of the surface too. The last rule matters: ArduSub zeroes its depth at
  boot, so an autopilot rebooted at 10 m reports 0 m, and that claim must not move our zero.
Until the first calibration the standard atmosphere (1013.25 hPa) is assumed and the runtime
says so.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from config.load import atomic_write
from config.settings import MavlinkSettings
from config.types import Measurement
from protocol.mavlink import messages
from service.core.safety import AutopilotView
from service.core.tick import ALTITUDE_PLAUSIBLE, DEPTH_PLAUSIBLE

SURFACE_FILE = "surface.json"
CALIBRATION_WINDOW_S = 1.0  # pressure samples averaged by a calibration
AUTO_SURFACE_BAND_M = 0.10  # the autopilot's depth within this of 0 m means "at the surface"
AUTO_SURFACE_HOLD_S = 3.0  # ... for this long before we believe it
AUTO_STEADY_HPA = 0.5  # and the pressure spread over the hold below this (≈ 5 mm of water)
AUTO_MAX_SHIFT_M = 0.5  # an automatic calibration may move our zero by at most this
AUTO_MIN_CHANGE_HPA = 0.2  # smaller corrections are not worth a write (≈ 2 mm)
AUTO_MIN_INTERVAL_S = 60.0  # at most one automatic calibration per minute
AUTO_AFTER_REBOOT_S = 15.0  # no automatic calibration this soon after an autopilot reboot
REBOOT_GAP_S = 2.5  # autopilot heartbeat (1 Hz) silent this long: treat it as a reboot
BOOT_BACKWARDS_MS = 1000  # time_boot_ms going back by more than this: the autopilot restarted
ATTITUDE_STALE_S = 1.0  # older roll/pitch are not used for tilt compensation
KEEP_MIN = 4  # measurements of one kind kept per tick, at least
KEEP_HEADROOM = 2.0  # ... and this many times the asked sensor rate's share of a tick
FLOOD_NOTICE_S = 10.0  # a flood is said at most this often
FLOOD_WINDOW_S = 1.0  # the dropped rate is measured over at least this
PRESSURE_SPACING_S = 0.005  # calibration pressure samples: at most 200 Hz kept
PILOT_FAILSAFE_PARAMS = ("FS_PILOT_INPUT", "FS_PILOT_TIMEOUT")
PILOT_TIMEOUT_MAX_S = 3.0  # ArduSub's default FS_PILOT_TIMEOUT, the top of its documented range
FS_PILOT_INPUT_DISABLED = 0.0
SENSOR_MESSAGES = ("SCALED_PRESSURE2", "VFR_HUD", "GLOBAL_POSITION_INT", "DISTANCE_SENSOR",
                   "ATTITUDE")


def default_state_dir(configured: str) -> Path:
    """The state directory: configured, else `$STATE_DIRECTORY` (systemd), else XDG state."""
    if configured:
        return Path(configured).expanduser()
    env = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    if env:
        return Path(env)
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "fathom"


SURFACE_HPA_RANGE = (500.0, 1200.0)  # a plausible surface pressure: set, automatic or stored


def surface_problem(hpa: float) -> str | None:
    """Why `hpa` cannot be the surface pressure (None: plausible); ≤ 50 characters."""
    lo, hi = SURFACE_HPA_RANGE
    if math.isfinite(hpa) and lo <= hpa <= hi:
        return None
    return f"surface {hpa:.1f} hPa implausible: not in {lo:g}..{hi:g}"


@dataclass
class SurfaceCalibration:
    """The persisted surface pressure (hPa) that pressure → depth is measured from.

    The same bounds (`SURFACE_HPA_RANGE`) hold when it is set and when it is loaded: an
    implausible pressure is refused, and a stored one outside them is not used and is said
    (`problem`), not dropped without a word."""

    path: Path
    hpa: float = messages.STANDARD_SURFACE_HPA
    calibrated: bool = False
    source: str = "default"
    wall_time: float = 0.0
    problem: str = ""  # why a stored calibration was not used (the runtime says it at start)

    @classmethod
    def load(cls, path: Path) -> SurfaceCalibration:
        """The calibration in `path`; the standard atmosphere when missing, and also when
        damaged or implausible — then with `problem` saying so."""
        cal = cls(path)
        if not path.exists():
            return cal
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            hpa = float(data["surface_hpa"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            cal.problem = f"{path} unreadable ({exc}): depth uses the standard atmosphere"
            return cal
        why = surface_problem(hpa)
        if why is not None:
            cal.problem = f"{path}: stored {why} hPa, not used: depth uses the standard " \
                          "atmosphere; calibrate at the surface"
            return cal
        cal.hpa, cal.calibrated = hpa, True
        cal.source = str(data.get("source", "file"))
        cal.wall_time = float(data.get("wall_time", 0.0))
        return cal

    def set(self, hpa: float, source: str) -> str | None:
        """Take a new surface pressure and persist it (atomic: old or new, never torn); the
        reason when refused (implausible, or not written: the old calibration stays)."""
        why = surface_problem(hpa)
        if why is not None:
            return why
        wall_time = time.time()
        try:
            atomic_write(self.path, json.dumps({"surface_hpa": hpa, "source": source,
                                                "wall_time": wall_time}) + "\n")
        except OSError as exc:
            return f"surface not saved: {exc.strerror or exc}"
        self.hpa, self.calibrated, self.source, self.wall_time = hpa, True, source, wall_time
        self.problem = ""
        return None


@dataclass
class InputStats:
    """Counters for status and tests."""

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


Notice = Callable[[str, int], None]  # (text, MAV_SEVERITY) → the operator


def pilot_failsafe_problem(params: dict[str, float]) -> tuple[str, int] | None:
    """(text, MAV_SEVERITY) when the autopilot's pilot-input failsafe would leave our last
    command on the thrusters after Fathom died — disabled (CRITICAL) or slower than
    `PILOT_TIMEOUT_MAX_S` (WARNING); None when it stops them in time or is unknown."""
    action, timeout = params.get("FS_PILOT_INPUT"), params.get("FS_PILOT_TIMEOUT")
    if action == FS_PILOT_INPUT_DISABLED:
        return "autopilot FS_PILOT_INPUT=0: thrust stays if we die", 2
    if timeout is not None and not timeout <= PILOT_TIMEOUT_MAX_S:
        return f"autopilot FS_PILOT_TIMEOUT {timeout:g} s > {PILOT_TIMEOUT_MAX_S:g} s", 4
    return None


def keep_per_tick(settings: MavlinkSettings) -> int:
    """Measurements of one kind a tick takes at most: twice what the asked sensor rate
    delivers per tick, at least `KEEP_MIN` (10 Hz sensors, 10 Hz tick: 4)."""
    share = settings.sensor_rate_hz / settings.tick_hz
    return max(KEEP_MIN, math.ceil(KEEP_HEADROOM * share))


class Inputs:
    """Autopilot messages → measurements, attitude, autopilot view, reboot and calibration."""

    def __init__(self, settings: MavlinkSettings, calibration: SurfaceCalibration,
                 notice: Notice, on_reboot: Callable[[], None]) -> None:
        self.settings = settings
        self.calibration = calibration
        self.notice = notice
        self.on_reboot = on_reboot
        self.stats = InputStats()
        self.depth_message = messages.DEPTH_MESSAGES[settings.depth_source]
        self.keep_per_tick = keep_per_tick(settings)
        # per kind, usable and unusable apart: a flood of garbage cannot crowd out the one
        # good sample of a tick (the core still sees enough bad ones to flag them)
        self._pending: dict[tuple[str, bool], deque[Measurement]] = {
            (kind, good): deque(maxlen=self.keep_per_tick)
            for kind in ("depth", "altitude") for good in (True, False)}
        self._flood: dict[str, tuple[float, int]] = {}  # kind → (window start, dropped)
        self._flood_said = -math.inf
        self.autopilot_params: dict[str, float] = {}  # PILOT_FAILSAFE_PARAMS as answered
        self._roll_pitch: tuple[float, float] | None = None
        self._attitude_t = -math.inf
        self.last_heartbeat_t: float | None = None
        self.armed = False
        self.mode: int | None = None
        self._boot_ms: dict[str, int] = {}
        self._pressure: deque[tuple[float, float]] = deque(maxlen=2000)
        self.last_depth_t: float | None = None
        self.last_altitude_valid_t: float | None = None
        self._surface_since: float | None = None
        self._last_auto = -math.inf
        self._reboot_t = -math.inf
        self.engaged: Callable[[], bool] = lambda: False

    # -- the tick's side ---------------------------------------------------------------------
    def take(self) -> tuple[Measurement, ...]:
        """The measurements since the last call (the next tick's): per kind at most
        `keep_per_tick`, the newest."""
        out = tuple(m for q in self._pending.values() for m in q)
        for q in self._pending.values():
            q.clear()
        return out

    def _queue(self, m: Measurement) -> None:
        """Buffer one measurement for the next tick, dropping (and counting) the oldest of
        its kind and usability when the tick's share is full."""
        lo, hi = DEPTH_PLAUSIBLE if m.kind == "depth" else ALTITUDE_PLAUSIBLE
        q = self._pending[m.kind, m.valid and math.isfinite(m.value) and lo <= m.value <= hi]
        if len(q) == q.maxlen:
            self._dropped(m.kind, m.t)
        q.append(m)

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
            self.notice(f"{kind} flood: {n / (now - start):.0f}/s dropped", 4)

    def autopilot(self) -> AutopilotView:
        """What the core needs to know of the autopilot."""
        return AutopilotView(self.last_heartbeat_t, self.armed, self.mode)

    # -- messages ----------------------------------------------------------------------------
    def _from_autopilot(self, msg: Any) -> bool:
        s = self.settings
        return bool(msg.get_srcSystem() == s.system_id
                    and msg.get_srcComponent() == s.autopilot_component_id)

    def handle(self, msg: Any, now: float) -> None:
        """Take one message from the autopilot link (others are ignored here)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if messages.is_autopilot_heartbeat(msg, self.settings):
                self._heartbeat(msg, now)
            return
        if kind == "PARAM_VALUE":
            name = str(msg.param_id)
            if name in PILOT_FAILSAFE_PARAMS and self._from_autopilot(msg):
                self.autopilot_params[name] = float(msg.param_value)
            return
        if kind not in SENSOR_MESSAGES or not self._from_autopilot(msg):
            return
        self._watch_boot(kind, msg, now)
        if kind == "ATTITUDE":
            rp = messages.attitude_from(msg)
            if rp is not None:
                self._roll_pitch, self._attitude_t = rp, now
                self.stats.attitude += 1
            return
        if kind == "DISTANCE_SENSOR":
            self._distance(msg, now)
            return
        if kind == "VFR_HUD" and self.depth_message != "VFR_HUD":
            self._autopilot_depth(messages.depth_from_vfr_hud(msg), now)
        if kind == self.depth_message:
            self._depth(msg, now)

    def _heartbeat(self, msg: Any, now: float) -> None:
        self.stats.heartbeats += 1
        first = self.last_heartbeat_t is None
        gap = math.inf if first else now - (self.last_heartbeat_t or now)
        self.last_heartbeat_t = now
        self.armed = messages.is_armed(msg)
        self.mode = int(msg.custom_mode)
        if first:
            self.on_reboot()  # the first sight of the autopilot: ask for our rates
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
        if now - self._reboot_t < REBOOT_GAP_S:
            return  # one reboot, seen by several messages
        self._reboot_t = now
        self.stats.reboots += 1
        self._surface_since = None
        self.notice(text, 4)
        self.on_reboot()

    def _depth(self, msg: Any, now: float) -> None:
        if msg.get_type() == "SCALED_PRESSURE2":
            press = getattr(msg, "press_abs", math.nan)
            if isinstance(press, int | float) and math.isfinite(press) and press > 0 and \
                    (not self._pressure or now - self._pressure[-1][0] >= PRESSURE_SPACING_S):
                self._pressure.append((now, float(press)))
        depth = messages.depth_from(msg, self.settings, self.calibration.hpa)
        if depth is None:
            self.stats.depth_invalid += 1
            self._queue(Measurement(now, "depth", math.nan, valid=False))
            return
        self.stats.depth += 1
        self.last_depth_t = now
        self._queue(Measurement(now, "depth", depth))

    def _distance(self, msg: Any, now: float) -> None:
        if getattr(msg, "orientation", None) != messages.ORIENTATION_DOWN:
            return  # another rangefinder (forward sonar…): not ours
        roll, pitch = (0.0, 0.0)
        if self._roll_pitch is not None and now - self._attitude_t <= ATTITUDE_STALE_S:
            roll, pitch = self._roll_pitch
        h = messages.altitude_from_distance_sensor(msg, roll, pitch)
        if h is None:
            self.stats.altitude_invalid += 1
            self._queue(Measurement(now, "altitude", math.nan, valid=False))
            return
        self.stats.altitude += 1
        self.last_altitude_valid_t = now
        self._queue(Measurement(now, "altitude", h))

    # -- surface calibration ---------------------------------------------------------------
    def pressure_mean(self, now: float, window: float = CALIBRATION_WINDOW_S
                      ) -> tuple[float, float] | None:
        """(mean, spread) of the pressure samples of the last `window` s, None if none."""
        values = [p for t, p in self._pressure if now - t <= window]
        if not values:
            return None
        return sum(values) / len(values), max(values) - min(values)

    def calibrate(self, now: float, source: str = "command") -> str | None:
        """Make the current pressure the surface; a refusal reason, or None when done."""
        if self.depth_message != "SCALED_PRESSURE2":
            return f"depth comes from {self.depth_message}: no pressure to zero"
        if self.engaged():
            return "cannot zero depth while engaged"
        mean = self.pressure_mean(now)
        if mean is None:
            return "no fresh pressure sample to zero depth"
        old = self.calibration.hpa
        why = self.calibration.set(mean[0], source)
        if why is not None:
            return why
        self.stats.calibrations += 1
        self._pressure.clear()
        self.notice(f"surface {mean[0]:.1f} hPa ({source}, was {old:.1f})", 5)
        return None

    def _autopilot_depth(self, depth: float | None, now: float) -> None:
        """The autopilot's own depth (VFR_HUD) while ours comes from pressure."""
        if self.depth_message != "SCALED_PRESSURE2":
            return
        if depth is None or abs(depth) > AUTO_SURFACE_BAND_M or self.engaged():
            self._surface_since = None
            return
        if self._surface_since is None:
            self._surface_since = now
            return
        if now - self._surface_since < AUTO_SURFACE_HOLD_S or \
                now - self._last_auto < AUTO_MIN_INTERVAL_S or \
                now - self._reboot_t < AUTO_AFTER_REBOOT_S:
            return
        mean = self.pressure_mean(now, AUTO_SURFACE_HOLD_S)
        if mean is None or mean[1] > AUTO_STEADY_HPA:
            return
        cal = self.calibration
        s = self.settings
        ours = messages.pressure_to_depth(mean[0], cal.hpa, s.water_density, s.gravity)
        self._last_auto = now
        if cal.calibrated and abs(ours) > AUTO_MAX_SHIFT_M:
            self.notice(f"autopilot says surface, we read {ours:.2f} m: kept", 4)
            return
        if cal.calibrated and abs(mean[0] - cal.hpa) < AUTO_MIN_CHANGE_HPA:
            return
        old = cal.hpa
        why = cal.set(mean[0], "autopilot at surface")
        if why is not None:
            self.notice(f"autopilot says surface: {why}", 4)
            return
        self.stats.calibrations += 1
        self.notice(f"surface {mean[0]:.1f} hPa (autopilot, was {old:.1f})", 5)
