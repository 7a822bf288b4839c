"""``usdfacekey view`` and ``preview`` on the sample assets: what the page carries, bad input,
determinism, and the review animation (reopened with pxr)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from usd_helpers import copy_samples, sha

from usdfacekey.cli.main import main
from usdfacekey.review.viewer import GROUPS, build_manifest, quantise, shape_group
from usdfacekey.usdio.read import read_character
from usdfacekey.usdio.review import review_data


@pytest.fixture(scope="module")
def layers(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("review_cli")
    src, tgt = copy_samples(tmp)
    keys, plain = tmp / "keys.usda", tmp / "plain.usda"
    assert main(["generate", str(src), str(tgt), "-o", str(keys)]) == 0
    assert main(["generate", str(src), str(tgt), "-o", str(plain), "--method", "transfer"]) == 0
    return tmp, src, tgt, keys, plain


def _manifest(page):
    text = page.read_text(encoding="utf-8")
    m = re.search(r'<script type="application/json" id="review-manifest">(.*?)</script>', text, re.S)
    return json.loads(m.group(1)), text


def test_page_is_self_contained_and_carries_every_pane(layers, capsys):
    tmp, src, tgt, keys, plain = layers
    out = tmp / "review.html"
    before = {p: sha(p) for p in (src, tgt, keys, plain)}
    capsys.readouterr()
    assert main(["view", str(keys), "--compare", str(plain), "--truth", str(keys), "-o", str(out)]) == 0
    assert "open it in a browser" in capsys.readouterr().out
    assert {p: sha(p) for p in before} == before                     # inputs untouched
    manifest, text = _manifest(out)
    # nothing is fetched: no external URL, no src= / href= to anything
    assert not re.search(r"\b(src|href)\s*=", text)
    assert "http://" not in text and "https://" not in text
    assert [p["key"] for p in manifest["panes"]] == ["layer", "compare1", "truth", "source"]
    assert [p["kind"] for p in manifest["panes"]] == ["layer", "compare", "truth", "source"]
    # the source comes from the layer's provenance; it has its own mesh (other units)
    assert manifest["panes"][3]["mesh"] != manifest["panes"][0]["mesh"]
    assert manifest["panes"][1]["mesh"] == manifest["panes"][0]["mesh"] == "target"
    char = read_character(str(keys))
    assert [s["name"] for s in manifest["shapes"]][:len(char.shape_names)] == char.shape_names
    assert {s["group"] for s in manifest["shapes"]} <= set(GROUPS)
    facts = {s["name"]: s["facts"] for s in manifest["shapes"]}
    gen = facts["mouthStretchLeft"]["layer"]
    assert gen["kind"] == "generated" and gen["method"] == "mapped"
    assert gen["sourceShape"] == "mouthStretchLeft" and isinstance(gen["regionWeights"], dict)
    assert facts["mouthStretchLeft"]["compare1"]["method"] == "transfer"
    assert facts["jawOpen"]["layer"]["kind"] == "artist"
    assert manifest["facts"]["method"] == "mapped" and manifest["facts"]["tool"] == "usdfacekey"
    # the inbetween of the source's mouthPucker travels with it (generated too)
    subs = manifest["panes"][0]["shapes"]["mouthPucker"]["subs"]
    assert [s["w"] for s in subs] == [0.5, 1.0] and subs[0]["name"] == "half"


def test_offsets_survive_the_quantisation(layers):
    """Decode the page's blob as the page does and compare with the layer's offsets (mm)."""
    tmp, _, _, keys, _ = layers
    data = review_data(str(keys), anchor=str(tmp))
    manifest, blob = build_manifest(data)
    import base64
    raw = base64.b64decode(blob)
    char = read_character(str(keys))
    mm = 1000 * char.meters_per_unit
    n = char.point_count

    def typed(ref):
        return np.frombuffer(raw, dtype=ref[0], count=ref[2], offset=ref[1])

    rest = typed(manifest["meshes"]["target"]["points"]).reshape(-1, 3)
    assert np.allclose(rest, char.points * mm, atol=1e-3)
    for s in char.shapes:
        enc = manifest["panes"][0]["shapes"][s.name]
        keep = np.unpackbits(typed(enc["mask"]), bitorder="little")[:n].astype(bool)
        full = next(x for x in enc["subs"] if x["w"] == 1.0)
        dense = np.zeros((n, 3))
        dense[keep] = typed(full["q"]).reshape(-1, 3) * full["scale"]
        err = np.abs(dense - s.offsets * mm).max()
        assert err <= max(enc["qerr"], 5e-4) + 1e-9, s.name
        assert err < 1e-3 * max(enc["peak"], 1)


def test_quantise_drops_still_points_and_bounds_the_error():
    rng = np.random.default_rng(0)
    off = np.zeros((100, 3))
    off[:10] = rng.normal(size=(10, 3)) * 5
    ib = np.zeros((100, 3))
    ib[95] = [0, 0, 1]
    keep, subs, err = quantise(off, [("mid", 0.5, ib)])
    assert keep.sum() == 11 and keep[95]
    assert err <= subs[0][3] / 2 + 1e-12
    assert [s[0] for s in subs] == [1.0, 0.5]
    assert shape_group("jawOpen") == "jaw" and shape_group("cheekRaiser_L") == "cheek"
    assert shape_group("tongueOut") == "other"


def test_page_is_deterministic(layers):
    tmp, _, _, keys, plain = layers
    a, b = tmp / "a.html", tmp / "b.html"
    for out in (a, b):
        assert main(["view", str(keys), "--compare", str(plain), "-o", str(out)]) == 0
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.parametrize("args, words", [
    (["view", "{tmp}/missing.usda"], "does not exist"),
    (["view", "{keys}", "-o", "{tmp}/nofolder/r.html"], "folder does not exist"),
    (["view", "{keys}", "-o", "{tmp}/r.txt"], "must end in .html"),
    (["view", "{keys}", "--compare", "{tmp}/nope.usda", "-o", "{tmp}/r.html"], "does not exist"),
    (["view", "{keys}", "--shapes", "jawOpen,noSuchShape", "-o", "{tmp}/r.html"], "noSuchShape"),
    (["view", "{keys}", "--usd", "{keys}", "-o", "{tmp}/r.html"], "input"),
    (["view", "{keys}", "--frames-per-shape", "4", "-o", "{tmp}/r.html"], "--usd"),
    (["view", "{keys}", "--usd", "{tmp}/anim_bad.usda", "--frames-per-shape", "3", "-o",
      "{tmp}/r.html"], "even"),
    (["preview", "{keys}", "-o", "{keys}"], "not a folder"),
    (["preview", "{keys}", "-o", "{tmp}/p", "--shapes", "bogus"], "bogus"),
    (["generate", "{src}", "{tgt}", "-o", "{tmp}/g.usda", "--review-animation", "{tgt}"], "input"),
])
def test_bad_input_is_one_line_and_exit_2(layers, capsys, args, words):
    tmp, src, tgt, keys, plain = layers
    argv = [a.format(tmp=tmp, keys=keys, src=src, tgt=tgt) for a in args]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("usdfacekey: error:") and words in err[-1], err
    assert "Traceback" not in "\n".join(err)


def test_review_animation_steps_through_every_generated_shape(layers, capsys):
    from pxr import Sdf, Usd, UsdSkel
    tmp, src, tgt, _, _ = layers
    out, anim = tmp / "keys_anim.usda", tmp / "keys_review.usda"
    capsys.readouterr()
    assert main(["generate", str(src), str(tgt), "-o", str(out), "--review-animation", str(anim),
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    generated = summary["generated"]
    assert summary["review_animation"]["order"] == generated
    # the main output is what generate writes without the option
    plain_out = tmp / "keys_noanim.usda"
    assert main(["generate", str(src), str(tgt), "-o", str(plain_out)]) == 0
    assert out.read_bytes().replace(b"keys_anim", b"") == plain_out.read_bytes().replace(b"keys_noanim", b"")

    layer = Sdf.Layer.FindOrOpen(str(anim))
    assert list(layer.subLayerPaths) == ["./" + out.name]
    record = dict(layer.customLayerData)["usdfacekey"]
    assert record["kind"] == "reviewAnimation"
    assert list(record["order"]) == generated
    first, last = record["frameRange"]
    assert (layer.startTimeCode, layer.endTimeCode) == (first, last)
    assert last - first == len(generated) * record["framesPerShape"]

    stage = Usd.Stage.Open(str(anim))
    mesh = stage.GetPrimAtPath("/SampleTarget/Geom/Face")
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root.Find(mesh), Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(UsdSkel.BindingAPI(mesh).GetInheritedSkeleton())
    anim_query = query.GetAnimQuery()
    assert str(anim_query.GetPrim().GetPath()) == record["animation"]
    assert list(anim_query.GetBlendShapeOrder()) == generated
    # the mesh's skinning query maps the animation's shapes onto its own list
    skinning = cache.GetSkinningQuery(mesh)
    mesh_names = list(UsdSkel.BindingAPI(mesh).GetBlendShapesAttr().Get())
    assert set(generated) <= set(mesh_names)
    for k, name in enumerate(generated):
        start, peak, end = record["frames"][name]
        assert first <= start < peak < end <= last
        weights = np.asarray(anim_query.ComputeBlendShapeWeights(Usd.TimeCode(peak)))
        expected = np.zeros(len(generated))
        expected[k] = 1.0
        assert np.array_equal(weights, expected), name
        assert np.all(np.asarray(anim_query.ComputeBlendShapeWeights(Usd.TimeCode(start))) == 0)
        mapped = skinning.GetBlendShapeMapper().Remap(anim_query.ComputeBlendShapeWeights(
            Usd.TimeCode(peak)))
        on_mesh = np.asarray(mapped)
        assert on_mesh[mesh_names.index(name)] == 1.0 and on_mesh.sum() == 1.0
    # rerunning replaces the review layer it wrote; the main layer's bytes stay
    before = out.read_bytes()
    assert main(["view", str(out), "-o", str(tmp / "anim.html"), "--usd", str(anim),
                 "--frames-per-shape", "4"]) == 0
    assert out.read_bytes() == before
    assert dict(Sdf.Layer.OpenAsAnonymous(str(anim)).customLayerData)["usdfacekey"]["framesPerShape"] == 4


def test_preview_writes_shaded_sheets(layers, capsys):
    pytest.importorskip("matplotlib")
    import matplotlib.image
    tmp, _, _, keys, plain = layers
    folder = tmp / "preview"
    capsys.readouterr()
    assert main(["preview", str(keys), "-o", str(folder), "--shapes", "jawOpen,mouthStretchLeft",
                 "--compare", str(plain), "--truth", str(keys)]) == 0
    files = sorted(p.name for p in folder.iterdir())
    assert files == ["overview_compare1.png", "overview_layer.png", "overview_truth.png",
                     "sheet_jawOpen.png", "sheet_mouthStretchLeft.png"]
    img = matplotlib.image.imread(str(folder / "sheet_jawOpen.png"))[..., :3]
    background = np.array([0x1d, 0x20, 0x25]) / 255
    drawn = np.abs(img - background).max(axis=-1) > 0.03
    assert drawn.mean() > 0.2                                   # faces, not an empty sheet
    assert len(np.unique(np.round(img[drawn] * 255), axis=0)) > 200   # shaded


def test_preview_without_matplotlib_is_a_clear_error(layers, capsys, monkeypatch):
    import sys
    tmp, _, _, keys, _ = layers
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    capsys.readouterr()
    assert main(["preview", str(keys), "-o", str(tmp / "nompl")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("usdfacekey: error:") and "matplotlib" in err[-1]
    assert not (tmp / "nompl").exists()
