"""MAVLink FTP refused promptly: component 191 offers no files, and says so at once.

Ground stations try FTP on every component they talk to (MAVProxy's `param fetch` asks for
`@PARAM/param.pck` first and falls back to the parameter protocol only when FTP fails); a
component that stays silent costs them their retries (~8 s a fetch). So every
FILE_TRANSFER_PROTOCOL request addressed to our component gets the reply the MAVLink FTP
spec gives a server that has nothing (mavlink.io/en/services/ftp.html): a NAK (opcode 129)
with `seq_number` + 1, the request's session and opcode in `req_opcode`, size 1 and the
error code in `data[0]` — FileNotFound for a path, InvalidSession for a session
operation, FileProtected for a create, UnknownCommand for anything else. ResetSessions is
ACKed (there is nothing to reset). The reply is a pure function of the request, so a
retried request gets the same answer, as the spec asks.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable
from typing import Any

from protocol.mavlink.dialect import (
    MAV_FTP_ERR_FILENOTFOUND,
    MAV_FTP_ERR_FILEPROTECTED,
    MAV_FTP_ERR_INVALIDSESSION,
    MAV_FTP_ERR_UNKNOWNCOMMAND,
    MAV_FTP_OPCODE_ACK,
    MAV_FTP_OPCODE_BURSTREADFILE,
    MAV_FTP_OPCODE_CALCFILECRC,
    MAV_FTP_OPCODE_CREATEDIRECTORY,
    MAV_FTP_OPCODE_CREATEFILE,
    MAV_FTP_OPCODE_LISTDIRECTORY,
    MAV_FTP_OPCODE_NAK,
    MAV_FTP_OPCODE_OPENFILERO,
    MAV_FTP_OPCODE_OPENFILEWO,
    MAV_FTP_OPCODE_READFILE,
    MAV_FTP_OPCODE_REMOVEDIRECTORY,
    MAV_FTP_OPCODE_REMOVEFILE,
    MAV_FTP_OPCODE_RENAME,
    MAV_FTP_OPCODE_RESETSESSION,
    MAV_FTP_OPCODE_TERMINATESESSION,
    MAV_FTP_OPCODE_TRUNCATEFILE,
    MAV_FTP_OPCODE_WRITEFILE,
)

log = logging.getLogger("fathom.ftp")

HEADER = struct.Struct("<HBBBBBxI")  # seq_number, session, opcode, size, req_opcode,
# burst_complete, padding, offset: the 12-byte header of every FTP payload
PAYLOAD_LEN = 251

ERRORS: dict[int, int] = {
    **dict.fromkeys((MAV_FTP_OPCODE_OPENFILERO, MAV_FTP_OPCODE_OPENFILEWO,
                     MAV_FTP_OPCODE_LISTDIRECTORY, MAV_FTP_OPCODE_CALCFILECRC,
                     MAV_FTP_OPCODE_REMOVEFILE, MAV_FTP_OPCODE_REMOVEDIRECTORY,
                     MAV_FTP_OPCODE_RENAME, MAV_FTP_OPCODE_TRUNCATEFILE),
                    MAV_FTP_ERR_FILENOTFOUND),
    **dict.fromkeys((MAV_FTP_OPCODE_READFILE, MAV_FTP_OPCODE_BURSTREADFILE,
                     MAV_FTP_OPCODE_WRITEFILE, MAV_FTP_OPCODE_TERMINATESESSION),
                    MAV_FTP_ERR_INVALIDSESSION),
    **dict.fromkeys((MAV_FTP_OPCODE_CREATEFILE, MAV_FTP_OPCODE_CREATEDIRECTORY),
                    MAV_FTP_ERR_FILEPROTECTED),
}


def reply_payload(request: bytes) -> bytes:
    """The 251-byte reply payload to one FTP request payload (NAK, or ACK for a reset)."""
    seq, session, opcode, _, _, _, _ = HEADER.unpack_from(bytes(request).ljust(HEADER.size,
                                                                              b"\0"))
    if opcode == MAV_FTP_OPCODE_RESETSESSION:
        head = HEADER.pack((seq + 1) & 0xFFFF, session, MAV_FTP_OPCODE_ACK, 0, opcode, 0, 0)
        return head.ljust(PAYLOAD_LEN, b"\0")
    error = ERRORS.get(opcode, MAV_FTP_ERR_UNKNOWNCOMMAND)
    head = HEADER.pack((seq + 1) & 0xFFFF, session, MAV_FTP_OPCODE_NAK, 1, opcode, 0, 0)
    return (head + bytes((error,))).ljust(PAYLOAD_LEN, b"\0")


class FtpRefusal:
    """Answers FILE_TRANSFER_PROTOCOL to (system_id, component_id) at once; counts them."""

    def __init__(self, mav: Any, send: Callable[[Any], None], system_id: int = 1,
                 component_id: int = 191) -> None:
        self.mav, self.send = mav, send
        self.system_id, self.component_id = system_id, component_id
        self.answered = 0
        self._told: set[tuple[int, int]] = set()

    def handle(self, msg: Any) -> bool:
        """Answer one FTP request for our component; False when it is not one."""
        if msg.get_type() != "FILE_TRANSFER_PROTOCOL" or msg.target_component != \
                self.component_id or msg.target_system not in (0, self.system_id):
            return False
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src not in self._told:  # once per ground station: it is a convention, not a fault
            self._told.add(src)
            log.info("MAVLink FTP from %d/%d: no files here, answered NAK", *src)
        self.answered += 1
        self.send(self.mav.file_transfer_protocol_encode(0, src[0], src[1],
                                                         list(reply_payload(msg.payload))))
        return True
