"""Signing on the ground-station link: key files, drops counted by kind, replay window."""

from __future__ import annotations

from pathlib import Path

import pytest

from config.schema import ConfigError
from protocol.mavlink.dialect import mavlink2 as mavlink
from protocol.mavlink.signing import SigningGuard, enable_signing, load_key

KEY = bytes(range(32))


def _sender(key: bytes | None, ts: int | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        enable_signing(mav, key, timestamp=ts)
    return mav


def _receiver() -> tuple[mavlink.MAVLink, SigningGuard]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    guard = SigningGuard(KEY)
    guard.attach(mav)
    return mav, guard


def _frame(sender: mavlink.MAVLink) -> bytearray:
    return bytearray(sender.command_long_encode(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                     .pack(sender))


def _accepted(receiver: mavlink.MAVLink, frame: bytearray) -> bool:
    try:
        receiver.decode(bytearray(frame))
    except mavlink.MAVError:
        return False
    return True


def test_key_file_holds_hex_or_raw_bytes_and_bad_files_are_config_errors(tmp_path: Path) -> None:
    hexfile, rawfile = tmp_path / "k.hex", tmp_path / "k.bin"
    hexfile.write_text(KEY.hex() + "\n")
    rawfile.write_bytes(KEY)
    assert load_key(hexfile) == KEY and load_key(rawfile) == KEY
    (tmp_path / "short").write_text("abcd")
    with pytest.raises(ConfigError, match="64 hex digits or 32 raw bytes"):
        load_key(tmp_path / "short")
    with pytest.raises(ConfigError, match="signing_key_file"):
        load_key(tmp_path / "missing")


def test_signed_messages_pass_and_outgoing_ones_are_signed() -> None:
    receiver, guard = _receiver()
    msg = receiver.decode(_frame(_sender(KEY)))
    assert msg.command == 400
    out = bytearray(receiver.heartbeat_encode(18, 8, 0, 0, 3).pack(receiver))
    assert out[2] & mavlink.MAVLINK_IFLAG_SIGNED
    assert guard.dropped == 0


def test_unsigned_badly_signed_and_replayed_messages_are_dropped_and_counted_apart() -> None:
    receiver, guard = _receiver()
    assert not _accepted(receiver, _frame(_sender(None)))
    assert not _accepted(receiver, _frame(_sender(bytes(32))))
    good = _frame(_sender(KEY))
    assert _accepted(receiver, good)
    assert not _accepted(receiver, good)  # the same frame again: a replay
    assert guard.counters() == {"unsigned": 1, "bad_signature": 1, "replayed": 1,
                                "dropped": 3, "autopilot_refused": 0}


def test_radio_status_may_come_unsigned() -> None:
    receiver, guard = _receiver()
    sender = _sender(None)
    frame = bytearray(sender.radio_status_encode(200, 190, 50, 40, 30, 0, 0).pack(sender))
    assert _accepted(receiver, frame) and guard.dropped == 0


def test_a_forged_far_future_timestamp_does_not_lock_out_the_real_ground_station() -> None:
    receiver, guard = _receiver()
    honest = _sender(KEY)
    assert _accepted(receiver, _frame(honest))
    forger = _sender(bytes(32), ts=honest.signing.timestamp + 10**12)
    assert not _accepted(receiver, _frame(forger))
    assert _accepted(receiver, _frame(honest))
    assert guard.counters()["bad_signature"] == 1 and guard.replayed == 0


def test_the_guard_works_with_the_link_callback_form() -> None:
    guard = SigningGuard(KEY)
    assert guard.allow_unsigned(76) is False and guard.unsigned == 1
    assert guard.allow_unsigned(109) is True


def test_verify_checks_one_frame_for_the_autopilot_link() -> None:
    guard = SigningGuard(KEY)
    good = bytes(_frame(_sender(KEY)))
    assert guard.verify(good, 255, 190) is None
    assert guard.verify(good, 255, 190) == "replayed"
    assert guard.verify(bytes(_frame(_sender(None))), 255, 190) == "unsigned"
    forger = _sender(bytes(32), ts=10**14)
    assert guard.verify(bytes(_frame(forger)), 255, 190) == "bad_signature"
    assert guard.verify(bytes(_frame(_sender(KEY))), 255, 190) is None  # window not moved
    assert guard.verify(good[:20], 255, 190) == "unsigned"  # not a whole frame
    assert guard.dropped == 0  # verify only judges; refuse counts
    guard.refuse("unsigned")
    guard.refuse("replayed")
    assert guard.counters() == {"unsigned": 1, "bad_signature": 0, "replayed": 1,
                                "dropped": 2, "autopilot_refused": 2}


def test_a_frame_heard_on_the_ground_station_link_cannot_be_replayed_on_the_other() -> None:
    receiver, guard = _receiver()
    frame = _frame(_sender(KEY))
    assert _accepted(receiver, frame)
    assert guard.verify(bytes(frame), 255, 190) == "replayed"


def test_refusals_are_told_at_once_then_at_most_once_a_minute() -> None:
    guard = SigningGuard(KEY)
    assert guard.report(0.0) is None
    guard.refuse("unsigned")
    assert guard.report(1.0) == "signing: refused 1 frame(s), 1 via autopilot"
    guard.refuse("unsigned")
    guard.allow_unsigned(76)  # one dropped on the ground-station link
    assert guard.report(30.0) is None
    text = guard.report(61.0)
    assert text == "signing: refused 2 frame(s), 1 via autopilot" and len(text) <= 50
    assert guard.report(200.0) is None  # nothing new


def test_replies_on_the_autopilot_link_are_signed_and_the_link_stays_unsigned() -> None:
    class Wire:
        def __init__(self) -> None:
            self.mav = mavlink.MAVLink(self, srcSystem=1, srcComponent=191)
            self.frames: list[bytes] = []

        def write(self, buf: bytes) -> None:
            self.frames.append(bytes(buf))

        def send(self, msg: object) -> None:
            self.mav.send(msg)

    wire, guard = Wire(), SigningGuard(KEY)
    guard.send_signed(wire, wire.mav.command_ack_encode(186, 0, 0, 0, 255, 190))
    wire.send(wire.mav.heartbeat_encode(18, 8, 0, 0, 3))
    signed, plain = wire.frames
    assert signed[2] & mavlink.MAVLINK_IFLAG_SIGNED and signed[-13] == 1  # link id 1
    assert guard.mac_ok(bytearray(signed))
    assert not plain[2] & mavlink.MAVLINK_IFLAG_SIGNED
