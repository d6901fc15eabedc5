"""Coverage-guided fuzzing of the wire path with atheris (optional; not a dependency, not in CI).

Each input is a byte stream cut into chunks (as TCP or a serial line delivers it); it goes
through the real `FrameSplitter` of `protocol/mavlink/link.py`, every decoded message through
the runtime's `Inputs.handle` (the autopilot side) and the message mappings, and the
resulting measurements through one `ControlCore.tick`. Anything that raises is a finding; so
is a non-finite thrust or a command outside the thrusters' range.

    python3 -m pip install atheris
    python3 tests/atheris_link.py -atheris_runs=2000000 -max_len=600 corpus/

See docs/safety.md ("Bad input on the wire").
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from pathlib import Path

os.environ["MAVLINK20"] = "1"  # before any pymavlink dialect import (LIBRARIES.md)

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import atheris

with atheris.instrument_imports():
    from config.settings import Settings
    from protocol.mavlink import messages
    from protocol.mavlink.link import FrameSplitter, LinkStats, new_mavlink
    from service.core.tick import ControlCore, TickInputs
    from service.runtime.inputs import Inputs, SurfaceCalibration

SETTINGS = Settings()
STATE = Path(tempfile.mkdtemp(prefix="atheris_fathom_"))


def one_input(data: bytes) -> None:
    """Feed one fuzz input through splitter → inputs → mappings → one tick."""
    fdp = atheris.FuzzedDataProvider(data)
    stats = LinkStats()
    splitter = FrameSplitter(new_mavlink(255, 190), stats)
    inputs = Inputs(SETTINGS.mavlink, SurfaceCalibration(STATE / "surface.json"),
                    lambda text, severity: None, lambda: None)
    core = ControlCore(SETTINGS)
    now = 0.0
    while fdp.remaining_bytes():
        chunk = fdp.ConsumeBytes(fdp.ConsumeIntInRange(1, 128))
        for msg in splitter.feed(chunk, final=fdp.ConsumeBool()):
            now += 0.01
            inputs.handle(msg, now)
            messages.depth_from(msg, SETTINGS.mavlink, messages.STANDARD_SURFACE_HPA)
            if msg.get_type() == "DISTANCE_SENSOR":
                messages.altitude_from_distance_sensor(msg, 0.1, -0.1)
    out = core.tick(TickInputs(now + 0.1, inputs.take(), inputs.autopilot()))
    cmd = out.command
    curve = SETTINGS.vehicle.thrusters
    if not (math.isfinite(cmd.thrust_n) and curve.t_min <= cmd.thrust_n <= curve.t_max
            and curve.u_min <= cmd.rpm_pct <= curve.u_max):
        raise AssertionError(f"unsafe command {cmd}")


def main() -> None:
    """Run libFuzzer over `one_input` with the command line's options."""
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
