"""The autopilot's measurements buffered for the tick, and the surface calibration.

Decoding is protocol's (`protocol.mavlink.autopilot.AutopilotDecoder`: measurements, the
autopilot view, reboot detection, the pilot-failsafe parameters); `Inputs.handle(msg, now)`
hands each message to it and only moves the resulting `Measurement`s into a buffer for the
next tick (`take()`).

A flood cannot starve the tick: at most `keep_per_tick` measurements of each kind wait for
the next tick (the newest; older ones are dropped and counted in `InputStats`), usable and
unusable ones (invalid, or outside the core's plausible range) apart, so garbage never crowds
out a good sample. The observer gets a bounded batch whatever the autopilot link delivers,
and a sustained flood is said at most every `FLOOD_NOTICE_S` ("depth flood: N/s dropped",
WARNING).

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
from config.types import Measurement, Severity
from protocol.mavlink import messages
from protocol.mavlink.autopilot import (  # decoding is protocol's; the old names still work here
    ATTITUDE_STALE_S as ATTITUDE_STALE_S,
)
from protocol.mavlink.autopilot import BOOT_BACKWARDS_MS as BOOT_BACKWARDS_MS
from protocol.mavlink.autopilot import FS_PILOT_INPUT_DISABLED as FS_PILOT_INPUT_DISABLED
from protocol.mavlink.autopilot import PILOT_FAILSAFE_PARAMS as PILOT_FAILSAFE_PARAMS
from protocol.mavlink.autopilot import PILOT_TIMEOUT_MAX_S as PILOT_TIMEOUT_MAX_S
from protocol.mavlink.autopilot import REBOOT_GAP_S as REBOOT_GAP_S
from protocol.mavlink.autopilot import SENSOR_MESSAGES as SENSOR_MESSAGES
from protocol.mavlink.autopilot import AutopilotDecoder, InputStats, Notice
from protocol.mavlink.autopilot import pilot_failsafe_problem as pilot_failsafe_problem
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
KEEP_MIN = 4  # measurements of one kind kept per tick, at least
KEEP_HEADROOM = 2.0  # ... and this many times the asked sensor rate's share of a tick
FLOOD_NOTICE_S = 10.0  # a flood is said at most this often
FLOOD_WINDOW_S = 1.0  # the dropped rate is measured over at least this
PRESSURE_SPACING_S = 0.005  # calibration pressure samples: at most 200 Hz kept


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


def keep_per_tick(settings: MavlinkSettings) -> int:
    """Measurements of one kind a tick takes at most: twice what the asked sensor rate
    delivers per tick, at least `KEEP_MIN` (10 Hz sensors, 10 Hz tick: 4)."""
    share = settings.sensor_rate_hz / settings.tick_hz
    return max(KEEP_MIN, math.ceil(KEEP_HEADROOM * share))


class Inputs:
    """The tick's measurement buffer over protocol's decoder, and the surface calibration."""

    def __init__(self, settings: MavlinkSettings, calibration: SurfaceCalibration,
                 notice: Notice, on_reboot: Callable[[], None]) -> None:
        self.settings = settings
        self.calibration = calibration
        self.notice = notice
        self.stats = InputStats()
        self.decoder = AutopilotDecoder(settings, lambda: self.calibration.hpa, notice,
                                        on_reboot, self.stats)
        self.decoder.on_reboot = self._forget_surface
        self.decoder.on_pressure = self._pressure_sample
        self.decoder.on_autopilot_depth = self._autopilot_depth
        self.depth_message = self.decoder.depth_message
        self.keep_per_tick = keep_per_tick(settings)
        # per kind, usable and unusable apart: a flood of garbage cannot crowd out the one
        # good sample of a tick (the core still sees enough bad ones to flag them)
        self._pending: dict[tuple[str, bool], deque[Measurement]] = {
            (kind, good): deque(maxlen=self.keep_per_tick)
            for kind in ("depth", "altitude") for good in (True, False)}
        self._flood: dict[str, tuple[float, int]] = {}  # kind → (window start, dropped)
        self._flood_said = -math.inf
        self._pressure: deque[tuple[float, float]] = deque(maxlen=2000)
        self._surface_since: float | None = None
        self._last_auto = -math.inf
        self.engaged: Callable[[], bool] = lambda: False

    # -- the decoder's view, as before ---------------------------------------------------------
    @property
    def autopilot_params(self) -> dict[str, float]:
        """The autopilot's PILOT_FAILSAFE_PARAMS as answered."""
        return self.decoder.autopilot_params

    @property
    def last_heartbeat_t(self) -> float | None:
        """When the autopilot's heartbeat was last heard (None: never)."""
        return self.decoder.last_heartbeat_t

    @property
    def armed(self) -> bool:
        """The autopilot's armed flag from its last heartbeat."""
        return self.decoder.armed

    @property
    def mode(self) -> int | None:
        """The autopilot's custom mode from its last heartbeat."""
        return self.decoder.mode

    @property
    def last_depth_t(self) -> float | None:
        """When the last valid depth sample came."""
        return self.decoder.last_depth_t

    @property
    def last_altitude_valid_t(self) -> float | None:
        """When the last valid altitude sample came."""
        return self.decoder.last_altitude_valid_t

    def autopilot(self) -> AutopilotView:
        """What the core needs to know of the autopilot."""
        d = self.decoder
        return AutopilotView(d.last_heartbeat_t, d.armed, d.mode)

    # -- the tick's side ---------------------------------------------------------------------
    def handle(self, msg: Any, now: float) -> None:
        """Take one message from the autopilot link: its measurement, if any, waits for the
        next tick."""
        m = self.decoder.decode(msg, now)
        if m is not None:
            self._queue(m)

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
            self.notice(f"{kind} flood: {n / (now - start):.0f}/s dropped", Severity.WARNING)

    def _forget_surface(self) -> None:
        """A reboot: what the old boot said of the surface no longer counts."""
        self._surface_since = None

    def _pressure_sample(self, now: float, press: float) -> None:
        """Keep a pressure sample for calibrations (at most every `PRESSURE_SPACING_S`)."""
        if not self._pressure or now - self._pressure[-1][0] >= PRESSURE_SPACING_S:
            self._pressure.append((now, press))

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
        self.notice(f"surface {mean[0]:.1f} hPa ({source}, was {old:.1f})", Severity.NOTICE)
        return None

    def _autopilot_depth(self, now: float, depth: float | None) -> None:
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
                now - self.decoder.reboot_t < AUTO_AFTER_REBOOT_S:
            return
        mean = self.pressure_mean(now, AUTO_SURFACE_HOLD_S)
        if mean is None or mean[1] > AUTO_STEADY_HPA:
            return
        cal = self.calibration
        s = self.settings
        ours = messages.pressure_to_depth(mean[0], cal.hpa, s.water_density, s.gravity)
        self._last_auto = now
        if cal.calibrated and abs(ours) > AUTO_MAX_SHIFT_M:
            self.notice(f"autopilot says surface, we read {ours:.2f} m: kept", Severity.WARNING)
            return
        if cal.calibrated and abs(mean[0] - cal.hpa) < AUTO_MIN_CHANGE_HPA:
            return
        old = cal.hpa
        why = cal.set(mean[0], "autopilot at surface")
        if why is not None:
            self.notice(f"autopilot says surface: {why}", Severity.WARNING)
            return
        self.stats.calibrations += 1
        self.notice(f"surface {mean[0]:.1f} hPa (autopilot, was {old:.1f})", Severity.NOTICE)
