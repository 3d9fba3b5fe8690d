"""Rendering one forward-looking sonar frame and its per-pixel ground truth (see
:mod:`sonarkit.sim.fls` for the API and :mod:`sonarkit.sim.fls_params` for the parameters).

The echo model (our own, built on the document's description of what the images show):

* **Vertical beam.** Each polar cell (bearing ``phi``, slant range ``r``) receives the rays of the
  15 degree vertical beam (document Table II) that first meet the bed at that range. A ray at
  elevation ``psi`` inside the beam (positive down), from a sonar pitched down ``tau`` (tilt plus
  pitch, Sec. II.C) and rolled ``rho``, meets a flat bed ``h`` below at the ``r`` solving
  ``A cos psi + B sin psi = h / r`` with ``A = cos phi sin tau - sin phi sin rho cos tau``,
  ``B = cos rho cos tau``. The energy of a cell is the two-way beam pattern integrated over the
  elevations first hitting the bed in it: with ``m(r)`` the running minimum of ``psi`` along the
  bearing, ``E(r) = F(m(r - dr)) - F(m(r))`` (``F`` the cumulative beam pattern). This makes
  the ground start where the beam's lower edge meets the bed, ``r = h / sin(tau + 7.5 deg)`` on
  the axis (Sec. I.D: "the ground is only ensonified 30 meters ahead"), peak near the beam axis,
  and fade beyond; faces turned to the sonar gather more rays (bright) and cells behind a
  protruding object gather none (its acoustic shadow, Sec. I.D) -- with no special casing.
* **Relief and obstacles on the bed** live in a height raster (0.25 m) sampled at each cell's
  hit point (two fixed-point passes); their reflectivity and identity in matching rasters.
* **Bodies in the water column** (mid-water objects, kelp) are drawn in polar form with the beam
  pattern's weight at their elevation, and block the elevations they span behind them (their
  shadow, partial for kelp).
* **Water surface** (shallow sites, Lovers Cove "with both the ground and water surface in the
  frame", Sec. III): the same construction upwards, ``A cos psi + B sin psi = -d / r``, seen
  through the beam pattern's side-lobe floor; labelled ``ground`` (a boundary return; the
  label set has no surface class -- our choice).
* **Background** (Sec. II.A): a per-bearing mean amplitude times a range profile, with speckle.
  Echo powers add to the background power; the amplitude is ``sqrt(P) u`` with ``u`` a unit-mean
  Rayleigh, Gaussian or K-distributed sample. Interference (modem, pulse; Sec. II.B) adds in
  amplitude, being another source.
* **Labels**: a cell takes the label of the source that raises its noise-free amplitude most,
  if by at least ``label_sigma`` background standard deviations; else ``background``. Beside
  them, ``ground_visible``: the cells whose echo rises ``label_sigma`` sigmas of the speckle *of
  the smoothed frame* (5 x 5 Gaussian, as the chain and a viewer's eye integrate) over the
  background, the obstacles' cells excepted: the ground an annotator sees on the display.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from .fls_params import FLSSimParams, ModemParams, PulseParams

_RAYLEIGH_MEAN = math.sqrt(math.pi) / 2          # E[sqrt(Exp(1))]
_RAYLEIGH_CV = math.sqrt(4 / math.pi - 1)
_KIND_CODE = {"rock": 1, "wall": 2, "debris": 3, "midwater": 4, "kelp": 5}


def grid(sensor):
    """Bearing (radians, beam centres, ascending port to starboard) and range (bin centres) axes."""
    nb, nr = sensor.n_beams, sensor.n_bins
    fov = math.radians(sensor.fov_deg)
    bearings = (np.arange(nb) + 0.5) / nb * fov - fov / 2
    dr = (sensor.range_max_m - sensor.range_min_m) / nr
    ranges = sensor.range_min_m + (np.arange(nr) + 0.5) * dr
    return bearings, ranges


def beam_table(vbeam_deg: float, sidelobe_db: float):
    """``(psi_grid, F)``: the cumulative two-way vertical beam pattern (Gaussian main lobe,
    -3 dB one way at +-vbeam/2, a side-lobe floor; our choice of shape)."""
    psi = np.linspace(-math.pi / 2, math.pi / 2, 4097)
    half = math.radians(vbeam_deg) / 2
    main = np.exp(-2 * math.log(2) * (psi / half) ** 2)
    b = np.maximum(main, 10 ** (sidelobe_db / 10) * np.cos(psi) ** 2)
    F = np.concatenate([[0.0], np.cumsum((b[1:] + b[:-1]) / 2 * np.diff(psi))])
    return psi, F


def _smooth_noise(rng, shape, scale_px):
    import cv2
    lo = (max(2, int(math.ceil(shape[0] / scale_px)) + 1), max(2, int(math.ceil(shape[1] / scale_px)) + 1))
    a = rng.standard_normal(lo).astype(np.float32)
    out = cv2.resize(a, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    out *= np.float32(1.0 / 0.75)               # cubic upsampling keeps about 0.75 of the std
    return out


class _Geom:
    def __init__(self, p: FLSSimParams):
        s = p.sensor
        self.bearings, self.ranges = grid(s)
        self.dr = float(self.ranges[1] - self.ranges[0])
        self.dphi = math.radians(s.fov_deg) / s.n_beams
        tau = math.radians(s.depression_deg)
        rho = math.radians(s.roll_deg)
        ph = self.bearings
        self.A = np.cos(ph) * math.sin(tau) - np.sin(ph) * math.sin(rho) * math.cos(tau)
        self.B = math.cos(rho) * math.cos(tau)
        self.Rm = np.sqrt(self.A ** 2 + self.B ** 2)
        self.delta = np.arctan2(self.B, self.A)
        self.Rm32 = self.Rm.astype(np.float32)[:, None]
        self.delta32 = self.delta.astype(np.float32)[:, None]
        self.half = math.radians(s.vbeam_deg) / 2
        self.psi_tab, self.F_tab = beam_table(s.vbeam_deg, s.sidelobe_db)
        self.kk = np.float32(2 * math.log(2) / self.half ** 2)
        self.floor = np.float32(10 ** (s.sidelobe_db / 10))

    def F(self, psi):
        return np.interp(psi, self.psi_tab, self.F_tab).astype(np.float32)

    def energy(self, hi, lo):
        """Beam energy between elevations ``lo <= hi`` (midpoint rule, float32, in place-friendly)."""
        d = np.subtract(hi, lo, dtype=np.float32)
        m = np.add(hi, lo, dtype=np.float32)
        m *= 0.5
        np.square(m, out=m)
        m *= -self.kk
        np.exp(m, out=m)
        np.maximum(m, self.floor, out=m)
        d *= m
        return d

    def psi_of(self, i, r, dz):
        """In-beam elevation (positive down) of a point ``dz`` below the sonar at slant ``r`` on beam ``i``."""
        c = np.clip(dz / (r * self.Rm[i]), -1.0, 1.0)
        return self.delta[i] - np.arccos(c)

    def onset(self, h):
        """Flat-bed range where the beam's lower edge meets the bed, per bearing (inf: never)."""
        den = self.A * math.cos(self.half) + self.B * math.sin(self.half)
        with np.errstate(divide="ignore"):
            return np.where(den > 1e-9, h / np.maximum(den, 1e-9), np.inf)


# --------------------------------------------------------------------------- background
def background_mean(p: FLSSimParams, g: _Geom) -> tuple[np.ndarray, np.ndarray]:
    """Per-bearing and per-range factors of the background mean amplitude (mean 1 over the image)."""
    ss = p.session
    nb = len(g.bearings)
    u = (np.arange(nb) + 0.5) / nb * 2 - 1
    lp = ss.curvature * (u ** 2 - 1 / 3)
    for k, (a, ph) in enumerate(ss.fourier, start=1):
        lp = lp + a * np.cos(k * math.pi * (u + 1) / 2 + ph)
    prof = np.exp(lp)
    r = g.ranges
    rng_f = (r / 45.0) ** ss.tvg_exponent * (1 + ss.ring * np.exp(-(r - r[0]) / max(ss.ring_m, 1e-3)))
    prof = prof / prof.mean()
    rng_f = rng_f / rng_f.mean()
    return prof.astype(np.float32), rng_f.astype(np.float32)


def noise_field(rng, shape, ss):
    """Unit-mean amplitude noise and its coefficient of variation."""
    n = shape[0] * shape[1]
    if ss.noise == "gaussian":
        u = rng.standard_normal(n, dtype=np.float32).reshape(shape)
        u *= ss.noise_cv
        u += 1.0
        np.maximum(u, 0.0, out=u)
        return u, float(ss.noise_cv)
    U = rng.standard_exponential(n, dtype=np.float32).reshape(shape)
    np.sqrt(U, out=U)
    U *= 1.0 / _RAYLEIGH_MEAN
    if ss.noise == "rayleigh":
        return U, _RAYLEIGH_CV
    if ss.noise != "k":
        raise ValueError(f"unknown noise model {ss.noise!r}")
    import cv2
    nu = max(float(ss.k_shape), 0.3)
    lo = rng.gamma(nu, 1.0 / nu, size=(max(2, shape[0] // 6), max(2, shape[1] // 6))).astype(np.float32)
    tex = cv2.resize(np.sqrt(lo), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    m = math.exp(math.lgamma(nu + 0.5) - math.lgamma(nu)) / math.sqrt(nu)
    U *= tex
    U *= 1.0 / m
    cv = math.sqrt(max((4 / math.pi) / (m * m) - 1.0, 1e-6))
    return U, cv


# --------------------------------------------------------------------------- the bed
def _roughness(rng, o):
    """An obstacle's surface roughness: a lattice of Gaussian values, 0.4-1.2 m apart, over its
    footprint (sampled bilinearly by :func:`_shape_height`). Random, not periodic: a product of
    sines here drew a checkerboard on every rock and wall face, a spatial frequency no rock has,
    which the modem's periodicity detector then saw."""
    cell = float(rng.uniform(0.4, 1.2))
    n = int(math.ceil(2 * max(o.size_m, o.width_m) / cell)) + 4
    return rng.standard_normal((n, n)).astype(np.float32), cell


def _lattice(lat, cell, uu, vv):
    """Bilinear samples of the lattice ``lat`` (spacing ``cell``, centred on the origin) at ``uu, vv``."""
    n = lat.shape[0]
    gu = np.clip(uu / cell + (n - 1) / 2, 0, n - 1.001)
    gv = np.clip(vv / cell + (n - 1) / 2, 0, n - 1.001)
    i = gu.astype(np.int64)
    j = gv.astype(np.int64)
    fu = gu - i
    fv = gv - j
    return ((lat[i, j] * (1 - fu) + lat[i + 1, j] * fu) * (1 - fv)
            + (lat[i, j + 1] * (1 - fu) + lat[i + 1, j + 1] * fu) * fv)


def _shape_height(o, xs, ys, ph):
    """Height above the bed of an obstacle on the bed at horizontal points ``xs, ys``; ``ph`` its
    :func:`_roughness`."""
    cy, sy = math.cos(math.radians(o.yaw_deg)), math.sin(math.radians(o.yaw_deg))
    dx, dy = xs - o.x_m, ys - o.y_m
    uu = dx * cy + dy * sy
    vv = -dx * sy + dy * cy
    a, b = o.size_m / 2, max(o.width_m / 2, 0.1)
    rough = 1 + 0.12 * np.clip(_lattice(ph[0], ph[1], uu, vv), -2.5, 2.5)
    if o.kind == "rock":
        q = 1 - (uu / a) ** 2 - (vv / b) ** 2
        hz = o.height_m * np.sqrt(np.clip(q, 0, None)) * rough
    elif o.kind == "wall":
        along = np.clip((a - np.abs(uu)) / max(0.5, 0.1 * a), 0, 1)
        q = np.clip(1 - (vv / b) ** 2, 0, None)
        hz = o.height_m * q ** 0.25 * along * rough
    else:
        hz = np.where((np.abs(uu) <= a) & (np.abs(vv) <= b), o.height_m, 0.0)
    return hz.astype(np.float32)


def _bed_textures(rng, p: FLSSimParams, g, j0):
    """Reflectivity and relief of the bed over bins ``j0:`` (polar; our texture model)."""
    nb, nw = len(g.bearings), len(g.ranges) - j0
    shape = (nb, nw)
    refl = _smooth_noise(rng, shape, rng.uniform(12, 60))
    refl *= p.patchiness
    refl -= p.patchiness ** 2 / 2
    np.exp(refl, out=refl)
    if p.ripple > 0:
        # sand ripples: straight, parallel crests on the bed (any heading), so in the polar frame a
        # crest's range changes with bearing (r = d / cos(b - heading)); rings of one range on every
        # bearing would be a pattern no bed makes
        rr = g.ranges[j0:].astype(np.float64)
        head = rng.uniform(0.0, math.pi)
        proj = np.cos(np.asarray(g.bearings, np.float64) - head)[:, None] * rr[None, :]
        refl *= (1 + p.ripple * np.sin(2 * math.pi * proj / p.ripple_m + rng.uniform(0, 6.3))).astype(np.float32)
    relief = None
    if p.relief_m >= 0.08:
        relief = _smooth_noise(rng, shape, rng.uniform(15, 50))
        relief *= np.float32(p.relief_m * 0.8)
        relief += np.float32(0.45 * p.relief_m) * _smooth_noise(rng, shape, rng.uniform(10, 20))
    return refl, relief


def ground_layer(rng, p: FLSSimParams, g: _Geom):
    """Bed echo power (relative to the mean background power) over bins ``j0:``, the obstacle ids
    of its cells, and the running minimum elevation the mid-water shadows need."""
    h = p.altitude_m
    r = g.ranges
    nb = len(g.bearings)
    bed_obs = [(k, o) for k, o in enumerate(p.obstacles, start=1) if o.on_bed]
    emax = 3 * p.relief_m + max([o.height_m * 1.15 for _, o in bed_obs], default=0.0)
    j0 = max(0, int(np.searchsorted(r, max(0.0, h - emax) * 0.98)) - 1)
    refl, relief = _bed_textures(rng, p, g, j0)
    rw = r[j0:].astype(np.float32)[None, :]
    heff = np.float32(h) if relief is None else (np.float32(h) - relief)
    ids = None
    wins = []
    if bed_obs:
        if relief is None:
            heff = np.full((nb, rw.shape[1]), h, np.float32)
        ids = np.zeros((nb, rw.shape[1]), np.uint16)
        for k, o in bed_obs:
            dist = math.hypot(o.x_m, o.y_m)
            ext = 0.6 * math.hypot(o.size_m, o.width_m) + 0.3
            phi = math.atan2(o.y_m, o.x_m)
            da = math.asin(min(1.0, ext / max(dist, 1e-6))) if dist > ext else math.pi
            i0 = max(0, int((phi - da - g.bearings[0]) / g.dphi)); i1 = min(nb, int((phi + da - g.bearings[0]) / g.dphi) + 2)
            rlo = math.hypot(max(0.0, dist - ext), max(0.0, h - o.height_m * 1.2 - 3 * p.relief_m))
            rhi = math.hypot(dist + ext, h + 3 * p.relief_m)
            c0 = max(0, int((rlo - r[0]) / g.dr) - 1 - j0); c1 = min(rw.shape[1], int((rhi - r[0]) / g.dr) + 2 - j0)
            if i1 <= i0 or c1 <= c0:
                continue
            ph = _roughness(rng, o)
            rr = rw[:, c0:c1]
            base = heff[i0:i1, c0:c1].copy()
            cb = np.cos(g.bearings[i0:i1]).astype(np.float32)[:, None]
            sb = np.sin(g.bearings[i0:i1]).astype(np.float32)[:, None]
            he = base
            for _ in range(3):
                rho = np.sqrt(np.maximum(rr * rr - he * he, 0.0))
                hz = _shape_height(o, rho * cb, rho * sb, ph)
                he = base - hz
            heff[i0:i1, c0:c1] = he
            on = hz > max(0.08, 0.1 * o.height_m)
            ids[i0:i1, c0:c1][on] = k
            refl[i0:i1, c0:c1][on] *= o.strength
            wins.append((k, (i0, i1, c0, c1)))
    c = heff / (rw * g.Rm32)
    np.clip(c, -1.0, 1.0, out=c)
    np.arccos(c, out=c)
    np.subtract(g.delta32, c, out=c)
    cm = np.minimum.accumulate(c, axis=1)
    E = np.zeros_like(cm)
    E[:, 1:] = g.energy(cm[:, :-1], cm[:, 1:])
    # normalisation: the flat bed's peak on the centre beam
    ic = nb // 2
    rfac = ((r / 30.0) ** p.ground_range_exp).astype(np.float32)
    cc = np.minimum.accumulate(g.psi_of(ic, r, h)).astype(np.float32)
    Ec = np.concatenate([[0.0], g.energy(cc[:-1], cc[1:])])
    Ec = Ec * np.clip(h / r, 0, 1)                 # Lambert: the echo's own sin(grazing)
    ref = float(np.max(Ec * rfac)) or 1.0
    P = E
    P *= refl
    k = ((10 ** (p.ground_snr_db / 10) / ref) * rfac[j0:] / rw[0]).astype(np.float32)[None, :]
    if np.ndim(heff) == 2:
        P *= heff
        P *= k
        np.maximum(P, 0, out=P)
    else:
        P *= k * heff
    return j0, P, ids, cm, wins


def midwater_layer(rng, p: FLSSimParams, g: _Geom, j0, Pg, cm, nb, nr):
    """Mid-water bodies and kelp: echo power and ids in place in full-size arrays; their shadows
    taken out of the bed's power ``Pg`` (bins ``j0:``)."""
    h = p.altitude_m
    out = []
    Fmain = float(g.F(np.array([g.half]))[0] - g.F(np.array([-g.half]))[0])
    for k, o in enumerate(p.obstacles, start=1):
        if o.on_bed:
            continue
        dist = math.hypot(o.x_m, o.y_m)
        dz = h - o.z_m
        ro = math.hypot(dist, dz)
        phi = math.atan2(o.y_m, o.x_m)
        i = int(round((phi - g.bearings[0]) / g.dphi))
        if not (0 <= i < nb) or ro >= g.ranges[-1]:
            continue
        psi_o = float(g.psi_of(i, np.array([ro]), dz)[0])
        dpsi = max(o.height_m / 2 / ro, 0.002)
        lo, hi = psi_o - dpsi, psi_o + dpsi
        w = float(g.F(np.array([hi]))[0] - g.F(np.array([lo]))[0]) / min(Fmain, 2 * dpsi)
        w = min(w, 1.0)
        a = max(o.size_m / 2 / ro, g.dphi * 0.6)
        depth_r = max(o.width_m, 0.3) if o.kind == "midwater" else max(o.width_m, abs(
            math.hypot(dist, h) - math.hypot(dist, h - o.height_m)) * 0.5)
        i0 = max(0, int((phi - a - g.bearings[0]) / g.dphi)); i1 = min(nb, int((phi + a - g.bearings[0]) / g.dphi) + 2)
        rf = ro - 0.3 * depth_r
        b0 = max(0, int((rf - g.ranges[0]) / g.dr)); b1 = min(nr, int((rf + depth_r - g.ranges[0]) / g.dr) + 2)
        if i1 <= i0 or b1 <= b0:
            continue
        bb = (g.bearings[i0:i1, None] - phi) / a
        rr = g.ranges[None, b0:b1]
        front = rf + 0.3 * depth_r * (1 - np.clip(bb ** 2, 0, 1))  # rounded front face
        inside = (np.abs(bb) <= 1) & (rr >= front - g.dr) & (rr <= rf + depth_r)
        prof = np.exp(-np.clip(rr - front, 0, None) / max(0.35 * depth_r, g.dr))
        tex = np.exp(0.5 * rng.standard_normal(inside.shape) - 0.125) if o.kind == "kelp" else \
            np.exp(0.25 * rng.standard_normal(inside.shape) - 0.03)
        val = (o.strength * w * prof * tex * inside).astype(np.float32)
        out.append((k, (i0, i1, b0, b1), val))
        # the shadow: elevations lo..hi blocked beyond the body's back
        sb = max(b1 - 1, j0 + 1)
        if sb < nr and (1 - o.transmission) > 0:
            c = cm[i0:i1, sb - j0:]
            cp = cm[i0:i1, sb - j0 - 1:-1]
            top, bot = np.minimum(cp, hi), np.maximum(c, lo)
            blocked = np.where(top > bot, g.energy(top, np.minimum(bot, top)), 0.0)
            Fd = g.energy(cp, c)
            frac = np.where(Fd > 1e-12, blocked / np.maximum(Fd, 1e-12), 0.0)
            Pg[i0:i1, sb - j0:] *= (1 - (1 - o.transmission) * np.clip(frac, 0, 1)).astype(np.float32)
    return out


def surface_layer(rng, p: FLSSimParams, g: _Geom, nb, nr):
    """The water surface's echo power (shallow water only), or None."""
    import cv2
    d = p.water_depth_m - p.altitude_m
    r = g.ranges
    if d <= 0 or p.water_depth_m > 12:
        return None
    ic = nb // 2
    if float(g.psi_of(ic, np.array([r[-1]]), -d)[0]) < -(g.half + math.radians(8)):
        return None
    j0 = int(np.searchsorted(r, d))
    if j0 >= nr - 2:
        return None
    rw = r[j0:]
    c = np.clip(-d / (rw[None, :] * g.Rm[:, None]), -1, 1)
    psi = (g.delta[:, None] - np.arccos(c)).astype(np.float32)
    cmx = np.maximum.accumulate(psi, axis=1)
    E = np.zeros_like(cmx)
    E[:, 1:] = g.energy(cmx[:, 1:], cmx[:, :-1])
    m = float(E.max())
    if m <= 0:
        return None
    tex = np.exp(0.6 * _smooth_noise(rng, E.shape, 12) - 0.18)
    P = np.zeros((nb, nr), np.float32)
    P[:, j0:] = E * (10 ** (p.surface_snr_db / 10) / m) * tex
    return cv2.GaussianBlur(P, (0, 0), 1.2)


# --------------------------------------------------------------------------- interference
def modem_layer(rng, mp: ModemParams, nb, nr, prof):
    """Amplitude of modem interference (over the mean background amplitude) and its region."""
    nrow = max(1, int(round(mp.coverage_beams * nb)))
    ncol = max(1, int(round(mp.coverage_bins * nr)))
    b0 = nb - nrow if mp.at_bottom else int(rng.integers(0, nb - nrow + 1))
    c0 = nr - ncol
    ch, cw = max(1, int(mp.cell[0])), max(1, int(mp.cell[1]))
    gi = np.arange(-(-nrow // ch))[:, None] * ch
    gj = np.arange(-(-ncol // cw))[None, :] * cw
    t = math.tan(math.radians(mp.slope_deg))
    s = (gi + b0) - t * (gj + c0) + rng.uniform(0, mp.period_px)
    on = np.mod(s, mp.period_px) < mp.duty * mp.period_px
    lev = mp.level * (1 - mp.level_spread * rng.random(on.shape)) * (rng.random(on.shape) > 0.15)
    cells = (on * lev).astype(np.float32)
    A = np.repeat(np.repeat(cells, ch, 0), cw, 1)[:nrow, :ncol]
    u = np.linspace(0, 1, nrow, dtype=np.float32)
    taper = 1 + mp.bearing_taper * np.sin(2 * math.pi * (u + rng.uniform(0, 1)))
    A = A * (taper * prof[b0:b0 + nrow])[:, None]
    return A.astype(np.float32), (b0, b0 + nrow, c0, nr)


def pulse_layer(rng, pp: PulseParams, nb, nr):
    """Amplitude of the digital pulse in its band (rows all, columns start..start+width)."""
    c0 = int(np.clip(pp.start_bin, 0, nr - 1))
    c1 = int(min(nr, c0 + max(1, pp.width_px)))
    nbits = -(-(c1 - c0) // max(1, pp.bit_px))
    code = (rng.random(nbits) < 0.5).astype(np.float32) * 0.7 + 0.3
    code = np.repeat(code, max(1, pp.bit_px))[:c1 - c0]
    env = np.full(nb, pp.middle, np.float32)
    if pp.top_rows > 0:
        n = min(nb, pp.top_rows)
        env[:n] = np.maximum(env[:n], np.linspace(1.0, 0.4, n))
    if pp.bottom_rows > 0:
        n = min(nb, pp.bottom_rows)
        env[nb - n:] = np.maximum(env[nb - n:], np.linspace(0.4, 1.0, n))
    nblk = -(-nb // max(1, pp.bit_rows))
    blk = np.repeat(0.6 + 0.4 * rng.random(nblk), max(1, pp.bit_rows))[:nb].astype(np.float32)
    A = (pp.level * (env * blk)[:, None] * code[None, :]).astype(np.float32)
    return A, (c0, c1)


# --------------------------------------------------------------------------- truth
def obstacle_contrast(A0: np.ndarray, labels: np.ndarray, ids: np.ndarray, cv: float,
                      margin: tuple = (6, 12), peak_q: float = 90.0, saturation: Optional[float] = None) -> dict:
    """Per obstacle id on ``ids``, how far its echo stands out from its surroundings, in the
    surroundings' own standard deviations: ``(a - L) / sqrt((L cv)^2 + T^2)``, ``a`` the ``peak_q``
    percentile of the noise-free amplitude ``A0`` over the obstacle's labelled cells, ``L`` the
    median of ``A0`` over the cells within ``margin`` (beams, bins) of its bounding box that belong
    to no obstacle and are not interference (the ground, background or surface it is seen
    against), ``L cv`` the rendered speckle's sigma there and ``T`` the surroundings' texture (the
    robust sigma, 1.4826 MAD, of ``A0`` over the same cells: a patchy bed hides what a smooth one
    shows).

    ``saturation`` (optional; ours, the eighteenth session): the noise-free amplitude the display
    shows at its top count (:func:`display_saturation`). Amplitudes are capped there before the
    contrast is taken, as the display caps them: an obstacle as saturated as the bed around it
    stands out by nothing on the frame the chain sees (the second simulator's contrast,
    :func:`sonarkit.sim.seabed.obstacle_contrast`, has had the display's clipping in it). Without
    it the amplitudes are taken as they are.

    This is the truth's detectability (the labels only ask that an obstacle's cells rise above the
    *background*, so an echo no brighter than the bed it lies on is labelled): an evaluation can
    filter on it, and report the unfiltered figure beside it."""
    out = {}
    if ids is None or not ids.any() or cv <= 0:
        return out
    nb, nr = ids.shape
    rows, cols = np.nonzero(ids)
    k = ids[rows, cols].astype(np.int64)
    order = np.argsort(k, kind="stable")
    ks, rs, cs = k[order], rows[order], cols[order]
    uniq, starts = np.unique(ks, return_index=True)
    ends = np.append(starts[1:], len(ks))
    mb, mr = int(margin[0]), int(margin[1])
    if saturation is not None:
        A0 = np.minimum(A0, saturation)                # as the display caps it
    for kk, a, b in zip(uniq, starts, ends):
        r_, c_ = rs[a:b], cs[a:b]
        i0, i1 = max(0, int(r_.min()) - mb), min(nb, int(r_.max()) + 1 + mb)
        j0, j1 = max(0, int(c_.min()) - mr), min(nr, int(c_.max()) + 1 + mr)
        win = A0[i0:i1, j0:j1]
        lab = labels[i0:i1, j0:j1]
        sur = (ids[i0:i1, j0:j1] == 0) & ((lab == 1) | (lab == 4))
        if not sur.any():
            continue
        v = win[sur]
        L = float(np.median(v))
        if L <= 0:
            continue
        T = 1.4826 * float(np.median(np.abs(v - L)))
        pk = float(np.percentile(A0[r_, c_], peak_q))
        out[int(kk)] = (pk - L) / math.sqrt((L * cv) ** 2 + T ** 2)
    return out


def display_counts(A: np.ndarray, ss, gain: float) -> np.ndarray:
    """The display of amplitudes ``A`` (float32, changed in place and returned): linear, ``A
    bg_level gain``; log, ``20 db_scale log10(A) + bg_level + 25 + 20 db_scale log10(gain)``;
    clipped to 1..255 and rounded. ``ss``: the session's settings."""
    if ss.display == "log":
        np.maximum(A, 1e-4, out=A)
        np.log10(A, out=A)
        A *= 20 * ss.db_scale
        A += ss.bg_level + 25 + 20 * ss.db_scale * math.log10(gain)
    else:
        A *= ss.bg_level * gain
    np.clip(A, 1, 255, out=A)
    np.rint(A, out=A)
    return A


def display_saturation(ss, gain: float) -> float:
    """The noise-free amplitude that :func:`display_counts` maps to its top count (255): linear,
    ``255 / (bg_level gain)``; log, where ``20 db_scale log10(a) + bg_level + 25 + 20 db_scale
    log10(gain)`` reaches 255. ``ss``: the session's settings (``display``, ``bg_level``,
    ``db_scale``). Settings that map no amplitude to 255 (a scale or gain of 0 or less): ``inf``,
    no cap."""
    if ss.display == "log":
        if not (ss.db_scale > 0 and gain > 0):
            return math.inf
        return float(10.0 ** ((255.0 - ss.bg_level - 25.0) / (20.0 * ss.db_scale)) / gain)
    if not ss.bg_level * gain > 0:
        return math.inf
    return float(255.0 / (ss.bg_level * gain))


def pulse_contrast(Ap: np.ndarray, A0_band: np.ndarray, cv: float, pp: PulseParams,
                   saturation: Optional[float] = None) -> dict:
    """How far the pulse stands out, per part of its band (``"top"`` / ``"bottom"``: the bearings
    it fills there; None where it fills none): the median over the part's cells of ``Ap / (A0
    cv)``, the pulse's amplitude in speckle sigmas of what it is seen against (``A0_band``: the
    noise-free amplitude of the background, bed, bodies and surface in the band's bins; the modem,
    when there is one, is left out), and ``"max"`` the stronger part's.

    ``saturation`` (optional; the eighteenth session, as :func:`obstacle_contrast`): the amplitude
    the display shows at its top count; the pulse then counts by what it adds under it,
    ``min(A0 + Ap, saturation) - min(A0, saturation)`` (nothing on a bed already saturated).

    The labels ask only that a pulse cell rise a few sigmas over what is there, so a code that
    barely lifts a bright bed is still a labelled pulse: an evaluation can report its detection
    by this contrast beside the unfiltered figure."""
    nb = Ap.shape[0]
    out = {"top": None, "bottom": None}
    if cv <= 0 or Ap.size == 0:
        out["max"] = None
        return out
    for part, n in (("top", pp.top_rows), ("bottom", pp.bottom_rows)):
        n = min(nb, int(n))
        if n <= 0:
            continue
        rows = slice(0, n) if part == "top" else slice(nb - n, nb)
        base = np.maximum(A0_band[rows], 1e-12) * cv
        add = Ap[rows] if saturation is None else \
            np.minimum(A0_band[rows] + Ap[rows], saturation) - np.minimum(A0_band[rows], saturation)
        out[part] = float(np.median(add / base))
    vals = [v for v in (out["top"], out["bottom"]) if v is not None]
    out["max"] = max(vals) if vals else None
    return out


# --------------------------------------------------------------------------- the frame
def render(rng: np.random.Generator, p: FLSSimParams):
    """``(polar counts float32, labels uint8, obstacle ids uint16, info dict)``."""
    import cv2
    s = p.sensor
    nb, nr = s.n_beams, s.n_bins
    g = _Geom(p)
    ss = p.session
    prof, rfac = background_mean(p, g)
    P = np.multiply.outer(prof * prof, rfac * rfac).astype(np.float32)   # background power
    Pbg = P.copy() if p.kind == "scene" else P
    info = {"onset_m": g.onset(p.altitude_m), "surface": False}
    ids = None
    ratio = None
    jr = nr
    if p.kind == "scene":
        j0, Pg, gids, cm, bed_wins = ground_layer(rng, p, g)
        mw = midwater_layer(rng, p, g, j0, Pg, cm, nb, nr)
        Ps = surface_layer(rng, p, g, nb, nr)
        P[:, j0:] += Pg
        jr = j0
        if Ps is not None:
            info["surface"] = True
            P += Ps
            jr = 0
        for _, (i0, i1, b0, b1), val in mw:
            P[i0:i1, b0:b1] += val
            jr = min(jr, b0)
        ratio = P[:, jr:] / Pbg[:, jr:]
        ratio -= 1.0                                 # echo power over the background's
        if bed_wins or mw:
            ids = np.zeros((nb, nr), np.uint16)
    np.sqrt(P, out=P)                               # noise-free amplitude
    # the noise-free amplitude, kept for the truth's contrasts (the obstacles', the pulse's)
    A0 = P.copy() if ids is not None or (p.kind == "scene" and p.pulse is not None) else None
    saturation = display_saturation(ss, p.gain)      # the truth's contrasts are taken through the display
    u, cv = noise_field(rng, (nb, nr), ss)
    A = P
    A *= u
    cv_eff = cv
    if ss.psf_sigma > 0:
        k1 = cv2.getGaussianKernel(5, ss.psf_sigma)
        cv_eff = cv * float(np.sum(k1 ** 2))
    q = np.float32((1 + p.label_sigma * cv_eff) ** 2 - 1)
    labels = np.ones((nb, nr), np.uint8)
    best = None
    visible = None
    if ratio is not None:
        # the ground as it shows on the frame smoothed as the chain smooths it (5 x 5 Gaussian):
        # the speckle's sigma there is the blur's (the sensor's and the smoothing's) share of it
        kc = np.convolve(cv2.getGaussianKernel(5, 0).ravel(),
                         cv2.getGaussianKernel(5, ss.psf_sigma).ravel() if ss.psf_sigma > 0 else np.ones(1))
        q_s = np.float32((1 + p.label_sigma * cv * float(np.sum(kc ** 2))) ** 2 - 1)
        visible = np.zeros((nb, nr), np.bool_)
        visible[:, jr:] = ratio >= q_s
        lab = labels[:, jr:]
        np.copyto(lab, np.uint8(4), where=ratio >= q)
        for k, (i0, i1, c0, c1) in bed_wins:
            a0, a1 = c0 + j0, c1 + j0                 # absolute bins
            w = (gids[i0:i1, c0:c1] == k) & (ratio[i0:i1, a0 - jr:a1 - jr] >= q)
            np.copyto(lab[i0:i1, a0 - jr:a1 - jr], np.uint8(5), where=w)
            np.copyto(ids[i0:i1, a0:a1], np.uint16(k), where=w)
        for k, (i0, i1, b0, b1), val in mw:
            pb = Pbg[i0:i1, b0:b1]
            w = (val >= q * pb) & (val >= 0.5 * ratio[i0:i1, b0 - jr:b1 - jr] * pb)
            np.copyto(labels[i0:i1, b0:b1], np.uint8(5), where=w)
            np.copyto(ids[i0:i1, b0:b1], np.uint16(k), where=w)
        if p.modem is not None or p.pulse is not None:
            best = np.zeros((nb, nr), np.float32)
            best[:, jr:] = ratio
            m_bg_amp = np.sqrt(Pbg)
    inter = []
    if p.kind == "scene" and p.modem is not None:
        Am, (b0, b1, c0, c1) = modem_layer(rng, p.modem, nb, nr, prof)
        A[b0:b1, c0:c1] += Am
        sl = (slice(b0, b1), slice(c0, c1))
        inter.append((2, (1 + Am / m_bg_amp[sl]) ** 2 - 1, sl))
    if p.kind == "scene" and p.pulse is not None:
        Ap, (c0, c1) = pulse_layer(rng, p.pulse, nb, nr)
        info["pulse_contrast"] = pulse_contrast(Ap, A0[:, c0:c1], cv_eff, p.pulse, saturation=saturation)
        A[:, c0:c1] += Ap
        sl = (slice(None), slice(c0, c1))
        inter.append((3, (1 + Ap / m_bg_amp[sl]) ** 2 - 1, sl))
    for code, rr, sl in inter:
        bsub = best[sl]
        w = rr > bsub
        w &= rr >= q
        np.copyto(labels[sl], np.uint8(code), where=w)
        np.copyto(bsub, rr, where=w)
        if ids is not None:
            np.copyto(ids[sl], np.uint16(0), where=w)
    info["contrast"] = obstacle_contrast(A0, labels, ids, cv_eff, saturation=saturation) if ids is not None else {}
    if ss.psf_sigma > 0:
        A = cv2.GaussianBlur(A, (5, 5), ss.psf_sigma)
    display_counts(A, ss, p.gain)
    if visible is not None:
        visible &= labels != 5                      # the obstacles' own cells are not ground
    info.update(cv=cv_eff, label_ratio=q, geom=g, ground_visible=visible)
    return A, labels, ids, info
