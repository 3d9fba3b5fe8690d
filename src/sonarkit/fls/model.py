"""A trained FLS model: what :func:`sonarkit.fls.pipeline.classify_frame` needs, as one JSON file.

``{"format": "sonarkit-fls-model", "version": 2, "background": {...} | null, "interference": {...},
"ground": {...} | null, "detectors": {...}, "trained_on": {...}}``

* ``background``: :class:`~sonarkit.fls.background.BackgroundModel` (per-bearing mean and sigma);
  null: estimated from the frames being classified (:func:`~sonarkit.fls.background.fit_background_robust`).
* ``interference``: :class:`~sonarkit.fls.interference.InterferenceModel` (pulse and modem
  templates learned from annotated frames, the per-bearing modem levels).
* ``ground``: :class:`~sonarkit.fls.ground.GroundTemplate` learned from annotated frames.
* ``detectors``: the frame-level decisions, each a score name and a threshold calibrated by ROC on
  annotated frames: ``{"modem": {"score": "sad", "threshold": t, "greater": false}, "pulse_top":
  {...}, "pulse_bottom": {...}}``. Score names are the keys of
  :func:`~sonarkit.fls.interference.modem_scores` / ``pulse_scores``; a name no score of this
  sonarkit has is refused with one line (a typo, or a model from a newer sonarkit).

Version 2 (2026-12-25): a detector may name the code's prominence (``prom_top`` /
``prom_bottom``), which sonarkit reading version 1 does not compute: it refuses the file instead
of running without pulse detection. Version 1 files are read as before.

The package ships one (:func:`default_model`), trained by ``sonarkit fls train`` on simulated
annotated frames (``sonarkit sim fls``); see ``data/fls/README.md`` for how it was made.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Optional

from ..core.errors import InputError

__all__ = ["FLSModel", "load_model", "save_model", "default_model", "MODEL_FORMAT"]

MODEL_FORMAT = "sonarkit-fls-model"
#: the model file layout this sonarkit writes and reads (a newer file is refused)
MODEL_VERSION = 2


@dataclass
class FLSModel:
    background: Optional[object] = None          # BackgroundModel
    interference: Optional[object] = None        # InterferenceModel
    ground: Optional[object] = None              # GroundTemplate
    detectors: dict = field(default_factory=dict)
    trained_on: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"format": MODEL_FORMAT, "version": MODEL_VERSION,
                "background": self.background.to_dict() if self.background is not None else None,
                "interference": self.interference.to_dict() if self.interference is not None else None,
                "ground": self.ground.to_dict() if self.ground is not None else None,
                "detectors": self.detectors, "trained_on": self.trained_on}

    @classmethod
    def from_dict(cls, d: dict, where: str = "model") -> "FLSModel":
        from .background import BackgroundModel
        from .ground import GroundTemplate
        from .interference import MODEM_SCORES, PULSE_SCORES, InterferenceModel

        if not isinstance(d, dict) or d.get("format") != MODEL_FORMAT:
            raise InputError(f"{where}: not a sonarkit FLS model (no \"format\": \"{MODEL_FORMAT}\")")
        v = d.get("version", MODEL_VERSION)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise InputError(f"{where}: \"version\" must be a positive integer, not {str(v)[:40]}")
        if v > MODEL_VERSION:
            raise InputError(f"{where}: a model of version {v}, made by a newer sonarkit (this one reads version "
                             f"{MODEL_VERSION}): upgrade sonarkit or train the model again")
        for key in ("background", "interference", "ground", "trained_on"):
            if d.get(key) is not None and not isinstance(d[key], dict):
                raise InputError(f"{where}: \"{key}\" must be an object or null")
        try:
            bg = BackgroundModel.from_dict(d["background"]) if d.get("background") else None
            it = InterferenceModel.from_dict(d["interference"]) if d.get("interference") else None
            gr = GroundTemplate.from_dict(d["ground"]) if d.get("ground") else None
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            # a member of the wrong type (a list where an object belongs) fails as it is read
            raise InputError(f"{where}: a damaged FLS model ({exc.__class__.__name__}: {str(exc)[:80]})") from None
        det = d.get("detectors") or {}
        if not isinstance(det, dict):
            raise InputError(f"{where}: \"detectors\" must be an object")
        for k, v in det.items():
            if not (isinstance(v, dict) and isinstance(v.get("score"), str) and _finite_number(v.get("threshold"))
                    and isinstance(v.get("greater", True), bool)):
                raise InputError(f"{where}: detector {k!r} needs a \"score\" name, a finite numeric \"threshold\" "
                                 "and, if given, a true or false \"greater\"")
            known = MODEM_SCORES if k == "modem" else PULSE_SCORES if k in ("pulse_top", "pulse_bottom") else None
            if known is not None and v["score"] not in known:
                raise InputError(f"{where}: detector {k!r} names the score {v['score'][:40]!r}, which this "
                                 "sonarkit does not compute (a newer sonarkit's, or a typo)")
            if k in ("pulse_top", "pulse_bottom") and k[6:] not in v["score"].split("_"):
                # (fls train chooses each part's score among that part's; the pulse is marked where
                # the part's own score found it)
                raise InputError(f"{where}: detector {k!r} names the score {v['score'][:40]!r}, which is "
                                 f"the other part's (a {k[6:]} pulse detector names a {k[6:]} score)")
        tr = d.get("trained_on") or {}
        for key in ("range_max_m", "fov_deg"):                 # read by pipeline.model_applies
            if tr.get(key) is not None and not _finite_number(tr[key]):
                raise InputError(f"{where}: \"trained_on\".\"{key}\" must be a finite number, not {str(tr[key])[:40]}")
        problem = _parameter_problem(it, gr)
        if problem:
            raise InputError(f"{where}: a damaged FLS model ({problem})")
        return cls(bg, it, gr, det, dict(tr))


def _finite_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _parameter_problem(it, gr) -> str:
    """What is wrong with the settings a model file carries (the interference's pulse and modem
    parameters, the templates' frame shapes, the ground template's geometry), or "": each must
    have the type of its default and be finite, so that a damaged file is refused as it is read
    rather than failing inside the chain (a list where a number belongs, NaN)."""
    from dataclasses import fields

    import numpy as np

    if it is not None:
        for name in ("pulse_params", "modem_params"):
            obj = getattr(it, name)
            ref = type(obj)()
            for f in fields(obj):
                v, dv = getattr(obj, f.name), getattr(ref, f.name)
                if isinstance(dv, bool):
                    ok = isinstance(v, bool)
                elif isinstance(dv, int):
                    ok = isinstance(v, int) and not isinstance(v, bool)
                elif isinstance(dv, float):
                    ok = _finite_number(v)
                elif isinstance(dv, tuple):
                    ok = isinstance(v, tuple) and len(v) == len(dv) and all(_finite_number(x) for x in v)
                else:
                    ok = isinstance(v, type(dv))
                if not ok:
                    return f"interference.{name}.{f.name} is {str(v)[:40]}"
        temps = [it.modem, it.modem_spectrum] + ([it.pulse.top, it.pulse.bottom] if it.pulse is not None else [])
        for t in temps:
            if t is None:
                continue
            fs = tuple(t.frame_shape)
            if not (len(fs) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in fs)
                    and isinstance(t.margin_cols, int) and t.margin_cols >= 0 and t.image.ndim == 2
                    and t.image.size and np.all(np.isfinite(t.image))):
                return f"a template of frame shape {str(fs)[:40]} and margin {str(t.margin_cols)[:20]}"
    if gr is not None:
        pairs = (gr.centre_xy_m, gr.ground_offset)
        if not (all(len(p) == 2 and all(_finite_number(x) for x in p) for p in pairs)
                and _finite_number(gr.width_m) and gr.width_m > 0 and _finite_number(gr.height_m) and gr.height_m > 0
                and gr.water_side in ("near", "top") and np.all(np.isfinite(gr.intensity))
                and np.all(np.isfinite(gr.ground))):
            return "the ground template's geometry"
    return ""


def save_model(model: FLSModel, path) -> None:
    """Write ``model`` as JSON to ``path`` (temporary file, then rename)."""
    from ..io.base import atomic_write

    with atomic_write(path, "w") as fh:
        json.dump(model.to_dict(), fh, separators=(",", ":"))


#: the largest model file read (a trained model of a 1024-beam sonar is well under a megabyte)
MAX_MODEL_BYTES = 256 << 20


def load_model(path) -> FLSModel:
    """Read a model JSON with one-line errors naming the file."""
    from ..io.base import read_small_text

    path = Path(path)
    text = read_small_text(path, "model file", MAX_MODEL_BYTES)
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not JSON (line {exc.lineno}: {exc.msg})") from None
    m = FLSModel.from_dict(d, str(path))
    if m.background is None and m.interference is None and m.ground is None:
        raise InputError(f"{path}: the model holds no background, interference or ground model (nothing learned; "
                         "make one with `sonarkit fls train`)")
    return m


def default_model() -> FLSModel:
    """The model shipped in the package (templates and detector thresholds learned on simulated
    annotated frames; its background is dropped so that each recording's own is estimated)."""
    ref = resources.files("sonarkit").joinpath("data/fls/default_model.json")
    try:
        d = json.loads(ref.read_text())
    except FileNotFoundError:
        return FLSModel()
    m = FLSModel.from_dict(d, "the shipped FLS model")
    m.background = None
    return m
