"""MAVLink FTP to component 191 is answered at once with the spec's NAK (issue #15): a ground
station's FTP attempt (MAVProxy's `param fetch` tries `@PARAM/param.pck` first) fails fast
and falls back to the parameter protocol instead of waiting out its retries."""

from __future__ import annotations

import struct
from pathlib import Path

from gcs_fakes import FakeControl, Wire

from config.load import load, with_overrides
from protocol.mavlink.dialect import (
    MAV_FTP_ERR_FILENOTFOUND,
    MAV_FTP_ERR_INVALIDSESSION,
    MAV_FTP_ERR_UNKNOWNCOMMAND,
    MAV_FTP_OPCODE_ACK,
    MAV_FTP_OPCODE_BURSTREADFILE,
    MAV_FTP_OPCODE_LISTDIRECTORY,
    MAV_FTP_OPCODE_NAK,
    MAV_FTP_OPCODE_OPENFILERO,
    MAV_FTP_OPCODE_RESETSESSION,
)
from protocol.mavlink.ftp import FtpRefusal
from protocol.mavlink.gcs_services import GcsServices
from service.core.profile import ProfileRunner


def request(wire: Wire, seq: int, opcode: int, path: bytes = b"", session: int = 0,
            target: tuple[int, int] = (1, 191)) -> object:
    """One FTP request as MAVProxy builds it (header, then the path as data)."""
    head = struct.pack("<HBBBBBBI", seq, session, opcode, len(path), 0, 0, 0, 0)
    payload = list((head + path).ljust(251, b"\0"))
    return wire.to_vehicle(wire.gcs.file_transfer_protocol_encode(0, *target, payload))


def header(msg: object) -> tuple[int, ...]:
    """(seq, session, opcode, size, req_opcode, burst_complete, offset, data[0])."""
    raw = bytes(msg.payload)  # type: ignore[attr-defined]
    return (*struct.unpack_from("<HBBBBBxI", raw), raw[12])


def test_a_file_open_gets_a_file_not_found_nak_addressed_back_with_the_next_seq() -> None:
    wire = Wire()
    ftp = FtpRefusal(wire.vehicle, wire.send)
    assert ftp.handle(request(wire, 41, MAV_FTP_OPCODE_OPENFILERO, b"@PARAM/param.pck"))
    [reply] = wire.of_type("FILE_TRANSFER_PROTOCOL")
    assert (reply.target_system, reply.target_component) == (255, 190)
    assert reply.get_srcComponent() == 191
    assert header(reply) == (42, 0, MAV_FTP_OPCODE_NAK, 1, MAV_FTP_OPCODE_OPENFILERO, 0, 0,
                             MAV_FTP_ERR_FILENOTFOUND)
    assert ftp.answered == 1


def test_each_opcode_gets_the_error_a_server_without_files_gives() -> None:
    wire = Wire()
    ftp = FtpRefusal(wire.vehicle, wire.send)
    cases = [(MAV_FTP_OPCODE_LISTDIRECTORY, MAV_FTP_OPCODE_NAK, MAV_FTP_ERR_FILENOTFOUND),
             (MAV_FTP_OPCODE_BURSTREADFILE, MAV_FTP_OPCODE_NAK, MAV_FTP_ERR_INVALIDSESSION),
             (99, MAV_FTP_OPCODE_NAK, MAV_FTP_ERR_UNKNOWNCOMMAND),
             (MAV_FTP_OPCODE_RESETSESSION, MAV_FTP_OPCODE_ACK, 0)]
    for seq, (opcode, answer, error) in enumerate(cases):
        assert ftp.handle(request(wire, 0xFFFF if seq == 0 else seq, opcode, session=3))
        got = header(wire.of_type("FILE_TRANSFER_PROTOCOL")[-1])
        assert (got[1], got[2], got[4], got[7]) == (3, answer, opcode, error), opcode
    assert header(wire.of_type("FILE_TRANSFER_PROTOCOL")[0])[0] == 0  # seq wraps


def test_a_retried_request_gets_the_same_answer_and_others_targets_are_left_alone() -> None:
    wire = Wire()
    ftp = FtpRefusal(wire.vehicle, wire.send)
    for _ in range(2):
        ftp.handle(request(wire, 7, MAV_FTP_OPCODE_OPENFILERO, b"x"))
    first, again = wire.of_type("FILE_TRANSFER_PROTOCOL")
    assert bytes(first.payload) == bytes(again.payload)
    # the autopilot's FTP (component 1) and a broadcast are not ours to refuse
    assert not ftp.handle(request(wire, 8, MAV_FTP_OPCODE_OPENFILERO, target=(1, 1)))
    assert not ftp.handle(request(wire, 9, MAV_FTP_OPCODE_OPENFILERO, target=(1, 0)))
    assert not ftp.handle(request(wire, 9, MAV_FTP_OPCODE_OPENFILERO, target=(2, 191)))
    assert len(wire.of_type("FILE_TRANSFER_PROTOCOL")) == 2 and ftp.answered == 2


def test_the_ground_station_services_answer_ftp_and_count_it(tmp_path: Path) -> None:
    control = FakeControl(current=with_overrides(load(), {"service.state_dir": str(tmp_path)}))
    wire = Wire()
    svc = GcsServices(wire.vehicle, wire.send, control, ProfileRunner())
    assert svc.handle(request(wire, 1, MAV_FTP_OPCODE_OPENFILERO, b"@PARAM/param.pck"), 0.0)
    assert len(wire.of_type("FILE_TRANSFER_PROTOCOL")) == 1
    assert svc.counters()["ftp_refused"] == 1
    assert control.texts == []  # a convention, not an event: nothing said to the operator
