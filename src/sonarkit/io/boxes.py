"""Annotated object boxes of FLS pictures: our ``boxes.json`` and folders of XML annotations.

``sonarkit fls classify --boxes`` scores which annotated boxes the obstacles hit. The boxes come as

* our JSON, ``{"frames": {"FRAME.png": [{"name", "x", "y", "w", "h"}, ...]}}`` (pixels of the
  picture, ``x`` the left column, ``y`` the top row), or
* a folder of XML files, one per picture, as LabelImg and most annotation tools write them
  (Pascal VOC: ``<annotation><filename>``, ``<object><name>`` and ``<bndbox>`` with ``xmin``,
  ``ymin``, ``xmax``, ``ymax``), or with ``<bndbox>`` holding ``x``, ``y``, ``w``, ``h`` as the
  marine-debris FLS data sets of Valdenegro-Toro et al. do (their ``BoxAnnotations`` folders).

:func:`read_boxes` returns ``{picture name: [box, ...]}`` either way. A picture is named by the
XML's ``<filename>`` or, without one, by the XML file's own name with ``.png``. Unreadable XML
files are skipped with one warning (how many, the first and why); a file over 1 MB is not
parsed (no annotation of a picture is that large), nor one that declares a DTD or entities.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path, PureWindowsPath
from typing import Dict, List

from ..core.errors import InputError

__all__ = ["read_boxes", "read_xml_boxes", "check_boxes"]

MAX_XML_BYTES = 1 << 20
#: no box coordinate or size beyond this many pixels (no picture is that large: a mistake)
MAX_BOX_PX = 1e6


def _number(el, key):
    node = el.find(key)
    if node is None or node.text is None:
        raise ValueError(f"no <{key}>")
    v = float(node.text.strip())
    if not math.isfinite(v):
        raise ValueError(f"<{key}> is {node.text.strip()[:20]}")
    return v


def _refuse_declarations(data: bytes) -> None:
    """``ValueError`` when the document declares a DTD or entities (no annotation needs them;
    entity declarations are how XML bombs expand, and expat before 2.4 has no limit of its own):
    found by expat itself, whatever the document's encoding."""
    import xml.parsers.expat as expat

    def refuse(*_args):
        raise ValueError("declares a DTD or entities (not read)")

    p = expat.ParserCreate()
    p.StartDoctypeDeclHandler = refuse
    p.EntityDeclHandler = refuse
    try:
        p.Parse(data, True)
    except (expat.ExpatError, LookupError) as exc:        # LookupError: an unknown encoding
        raise ValueError(f"not XML ({exc})") from None


def read_xml_boxes(path: Path) -> tuple:
    """``(picture name, [box, ...])`` of one XML annotation file (see the module docstring).
    Raises ``ValueError`` naming what is wrong."""
    import xml.etree.ElementTree as ET

    path = Path(path)
    size = path.stat().st_size
    if size > MAX_XML_BYTES:
        raise ValueError(f"{size} bytes, over {MAX_XML_BYTES}")
    data = path.read_bytes()
    _refuse_declarations(data)
    try:
        root = ET.fromstring(data)
    except (ET.ParseError, LookupError) as exc:           # LookupError: an unknown encoding
        raise ValueError(f"not XML ({exc})") from None
    if root.tag != "annotation":
        raise ValueError(f"its root is <{str(root.tag)[:40]}>, not <annotation>")
    fn = (root.findtext("filename") or "").strip()
    name = PureWindowsPath(fn).name if fn else ""         # a Windows or a POSIX path: its last part
    name = name or path.stem + ".png"
    boxes = []
    for j, obj in enumerate(root.findall("object")):
        bb = obj.find("bndbox")
        if bb is None:
            raise ValueError(f"object {j} has no <bndbox>")
        try:
            if bb.find("xmin") is not None:
                x0, y0, x1, y1 = (_number(bb, k) for k in ("xmin", "ymin", "xmax", "ymax"))
                x, y, w, h = x0, y0, x1 - x0, y1 - y0
            else:
                x, y, w, h = (_number(bb, k) for k in ("x", "y", "w", "h"))
        except ValueError as exc:
            raise ValueError(f"object {j}: {exc}") from None
        if not (math.isfinite(w) and math.isfinite(h)) or w <= 0 or h <= 0:
            raise ValueError(f"object {j} has a width or height of {w:g} x {h:g}")
        if max(abs(x), abs(y), w, h) > MAX_BOX_PX:
            raise ValueError(f"object {j} lies beyond any picture ({MAX_BOX_PX:g} pixels)")
        boxes.append({"name": (obj.findtext("name") or str(j)).strip(), "x": x, "y": y, "w": w, "h": h})
    return name, boxes


def check_boxes(path, frames: dict) -> None:
    """Every frame's boxes a list of ``{"x", "y", "w", "h"}`` (finite numbers, ``w`` and ``h``
    positive): one line naming the file, the frame and the box otherwise."""
    for name, bx in frames.items():
        if not isinstance(bx, list):
            raise InputError(f"{path}: the boxes of {name} are not a list")
        for j, b in enumerate(bx):
            if not isinstance(b, dict):
                raise InputError(f"{path}: box {j} of {name} is not an object")
            for key in ("x", "y", "w", "h"):
                v = b.get(key)
                try:
                    ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
                except OverflowError:                  # an integer beyond any float
                    ok = False
                if not ok:
                    raise InputError(f"{path}: box {j} of {name} needs a number '{key}', not {str(v)[:40]}")
            if b["w"] <= 0 or b["h"] <= 0:
                raise InputError(f"{path}: box {j} of {name} has a width or height of {b['w']} x {b['h']}")
            big = next((k for k in ("x", "y", "w", "h") if abs(b[k]) > MAX_BOX_PX), None)
            if big is not None:
                raise InputError(f"{path}: box {j} of {name} has '{big}' {b[big]:g}, beyond any picture "
                                 f"({MAX_BOX_PX:g} pixels)")


def read_boxes(path) -> Dict[str, List[dict]]:
    """The annotated boxes at ``path``: our JSON file or a folder of XML annotations (see the
    module docstring), as ``{picture name: [{"name", "x", "y", "w", "h"}, ...]}``. A user's mistake
    (no such file, not JSON, a bad box, a folder without one readable XML file) is an
    :class:`~sonarkit.core.errors.InputError` of one line."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() == ".xml" and p.is_file())
        if not files:
            raise InputError(f"{path}: a boxes folder needs XML annotation files (*.xml); none found")
        frames, bad = {}, []
        for p in files:
            try:
                name, bx = read_xml_boxes(p)
            except (OSError, ValueError) as exc:
                bad.append((p.name, str(exc)))
                continue
            frames.setdefault(name, []).extend(bx)
        if bad:
            warnings.warn(f"{path}: {len(bad)} of {len(files)} XML annotation file(s) unreadable and left out "
                          f"(the first, {bad[0][0]}: {bad[0][1][:120]})")
        if not frames:
            raise InputError(f"{path}: none of its {len(files)} XML files is a readable annotation")
        return frames
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such boxes file") from None
    except (OSError, ValueError, RecursionError) as exc:
        raise InputError(f"{path}: not a JSON boxes file ({exc.__class__.__name__})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("frames"), dict):
        raise InputError(f"{path}: needs {{\"frames\": {{\"FRAME.png\": [{{\"x\", \"y\", \"w\", \"h\"}}]}}}}")
    check_boxes(path, doc["frames"])
    return doc["frames"]
