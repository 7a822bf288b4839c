"""``usdfacekey evaluate`` and ``usdfacekey regions`` on the sample assets.

The truth is built here: ``generate`` (mapped) over the sample target, so the
composed layer holds every source shape; evaluating with the target's four
artist shapes as --train must then give mapped == truth (error ~0) while
plain transfer differs.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from usd_helpers import copy_samples

from usdfacekey.cli.main import main
from usdfacekey.usdio.read import read_character

TRAIN = "eyeBlinkLeft,jawOpen,mouthSmileLeft,mouthSmileRight"


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evaluate")
    src, tgt = copy_samples(tmp)
    truth = tmp / "truth.usda"
    assert main(["generate", str(src), str(tgt), "-o", str(truth)]) == 0
    return tmp, src, tgt, truth


def test_evaluate_table_and_json(samples, capsys):
    tmp, src, _, truth = samples
    out_json = tmp / "report.json"
    capsys.readouterr()
    code = main(["evaluate", str(src), str(truth), "--train", TRAIN, "--json", str(out_json),
                 "--variants", "published,styled-gain"])
    out = capsys.readouterr().out
    assert code == 0
    assert "training shapes exact: yes" in out
    for word in ("method", "rms", "cosine", "peak", "flips", "zero", "transfer", "mapped", "per shape",
                 "per region"):
        assert word in out
    report = json.loads(out_json.read_text())
    for key in ("source", "truth", "training", "held_out", "zero", "methods", "training_exact", "regions",
                "meters_per_unit", "timings"):
        assert key in report
    assert report["training"] == TRAIN.split(",")
    assert len(report["held_out"]) == 24 and not set(report["held_out"]) & set(report["training"])
    assert set(report["methods"]) == {"transfer", "mapped", "published", "styled-gain"}
    for name, m in report["methods"].items():
        assert m["training_exact"] and m["training_max_error_mm"] == 0.0, name
        for key in ("mean", "summary", "shapes", "regions", "time_s", "options"):
            assert key in m
        for metric in ("rms", "moving", "leak", "cosine", "peak", "flips"):
            assert metric in m["mean"]
        assert set(m["shapes"]) == set(report["held_out"])
        assert set(m["regions"][report["held_out"][0]]) <= set(report["regions"]["names"])
    # the truth IS the mapped output: mapped is exact, plain transfer is not
    mapped, transfer = report["methods"]["mapped"]["mean"], report["methods"]["transfer"]["mean"]
    assert mapped["rms"] < 1e-3 and mapped["cosine"] > 0.9999
    assert transfer["rms"] > 0.05
    assert report["zero"]["mean"]["rms"] > transfer["rms"]
    assert report["methods"]["transfer"]["summary"]["rms_ratio"] == pytest.approx(1.0)


@pytest.mark.parametrize("args, words", [
    (["--train", "jawOpen,noSuchShape"], "noSuchShape"),
    (["--train", ""], "at least one"),
    (["--train", TRAIN, "--variants", "bogus"], "bogus"),
])
def test_evaluate_bad_input_one_line_exit_2(samples, capsys, args, words):
    _, src, _, truth = samples
    capsys.readouterr()
    assert main(["evaluate", str(src), str(truth), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("usdfacekey: error:") and words in err[-1]
    assert "Traceback" not in "\n".join(err)


def test_evaluate_preview_pngs(samples, capsys):
    pytest.importorskip("matplotlib")
    tmp, src, _, truth = samples
    folder = tmp / "preview"
    assert main(["evaluate", str(src), str(truth), "--train", TRAIN, "--preview", str(folder),
                 "--max-sheets", "2"]) == 0
    out = capsys.readouterr().out
    assert "learning curve" in out
    files = sorted(p.name for p in folder.iterdir())
    assert "error_per_shape.png" in files and "learning_curve.png" in files
    sheets = [f for f in files if f.startswith("sheet_")]
    assert len(sheets) == 2
    for f in files:
        assert (folder / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_regions_layer_partition_and_generate_reads_it(samples, capsys):
    tmp, src, tgt, _ = samples
    out = tmp / "regions.usda"
    capsys.readouterr()
    assert main(["regions", str(src), str(tgt), "-o", str(out), "--count", "4", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    char = read_character(str(out))
    assert char.region_source.startswith("primvar") or "faceRegion" in char.region_source
    assert len(char.face_regions) == char.face_count
    assert char.face_regions.min() >= 0 and char.face_regions.max() < len(char.region_names)
    assert sum(summary["regions"].values()) == char.face_count
    assert set(summary["regions"]) == set(char.region_names)
    # the layer sublayers the target by relative path and copies its metadata
    from pxr import Sdf
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["./" + tgt.name]
    assert layer.pseudoRoot.GetInfo("metersPerUnit") == Sdf.Layer.FindOrOpen(str(tgt)).pseudoRoot.GetInfo(
        "metersPerUnit")
    keys = tmp / "keys_auto.usda"
    assert main(["generate", str(src), str(out), "-o", str(keys), "--json"]) == 0
    gen = json.loads(capsys.readouterr().out)
    assert set(gen["regions"]) == set(char.region_names)
    assert sum(gen["regions"].values()) == char.face_count


@pytest.mark.parametrize("algorithm", ["patterns", "segment"])
def test_regions_deterministic_and_connected(samples, algorithm):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from usdfacekey.regions.segmentation import face_adjacency
    tmp, src, tgt, _ = samples
    a, b = tmp / f"ra_{algorithm}.usda", tmp / f"rb_{algorithm}.usda"
    assert main(["regions", str(src), str(tgt), "-o", str(a), "--algorithm", algorithm]) == 0
    assert main(["regions", str(src), str(tgt), "-o", str(b), "--algorithm", algorithm]) == 0
    assert a.read_bytes().replace(a.name.encode(), b"") == b.read_bytes().replace(b.name.encode(), b"")
    char = read_character(str(a))
    pairs = face_adjacency(char.mesh.triangles, char.mesh.triangle_face)
    for r in range(len(char.region_names)):
        inside = char.face_regions == r
        keep = inside[pairs[:, 0]] & inside[pairs[:, 1]]
        e = pairs[keep]
        g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(char.face_count,) * 2)
        _, comp = connected_components(g, directed=False)
        assert len(np.unique(comp[inside])) == 1, char.region_names[r]


def test_preview_without_matplotlib_is_a_clear_error(samples, capsys, monkeypatch):
    import sys
    tmp, src, _, truth = samples
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)     # import matplotlib -> ImportError
    capsys.readouterr()
    assert main(["evaluate", str(src), str(truth), "--train", TRAIN, "--preview", str(tmp / "nompl")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "matplotlib" in err[-1] and "preview" in err[-1]
    assert not (tmp / "nompl").exists()


def test_evaluate_with_automatic_regions(samples, capsys):
    _, src, _, truth = samples
    out = samples[0] / "auto.json"
    assert main(["evaluate", str(src), str(truth), "--train", TRAIN, "--regions", "auto", "--count", "4",
                 "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["regions"]["used_by_methods"] == "automatic"
    assert report["regions"]["method_region_names"] != report["regions"]["names"]
    assert report["training_exact"]


def test_evaluate_mapped_is_what_generate_writes_across_topologies(tmp_path):
    """ICT -> MakeHuman: evaluate's mapped prediction equals generate's output (float32 storage)."""
    from shared_data import data_path

    from usdfacekey.jobs.evaluate import load_pair, run_variant
    src, train_file, truth = (str(data_path(n)) for n in
                              ("ict_source.usdc", "makehuman_head_train.usdc", "makehuman_head.usdc"))
    markers = str(data_path("markers_ict_makehuman.json"))
    keys = tmp_path / "keys.usdc"
    train = ["browInnerUp", "eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthFunnel", "mouthPucker",
             "mouthSmileLeft", "mouthSmileRight"]
    shapes = "jawLeft,mouthLeft,eyeWideLeft"
    assert main(["generate", src, train_file, "--markers", markers, "-o", str(keys), "--shapes", shapes]) == 0
    pair = load_pair(src, truth, markers, cache_path=str(tmp_path / "keys.facekey-corr.npz"))
    result, _ = run_variant(pair, "mapped", train)
    generated = read_character(str(keys))
    scale = float(np.abs(pair.truth.points).max())
    for name in shapes.split(","):
        diff = np.abs(generated.shape(name).offsets - result.offsets[pair.names.index(name)]).max()
        assert diff < 1e-6 * scale, name
