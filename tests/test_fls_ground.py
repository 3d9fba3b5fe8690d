"""The ground model of document E (Sec. II.C, III.B, IV.B): template learning, seeds, the
Nelder-Mead NCC fit, the weighted fit score and its classes, the way back to polar."""

import json
import math

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from sonarkit.core.fls import FLSFrame, fan_to_cartesian
from sonarkit.core.model import CartesianImage
from sonarkit.fls.ground import (GroundFit, GroundParams, GroundTemplate, fit_class, fit_ground,
                                 ground_fit_score, ground_fit_terms, ground_mask_polar, ground_seeds,
                                 ground_top_edge, learn_ground_template, fitted_mask, silhouette)

H, W = 48, 64
RES = 0.25


def analytic_template():
    """A ground-like template: the ground lies between row 5 and a curved near edge,
    brightest at its edge, brighter on its left; background 20 elsewhere."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    edge = 30 + 6 * np.sin(np.pi * (u + 0.5) / W)
    g = (v > 5) & (v < edge) & (u > 5) & (u < W - 3)
    inten = np.where(g, 90 + 60 * np.exp(-(edge - v) / 6.0), 20.0)
    inten[g & (u < 20)] += 25
    return GroundTemplate(intensity=inten, ground=g.astype(float), width_m=40.0, height_m=25.0,
                          centre_xy_m=(45.0, 0.0)), inten


def render(inten, cx, cy, rot, sx, sy, shape=(333, 491), noise=8.0, seed=0):
    """The template placed independently of the module's own affine: scaled to
    (40 m * sx, 25 m * sy) about its centre put on (cx, cy), then rotated by ``rot`` degrees about
    that point with OpenCV's rotation (counter-clockwise in the picture)."""
    w_px, h_px = 40.0 / RES, 25.0 / RES
    dx, dy = w_px * sx / W, h_px * sy / H
    s = np.array([[dx, 0, cx - dx * (W / 2 - 0.5)], [0, dy, cy - dy * (H / 2 - 0.5)], [0, 0, 1]])
    r = np.vstack([cv2.getRotationMatrix2D((cx, cy), rot, 1.0), [0, 0, 1]])
    img = cv2.warpAffine(inten.astype(np.float32), (r @ s)[:2], shape[::-1], flags=cv2.INTER_LINEAR,
                         borderValue=20)
    rng = np.random.default_rng(seed)
    return (img + rng.normal(0, noise, img.shape)).astype(np.float32)


@pytest.mark.parametrize("truth, seed_off", [((250.0, 200.0, 4.0, 1.15, 0.9), (12.0, -8.0)),
                                             ((220.0, 150.0, 9.0, 0.85, 1.2), (-10.0, 6.0))])
def test_fit_recovers_known_parameters(truth, seed_off):
    tpl, inten = analytic_template()
    img = render(inten, *truth)
    ci = CartesianImage(image=img, resolution=RES, x_max=333 * RES, y_min=-491 * RES / 2)
    # the seed as a cluster centroid would give it: near the ground's centre, off by some pixels
    seeds = np.array([[truth[0] + seed_off[0], truth[1] + seed_off[1]]])
    fit = fit_ground(ci, tpl, seeds, GroundParams(max_iter=150, default_start=False, mask_mode="template"),
                     valid=np.ones(img.shape, bool))
    x, y, rot, sx, sy = fit.params
    assert abs(x - truth[0]) < 3 and abs(y - truth[1]) < 3
    assert abs(rot - truth[2]) < 1.5
    assert abs(sx - truth[3]) < 0.05 and abs(sy - truth[4]) < 0.05
    assert fit.ncc > 0.9 and fit.accepted and fit.n_iter > 0
    # mask_mode="template": the warped template's ground, which matches the rendered truth's
    truth_g = render(tpl.ground * 100, *truth, noise=0.0) > 50
    inter = (fit.mask & truth_g).sum() / (fit.mask | truth_g).sum()
    assert inter > 0.95
    # the default mask: everything beyond the fitted top edge; its top edge is the truth's
    beyond = fitted_mask(tpl, fit.params, img.shape, RES)
    assert ground_fit_score(beyond, silhouette(truth_g)) < 500


def test_fit_is_fast_enough():
    tpl, inten = analytic_template()
    truth = (250.0, 200.0, 4.0, 1.15, 0.9)
    img = render(inten, *truth)
    ci = CartesianImage(image=img, resolution=RES, x_max=333 * RES, y_min=-491 * RES / 2)
    import time

    fit_ground(ci, tpl, np.array([[255.0, 195.0]]))
    ts = []
    for _ in range(5):
        t0 = time.perf_counter()
        fit_ground(ci, tpl, np.array([[255.0, 195.0], [60.0, 60.0]]))
        ts.append(time.perf_counter() - t0)
    assert np.median(ts) < 0.05          # a few ms on an idle core; loose for loaded test machines


def test_fit_score_hand_computed():
    # 12 x 12 picture, water at the bottom (the apex's side: water_side="near").
    # Annotated ground: rows 0-5, columns 2-9 (48 px); its top (near edge) is row 5.
    # Template: rows 0-6, columns 2-7: one row nearer than the annotation over 6 columns, and it
    # misses columns 8-9.
    #   Pixels_t = template pixels nearer than the annotated top = row 6 x columns 2-7 = 6
    #   Pixels_a = annotated pixels nearer than the template's top: none in columns 2-7, all of
    #              columns 8-9 (no template there) = 2 x 6 = 12
    #   P_gnot   = annotated pixels not covered / annotated = 12 / 48 = 0.25
    #   e = (6 + 12) * (0.25 + 1) = 22.5
    a = np.zeros((12, 12), bool)
    a[0:6, 2:10] = True
    t = np.zeros_like(a)
    t[0:7, 2:8] = True
    terms = ground_fit_terms(t, a)
    assert terms["pixels_t"] == 6 and terms["pixels_a"] == 12 and terms["p_gnot"] == pytest.approx(0.25)
    assert ground_fit_score(t, a) == pytest.approx(22.5)
    # the same picture upside down with the water at the top of the picture
    assert ground_fit_score(t[::-1], a[::-1], water_side="top") == pytest.approx(22.5)
    # no intersection at all: the two counts summed and doubled (Sec. II.C)
    t2 = np.zeros_like(a)
    t2[9:12, 2:10] = True                    # 3 rows x 8 cols, all nearer than the annotation
    assert ground_fit_score(t2, a) == pytest.approx((24 + 0) * 2)
    # an oversized template (wider, deeper) with the tops aligned costs nothing
    t3 = np.zeros_like(a)
    t3[0:6, 0:12] = True
    assert ground_fit_score(t3, a) == 0
    # intensity images are binarised at the threshold (the document's 59)
    assert ground_fit_score(np.where(t, 80.0, 40.0), np.where(a, 60.0, 59.0)) == pytest.approx(22.5)


def test_score_of_200_and_classes():
    # Sec. IV.B: "To get a score of 200 the annotated ground must be completely described by the
    # ground template and the tops of the ground can be shifted one row": 200 columns, one row
    a = np.zeros((20, 300), bool)
    a[:10, 50:250] = True
    t = np.zeros_like(a)
    t[:11, 50:250] = True
    assert ground_fit_score(t, a) == 200
    assert fit_class(199.9) == "excellent" and fit_class(200) == "good" and fit_class(499) == "good"
    assert fit_class(500) == "poor" and fit_class(1000) == "poor" and fit_class(1000.5) == "unacceptable"
    assert fit_class(float("nan")) == "unacceptable"


def synthetic_annotated(n=6, seed=1):
    """Cartesian frames with a rectangular ground patch (intensity 120, background 30 + noise) of
    varying position and size, and their masks."""
    rng = np.random.default_rng(seed)
    imgs, masks, boxes = [], [], []
    for i in range(n):
        img = rng.normal(30, 3, (200, 300)).astype(np.float32)
        h, w = 60 + 4 * i, 150 + 6 * i
        r0, c0 = 40 + 3 * i, 60 + 5 * i
        m = np.zeros(img.shape, bool)
        m[r0:r0 + h, c0:c0 + w] = True
        img[m] = 120
        imgs.append(CartesianImage(image=img, resolution=0.2, x_max=40.0, y_min=-30.0))
        masks.append(m)
        boxes.append((r0, c0, h, w))
    return imgs, masks, boxes


def test_template_learning_and_json():
    imgs, masks, boxes = synthetic_annotated()
    tpl = learn_ground_template(imgs, masks, shape=(40, 60), margin=0.1, crop="bbox")
    assert tpl.n_frames == 6 and tpl.shape == (40, 60)
    # nominal size: the median padded box, in metres (padding 10 % each side)
    hs = sorted(b[2] * 1.2 for b in boxes)
    ws = sorted(b[3] * 1.2 for b in boxes)
    assert tpl.height_m == pytest.approx(np.median(hs) * 0.2, rel=0.03)
    assert tpl.width_m == pytest.approx(np.median(ws) * 0.2, rel=0.03)
    # the ground fills the box but its margin; intensities: ground ~120, margin ~30
    core = tpl.ground[6:-6, 8:-8]
    assert core.min() > 0.99 and tpl.ground[0].max() < 0.01
    assert abs(tpl.intensity[20, 30] - 120) < 3 and abs(tpl.intensity[0, 0] - 30) < 5
    # top edge (water side = bottom of the box): the ground ends ~1/12 above the bottom
    assert np.nanmedian(tpl.top_edge) == pytest.approx(1 - 1 / 12, abs=0.03)
    back = GroundTemplate.from_dict(json.loads(json.dumps(tpl.to_dict())))
    assert back.shape == tpl.shape and back.width_m == tpl.width_m and back.n_frames == 6
    assert np.allclose(back.intensity, tpl.intensity, atol=0.01) and np.allclose(back.ground, tpl.ground, atol=1e-3)
    assert np.allclose(back.top_edge, tpl.top_edge, atol=1e-4, equal_nan=True)
    # fitting the learned template to a new frame of the same kind finds its ground
    rng = np.random.default_rng(9)
    img = rng.normal(30, 3, (200, 300)).astype(np.float32)
    m = np.zeros(img.shape, bool)
    m[70:136, 100:262] = True
    img[m] = 120
    ci = CartesianImage(image=img, resolution=0.2, x_max=40.0, y_min=-30.0)
    seeds = ground_seeds(m)
    fit = fit_ground(ci, tpl, seeds, GroundParams(max_iter=120))
    assert ground_fit_score(fit.mask, m) < 500 and fit_class(ground_fit_score(fit.mask, m)) != "poor"


def test_seeds_from_clusters():
    m = np.zeros((100, 200), bool)
    m[10:23, 10:33] = True                   # 13 x 23 = 299
    assert m[10:23, 10:33].sum() == 299
    m[50:57, 100:143] = True                 # 7 x 43 = 301
    assert m[50:57, 100:143].sum() == 301
    s = ground_seeds(m)
    assert s.shape == (1, 2)
    assert s[0] == pytest.approx([121.0, 53.0])      # (col, row) centroid of the 301-px cluster
    assert ground_seeds(m, min_pixels=200).shape == (2, 2)
    assert ground_seeds(np.zeros((5, 5), bool)).shape == (0, 2)
    # proximity: two 200-px halves 2 px apart are one 400-px cluster with link_px=2
    m2 = np.zeros((60, 60), bool)
    m2[10:20, 10:30] = True
    m2[22:32, 10:30] = True
    assert ground_seeds(m2).shape == (0, 2)
    s2 = ground_seeds(m2, link_px=2)
    assert s2.shape == (1, 2) and s2[0] == pytest.approx([19.5, 20.5])


def make_frame(n_beams=96, n_bins=300, fov_deg=95.0, r_max=90.0):
    b = np.radians(np.linspace(-fov_deg / 2, fov_deg / 2, n_beams))
    dr = r_max / n_bins
    r = (np.arange(n_bins) + 0.5) * dr
    return FLSFrame(polar=np.zeros((n_beams, n_bins), np.float32), bearings=b, ranges=r)


def test_polar_back_projection_and_top_edge():
    fr = make_frame()
    # a ground beyond 30 m on every bearing, and only on the starboard half beyond 50 m
    rr = fr.ranges[None, :] * np.ones((fr.n_beams, 1))
    truth = (rr > 30.0) & (rr < 80.0)
    truth[: fr.n_beams // 2] = False
    cart = fan_to_cartesian(fr, polar=truth.astype(np.float32), interpolation="nearest")
    cmask = cart.image > 0.5
    fit = GroundFit(x=0, y=0, rotation_deg=0, scale_x=1, scale_y=1, ncc=1.0, n_iter=0, n_fev=0, seed=0,
                    accepted=True, mask=cmask, resolution=cart.resolution, x_max=cart.x_max, y_min=cart.y_min)
    pm = ground_mask_polar(fit, fr)
    assert pm.shape == truth.shape and pm.dtype == bool
    assert (pm == truth).mean() > 0.98               # the nearest-pixel round trip loses edge cells only
    top = ground_top_edge(fit, fr)
    assert np.all(np.isnan(top[: fr.n_beams // 2 - 1]))
    ok = np.isfinite(top)
    assert abs(np.median(top[ok]) - 30.0) < 1.0
    # a boolean polar mask is accepted as it is
    assert np.allclose(ground_top_edge(truth, fr)[-1], fr.ranges[np.argmax(fr.ranges > 30.0)])


def test_no_ground_is_not_accepted():
    tpl, _ = analytic_template()
    rng = np.random.default_rng(3)
    img = rng.normal(30, 5, (333, 491)).astype(np.float32)
    ci = CartesianImage(image=img, resolution=RES, x_max=333 * RES, y_min=-491 * RES / 2)
    fit = fit_ground(ci, tpl, None, GroundParams(min_ncc=0.5))
    assert not fit.accepted and not fit.mask.any() and fit.seed == -1


def test_top_edge_crop_on_a_fan():
    # a horizontal fan whose ground starts at 30 m: the template box is the onset arc's, padded
    fr = make_frame()
    rr = fr.ranges[None, :] * np.ones((fr.n_beams, 1))
    polar = np.where(rr > 30.0, 120.0, 30.0).astype(np.float32)
    fr = fr.with_polar(polar)
    ci = fan_to_cartesian(fr)
    m = fan_to_cartesian(fr, polar=(rr > 30.0).astype(np.float32), interpolation="nearest").image > 0.5
    tpl = learn_ground_template([ci], [m], margin=0.15)
    chord = 2 * 30.0 * math.sin(math.radians(47.5))
    sag = 30.0 * (1 - math.cos(math.radians(47.5)))
    assert tpl.width_m == pytest.approx(chord * 1.3, rel=0.06)
    assert tpl.height_m == pytest.approx(sag + 0.3 * chord, rel=0.08)
    # the template's top edge is an arc: highest (farthest) in its middle
    te = tpl.top_edge
    assert np.nanmin(te[20:44]) < np.nanmin(te[:8]) - 0.1


# --------------------------------------------------------------------------- refinement (beyond the document)
from sonarkit.fls.ground import EdgeParams, refine_ground_edge  # noqa: E402


class _BG:
    """A per-bearing background model as refine_ground_edge reads it."""

    def __init__(self, mu, sigma):
        self.mu, self.sigma = np.asarray(mu, float), np.asarray(sigma, float)


def _stub_fit(shape):
    return GroundFit(x=0, y=0, rotation_deg=0, scale_x=1, scale_y=1, ncc=0.5, n_iter=0, n_fev=0, seed=0,
                     accepted=True, mask=np.zeros(shape, bool), resolution=1.0, x_max=0.0, y_min=0.0)


def _arc_frame(h=4.0, d0_deg=9.0, roll_deg=3.0, ground=True, seed=0):
    fr = make_frame(n_beams=256, n_bins=461, r_max=90.0)
    b = fr.bearings[:, None]
    r_on = h / np.sin(np.radians(d0_deg) + np.radians(roll_deg) * np.sin(b))
    rng = np.random.default_rng(seed)
    u = rng.rayleigh(1.0, fr.polar.shape) / math.sqrt(math.pi / 2)        # unit-mean speckle
    amp = np.where(ground & (fr.ranges[None, :] >= r_on), 4.0, 1.0)
    polar = np.clip(30.0 * amp * u, 1, 255).astype(np.float32)
    return fr.with_polar(polar), r_on[:, 0]


def _refine(fr):
    from sonarkit.fls.background import fit_background, smooth

    s = smooth(fr.polar)
    bg = fit_background([smooth(_arc_frame(ground=False, seed=99)[0].polar)], bearings=fr.bearings, smoothed=True)
    cart = fan_to_cartesian(fr, s, 333)
    fit = _stub_fit(cart.image.shape)
    fit = GroundFit(**{**fit.__dict__, "resolution": cart.resolution, "x_max": cart.x_max, "y_min": cart.y_min})
    return refine_ground_edge(fit, fr, s, _BG(bg.mu, bg.sigma), EdgeParams())


def test_refinement_recovers_a_rolled_arc_edge():
    fr, r_on = _arc_frame()
    rf = _refine(fr)
    inside = r_on < 85
    err = np.abs(rf.edge_m[inside] - r_on[inside])
    assert np.nanmedian(err) < 0.4 and np.mean(err < 1.0) > 0.9
    # the roll tilts the arc: the starboard side (sin b > 0) is nearer, and so is the refined edge
    assert np.nanmedian(rf.edge_m[-40:]) < np.nanmedian(rf.edge_m[:40]) - 1.0
    truth = fan_to_cartesian(fr, (fr.ranges[None, :] >= r_on[:, None]).astype(np.uint8), 333, "nearest").image > 0
    assert fit_class(ground_fit_score(rf.mask, silhouette(truth))) in ("good", "excellent")
    assert rf.accepted and ground_mask_polar(rf, fr) is rf.polar_mask


def test_refinement_of_a_frame_without_ground_is_empty():
    fr, _ = _arc_frame(ground=False, seed=4)
    rf = _refine(fr)
    assert not rf.mask.any() and not rf.accepted and np.all(np.isnan(rf.edge_m))


def test_display_is_log_from_speckle_scaling():
    # speckle is multiplicative: in a linear display its spread grows with the level, in a log
    # (dB) display it is a fixed additive spread
    from sonarkit.fls.background import smooth
    from sonarkit.fls.ground import _display_is_log

    rng = np.random.default_rng(5)
    level = np.where(np.arange(400)[None, :] > 200, 4.0, 1.0) * np.ones((256, 1))
    u = rng.rayleigh(1.0, level.shape) / math.sqrt(math.pi / 2)
    lin = np.clip(30.0 * level * u, 1, 255).astype(np.float32)
    log = np.clip(60 + 3.0 * 20 * np.log10(np.maximum(level * u, 1e-3)), 1, 255).astype(np.float32)
    assert not _display_is_log(lin, smooth(lin))
    assert _display_is_log(log, smooth(log))


def test_pixel_mode_keeps_a_thin_nadir_ring():
    # a thin ring (the bed's side-lobe return below the sonar) before the main-beam onset: the
    # per-pixel mode outlines it (the ground's silhouette starts there), the onset edge does not
    from dataclasses import replace as _rep

    fr, r_on = _arc_frame()
    rr = fr.ranges[None, :] * np.ones((fr.n_beams, 1))
    ring = (rr > 8.0) & (rr < 8.6)
    polar = np.where(ring, np.clip(fr.polar * 5.0, 1, 255), fr.polar).astype(np.float32)
    fr = fr.with_polar(polar)
    from sonarkit.fls.background import fit_background, smooth

    s = smooth(fr.polar)
    bg = fit_background([smooth(_arc_frame(ground=False, seed=99)[0].polar)], bearings=fr.bearings, smoothed=True)
    cart = fan_to_cartesian(fr, s, 333)
    fit = GroundFit(**{**_stub_fit(cart.image.shape).__dict__, "resolution": cart.resolution,
                       "x_max": cart.x_max, "y_min": cart.y_min})
    rf = refine_ground_edge(fit, fr, s, _BG(bg.mu, bg.sigma), _rep(EdgeParams(), mask="pixels"))
    assert rf.accepted and np.nanmedian(rf.edge_m) == pytest.approx(8.0, abs=0.5)
    truth = fan_to_cartesian(fr, (ring | (rr >= r_on[:, None])).astype(np.uint8), 333, "nearest").image > 0
    assert fit_class(ground_fit_score(rf.mask, silhouette(truth))) in ("good", "excellent")


def _ring_frame(bearing_share=1.0):
    fr, r_on = _arc_frame()
    rr = fr.ranges[None, :] * np.ones((fr.n_beams, 1))
    on = np.arange(fr.n_beams)[:, None] < int(bearing_share * fr.n_beams)
    ring = (rr > 8.0) & (rr < 8.6) & on
    return fr.with_polar(np.where(ring, np.clip(fr.polar * 5.0, 1, 255), fr.polar).astype(np.float32)), r_on, on[:, 0]


def test_edge_mode_starts_the_ground_at_the_nadir_ring():
    # the seabed's nadir echo (a thin ring at the altitude's range, dark water before it): every
    # range beyond it is seabed, so an annotator's outline of the ground starts there
    fr, r_on, _ = _ring_frame()
    rf = _refine(fr)
    assert rf.accepted and np.nanmedian(rf.edge_m) == pytest.approx(8.0, abs=0.5)
    from dataclasses import replace as _rep
    from sonarkit.fls.background import fit_background, smooth

    s = smooth(fr.polar)
    bg = fit_background([smooth(_arc_frame(ground=False, seed=99)[0].polar)], bearings=fr.bearings, smoothed=True)
    fit = GroundFit(**{**_stub_fit((333, 1)).__dict__, "mask": rf.mask, "resolution": rf.resolution,
                       "x_max": rf.x_max, "y_min": rf.y_min})
    off = refine_ground_edge(fit, fr, s, _BG(bg.mu, bg.sigma), _rep(EdgeParams(), nadir=False))
    assert np.nanmedian(off.edge_m) > 15.0                  # without the rule: the main-beam onset


def test_the_nadir_ring_is_found_behind_the_transducers_ring_down():
    # a ring-down in the first bins on a third of the bearings is not the bed; the nadir ring is
    # the next band (before, the search stopped at the ring-down and the onset fell back to the
    # main beam's, 10-20 m farther)
    fr, r_on, _ = _ring_frame()
    rr = fr.ranges[None, :] * np.ones((fr.n_beams, 1))
    some = ((np.arange(fr.n_beams) // 20) % 3 == 0)[:, None]
    down = (rr <= fr.ranges[2] + 1e-9) & some
    fr = fr.with_polar(np.where(down, 250.0, fr.polar).astype(np.float32))
    rf = _refine(fr)
    assert rf.accepted and np.nanmedian(rf.edge_m) == pytest.approx(8.0, abs=0.5)


def test_a_ring_on_some_bearings_moves_only_those():
    fr, r_on, on = _ring_frame(bearing_share=0.2)
    rf = _refine(fr)
    assert np.nanmedian(rf.edge_m[on][5:-20]) == pytest.approx(8.0, abs=0.5)
    far = ~on
    far[:int(0.2 * fr.n_beams) + 20] = False
    assert np.nanmedian(np.abs(rf.edge_m[far] - r_on[far])) < 0.5


def _refine_with(fr, **kw):
    from dataclasses import replace as _rep
    from sonarkit.fls.background import fit_background, smooth

    s = smooth(fr.polar)
    bg = fit_background([smooth(_arc_frame(ground=False, seed=99)[0].polar)], bearings=fr.bearings, smoothed=True)
    cart = fan_to_cartesian(fr, s, 333)
    fit = GroundFit(**{**_stub_fit(cart.image.shape).__dict__, "resolution": cart.resolution, "x_max": cart.x_max,
                       "y_min": cart.y_min})
    return refine_ground_edge(fit, fr, s, _BG(bg.mu, bg.sigma), _rep(EdgeParams(), **kw))


def test_a_nadir_ring_seen_on_blocks_of_bearings_starts_the_ground_on_all():
    # the bed below the sonar lies under every bearing; its side-lobe echo, seen on 40 % of them
    # (blocks), starts the ground on all (the old all-bearings rule, one bin's share, switched off)
    fr, r_on = _arc_frame()
    rr = fr.ranges[None, :] * np.ones((fr.n_beams, 1))
    blocks = ((np.arange(fr.n_beams) // 32) % 5 < 2)[:, None]            # 2 of every 5 blocks
    ring = (rr > 8.0) & (rr < 8.6) & blocks
    fr = fr.with_polar(np.where(ring, np.clip(fr.polar * 5.0, 1, 255), fr.polar).astype(np.float32))
    on = _refine_with(fr, nadir_all_share=1.0)
    assert np.nanmax(np.abs(on.edge_m - 8.0)) < 0.6
    off = _refine_with(fr, nadir_all_share=1.0, nadir_seen_all=0.0)
    dark = ~blocks[:, 0]
    dark[:40] = False
    assert np.nanmedian(off.edge_m[dark]) > 15.0                          # before: those bearings' main beam


def _lit(r, *spans, n_beams=256):
    """A cells-above mask of ``n_beams`` bearings lit over the ranges ``[lo, hi)`` of each span (hi
    None: to the last bin), on every bearing."""
    above = np.zeros((n_beams, len(r)), bool)
    for lo, hi in spans:
        above[:, (r >= lo) & ((r < hi) if hi is not None else True)] = True
    return above


def test_a_nadir_band_wider_than_5_m_far_out_is_still_the_nadir_echo():
    # at a higher altitude the side lobes light the bed over a wider band of ranges (here 14-19.6 m,
    # 5.6 m): thinner than half its range, it is the nadir echo, not the bed proper
    from dataclasses import replace as _rep

    from sonarkit.fls.ground import _nadir_ring

    dr = 0.2
    r = np.arange(400) * dr
    above = _lit(r, (14.0, 19.6), (30.0, None))                           # the band, the bed proper
    valid = np.ones_like(above)
    nad = _nadir_ring(above, valid, dr, EdgeParams())
    assert nad is not None and r[nad[0]] == pytest.approx(14.0, abs=dr) and nad[2].all()
    assert _nadir_ring(above, valid, dr, _rep(EdgeParams(), nadir_max_frac=0.0)) is None
    wide = _lit(r, (8.0, 14.0))                                          # 6 m: over 5 m and half its range
    assert _nadir_ring(wide, valid, dr, EdgeParams()) is None
    # the bed itself, starting far out and running to the last bin, is no band (no dark water after)
    far = _lit(r, (66.0, None))                                          # 66-80 m: thinner than 33 m
    assert _nadir_ring(far, valid, dr, EdgeParams()) is None
    # the fraction is of the band's range: 5.6 m at 5 m from the first bin, 12 m beyond a 7 m first range
    near = _lit(r, (5.0, 10.5), (20.0, None))
    assert _nadir_ring(near, valid, dr, EdgeParams()) is None            # 5.6 m > max(5 m, 0.5 x 5 m)
    assert _nadir_ring(near, valid, dr, EdgeParams(), r0=7.0) is not None   # 5.6 m < 0.5 x 12 m


def test_a_low_sonars_nadir_band_of_3_5_m_is_the_nadir_echo():
    # 2 m over the bed the side lobes light it from about the altitude outwards, fading before the
    # main beam's onset: a 3.6 m band (bins 8-25) from 1.6 m on, dark water, then the bed proper; the
    # 3 m limit of before took the band for the bed
    from dataclasses import replace as _rep

    from sonarkit.fls.ground import _nadir_ring

    dr = 0.2
    r = np.arange(400) * dr
    above = _lit(r, (1.6, 5.1), (9.0, None))                             # the band, the bed proper
    valid = np.ones_like(above)
    nad = _nadir_ring(above, valid, dr, EdgeParams())
    assert nad is not None and r[nad[0]] == pytest.approx(1.6, abs=dr) and r[nad[1]] == pytest.approx(5.1, abs=dr)
    assert nad[2].all()
    assert _nadir_ring(above, valid, dr, _rep(EdgeParams(), nadir_max_m=3.0)) is None


def test_a_faint_nadir_ring_is_found_on_blocks_of_bearings():
    # a ring 1.8 times the water's level lifts few single cells over the raw speckle's 3 sigma, but
    # the mean of 31 bearings stands far over the smoothed background's spread: the ground starts
    # at the ring; without the block test it starts at the main beam's onset (25.6 m)
    fr, r_on = _arc_frame()
    rr = fr.ranges[None, :] * np.ones((fr.n_beams, 1))
    ring = (rr > 8.0) & (rr < 8.6)
    faint = fr.with_polar(np.where(ring, np.clip(fr.polar * 1.8, 1, 255), fr.polar).astype(np.float32))
    assert np.nanmedian(_refine_with(faint).edge_m) == pytest.approx(8.0, abs=0.5)
    assert np.nanmedian(_refine_with(faint, nadir_block_k=0.0).edge_m) == pytest.approx(float(np.median(r_on)), abs=1.0)
    # no ring: the block test adds nothing (the water's blocks stay under the level)
    assert np.nanmedian(_refine_with(fr).edge_m) == pytest.approx(float(np.median(r_on)), abs=1.0)


def test_nadir_blocks_on_linear_and_log_displays():
    from sonarkit.fls.ground import _nadir_blocks

    rng = np.random.default_rng(5)
    nb, nr = 310, 120
    mu = np.full(nb, 20.0, np.float32)
    sg = np.full(nb, 2.0, np.float32)                                    # the smoothed frames' spread
    prof = np.ones(nr, np.float32)
    s = (20.0 + 2.0 * rng.standard_normal((nb, nr))).astype(np.float32)
    s[:, 50:53] += 10.0                                                  # 5 sigma on every bearing
    s[:155, 80:82] += 10.0                                               # on half of them
    valid = np.ones((nb, nr), bool)
    p = EdgeParams()                                                     # k 4, blocks of 31
    got = _nadir_blocks(s, valid, mu, sg, prof, False, p)
    assert got[:, 50:53].all() and got[:150, 80:82].all() and not got[160:, 80:82].any()
    rest = np.ones(nr, bool)
    rest[[50, 51, 52, 80, 81]] = False
    assert not got[:, rest].any()                                        # speckle: no block over 4 sigma
    assert not _nadir_blocks(s, valid, mu, sg, prof, False, _rep_k(p, 6.0))[:, 50:53].any()
    # a log display: the block's mean excess over k sigma
    assert (_nadir_blocks(s, valid, mu, sg, prof, True, p) == got).all()
    # blocks with fewer than half their cells valid say nothing
    v = valid.copy()
    v[:, 50:53] = False
    assert not _nadir_blocks(s, v, mu, sg, prof, False, p)[:, 50:53].any()


def _rep_k(p, k):
    from dataclasses import replace as _rep

    return _rep(p, nadir_block_k=k)


def test_a_ring_down_after_blanked_first_bins_is_still_a_ring_down():
    # a sonar that blanks its first bins (raw 0): the ring-down starts at the first valid bin,
    # not at bin 0, and is skipped as it is without the blanking
    from sonarkit.fls.ground import _nadir_ring

    dr = 0.2
    r = np.arange(400) * dr
    above = np.zeros((256, 400), bool)
    above[:, 3:23] = True                                                # 4 m of ring-down
    above[:, r >= 20.0] = True
    valid = np.ones_like(above)
    valid[:, :3] = False
    above &= valid
    assert _nadir_ring(above, valid, dr, EdgeParams()) is None
    unblanked = above.copy()
    unblanked[:, :3] = True
    assert _nadir_ring(unblanked, np.ones_like(above), dr, EdgeParams()) is None


def test_the_background_models_range_profile_keeps_a_bed_under_every_bearing():
    # a strong ring-down decaying into a bed that lies under every bearing from 3 m on: the frame's
    # own low-quantile profile follows the bed and calls it background (no ground at all); the
    # background model's profile, learned on a frame of water alone, knows the ring-down only
    from dataclasses import replace as _rep

    from sonarkit.fls.background import fit_background, smooth

    fr = make_frame(n_beams=256, n_bins=461, r_max=90.0)
    r = fr.ranges
    ring = 1.0 + 2.0 * np.exp(-(r - r[0]) / 4.0)
    rng = np.random.default_rng(3)

    def speckle():
        return rng.rayleigh(1.0, fr.polar.shape) / math.sqrt(math.pi / 2)
    bed = fr.with_polar(np.clip(30.0 * np.maximum(ring, np.where(r >= 3.0, 2.2, 0.0))[None, :] * speckle(), 1, 255)
                        .astype(np.float32))
    water = np.clip(30.0 * ring[None, :] * speckle(), 1, 255).astype(np.float32)
    bg = fit_background([smooth(water)], bearings=fr.bearings, smoothed=True, ranges=fr.ranges)
    assert bg.profile is not None
    s = smooth(bed.polar)
    cart = fan_to_cartesian(bed, s, 333)
    fit = GroundFit(**{**_stub_fit(cart.image.shape).__dict__, "resolution": cart.resolution, "x_max": cart.x_max,
                       "y_min": cart.y_min})
    on = refine_ground_edge(fit, bed, s, bg, EdgeParams())
    assert on.accepted and 3.0 <= np.nanmedian(on.edge_m) <= 7.0
    off = refine_ground_edge(fit, bed, s, bg, _rep(EdgeParams(), model_profile=False))
    assert not off.accepted
    # a model without a profile changes nothing
    plain = _BG(bg.mu, bg.sigma)
    assert not refine_ground_edge(fit, bed, s, plain, EdgeParams()).accepted


def test_a_nadir_echo_rising_in_the_first_bins_is_no_ring_down():
    # a sonar 1.3 m over the bed with a 1.1 m first range: the nadir echo starts in the first bins,
    # where a ring-down would be; a ring-down is strongest at the first bin and decays, an echo rises
    from dataclasses import replace as _rep

    from sonarkit.fls.ground import _nadir_ring

    dr = 0.2
    r = np.arange(400) * dr
    valid = np.ones((256, 400), bool)

    def band(shares):
        a = np.zeros((256, 400), bool)
        for j, f in enumerate(shares):
            a[:int(f * 256), j] = True
        a[:, r >= 20.0] = True                                           # the bed proper
        return a

    echo = band([0.05, 0.2, 0.3, 0.32, 0.25, 0.15, 0.05])
    nad = _nadir_ring(echo, valid, dr, EdgeParams(), r0=1.1)
    assert nad is not None and nad[0] == 1 and nad[2].all()
    assert _nadir_ring(echo, valid, dr, _rep(EdgeParams(), nadir_rise_bins=0), r0=1.1) is None
    ring_down = band([0.6, 0.4, 0.25, 0.12, 0.05])                      # decays from the first bin
    assert _nadir_ring(ring_down, valid, dr, EdgeParams(), r0=1.1) is None


# ------------------------------------------------------------------ the compiled kernels
def test_warp_ncc_matches_cv2_warp_affine():
    """The compiled NCC samples the image exactly as cv2.warpAffine's inverse bilinear warp."""
    from sonarkit.fls.ground import _affine, _ncc_at

    rng = np.random.default_rng(3)
    img = rng.uniform(0, 200, (90, 110)).astype(np.float32)
    tz = rng.normal(size=H * W).astype(np.float32)
    tz -= tz.mean()
    tn = float(np.sqrt(tz.astype(float) @ tz.astype(float)))
    for p in [(50.0, 40.0, 6.0, 1.0, 1.0), (5.0, 80.0, -20.0, 1.7, 0.6), (120.0, -10.0, 13.0, 2.2, 2.0)]:
        m = _affine(p, (H, W), 60.0, 45.0, 0.5)
        patch = cv2.warpAffine(img, m, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0).ravel().astype(float)
        var = patch @ patch - patch.sum() ** 2 / patch.size
        ref = float(tz.astype(float) @ patch) / (tn * math.sqrt(var))
        got = _ncc_at(img, np.array(p), tz, tn, H, W, 60.0, 45.0, 0.5, np.array([30.0, 0.4, 2.5]),
                      np.empty((2, 3)))
        assert got == pytest.approx(ref, abs=1e-5)


def test_nelder_mead_matches_scipy():
    """The compiled Nelder-Mead takes scipy's steps (same optimum, iterations and evaluations)."""
    from scipy.optimize import minimize

    from sonarkit.fls.ground import _nelder_mead, _ncc_at

    v, u = np.mgrid[0:120, 0:160].astype(np.float32)
    img = (50 + 100 * np.exp(-((u - 90) ** 2 / 800 + (v - 55) ** 2 / 300))).astype(np.float32)
    tv, tu = np.mgrid[0:H, 0:W].astype(np.float32)
    tz = np.exp(-((tu - W / 2) ** 2 / 200 + (tv - H / 2) ** 2 / 90)).ravel().astype(np.float32)
    tz -= tz.mean()
    tn = float(np.sqrt(tz.astype(float) @ tz.astype(float)))
    lim = np.array([30.0, 0.4, 2.5])
    p0 = np.array([80.0, 60.0, 6.0, 1.0, 1.0])
    steps = np.array([5.0, 4.0, 3.0, 0.08, 0.08])
    args = (tz, tn, H, W, 64.0, 48.0, 1.0, lim)
    r = minimize(lambda z: -_ncc_at(img, p0 + z * steps, *args, np.empty((2, 3))), np.zeros(5),
                 method="Nelder-Mead", options={"maxiter": 60, "maxfev": 130, "xatol": 0.05, "fatol": 1e-4,
                                                "initial_simplex": np.vstack([np.zeros(5), np.eye(5)])})
    fun, z, nit, nfev = _nelder_mead(img, p0, steps, *args, 60, 130, 0.05, 1e-4)
    assert (nit, nfev) == (r.nit, r.nfev)
    assert fun == pytest.approx(r.fun, abs=1e-12)
    np.testing.assert_allclose(z, r.x, atol=1e-12)


def test_running_nanmedian_exact():
    import warnings

    from sonarkit.fls.ground import _running_nanmedian

    rng = np.random.default_rng(0)
    for _ in range(100):
        n, w = int(rng.integers(5, 150)), int(rng.integers(1, 70))
        x = np.round(rng.normal(size=n), 1)
        x[rng.random(n) < rng.random()] = np.nan
        h = w // 2
        pad = np.concatenate([np.full(h, np.nan), x, np.full(h + w, np.nan)])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = np.nanmedian(np.lib.stride_tricks.sliding_window_view(pad, w), axis=1)[:n]
        np.testing.assert_array_equal(_running_nanmedian(x, w), ref)


def test_fit_terms_and_seeds_match_their_definitions():
    rng = np.random.default_rng(1)
    t = cv2.blur(rng.random((60, 80)).astype(np.float32), (7, 7)) > 0.5
    g = cv2.blur(rng.random((60, 80)).astype(np.float32), (7, 7)) > 0.5
    h = t.shape[0]
    rows = np.arange(h)[:, None]
    top_t = np.where(t.any(0), h - 1 - np.argmax(t[::-1], axis=0), -1)
    top_a = np.where(g.any(0), h - 1 - np.argmax(g[::-1], axis=0), -1)
    pt = int((t & (rows > top_a) & g.any(0)).sum())
    pa = int((g & (rows > top_t)).sum())
    pg = float((g & ~t).sum()) / g.sum()
    d = ground_fit_terms(t, g)
    assert (d["pixels_t"], d["pixels_a"]) == (pt, pa) and d["p_gnot"] == pytest.approx(pg)
    m = cv2.blur(rng.random((200, 200)).astype(np.float32), (9, 9)) > 0.52
    s0 = ground_seeds(m, 30)
    n, lab = cv2.connectedComponents(m.view(np.uint8), connectivity=8)
    cnt = np.bincount(lab.ravel(), minlength=n)
    keep = [i for i in np.argsort(-cnt, kind="stable") if i > 0 and cnt[i] > 30]
    ref = np.array([[np.nonzero(lab == i)[1].mean(), np.nonzero(lab == i)[0].mean()] for i in keep])
    np.testing.assert_allclose(s0, ref.reshape(-1, 2), atol=1e-9)


def _share_image(shares, nb=200, seed=0):
    """A boolean (bearings x bins) image whose column b has ``shares[b]`` of its rows set."""
    rng = np.random.default_rng(seed)
    out = np.zeros((nb, len(shares)), bool)
    for j, sh in enumerate(shares):
        out[rng.choice(nb, int(round(sh * nb)), replace=False), j] = True
    return out


def test_rings_are_thin_bands_with_dark_water_after_them_not_a_patchy_bed():
    from sonarkit.fls.ground import _rings

    p = EdgeParams()
    dr = 0.2
    # the nadir ring (bins 20-24), dark water, the surface's ring (40-43), dark water, the bed from 80
    sh = np.full(200, 0.05)
    sh[20:25] = 0.9
    sh[40:44] = 0.6
    sh[80:] = 0.7
    assert _rings(_share_image(sh), dr, p) == [(20, 25), (40, 44)]
    # a patchy bed lit from the first bins: the share swings between 0.45 and 0.25 with no dark
    # water between; each swing above 0.35 is short, but together they are the bed, not rings
    sh = np.full(200, 0.05)
    sh[5:120] = np.where((np.arange(5, 120) // 4) % 2 == 0, 0.45, 0.25)
    assert _rings(_share_image(sh), dr, p) == []
    # without the dark-water rule (ring_merge 1: any bin under ring_share separates) the swings
    # were taken for a train of rings
    from dataclasses import replace as _rep
    assert len(_rings(_share_image(sh), dr, _rep(p, ring_merge=1.0))) > 5


@pytest.mark.parametrize("psf", [0.0, 1.3, 2.0])
def test_onset_level_holds_under_correlated_speckle(psf):
    # a sonar's speckle is correlated over neighbouring cells: the raw spread measured around the
    # smoothed pixels then falls short, and without the background's own 3-sigma floor the onset
    # level lay inside the background's spread (a quarter of the water "above" at a 1.3-cell spread)
    from dataclasses import replace as _rep

    import cv2

    from sonarkit.fls.background import fit_background, smooth
    from sonarkit.fls.ground import _above

    rng = np.random.default_rng(11)
    nb, nr = 512, 400

    def frame(bed):
        u = rng.gamma(4.0, 0.25, (nb, nr)).astype(np.float32)
        if psf > 0:
            u = cv2.GaussianBlur(u, (0, 0), psf)
        u /= u.mean()
        lvl = 40.0 * (1 + 0.3 * np.sin(np.arange(nb) / 40.0))[:, None] * np.ones((1, nr))
        if bed:
            lvl = lvl * np.where(np.arange(nr)[None, :] >= 250, 4.0, 1.0)
        return (lvl * u).astype(np.float32)

    train = [smooth(frame(False)) for _ in range(4)]
    bg = fit_background(train, smoothed=True)
    raw = frame(True)
    s = smooth(raw)
    mu, sg = np.asarray(bg.mu, np.float32), np.asarray(bg.sigma, np.float32)
    p = EdgeParams()
    above, _ = _above(s, raw, raw > 0, mu, sg, p)
    water, bed = above[:, 20:230].mean(), above[:, 260:].mean()
    assert water < 0.02 and bed > 0.95, (water, bed)
    if psf >= 1.3:
        loose, _ = _above(s, raw, raw > 0, mu, sg, _rep(p, background_floor=False))
        assert loose[:, 20:230].mean() > 0.05          # what the floor prevents
    # a log (dB) display of the same frames: the additive floor mu + 3 sigma
    def to_db(a):
        return (20.0 + 20.0 * np.log10(np.maximum(a, 1e-3))).astype(np.float32)

    bg_l = fit_background([smooth(to_db(frame(False))) for _ in range(4)], smoothed=True)
    raw_l = to_db(frame(True))
    s_l = smooth(raw_l)
    above_l, _ = _above(s_l, raw_l, raw_l > 0, np.asarray(bg_l.mu, np.float32), np.asarray(bg_l.sigma, np.float32), p)
    assert above_l[:, 20:230].mean() < 0.02 and above_l[:, 260:].mean() > 0.95


# ------------------------------------------------------------------ review findings (issue 9)
def test_a_frame_narrower_than_one_block_gets_no_block_test():
    # 10 bearings: one block over all of them, one noisy bin would be "every bearing"
    from sonarkit.fls.ground import _nadir_blocks, nadir_line

    rng = np.random.default_rng(2)
    s = (20.0 * rng.rayleigh(1.0, (10, 461)) / math.sqrt(math.pi / 2)).astype(np.float32)
    mu, sg = np.full(10, 20.0, np.float32), np.full(10, 2.0, np.float32)
    assert not _nadir_blocks(s, s > 0, mu, sg, np.ones(461, np.float32), False, EdgeParams()).any()
    assert nadir_line(s, s, _BG(mu, sg), (np.arange(461) + 0.5) * 0.195) is None


def test_the_model_profile_only_from_trained_backgrounds_with_a_positive_level():
    from dataclasses import replace as _rep

    from sonarkit.fls.background import fit_background, smooth
    from sonarkit.fls.ground import _model_profile

    fr, _ = _arc_frame(ground=False, seed=4)
    bg = fit_background([smooth(fr.polar)], bearings=fr.bearings, smoothed=True, ranges=fr.ranges)
    assert bg.method == "histogram" and _model_profile(bg, fr.n_bins) is not None
    assert _model_profile(_rep(bg, method="robust"), fr.n_bins) is None      # a frame's own estimate
    assert _model_profile(_rep(bg, mu_p=0 * bg.mu_p), fr.n_bins) is None      # no level: no profile
    assert _model_profile(bg, fr.n_bins + 1) is None


def test_a_frame_brighter_than_the_background_model_keeps_its_onset():
    # the model's profile is anchored to the frame's gain in its first bins: a frame at twice the
    # model's level keeps its bed's onset (25.6 m); the model's profile as it is pulled it to 19 m
    from sonarkit.fls.background import fit_background, smooth

    fr, r_on = _arc_frame(ground=True, seed=5)
    bg = fit_background([smooth(_arc_frame(ground=False, seed=6)[0].polar)], bearings=fr.bearings, smoothed=True,
                        ranges=fr.ranges)
    bright = fr.with_polar(np.clip(fr.polar * 2.0, 1, 255).astype(np.float32))
    s = smooth(bright.polar)
    cart = fan_to_cartesian(bright, s, 333)
    fit = GroundFit(**{**_stub_fit(cart.image.shape).__dict__, "resolution": cart.resolution, "x_max": cart.x_max,
                       "y_min": cart.y_min})
    got = refine_ground_edge(fit, bright, s, bg, EdgeParams())
    assert np.nanmedian(got.edge_m) == pytest.approx(float(np.median(r_on)), abs=1.0)


def test_the_nadir_line_is_found_with_the_fans_edge_bearings_blanked():
    from sonarkit.fls.background import smooth
    from sonarkit.fls.ground import nadir_line

    rng = np.random.default_rng(8)
    nb, nr = 512, 461
    ranges = (np.arange(nr) + 0.5) * 0.195
    img = 30.0 * rng.gamma(4.0, 0.25, (nb, nr))
    img[:, 40:62] *= 4.0
    img[: nb // 10] = 0.0                                                # 10 % of the bearings blanked
    mu, sg = np.full(nb, 30.0, np.float32), np.full(nb, 6.0, np.float32)
    got = nadir_line(smooth(img.astype(np.float32)), img.astype(np.float32), _BG(mu, sg), ranges)
    assert got is not None and got[0] <= 40 and got[1] >= 62


def test_classify_frame_leaves_the_nadir_line_out_of_the_pulse_score():
    # the wiring: classify_frame finds the line on a BlueView-sized frame and reports what it left
    # out; with the rule off nothing is left out
    from dataclasses import replace as _rep

    from sonarkit.fls.model import default_model
    from sonarkit.fls.pipeline import ClassifyParams, classify_frame

    fr = make_frame(n_beams=1024, n_bins=461, fov_deg=95.0, r_max=90.0)
    rng = np.random.default_rng(9)
    img = 30.0 * rng.gamma(4.0, 0.25, fr.polar.shape)
    j = np.arange(40, 62)
    img[:, 40:62] *= 4.0 + 2.0 * np.sin(1.3 * j)
    fr = fr.with_polar(np.clip(img, 1, 255).astype(np.float32))
    res = classify_frame(fr, default_model(), ClassifyParams())
    assert res.pulse_exclude is not None and res.pulse_exclude[0] <= 40 <= 62 <= res.pulse_exclude[1]
    off = classify_frame(fr, default_model(), _rep(ClassifyParams(), pulse_nadir_share=0.0))
    assert off.pulse_exclude is None
    assert res.scores["pulse"]["code_top"] < off.scores["pulse"]["code_top"]


def test_a_ring_with_no_bed_measured_past_it_starts_the_ground():
    """A bright ring on every bearing and no onset past it: with the nadir rule off (it would take
    the ring as the bed's edge itself), the ring fallback starts the ground at the ring instead of
    leaving the ring alone as the ground."""
    fr, _ = _arc_frame(ground=False, seed=4)
    rr = fr.ranges[None, :] * np.ones((fr.n_beams, 1))
    ring = (rr > 8.0) & (rr < 9.0)
    fr = fr.with_polar(np.where(ring, np.clip(fr.polar * 5.0, 1, 255), fr.polar).astype(np.float32))
    on = _refine_with(fr, nadir=False)
    off = _refine_with(fr, nadir=False, ring_fallback=False)
    assert np.isfinite(on.edge_m).mean() > 0.9 and np.nanmedian(on.edge_m) == pytest.approx(8.0, abs=0.5)
    assert on.polar_mask.sum() > 50 * off.polar_mask.sum()
    assert np.all(np.isnan(off.edge_m)) and off.polar_mask[:, (fr.ranges > 9.5)].sum() == 0
