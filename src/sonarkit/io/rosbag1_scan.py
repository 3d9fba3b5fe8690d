"""The messages of a ROS 1 bag read record by record, without its index: a bag cut short (the
index is written last, when the recording is closed) or the ``.bag.active`` file ``rosbag record``
leaves when it is killed. ``rosbags`` refuses both ("Bag is not indexed"); ``rosbag reindex``
would rebuild the index, and this does what reindexing does, read-only.

The layout is the ROS 1 bag format 2.0 (wiki.ros.org/Bags/Format/2.0): after the line
``#ROSBAG V2.0``, records of ``header_len`` (uint32, little-endian), a header of fields
(``field_len``, ``name=value``), ``data_len`` and the data. The record's ``op`` field says what
it is: 0x03 the bag header, 0x05 a chunk (``compression`` ``none`` / ``bz2`` / ``lz4`` and the
uncompressed ``size``; its data are more records), 0x07 a connection (``conn``, ``topic``; its
data a header block with ``type``, ``md5sum``, ``message_definition``), 0x02 a message
(``conn``, ``time`` as two uint32, seconds and nanoseconds; its data the serialized message),
0x04 and 0x06 the index (skipped).

Every length is checked against what is left of the file (or of the chunk) before anything is
read or allocated; a compressed chunk is undone a megabyte at a time, at most :data:`MAX_CHUNK`
bytes, and one reading decompresses at most :data:`BUDGET_BYTES` plus :data:`BUDGET_RATIO` times
the file's size. Reading stops at the first record that does not fit or whose ``op`` is not one
of the format's, and :attr:`ScannedBag.stopped` says where and why (None when the file ended
cleanly); a whole chunk record whose data do not decompress or hold a record that does not fit
(or is not a message or a connection) loses the rest of that chunk only, and
:attr:`ScannedBag.damaged` lists it. An uncompressed chunk cut short keeps its
whole records; a compressed one cut short keeps what its decompressor gives back (usually nothing:
its stream is one block).
"""

from __future__ import annotations

import bz2
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

__all__ = ["MAGIC", "MAX_CHUNK", "ScannedBag", "ScannedConnection", "sniff_ros1"]

MAGIC = b"#ROSBAG V2.0\n"
#: the most bytes one chunk may decompress to (rosbag's default chunks are 768 KiB)
MAX_CHUNK = 1 << 26
#: a walk decompresses at most this many bytes, plus this many for each byte of the file
BUDGET_BYTES, BUDGET_RATIO = 1 << 26, 100
_PIECE = 1 << 20
_TOP_OPS = frozenset((0x02, 0x03, 0x04, 0x05, 0x06, 0x07))
_U32 = struct.Struct("<I")
_OP_MSG, _OP_HEADER, _OP_CHUNK, _OP_CONN = 0x02, 0x03, 0x05, 0x07


def sniff_ros1(head: bytes) -> bool:
    """Whether ``head`` (a file's first bytes) starts a ROS 1 bag."""
    return head[:len(MAGIC)] == MAGIC


class _Stop(Exception):
    pass


def _fields(buf: bytes, where: str) -> dict:
    """A record header's ``name=value`` fields (values as bytes)."""
    out, i, n = {}, 0, len(buf)
    while i < n:
        if i + 4 > n:
            raise _Stop(f"{where}: a header field cut short")
        k = _U32.unpack_from(buf, i)[0]
        i += 4
        if k > n - i:
            raise _Stop(f"{where}: a header field of {k} bytes in a header of {n}")
        name, eq, value = buf[i:i + k].partition(b"=")
        if not eq:
            raise _Stop(f"{where}: a header field without '='")
        out[name.decode("latin-1")] = value
        i += k
    return out


def _records(buf: bytes, chunk: str) -> Iterator[tuple[dict, bytes, str]]:
    """``(fields, data, where)`` of the records a chunk's data hold. Raises :class:`_Stop` at one
    that does not fit (the end of a chunk cut short)."""
    i, end = 0, len(buf)
    while i < end:
        where = f"byte {i} of the chunk at {chunk}"
        if end - i < 8:
            raise _Stop(f"{where}: {end - i} bytes, too few for a record")
        hl = _U32.unpack_from(buf, i)[0]
        if hl > end - i - 8:
            raise _Stop(f"{where}: a record header of {hl} bytes with {end - i - 8} left")
        fields = _fields(buf[i + 4:i + 4 + hl], where)
        j = i + 4 + hl
        dl = _U32.unpack_from(buf, j)[0]
        if dl > end - j - 4:
            raise _Stop(f"{where}: record data of {dl} bytes with {end - j - 4} left")
        if _op(fields) not in (_OP_MSG, _OP_CONN):
            raise _Stop(f"{where}: a record that is no message or connection (op {_op(fields)})")
        yield fields, buf[j + 4:j + 4 + dl], where
        i = j + 4 + dl


def _op(fields: dict) -> int:
    v = fields.get("op", b"")
    return v[0] if len(v) == 1 else -1


def _u32(fields: dict, name: str, where: str) -> int:
    v = fields.get(name, b"")
    if len(v) != 4:
        raise _Stop(f"{where}: no {name} field")
    return _U32.unpack(v)[0]


def _decompress(kind: bytes, data: bytes, size: int, where: str, budget: list) -> bytes:
    """A chunk's records, undone a megabyte at a time (what a cut-short stream holds), at most
    ``size`` bytes, :data:`MAX_CHUNK`, and what is left of the walk's ``budget`` (a one-item list,
    decremented)."""
    cap = min(size, MAX_CHUNK, budget[0])
    if budget[0] <= 0:
        raise _Stop(f"{where}: the chunks undo to more than {BUDGET_RATIO} times the file's size")
    if kind == b"none":
        out = data[:cap]
        budget[0] -= len(out)
        return out
    if kind == b"bz2":
        dec = bz2.BZ2Decompressor()
    elif kind == b"lz4":
        try:
            import lz4.frame
        except ImportError:
            raise _Stop(f"{where}: an lz4 chunk, and the lz4 package is not installed") from None
        dec = lz4.frame.LZ4FrameDecompressor()
    else:
        raise _Stop(f"{where}: chunk compression '{kind.decode('latin-1')[:20]}'")
    parts, n, feed = [], 0, data
    try:
        while n < cap:
            piece = dec.decompress(feed, max_length=min(_PIECE, cap - n))
            feed = b""
            parts.append(piece)
            n += len(piece)
            if dec.eof or (not piece and getattr(dec, "needs_input", True)):
                break
    except (OSError, ValueError, RuntimeError, EOFError, MemoryError) as exc:
        if not parts:
            raise _Stop(f"{where}: a chunk that does not decompress ({exc.__class__.__name__})") from None
    budget[0] -= n
    return b"".join(parts)


@dataclass
class ScannedConnection:
    """A connection record: its number, topic, message type (``pkg/msg/Name``) and definition."""
    id: int
    topic: str
    msgtype: str
    msgdef: str
    md5sum: str


def _msgtype(name: str) -> str:
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else name


class ScannedBag:
    """A ROS 1 bag read by its records (see the module docstring). :meth:`messages` yields
    ``(connection, time_ns, raw)`` in the file's order; :attr:`connections` grows as connection
    records are met (all of them are known after a first pass, :meth:`scan_connections`)."""

    def __init__(self, path):
        self.path = Path(path)
        self.size = self.path.stat().st_size
        with self.path.open("rb") as fh:
            if not sniff_ros1(fh.read(len(MAGIC))):
                raise ValueError(f"{self.path}: not a ROS 1 bag (no '#ROSBAG V2.0' line)")
        self.connections: dict[int, ScannedConnection] = {}
        self.stopped: Optional[str] = None
        self.damaged: list[str] = []          # the damaged chunks passed over (the first words of each)

    def _connection(self, fields: dict, data: bytes, where: str) -> None:
        cid = _u32(fields, "conn", where)
        info = _fields(data, where)
        topic = fields.get("topic", info.get("topic", b"")).decode("utf-8", "replace")
        typ = info.get("type", b"").decode("utf-8", "replace")
        if cid not in self.connections:
            self.connections[cid] = ScannedConnection(
                cid, topic, _msgtype(typ), info.get("message_definition", b"").decode("utf-8", "replace"),
                info.get("md5sum", b"").decode("latin-1"))

    def _top_records(self, fh) -> Iterator[tuple[dict, bytes, int, bool]]:
        """The file's own records, read one at a time (each length checked against the bytes left
        first); a last record cut short comes with what is there and ``cut`` true."""
        i = len(MAGIC)
        fh.seek(i)
        while i < self.size:
            where = f"byte {i}"
            left = self.size - i
            head = fh.read(4)
            if left < 8 or len(head) < 4:
                raise _Stop(f"{where}: {left} bytes, too few for a record")
            hl = _U32.unpack(head)[0]
            if hl > left - 8:
                raise _Stop(f"{where}: a record header of {hl} bytes with {left - 8} left")
            fields = _fields(fh.read(hl), where)
            if _op(fields) not in _TOP_OPS:
                raise _Stop(f"{where}: a record without a known op")
            tail = fh.read(4)
            if len(tail) < 4:                       # (the file shrank while it was read)
                raise _Stop(f"{where}: the file ended inside a record")
            dl = _U32.unpack(tail)[0]
            room = left - 8 - hl
            data = fh.read(min(dl, room))
            if dl > room:
                yield fields, data, i, True
                raise _Stop(f"{where}: the file cut short inside a record ({dl} data bytes, {room} there)")
            yield fields, data, i, False
            i += 8 + hl + dl

    def _walk(self, want_messages: bool) -> Iterator[tuple[ScannedConnection, int, bytes]]:
        self.stopped = None
        self.damaged = []
        budget = [BUDGET_BYTES + BUDGET_RATIO * self.size]
        with self.path.open("rb") as fh:
            try:
                for fields, data, off, cut in self._top_records(fh):
                    op = _op(fields)
                    where = f"byte {off}"
                    if op == _OP_CONN and not cut:
                        self._connection(fields, data, where)
                    elif op == _OP_CHUNK:
                        try:
                            inner = _decompress(fields.get("compression", b"none"), data,
                                                _u32(fields, "size", where), where, budget)
                            for f2, d2, o2 in _records(inner, where):
                                op2 = _op(f2)
                                if op2 == _OP_CONN:
                                    self._connection(f2, d2, o2)
                                elif op2 == _OP_MSG and want_messages:
                                    yield from self._message(f2, d2, o2)
                        except _Stop as exc:
                            if cut:
                                raise
                            # a damaged chunk whose record is whole: the rest of it is lost, the
                            # records after it are read
                            self.damaged.append(str(exc))
                    elif op == _OP_MSG and want_messages and not cut:
                        yield from self._message(fields, data, where)
            except _Stop as exc:
                self.stopped = str(exc)

    def _message(self, fields: dict, data: bytes, where: str):
        cid = _u32(fields, "conn", where)
        t = fields.get("time", b"")
        if len(t) != 8:
            raise _Stop(f"{where}: a message without its time")
        sec, nsec = struct.unpack("<II", t)
        conn = self.connections.get(cid)
        if conn is None:
            return                     # (a message before its connection record: not decodable)
        yield conn, sec * 1_000_000_000 + nsec, data

    def scan_connections(self) -> list[ScannedConnection]:
        """Every connection the readable records hold (one pass without the messages)."""
        for _ in self._walk(False):
            pass
        return list(self.connections.values())

    def messages(self) -> Iterator[tuple[ScannedConnection, int, bytes]]:
        yield from self._walk(True)
