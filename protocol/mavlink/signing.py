"""MAVLink 2 signing on the ground-station link: the key, the policy, the counters.

The key lives in its own file (`[mavlink].signing_key_file`: 64 hex digits or 32 raw
bytes), never in the config. With a key, incoming unsigned, badly signed and replayed
(old timestamp) messages are dropped and counted apart; outgoing messages are signed.
`SigningGuard.attach(mav)` works on any pymavlink `MAVLink` object (the link's encoder).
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
        self._verdict_pending = False

    @property
    def dropped(self) -> int:
        """Every message dropped for its signature."""
        return self.unsigned + self.bad_signature + self.replayed

    def counters(self) -> dict[str, int]:
        """The counters for status and telemetry."""
        return {"unsigned": self.unsigned, "bad_signature": self.bad_signature,
                "replayed": self.replayed, "dropped": self.dropped}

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
