"""What counts as "ground station heard" (issue #12, item 3), in-process over real frames.

Only a HEARTBEAT of type GCS — from `[mavlink].gcs_system_id` when set, validly signed when
signing is on — keeps the ground station alive, on either link; a radio's RADIO_STATUS,
another vehicle's heartbeat or any other message from another system does not.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from test_runtime import FakeLink

from config.load import load, with_overrides
from config.types import Reason
from protocol.mavlink.dialect import mavlink2 as mavlink
from protocol.mavlink.frames import new_mavlink
from protocol.mavlink.signing import enable_signing
from service.runtime.app import Runtime

KEY = bytes(range(7, 39))


def _runtime(tmp: Path, **sets: object) -> Runtime:
    settings = with_overrides(load(), {"service.state_dir": str(tmp), "telemetry.enabled":
                                       False, "recorder.enabled": False,
                                       "safety.gcs_timeout_s": 3.0, **sets})
    rt = Runtime(settings)
    rt.now = lambda: 100.0  # type: ignore[method-assign]
    rt.autopilot, rt.gcs = FakeLink(), FakeLink()  # type: ignore[assignment]
    return rt


def _wire(msg: Any, sender: Any, receiver: Any | None = None) -> Any:
    """Pack with `sender`, decode with `receiver` (a plain decoder by default)."""
    buf = bytearray(msg.pack(sender))
    return (receiver or new_mavlink(1, 191)).decode(buf)


def _sender(system: int, component: int, key: bytes | None = None) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        enable_signing(mav, key)
    return mav


GCS, RADIO, OTHER = _sender(255, 190), _sender(51, 68), _sender(2, 1)


def _others(mav_gcs: Any = GCS) -> list[Any]:
    """What else talks on a ground-station link."""
    return [RADIO.radio_status_encode(200, 190, 50, 40, 30, 0, 0),
            OTHER.heartbeat_encode(12, 3, 81, 19, 4),  # another vehicle
            mav_gcs.param_request_list_encode(1, 191)]


@pytest.mark.parametrize("link", ["gcs", "autopilot"])
def test_only_a_gcs_heartbeat_counts_as_heard(tmp_path: Path, link: str) -> None:
    """On the ground-station link, and by the same rule from a ground station behind the
    autopilot's router."""
    rt = _runtime(tmp_path)
    feed = rt.dispatch.on_gcs if link == "gcs" else rt.dispatch.on_autopilot
    for msg, sender in zip(_others(), (RADIO, OTHER, GCS), strict=True):
        feed(_wire(msg, sender))
    assert rt.dispatch.gcs_last_heard is None
    feed(_wire(GCS.heartbeat_encode(6, 8, 0, 0, 4), GCS))
    assert rt.dispatch.gcs_last_heard == 100.0
    assert rt.dispatch.gcs_fault(103.5) == int(Reason.GCS_LOST)


def test_a_configured_gcs_system_id_must_match(tmp_path: Path) -> None:
    rt = _runtime(tmp_path, **{"mavlink.gcs_system_id": 250})
    rt.dispatch.on_gcs(_wire(GCS.heartbeat_encode(6, 8, 0, 0, 4), GCS))  # a GCS, but system 255
    assert rt.dispatch.gcs_last_heard is None
    ours = _sender(250, 190)
    rt.dispatch.on_gcs(_wire(ours.heartbeat_encode(6, 8, 0, 0, 4), ours))
    assert rt.dispatch.gcs_last_heard == 100.0


def test_with_signing_only_a_validly_signed_gcs_heartbeat_counts(tmp_path: Path) -> None:
    key = tmp_path / "k"
    key.write_text(KEY.hex())
    key.chmod(0o600)
    rt = _runtime(tmp_path, **{"mavlink.signing_key_file": str(key)})
    decoder = new_mavlink(1, 191)
    rt.guard.attach(decoder)  # what the GCS link's decoder does
    signed_gcs = _sender(255, 190, KEY)
    # RADIO_STATUS passes the decoder unsigned; a fleet mate's heartbeat is signed
    rt.dispatch.on_gcs(_wire(RADIO.radio_status_encode(200, 190, 50, 40, 30, 0, 0), RADIO, decoder))
    fleet = _sender(2, 1, KEY)
    rt.dispatch.on_gcs(_wire(fleet.heartbeat_encode(12, 3, 81, 19, 4), fleet, decoder))
    # behind the autopilot, nothing is checked by a decoder: an unsigned GCS heartbeat
    rt.dispatch.on_autopilot(_wire(GCS.heartbeat_encode(6, 8, 0, 0, 4), GCS))
    assert rt.dispatch.gcs_last_heard is None
    hb = signed_gcs.heartbeat_encode(6, 8, 0, 0, 4)
    rt.dispatch.on_autopilot(_wire(hb, signed_gcs))
    assert rt.dispatch.gcs_last_heard == 100.0
    rt.dispatch.gcs_last_heard = None
    rt.dispatch.on_gcs(_wire(signed_gcs.heartbeat_encode(6, 8, 0, 0, 4), signed_gcs, decoder))
    assert rt.dispatch.gcs_last_heard == 100.0
