"""Side-scan pings from the recreational sounders, as :class:`~sonarkit.io.xtf.SidescanPings`.

* Lowrance ``.sl2`` / ``.sl3`` (:func:`sl2_sidescan`): the composite side-scan channel (type 5, one packet a
  ping: the port half then the starboard half, the port half stored far range first -- as
  PING-Mapper / PINGVerter split it; the packet spans ``lower - upper`` = both sides, so each side
  reaches half the span), or else the separate left / right channels (types 3 / 4, each a packet
  of one side, sample 0 nearest the transducer -- PINGVerter files them as Humminbird's B002 /
  B003, which are stored that way). A composite packet of an odd size drops its middle sample.
* Humminbird (:func:`humminbird_sidescan`): the beams ``B002.SON`` (port) and ``B003.SON``
  (starboard), sample 0 nearest the transducer, range from the header's tag 95 (see
  :mod:`sonarkit.io.humminbird` for what that rests on).

Port and starboard pings are paired by their order (the first ``min(port, starboard)`` of each).
Per ping: slant range = the channel's range of the end of its last sample, range start 0 for
the split composite (the range of sample 0's start for the separate channels); time in seconds
from the recording's start (not POSIX: the sounders' clocks are not read here); position,
heading and speed as the readers give them; ``altitude_m`` = the unit's own depth recorded with
the side-scan ping, or, where that is missing, the depth of the down-looking channel nearest in
time. No pitch, roll or sound speed is recorded (NaN; ``sound_velocity`` is half of the model's
1500 m/s, as XTF stores it).

:func:`read_sidescan` dispatches by suffix: ``.xtf`` to :func:`~sonarkit.io.xtf.read_xtf`,
``.sl2`` to :func:`sl2_sidescan`, ``.DAT`` / ``.SON`` / a recording folder to
:func:`humminbird_sidescan`; anything else to ``read_xtf`` (its own errors). A recording with no
side-scan channel raises a one-line :class:`~sonarkit.core.errors.InputError` naming what it
holds.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Optional

import numpy as np

from ..core.errors import InputError
from .xtf import SidescanPings

__all__ = ["read_sidescan", "sl2_sidescan", "humminbird_sidescan"]

_PER_PING = ("port", "starboard", "n_port", "n_starboard", "slant_range_m", "slant_range_starboard_m",
             "range_start_m", "time_s", "x", "y", "heading_deg", "altitude_m", "speed_mps", "pitch_deg",
             "roll_deg", "depth_m", "sound_velocity", "ping_number", "file_ping_index", "offsets")


def _no_sidescan(path, names) -> InputError:
    return InputError(f"{path}: no side-scan channel (it holds: {', '.join(names) or 'nothing'})")


def _altitude(own, time_s, down) -> np.ndarray:
    """The ping's own unit depth, else the down channel's nearest in time (NaN without either)."""
    alt = np.where(np.isfinite(own) & (own > 0), own, np.nan)
    if down is None or not np.isnan(alt).any():
        return alt
    dt, dd = np.asarray(down.time_s, dtype=float), np.asarray(down.unit_depth_m, dtype=float)
    ok = np.isfinite(dt) & np.isfinite(dd) & (dd > 0)
    if not ok.any():
        return alt
    dt, dd = dt[ok], dd[ok]
    order = np.argsort(dt, kind="stable")
    dt, dd = dt[order], dd[order]
    t = np.where(np.isfinite(time_s), time_s, dt[0])
    k = np.clip(np.searchsorted(dt, t), 1, max(len(dt) - 1, 1))
    lo = np.clip(k - 1, 0, len(dt) - 1)
    hi = np.clip(k, 0, len(dt) - 1)
    near = np.where(np.abs(dt[lo] - t) <= np.abs(dt[hi] - t), dd[lo], dd[hi])
    return np.where(np.isnan(alt), near, alt)


def _fk(freq) -> float:
    f = np.asarray(freq if freq is not None else [], dtype=float)
    return float(np.nanmedian(f)) if np.isfinite(f).any() else math.nan


def _pings(src, port, stbd, n_port, n_stbd, rp, rs, r0, tp, pt, down, port_far_first, channels, sonar, meta):
    P = port.shape[0]
    nan = np.full(P, math.nan)
    own = np.asarray(pt.unit_depth_m, dtype=float)[:P]
    time_s = np.asarray(pt.time_s, dtype=float)[:P]
    alt = _altitude(own, time_s, down)

    def cut(a):
        return nan.copy() if a is None else np.asarray(a, dtype=float)[:P]

    ex = pt.extra or {}
    return SidescanPings(
        port=port, starboard=stbd, n_port=np.asarray(n_port, dtype=np.int64), n_starboard=np.asarray(n_stbd, dtype=np.int64),
        slant_range_m=np.asarray(rp, dtype=float), slant_range_starboard_m=np.asarray(rs, dtype=float),
        range_start_m=np.asarray(r0, dtype=float), time_s=time_s, x=cut(pt.x), y=cut(pt.y), nav_units=pt.nav_units,
        heading_deg=cut(pt.heading_deg), altitude_m=alt, speed_mps=cut(pt.speed_mps), pitch_deg=nan.copy(),
        roll_deg=nan.copy(), depth_m=np.zeros(P), sound_velocity=np.full(P, 750.0), frequency_khz=_fk(pt.frequency_khz),
        ping_number=np.asarray(tp, dtype=np.int64)[:P], file_ping_index=np.arange(P, dtype=np.int64),
        offsets=np.asarray(ex.get("byte_offset", np.zeros(P)), dtype=np.int64)[:P], source=Path(src),
        port_far_first=port_far_first, channels=channels, sonar_name=sonar, n_file_pings=P,
        metadata={**meta, "altitude_source": "the unit's depth with the ping, else the down channel's nearest in time",
                  "altitude_from_down_channel": int(np.sum(np.isnan(np.where(own > 0, own, np.nan)) & np.isfinite(alt))),
                  "time": "seconds from the recording's start"})


def _pad(rows, n) -> np.ndarray:
    out = np.zeros((len(rows), int(max(n, default=0))), dtype=np.uint8)
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
    return out


def sl2_sidescan(path) -> SidescanPings:
    """The side-scan pings of a Lowrance ``.sl2`` / ``.sl3`` log (see the module docstring)."""
    from .lowrance import read_sl2_channels

    src = Path(path)
    chans = read_sl2_channels(src)
    down = next((chans[c] for c in ("primary", "secondary", "downscan") if c in chans), None)
    if "sidescan" in chans:
        tr = chans["sidescan"]
        P = tr.samples.shape[0]
        n = np.asarray(tr.n_samples, dtype=np.int64)
        half = n // 2
        W = int(half.max()) if P else 0
        port = np.zeros((P, W), dtype=tr.samples.dtype)
        stbd = np.zeros((P, W), dtype=tr.samples.dtype)
        for i in range(P):
            h = int(half[i])
            port[i, :h] = tr.samples[i, :h][::-1]          # stored far -> near: sample 0 at the sonar here
            stbd[i, :h] = tr.samples[i, n[i] - h:n[i]]
        R = np.asarray(tr.sample_m, dtype=float) * half
        return _pings(src, port, stbd, half, half, R, R, np.zeros(P), tr.extra["frame_index"], tr, down, True, (3, 4),
                      f"Lowrance {tr.extra.get('log_format', 'SL2')}",
                      {"sl2_channel": "sidescan (5): port half then starboard half, split here",
                                       "channels_note": "channels (3, 4) name the port / starboard halves of channel 5"})
    if "sidescan_left" in chans and "sidescan_right" in chans:
        lt, rt = chans["sidescan_left"], chans["sidescan_right"]
        P = min(lt.samples.shape[0], rt.samples.shape[0])
        nl, nr = np.asarray(lt.n_samples[:P], dtype=np.int64), np.asarray(rt.n_samples[:P], dtype=np.int64)
        r0 = np.asarray(lt.range_start_m, dtype=float)[:P]
        r0 = np.where(np.isfinite(r0) & (r0 >= 0), r0, 0.0)
        rp = r0 + np.asarray(lt.sample_m, dtype=float)[:P] * nl
        rs = r0 + np.asarray(rt.sample_m, dtype=float)[:P] * nr
        return _pings(src, np.ascontiguousarray(lt.samples[:P]), np.ascontiguousarray(rt.samples[:P]), nl, nr, rp, rs,
                      r0, lt.extra["frame_index"], lt, down, False, (3, 4), f"Lowrance {lt.extra.get('log_format', 'SL2')}",
                      {"sl2_channel": "sidescan_left (3) / sidescan_right (4), paired by order",
                       "port_pings": int(lt.samples.shape[0]), "starboard_pings": int(rt.samples.shape[0])})
    raise _no_sidescan(src, list(chans))


def humminbird_sidescan(path) -> SidescanPings:
    """The side-scan pings (``B002`` port, ``B003`` starboard) of a Humminbird recording."""
    from .humminbird import BEAMS, DOWN_BEAMS, find_recording, read_humminbird

    src = Path(path)
    _, sons = find_recording(src)
    if src.suffix.upper() == ".SON" and -1 in sons:
        raise _no_sidescan(src, [src.name])
    if 2 not in sons or 3 not in sons:
        raise _no_sidescan(src, [BEAMS.get(k, f"beam{k}") for k in sorted(sons)])
    pt = read_humminbird(src, "side_port")
    st = read_humminbird(src, "side_starboard")
    down = None
    for b in DOWN_BEAMS:
        if b in sons:
            down = read_humminbird(sons[b], BEAMS[b])
            break
    P = min(pt.samples.shape[0], st.samples.shape[0])
    npo, nst = np.asarray(pt.n_samples[:P], dtype=np.int64), np.asarray(st.n_samples[:P], dtype=np.int64)
    W = max(int(npo.max()), int(nst.max())) if P else 0
    port, stbd = _pad(pt.samples[:P], [W]), _pad(st.samples[:P], [W])
    rp = np.asarray(pt.sample_m, dtype=float)[:P] * npo
    rs = np.asarray(st.sample_m, dtype=float)[:P] * nst
    return _pings(src, port, stbd, npo, nst, rp, rs, np.zeros(P), pt.extra["record"], pt, down, False, (2, 3),
                  "Humminbird", {"son": [str(sons[2]), str(sons[3])], "port_pings": int(pt.samples.shape[0]),
                                 "starboard_pings": int(st.samples.shape[0]),
                                 "sample_m_source": pt.extra.get("sample_m_source", "")})


def _select(sp: SidescanPings, pings: Optional[slice]) -> SidescanPings:
    if pings is None:
        return sp
    sel = np.arange(sp.n_pings)[pings]
    return dataclasses.replace(sp, **{k: getattr(sp, k)[sel] for k in _PER_PING}, n_file_pings=sp.n_pings)


def read_sidescan(path, pings: Optional[slice] = None) -> SidescanPings:
    """The side-scan pings of an XTF file, a Lowrance ``.sl2`` / ``.sl3`` log or a Humminbird recording
    (``.DAT``, a ``.SON`` or the recording's folder), chosen by the suffix; ``pings`` selects
    pings by their index among the recording's side-scan pings (as :func:`read_xtf` does)."""
    p = Path(path)
    suf = p.suffix.lower()
    if suf == ".xtf":
        from .xtf import read_xtf

        return read_xtf(p, pings=pings)
    if suf in (".sl2", ".sl3"):
        return _select(sl2_sidescan(p), pings)
    if suf in (".dat", ".son") or p.is_dir() or (not p.exists() and (p.with_suffix(".DAT").is_file() or
                                                                     p.with_suffix(".dat").is_file())):
        return _select(humminbird_sidescan(p), pings)
    from .xtf import read_xtf

    return read_xtf(p, pings=pings)
