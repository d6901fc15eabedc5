"""Coverage-guided fuzzing of the link parser and the SITL handlers with atheris (optional).

Not collected by pytest and atheris is not a project dependency. Run it in a scratch venv:

    python3 -m venv --system-site-packages /tmp/fz && /tmp/fz/bin/pip install atheris
    /tmp/fz/bin/python tests/fuzz_link_atheris.py -atheris_runs=2000000 -max_len=2048

Each input is cut into chunks (as TCP delivers them) and fed to `FrameSplitter`, once plain
and once with signing on; every decoded message goes to the SITL autopilot's `handle` and to
the message mappings. Any exception is a finding.
"""

from __future__ import annotations

import sys
from pathlib import Path

import atheris

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

with atheris.instrument_imports():
    from config.settings import MavlinkSettings, Settings
    from protocol.mavlink import messages as mm
    from protocol.mavlink.link import FrameSplitter, LinkStats, new_mavlink
    from sim.autopilot import SitlAutopilot, SitlOptions, _default_world
    from sim.faults import FaultSet

SETTINGS = MavlinkSettings()
AUTOPILOT = SitlAutopilot(Settings(), _default_world(), FaultSet(), SitlOptions(armed=True,
                                                                                 truth_hz=0))
PLAIN = new_mavlink()
SIGNED = new_mavlink()
SIGNED.signing.secret_key = bytes(range(32))
SIGNED.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id == 0


def one_input(data: bytes) -> None:
    """Feed one fuzz input through the parser paths and handlers."""
    if not data:
        return
    step = 1 + data[0] % 64
    for decoder in (PLAIN, SIGNED):
        splitter = FrameSplitter(decoder, LinkStats())
        msgs = []
        for i in range(1, len(data), step):
            msgs.extend(splitter.feed(data[i:i + step]))
        msgs.extend(splitter.feed(b"", final=True))
        for m in msgs:
            AUTOPILOT.handle(m)
            mm.depth_from(m, SETTINGS, 1013.25)
            mm.altitude_from_distance_sensor(m, 0.1, -0.1)
            mm.attitude_from(m)
            if m.get_type() == "HEARTBEAT":
                mm.is_armed(m)
                mm.is_autopilot_heartbeat(m, SETTINGS)
    AUTOPILOT.advance(0.01)
    AUTOPILOT.outgoing()


if __name__ == "__main__":
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()
