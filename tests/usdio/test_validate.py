"""Unit tests of usdfacekey.usdio.validate on small hand-made meshes."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import make_corpus  # noqa: E402

from usdfacekey.usdio.validate import Report, check_asset, check_pair, locate, polygon_edges  # noqa: E402


def _edit(path, fn):
    from pxr import Usd
    stage = Usd.Stage.Open(str(path))
    fn(stage)
    stage.GetRootLayer().Save()


def test_polygon_edges_of_two_quads():
    counts = np.array([4, 4])
    indices = np.array([0, 1, 4, 3, 1, 2, 5, 4])
    edges, directed, face = polygon_edges(counts, indices)
    assert len(edges) == 8 and face.tolist() == [0] * 4 + [1] * 4
    shared = {tuple(e) for e in edges[face == 0]} & {tuple(e) for e in edges[face == 1]}
    assert shared == {(1, 4)}


def test_location_is_truncated_with_full_count():
    loc = locate("faces", np.arange(100))
    assert loc["count"] == 100 and len(loc["items"]) == 20


def test_valid_grid_pair_is_clean(tmp_path):
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    report = check_pair(src, tgt)
    assert report.exit_code == 0 and not report.warnings
    assert report.facts["training"] == make_corpus.TRAINING
    assert report.facts["generated"] == ["blink", "browUp"]
    data = json.loads(report.to_json())
    assert data["ok"] and data["facts"]["same_topology"]


def test_isolated_points_are_located(tmp_path):
    from pxr import Vt
    src, tgt = make_corpus.write_valid_pair(tmp_path)

    def fn(stage):
        mesh = make_corpus._mesh(stage)
        pts = list(mesh.GetPointsAttr().Get())
        n = len(pts)
        pts += [(0.0, 0.0, 5.0), (9.0, 9.0, 9.0)]          # n: a new triangle's apex, n+1: isolated
        mesh.GetPointsAttr().Set(Vt.Vec3fArray(pts))
        counts = list(mesh.GetFaceVertexCountsAttr().Get()) + [3]
        indices = list(mesh.GetFaceVertexIndicesAttr().Get())
        indices += [indices[0], indices[1], n]               # a border edge gets its 2nd face
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray(counts))
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray(indices))
        pv = make_corpus._region_pv(stage)
        pv.SetIndices(Vt.IntArray(list(pv.GetIndices()) + [0]))

    _edit(tgt, fn)
    report = check_asset(tgt)
    codes = {f.code: f for f in report}
    assert codes["mesh.isolated_points"].location["items"] == [make_corpus.GRID ** 2 + 1]
    assert report.exit_code == 0


def test_non_manifold_edge(tmp_path):
    from pxr import Vt
    src, tgt = make_corpus.write_valid_pair(tmp_path)

    def fn(stage):
        mesh = make_corpus._mesh(stage)
        pts = list(mesh.GetPointsAttr().Get()) + [(0.0, 0.0, 5.0)]
        mesh.GetPointsAttr().Set(Vt.Vec3fArray(pts))
        a, b = 10, 11                                        # an interior edge of the grid
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray(list(mesh.GetFaceVertexCountsAttr().Get()) + [3]))
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray(list(mesh.GetFaceVertexIndicesAttr().Get())
                                                        + [a, b, len(pts) - 1]))
        pv = make_corpus._region_pv(stage)
        pv.SetIndices(Vt.IntArray(list(pv.GetIndices()) + [0]))

    _edit(tgt, fn)
    report = check_asset(tgt)
    (f,) = [f for f in report if f.code == "mesh.non_manifold_edges"]
    assert f.severity == "warning" and f.location["items"] == ["10-11"]


def test_sizes_are_checked_before_allocation(tmp_path, monkeypatch):
    """A shape claiming a huge pointIndices/offsets mismatch is refused from the lengths alone."""
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    make_corpus._edit(src, lambda s: make_corpus._set_offsets(s, "blink", lambda o: o[:1]))
    import usdfacekey.usdio.validate as v
    calls = []
    real = v.np.zeros

    def spy(shape, *a, **k):
        if isinstance(shape, tuple) and len(shape) >= 2 and shape[-1] == 3:
            calls.append(shape)          # a dense (n, 3) offsets array
        return real(shape, *a, **k)

    monkeypatch.setattr(v.np, "zeros", spy)
    report = check_asset(src)
    assert any(f.code == "offsets.length" for f in report)
    assert not calls          # no dense offsets were allocated


def test_report_format_and_exit_codes():
    r = Report()
    assert r.exit_code == 0
    r.warning("x.y", "careful", "f.usda", "/A")
    assert r.exit_code == 0 and "warning: f.usda: </A>: careful [x.y]" in r.format()
    r.error("a.b", "broken", "f.usda", "/A", locate("faces", [1, 2]))
    assert r.exit_code == 1 and r.has_errors
    r.error("file.unreadable", "cannot open", "g.usda")
    assert r.exit_code == 2
