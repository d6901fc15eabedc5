"""The autopilot side of `fathom run` wired together: protocol's decoder, the surface
calibration depth is measured from, and the tick's measurement buffer.

Decoding and buffering are protocol's decode stage (`protocol.mavlink.autopilot`): the link's
`AutopilotTap` decodes each message with `decoder` and puts its measurement into `buffer`
(`MeasurementBuffer`), which the step takes for each tick; the surface calibration (the
pressure datum, on command and automatic) is `protocol.mavlink.surface`. `Inputs` only builds
them over one `InputStats` and connects the decoder's reboot and pressure callbacks to the
calibration. What is known of the autopilot is the decoder's: `inputs.decoder`, or
`inputs.autopilot()` (the core's view).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from config.settings import MavlinkSettings
from config.types import AutopilotView
from protocol.mavlink.autopilot import (
    AutopilotDecoder,
    InputStats,
    MeasurementBuffer,
    Notice,
    keep_per_tick,
)
from protocol.mavlink.surface import CALIBRATION_WINDOW_S, SurfaceCalibration, SurfaceZero


class Inputs:
    """Protocol's decoder, the surface calibration and the tick's buffer, over one `InputStats`."""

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
        self.buffer = MeasurementBuffer(keep_per_tick(settings), self.stats, notice)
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

    def handle(self, msg: Any, now: float) -> None:
        """Decode one autopilot message and buffer its measurement (tests and tools; the
        service's link does this in protocol's `AutopilotTap`)."""
        m = self.decoder.decode(msg, now)
        if m is not None:
            self.buffer.put(m)

    # -- surface calibration ---------------------------------------------------------------
    def pressure_mean(self, now: float, window: float = CALIBRATION_WINDOW_S
                      ) -> tuple[float, float] | None:
        """(mean, spread) of the pressure samples of the last `window` s, None if none."""
        return self.surface.pressure_mean(now, window)

    def calibrate(self, now: float, source: str = "command") -> str | None:
        """Make the current pressure the surface; a refusal reason, or None when done."""
        return self.surface.calibrate(now, source)
