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

The surface calibration (the pressure datum, on command and automatic) is protocol's too
(`protocol.mavlink.surface`). What is known of the autopilot is the decoder's: read
`inputs.decoder` (or `inputs.autopilot()`, the core's view).
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from config.settings import MavlinkSettings
from config.types import AutopilotView, Measurement, Severity, plausible
from protocol.mavlink.autopilot import AutopilotDecoder, InputStats, Notice
from protocol.mavlink.surface import CALIBRATION_WINDOW_S, SurfaceCalibration, SurfaceZero

KEEP_MIN = 4  # measurements of one kind kept per tick, at least
KEEP_HEADROOM = 2.0  # ... and this many times the asked sensor rate's share of a tick
FLOOD_NOTICE_S = 10.0  # a flood is said at most this often
FLOOD_WINDOW_S = 1.0  # the dropped rate is measured over at least this


def default_state_dir(configured: str) -> Path:
    """The state directory: configured, else `$STATE_DIRECTORY` (systemd), else XDG state."""
    if configured:
        return Path(configured).expanduser()
    env = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    if env:
        return Path(env)
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "fathom"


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
        self.notice = notice
        self.stats = InputStats()
        self.decoder = AutopilotDecoder(settings, lambda: self.surface.calibration.hpa, notice,
                                        on_reboot, self.stats)
        self.surface = SurfaceZero(settings, calibration, notice, self.stats,
                                   lambda: self.engaged(), lambda: self.decoder.reboot_t)
        self.decoder.on_reboot = self.surface.forget
        self.decoder.on_pressure = self.surface.pressure_sample
        self.decoder.on_autopilot_depth = self.surface.autopilot_depth
        self.keep_per_tick = keep_per_tick(settings)
        # per kind, usable and unusable apart: a flood of garbage cannot crowd out the one
        # good sample of a tick (the core still sees enough bad ones to flag them)
        self._pending: dict[tuple[str, bool], deque[Measurement]] = {
            (kind, good): deque(maxlen=self.keep_per_tick)
            for kind in ("depth", "altitude") for good in (True, False)}
        self._flood: dict[str, tuple[float, int]] = {}  # kind → (window start, dropped)
        self._flood_said = -math.inf
        self.engaged: Callable[[], bool] = lambda: False

    @property
    def calibration(self) -> SurfaceCalibration:
        """The surface pressure depth is measured from."""
        return self.surface.calibration

    @calibration.setter
    def calibration(self, calibration: SurfaceCalibration) -> None:
        self.surface.calibration = calibration

    def autopilot(self) -> AutopilotView:
        """What the core needs to know of the autopilot (protocol's decoded view)."""
        return self.decoder.view()

    # -- the tick's side ---------------------------------------------------------------------
    def handle(self, msg: Any, now: float) -> None:
        """Decode one autopilot message and buffer its measurement (tests and tools; the
        service's link decodes in protocol's `AutopilotTap`, which calls `put`)."""
        m = self.decoder.decode(msg, now)
        if m is not None:
            self.put(m)

    def put(self, m: Measurement) -> None:
        """Buffer one decoded measurement for the next tick."""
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
        q = self._pending[m.kind, m.valid and plausible(m.kind, m.value)]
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

    # -- surface calibration ---------------------------------------------------------------
    def pressure_mean(self, now: float, window: float = CALIBRATION_WINDOW_S
                      ) -> tuple[float, float] | None:
        """(mean, spread) of the pressure samples of the last `window` s, None if none."""
        return self.surface.pressure_mean(now, window)

    def calibrate(self, now: float, source: str = "command") -> str | None:
        """Make the current pressure the surface; a refusal reason, or None when done."""
        return self.surface.calibrate(now, source)
