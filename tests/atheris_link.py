"""Coverage-guided fuzzing of the wire path with atheris (optional; not a dependency, not in CI).
The one fuzz harness of the MAVLink parser (docs/safety.md, "Bad input on the wire").

Each input is a byte stream cut into chunks (as TCP or a serial line delivers it); it goes
through the real `FrameSplitter` of `protocol/mavlink/link.py`, once plain and once with
signing on. Every decoded message goes to both ends of the wire: the service side (the
runtime's `Inputs.handle`, the message mappings, then one `ControlCore.tick` on the resulting
measurements) and the SITL autopilot's `handle`. Anything that raises is a finding; so is a
non-finite thrust or a command outside the thrusters' range.

    python3 -m pip install atheris
    python3 tests/atheris_link.py --write-seeds corpus/   # valid frames to start from
    python3 tests/atheris_link.py -atheris_runs=2000000 -max_len=600 corpus/

Random bytes almost never carry a valid CRC, so the seeds (whole frames of every message
the service reads, from the autopilot's identity) are what lets the mutations reach the
handlers. Without atheris the module still imports (a plain stand-in for its data provider),
so tests/test_link_fuzz.py runs the seeds through `one_input` and the harness cannot rot.
"""

from __future__ import annotations

import contextlib
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

try:
    import atheris
except ImportError:  # the seed smoke test in the default suite; fuzzing needs atheris
    atheris = None


class _PlainProvider:
    """The few FuzzedDataProvider calls used here (atheris's names), reading bytes in order."""

    def __init__(self, data: bytes) -> None:
        self._data = data

    def remaining_bytes(self) -> int:
        return len(self._data)

    def ConsumeBytes(self, n: int) -> bytes:
        out, self._data = self._data[:n], self._data[n:]
        return out

    def ConsumeIntInRange(self, lo: int, hi: int) -> int:
        b = self.ConsumeBytes(1)
        return lo + (b[0] if b else 0) % (hi - lo + 1)

    def ConsumeBool(self) -> bool:
        return bool(self.ConsumeIntInRange(0, 1))


with atheris.instrument_imports() if atheris else contextlib.nullcontext():
    from config.settings import Settings
    from protocol.mavlink import messages
    from protocol.mavlink.defaults import STANDARD_SURFACE_HPA
    from protocol.mavlink.frames import FrameSplitter, LinkStats, new_mavlink
    from protocol.mavlink.surface import SurfaceCalibration
    from service.core.tick import ControlCore, TickInputs
    from service.runtime.inputs import Inputs
    from sim.autopilot import SitlAutopilot, SitlOptions, _default_world
    from sim.faults import FaultSet

SETTINGS = Settings()
STATE = Path(tempfile.mkdtemp(prefix="atheris_fathom_"))
AUTOPILOT = SitlAutopilot(SETTINGS, _default_world(), FaultSet(),
                          SitlOptions(armed=True, truth_hz=0), say=lambda line: None)


def _decoders() -> list[Any]:
    """A plain decoder and one with a signing key (unsigned heartbeats allowed, as on a link
    to an autopilot that does not sign)."""
    plain, signed = new_mavlink(255, 190), new_mavlink(255, 190)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id == 0
    return [plain, signed]


def _mappings(msg: Any) -> None:
    """Every message mapping of protocol/mavlink/messages.py that takes a received message."""
    messages.depth_from(msg, SETTINGS.mavlink, STANDARD_SURFACE_HPA)
    messages.altitude_from_distance_sensor(msg, 0.1, -0.1)
    messages.attitude_from(msg)
    if msg.get_type() == "HEARTBEAT":
        messages.is_armed(msg)
        messages.is_autopilot_heartbeat(msg, SETTINGS.mavlink)


def one_input(data: bytes) -> None:
    """Feed one fuzz input through splitter → inputs → mappings → one tick, and the SITL."""
    run(data)


def run(data: bytes) -> int:
    """`one_input`, returning how many messages the plain decoder took from the input."""
    fdp = atheris.FuzzedDataProvider(data) if atheris else _PlainProvider(data)
    chunks: list[tuple[bytes, bool]] = []
    while fdp.remaining_bytes():  # each chunk: its length, whether it ends a datagram, bytes
        n, final = fdp.ConsumeIntInRange(1, 128), fdp.ConsumeBool()
        chunks.append((fdp.ConsumeBytes(n), final))
    decoded = 0
    for decoder in _decoders():
        splitter = FrameSplitter(decoder, LinkStats())
        inputs = Inputs(SETTINGS.mavlink, SurfaceCalibration(STATE / "surface.json"),
                        lambda text, severity: None, lambda: None)
        core = ControlCore(SETTINGS)
        now = 0.0
        for chunk, final in [*chunks, (b"", True)]:
            for msg in splitter.feed(chunk, final=final):
                decoded += decoder is not None and not decoder.signing.secret_key
                now += 0.01
                inputs.handle(msg, now)
                _mappings(msg)
                AUTOPILOT.handle(msg)
        out = core.tick(TickInputs(now + 0.1, inputs.buffer.take(), inputs.autopilot()))
        cmd = out.command
        curve = SETTINGS.vehicle.thrusters
        if not (math.isfinite(cmd.thrust_n) and curve.t_min <= cmd.thrust_n <= curve.t_max
                and curve.u_min <= cmd.rpm_pct <= curve.u_max):
            raise AssertionError(f"unsafe command {cmd}")
    AUTOPILOT.advance(0.01)
    AUTOPILOT.outgoing()
    return decoded


def seeds() -> dict[str, bytes]:
    """A seed corpus: streams of valid frames the service reads, some back to back."""
    mav = new_mavlink(1, 1)
    frames = [mav.heartbeat_encode(12, 3, 209, 19, 4),
              mav.scaled_pressure2_encode(1000, 1053.4, 0.0, 1500),
              mav.vfr_hud_encode(0, 0, 0, 0, -4.0, 0),
              mav.global_position_int_encode(1000, 0, 0, 0, -4000, 0, 0, 0, 0),
              mav.distance_sensor_encode(1000, 30, 3000, 1600, 1, 0, 25, 0, signal_quality=100),
              mav.attitude_encode(1000, 0.02, -0.01, 0.5, 0, 0, 0)]
    raw = [bytes(f.pack(mav)) for f in frames]
    # leading bytes steer the data provider: chunk length, datagram flag
    out = {f"seed-{i}": b"\x40\x00" + frame for i, frame in enumerate(raw)}
    out["seed-all"] = b"\x7f\x00" + b"".join(raw)
    return out


def write_seeds(directory: Path) -> None:
    """Write the seed corpus into `directory`."""
    directory.mkdir(parents=True, exist_ok=True)
    for name, data in seeds().items():
        (directory / name).write_bytes(data)


def main() -> None:
    """Run libFuzzer over `one_input` with the command line's options."""
    if len(sys.argv) == 3 and sys.argv[1] == "--write-seeds":
        write_seeds(Path(sys.argv[2]))
        return
    if atheris is None:
        raise SystemExit("atheris is not installed: python3 -m pip install atheris")
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
