"""`generate` across topologies: markers (JSON or USD), correspondence cache, CLI errors, real data."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt
from shared_data import data_path
from usd_helpers import ROOT, copy_samples, validation_messages

from usdfacekey import pipeline
from usdfacekey.engine.mesh import degenerate_triangles, triangle_cross
from usdfacekey.usdio.read import read_character
from usdfacekey.usdio.write import PROVENANCE_KEY

MESH = "/SampleTarget/Geom/Face"


def cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, "-m", "usdfacekey.cli.main", *map(str, args)], cwd=cwd,
                       capture_output=True, text=True, env=env)
    return p.returncode, p.stdout, p.stderr


def refine_quads(counts, indices, n):
    """Split every quad into 4 (edge midpoints + centre); old points keep their indices.

    Returns new counts, indices, the linear map ``W (n_new, n)`` (new points = W @ old)
    and the parent face of every new face.
    """
    assert np.all(counts == 4)
    quads = indices.reshape(-1, 4)
    rows, cols, vals = list(range(n)), list(range(n)), [1.0] * n
    edge_index = {}

    def mid(a, b):
        key = (min(a, b), max(a, b))
        if key not in edge_index:
            edge_index[key] = n + len(edge_index)
        return edge_index[key]

    faces, parents, centres = [], [], []
    for f, (a, b, c, d) in enumerate(quads):
        ab, bc, cd, da = mid(a, b), mid(b, c), mid(c, d), mid(d, a)
        centres.append((a, b, c, d))
        ctr = -len(centres)            # placeholder, numbered after the edges
        faces += [(a, ab, ctr, da), (ab, b, bc, ctr), (ctr, bc, c, cd), (da, ctr, cd, d)]
        parents += [f] * 4
    for (a, b), i in edge_index.items():
        rows += [i, i]
        cols += [a, b]
        vals += [0.5, 0.5]
    base = n + len(edge_index)
    for j, quad in enumerate(centres):
        rows += [base + j] * 4
        cols += list(quad)
        vals += [0.25] * 4
    faces = np.array(faces, dtype=np.int64)
    faces = np.where(faces < 0, base + (-faces - 1), faces)
    w = sp.csr_matrix((vals, (rows, cols)), shape=(base + len(centres), n))
    return np.full(len(faces), 4, np.int64), faces.ravel(), w, np.array(parents)


def make_refined_target(folder, src_path, tgt_path, name="refined.usda"):
    """A copy of the sample target with every quad split in 4: a different topology."""
    stage = Usd.Stage.Open(str(tgt_path))
    stage.GetRootLayer().Export(str(folder / name))
    stage = Usd.Stage.Open(str(folder / name))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(MESH))
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    counts2, indices2, w, parents = refine_quads(counts, indices, len(points))
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((w @ points).astype(np.float32)))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts2.astype(np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(indices2.astype(np.int32)))
    ext = mesh.GetExtentAttr()
    if ext.HasAuthoredValue():
        ext.Set(UsdGeom.PointBased.ComputeExtent(mesh.GetPointsAttr().Get()))
    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("faceRegion")
    pv.SetIndices(Vt.IntArray.FromNumpy(np.array(pv.GetIndices())[parents].astype(np.int32)))
    binding = UsdSkel.BindingAPI(mesh)
    for target in binding.GetBlendShapeTargetsRel().GetTargets():
        shape = UsdSkel.BlendShape(stage.GetPrimAtPath(target))
        offsets = np.array(shape.GetOffsetsAttr().Get(), dtype=np.float64)
        idx = shape.GetPointIndicesAttr().Get()
        dense = np.zeros_like(points)
        if idx is None or len(idx) == 0:
            dense[:] = offsets
        else:
            dense[np.array(idx)] = offsets
        shape.GetOffsetsAttr().Set(Vt.Vec3fArray.FromNumpy((w @ dense).astype(np.float32)))
        shape.GetPointIndicesAttr().Set(Vt.IntArray.FromNumpy(np.arange(w.shape[0], dtype=np.int32)))
    stage.GetRootLayer().Save()
    return folder / name, w.shape[0]


def sample_markers(count=24):
    """Marker pairs source i <-> refined target i (refinement keeps the old point indices)."""
    src = read_character(str(ROOT / "sample_assets" / "sample_source.usda"), read_regions=False)
    # Well spread: farthest-point sampling over the source neutral.
    pts = src.points
    chosen = [int(np.argmin(pts[:, 1]))]
    d = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    while len(chosen) < count:
        chosen.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(pts - pts[chosen[-1]], axis=1))
    return np.array(sorted(chosen)), np.array(sorted(chosen))


def write_markers_json(path, src_idx, tgt_idx):
    path.write_text(json.dumps({"source": "sample_source.usda", "target": "refined.usda",
                                "markers": [{"name": f"m{i}", "source": int(s), "target": int(t)}
                                            for i, (s, t) in enumerate(zip(src_idx, tgt_idx))]}))
    return path


def author_usd_markers(path, src_idx, tgt_idx):
    stage = Usd.Stage.Open(str(path))
    prim = stage.GetPrimAtPath(MESH)
    prim.ApplyAPI("FaceKeySettingsAPI")
    prim.GetAttribute("facekey:markerSourceIndices").Set(Vt.IntArray([int(i) for i in src_idx]))
    prim.GetAttribute("facekey:markerTargetIndices").Set(Vt.IntArray([int(i) for i in tgt_idx]))
    prim.GetAttribute("facekey:markerNames").Set(Vt.TokenArray([f"m{i}" for i in range(len(src_idx))]))
    stage.GetRootLayer().Save()


def flips(rest, offsets, triangles):
    n0 = triangle_cross(rest, triangles)
    n1 = triangle_cross(rest[None] + offsets, triangles)
    live = ~degenerate_triangles(rest, triangles)
    return ((np.einsum("mi,kmi->km", n0, n1) < 0) & live).sum(axis=1)


def write_refined_pair(folder):
    """The sample pair copied into ``folder``, its target refined, and markers between them:
    ``(src, tgt, refined, n_refined, markers, (src_idx, tgt_idx))``."""
    src, tgt = copy_samples(folder)
    refined, n_refined = make_refined_target(folder, src, tgt)
    s_idx, t_idx = sample_markers()
    markers = write_markers_json(folder / "markers.json", s_idx, t_idx)
    return src, tgt, refined, n_refined, markers, (s_idx, t_idx)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    folder = tmp_path_factory.mktemp("topo")
    return (folder, *write_refined_pair(folder))


def test_refined_pair_is_a_different_topology(pair):
    folder, src, tgt, refined, n_refined, *_ = pair
    s, r = read_character(str(src), read_regions=False), read_character(str(refined))
    assert not pipeline.same_topology(s, r)
    assert r.point_count == n_refined and r.face_count == 4 * s.face_count


def test_generate_cli_with_markers_file_and_cache(pair):
    folder, src, tgt, refined, n_refined, markers, _ = pair
    out = folder / "out" / "keys.usda"
    out.parent.mkdir(exist_ok=True)
    code, stdout, err = cli("generate", src, refined, "-o", out, "--markers", markers, "--json")
    assert code == 0, err
    s = json.loads(stdout)
    c = s["correspondence"]
    assert c["kind"] == "markers" and c["markers"] == "file" and c["cached"] is False
    assert 0.5 < c["coverage_non_rest_faces"] <= 1.0
    for k in ("fit_mean_mm", "fit_p95_mm", "seconds"):
        assert np.isfinite(c[k])
    # The units are handled by the similarity alone (cm source, dm target: ~0.1).
    assert 0.05 < c["similarity_scale"] < 0.2
    assert len(s["generated"]) == 24
    # Across topologies the contact step runs: the sample meshes have neither lid/lip markers
    # nor holes, which is said once on stderr, and nothing is corrected.
    contacts = s["contacts"]
    assert contacts["enabled"] is True and set(contacts["features"]) == {"eyeLeft", "eyeRight", "lips"}
    missing = {f for side in contacts["missing"].values() for f in side}
    assert missing == {"eyeLeft", "eyeRight", "lips"} and contacts["corrected"] == []
    assert sum("contacts not carried over" in line for line in err.splitlines()) == 1
    cache = folder / "out" / ("keys" + pipeline.CACHE_SUFFIX)
    assert cache.exists()
    layer = Sdf.Layer.FindOrOpen(str(out))
    prov = dict(layer.customLayerData)[PROVENANCE_KEY]
    assert prov["correspondence"]["key"] == c["key"]
    assert not validation_messages(out)
    first = out.read_bytes()
    # Reuse: same bytes, no recompute.
    code, stdout, err = cli("generate", src, refined, "-o", out, "--markers", markers, "--json")
    assert code == 0, err
    s2 = json.loads(stdout)
    assert s2["correspondence"]["cached"] is True
    assert s2["correspondence"]["key"] == c["key"]
    assert out.read_bytes() == first
    # --no-cache recomputes, same bytes again.
    code, stdout, err = cli("generate", src, refined, "-o", out, "--markers", markers, "--json",
                            "--no-cache")
    assert code == 0, err
    assert json.loads(stdout)["correspondence"]["cached"] is False
    assert out.read_bytes() == first


@pytest.mark.parametrize("method", ["transfer", "mapped"])
def test_refined_target_matches_the_original_target(pair, method):
    """Generate onto the refined copy ~ generate onto the original (same topology), on the
    original points, relative to each shape's largest offset (transfer measured <= 1.3%)."""
    folder, src, tgt, refined, n_refined, markers, _ = pair
    res = pipeline.run(src, refined, None, method=method, markers=markers, cache=False)
    base = pipeline.run(src, tgt, None, method=method)
    assert res.summary["generated"] == base.summary["generated"]
    assert res.summary["correspondence"]["coverage_triangles"] > 0.99
    out_ref, out_base = folder / f"{method}_ref.usda", folder / f"{method}_base.usda"
    pipeline.save_layer(res.layer, out_ref)
    pipeline.save_layer(base.layer, out_base)
    a, b = read_character(str(out_ref)), read_character(str(out_base))
    errors = {}
    for name in base.summary["generated"]:
        da, db = a.shape(name).offsets, b.shape(name).offsets
        assert np.all(np.isfinite(da))
        errors[name] = np.linalg.norm(da[:b.point_count] - db, axis=1).max() / \
            np.linalg.norm(db, axis=1).max()
    worst = sorted(errors.items(), key=lambda kv: -kv[1])[:6]
    if method == "transfer":
        # Measured 3.8% (jawForward): the locality mask's support comes through the
        # correspondence on the refined copy and is the identity on the original.
        assert max(errors.values()) < 0.04, worst
    else:
        # The mapped shapes depend on the triangulation more (mappings and automatic
        # weights are learned per triangle / per region vertex; a non-planar quad's two
        # triangles are not its four children's eight): measured median 4%, worst 21%
        # (cheekSquintLeft), the same with the engine's own translation and no fade.
        # With style="auto": measured median 4.1%, worst 14% (mouthFunnel); the confidence
        # fallback is continuous in the predicted ratio (when it was a switch, mouthPucker,
        # predicted level within rounding, fell back on one mesh only: 40%).
        assert np.median(list(errors.values())) < 0.06 and max(errors.values()) < 0.3, worst


def test_markers_in_usd_are_picked_up(pair, tmp_path):
    folder, src, tgt, refined, n_refined, markers, (s_idx, t_idx) = pair
    usd_target = tmp_path / "refined_markers.usda"
    usd_target.write_bytes(refined.read_bytes())
    author_usd_markers(usd_target, s_idx, t_idx)
    out = tmp_path / "keys.usda"
    code, stdout, err = cli("generate", src, usd_target, "-o", out, "--json", cwd=tmp_path)
    assert code == 0, err
    c = json.loads(stdout)["correspondence"]
    assert c["markers"] == "usd" and c["marker_count"] == len(s_idx)
    # The same pairs from the JSON file give the same correspondence.
    code, stdout2, err = cli("generate", src, usd_target, "-o", tmp_path / "k2.usda", "--json",
                             "--markers", markers)
    assert code == 0, err
    assert json.loads(stdout2)["correspondence"]["key"] == c["key"]
    code, out_text, _ = cli("inspect", usd_target, "--source", src)
    assert code == 0 and "present" in out_text


def _bad_marker_cases(pair, tmp_path):
    folder, src, tgt, refined, n_refined, markers, (s_idx, t_idx) = pair
    r = read_character(str(refined))
    mirror = np.array([int(np.argmin(np.linalg.norm(r.points - r.points[i] * [-1, 1, 1], axis=1)))
                       for i in t_idx])
    out_of_range = t_idx.copy()
    out_of_range[3] = 10 ** 6
    dup = s_idx.copy()
    dup[1] = dup[0]
    return {
        "out of range": (s_idx, out_of_range, "out of range"),
        "duplicated": (dup, t_idx, "duplicated"),
        "too few": (s_idx[:3], t_idx[:3], "at least 4"),
        "mirrored": (s_idx, mirror, "reflection"),
    }


@pytest.mark.parametrize("where", ["json", "usd"])
@pytest.mark.parametrize("case", ["out of range", "duplicated", "too few", "mirrored"])
def test_bad_markers_one_line_exit_2_no_output(pair, tmp_path, case, where):
    folder, src, tgt, refined, *_ = pair
    s_idx, t_idx, text = _bad_marker_cases(pair, tmp_path)[case]
    out = tmp_path / "keys.usda"
    if where == "json":
        bad = write_markers_json(tmp_path / "bad.json", s_idx, t_idx)
        args = ["generate", src, refined, "-o", out, "--markers", bad]
        where_text = "bad.json"
    else:
        target = tmp_path / "bad_target.usda"
        target.write_bytes(refined.read_bytes())
        author_usd_markers(target, s_idx, t_idx)
        args = ["generate", src, target, "-o", out]
        where_text = "bad_target.usda"
    code, stdout, err = cli(*args)
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if not ln.startswith("usdfacekey:   ")
             and "reading" not in ln and "computing" not in ln]
    assert len(lines) == 1, err
    assert text in lines[0] and where_text in lines[0] and MESH in lines[0], lines[0]
    assert "Traceback" not in err
    assert not out.exists()
    assert not (tmp_path / ("keys" + pipeline.CACHE_SUFFIX)).exists()


def test_usd_marker_arrays_of_unequal_length(pair, tmp_path):
    folder, src, tgt, refined, n_refined, markers, (s_idx, t_idx) = pair
    target = tmp_path / "unequal.usda"
    target.write_bytes(refined.read_bytes())
    author_usd_markers(target, s_idx, t_idx)
    stage = Usd.Stage.Open(str(target))
    stage.GetPrimAtPath(MESH).GetAttribute("facekey:markerTargetIndices").Set(
        Vt.IntArray([int(i) for i in t_idx[:-1]]))
    stage.GetRootLayer().Save()
    code, _, err = cli("generate", src, target, "-o", tmp_path / "k.usda")
    assert code == 2 and "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert "unequal.usda" in line and MESH in line and "facekey:markerTargetIndices" in line, line
    assert not (tmp_path / "k.usda").exists()


def test_missing_markers_is_a_clear_error(pair, tmp_path):
    folder, src, tgt, refined, *_ = pair
    code, _, err = cli("generate", src, refined, "-o", tmp_path / "k.usda")
    assert code == 2
    assert "topologies differ" in err and "--markers" in err and "facekey:markerSourceIndices" in err


def test_cached_usdc_is_byte_identical_in_process(pair, tmp_path):
    folder, src, tgt, refined, n_refined, markers, _ = pair
    out = tmp_path / "keys.usdc"
    a = pipeline.generate_file(src, refined, out, markers=markers)
    first = out.read_bytes()
    b = pipeline.generate_file(src, refined, out, markers=markers)
    assert not a.summary["correspondence"]["cached"] and b.summary["correspondence"]["cached"]
    assert out.read_bytes() == first
    c = pipeline.generate_file(src, refined, out, markers=markers, cache=False)
    assert not c.summary["correspondence"]["cached"]
    assert out.read_bytes() == first
    mode = os.stat(tmp_path / ("keys" + pipeline.CACHE_SUFFIX)).st_mode & 0o777
    assert mode == os.stat(out).st_mode & 0o777


def test_stale_cache_is_recomputed(pair, tmp_path):
    folder, src, tgt, refined, n_refined, markers, (s_idx, t_idx) = pair
    out = tmp_path / "keys.usdc"
    a = pipeline.generate_file(src, refined, out, markers=markers)
    assert not a.summary["correspondence"]["cached"]
    fewer = write_markers_json(tmp_path / "fewer.json", s_idx[:-2], t_idx[:-2])
    b = pipeline.generate_file(src, refined, out, markers=fewer)
    assert not b.summary["correspondence"]["cached"]
    assert b.summary["correspondence"]["key"] != a.summary["correspondence"]["key"]
    c = pipeline.generate_file(src, refined, out, markers=fewer)
    assert c.summary["correspondence"]["cached"]
    # A corrupt cache is ignored, not an error.
    (tmp_path / ("keys" + pipeline.CACHE_SUFFIX)).write_bytes(b"not an npz")
    d = pipeline.generate_file(src, refined, out, markers=fewer)
    assert not d.summary["correspondence"]["cached"]


# ------------------------------------------------------------------ the shared data

@pytest.fixture(scope="module")
def ict_run(tmp_path_factory):
    """generate ICT -> MakeHuman through the CLI (mapped), then once more from the cache.

    .usda: USD's crate (.usdc) writer is not byte-deterministic across processes
    (same content, different byte order; also on main with the same topology), so
    the cross-process byte comparison uses the text format.
    """
    tmp = tmp_path_factory.mktemp("ict")
    source = data_path("ict_source.usdc")
    target = data_path("makehuman_head_train.usdc")
    markers = data_path("markers_ict_makehuman.json")
    out = tmp / "keys.usda"
    code, stdout, err = cli("generate", source, target, "--markers", markers, "-o", out, "--json")
    assert code == 0, err
    first = out.read_bytes()
    code2, stdout2, err2 = cli("generate", source, target, "--markers", markers, "-o", out, "--json")
    assert code2 == 0, err2
    written = read_character(str(out))
    return {"summary": json.loads(stdout), "cached_summary": json.loads(stdout2),
            "first": first, "second": out.read_bytes(), "written": written,
            "truth": read_character(str(data_path("makehuman_head.usdc")))}


def test_ict_to_makehuman_generate(ict_run):
    s, written, truth = ict_run["summary"], ict_run["written"], ict_run["truth"]
    c = s["correspondence"]
    assert c["cached"] is False and c["coverage_non_rest_faces"] > 0.6
    assert c["fit_p95_mm"] < 1.0
    generated = s["generated"]
    scored = [n for n in generated if n in truth.shape_names]
    assert len(scored) == 43                           # every held-out shape with truth
    assert set(generated) - set(scored) == {"cheekRaiser_L", "cheekRaiser_R"}   # ICT-only shapes
    offsets = np.stack([written.shape(n).offsets for n in generated])
    assert np.all(np.isfinite(offsets))
    rms = np.mean([np.sqrt((np.linalg.norm(written.shape(n).offsets - truth.shape(n).offsets,
                                           axis=1) ** 2).mean()) for n in scored])
    zero = np.mean([np.sqrt((np.linalg.norm(truth.shape(n).offsets, axis=1) ** 2).mean())
                    for n in scored])
    assert rms < zero                                  # better than generating nothing


def test_ict_to_makehuman_cache_reuse_is_byte_identical(ict_run):
    s, s2 = ict_run["summary"], ict_run["cached_summary"]
    assert s2["correspondence"]["cached"] is True
    assert s2["correspondence"]["key"] == s["correspondence"]["key"]
    # How much faster the cached run is: ``benchmarks/bench_topology.py`` (a timing, not a test).
    assert ict_run["second"] == ict_run["first"]


def test_ict_to_makehuman_no_flipped_triangles(ict_run):
    s, written = ict_run["summary"], ict_run["written"]
    generated = s["generated"]
    offsets = np.stack([written.shape(n).offsets for n in generated])
    flipped = dict(zip(generated, flips(written.points, offsets, written.mesh.triangles).tolist()))
    assert {n: f for n, f in flipped.items() if f} == {}
