"""Live byte streams: beams from a TCP or UDP socket, a serial port or standard input.

The same framers as the file readers (SeaNet ``@`` packets with resynchronisation, Ping360
``BR`` messages with checksums) run over whatever bytes arrive, so a live sonar and its recording
give the same beams. Source strings:

============================  ===========================================================
``tcp://HOST:PORT``           connect to a TCP server that sends the sonar's bytes
``udp://HOST:PORT``           bind ``HOST:PORT`` and take every datagram's payload
``serial:///dev/ttyUSB0``     a serial port (``?baud=115200``); needs pyserial
``-``                         standard input (``socat``, ``nc`` or a recorder piping in)
============================  ===========================================================

sonarkit only listens: the sonar must already be sending (a Ping360 in auto-transmit mode or
driven by another program, a Tritech head streaming ``mtHeadData`` after its ``mtSendData``
requests, a UDP bridge). Raw streams carry no clock, so each beam is stamped with the host's
clock (``time.time()``) when it is framed -- the clock a vehicle's navigation log shares.

A stream ends when the peer closes it, after ``idle_timeout_s`` without a byte, or when the
consumer stops iterating.

:func:`open_source` opens a source at once (a bad address, a refused connection or a busy port
raises :class:`~sonarkit.core.InputError` before anything else happens), and
:func:`live_beams` receives on a thread of its own into a bounded queue (:class:`QueuedSource`),
so that the processing of a scan never keeps the socket from being read: at high datagram rates
the kernel would otherwise drop datagrams unseen. A source that cannot wait (UDP, a serial port)
drops what overflows the queue and counts it; TCP and standard input wait (their senders are
held back). What was dropped is reported in one warning at the end.
"""

from __future__ import annotations

import dataclasses
import os
import queue
import socket
import sys
import threading
import time
import warnings
from typing import Iterator, Optional
from urllib.parse import parse_qs, urlparse

from ..core.errors import InputError
from ..core.model import Beam

SCHEMES = ("tcp", "udp", "serial")

#: chunks (datagrams, reads) the receive queue holds before a lossy source drops: 4096 Ping360
#: datagrams are ~5 MB, many seconds of a head's output
QUEUE_CHUNKS = 4096


class ByteSource:
    """``read(n)`` returns the bytes available now (at most ``n``; a datagram whole), waiting for
    some; ``b""`` at the end of the stream. ``name`` names it in messages; ``lossy`` sources
    (datagrams, serial ports) lose bytes when they are not read in time. ``n_bytes`` counts the
    bytes read and ``head`` keeps the first 64 of them."""

    def __init__(self, name: str, read, close, idle_timeout_s: Optional[float], lossy: bool = False):
        self.name = name
        self._read = read
        self._close = close
        self.idle_timeout_s = idle_timeout_s
        self.lossy = lossy
        self.n_bytes = 0
        self.head = b""
        self.closed = False

    def read(self, n: int) -> bytes:
        try:
            b = self._read(n)
        except (socket.timeout, TimeoutError):
            return b""                      # idle for too long: the stream has ended
        except OSError as exc:
            if self.closed:
                return b""
            raise InputError(f"{self.name}: read failed ({exc.strerror or exc})") from None
        self.n_bytes += len(b)
        if len(self.head) < 64:
            self.head += b[:64 - len(self.head)]
        return b

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class QueuedSource:
    """A :class:`ByteSource` read on a thread of its own into a queue of at most ``max_chunks``
    chunks. ``read`` takes the next chunk from the queue. When the queue is full a ``lossy``
    source drops the chunk (``n_dropped`` chunks, ``n_dropped_bytes`` bytes); any other waits.
    An error of the source is raised by ``read`` in the consumer's thread."""

    _END = object()

    def __init__(self, src: ByteSource, max_chunks: int = QUEUE_CHUNKS, chunk: int = 65536):
        if max_chunks < 1:
            raise ValueError("max_chunks must be at least 1")
        self.src = src
        self.name = src.name
        self.max_chunks = max_chunks
        self.n_dropped = 0
        self.n_dropped_bytes = 0
        self._q: queue.Queue = queue.Queue(max_chunks)
        self._stop = threading.Event()
        self._done = False
        self._chunk = chunk
        self._thread = threading.Thread(target=self._receive, name=f"sonarkit-receive {src.name}", daemon=True)
        self._thread.start()

    @property
    def n_bytes(self) -> int:
        return self.src.n_bytes

    @property
    def head(self) -> bytes:
        return self.src.head

    def _put(self, item) -> None:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.2)
                return
            except queue.Full:
                continue

    def _receive(self) -> None:
        try:
            while not self._stop.is_set():
                b = self.src.read(self._chunk)
                if not b:
                    break
                if self.src.lossy:
                    try:
                        self._q.put_nowait(b)
                    except queue.Full:
                        self.n_dropped += 1
                        self.n_dropped_bytes += len(b)
                else:
                    self._put(b)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer's thread
            self._put(exc)
            return
        self._put(self._END)

    def read(self, n: int) -> bytes:
        if self._done:
            return b""
        while True:
            try:
                item = self._q.get(timeout=0.5)        # a timeout keeps Ctrl-C responsive
                break
            except queue.Empty:
                if not self._thread.is_alive() and self._q.empty():
                    item = self._END
                    break
        if item is self._END:
            self._done = True
            return b""
        if isinstance(item, BaseException):
            self._done = True
            raise item
        return item

    def close(self) -> None:
        self._stop.set()
        self.src.close()
        self._thread.join(timeout=1.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _host_port(spec: str, u) -> tuple[str, int]:
    try:
        port = u.port
    except ValueError:
        port = None
    if not u.hostname or not port:
        raise InputError(f"{spec}: give the source as {u.scheme}://HOST:PORT")
    return u.hostname, int(port)


def _fd_reader(fd: int, idle_timeout_s: Optional[float]):
    """``read(n)`` of a file descriptor that waits at most ``idle_timeout_s`` for a byte (then
    ``TimeoutError``: the stream has been idle too long), as the sockets' timeouts do."""
    import select

    def read(n: int) -> bytes:
        if idle_timeout_s is not None:
            try:
                ready, _, _ = select.select([fd], [], [], idle_timeout_s)
            except (OSError, ValueError):        # a descriptor select cannot wait on: block
                ready = [fd]
            if not ready:
                raise TimeoutError
        return os.read(fd, n)

    return read


def open_source(spec: str, idle_timeout_s: Optional[float] = 10.0) -> ByteSource:
    """Open a live byte source now (see the module docstring for the forms of ``spec``): a bad
    form, an unknown host, a refused connection or a port that cannot be bound raise
    :class:`InputError` here, before any output is made."""
    if spec == "-":
        # the file descriptor itself, not sys.stdin's buffered reader: the receiving thread blocked
        # in a read then holds no buffer lock, so an interrupt's exit cannot hang or abort on it
        # ("Fatal Python error: _enter_buffered_busy" at shutdown)
        try:
            fd = sys.stdin.fileno()
        except (AttributeError, OSError, ValueError):
            raise InputError("-: standard input is not readable here") from None
        return ByteSource("stdin", _fd_reader(fd, idle_timeout_s), lambda: None, idle_timeout_s)
    u = urlparse(spec)
    if u.scheme not in SCHEMES:
        raise InputError(f"{spec}: not a live source (tcp://HOST:PORT, udp://HOST:PORT, serial:///dev/..., or -)")
    if u.scheme == "tcp":
        host, port = _host_port(spec, u)
        try:
            sock = socket.create_connection((host, port), timeout=idle_timeout_s)
        except OSError as exc:
            raise InputError(f"{spec}: cannot connect ({exc.strerror or exc})") from None
        sock.settimeout(idle_timeout_s)

        def close_tcp():
            try:
                sock.shutdown(socket.SHUT_RDWR)     # wakes a thread blocked in recv
            except OSError:
                pass
            sock.close()

        return ByteSource(spec, sock.recv, close_tcp, idle_timeout_s)
    if u.scheme == "udp":
        host, port = _host_port(spec, u)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            raise InputError(f"{spec}: cannot listen ({exc.strerror or exc})") from None
        sock.settimeout(idle_timeout_s)
        return ByteSource(spec, lambda n: sock.recv(65536), sock.close, idle_timeout_s, lossy=True)
    # serial
    try:
        import serial  # pyserial, installed with bluerobotics-ping
    except ImportError:  # pragma: no cover
        raise InputError(f"{spec}: serial ports need pyserial (pip install pyserial)") from None
    q = parse_qs(u.query)
    try:
        baud = int(q.get("baud", ["115200"])[0])
    except ValueError:
        raise InputError(f"{spec}: baud must be a whole number") from None
    try:
        port = serial.Serial(u.path, baudrate=baud, timeout=0.2)
    except (OSError, ValueError, serial.SerialException) as exc:
        raise InputError(f"{spec}: cannot open the serial port ({exc})") from None
    last = [time.monotonic()]

    def read(n):
        while True:
            b = port.read(max(1, min(n, port.in_waiting or 1)))
            if b:
                last[0] = time.monotonic()
                return b
            if idle_timeout_s is not None and time.monotonic() - last[0] > idle_timeout_s:
                return b""

    return ByteSource(spec, read, port.close, idle_timeout_s, lossy=True)


def _chunks(src, n: int = 65536) -> Iterator[bytes]:
    while True:
        b = src.read(n)
        if not b:
            return
        yield b


def live_beams(spec, format: str, idle_timeout_s: Optional[float] = 10.0, stamp: bool = True,
               queue_chunks: Optional[int] = QUEUE_CHUNKS, **options) -> Iterator[Beam]:
    """Beams of a live source as they arrive (``format``: ``ping360`` or ``seanet``).

    ``spec`` is a source string (opened now, see :func:`open_source`) or an open
    :class:`ByteSource`; it is closed when the beams end or the consumer stops.
    ``queue_chunks``: receive on a thread of its own into a queue of that many chunks
    (:class:`QueuedSource`; ``None`` reads in the consumer's thread). Dropped chunks are reported
    in one warning at the end.
    ``stamp``: give beams without a time the host clock's time when they were framed.
    ``options`` go to the format's decoder (``sound_speed``, ``db_per_count``, ``inverted``,
    ``zero_offset_deg``).
    """
    if format not in ("ping360", "seanet"):
        raise InputError(f"live streams are read as ping360 or seanet, not '{format}'")
    src = spec if isinstance(spec, (ByteSource, QueuedSource)) else open_source(spec, idle_timeout_s)
    if queue_chunks is not None and isinstance(src, ByteSource):
        src = QueuedSource(src, queue_chunks)
    return LiveBeams(src, _beams(src, format, stamp, options))


class LiveBeams:
    """The iterator :func:`live_beams` returns: beams as they arrive; ``close()`` (or the end of a
    ``with`` block) stops receiving and closes the source even before the first beam. ``source``
    is the open source (``n_bytes``, ``head``, ``n_dropped``)."""

    def __init__(self, source, gen: Iterator[Beam]):
        self.source = source
        self._gen = gen

    def __iter__(self):
        return self

    def __next__(self) -> Beam:
        return next(self._gen)

    def close(self) -> None:
        self._gen.close()
        self.source.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _beams(src, format: str, stamp: bool, options: dict) -> Iterator[Beam]:
    name = src.name                 # a string: Path() would mangle tcp://HOST:PORT into tcp:/HOST:PORT
    try:
        if format == "ping360":
            from . import ping360

            dec = ping360.BeamDecoder(options.get("sound_speed", 1500.0),
                                      options.get("db_per_count", ping360.PING360_DB_PER_COUNT),
                                      options.get("inverted", False))
            beams = ping360._read(name, dec, 65536, chunks=_chunks(src))  # noqa: SLF001
        else:
            from . import seanet

            dec = seanet._Decoder("stream", options.get("zero_offset_deg", 180.0), options.get("inverted", False),  # noqa: SLF001
                                  options.get("db_per_count"), options.get("nibble_order", "high_first"),
                                  options.get("sound_speed", 1500.0))
            beams = seanet._read_stream(name, dec, 65536, fh=src)  # noqa: SLF001
        for b in beams:
            if stamp and b.time != b.time:          # NaN: no clock in the stream
                b = dataclasses.replace(b, time=time.time())
            yield b
    finally:
        src.close()
        if getattr(src, "n_dropped", 0):
            warnings.warn(f"{src.name}: {src.n_dropped} chunks ({src.n_dropped_bytes} bytes) dropped: the receive "
                          f"queue ({src.max_chunks} chunks) overflowed while scans were processed", stacklevel=2)
