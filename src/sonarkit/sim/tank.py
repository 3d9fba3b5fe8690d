"""A second MSIS simulator, written apart from :mod:`sonarkit.sim.msis`, for cross-checks.

Issue 5 found the corner chain tuned to our own simulator: on tank scenes rendered by an
independent one it found 17 % of the corners. This module renders such scenes so that the
cross-check runs here on every change (``sonarkit eval msis-tanks``): a Ping360 in a rectangular
tank, one full turn, written as the byte stream a user would record (``device_data`` messages
at a gradian step) and read back through :mod:`sonarkit.io.ping360`. It shares no rendering code
with :mod:`sonarkit.sim.msis`, and it draws its physics differently on purpose:

* **beam**: each ping is the power sum of ``n_rays`` rays spread over the horizontal beam width
  (a Gaussian beam pattern, 2 degrees at -3 dB as the Ping360's), each cast against the tank's four
  walls (the nearest hit);
* **walls**: a material per wall: ``"rough"`` (Lambert's law, ``cos^2`` of the incidence angle,
  plus a diffuse floor) or ``"smooth"`` (``cos^n``, ``n`` from 6 to 20: seen only near normal
  incidence), a reflectivity per wall, and an echo that trails behind the wall face over a few
  centimetres (the pulse and the wall's roughness);
* **corner**: the dihedral's retro-reflection, a Gaussian spot of ``corner_m`` around each corner
  whose strength is ``glint`` times the strongest wall echo (0: absent);
* **tank**: walls bowed by up to 0.4 % of their length (a sagitta of 6 cm on 15 m), the floor met
  by the vertical beam (an echo from one range on on every bearing, in half the scenes) and a
  multipath ghost of every wall farther out (in half);
* **receiver**: spherical spreading partly compensated by a range gain (``tvg`` share of the
  40 log r), the head's gain in dB, speckle as exponential power on echoes and noise, a transmit
  ring over the first decimetres, and the Ping360's uncalibrated 8-bit counts (``counts_per_db``
  counts a dB above a noise floor of ``floor_counts`` counts; :func:`random_tank` draws 1-5 counts
  a dB, 2-5 before the sixteenth session of 2026-12-25 found the chain's smallest noise spread set
  in counts, which at one count a dB outgrew the noise's).

Angles as the Ping360 gives them: gradians from the head's ahead mark, clockwise seen from above;
the truth is in the sensor frame (x ahead, y starboard, metres), as the chain reports corners.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["TankScene", "backscatter", "random_tank", "render_tank", "tank_bytes", "tank_corners"]

SOUND_SPEED = 1500.0             # m/s, the Ping360 reader's default
#: a wall is seen where its noise-free echo stands this far over the noise floor (dB)
SEEN_DB = 10.0
#: a corner is detectable when both its walls are seen over at least this length (m)
SEEN_MIN_M = 0.5


@dataclass(frozen=True)
class TankScene:
    """One rectangular tank and the sonar in it.

    length_m, width_m: the tank's inside along its x and y axes (corner (0, 0) at the origin);
    sensor_xy: the head's position in the tank (m); heading_rad: the head's ahead mark from the
    tank's x axis (positive towards y, i.e. clockwise seen from above with y to the right);
    materials: per wall (y = 0, x = length, y = width, x = 0) ``"rough"`` or ``"smooth"``;
    exponents: per wall the smooth law's ``n``; reflectivity_db: per wall;
    glint: the corners' retro-reflection, a multiple of the strongest wall echo (0: absent);
    step_grad: the head's step (gradians); n_samples, range_m: the beam's samples and range;
    gain_db: the head's gain; tvg: the share of the two-way spreading the receiver makes up;
    counts_per_db, floor_counts: the 8-bit scale; snr_db: a normal-incidence wall echo at 1 m over
    the noise floor; trail_m: how far behind the face a wall echoes; beam_deg, n_rays: the beam
    width (-3 dB) and the rays cast over it; ring_db, ring_m: the transmit ring's level over the
    noise floor at the head, falling linearly in dB to the floor at ``ring_m``; floor_m, floor_db,
    floor_decay_m: the tank's floor met by the vertical beam's lower edge at ``floor_m`` (0: never),
    its echo ``floor_db`` over the noise there on every bearing, fading over ``floor_decay_m``;
    ghost_factor, ghost_db: a multipath copy of each wall echo at ``ghost_factor`` times its range
    (0: none), ``ghost_db`` relative to it; bows_m: per wall the sagitta of its bow (the arc through
    its corners; positive: its middle out of the tank, negative: into it).
    """

    length_m: float
    width_m: float
    sensor_xy: tuple
    heading_rad: float
    materials: tuple = ("rough", "rough", "rough", "rough")
    exponents: tuple = (10.0, 10.0, 10.0, 10.0)
    reflectivity_db: tuple = (0.0, 0.0, 0.0, 0.0)
    glint: float = 0.0
    corner_m: float = 0.08
    step_grad: int = 1
    n_samples: int = 600
    range_m: float = 20.0
    gain_db: float = 0.0
    tvg: float = 0.75
    counts_per_db: float = 3.0
    floor_counts: float = 12.0
    snr_db: float = 30.0
    trail_m: float = 0.05
    beam_deg: float = 2.0
    n_rays: int = 9
    ring_m: float = 0.4
    ring_db: float = 30.0
    floor_m: float = 0.0
    floor_db: float = 15.0
    floor_decay_m: float = 1.5
    ghost_factor: float = 0.0
    ghost_db: float = -10.0
    bows_m: tuple = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        if not (self.length_m > 0 and self.width_m > 0):
            raise ValueError("TankScene: the tank's sides must be positive")
        x, y = self.sensor_xy
        if not (0 < x < self.length_m and 0 < y < self.width_m):
            raise ValueError("TankScene: the sensor must be inside the tank")
        if self.step_grad < 1 or self.n_samples < 16 or self.range_m <= 0 or self.n_rays < 1:
            raise ValueError("TankScene: step >= 1 gradian, >= 16 samples, a positive range and >= 1 ray")


def _corners_world(sc: TankScene) -> np.ndarray:
    return np.array([[0.0, 0.0], [sc.length_m, 0.0], [sc.length_m, sc.width_m], [0.0, sc.width_m]])


def tank_corners(sc: TankScene, seen_m=None) -> list[dict]:
    """The four corners in the sensor frame (x ahead, y starboard, m) with their range, whether
    they lie within the beam's range (``in_range``; 95 % of it, so that the walls reach them) and,
    given ``seen_m`` (per wall, from :func:`render_tank`'s info), whether they are ``detectable``:
    in range and both their walls seen over at least ``SEEN_MIN_M``. Corner ``k`` joins walls
    ``k - 1`` and ``k`` (walls 0..3: y = 0, x = length, y = width, x = 0)."""
    from ..core.geometry import world_to_sensor

    out = []
    for k, (wx, wy) in enumerate(_corners_world(sc)):
        x, y = (float(v) for v in world_to_sensor(wx, wy, sc.sensor_xy[0], sc.sensor_xy[1], sc.heading_rad))
        r = math.hypot(x, y)
        d = {"id": k, "x": x, "y": y, "range_m": r, "in_range": r <= 0.95 * sc.range_m}
        if seen_m is not None:
            d["detectable"] = bool(d["in_range"] and min(seen_m[(k - 1) % 4], seen_m[k]) >= SEEN_MIN_M)
        out.append(d)
    return out


def _floor_echo(sc: TankScene, r):
    """The floor's echo over the noise (linear power ratio) at ranges ``r``: ``floor_db`` at
    ``floor_m``, fading over ``floor_decay_m``; 0 nearer, or with no floor."""
    r = np.asarray(r, dtype=float)
    if not sc.floor_m > 0:
        return np.zeros_like(r)
    return np.where(r >= sc.floor_m, 10 ** (sc.floor_db / 10)
                    * np.exp(-(r - sc.floor_m) / max(sc.floor_decay_m, 1e-3)), 0.0)


def backscatter(material, incidence, exponent=10.0):
    """A wall's backscattered power (1 at normal incidence) at ``incidence`` radians from its
    normal: ``"rough"`` ``0.9 cos^2 + 0.1 cos^0.5`` (Lambert's law and a diffuse floor),
    ``"smooth"`` ``cos^n`` with ``n = exponent``. Arrays broadcast."""
    c = np.cos(np.clip(np.asarray(incidence, dtype=float), 0.0, math.pi / 2))
    mat = np.asarray(material)
    bad = ~np.isin(mat, ("rough", "smooth"))
    if np.any(bad):
        raise ValueError(f"material must be rough or smooth, not {np.ravel(mat[bad])[0]!r}")
    return np.where(mat == "smooth", c ** np.asarray(exponent, dtype=float), 0.9 * c ** 2 + 0.1 * c ** 0.5)


def _cast(sc: TankScene, ang: np.ndarray):
    """Per world ray angle: the range to the nearest wall, the wall's index and the incidence angle
    (radians from the wall's normal), and the hit point's distance to the nearest corner."""
    ang = np.asarray(ang, dtype=float)
    x0, y0 = sc.sensor_xy
    dx, dy = np.cos(ang), np.sin(ang)
    L, W = sc.length_m, sc.width_m
    big = np.full(ang.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.stack([np.where(dy < 0, -y0 / dy, big),            # wall 0: y = 0
                      np.where(dx > 0, (L - x0) / dx, big),       # wall 1: x = L
                      np.where(dy > 0, (W - y0) / dy, big),       # wall 2: y = W
                      np.where(dx < 0, -x0 / dx, big)])           # wall 3: x = 0
    wall = np.argmin(t, axis=0)
    r = np.take_along_axis(t, wall[None], 0)[0]
    normal_cos = np.where(wall % 2 == 0, np.abs(dy), np.abs(dx))
    cw = _corners_world(sc)
    for w, sag in enumerate(sc.bows_m):
        # a bowed wall: the arc through its two corners whose middle stands sag out of the tank
        sel = wall == w
        if sag == 0 or not sel.any():
            continue
        a, b = cw[w], cw[(w + 1) % 4]
        mid, h = (a + b) / 2, float(np.hypot(*(b - a))) / 2
        out = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])[w]      # away from the inside
        rs = (h * h + sag * sag) / (2 * sag)                                        # signed radius
        c = mid + (sag - rs) * out
        px, py = x0 - c[0], y0 - c[1]
        bq = dx[sel] * px + dy[sel] * py
        disc = np.maximum(bq * bq - (px * px + py * py - rs * rs), 0.0)
        roots = np.stack([-bq - np.sqrt(disc), -bq + np.sqrt(disc)])
        pick = np.take_along_axis(roots, np.argmin(np.abs(roots - r[sel][None]), axis=0)[None], 0)[0]
        r[sel] = np.where(pick > 0, pick, r[sel])
        nx, ny = x0 + r[sel] * dx[sel] - c[0], y0 + r[sel] * dy[sel] - c[1]
        normal_cos[sel] = np.abs(dx[sel] * nx + dy[sel] * ny) / np.maximum(np.hypot(nx, ny), 1e-12)
    inc = np.arccos(np.clip(normal_cos, 0.0, 1.0))
    hx, hy = x0 + r * dx, y0 + r * dy
    shp = (4,) + (1,) * ang.ndim
    dc = np.min(np.hypot(hx[None] - cw[:, 0].reshape(shp), hy[None] - cw[:, 1].reshape(shp)), axis=0)
    return r, wall, inc, dc


def render_tank(sc: TankScene, rng: np.random.Generator, info: bool = False):
    """``(angles_grad, counts)``: the head angles of one full turn (``0, step, ...``) and the 8-bit
    samples of each ping, ``(n_pings, n_samples)`` uint8; with ``info``, also a dict with per wall
    ``seen_m``: the length of wall whose noise-free echo (glint aside) stands at least
    ``SEEN_DB`` over its background (the noise, and the floor's echo at its range) in some ping
    (see :func:`tank_corners`)."""
    angles = np.arange(0, 400, int(sc.step_grad))
    n = int(sc.n_samples)
    res = sc.range_m / n
    rb = (np.arange(n) + 0.5) * res                      # bin centres, as the reader gives them
    sig = math.radians(sc.beam_deg) / (2 * math.sqrt(2 * math.log(2)))
    offs = np.linspace(-2 * sig, 2 * sig, sc.n_rays) if sc.n_rays > 1 else np.zeros(1)
    wts = np.exp(-0.5 * (offs / sig) ** 2) if sc.n_rays > 1 else np.ones(1)
    wts = wts / wts.sum()
    bear = angles * math.pi / 200.0                       # clockwise from ahead
    ang = sc.heading_rad + bear[:, None] + offs[None, :]
    r, wall, inc, dc = _cast(sc, ang)
    mats = np.asarray(sc.materials)
    expo = np.asarray(sc.exponents, float)
    refl = 10 ** (np.asarray(sc.reflectivity_db, float) / 10)
    law = backscatter(mats[wall], inc, expo[wall])
    p_face = refl[wall] * law * wts[None, :]
    # the corner's retro-reflection: a spot around each corner, a multiple of the strongest face echo
    peak = float(refl.max())
    p_glint = sc.glint * peak * np.exp(-0.5 * (dc / max(sc.corner_m, 1e-3)) ** 2) * wts[None, :]
    P = np.zeros((len(angles), n))
    trail = max(sc.trail_m, res)
    spread_all = 10 ** (-(1 - sc.tvg) * 40 * np.log10(np.maximum(r, 0.3)) / 10)
    face_snr = np.zeros((len(angles), 4))                 # per ping and wall: the face echo's power
    for w in range(4):
        face_snr[:, w] = np.sum(np.where(wall == w, p_face * spread_all, 0.0), axis=1)
    # over the background the wall is seen against: the noise, and the floor's echo at its range
    bg = 10 ** (-sc.snr_db / 10) * (1 + _floor_echo(sc, r[:, len(offs) // 2]))
    face_db = 10 * np.log10((face_snr + 1e-30) / bg[:, None])
    for k in range(len(offs)):
        rk = r[:, k]
        j0 = np.floor(rk / res).astype(int)
        ok = (j0 >= 0) & (j0 < n)
        if not ok.any():
            continue
        amp = (p_face[:, k] + p_glint[:, k]) * spread_all[:, k]
        # the echo from the face out over the trail (a pulse and a rough face), exponential
        for d in range(0, int(math.ceil(4 * trail / res)) + 1):
            jj = j0 + d
            m = ok & (jj < n)
            P[np.nonzero(m)[0], jj[m]] += amp[m] * math.exp(-d * res / trail)
    if sc.ghost_factor > 0:
        # a multipath ghost of every wall echo, farther by the factor, weaker by ghost_db
        rs = np.clip(np.floor(np.arange(n) / sc.ghost_factor).astype(int), 0, n - 1)
        P += 10 ** (sc.ghost_db / 10) * np.where(np.arange(n) / sc.ghost_factor < n, P[:, rs], 0.0)
    # the floor met by the vertical beam: from floor_m on every bearing, fading with range
    P += 10 ** (-sc.snr_db / 10) * _floor_echo(sc, rb)[None, :]
    # receiver: speckle, the noise floor, a transmit ring, the head's gain, 8-bit counts
    P *= rng.exponential(1.0, P.shape)
    noise = 10 ** (-sc.snr_db / 10) * rng.exponential(1.0, P.shape)
    ring = 10 ** ((sc.ring_db * np.clip(1 - rb / max(sc.ring_m, 1e-3), 0, 1) - sc.snr_db) / 10)[None, :]
    tot = P + noise + ring * rng.exponential(1.0, P.shape)
    db = 10 * np.log10(tot + 1e-30) + sc.snr_db + sc.gain_db     # the noise floor near 0 dB
    counts = np.clip(np.rint(sc.floor_counts + sc.counts_per_db * db), 0, 255).astype(np.uint8)
    if not info:
        return angles, counts
    # per wall, the stretch of it seen: the hit points (central ray) of the pings where it stands out
    x0, y0 = sc.sensor_xy
    mid = len(offs) // 2
    hx = x0 + r[:, mid] * np.cos(ang[:, mid])
    hy = y0 + r[:, mid] * np.sin(ang[:, mid])
    seen = []
    for w in range(4):
        sel = (face_db[:, w] >= SEEN_DB) & (wall[:, mid] == w) & (r[:, mid] <= sc.range_m)
        along = hx[sel] if w % 2 == 0 else hy[sel]
        seen.append(float(along.max() - along.min()) if sel.sum() >= 2 else 0.0)
    return angles, counts, {"seen_m": seen, "face_db_max": [float(face_db[:, w].max()) for w in range(4)]}


def tank_bytes(sc: TankScene, rng: np.random.Generator, info: bool = False):
    """The scene's one full turn as a Ping360 byte stream (``device_data`` messages); with
    ``info``, ``(bytes, info)`` (:func:`render_tank`'s info)."""
    from ..io.ping360 import SAMPLE_PERIOD_S, encode_device_data

    angles, counts, inf = render_tank(sc, rng, info=True)
    n = counts.shape[1]
    sp = max(1, int(round(2 * (sc.range_m / n) / (SOUND_SPEED * SAMPLE_PERIOD_S))))
    out = bytearray()
    for a, row in zip(angles, counts):
        out += encode_device_data(int(a), row.tobytes(), gain_setting=1, sample_period=sp,
                                  transmit_duration=max(5, int(8000 * sc.range_m / SOUND_SPEED)))
    return (bytes(out), inf) if info else bytes(out)


def random_tank(rng: np.random.Generator, material: str = "mixed", glint: str = "random",
                step_grad: int = 0, gain_db: float = math.nan) -> TankScene:
    """A random tank (4-15 m sides), a head at least 0.8 m from every wall at a random heading, and
    a random receiver. ``material``: ``"rough"``, ``"smooth"`` or ``"mixed"`` (a material per wall);
    ``glint``: ``"absent"``, ``"present"`` (0.5-2 times the strongest wall) or ``"random"``;
    ``step_grad``: 1 or 2 (0: either); ``gain_db``: NaN for -6..+6 dB at random."""
    L, W = rng.uniform(4, 15, 2)
    m = 0.8
    x, y = rng.uniform(m, L - m), rng.uniform(m, W - m)
    far = max(math.hypot(cx - x, cy - y) for cx, cy in ((0, 0), (L, 0), (L, W), (0, W)))
    range_m = float(min(50.0, math.ceil(far * 1.1 + 0.5)))
    if material == "mixed":
        mats = tuple(str(v) for v in rng.choice(["rough", "smooth"], 4))
    elif material in ("rough", "smooth"):
        mats = (material,) * 4
    else:
        raise ValueError(f"material must be rough, smooth or mixed, not {material!r}")
    if glint == "random":
        g = float(rng.choice([0.0, rng.uniform(0.5, 2.0)]))
    elif glint == "absent":
        g = 0.0
    elif glint == "present":
        g = float(rng.uniform(0.5, 2.0))
    else:
        raise ValueError(f"glint must be absent, present or random, not {glint!r}")
    return TankScene(length_m=float(L), width_m=float(W), sensor_xy=(float(x), float(y)),
                     heading_rad=float(rng.uniform(-math.pi, math.pi)), materials=mats,
                     exponents=tuple(float(v) for v in rng.uniform(6, 20, 4)),
                     reflectivity_db=tuple(float(v) for v in rng.uniform(-6, 0, 4)), glint=g,
                     step_grad=int(step_grad or rng.choice([1, 2])), n_samples=600, range_m=range_m,
                     gain_db=float(rng.uniform(-6, 6)) if math.isnan(gain_db) else float(gain_db),
                     tvg=float(rng.uniform(0.6, 1.0)), counts_per_db=float(rng.uniform(1.0, 5.0)),
                     floor_counts=float(rng.uniform(5, 30)), snr_db=float(rng.uniform(25, 40)),
                     trail_m=float(rng.uniform(0.02, 0.15)), ring_m=float(rng.uniform(0.3, 0.8)),
                     floor_m=float(rng.uniform(1.5, 6.0)) if rng.random() < 0.5 else 0.0,
                     floor_db=float(rng.uniform(8, 20)), floor_decay_m=float(rng.uniform(0.5, 3.0)),
                     ghost_factor=float(rng.uniform(1.15, 1.6)) if rng.random() < 0.5 else 0.0,
                     ghost_db=float(rng.uniform(-16, -6)),
                     bows_m=tuple(float(v) for v in rng.uniform(-1, 1, 4) * rng.uniform(0, 0.004) * np.array([L, W, L, W])))
