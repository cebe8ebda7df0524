"""MAVLink FTP, read only, over a few files held in memory: how QGroundControl reads a
component's metadata (the general metadata file a COMPONENT_METADATA points at, and the parameter
metadata it lists). Boundary (pymavlink, no socket); :class:`~rhcflight.autopilot.gcs.GcsHandler`
calls it with each FILE_TRANSFER_PROTOCOL message addressed to the autopilot.

The protocol (https://mavlink.io/en/services/ftp.html): FILE_TRANSFER_PROTOCOL's payload is a
12-byte header (``seq_number`` u16, ``session`` u8, ``opcode`` u8, ``size`` u8, ``req_opcode``
u8, ``burst_complete`` u8, padding u8, ``offset`` u32) and up to 239 bytes of data; each answer is
an ACK (128) or a NAK (129, data[0] the error) with ``seq_number`` the request's + 1 and
``req_opcode`` its opcode. Served: OpenFileRO (4), ReadFile (5), BurstReadFile (15, the whole
file from the offset in one burst), ListDirectory (3, the root: ``F<name>\\t<size>``),
CalcFileCRC32 (14), TerminateSession (1), ResetSessions (2); ListDirectoryWithTime and any other
opcode we do not know are NAKed UnknownCommand (7: MAVProxy then lists without times). Anything that writes is NAKed
FileProtected (9); a name we do not hold FileNotFound (10), so MAVProxy's parameter download by
FTP (``@PARAM/param.pck``) falls back to PARAM_REQUEST_LIST at once instead of timing out.
"""

from __future__ import annotations

import struct
import zlib

__all__ = ["FtpServer", "ACK", "NAK", "DATA_MAX"]

_HEADER = struct.Struct("<HBBBBBBI")
DATA_MAX = 251 - _HEADER.size  # 239
# opcodes
_TERMINATE, _RESET, _LIST, _OPEN_RO, _READ, _CRC32, _BURST = 1, 2, 3, 4, 5, 14, 15
_WRITES = {6, 7, 8, 9, 10, 11, 12, 13}  # create, write, remove, mkdir, rmdir, open WO, truncate, rename
ACK, NAK = 128, 129
# NAK errors
_FAIL, _INVALID_SESSION, _NO_SESSIONS, _EOF, _UNKNOWN, _PROTECTED, _NOT_FOUND = 1, 4, 5, 6, 7, 9, 10
#: Open read sessions at once (QGroundControl uses one, MAVProxy one per transfer).
MAX_SESSIONS = 4
#: A burst sends at most this many packets (the rest on the client's next BurstReadFile).
BURST_PACKETS = 64


class FtpServer:
    """Read-only MAVLink FTP over ``files`` (name -> bytes, all at the root).

    Parameters
    ----------
    mav : pymavlink MAVLink
        The encoder of the link the answers go out on.
    files : dict
        What is served, by name (``general.json``: reached as ``/general.json`` too).
    """

    def __init__(self, mav, files: dict[str, bytes]):
        self.mav, self.files = mav, dict(files)
        self._sessions: dict[int, str] = {}
        self.requests = 0  # FTP requests answered (ACK or NAK)

    def handle(self, m) -> list:
        """The answers to one FILE_TRANSFER_PROTOCOL message (several for a burst)."""
        raw = bytes(m.payload)
        if len(raw) < _HEADER.size:
            return []
        seq, session, op, size, _, _, _, offset = _HEADER.unpack_from(raw)
        data = raw[_HEADER.size:_HEADER.size + min(size, DATA_MAX)]
        self.requests += 1
        reply = _Reply(self, m, seq, session, op)
        if op == _OPEN_RO:
            return self._open(reply, data)
        if op in (_READ, _BURST):
            name = self._sessions.get(session)
            if name is None:
                return [reply.nak(_INVALID_SESSION)]
            body = self.files[name]
            if offset >= len(body):
                return [reply.nak(_EOF)]
            if op == _READ:
                return [reply.ack(body[offset:offset + min(size or DATA_MAX, DATA_MAX)], offset)]
            return self._burst(reply, body, offset)
        if op == _TERMINATE:
            if self._sessions.pop(session, None) is None:
                return [reply.nak(_INVALID_SESSION)]
            return [reply.ack()]
        if op == _RESET:
            self._sessions.clear()
            return [reply.ack()]
        if op == _LIST:
            return [self._list(reply, data, offset)]
        if op == _CRC32:
            name = self._name(data)
            if name is None:
                return [reply.nak(_NOT_FOUND)]
            return [reply.ack(struct.pack("<I", zlib.crc32(self.files[name])))]
        if op in _WRITES:
            return [reply.nak(_PROTECTED)]
        return [reply.nak(_UNKNOWN)]

    def _name(self, data: bytes) -> str | None:
        path = data.split(b"\x00", 1)[0].decode("ascii", "replace").lstrip("/")
        return path if path in self.files else None

    def _open(self, reply, data: bytes) -> list:
        name = self._name(data)
        if name is None:
            return [reply.nak(_NOT_FOUND)]
        if len(self._sessions) >= MAX_SESSIONS:
            return [reply.nak(_NO_SESSIONS)]
        # the request's own session when free (MAVProxy 1.8 picks its sessions), else the first
        # free one (QGroundControl reads it from the ACK)
        session = reply.session if reply.session not in self._sessions else next(
            s for s in range(256) if s not in self._sessions)
        self._sessions[session] = name
        reply.session = session
        return [reply.ack(struct.pack("<I", len(self.files[name])))]

    def _burst(self, reply, body: bytes, offset: int) -> list:
        out = []
        for k in range(BURST_PACKETS):
            chunk = body[offset:offset + DATA_MAX]
            last = offset + len(chunk) >= len(body) or k == BURST_PACKETS - 1
            out.append(reply.ack(chunk, offset, burst_complete=last))
            offset += len(chunk)
            if last:
                break
        return out

    def _list(self, reply, data: bytes, offset: int):
        path = data.split(b"\x00", 1)[0].decode("ascii", "replace").strip("/")
        if path not in ("", "."):
            return reply.nak(_NOT_FOUND)
        entries = [f"F{name}\t{len(body)}".encode() + b"\x00" for name, body in sorted(self.files.items())][offset:]
        if not entries:
            return reply.nak(_EOF)
        out = b""
        for e in entries:  # as many entries as fit
            if len(out) + len(e) > DATA_MAX:
                break
            out += e
        return reply.ack(out, offset)


class _Reply:
    """The answers to one request: its sequence number + 1, its opcode as ``req_opcode``."""

    def __init__(self, server: FtpServer, m, seq: int, session: int, op: int):
        self.server, self.m, self.seq, self.session, self.op = server, m, seq, session, op
        self._k = 0

    def _msg(self, opcode: int, data: bytes, offset: int, burst_complete: bool):
        seq = (self.seq + 1 + self._k) & 0xFFFF
        self._k += 1
        payload = _HEADER.pack(seq, self.session, opcode, len(data), self.op, int(burst_complete), 0, offset) + data
        payload += bytes(251 - len(payload))
        return self.server.mav.file_transfer_protocol_encode(0, self.m.get_srcSystem(), self.m.get_srcComponent(),
                                                            list(payload))

    def ack(self, data: bytes = b"", offset: int = 0, burst_complete: bool = False):
        return self._msg(ACK, data, offset, burst_complete)

    def nak(self, error: int):
        return self._msg(NAK, bytes([error]), 0, False)
