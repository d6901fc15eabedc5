"""Coverage-guided fuzzing of the wire path with atheris (optional; not a dependency, not in CI).

Each input is a byte stream cut into chunks (as TCP or a serial line delivers it); it goes
through the real `FrameSplitter` of `protocol/mavlink/link.py`, every decoded message through
the runtime's `Inputs.handle` (the autopilot side) and the message mappings, and the
resulting measurements through one `ControlCore.tick`. Anything that raises is a finding; so
is a non-finite thrust or a command outside the thrusters' range.

    python3 -m pip install atheris
    python3 tests/atheris_link.py --write-seeds corpus/   # valid frames to start from
    python3 tests/atheris_link.py -atheris_runs=2000000 -max_len=600 corpus/

Random bytes almost never carry a valid CRC, so the seeds (whole frames of every message
the service reads, from the autopilot's identity) are what lets the mutations reach the
handlers.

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


def write_seeds(directory: Path) -> None:
    """A seed corpus: streams of valid frames the service reads, some back to back."""
    mav = new_mavlink(1, 1)
    frames = [mav.heartbeat_encode(12, 3, 209, 19, 4),
              mav.scaled_pressure2_encode(1000, 1053.4, 0.0, 1500),
              mav.vfr_hud_encode(0, 0, 0, 0, -4.0, 0),
              mav.global_position_int_encode(1000, 0, 0, 0, -4000, 0, 0, 0, 0),
              mav.distance_sensor_encode(1000, 30, 3000, 1600, 1, 0, 25, 0, signal_quality=100),
              mav.attitude_encode(1000, 0.02, -0.01, 0.5, 0, 0, 0)]
    raw = [bytes(f.pack(mav)) for f in frames]
    directory.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(raw):
        # leading bytes steer the FuzzedDataProvider: chunk length, datagram flag
        (directory / f"seed-{i}").write_bytes(b"\x40\x00" + frame)
    (directory / "seed-all").write_bytes(b"\x7f\x00" + b"".join(raw))


def main() -> None:
    """Run libFuzzer over `one_input` with the command line's options."""
    if len(sys.argv) == 3 and sys.argv[1] == "--write-seeds":
        write_seeds(Path(sys.argv[2]))
        return
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
