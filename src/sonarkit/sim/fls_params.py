"""Parameters of the forward-looking sonar simulator (:mod:`sonarkit.sim.fls`): the sites, the
sensor, the background ("session"), the scene of one frame, and :func:`draw_params`.

Source document: Masek, *Acoustic Image Models for Navigation with Forward-Looking Sonars*
(NPS thesis 2008, ``004_b3da63c0abbf7cb0.txt``, SPEC section E). Taken from it:

* the sensor (Sec. I.A.3, Table II): BlueView 450X, 95 degree horizontal swath, 1 x 15 degree
  beams, 90 m range set in all runs (Sec. III), polar image 461 x 1024 (we read it as 1024
  bearings by 461 range bins, a histogram "for every angle, 1024 histograms", Sec. III.A);
* the geometry (Sec. I.D, II.C): the sonar tilted 5 degrees down, the vehicle flying about
  1 degree nose down ("the ground appear[s] at 6 degrees under the most common conditions"); the
  ground "only ensonified 30 meters ahead" at the REMUS's low altitude;
* the four sites (Sec. III, Table III): Fisherman Flats (15 m, sandy with a 3 m rock outcrop),
  Lovers Cove (5 m, rocky, dense kelp forest, ground and water surface in frame), Shell Island /
  Panama City (20 m, flat small-grain sand), Silver Strand / San Diego (20 m, flat sand);
* the interference rates (Sec. II.B): modem in about 7 % of frames, pulse in about 1 %;
* the 8-bit intensities (Sec. III: 16-bit images converted to 8-bit) and a background threshold
  near 59 on average (Sec. II.C).

Our own choices (not in the document): every numeric range drawn by :func:`draw_params`
(altitudes, gains, noise models, echo strengths, obstacle kinds and sizes, interference levels),
the per-session background (one sonar and site share a background profile across frames, so that
a background model trained on object-free frames of a set applies to its scene frames), and the
echo model of :mod:`sonarkit.sim.fls_render`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

__all__ = ["Site", "SITES", "SITE_NAMES", "SensorParams", "SessionParams", "Obstacle", "ModemParams",
           "PulseParams", "FLSSimParams", "draw_session", "draw_params", "default_params"]


@dataclass(frozen=True)
class Site:
    """A sampling site of Table III (document Sec. III) and our rendering of its bottom type.

    ``depth_m`` the water depth (Table III); ``altitude_m`` the range of vehicle altitudes drawn
    (our choice); ``relief_m`` the rms height of the bed's roughness; ``patchiness`` the lognormal
    sigma of its reflectivity; ``ground_snr_db`` the range of the ground's peak echo over the
    mean background; ``outcrop_prob`` the chance of a rock outcrop (wall) in a frame;
    ``kelp`` the mean number of kelp stands; ``obstacles`` the mean number of other obstacles;
    ``ripple`` the amplitude of sand ripples in the reflectivity."""

    name: str
    code: str
    depth_m: float
    bottom: str
    altitude_m: tuple = (2.0, 8.0)
    relief_m: float = 0.05
    patchiness: float = 0.3
    ground_snr_db: tuple = (8.0, 18.0)
    outcrop_prob: float = 0.0
    kelp: float = 0.0
    obstacles: float = 0.8
    ripple: float = 0.15


SITES = {
    "fisherman_flats": Site("Fisherman Flats", "FF", 15.0, "sandy with a 3 m tall rock outcrop",
                            altitude_m=(2.0, 8.0), relief_m=0.04, patchiness=0.35,
                            ground_snr_db=(8.0, 18.0), outcrop_prob=0.6, obstacles=1.2),
    "lovers_cove": Site("Lovers Cove", "LC", 5.0, "rocky with dense kelp forest",
                        altitude_m=(1.0, 3.0), relief_m=0.2, patchiness=0.7, ground_snr_db=(8.0, 20.0),
                        outcrop_prob=0.2, kelp=5.0, obstacles=0.8, ripple=0.0),
    "shell_island": Site("Shell Island (Panama City)", "PC", 20.0, "flat small grain sand",
                         altitude_m=(2.0, 12.0), relief_m=0.03, patchiness=0.2, ground_snr_db=(7.0, 16.0),
                         obstacles=0.7, ripple=0.1),
    "silver_strand": Site("Silver Strand (San Diego)", "SD", 20.0, "flat sand", altitude_m=(2.0, 12.0),
                          relief_m=0.05, patchiness=0.3, ground_snr_db=(7.0, 17.0), obstacles=0.7,
                          ripple=0.2),
}
SITE_NAMES = tuple(SITES)
_ALIASES = {s.code.lower(): k for k, s in SITES.items()}
_ALIASES.update({"panama_city": "shell_island", "san_diego": "silver_strand"})


def site_key(name: str) -> str:
    k = str(name).strip().lower().replace(" ", "_").replace("-", "_")
    k = _ALIASES.get(k, k)
    if k not in SITES:
        raise ValueError(f"unknown site {name!r} (known: {', '.join(SITE_NAMES)} or FF, LC, PC, SD)")
    return k


@dataclass(frozen=True)
class SensorParams:
    """The sonar and its mounting. Defaults: the BlueView 450X of document Sec. I.A.3 / Table II
    (95 degree swath, 15 degree vertical beam, 90 m) and the 5 degree down tilt plus 1 degree
    pitch of Sec. II.C. ``range_min_m`` (1 m), ``roll_deg`` and ``sidelobe_db`` (the floor of
    the vertical beam pattern, which lets the water surface show in shallow water) are ours."""

    n_beams: int = 1024
    n_bins: int = 461
    fov_deg: float = 95.0
    range_min_m: float = 1.0
    range_max_m: float = 90.0
    vbeam_deg: float = 15.0
    tilt_deg: float = 5.0
    pitch_deg: float = 1.0
    roll_deg: float = 0.0
    sidelobe_db: float = -25.0

    @property
    def depression_deg(self) -> float:
        return self.tilt_deg + self.pitch_deg


@dataclass(frozen=True)
class SessionParams:
    """What one sonar at one site keeps from frame to frame: the background and the display.

    Background (document Sec. II.A: "the average intensity of the background noise varies by
    angle across the field of view"): mean amplitude ``exp(curvature (u^2 - 1/3) + sum_k a_k
    cos(k pi (u + 1) / 2 + p_k))`` across the normalised bearing ``u`` in [-1, 1] (``curvature``
    > 0: brighter edges, < 0: brighter centre; ``fourier`` the ``(a_k, p_k)``), times
    ``(r / 45 m) ** tvg_exponent`` (a TVG that does not quite flatten the range) and a near-range
    ring-down ``1 + ring exp(-(r - r_min) / ring_m)`` (transducer cross-talk, Sec. II). Noise:
    ``noise`` in ``"rayleigh"`` (speckle), ``"gaussian"`` (``1 + noise_cv N``) or ``"k"``
    (Rayleigh with a gamma texture of shape ``k_shape``: heavier tails). Display (Sec. III: 16-bit
    images converted to 8 bit): ``"linear"`` (the mean background at ``bg_level`` counts times the
    frame's gain) or ``"log"`` (``db_scale`` counts a dB, the mean background about ``bg_level +
    25`` counts), clipped to 1..255 and rounded (:func:`~sonarkit.sim.fls_render.display_counts`).
    ``psf_sigma`` > 0 blurs with a 5 x 5 Gaussian (the sonar's point spread; 0: off).
    All ranges of these values are our choices."""

    curvature: float = 0.3
    fourier: tuple = ()
    tvg_exponent: float = 0.0
    ring: float = 0.3
    ring_m: float = 2.0
    noise: str = "rayleigh"
    noise_cv: float = 0.25
    k_shape: float = 4.0
    display: str = "linear"
    bg_level: float = 25.0
    db_scale: float = 3.0
    psf_sigma: float = 0.0
    gain_jitter: float = 0.03


@dataclass(frozen=True)
class Obstacle:
    """One obstacle. ``kind``: ``"rock"`` (a dome on the bed), ``"wall"`` (a ridge: the rock
    outcrop of Fisherman Flats, Table III, or the "approaching rock wall" of Fig. 5 / 31),
    ``"debris"`` (a box on the bed), ``"midwater"`` (a body in the water column) or ``"kelp"``
    (a column from the bed to the surface, Lovers Cove). Position: ``x_m`` forward, ``y_m``
    starboard of the sonar (horizontal); ``size_m`` the horizontal extent (a wall's length),
    ``width_m`` its other horizontal extent, ``height_m`` the top above the bed (a midwater
    body: ``z_m`` its centre above the bed and ``height_m`` its vertical thickness);
    ``yaw_deg`` the orientation; ``strength`` its reflectivity over the bed's (rock, wall,
    debris) or its peak echo over the mean background, linear power (midwater, kelp);
    ``transmission`` the share of sound passing it (its shadow's depth)."""

    kind: str
    x_m: float
    y_m: float
    size_m: float
    width_m: float
    height_m: float
    z_m: float = 0.0
    yaw_deg: float = 0.0
    strength: float = 3.0
    transmission: float = 0.0

    @property
    def on_bed(self) -> bool:
        return self.kind in ("rock", "wall", "debris")


@dataclass(frozen=True)
class ModemParams:
    """Acoustic modem interference (document Sec. II.B.2, Fig. 9-10): "about 80 % of the image
    with small rectangles of varying intensities", an "approximately 60 degree downward sloping
    digital pattern". ``coverage_beams`` / ``coverage_bins`` the share of bearings and ranges the
    patch spans (their product about 0.8), ``at_bottom`` whether it reaches the last bearing (the
    document's templates sit "about 3/4 down", its detectors look at the bottom 20 %), ``cell`` the
    rectangles' (rows, cols), ``slope_deg`` the stripes' slope in the polar picture,
    ``period_px`` / ``duty`` the stripes' period and share on, ``level`` the brightest rectangles'
    amplitude over the mean background, ``level_spread`` the spread of their intensities,
    ``bearing_taper`` how much the level varies with bearing (Sec. II.B.2: "angle specific
    intensity range"). Numbers are ours."""

    coverage_beams: float = 0.85
    coverage_bins: float = 0.95
    at_bottom: bool = True
    cell: tuple = (6, 4)
    slope_deg: float = 60.0
    period_px: float = 40.0
    duty: float = 0.5
    level: float = 3.0
    level_spread: float = 0.5
    bearing_taper: float = 0.3


@dataclass(frozen=True)
class PulseParams:
    """The digital pulse of unknown source (document Sec. II.B.1, Fig. 7-8): a band about 75 px
    wide "at a certain distance", usually seen in the top and bottom third of the polar image
    (the 75 x 400 search window), the middle attenuated, the full band rarely. ``start_bin`` the
    band's first range bin, ``width_px`` its width, ``top_rows`` / ``bottom_rows`` how many
    bearings of the top / bottom it fills (0: none), ``middle`` the level left in between (1:
    the full band), ``level`` its amplitude over the mean background, ``bit_px`` the digital
    pattern's bit length along range, ``bit_rows`` along bearings. Numbers are ours."""

    start_bin: int = 200
    width_px: int = 75
    top_rows: int = 300
    bottom_rows: int = 300
    middle: float = 0.1
    level: float = 4.0
    bit_px: int = 5
    bit_rows: int = 24


@dataclass(frozen=True)
class FLSSimParams:
    """Everything one frame is rendered from (the random textures and noise come from the rng).

    ``kind``: ``"scene"`` or ``"background"`` (object-free training frames: no ground, surface,
    obstacle or interference; document Sec. III.A trains the background on such frames).
    ``altitude_m`` above the bed; ``water_depth_m`` (the surface is rendered when it is shallow
    enough to reach the beam); ``ground_snr_db`` the flat bed's peak echo over the mean
    background; ``ground_range_exp`` the exponent of a range factor on the ground echo (how far
    the TVG over-compensates the footprint); ``surface_snr_db``; ``label_sigma``: a cell is
    labelled with a source when that source lifts its noise-free amplitude by at least this
    many background standard deviations (our definition of the ground truth)."""

    site: str = "silver_strand"
    kind: str = "scene"
    sensor: SensorParams = field(default_factory=SensorParams)
    session: SessionParams = field(default_factory=SessionParams)
    altitude_m: float = 3.0
    water_depth_m: float = 20.0
    ground_snr_db: float = 12.0
    ground_range_exp: float = 0.0
    relief_m: float = 0.05
    patchiness: float = 0.3
    ripple: float = 0.15
    ripple_m: float = 2.0
    surface_snr_db: float = 8.0
    obstacles: tuple = ()
    modem: Optional[ModemParams] = None
    pulse: Optional[PulseParams] = None
    label_sigma: float = 3.0
    gain: float = 1.0


# --------------------------------------------------------------------------- drawing
def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def draw_session(rng: np.random.Generator, vary: bool = True) -> SessionParams:
    """A sonar's background and display, drawn widely (our ranges) or the defaults."""
    if not vary:
        return SessionParams(fourier=((0.08, 0.0), (0.04, 1.0)))
    n_f = int(rng.integers(1, 6))
    amp = _u(rng, 0.03, 0.25)
    fourier = tuple((float(rng.normal(0, amp / (k + 1))), _u(rng, 0, 2 * math.pi)) for k in range(n_f))
    noise = str(rng.choice(["rayleigh", "gaussian", "k"], p=[0.45, 0.3, 0.25]))
    display = str(rng.choice(["linear", "log"], p=[0.6, 0.4]))
    return SessionParams(
        curvature=_u(rng, -0.6, 0.6), fourier=fourier, tvg_exponent=float(rng.normal(0, 0.12)),
        ring=_u(rng, 0.0, 0.8), ring_m=_u(rng, 0.5, 4.0), noise=noise, noise_cv=_u(rng, 0.15, 0.4),
        k_shape=_u(rng, 1.5, 8.0), display=display, bg_level=_u(rng, 18.0, 45.0),
        db_scale=_u(rng, 2.0, 4.5), psf_sigma=float(rng.choice([0.0, _u(rng, 0.6, 1.4)])),
        gain_jitter=_u(rng, 0.0, 0.06))


def draw_modem(rng, sensor: SensorParams, vary: bool = True) -> ModemParams:
    if not vary:
        return ModemParams()
    cov = _u(rng, 0.6, 0.95)
    cb = float(min(1.0, math.sqrt(cov) * _u(rng, 0.9, 1.15)))
    return ModemParams(coverage_beams=cb, coverage_bins=float(min(1.0, cov / cb)),
                       at_bottom=bool(rng.random() < 0.75),
                       cell=(int(rng.integers(3, 12)), int(rng.integers(2, 8))),
                       slope_deg=_u(rng, 50.0, 70.0), period_px=_u(rng, 20.0, 90.0), duty=_u(rng, 0.3, 0.7),
                       level=_u(rng, 2.0, 6.0), level_spread=_u(rng, 0.2, 0.8), bearing_taper=_u(rng, 0.0, 0.6))


def draw_pulse(rng, sensor: SensorParams, vary: bool = True) -> PulseParams:
    nb, nr = sensor.n_beams, sensor.n_bins
    if not vary:
        return PulseParams(start_bin=int(nr * 0.45), width_px=75, top_rows=int(nb * 0.3),
                           bottom_rows=int(nb * 0.3))
    width = int(rng.integers(int(55 * nr / 461) + 1, int(95 * nr / 461) + 2))
    start = int(rng.integers(0, max(1, nr - width)))
    mode = rng.choice(["top", "bottom", "both", "full"], p=[0.35, 0.3, 0.28, 0.07])
    third = nb // 3

    def rows():
        return int(rng.integers(max(4, third // 3), third + 1))
    top = rows() if mode in ("top", "both", "full") else 0
    bot = rows() if mode in ("bottom", "both", "full") else 0
    middle = _u(rng, 0.6, 1.0) if mode == "full" else _u(rng, 0.0, 0.25)
    return PulseParams(start_bin=start, width_px=width, top_rows=top, bottom_rows=bot, middle=middle,
                       level=_u(rng, 2.5, 8.0), bit_px=int(rng.integers(2, 10)),
                       bit_rows=int(rng.integers(8, 64)))


def _draw_obstacles(rng, site: Site, sensor: SensorParams, altitude: float, depth: float,
                    vary: bool) -> tuple:
    """Obstacles placed mostly where the vertical beam reaches them (our choices)."""
    dep = math.radians(sensor.depression_deg)
    half = math.radians(sensor.vbeam_deg) / 2
    r_on = altitude / math.sin(min(dep + half, math.pi / 2))
    r_far = altitude / math.sin(dep - half * 0.6) if dep - half * 0.6 > math.radians(0.5) else sensor.range_max_m
    r_far = min(r_far, sensor.range_max_m * 0.92)
    r_on = min(r_on, r_far - 1.0)
    fov = math.radians(sensor.fov_deg) / 2 * 0.92
    out = []
    n_obs = int(rng.poisson(site.obstacles if vary else 1))
    if site.outcrop_prob and rng.random() < (site.outcrop_prob if vary else 1.0):
        d = _u(rng, r_on + 2, max(r_on + 3, r_far))
        b = _u(rng, -fov * 0.7, fov * 0.7)
        out.append(Obstacle("wall", d * math.cos(b), d * math.sin(b), size_m=_u(rng, 5.0, 30.0),
                            width_m=_u(rng, 1.0, 4.0), height_m=_u(rng, 1.0, 3.5),
                            yaw_deg=_u(rng, -40, 40), strength=_u(rng, 1.5, 5.0)))
    for _ in range(n_obs):
        kind = str(rng.choice(["rock", "debris", "midwater", "wall"], p=[0.45, 0.25, 0.22, 0.08]))
        b = _u(rng, -fov, fov)
        size = float(math.exp(rng.uniform(math.log(0.4), math.log(6.0))))
        if kind == "midwater":
            r = _u(rng, max(4.0, r_on * 0.5), sensor.range_max_m * 0.9)
            for _ in range(8):
                psi = _u(rng, -half * 0.8, half * 0.8)
                z = altitude - r * math.sin(dep + psi)           # height above the bed
                if 0.5 < z < depth - 0.5:
                    break
            else:
                continue
            thick = _u(rng, 0.3, min(2.5, max(0.4, size)))
            out.append(Obstacle("midwater", r * math.cos(b), r * math.sin(b), size_m=size,
                                width_m=size * _u(rng, 0.4, 1.0), height_m=thick, z_m=z,
                                strength=float(10 ** (rng.uniform(0.8, 2.0))),
                                transmission=_u(rng, 0.0, 0.2)))
            continue
        d = _u(rng, r_on, max(r_on + 1, r_far))
        if kind == "wall":
            size = _u(rng, 4.0, 20.0)
            out.append(Obstacle("wall", d * math.cos(b), d * math.sin(b), size_m=size, width_m=_u(rng, 0.8, 3.0),
                                height_m=_u(rng, 0.8, 4.0), yaw_deg=_u(rng, -60, 60), strength=_u(rng, 1.5, 5.0)))
        elif kind == "rock":
            out.append(Obstacle("rock", d * math.cos(b), d * math.sin(b), size_m=size,
                                width_m=size * _u(rng, 0.5, 1.0), height_m=min(4.0, size * _u(rng, 0.3, 0.8)),
                                yaw_deg=_u(rng, 0, 180), strength=_u(rng, 1.5, 6.0)))
        else:
            size = min(size, 3.0)
            out.append(Obstacle("debris", d * math.cos(b), d * math.sin(b), size_m=size,
                                width_m=size * _u(rng, 0.3, 1.0), height_m=_u(rng, 0.2, min(1.5, size)),
                                yaw_deg=_u(rng, 0, 180), strength=_u(rng, 3.0, 12.0)))
    n_kelp = int(rng.poisson(site.kelp)) if site.kelp else 0
    for _ in range(n_kelp):
        b = _u(rng, -fov, fov)
        d = _u(rng, 4.0, min(70.0, sensor.range_max_m * 0.8))
        w = _u(rng, 0.5, 2.5)
        out.append(Obstacle("kelp", d * math.cos(b), d * math.sin(b), size_m=w, width_m=w,
                            height_m=max(0.5, depth - 0.3), z_m=max(0.25, (depth - 0.3) / 2),
                            strength=float(10 ** rng.uniform(0.5, 1.3)), transmission=_u(rng, 0.3, 0.7)))
    return tuple(out)


def draw_params(rng: np.random.Generator, site: Optional[str] = None, kind: str = "scene", vary: bool = True,
                modem: Optional[bool] = None, pulse: Optional[bool] = None, modem_rate: float = 0.07,
                pulse_rate: float = 0.01, session: Optional[SessionParams] = None,
                sensor: Optional[SensorParams] = None) -> FLSSimParams:
    """The parameters of one frame. ``vary``: draw geometry, echo strengths, obstacles and (when
    no ``session`` is given) the background widely; otherwise the defaults of the site.
    ``modem`` / ``pulse``: force the interference on or off; ``None`` draws it with the rates
    (document Sec. II.B: about 7 % and 1 %)."""
    key = site_key(site) if site is not None else SITE_NAMES[int(rng.integers(len(SITE_NAMES)))]
    s = SITES[key]
    base = sensor or SensorParams()
    if session is None:
        session = draw_session(rng, vary)
    if vary:
        base = replace(base, tilt_deg=_u(rng, 3.0, 9.0) if sensor is None else base.tilt_deg,
                       pitch_deg=float(np.clip(rng.normal(1.0, 1.5), -3.0, 5.0)),
                       roll_deg=float(np.clip(rng.normal(0.0, 1.5), -5.0, 5.0)),
                       vbeam_deg=_u(rng, 12.0, 20.0) if sensor is None else base.vbeam_deg,
                       sidelobe_db=_u(rng, -32.0, -18.0))
        alt = _u(rng, *s.altitude_m)
        snr = _u(rng, *s.ground_snr_db)
        gexp = _u(rng, -1.0, 0.8)
        relief = s.relief_m * _u(rng, 0.5, 1.8)
        patch = s.patchiness * _u(rng, 0.6, 1.5)
        ripple = s.ripple * _u(rng, 0.0, 2.0)
        ripple_m = _u(rng, 1.0, 4.0)
        surf = _u(rng, 3.0, 12.0)
        gain = float(np.exp(rng.normal(0, session.gain_jitter)))
    else:
        alt = float(np.mean(s.altitude_m)) if key != "lovers_cove" else 2.0
        snr = float(np.mean(s.ground_snr_db))
        gexp, relief, patch, ripple, ripple_m, surf, gain = 0.0, s.relief_m, s.patchiness, s.ripple, 2.0, 8.0, 1.0
    depth = s.depth_m * (_u(rng, 0.85, 1.15) if vary else 1.0)
    alt = min(alt, depth - 0.5)
    if kind == "background":
        return FLSSimParams(site=key, kind="background", sensor=base, session=session, altitude_m=alt,
                            water_depth_m=depth, gain=gain)
    if kind != "scene":
        raise ValueError(f"kind must be 'scene' or 'background', not {kind!r}")
    has_modem = bool(rng.random() < modem_rate) if modem is None else bool(modem)
    has_pulse = bool(rng.random() < pulse_rate) if pulse is None else bool(pulse)
    obstacles = _draw_obstacles(rng, s, base, alt, depth, vary)
    return FLSSimParams(site=key, kind="scene", sensor=base, session=session, altitude_m=alt, water_depth_m=depth,
                        ground_snr_db=snr, ground_range_exp=gexp, relief_m=relief, patchiness=patch,
                        ripple=ripple, ripple_m=ripple_m, surface_snr_db=surf, obstacles=obstacles,
                        modem=draw_modem(rng, base, vary) if has_modem else None,
                        pulse=draw_pulse(rng, base, vary) if has_pulse else None, gain=gain)


def default_params(site: str = "silver_strand", kind: str = "scene", modem: bool = False,
                   pulse: bool = False) -> FLSSimParams:
    """The site's default frame (no random draws of the scene; a fixed example obstacle set)."""
    return draw_params(np.random.default_rng(0), site=site, kind=kind, vary=False, modem=modem, pulse=pulse)
