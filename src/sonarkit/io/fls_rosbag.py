"""Forward-looking sonar frames from ROS bags (ROS 1 ``.bag`` files, ROS 2 bag folders with
``metadata.yaml`` and their ``.db3`` / ``.mcap`` storage) through the ``rosbags`` package (the
optional extra ``sonarkit[ros]``; imported only when a bag is read).

Two message types are read:

* ``marine_acoustic_msgs/msg/ProjectedSonarImage`` (also its older name
  ``acoustic_msgs/msg/ProjectedSonarImage``), as published in apl-ocean-engineering/marine_msgs
  (``ProjectedSonarImage.msg``, ``PingInfo.msg``, ``SonarImageData.msg``)::

      std_msgs/Header header
      PingInfo ping_info              # float32 frequency, float32 sound_speed,
                                      # float32[] tx_beamwidths, float32[] rx_beamwidths
      geometry_msgs/Vector3[] beam_directions
      float32[] ranges                # centre of each range bin, metres
      SonarImageData image            # bool is_bigendian, uint32 dtype (0 uint8 ... 9 float64),
                                      # uint32 beam_count, uint8[] data

  The message's frame has z forward and x up, so y is to starboard: the bearing of a beam is
  ``atan2(y, z)`` (positive to starboard, ours). The data are range-major (``index = range *
  beam_count + beam``, the layout the apl-ocean-engineering consumers read), so the input
  picture is ``polar_range_rows`` with the near range in row 0 (``far_at_top = False``).
  Bags that do not embed these definitions are read with the published ones registered here.

* ``sensor_msgs/msg/Image`` (mono8, mono16, 8UC1, 16UC1, 32FC1, rgb8, bgr8, rgba8, bgra8): a
  picture without geometry, read like an image file (:mod:`sonarkit.io.fls_image`): a
  ``sidecar=`` (path or dict) gives its geometry, else ``BAG.json`` beside the bag (``x.bag.json``;
  a ROS 2 bag folder ``x`` has ``x.json`` beside it) or ``geometry.json`` in the bag's folder,
  otherwise pixel units and one :class:`~sonarkit.io.fls_image.NoGeometryWarning`.

With several candidate topics, pass ``topic=`` (``--topic`` on the command line); sonar topics are
preferred over image topics.
A message that cannot be decoded is left out and the reading goes on; one
:class:`~sonarkit.core.TruncatedDataWarning` names the file, how many were left out and the first;
a file that is not a bag is a :class:`~sonarkit.core.FormatError`. A ROS 1 bag that rosbags stops
reading mid-way (a damaged chunk) is read on by its records, past the damaged chunk. A ROS 1 bag without a readable index (cut short:
the index is written last; or the ``.bag.active`` file of a recording that was killed) is read
record by record (:mod:`sonarkit.io.rosbag1_scan`), its messages in the file's order, with one
warning saying how many were read and where the reading stopped. A ROS 2 bag whose SQLite storage
is cut short is read from its database pages (:class:`_ScannedDb3Reader`), with one warning.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional, Union

import numpy as np

from ..core.errors import FormatError, InputError, TruncatedDataWarning
from ..core.fls import FLSFrame, InputGeometry

__all__ = ["SONAR_TYPES", "IMAGE_TYPE", "MSG_DEFINITIONS", "read_rosbag_frames", "is_rosbag", "sonar_typestore"]

IMAGE_TYPE = "sensor_msgs/msg/Image"
SONAR_TYPES = ("marine_acoustic_msgs/msg/ProjectedSonarImage", "acoustic_msgs/msg/ProjectedSonarImage")

_PING_INFO = """float32 frequency
float32 sound_speed
float32[] tx_beamwidths
float32[] rx_beamwidths
"""
_IMAGE_DATA = """bool is_bigendian
uint32 DTYPE_UINT8=0
uint32 DTYPE_INT8=1
uint32 DTYPE_UINT16=2
uint32 DTYPE_INT16=3
uint32 DTYPE_UINT32=4
uint32 DTYPE_INT32=5
uint32 DTYPE_UINT64=6
uint32 DTYPE_INT64=7
uint32 DTYPE_FLOAT32=8
uint32 DTYPE_FLOAT64=9
uint32 dtype
uint32 beam_count
uint8[] data
"""
_PROJECTED = """std_msgs/Header header
{pkg}/PingInfo ping_info
geometry_msgs/Vector3[] beam_directions
float32[] ranges
{pkg}/SonarImageData image
"""


def _defs(pkg: str) -> dict:
    return {f"{pkg}/msg/PingInfo": _PING_INFO, f"{pkg}/msg/SonarImageData": _IMAGE_DATA,
            f"{pkg}/msg/ProjectedSonarImage": _PROJECTED.format(pkg=pkg)}


#: the published message definitions (.msg text) of ProjectedSonarImage and its parts
MSG_DEFINITIONS = {**_defs("marine_acoustic_msgs"), **_defs("acoustic_msgs")}
_DTYPES = {0: "u1", 1: "i1", 2: "u2", 3: "i2", 4: "u4", 5: "i4", 6: "u8", 7: "i8", 8: "f4", 9: "f8"}
_ENCODINGS = {"mono8": ("u1", 1), "8uc1": ("u1", 1), "mono16": ("u2", 1), "16uc1": ("u2", 1),
              "32fc1": ("f4", 1), "rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4),
              "bgra8": ("u1", 4), "8uc3": ("u1", 3), "8uc4": ("u1", 4)}
MAX_CELLS = 1 << 26


def _rosbags():
    try:
        import rosbags.highlevel  # noqa: F401
        import rosbags.typesys  # noqa: F401
    except ImportError:
        raise InputError("reading ROS bags needs the rosbags package: pip install 'sonarkit[ros]'") from None
    import rosbags
    return rosbags


def sonar_typestore():
    """A rosbags typestore (ROS 2 Humble) with the ProjectedSonarImage definitions registered."""
    _rosbags()
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def is_rosbag(path) -> bool:
    """A ``.bag`` file, a file starting with the ROS 1 bag line (``rosbag record``'s
    ``.bag.active`` too), a ROS 2 bag folder (``metadata.yaml``) or a ``.db3``/``.mcap`` in one."""
    from .rosbag1_scan import sniff_ros1

    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    if p.suffix.lower() == ".bag":
        return True
    try:
        with p.open("rb") as fh:
            if sniff_ros1(fh.read(16)):
                return True
    except OSError:
        pass
    return p.suffix.lower() in (".db3", ".mcap") and (p.parent / "metadata.yaml").is_file()


def _bag_path(path: Path) -> Path:
    if path.is_file() and path.suffix.lower() in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    return path


def read_rosbag_frames(path, topic: Optional[str] = None, sidecar: Union[None, str, Path, dict] = None,
                       **_options) -> Iterator[FLSFrame]:
    """The FLS frames of a bag's ProjectedSonarImage (or, failing that, Image) topic."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    _rosbags()
    from rosbags.highlevel import AnyReader

    from .sqlite_pages import cut_short

    bag = _bag_path(path)
    ts = sonar_typestore()
    geometry = None
    from .fls_image import load_sidecar, parse_sidecar
    if sidecar is not None:
        geometry = parse_sidecar(sidecar, f"{path.name} (sidecar given)") if isinstance(sidecar, dict) \
            else load_sidecar(sidecar)
    reader = _scanned_ros2(bag, ts) if any(cut_short(d) for d in _db3_files(bag)) else None
    try:
        if reader is None:
            reader = AnyReader([bag], default_typestore=ts)
            reader.open()
    except Exception as exc:                            # rosbags' errors share no base class
        reader = _scanned_ros1(bag, ts) or _scanned_ros2(bag, ts)
        if reader is None:
            raise FormatError(f"{path}: not a readable ROS bag ({exc.__class__.__name__}: "
                              f"{str(exc).splitlines()[0][:120] if str(exc) else ''})") from None
    try:
        conns = [c for c in reader.connections if c.msgtype in SONAR_TYPES + (IMAGE_TYPE,)]
        if topic is not None:
            conns = [c for c in conns if c.topic == topic]
            if not conns:
                raise InputError(f"{path}: no Image or ProjectedSonarImage topic '{topic}' "
                                 f"(topics: {', '.join(sorted({c.topic for c in reader.connections})) or 'none'})")
        sonar = [c for c in conns if c.msgtype in SONAR_TYPES]
        conns = sonar or conns
        if not conns:
            raise FormatError(f"{path}: no sensor_msgs/Image or ProjectedSonarImage topic in the bag")
        topics = sorted({c.topic for c in conns})
        if len(topics) > 1:
            raise InputError(f"{path}: several sonar topics ({', '.join(topics)}); choose one with --topic (topic= in Python)")
        if geometry is None and not sonar:
            # an Image topic's geometry, as a picture's: BAG.json beside the bag, or its folder's
            # geometry.json (a ProjectedSonarImage topic carries its own; no sidecar is read for it)
            for cand in (path.with_name(path.name + ".json"), path.with_name("geometry.json")):
                if cand.is_file():
                    geometry = load_sidecar(cand)
                    break
        yield from _messages(path, reader, conns, geometry, fallback=lambda: _scanned_ros1(
            bag, ts, "a ROS 1 bag that rosbags could not read to its end (a damaged chunk?), read on by its records"))
    finally:
        try:
            reader.close()
        except Exception:
            pass


class _Scanned:
    """What the chain asks of a bag reader (``AnyReader``'s ``connections``, ``messages``,
    ``deserialize``, ``close``), for the bags rosbags cannot read."""

    connections: list = []
    note = ""                               # what the frames' decoding adds to the warning

    def close(self):
        pass

    def _warn(self, where, what: str, n: int, connections, how: str) -> None:
        warnings.warn(TruncatedDataWarning(
            f"{where}: {what}: {n} message(s) on {', '.join(sorted({c.topic for c in connections}))} {how}"
            f"{self.note}"))


class _ScannedReader(_Scanned):
    """A ROS 1 bag without a readable index (cut short, or ``rosbag record``'s ``.bag.active``),
    read by its records (:mod:`sonarkit.io.rosbag1_scan`) behind the few calls of ``AnyReader``
    used here; its messages come in the file's order. When the reading ends, one
    :class:`~sonarkit.core.TruncatedDataWarning` says what was read and where it stopped."""

    #: the warning's account of the bag
    WHY = "a ROS 1 bag whose index cannot be read (cut short, or left by a recording that was not closed)"

    def __init__(self, scan, typestore, why: Optional[str] = None, connections: Optional[list] = None):
        self.scan = scan
        self.why = why or self.WHY
        # (the connections the caller found already: each scan is a pass over the whole bag)
        self.connections = scan.scan_connections() if connections is None else connections
        self.typestore = typestore

    def messages(self, connections, after_ns: Optional[int] = None):
        """The messages on ``connections`` (those stamped after ``after_ns`` only: rosbags
        gave the others before it stopped), counted in the closing warning."""
        ids = {c.id for c in connections}
        n = 0
        for conn, t_ns, raw in self.scan.messages():
            if conn.id in ids and (after_ns is None or t_ns > after_ns):
                n += 1
                yield conn, t_ns, raw
        stop = f"; reading stopped at {self.scan.stopped}" if self.scan.stopped else ""
        if self.scan.damaged:
            stop = f"; {len(self.scan.damaged)} damaged chunk(s) passed over, the first at {self.scan.damaged[0]}" + stop
        self._warn(self.scan.path, self.why, n, connections, f"read from its records{stop}")

    def deserialize(self, raw: bytes, msgtype: str):
        return self.typestore.deserialize_ros1(raw, msgtype)


def _scanned_ros1(bag: Path, default_ts, why: Optional[str] = None) -> Optional[_ScannedReader]:
    """A :class:`_ScannedReader` for a ROS 1 bag file whose records hold at least one connection,
    else None. The message types come from the bag's own definitions of the types read here, or
    all from the published ones when one of those is missing or does not parse."""
    from .rosbag1_scan import ScannedBag, sniff_ros1

    try:
        with bag.open("rb") as fh:
            if not sniff_ros1(fh.read(16)):
                return None
        scan = ScannedBag(bag)
        conns = scan.scan_connections()
    except (OSError, ValueError, MemoryError):
        return None
    if not conns:
        return None
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    try:
        types = {}
        for c in conns:
            if c.msgtype in SONAR_TYPES + (IMAGE_TYPE,):
                if not c.msgdef.strip():
                    raise ValueError(c.msgtype)
                types.update(get_types_from_msg(c.msgdef, c.msgtype))
        ts = get_typestore(Stores.EMPTY)
        ts.register(types)
    except Exception:                   # (a definition missing or damaged: the published ones)
        ts = default_ts
    return _ScannedReader(scan, ts, why, conns)


@dataclass
class _Topic:
    id: int
    topic: str
    msgtype: str


def _db3_files(bag: Path) -> list:
    """The SQLite storage files of a ROS 2 bag (a folder, or one ``.db3`` in it), in split order."""
    import re

    if bag.is_file():
        return [bag] if bag.suffix.lower() == ".db3" else []
    if not (bag / "metadata.yaml").is_file():
        return []

    def order(p):
        m = re.search(r"(\d+)$", p.stem)
        return (p.stem[:m.start()] if m else p.stem, int(m.group(1)) if m else -1)
    return sorted(bag.glob("*.db3"), key=order)


class _ScannedDb3Reader(_Scanned):
    """A ROS 2 bag whose SQLite storage is cut short (SQLite refuses it, or fills the lost part of a
    message with zeros and says nothing), read from its files' leaf pages
    (:mod:`sonarkit.io.sqlite_pages`): the ``topics`` and ``messages`` tables, each message whose
    data lie whole in the file, in the order they were written; one
    :class:`~sonarkit.core.TruncatedDataWarning` when the reading ends. The messages are CDR,
    decoded with the published definitions."""

    def __init__(self, files: list, typestore, damage: str):
        self.files, self.typestore, self.damage = files, typestore, damage
        self.connections, self.incomplete = [], 0
        seen = {}
        for f in files:
            for rid, v in self._rows(f, "topics", lambda w: isinstance(w[0], str) and isinstance(w[1], str)):
                seen.setdefault(rid, _Topic(rid, v[0], v[1]))
        self.connections = list(seen.values())

    def _rows(self, f, table: str, accept):
        from .sqlite_pages import read_columns, table_columns

        cols = table_columns(f, table)
        want = {"topics": ("name", "type"), "messages": ("topic_id", "timestamp", "data")}[table]
        # (lazy: a message read when it is taken, so a bag of gigabytes is not held whole)
        got = None if cols is None else read_columns(f, cols, want, accept, 1 << 30)
        if got is None:
            return []
        self.incomplete += got.incomplete if table == "messages" else 0
        return got.rows

    def messages(self, connections):
        by_id = {c.id: c for c in connections}
        n = 0
        for f in self.files:
            ok = (lambda w: isinstance(w[0], int) and isinstance(w[1], int) and isinstance(w[2], bytes))
            for _, (tid, t_ns, raw) in self._rows(f, "messages", ok):
                if tid in by_id:
                    n += 1
                    yield by_id[tid], t_ns, raw
        lost = f", {self.incomplete} damaged or past the cut" if self.incomplete else ""
        self._warn(self.files[0].parent, f"a ROS 2 bag whose database is cut short ({self.damage})", n,
                   connections, f"read from its pages{lost}")

    def deserialize(self, raw: bytes, msgtype: str):
        return self.typestore.deserialize_cdr(raw, msgtype)


def _scanned_ros2(bag: Path, default_ts) -> Optional[_ScannedDb3Reader]:
    """A :class:`_ScannedDb3Reader` for a ROS 2 bag with SQLite storage whose topics can be read
    from its pages, else None."""
    from .sqlite_pages import cut_short

    files = _db3_files(bag)
    if not files:
        return None
    short = next((d for d in map(cut_short, files) if d), None)
    damage = short or "a damaged database"
    mode = _compression(files[0].parent)
    if mode:
        # (each message compressed by rosbag2: its pages hold the compressed bytes); a bag not cut
        # short that rosbags refused: rosbags' own reason says more than a guess at damage
        if short is None:
            return None
        raise FormatError(f"{files[0].parent}: a ROS 2 bag whose database is cut short ({damage}) and "
                          f"whose messages are compressed ({mode}): not read from its pages")
    try:
        r = _ScannedDb3Reader(files, default_ts, damage)
    except (OSError, ValueError, MemoryError):
        return None
    return r if r.connections else None


def _compression(folder: Path) -> str:
    """A ROS 2 bag's compression as its ``metadata.yaml`` states it (``"zstd, message"``), or ""
    when it has none (or no readable metadata)."""
    import re

    try:
        with (folder / "metadata.yaml").open("rb") as fh:
            text = fh.read(1 << 20).decode("utf-8", "replace")
    except OSError:
        return ""
    get = {k: (m.group(1) if (m := re.search(rf"^\s*{k}:\s*[\"']?([\w-]*)", text, re.MULTILINE)) else "")
           for k in ("compression_mode", "compression_format")}
    mode = get["compression_mode"]
    return "" if mode.lower() in ("", "none") else f"{get['compression_format'] or 'unknown'}, {mode.lower()}"


def _messages(path: Path, reader, conns, geometry, fallback=None) -> Iterator[FLSFrame]:
    """The frames of ``reader``'s messages on ``conns``; ``fallback()`` (optional) gives a
    :class:`_Scanned` reader to go on with when ``reader`` fails mid-way (None: stop there)."""
    from .fls_image import NOMINAL_FOV_DEG, NoGeometryWarning, image_to_frame

    index = 0
    warned = False
    last_t = None
    bad, first_bad = 0, ""                  # messages that cannot be decoded, left out
    it = reader.messages(connections=conns)
    while True:
        try:
            conn, t_ns, raw = next(it)
        except StopIteration:
            break
        except Exception as exc:
            alt = fallback() if fallback is not None and not isinstance(reader, _Scanned) else None
            if alt is None:
                warnings.warn(TruncatedDataWarning(
                    f"{path}: damaged ROS bag after message {index} ({exc.__class__.__name__}); {index} frame(s) read"))
                return
            # a ROS 1 bag with a damaged chunk: its records read on from where rosbags stopped
            # (the messages after the last one read, by time), past the damaged chunk
            topics = {c.topic for c in conns}
            reader = alt
            reader.note = _bad_note(bad, first_bad)
            it = alt.messages([c for c in alt.connections if c.topic in topics], after_ns=last_t)
            continue
        last_t = t_ns
        try:
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype in SONAR_TYPES:
                frame = _sonar_frame(msg, path.name)
            else:
                img = _image_array(msg)
                if geometry is None and not warned:
                    warnings.warn(NoGeometryWarning(
                        f"{path}: sensor_msgs/Image frames without a sidecar; read in pixel units with a "
                        f"nominal {NOMINAL_FOV_DEG:g} degree fan"), stacklevel=3)
                    warned = True
                frame = image_to_frame(img, geometry, path.name)
        except _Unsupported as exc:
            raise InputError(f"{path}: {exc}") from None
        except InputError:
            raise
        except Exception as exc:
            # a damaged message: left out, the next ones read (one warning says how many)
            bad += 1
            first_bad = first_bad or f"message {index + bad - 1} on {conn.topic} ({exc.__class__.__name__})"
            if isinstance(reader, _Scanned):
                reader.note = _bad_note(bad, first_bad)
            continue
        frame.index = index
        stamp = getattr(getattr(msg, "header", None), "stamp", None)
        frame.time_s = float(stamp.sec + stamp.nanosec * 1e-9) if stamp is not None else t_ns * 1e-9
        frame.extra["topic"] = conn.topic
        yield frame
        index += 1
    if bad and not isinstance(reader, _Scanned):           # (a scanned reader's warning says it)
        warnings.warn(TruncatedDataWarning(f"{path}: damaged ROS bag: {_bad_note(bad, first_bad)[2:]}; "
                                           f"{index} frame(s) read"))


def _bad_note(bad: int, first: str) -> str:
    return f"; {bad} message(s) that cannot be decoded left out (the first: {first})" if bad else ""


class _BadMessage(ValueError):
    pass


class _Unsupported(Exception):
    pass


def _sonar_frame(msg, name: str) -> FLSFrame:
    dirs = msg.beam_directions
    n_b = len(dirs)
    ranges = np.asarray(msg.ranges, dtype=float)
    n_r = len(ranges)
    img = msg.image
    if n_b < 1 or n_r < 1 or n_b * n_r > MAX_CELLS:
        raise _BadMessage(f"{n_b} beams x {n_r} ranges")
    if int(img.beam_count) not in (0, n_b):
        raise _BadMessage(f"beam_count {img.beam_count} for {n_b} beam directions")
    code = int(img.dtype)
    if code not in _DTYPES:
        raise _BadMessage(f"dtype {code}")
    dt = np.dtype((">" if img.is_bigendian else "<") + _DTYPES[code])
    data = np.asarray(img.data, dtype=np.uint8)
    if data.size != n_b * n_r * dt.itemsize:
        raise _BadMessage(f"{data.size} data bytes for {n_r} x {n_b} samples")
    arr = data.view(dt).reshape(n_r, n_b).astype(np.float32)
    bearings = np.array([math.atan2(float(d.y), float(d.z)) for d in dirs])
    if not (np.all(np.isfinite(bearings)) and np.all(np.isfinite(ranges))):
        raise _BadMessage("non-finite beam directions or ranges")
    port_at_left = True
    if n_b > 1 and np.all(np.diff(bearings) < 0):
        bearings, arr, port_at_left = bearings[::-1], arr[:, ::-1], False
    elif n_b > 1 and np.any(np.diff(bearings) <= 0):
        raise _BadMessage("beam directions are not monotonic")
    if n_r > 1 and np.any(np.diff(ranges) <= 0):
        raise _BadMessage("ranges are not increasing")
    extra = {"frequency_hz": float(msg.ping_info.frequency), "sound_speed": float(msg.ping_info.sound_speed),
             "frame_id": str(msg.header.frame_id)}
    return FLSFrame(polar=np.ascontiguousarray(arr.T), bearings=bearings, ranges=ranges, source=name, units="m",
                    geometry=InputGeometry("polar_range_rows", shape=(n_r, n_b), far_at_top=False,
                                           port_at_left=port_at_left),
                    extra=extra)


def _image_array(msg) -> np.ndarray:
    enc = str(msg.encoding).lower()
    if enc not in _ENCODINGS:
        raise _Unsupported(f"sensor_msgs/Image encoding '{str(msg.encoding)[:40]}' is not read (known: "
                           f"{', '.join(sorted(_ENCODINGS))})")
    kind, ch = _ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dt = np.dtype((">" if msg.is_bigendian else "<") + kind)
    row = w * ch * dt.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if h < 2 or w < 2 or h * w > MAX_CELLS or step < row or data.size < h * step:
        raise _BadMessage(f"image {w} x {h}, step {step}, {data.size} bytes")
    a = data[:h * step].reshape(h, step)[:, :row].copy().view(dt).reshape(h, w, ch)
    if ch == 1:
        return a[:, :, 0]
    rgb = a[:, :, :3].astype(np.float32)
    wts = np.array([0.299, 0.587, 0.114] if enc.startswith("rgb") else [0.114, 0.587, 0.299], dtype=np.float32)
    return rgb @ wts
