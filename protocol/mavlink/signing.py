"""MAVLink 2 signing: the key, the policy on both links, the counters.

The key lives in its own file (`[mavlink].signing_key_file`: 64 hex digits or 32 raw
bytes), never in the config. With a key, on the ground-station link incoming unsigned,
badly signed and replayed (old timestamp) messages are dropped and counted apart; outgoing
messages are signed. `SigningGuard.attach(mav)` works on any pymavlink `MAVLink` object.
The autopilot link cannot be signed (the autopilot's own sensor stream is unsigned), so
there `verify` checks one frame: commands to 191 arriving through the autopilot's router
are served only when signed with our key and newer than their stream's last timestamp
(the replay table is the ground-station link's: a frame heard on one link cannot be
replayed on the other); replies to them go out signed (`send_signed`).
"""

from __future__ import annotations

import hashlib
import os
import stat
import time
from pathlib import Path
from typing import Any

from config.schema import ConfigError

KEY_LEN = 32
SIGNING_EPOCH = 1420070400  # signing timestamps count 10 µs since 2015-01-01 UTC
RADIO_STATUS = 109  # radios insert it unsigned; the MAVLink spec lets it through
NEW_STREAM_SLACK = 6_000_000  # a new stream may start 60 s behind our clock (pymavlink's)
AUTOPILOT_LINK_ID = 1  # signing link id of our signed replies on the autopilot link
REPORT_PERIOD_S = 60.0  # refused frames are told at most once per this period
SIGNATURE_LEN = 13  # link id, 48-bit timestamp, 48-bit MAC
MARKER_V2, HEADER_V2, IFLAG_SIGNED = 0xFD, 10, 0x01


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte key from a file holding 64 hex digits or the 32 raw bytes."""
    p = Path(path).expanduser()
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"mavlink.signing_key_file: {p}: {exc.strerror}") from None
    text = raw.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == KEY_LEN:
        return raw
    raise ConfigError(f"mavlink.signing_key_file: {p}: expected 64 hex digits or 32 raw "
                      f"bytes, got {len(raw)} bytes")


def key_file_is_private(path: str | os.PathLike[str]) -> bool:
    """False when group or others may read the key file (worth a warning)."""
    mode = Path(path).expanduser().stat().st_mode
    return not mode & (stat.S_IRWXG | stat.S_IRWXO)


def enable_signing(mav: Any, key: bytes, allow_unsigned: Any = None, link_id: int = 0,
                   timestamp: int | None = None) -> None:
    """Sign outgoing frames of a pymavlink `MAVLink` object and check incoming ones (what
    mavutil's `setup_signing` does, for a bare encoder/decoder)."""
    signing = mav.signing
    signing.secret_key = bytes(key)
    signing.sign_outgoing = True
    signing.link_id = link_id
    signing.allow_unsigned_callback = allow_unsigned
    signing.timestamp = timestamp if timestamp is not None else \
        int((time.time() - SIGNING_EPOCH) * 100_000)


class SigningGuard:
    """Signing policy and counters for one link: drop everything not signed with our key."""

    def __init__(self, key: bytes, link_id: int = 0) -> None:
        if len(key) != KEY_LEN:
            raise ValueError("signing key must be 32 bytes")
        self.key, self.link_id = key, link_id
        self.unsigned = 0  # dropped: no signature
        self.bad_signature = 0  # dropped: signed with another key (or corrupted)
        self.replayed = 0  # dropped: right key, timestamp not newer than the stream's last
        self.autopilot_refused = 0  # of those, commands to us through the autopilot link
        self._verdict_pending = False
        self._state: Any = _Streams()  # replay table and clock; the GCS link's once attached
        self._told_at: float | None = None
        self._told = (0, 0)  # (dropped, autopilot_refused) when last told

    @property
    def dropped(self) -> int:
        """Every message dropped for its signature."""
        return self.unsigned + self.bad_signature + self.replayed

    def counters(self) -> dict[str, int]:
        """The counters for status and telemetry."""
        return {"unsigned": self.unsigned, "bad_signature": self.bad_signature,
                "replayed": self.replayed, "dropped": self.dropped,
                "autopilot_refused": self.autopilot_refused}

    def allow_unsigned(self, *args: Any) -> bool:
        """The unsigned/bad-signature callback (pymavlink passes (mav, msg_id), the link
        passes (msg_id)): count and drop, except RADIO_STATUS that radios inject."""
        msg_id = args[-1]
        if self._verdict_pending:  # a signed packet check_signature already classified
            self._verdict_pending = False
            return False
        if msg_id == RADIO_STATUS:
            return True
        self.unsigned += 1
        return False

    def attach(self, mav: Any) -> None:
        """Turn signing on in a pymavlink MAVLink object (the one that decodes) and wrap its
        signature check to classify rejections and keep forged frames from moving the
        replay window."""
        if mav.signing.secret_key != self.key:
            enable_signing(mav, self.key, self.allow_unsigned, self.link_id)
        elif mav.signing.allow_unsigned_callback is None:
            mav.signing.allow_unsigned_callback = self.allow_unsigned
        self._state = mav.signing  # one replay table for both links
        if getattr(mav, "_fathom_guard", None) is self:
            return
        original = mav.check_signature

        def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
            """pymavlink's check, then tell a replay (valid MAC, old time) from a bad MAC.

            pymavlink stores a stream's timestamp before it checks the MAC, so one forged
            frame with a far-future timestamp would make every genuine frame look replayed;
            the previous timestamp is put back when the MAC is wrong."""
            stream = (msgbuf[-13], src_system, src_component)
            stamps = mav.signing.stream_timestamps
            before = stamps.get(stream)
            ok = bool(original(msgbuf, src_system, src_component))
            if not ok:
                if self.mac_ok(msgbuf):
                    self.replayed += 1
                else:
                    self.bad_signature += 1
                    if before is None:
                        stamps.pop(stream, None)
                    else:
                        stamps[stream] = before
                self._verdict_pending = True
            return ok

        mav.check_signature = check_signature
        mav._fathom_guard = self

    def attach_link(self, link: Any) -> None:
        """Attach to a `protocol.mavlink.link.Link`: its decoder shares the signing state."""
        self.attach(getattr(link, "_decoder", link.mav))

    def mac_ok(self, msgbuf: bytearray) -> bool:
        """Whether a signed frame's 48-bit MAC is right for our key (whatever its time)."""
        h = hashlib.sha256()
        h.update(self.key)
        h.update(msgbuf[:-6])
        return h.digest()[:6] == bytes(msgbuf[-6:])

    def verify(self, msgbuf: bytes | bytearray, src_system: int, src_component: int) -> \
            str | None:
        """None when a whole frame is signed with our key and newer than its stream's last
        timestamp (which it then becomes); else why not: "unsigned", "bad_signature" or
        "replayed". The MAC is checked first, so a forged frame never moves the window."""
        if len(msgbuf) < HEADER_V2 + 2 + SIGNATURE_LEN or msgbuf[0] != MARKER_V2 or \
                not msgbuf[2] & IFLAG_SIGNED or \
                len(msgbuf) != HEADER_V2 + msgbuf[1] + 2 + SIGNATURE_LEN:
            return "unsigned"
        if not self.mac_ok(bytearray(msgbuf)):
            return "bad_signature"
        stamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (msgbuf[-13], src_system, src_component)
        stamps, state = self._state.stream_timestamps, self._state
        last = stamps.get(stream)
        if (last is not None and stamp <= last) or \
                (last is None and stamp + NEW_STREAM_SLACK < state.timestamp):
            return "replayed"
        stamps[stream] = stamp
        state.timestamp = max(state.timestamp, stamp)
        return None

    def refuse(self, why: str) -> None:
        """Count a command to us refused on the autopilot link (`why` from `verify`)."""
        if why == "bad_signature":
            self.bad_signature += 1
        elif why == "replayed":
            self.replayed += 1
        else:
            self.unsigned += 1
        self.autopilot_refused += 1

    def send_signed(self, link: Any, msg: Any) -> None:
        """Send `msg` on a link that does not sign (the autopilot's), signed with our key
        under `AUTOPILOT_LINK_ID`, its timestamps from the same clock as the GCS link's."""
        mav = link.mav
        saved = mav.signing
        signer = type(saved)()
        signer.secret_key, signer.sign_outgoing = self.key, True
        signer.link_id, signer.timestamp = AUTOPILOT_LINK_ID, self._state.timestamp
        mav.signing = signer
        try:
            link.send(msg)
        finally:
            mav.signing = saved
            self._state.timestamp = max(self._state.timestamp, signer.timestamp)

    def report(self, now: float) -> str | None:
        """The operator's notice of frames refused since the last one: the first at once,
        then at most one per `REPORT_PERIOD_S`; None when nothing is due."""
        told_dropped, told_ap = self._told
        if self.dropped == told_dropped or (
                self._told_at is not None and now - self._told_at < REPORT_PERIOD_S):
            return None
        new, ap = self.dropped - told_dropped, self.autopilot_refused - told_ap
        self._told_at, self._told = now, (self.dropped, self.autopilot_refused)
        return f"signing: refused {new} frame(s), {ap} via autopilot"


class _Streams:
    """A replay table and clock of our own, until the guard is attached to a link."""

    def __init__(self) -> None:
        self.stream_timestamps: dict[tuple[int, int, int], int] = {}
        self.timestamp = int((time.time() - SIGNING_EPOCH) * 100_000)
