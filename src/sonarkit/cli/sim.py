"""``sonarkit sim msis``: a simulated recording with its ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import InputError, Staged, check_choice, check_finite, echo, parse_pair

sim_app = typer.Typer(no_args_is_help=True, help="Simulators with ground truth.")

#: the file name ending of each format's simulated recording
EXTENSIONS = {"npz": ".npz", "seanet": ".V4LOG", "ping360": ".ping360.bin", "pingviewer": ".bin"}
#: the most scans one `sim msis` run simulates (the recording is built in memory before it is written)
MAX_SIM_SCANS = 2000


def parse_sector(sector: Optional[str]) -> Optional[tuple[float, float]]:
    """``--sector START:END`` (degrees, ours: 0 ahead, clockwise), a sector that is neither empty
    nor a full turn; ``None`` stays ``None``."""
    if sector is None:
        return None
    a, b = parse_pair("--sector", sector, "degrees", example="-45:45")
    if abs(a) > 360 or abs(b) > 360:
        raise InputError(f"--sector ends must be angles within -360..360 degrees, not '{sector}'")
    if (b - a) % 360.0 == 0.0:
        raise InputError(f"--sector '{sector}' spans 0 or 360 degrees: leave --sector out for full turns")
    return (a, b)


def run_sim(out: Path, seed: int = 0, format: str = "npz", scans: int = 2, drift: bool = True,
            sector: Optional[str] = None, say=echo, echo_model: str = "rough", gain_db: float = 0.0,
            corner_echo: bool = True, counts: str = "seanet") -> Path:
    """Write ``out/sim-msis-SEED.EXT`` with its truth JSON and poses CSV (staged)."""
    import numpy as np

    from ..io.base import write_beams
    from ..sim import msis as sim

    check_choice("--format", format, EXTENSIONS)
    if scans < 1:
        raise InputError("--scans must be at least 1")
    if scans > MAX_SIM_SCANS:
        # the recording and its truth are built in memory (about 0.75 MB a scan) before written
        raise InputError(f"--scans {scans}: at most {MAX_SIM_SCANS} a run (about {MAX_SIM_SCANS * 0.75 / 1000:.1f} GB "
                         "in memory); simulate more in several runs with other --seed values")
    if seed < 0:
        raise InputError("--seed must not be negative")
    check_choice("--echo", echo_model, ("rough", "smooth", "mixed"))
    check_choice("--counts", counts, ("seanet", "ping360"))
    check_finite("--gain-db", gain_db)
    if abs(gain_db) > 40:
        raise InputError(f"--gain-db must be within -40..40 dB, not {gain_db}")
    sec = parse_sector(sector)
    env, params, start = sim.random_scenario(seed, drift=drift, sector=sec, echo=echo_model, gain_db=gain_db,
                                             corner_echo=corner_echo, counts=counts)
    rec = sim.simulate_scans(env, params, scans, np.random.default_rng(seed), start_pose=start)
    name = f"sim-msis-{seed}{EXTENSIONS[format]}"
    # the SeaNet writer takes the sector limits in instrument degrees (ahead = 180)
    opts = {"sector_deg": ((sec[0] + 180.0) % 360.0, (sec[1] + 180.0) % 360.0)} if (format == "seanet" and sec) else {}
    with Staged(out, replace=()) as stage:
        write_beams(stage / name, rec.beams, format=format, **opts)
        sim.write_truth(stage / f"sim-msis-{seed}.truth.json", rec.truth)
        rec.track.to_csv(stage / f"sim-msis-{seed}.poses.csv")
    path = Path(out) / name
    say(f"{len(rec.beams)} beams ({scans} scans) -> {path}; truth and poses beside it")
    return path


@sim_app.command("msis")
def sim_msis(
    out: Path = typer.Option(..., "--out", help="output folder"),
    seed: int = typer.Option(0, "--seed", min=0),
    format: str = typer.Option("npz", "--format", help="npz | seanet | ping360 | pingviewer"),
    scans: int = typer.Option(2, "--scans", help="number of 360 degree scans (or sweeps)"),
    drift: bool = typer.Option(True, "--drift/--no-drift", help="vehicle drifts during the scans"),
    sector: Optional[str] = typer.Option(None, "--sector", help="sector scan START:END in degrees, e.g. -45:45"),
    echo_model: str = typer.Option("rough", "--echo", help="wall echo model: rough | smooth | mixed"),
    gain_db: float = typer.Option(0.0, "--gain-db", help="head gain offset, dB (e.g. -6..6)"),
    corner_echo: bool = typer.Option(True, "--corner-echo/--no-corner-echo", help="corners return their dihedral echo"),
    counts: str = typer.Option("seanet", "--counts", help="seanet (calibrated dB) | ping360 (uncalibrated counts)"),
):
    """A simulated MSIS recording (tank, echo model, noise, multipath, drift) with its ground truth JSON and poses CSV."""
    run_sim(out=out, seed=seed, format=format, scans=scans, drift=drift, sector=sector, echo_model=echo_model,
            gain_db=gain_db, corner_echo=corner_echo, counts=counts)


def run_tank_campaign(out: Path, echo_models: str = "rough,smooth,mixed", seed: int = 0, plots: bool = True,
                      variant: Optional[int] = None, say=echo) -> list:
    """Document B's 48-scan campaign per echo model under ``out/<echo>/`` (staged); ``variant``:
    a random tank, positions and echo levels instead of the thesis's (:func:`varied_params`)."""
    from ..sim.campaign import ECHO_MODELS, CampaignParams, campaign_plan, varied_params, write_campaign
    from .common import progress_bar

    models = [m.strip() for m in echo_models.split(",") if m.strip()]
    if not models:
        raise InputError("--echo needs at least one echo model (rough, smooth, mixed)")
    for m in models:
        check_choice("--echo", m, ECHO_MODELS)
    if len(set(models)) != len(models):
        raise InputError(f"--echo '{echo_models}' names an echo model twice")
    if seed < 0:
        raise InputError("--seed must not be negative")
    if variant is not None and variant < 0:
        raise InputError("--variant must not be negative")
    cp = CampaignParams() if variant is None else varied_params(variant)
    n = len(campaign_plan(models, cp))
    with Staged(out, replace=()) as stage, progress_bar() as bar:
        task = bar.add_task("tank campaign", total=n)
        files = write_campaign(stage, models, seed=seed, cp=cp, progress=lambda k: bar.update(task, advance=k))
        if plots:
            _campaign_plots(stage, models)
    tank = (f"the thesis's 4.6 x 4.4 m tank" if variant is None else
            f"variant {variant}: a {cp.length_m:.2f} x {cp.width_m:.2f} m tank, ranges {cp.ranges_m[0]:g}, {cp.ranges_m[1]:g} m, "
            f"step {cp.step_deg:g} deg")
    say(f"{n} scans ({', '.join(models)}; {tank}; 6 positions x 2 ranges x 4 gains each) -> {Path(out)}/<echo>/NAME.npz "
        f"+ NAME.truth.json" + ("; masks.png per echo model" if plots else ""))
    return [Path(out) / f.relative_to(stage) for f in files]


def _campaign_plots(stage: Path, models) -> None:
    from ..eval.segment import load_dataset
    from ..segment.report import plot_truth

    for m in models:
        items = load_dataset(stage / m)
        it = next((i for i in items if i.name.endswith("p2_r10_g050")), items[0])
        plot_truth(stage / m / "masks.png", it.scan, it.masks,
                   f"{m}/{it.name}: {it.masks.n_visible} visible corners (+), masks")


@sim_app.command("tank-campaign")
def sim_tank_campaign(
    out: Path = typer.Option(..., "--out", help="output folder"),
    echo_models: str = typer.Option("rough,smooth,mixed", "--echo", help="echo models, comma-separated"),
    seed: int = typer.Option(0, "--seed", min=0),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="one scan with its masks per echo model"),
    variant: Optional[int] = typer.Option(None, "--variant", help="a random tank, positions and echo levels "
                                          "(numbered) instead of the thesis's, for robustness checks"),
):
    """Document B's data campaign: the 4.6 x 4.4 m tank, 6 positions x ranges 5, 10 m x gains 0.25..1.0, per echo model."""
    run_tank_campaign(out, echo_models=echo_models, seed=seed, plots=plots, variant=variant)


#: the pixel size of the real waterfall the pair set is cropped from
PAIR_BASE_PIXEL_M = 0.06


def run_sidescan_pairs(out: Path, xtf: Optional[Path] = None, seed: int = 0, n_real: int = 24, n_sim: int = 12,
                       hard: bool = False, say=echo) -> list:
    """Document C's pair set: crops of the real waterfall with known transforms and effects,
    simulated passes, the featureless and the self pair (staged)."""
    import warnings

    import numpy as np

    from dataclasses import replace

    from ..sim.sidescan_pairs import HARD, PairParams, real_crop_pairs, sim_pass_pairs, special_pairs, write_pairs
    from .common import progress_bar
    from .demo import find_data

    if seed < 0 or n_real < 0 or n_sim < 0:
        raise InputError("--seed, --real and --sim must not be negative")
    rng = np.random.default_rng(seed)
    base = mask = None
    if xtf is None:
        data, _tried = find_data(None)
        cand = (data / "real" / "xtf" / "scotsman-iver2.xtf") if data is not None else None
        xtf = cand if cand is not None and cand.is_file() else None
        if xtf is None and n_real:
            warnings.warn("no --xtf given and the sample XTF is absent: simulated pairs only")
    if xtf is not None and n_real:
        from ..sidescan.waterfall import WaterfallParams, waterfall_from_xtf

        # 6 cm square pixels: the sample's 2 x 30 m swath gives about 1,000 columns, enough for
        # 732-column crops, without the 7x along-track interpolation of its native 2.9 cm
        wf = waterfall_from_xtf(Path(xtf), params=WaterfallParams(pixel_m=PAIR_BASE_PIXEL_M))
        base, mask = wf.to_uint8(), wf.nadir_mask
    params = replace(HARD if hard else PairParams(), n_real=n_real, n_sim=n_sim)
    pairs = []
    if base is not None:
        try:
            real = real_crop_pairs(base, mask, rng, params)
        except ValueError as exc:
            raise InputError(f"{xtf}: {exc}") from None
        if len(real) < n_real:
            warnings.warn(f"{xtf}: only {len(real)} of the {n_real} real crops asked for could be cut "
                          "(too little valid waterfall)")
        pairs += real
    pairs += sim_pass_pairs(rng, params)
    pairs += special_pairs(rng, base, mask, params)
    with Staged(out, replace=()) as stage, progress_bar() as bar:
        task = bar.add_task("side-scan pairs", total=len(pairs))
        write_pairs(stage, pairs, progress=lambda k: bar.update(task, advance=k))
    kinds = {}
    for p in pairs:
        k = p.kind.split("-")[0]
        kinds[k] = kinds.get(k, 0) + 1
    say(f"{len(pairs)} pairs ({', '.join(f'{v} {k}' for k, v in kinds.items())}) -> {Path(out)}/NAME.json + PNGs"
        + (f" (real crops of {xtf})" if base is not None else ""))
    return pairs


@sim_app.command("sidescan-pairs")
def sim_sidescan_pairs(
    out: Path = typer.Option(..., "--out", help="output folder"),
    xtf: Optional[Path] = typer.Option(None, "--xtf", help="XTF whose waterfall is cropped (default: the sample)"),
    seed: int = typer.Option(0, "--seed", min=0),
    real: int = typer.Option(24, "--real", help="pairs cropped from the real waterfall"),
    sim: int = typer.Option(12, "--sim", help="pairs of simulated passes"),
    hard: bool = typer.Option(False, "--hard", help="every effect at once, stronger speckle, blur, gamma and brightness"),
):
    """Side-scan image pairs with known transforms: real-waterfall crops (rotation, scale, brightness, gamma, speckle, blur, overlap), simulated passes, a featureless and a self pair."""
    run_sidescan_pairs(out, xtf=xtf, seed=seed, n_real=real, n_sim=sim, hard=hard)


def run_sim_echo(out: Path, mode: str = "vertical", seed: int = 0, vary: bool = False, say=echo) -> Path:
    """A simulated single-beam transect (document D) with its truth, as a traces .npz (staged)."""
    import json

    import numpy as np

    from ..io.traces_npz import write_traces
    from ..sim.echo_transect import EchoSimParams, random_params, simulate_transect

    check_choice("--mode", mode, ("scan", "vertical", "profile"))
    if seed < 0:
        raise InputError("--seed must not be negative")
    p = random_params(seed, mode=mode) if vary else EchoSimParams(mode=mode, seed=seed)
    tr, truth = simulate_transect(p)
    tr.extra["mode"] = mode
    up = truth.get("up")
    if up is not None:
        # the head trained upward gives the surface echo eq. 2 needs (document D, section III)
        rs = np.asarray(truth["surface_up_m"], float)
        k = np.clip(((rs - up.range_start_m) / up.sample_m).astype(int), 0, up.samples.shape[1] - 1)
        lo, hi = np.maximum(k - 2, 0), np.minimum(k + 3, up.samples.shape[1])
        tr.extra["surface_intensity"] = [float(up.samples[i, lo[i]:hi[i]].max()) for i in range(up.n_pings)]
        tr.extra["surface_range_m"] = rs.tolist()
    doc = {"format": "sonarkit-echo-truth/1", "mode": mode, "seed": seed, "varied": vary,
           "depth_m": [None if not np.isfinite(v) else float(v) for v in truth["depth_m"]],
           "range_m": [None if not np.isfinite(v) else float(v) for v in truth["range_m"]],
           "sediment": [str(s) for s in truth["sediment"]], "x_m": [float(v) for v in truth["x"]],
           "angle_deg": [float(np.degrees(a)) for a in truth["angle_rad"]]}
    with Staged(out, replace=()) as stage:
        write_traces(stage / "transect.npz", tr)
        (stage / "truth.json").write_text(json.dumps(doc))
    say(f"{tr.n_pings} traces ({mode}{', varied' if vary else ''}) -> {Path(out)}/transect.npz + truth.json")
    return Path(out) / "transect.npz"


@sim_app.command("echo")
def sim_echo(
    out: Path = typer.Option(..., "--out", help="output folder"),
    mode: str = typer.Option("vertical", "--mode", help="vertical | scan (document D's 90 degree arc) | profile"),
    seed: int = typer.Option(0, "--seed", min=0),
    vary: bool = typer.Option(False, "--vary", help="draw depths, sampling, pulse, gains, noise at random"),
):
    """A single-beam transect over a lake bed (surface, bed, suspended sediment, multipath, noise) with its truth."""
    run_sim_echo(out, mode=mode, seed=seed, vary=vary)


def run_sim_fls(out: Path, frames: int = 100, seed: int = 0, site: Optional[str] = None, vary: bool = True,
                modem_rate: float = 0.07, pulse_rate: float = 0.01, exact: bool = False, kind: str = "scene",
                background_frames: int = 12, beams: int = 1024, bins: int = 461, fov: float = 95.0,
                range_max: float = 90.0, vbeam: float = 15.0, tilt: float = 5.0, previews: int = 4,
                say=echo) -> Path:
    """Write ``out/frames.npz`` (frames, labels, obstacle ids) and ``out/truth.json``, and
    ``background_frames`` object-free frames per site of the same sessions in ``out/background/``
    (staged), and ``previews`` PNGs of the first frames, ``out/previews/preview_NNNN.png`` (the
    Cartesian image beside its true classes). ``beams`` ... ``tilt``: the sonar (default the BlueView-like
    one of document E)."""
    from ..sim.fls import write_sim_fls
    from ..sim.fls_params import SITE_NAMES, SensorParams, site_key
    from .common import progress_bar

    for name, v, lo, hi in (("--beams", beams, 16, 4096), ("--bins", bins, 32, 4096)):
        if not lo <= v <= hi:
            raise InputError(f"{name} must be within {lo}..{hi}, not {v}")
    for name, v, lo, hi in (("--fov", fov, 10.0, 170.0), ("--range", range_max, 2.0, 500.0),
                            ("--vbeam", vbeam, 2.0, 60.0), ("--tilt", tilt, -10.0, 60.0)):
        check_finite(name, v)
        if not lo <= v <= hi:
            raise InputError(f"{name} must be within {lo:g}..{hi:g}, not {v:g}")
    sensor = SensorParams(n_beams=int(beams), n_bins=int(bins), fov_deg=float(fov), range_max_m=float(range_max),
                          range_min_m=min(1.0, 0.05 * float(range_max)), vbeam_deg=float(vbeam), tilt_deg=float(tilt))

    if frames < 1:
        raise InputError("--frames must be at least 1")
    if previews < 0:
        raise InputError("--previews must not be negative")
    if background_frames < 0:
        raise InputError("--background-frames must not be negative")
    if seed < 0:
        raise InputError("--seed must not be negative")
    for name, v in (("--modem-rate", modem_rate), ("--pulse-rate", pulse_rate)):
        check_finite(name, v)
        if not 0 <= v <= 1:
            raise InputError(f"{name} must be within 0..1, not {v}")
    check_choice("--kind", kind, ("scene", "background"))
    if site is not None:
        try:
            site = site_key(site)
        except (KeyError, ValueError):
            raise InputError(f"--site {site!r}: one of {', '.join(SITE_NAMES)} or FF, LC, PC, SD") from None
    # this run's previews replace an earlier run's (and the top-level ones sonarkit wrote before
    # they had a folder, which classify would read as frames)
    # and an earlier run's object-free frames go when this run writes none (fls evaluate would
    # take them for this set's)
    with Staged(out, replace=("previews/preview_*.png", "preview_*.png", "background/*")) as stage, \
            progress_bar() as bar:
        task = bar.add_task("simulating", total=frames)
        info = write_sim_fls(stage, n_frames=frames, seed=seed, site=site, vary=vary, modem_rate=modem_rate,
                             pulse_rate=pulse_rate, kind=kind, exact_rates=exact, write_ids=True, sensor=sensor,
                             progress=lambda i, n: bar.update(task, completed=i), keep_first=previews)
        if previews:
            from .fls import _save_frame_png

            first = info.pop("first", [])
            if first:
                # in a folder of their own: the set's folder is read as frames by fls classify / train
                (stage / "previews").mkdir()
                for k, (f, lab) in enumerate(first):
                    _save_frame_png(stage / "previews" / f"preview_{k:04d}.png", f, lab)
        if background_frames and kind == "scene":
            # object-free frames of the same sessions (document E, Sec. III.A tests the background
            # model on such frames): background_frames per site, in background/
            from ..sim.fls import write_sim_fls as _w

            n_sites = 1 if site is not None else len(SITE_NAMES)
            (stage / "background").mkdir()
            _w(stage / "background", n_frames=background_frames * n_sites, seed=seed, site=site, vary=vary,
               kind="background", sensor=sensor)
    say(f"{info['n_frames']} frames ({info['n_modem']} modem, {info['n_pulse']} pulse) -> {Path(out)}/frames.npz + truth.json")
    return Path(out) / "frames.npz"


@sim_app.command("fls")
def sim_fls(
    out: Path = typer.Option(..., "--out", help="output folder"),
    frames: int = typer.Option(100, "--frames", help="number of frames"),
    seed: int = typer.Option(0, "--seed", min=0),
    site: Optional[str] = typer.Option(None, "--site", help="fisherman_flats | lovers_cove | shell_island | "
                                                          "silver_strand (FF, LC, PC, SD); default: the four in turn"),
    vary: bool = typer.Option(True, "--vary/--no-vary", help="draw geometry, echoes, noise and interference widely"),
    modem_rate: float = typer.Option(0.07, "--modem-rate", help="share of frames with modem interference"),
    pulse_rate: float = typer.Option(0.01, "--pulse-rate", help="share of frames with pulse interference"),
    exact: bool = typer.Option(False, "--exact-rates", help="exactly round(rate x frames) frames of each"),
    kind: str = typer.Option("scene", "--kind", help="scene | background (object-free training frames)"),
    background_frames: int = typer.Option(12, "--background-frames", help="object-free frames per site of the same "
                                                                        "sessions, in DIR/background/ (0: none)"),
    beams: int = typer.Option(1024, "--beams", help="beams (polar rows)"),
    bins: int = typer.Option(461, "--bins", help="range bins (polar columns)"),
    fov: float = typer.Option(95.0, "--fov", help="horizontal field of view, degrees"),
    range_max: float = typer.Option(90.0, "--range", help="maximum range, metres"),
    vbeam: float = typer.Option(15.0, "--vbeam", help="vertical beam width, degrees"),
    tilt: float = typer.Option(5.0, "--tilt", help="down tilt of the sonar, degrees (plus 1 degree pitch)"),
    previews: int = typer.Option(4, "--previews", help="PNGs of the first N frames: the Cartesian image beside its "
                                                       "true classes (0: none)"),
):
    """FLS frames (document E's four sites, ground, obstacles, modem / pulse interference) with per-pixel truth;
    a BlueView-like sonar (95 degrees, 90 m, 1024 x 461) unless told otherwise."""
    run_sim_fls(out, frames=frames, seed=seed, site=site, vary=vary, modem_rate=modem_rate, pulse_rate=pulse_rate,
                exact=exact, kind=kind, background_frames=background_frames, beams=beams, bins=bins, fov=fov,
                range_max=range_max, vbeam=vbeam, tilt=tilt, previews=previews)
