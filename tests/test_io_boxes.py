"""Annotated boxes for ``fls classify --boxes``: our JSON and folders of XML annotations."""

import json
import warnings

import numpy as np
import pytest

from clihelp import one_line_error, run
from conftest import real_file
from sonarkit.core.errors import InputError
from sonarkit.io.boxes import MAX_XML_BYTES, read_boxes, read_xml_boxes

VOC = """<annotation><folder>Images</folder><filename>{name}</filename>
<size><width>320</width><height>480</height><depth>1</depth></size>
<object><name>Tire</name><bndbox><xmin>10</xmin><ymin>20</ymin><xmax>50</xmax><ymax>80</ymax></bndbox></object>
<object><name>Can</name><bndbox><xmin>100.5</xmin><ymin>200</ymin><xmax>110.5</xmax><ymax>230</ymax></bndbox></object>
</annotation>"""

XYWH = """<?xml version="1.0" ?><annotation><filename>{name}</filename>
<source><annotation>COCO Format - x y w h</annotation></source>
<object><name>Tire</name><bndbox><x>10</x><y>20</y><w>40</w><h>60</h></bndbox></object>
<object><name>Can</name><bndbox><x>100.5</x><y>200</y><w>10</w><h>30</h></bndbox></object>
</annotation>"""

ALPHABET = b" 0123456789.-<>/xyzwh?!=\"ENTITYDOCencoding"

WANT = [{"name": "Tire", "x": 10.0, "y": 20.0, "w": 40.0, "h": 60.0},
        {"name": "Can", "x": 100.5, "y": 200.0, "w": 10.0, "h": 30.0}]


def test_voc_corners_and_xywh_boxes_read_alike(tmp_path):
    a, b = tmp_path / "a.xml", tmp_path / "b.xml"
    a.write_text(VOC.format(name="f1.png"))
    b.write_text(XYWH.format(name="sub/f2.png"))
    assert read_xml_boxes(a) == ("f1.png", WANT)
    assert read_xml_boxes(b) == ("f2.png", WANT)           # the picture's name, not its folder
    # without <filename>, the XML file's own name with .png
    w = tmp_path / "win.xml"                                 # a Windows path, and objects nested in one
    w.write_text(VOC.format(name="C:\\data\\f3.png").replace("</object>", "<object><name>x</name></object></object>", 1))
    assert read_xml_boxes(w) == ("f3.png", WANT)
    w.unlink()
    c = tmp_path / "frame-7.xml"
    c.write_text(VOC.format(name="").replace("<filename></filename>", ""))
    assert read_xml_boxes(c)[0] == "frame-7.png"
    frames = read_boxes(tmp_path)
    assert frames == {"f1.png": WANT, "f2.png": WANT, "frame-7.png": WANT}


def test_bad_xml_files_are_left_out_with_one_warning(tmp_path):
    (tmp_path / "good.xml").write_text(VOC.format(name="g.png"))
    (tmp_path / "cut.xml").write_text(VOC.format(name="c.png")[:120])
    (tmp_path / "neg.xml").write_text(VOC.format(name="n.png").replace("<xmax>50</xmax>", "<xmax>5</xmax>"))
    (tmp_path / "nan.xml").write_text(XYWH.format(name="z.png").replace("<w>40</w>", "<w>nan</w>"))
    (tmp_path / "big.xml").write_bytes(b"<annotation>" + b" " * MAX_XML_BYTES + b"</annotation>")
    (tmp_path / "notes.txt").write_text("not an annotation")
    bomb = ('<?xml version="1.0"?><!DOCTYPE a [<!ENTITY l "lol"><!ENTITY l2 "&l;&l;&l;&l;&l;&l;&l;&l;">'
            '<!ENTITY l3 "&l2;&l2;&l2;&l2;&l2;&l2;&l2;&l2;">]><annotation><filename>&l3;</filename></annotation>')
    (tmp_path / "bomb.xml").write_text(bomb)
    (tmp_path / "bomb16.xml").write_bytes(bomb.replace('<?xml version="1.0"?>', "").encode("utf-16"))
    (tmp_path / "enc.xml").write_bytes(b'<?xml version="1.0" encoding="bogus"?><annotation/>')
    (tmp_path / "cfg.xml").write_text("<config><object/></config>")
    (tmp_path / "inf.xml").write_text(VOC.format(name="i.png").replace("<xmin>10</xmin>", "<xmin>-1e308</xmin>")
                                      .replace("<xmax>50</xmax>", "<xmax>1e308</xmax>"))
    with pytest.warns(UserWarning) as rec:
        frames = read_boxes(tmp_path)
    assert frames == {"g.png": WANT}
    msgs = [str(w.message) for w in rec]
    assert len(msgs) == 1 and "9 of 10 XML annotation file(s) unreadable" in msgs[0]
    for bad in ("big.xml", "bomb.xml", "bomb16.xml", "enc.xml", "cfg.xml", "inf.xml", "cut.xml", "nan.xml", "neg.xml"):
        with pytest.raises(ValueError):
            read_xml_boxes(tmp_path / bad)


def test_a_folder_without_readable_annotations_is_one_error(tmp_path):
    with pytest.raises(InputError, match="none found"):
        read_boxes(tmp_path)
    (tmp_path / "x.xml").write_text("<annotation><object><name>a</name></object></annotation>")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InputError, match="none of its 1 XML files"):
            read_boxes(tmp_path)
    with pytest.raises(InputError, match="no such boxes file"):
        read_boxes(tmp_path / "missing.json")
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 200000)
    with pytest.raises(InputError, match="not a JSON boxes file"):
        read_boxes(deep)


def test_mutated_xml_gives_boxes_a_warning_or_our_error(tmp_path):
    """Seeded fuzz: byte flips, cuts and splices of a valid annotation give boxes, a warning or an
    InputError, never another exception."""
    rng = np.random.default_rng(11)
    base = XYWH.format(name="f.png").encode()
    outcomes = {"boxes": 0, "error": 0}
    for k in range(200):
        d = tmp_path / f"m{k}"
        d.mkdir()
        b = bytearray(base)
        for _ in range(int(rng.integers(1, 3))):
            op = rng.choice(4, p=[0.45, 0.1, 0.3, 0.15])
            i = int(rng.integers(len(b)))
            if op == 0:                                   # a character of the annotation's own kind
                b[i] = ALPHABET[int(rng.integers(len(ALPHABET)))]
            elif op == 1:
                b = b[:i]
            elif op == 2:
                b[i:i] = bytes(ALPHABET[j] for j in rng.integers(0, len(ALPHABET), int(rng.integers(1, 4))))
            else:                                         # any byte
                b[i] = int(rng.integers(256))
            if not b:
                break
        (d / "f.xml").write_bytes(bytes(b))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                frames = read_boxes(d)
            except InputError:
                outcomes["error"] += 1
                continue
        outcomes["boxes"] += 1
        for name, bx in frames.items():
            for box in bx:
                assert box["w"] > 0 and box["h"] > 0
    assert outcomes["boxes"] > 0 and outcomes["error"] > 0, outcomes


def test_cli_scores_the_aris_frames_from_their_xml_annotations(tmp_path, capsys):
    """The data set's own XML annotations (x y w h) of the three sample frames, written from our
    boxes.json, score exactly as the JSON does."""
    aris = real_file("aris", "boxes.json").parent
    doc = json.loads((aris / "boxes.json").read_text())["frames"]
    xml = tmp_path / "BoxAnnotations"
    xml.mkdir()
    for name, bx in doc.items():
        objs = "".join(f"<object><name>{b['name']}</name><bndbox><x>{b['x']}</x><y>{b['y']}</y><w>{b['w']}</w>"
                       f"<h>{b['h']}</h></bndbox></object>" for b in bx)
        (xml / (name[:-4] + ".xml")).write_text(f"<annotation><filename>{name}</filename>{objs}</annotation>")
    got = {}
    for tag, boxes in (("json", aris / "boxes.json"), ("xml", xml)):
        code, _, err = run(["fls", "classify", str(aris), "--out", str(tmp_path / tag), "--boxes", str(boxes),
                            "--no-images"], capsys)
        assert code == 0, err
        got[tag] = json.loads((tmp_path / tag / "frames.json").read_text())["boxes_summary"]
    assert got["xml"] == got["json"] and got["xml"]["boxes"] == 6
    code, _, err = run(["fls", "classify", str(aris), "--out", str(tmp_path / "e"), "--boxes", str(tmp_path / "e0")],
                       capsys)
    assert one_line_error(code, err)


def test_boxes_beyond_any_picture_are_refused_and_boxes_off_their_picture_named(tmp_path, capsys):
    from sonarkit.io.boxes import MAX_BOX_PX

    p = tmp_path / "b.json"
    for field in ("x", "y", "w", "h"):
        box = {"x": 1.0, "y": 2.0, "w": 3.0, "h": 4.0, field: 1e300}
        p.write_text(json.dumps({"frames": {"f.png": [box]}}))
        with pytest.raises(InputError, match=f"'{field}' 1e\\+300, beyond any picture"):
            read_boxes(p)
    p.write_text(json.dumps({"frames": {"f.png": [{"x": -2 * MAX_BOX_PX, "y": 0, "w": 1, "h": 1}]}}))
    with pytest.raises(InputError, match="beyond any picture"):
        read_boxes(p)
    x = tmp_path / "xml"
    x.mkdir()
    (x / "f.xml").write_text(VOC.format(name="f.png").replace("<xmax>50</xmax>", "<xmax>5e9</xmax>"))
    with pytest.warns(UserWarning, match="object 0 lies beyond any picture"), \
            pytest.raises(InputError, match="none of its 1 XML files is a readable annotation"):
        read_boxes(x)
    # a box wholly outside its picture counts as missed, and one warning names it
    import cv2

    d = tmp_path / "pics"
    d.mkdir()
    cv2.imwrite(str(d / "f.png"), (np.random.default_rng(3).random((160, 100)) * 200 + 20).astype(np.uint8))
    boxes = [{"x": 5000, "y": 5000, "w": 10, "h": 10}, {"x": 10, "y": 10, "w": 20, "h": 20}]
    p.write_text(json.dumps({"frames": {"f.png": boxes}}))
    code, _, err = run(["fls", "classify", str(d), "--boxes", str(p), "--out", str(tmp_path / "o"), "--no-images"],
                       capsys)
    assert code == 0, err
    off = [ln for ln in err.splitlines() if "wholly outside their picture" in ln]
    assert len(off) == 1 and "1 box(es)" in off[0] and "box 0 of f.png" in off[0]
