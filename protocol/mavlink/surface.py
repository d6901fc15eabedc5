"""The surface pressure that depth from pressure is measured from, and how it is set.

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
  An operator's calibration (on command) is never overwritten by the automatic one: it stays
  until the next command (the autopilot's "surface" 0.19 s later used to replace it).
Until the first calibration the standard atmosphere (1013.25 hPa) is assumed and the runtime
says so.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from config.load import atomic_write
from config.settings import MavlinkSettings
from config.types import Severity
from protocol.mavlink import messages
from protocol.mavlink.autopilot import InputStats, Notice
from protocol.mavlink.defaults import STANDARD_SURFACE_HPA

SURFACE_FILE = "surface.json"
COMMAND_SOURCE = "command"  # an operator's calibration: the automatic one never replaces it
CALIBRATION_WINDOW_S = 1.0  # pressure samples averaged by a calibration
AUTO_SURFACE_BAND_M = 0.10  # the autopilot's depth within this of 0 m means "at the surface"
AUTO_SURFACE_HOLD_S = 3.0  # ... for this long before we believe it
AUTO_STEADY_HPA = 0.5  # and the pressure spread over the hold below this (≈ 5 mm of water)
AUTO_MAX_SHIFT_M = 0.5  # an automatic calibration may move our zero by at most this
AUTO_MIN_CHANGE_HPA = 0.2  # smaller corrections are not worth a write (≈ 2 mm)
AUTO_MIN_INTERVAL_S = 60.0  # at most one automatic calibration per minute
AUTO_AFTER_REBOOT_S = 15.0  # no automatic calibration this soon after an autopilot reboot
PRESSURE_SPACING_S = 0.005  # calibration pressure samples: at most 200 Hz kept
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
    hpa: float = STANDARD_SURFACE_HPA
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


class SurfaceZero:
    """The recent pressure samples and the two ways they set the surface: on command
    (`calibrate`) and when the autopilot says it is at the surface (`autopilot_depth`).

    Fed by `AutopilotDecoder` (`on_pressure`, `on_autopilot_depth`, `on_reboot`); `engaged`
    and `reboot_t` are asked when needed (never while engaged; not soon after a reboot)."""

    def __init__(self, settings: MavlinkSettings, calibration: SurfaceCalibration,
                 notice: Notice, stats: InputStats, engaged: Callable[[], bool],
                 reboot_t: Callable[[], float]) -> None:
        self.settings = settings
        self.calibration = calibration
        self.notice = notice
        self.stats = stats
        self.engaged = engaged
        self.reboot_t = reboot_t
        self.depth_message = messages.DEPTH_MESSAGES[settings.depth_source]
        self._pressure: deque[tuple[float, float]] = deque(maxlen=2000)
        self._surface_since: float | None = None
        self._last_auto = -math.inf

    def forget(self) -> None:
        """A reboot: what the old boot said of the surface no longer counts."""
        self._surface_since = None

    def pressure_sample(self, now: float, press: float) -> None:
        """Keep a pressure sample for calibrations (at most every `PRESSURE_SPACING_S`)."""
        if not self._pressure or now - self._pressure[-1][0] >= PRESSURE_SPACING_S:
            self._pressure.append((now, press))

    def pressure_mean(self, now: float, window: float = CALIBRATION_WINDOW_S
                      ) -> tuple[float, float] | None:
        """(mean, spread) of the pressure samples of the last `window` s, None if none."""
        values = [p for t, p in self._pressure if now - t <= window]
        if not values:
            return None
        return sum(values) / len(values), max(values) - min(values)

    def calibrate(self, now: float, source: str = COMMAND_SOURCE) -> str | None:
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

    def autopilot_depth(self, now: float, depth: float | None) -> None:
        """The autopilot's own depth (VFR_HUD) while ours comes from pressure."""
        if self.depth_message != "SCALED_PRESSURE2" or (
                self.calibration.calibrated and self.calibration.source == COMMAND_SOURCE):
            return  # the operator's zero stands until the next command
        if depth is None or abs(depth) > AUTO_SURFACE_BAND_M or self.engaged():
            self._surface_since = None
            return
        if self._surface_since is None:
            self._surface_since = now
            return
        if now - self._surface_since < AUTO_SURFACE_HOLD_S or \
                now - self._last_auto < AUTO_MIN_INTERVAL_S or \
                now - self.reboot_t() < AUTO_AFTER_REBOOT_S:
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
