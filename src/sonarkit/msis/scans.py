"""Scan assembly: a continuous MSIS beam stream cut into 360 degree scans or sector sweeps.

Document A (Matsebe et al. 2015, "Data segmentation" and "Methodology"): "To deal with the
continuous flow of data and the low scanning frequency of MSIS, data is separated into 360 degree
scan sectors." The document does not say how; sonarkit's rules (parameters of
:class:`ScanParams`):

* **Continuous rotation**: the head turns one way. The signed, wrapped step between consecutive
  beams is accumulated (so dropped beams and a start anywhere on the circle do not matter), and
  the turns are cut at whole multiples of 360 degrees counted from the **first beam of the
  rotation** (of the stream, or of the first scan after a glitch, see below): a scan ends where
  the accumulated bearing crosses its next boundary and the next scan is placed by the
  overshoot, so a dropped or swapped beam at a boundary does not shift where the later scans
  start.
* **Sector scans** (head sweeping back and forth): a scan ends where the direction of rotation
  reverses for ``reverse_confirm`` consecutive steps; one sweep is one scan. The beam at the turn
  belongs to both sweeps' ends, as an MSIS fires it once: it goes to the sweep it ends (and the
  next sweep's extent is measured from it).
* **One-way sectors** (the head flies back to the start after each sweep): a jump back against
  the rotation larger than ``max_step_deg`` ends the sweep.
* Repeated bearings (a zero step) neither advance nor reverse a scan; with
  ``drop_repeats=True`` the later of two beams at one bearing within one scan replaces the earlier.
* A **glitch reversal** in a rotating stream (a few steps back) first looks like a sector turn;
  when the "sweep" after it goes on for a full circle the stream is rotating after all: it goes
  back to full turns, counted from the first beam after the glitch.
* Missing time stamps (NaN) are filled by linear interpolation between known neighbours; a stream
  with no clock at all gets one running clock of ``beam_period_s`` a beam (the scans'
  ``metadata["times_synthetic"]`` says so); a time stamp that goes backwards is replaced by the
  previous one plus ``beam_period_s`` (the beam order of the stream is trusted over its clock);
  the count of repaired stamps goes into the scan's metadata.

Complete and partial scans
--------------------------
A scan is judged by the angle its beams **cover** (the extent of their unwrapped bearings), never
by its beam count; ``step`` below is the scan's nominal beam step (the median of its non-zero
steps) and ``tol = edge_tolerance_steps * step`` (3 steps by default):

* a **full turn** is complete when its beams cover the circle up to ``tol`` plus the one step
  that closes it (dropped beams inside a turn are gaps, not a partial turn);
* a **sweep** is complete when it covers its sector up to ``tol``. The sector is the device's own
  limits where the format carries them (:func:`device_sector`: SeaNet LeftLim / RightLim,
  Ping360 ``auto_device_data`` start / stop angles, the simulator's ``sector_deg``); limits wider
  than the widest sweep the head actually made between two turns are not trusted and that sweep
  is the sector instead. Without limits, a sweep that starts and ends at a turn of the head is
  complete by construction, and the stream's first and last sweeps (which start or end wherever
  the recording did) are compared with the widest of the other sweeps around them (the last four
  that ran from turn to turn, or, in a two-sweep recording, the other sweep);
* a recording that holds **one sweep only** (no full turn, no turn of the head) is one complete
  sector scan when its format carries no limits -- there is nothing to compare it with -- and is
  judged against the limits otherwise (a continuous head's limits make it a partial turn); a
  "sweep" of more than a circle (a rotating stream read with ``mode="sector"``) is never
  complete;
* the first sweep of a stream is held back until the second has ended (so that it can be
  compared); everything else is returned as soon as it is complete.

Partial scans (and scans of fewer than ``min_beams`` beams) are dropped and counted in
``n_partial_dropped``, or returned with ``keep_partial=True``. Each scan's metadata holds its
``kind`` (``"full"``, ``"sector"``, or ``"partial"`` for a partial turn kept), whether it is
``complete``, the angle it covers (``coverage_deg``) and the sector it was judged against
(``sector_deg``, 360 for a full turn, None when nothing to compare).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Iterable, Iterator, Optional

import numpy as np

from ..core.geometry import TWO_PI, wrap_pi
from ..core.model import Beam, PolarImage, SensorSettings


@dataclass(frozen=True)
class ScanParams:
    """Parameters of scan assembly (document A leaves them open; see module docstring).

    mode: ``"auto"`` (full turns, but a reversal of direction starts sector mode), ``"full"``
    (360 degree scans only) or ``"sector"`` (one sweep a scan).
    max_step_deg: a bearing jump larger than this is treated as a gap (dropped beams), not as a
    reversal, and does not count as rotation in the opposite direction.
    reverse_confirm: consecutive steps against the current direction needed to call a reversal.
    edge_tolerance_steps: a scan may lack this many nominal beam steps of its circle or sector
    (at its ends, in all) and still be complete.
    min_beams: scans with fewer beams are dropped as partial, unless ``keep_partial``.
    keep_partial: return partial scans too (``metadata["complete"]`` is then False).
    """

    mode: str = "auto"
    max_step_deg: float = 30.0
    reverse_confirm: int = 2
    edge_tolerance_steps: float = 3.0
    min_beams: int = 8
    drop_repeats: bool = False
    keep_partial: bool = False
    beam_period_s: float = 0.1


def device_sector(settings: SensorSettings) -> Optional[float]:
    """The sector the head was set to sweep, as its width in radians (``2 pi`` for a head set to
    rotate continuously), from a beam's ``settings.extra``; None when the format does not say.

    * ``extra["sector_deg"] = [start, end]`` (degrees, clockwise from start to end; None for a
      continuous scan), as the simulator writes it;
    * SeaNet (:mod:`sonarkit.io.seanet`): ``left_limit_deg`` / ``right_limit_deg`` (LeftLim and
      RightLim; the head sweeps clockwise from the left to the right limit), continuous when the
      HdCtrl ``cont`` bit is set;
    * Ping360 ``auto_device_data`` (:mod:`sonarkit.io.ping360`, ``message_id`` 2301):
      ``start_angle`` / ``stop_angle`` in gradians; 0 to 399 is the whole circle. Plain
      ``device_data`` (2300) carries no limits.

    Limits that span nothing (start equal to end), or SeaNet limits round the whole circle
    without the ``cont`` bit, say nothing and give None.
    """
    ex = settings.extra or {}
    if "sector_deg" in ex:
        sec = ex["sector_deg"]
        if sec is None:
            return TWO_PI
        try:
            width = (float(sec[1]) - float(sec[0])) % 360.0
        except (TypeError, ValueError, IndexError):
            return None
        return math.radians(width) if width > 0 else None
    if "left_limit_deg" in ex and "right_limit_deg" in ex:
        if ex.get("cont"):
            return TWO_PI
        try:
            width = (float(ex["right_limit_deg"]) - float(ex["left_limit_deg"])) % 360.0
        except (TypeError, ValueError):
            return None
        # limits round the whole circle without the continuous bit say nothing about a sector
        # (a writer that did not know it: a Ping360 device_data sweep converted to SeaNet)
        return math.radians(width) if 0 < width < 359.5 else None
    if ex.get("message_id") == 2301 and "start_angle" in ex and "stop_angle" in ex:
        try:
            grad = (int(ex["stop_angle"]) - int(ex["start_angle"])) % 400
        except (TypeError, ValueError):
            return None
        if grad == 0:
            return None
        return TWO_PI if grad >= 399 else grad * math.pi / 200.0
    return None


def coverage(bearings, max_step_deg: float = 30.0) -> tuple[float, float]:
    """(angle covered, nominal step) of beams in stream order, radians.

    The covered angle is the extent of the unwrapped bearings (so back steps and repeats inside
    it do not count twice); the nominal step is the median of the non-zero steps up to
    ``max_step_deg`` (0 when there is none).
    """
    b = np.asarray(bearings, dtype=float)
    if len(b) < 2:
        return 0.0, 0.0
    u = np.unwrap(b)
    d = np.abs(np.diff(u))
    d = d[(d > 1e-9) & (d <= math.radians(max_step_deg))]
    return float(np.ptp(u)), (float(np.median(d)) if len(d) else 0.0)


class ScanAssembler:
    """Online scan assembly: ``push(beam)`` returns the scans it completed (usually none).

    >>> asm = ScanAssembler()
    >>> for beam in stream:                               # doctest: +SKIP
    ...     for scan in asm.push(beam):
    ...         process(scan)
    >>> last = asm.flush()                                # doctest: +SKIP
    """

    def __init__(self, params: ScanParams = ScanParams()):
        if params.mode not in ("auto", "full", "sector"):
            raise ValueError(f"ScanParams.mode must be auto, full or sector, not {params.mode!r}")
        self.p = params
        self._beams: list[Beam] = []
        self._swept = 0.0          # signed bearing of the last beam from the scan's start boundary
        self._direction = 0        # +1 clockwise, -1 anticlockwise, 0 unknown
        self._first_sign = 0       # while unknown: the sign of the last steps, and how many
        self._first_run = 0
        self._against = 0          # consecutive steps against the direction
        self._against_run = 0      # beams appended since the last step in the direction (with repeats)
        self._turn: Optional[Beam] = None   # the turning beam the current sweep starts from
        self._pending = None       # the stream's first sector sweep, held back (see _end_sweep)
        self._n_sweeps = 0
        self._bounded: deque = deque(maxlen=4)   # extents of recent sweeps from turn to turn
        self._n_turns = 0          # full turns ended
        self._turned = False       # a sweep has ended at a turn of the head (or a fly-back)
        self._synth: set[int] = set()   # ids of buffered beams that carry a made-up time
        self._sector = params.mode == "sector"
        self._index = 0
        self._n_seen = 0
        self._any_time = False
        self.n_partial_dropped = 0

    # -- judging -------------------------------------------------------------------------
    def _emit(self, beams: list[Beam], kind: str, complete: bool, covered: float,
              sector: Optional[float]) -> Optional[PolarImage]:
        if not beams:
            return None
        complete = complete and len(beams) >= self.p.min_beams
        if not complete and not self.p.keep_partial:
            self.n_partial_dropped += 1
            for b in beams:
                self._synth.discard(id(b))
            return None
        if self.p.drop_repeats:
            beams = _drop_repeats(beams)
        synthetic = not self._any_time
        raw = [b.time if (synthetic or id(b) not in self._synth) else math.nan for b in beams]
        for b in beams:
            self._synth.discard(id(b))
        times, n_fixed = repair_times(np.array(raw, dtype=float), self.p.beam_period_s)
        img = PolarImage.from_beams(beams, metadata={
            "index": self._index, "kind": kind, "complete": bool(complete),
            "coverage_deg": round(math.degrees(covered), 6),
            "sector_deg": None if sector is None else round(math.degrees(sector), 6),
            "repaired_times": int(n_fixed), "times_synthetic": synthetic})
        img.times = times
        img.metadata["offsets"] = [b.offset for b in beams[:1]] + [b.offset for b in beams[-1:]]
        self._index += 1
        return img

    def _turn_scan(self, beams: list[Beam]) -> Optional[PolarImage]:
        """A full turn (or what the stream gave of one): complete when it covers the circle."""
        covered, step = coverage([b.bearing for b in beams], self.p.max_step_deg)
        complete = covered + step >= TWO_PI - self.p.edge_tolerance_steps * step - 1e-9
        return self._emit(beams, "full" if complete else "partial", complete, covered, TWO_PI)

    def _sweep_extent(self, beams: list[Beam], turn: Optional[Beam]) -> tuple[float, float]:
        """(extent, nominal step) of a sweep, measured from the turning beam it started at."""
        bs = [b.bearing for b in beams]
        return coverage(bs if turn is None else [turn.bearing] + bs, self.p.max_step_deg)

    def _reference(self, device: Optional[float], others: Iterable[float]) -> Optional[float]:
        """The sector a stream-end sweep is judged against: the device's limits, unless the head
        swept less than that from turn to turn; else the widest of ``others``."""
        widest_bounded = max(self._bounded) if self._bounded else None
        if device is not None:
            return device if widest_bounded is None else min(device, widest_bounded)
        if widest_bounded is not None:
            return widest_bounded
        others = list(others)
        return max(others) if others else None

    def _sweep_scan(self, beams: list[Beam], extent: float, step: float,
                    ref: Optional[float]) -> Optional[PolarImage]:
        tol = self.p.edge_tolerance_steps * step + 1e-9
        # a "sweep" of more than a circle (a rotating stream read with mode="sector") is no sweep
        complete = (ref is None or extent >= ref - tol) and extent <= TWO_PI + tol
        return self._emit(beams, "sector", complete, extent, ref)

    @staticmethod
    def _device(beams: list[Beam]) -> Optional[float]:
        return device_sector(beams[-1].settings) if beams else None

    def _resolve_pending(self, other: Optional[float] = None, rotating: bool = False) -> list[PolarImage]:
        """Judge (emit or drop) the held-back first sweep; ``other`` is the extent of the only
        other sweep when no sweep ran from turn to turn; ``rotating``: the stream turned out to
        rotate, so the first "sweep" is a partial turn."""
        if self._pending is None:
            return []
        first, extent, step = self._pending
        self._pending = None
        if rotating:
            ref = TWO_PI
        else:
            ref = self._reference(self._device(first), [] if other is None else [other])
        scan = self._sweep_scan(first, extent, step, ref)
        return [scan] if scan is not None else []

    def _end_sweep(self, done: list[Beam]) -> list[PolarImage]:
        """A sector sweep ended at a turn of the head. The stream's first sweep usually starts
        mid-sector: it is held back until the second has ended. Any later sweep ran from turn to
        turn: complete, unless the device's limits say it fell short of the sector."""
        extent, step = self._sweep_extent(done, self._turn)
        self._turned = True
        if self._n_sweeps == 0:
            self._pending = (done, extent, step)
            self._n_sweeps = 1
            return []
        self._bounded.append(extent)
        out = self._resolve_pending()
        device = self._device(done)
        ref = None if device is None else min(device, max(self._bounded))
        scan = self._sweep_scan(done, extent, step, ref)
        if scan is not None:
            out.append(scan)
        self._n_sweeps += 1
        return out

    # -- the stream ----------------------------------------------------------------------
    def push(self, beam: Beam) -> list[PolarImage]:
        out: list[PolarImage] = []
        self._n_seen += 1
        if math.isfinite(beam.time):
            self._any_time = True
        elif not self._any_time:
            # a stream with no clock (a raw Ping360 or SeaNet capture): one clock of
            # beam_period_s a beam for the whole stream, flagged as made up
            # (if a real clock turns up later, these beams are repaired from it instead)
            beam = replace(beam, time=(self._n_seen - 1) * self.p.beam_period_s)
            self._synth.add(id(beam))
        if not self._beams:
            self._beams.append(beam)
            return out
        step = float(wrap_pi(beam.bearing - self._beams[-1].bearing))
        if step == 0.0:                      # repeated bearing: neither advances nor reverses
            self._beams.append(beam)
            if self._against:
                self._against_run += 1
            return out
        s = 1 if step > 0 else -1
        big = abs(step) > math.radians(self.p.max_step_deg)
        if big and self._direction != 0 and s != self._direction and self.p.mode != "full":
            # a jump back against the rotation: the head flew back to the start of a sector
            # scanned in one direction; the sweep ends here
            self._sector = True
            out.extend(self._end_sweep(self._beams))
            self._beams = [beam]
            self._turn = None
            self._against = self._against_run = 0
            self._swept = 0.0
            return out
        if big and self._direction != 0:
            # a gap (dropped beams): rotation goes on in the current direction
            step = (step * self._direction) % TWO_PI * self._direction
            s = self._direction
        if self._direction == 0:
            # the direction is known after reverse_confirm steps one way (a swapped pair of
            # beams at the start of a stream must not decide it); until then the steps just add up
            self._first_run = self._first_run + 1 if s == self._first_sign else 1
            self._first_sign = s
            if self._first_run < self.p.reverse_confirm:
                self._beams.append(beam)
                self._swept += step
                return out
            self._direction = s
        if s != self._direction and self.p.mode != "full":
            self._beams.append(beam)
            self._against += 1
            self._against_run += 1
            if self._against >= self.p.reverse_confirm:
                # reversal confirmed: the sweep ends at the turning beam
                self._sector = True
                k = self._against_run
                done = self._beams[:-k]
                out.extend(self._end_sweep(done))
                self._turn = done[-1]
                self._beams = self._beams[-k:]
                self._direction = s
                self._against = self._against_run = 0
                self._swept = 0.0
                for a, b in zip([self._turn] + self._beams[:-1], self._beams):
                    self._swept += float(wrap_pi(b.bearing - a.bearing))
            return out
        if self._against_run:
            # jitter, not a reversal: the steps against the direction cancel out in _swept
            k = self._against_run
            for a, b in zip(self._beams[-k - 1:-1], self._beams[-k:]):
                self._swept += float(wrap_pi(b.bearing - a.bearing))
            self._against = self._against_run = 0
        if self._sector and self.p.mode == "auto" and abs(self._swept + step) >= TWO_PI - 1e-9:
            # a "sweep" that turns a full circle: the reversal was a glitch in a rotating stream;
            # back to full scans, counted from this scan's first beam (the beams before the
            # glitch are a partial turn)
            self._sector = False
            out.extend(self._resolve_pending(rotating=True))
            if self._turn is not None:
                self._swept -= float(wrap_pi(self._beams[0].bearing - self._turn.bearing))
                self._turn = None
            self._n_sweeps = 0
            self._bounded.clear()
        if not self._sector and abs(self._swept + step) >= TWO_PI - 1e-9:
            scan = self._turn_scan(self._beams)
            if scan is not None:
                out.append(scan)
            self._n_turns += 1
            # the next turn starts at the boundary, not at this beam: the overshoot places it
            over = max(abs(self._swept + step) - TWO_PI, 0.0)
            self._beams = [beam]
            self._swept = math.copysign(over, self._direction)
            return out
        self._beams.append(beam)
        self._swept += step
        return out

    def flush(self) -> list[PolarImage]:
        """The scan in progress at the end of the stream (and a held-back first sweep), judged
        as the module docstring says."""
        beams, self._beams = self._beams, []
        turn, self._turn = self._turn, None
        if not beams:
            return self._resolve_pending()
        device = self._device(beams)
        if self._sector:
            extent, step = self._sweep_extent(beams, turn)
            if self._pending is None and self._n_sweeps == 0:
                ref = device                 # the only sweep of the recording
            else:
                # the last sweep; in a two-sweep recording the first and the last are judged
                # against each other
                first_extent = self._pending[1] if self._pending is not None else None
                out = self._resolve_pending(other=extent)
                ref = self._reference(device, [] if first_extent is None else [first_extent])
                scan = self._sweep_scan(beams, extent, step, ref)
                return out + ([scan] if scan is not None else [])
            if ref is not None and ref >= TWO_PI - 1e-9:
                scan = self._turn_scan(beams)
            else:
                scan = self._sweep_scan(beams, extent, step, ref)
            return [scan] if scan is not None else []
        if self._n_turns == 0 and not self._turned and self.p.mode == "auto":
            # no full turn and no turn of the head: one sweep (or a partial turn, if the
            # device's limits say it rotates)
            if device is None or device < TWO_PI - 1e-9:
                extent, step = coverage([b.bearing for b in beams], self.p.max_step_deg)
                scan = self._sweep_scan(beams, extent, step, device)
                return [scan] if scan is not None else []
        scan = self._turn_scan(beams)
        return [scan] if scan is not None else []


def _drop_repeats(beams: list[Beam]) -> list[Beam]:
    seen: dict[int, int] = {}
    out: list[Beam] = []
    for b in beams:
        key = int(round(math.degrees(b.bearing) * 1000)) % 360000
        if key in seen:
            out[seen[key]] = b
        else:
            seen[key] = len(out)
            out.append(b)
    return out


def repair_times(times: np.ndarray, beam_period_s: float = 0.1) -> tuple[np.ndarray, int]:
    """Fill NaN time stamps and make them non-decreasing; returns (times, number repaired).

    NaNs between known stamps are interpolated; NaNs at the ends are extrapolated with
    ``beam_period_s``; a stamp earlier than its predecessor is set to predecessor + period.
    """
    t = np.array(times, dtype=float)
    n = len(t)
    if n == 0:
        return t, 0
    bad = ~np.isfinite(t)
    idx = np.arange(n)
    if bad.all():
        return idx * beam_period_s, n
    good = ~bad
    t[bad] = np.interp(idx[bad], idx[good], t[good])
    first, last = idx[good][0], idx[good][-1]
    t[:first] = t[first] - (first - idx[:first]) * beam_period_s
    t[last + 1:] = t[last] + (idx[last + 1:] - last) * beam_period_s
    for i in range(1, n):
        if t[i] < t[i - 1]:
            t[i] = t[i - 1] + beam_period_s
            bad[i] = True
    return t, int(bad.sum())


def assemble_scans(beams: Iterable[Beam], params: ScanParams = ScanParams()) -> Iterator[PolarImage]:
    """Cut a whole beam stream (any iterable, read lazily) into scans, yielding each as it completes."""
    asm = ScanAssembler(params)
    for b in beams:
        yield from asm.push(b)
    yield from asm.flush()
