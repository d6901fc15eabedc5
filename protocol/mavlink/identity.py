"""What Fathom says of itself on the wire: its HEARTBEAT and its STATUSTEXTs (INTERFACES §2).

Fathom is an onboard controller (component 191) with no autopilot of its own: its HEARTBEAT
carries the Fathom mode in `custom_mode` and its health in `system_status` (STANDBY idle,
ACTIVE engaged, CRITICAL on a fault or latch). An operator text is one STATUSTEXT of up to
`STATUSTEXT_LEN` bytes, or MAVLink 2 chunks sharing an id when longer; `fit` is the one place
a text is cut to a single STATUSTEXT. Pure encoders: the caller's link sends the messages.
"""

from __future__ import annotations

from typing import Any, Protocol

from protocol.mavlink.dialect import (
    MAV_AUTOPILOT_INVALID,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    MAV_TYPE_ONBOARD_CONTROLLER,
)

STATUSTEXT_LEN = 50  # bytes of one STATUSTEXT.text
TEXT_ID_MAX = 65535  # STATUSTEXT.id is a uint16; 0 means "not chunked"


class Sender(Protocol):
    """What sending a text needs of a link (`protocol.mavlink.link.Link`)."""

    @property
    def mav(self) -> Any:
        """The link's pymavlink encoder."""

    def send(self, msg: Any) -> None:
        """Send one message."""


def system_status(engaged: bool, critical: bool) -> int:
    """HEARTBEAT.system_status: CRITICAL on a fault or latch, ACTIVE engaged, else STANDBY."""
    if critical:
        return MAV_STATE_CRITICAL
    return MAV_STATE_ACTIVE if engaged else MAV_STATE_STANDBY


def heartbeat(mav: Any, mode: int, engaged: bool, critical: bool) -> Any:
    """Fathom's HEARTBEAT: an onboard controller, no autopilot, the Fathom mode (`Mode`) in
    custom_mode, the health in system_status (`system_status`)."""
    return mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID,
                                MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode),
                                system_status(engaged, critical))


def fit(text: str) -> str:
    """`text` cut to what one STATUSTEXT shows (the first `STATUSTEXT_LEN` characters), for
    the short notices that must not be chunked (refusals, acknowledgements)."""
    return text[:STATUSTEXT_LEN]


def text_id(now_s: float) -> int:
    """A STATUSTEXT chunk id (1..65535) from a monotonic time: ids of texts sent a
    millisecond or more apart differ, so a ground station never splices two texts."""
    return int(now_s * 1000) % TEXT_ID_MAX + 1


def statustext_frames(mav: Any, text: str, severity: int, text_id: int) -> list[Any]:
    """STATUSTEXT messages for `text`: one when it fits, else MAVLink 2 chunks of 50 bytes
    sharing `text_id` (1..65535), the last one shorter (an empty one when the text divides)."""
    raw = text.encode("utf-8", "replace")
    if len(raw) <= STATUSTEXT_LEN:
        return [mav.statustext_encode(severity, raw, 0, 0)]
    chunks = [raw[i:i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    return [mav.statustext_encode(severity, c, text_id, seq) for seq, c in enumerate(chunks)]


def send_statustext(link: Sender, text: str, severity: int, now_s: float) -> None:
    """`text` as STATUSTEXT on `link`, chunked when longer than one message."""
    for frame in statustext_frames(link.mav, text, severity, text_id(now_s)):
        link.send(frame)
