"""Tests of alignment and marker-guided correspondence (usdfacekey.engine.alignment / .correspondence)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from usdfacekey.engine.alignment import Similarity, fit_similarity, random_rotation
from usdfacekey.engine.correspondence import (
    Correspondence,
    CorrespondenceError,
    CorrespondenceParams,
    Markers,
    SurfaceQuery,
    boundary_loops,
    closest_points_on_triangles,
    compute_correspondence,
    content_key,
    vertex_fade,
)
from usdfacekey.engine.gradients import gradients_between
from usdfacekey.engine.transfer import TransferSolver

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


def require_data():
    """Skip (or fail under CI=true) when the shared face data is missing."""
    if not (DATA / "ict_source.usdc").exists():
        message = f"shared face data not found at {DATA.resolve()}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)


# --------------------------------------------------------------------------- helpers

def bumpy_grid(size: int = 12, seed: int = 0):
    """A wavy open height-field patch, ``(n, 3)`` points and ``(m, 3)`` CCW triangles (+z normals)."""
    u, v = np.meshgrid(np.linspace(-1, 1, size), np.linspace(-1, 1, size), indexing="xy")
    z = 0.25 * np.sin(2.0 * u) * np.cos(1.5 * v) + 0.15 * u * v
    points = np.stack([u.ravel(), v.ravel(), z.ravel()], axis=1)
    i = np.arange(size - 1)
    a = (i[None, :] + size * i[:, None]).ravel()
    tris = np.concatenate([np.stack([a, a + 1, a + size + 1], 1), np.stack([a, a + size + 1, a + size], 1)])
    return points, tris


def refine(points: np.ndarray, triangles: np.ndarray):
    """Split every triangle 1 -> 4 at its edge midpoints.

    Returns
    -------
    points : (n + e, 3)
        The original points first (same indices), then one midpoint per edge.
    triangles : (4m, 3)
        Children of triangle t are rows 4t .. 4t+3 (three corners, then the middle).
    parent : (4m,) int
    """
    m, n = len(triangles), len(points)
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    unique, inverse = np.unique(edges, axis=0, return_inverse=True)
    mid = n + inverse.reshape(3, m).T                            # (m, 3): midpoints of edges 01, 12, 20
    new_points = np.concatenate([points, 0.5 * (points[unique[:, 0]] + points[unique[:, 1]])])
    a, b, c = triangles.T
    ab, bc, ca = mid.T
    children = np.stack([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1),
                         np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)], axis=1).reshape(-1, 3)
    return new_points, children, np.repeat(np.arange(m), 4)


def grid_markers(points, count=8, seed=1):
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(points), size=count, replace=False)
    return Markers(idx, idx, tuple(f"m{i}" for i in range(count)))


# --------------------------------------------------------------------------- alignment

@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(0.01, 100.0))
def test_fit_similarity_recovers_known_transform(seed, scale):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(12, 3)) * rng.uniform(0.5, 20.0)
    truth = Similarity(scale, random_rotation(rng), rng.normal(size=3) * 10)
    fit = fit_similarity(src, truth.apply(src))
    assert not fit.reflected
    assert fit.scale == pytest.approx(scale, rel=1e-9)
    np.testing.assert_allclose(fit.rotation, truth.rotation, atol=1e-9)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(fit.apply(src), truth.apply(src), atol=1e-8 * max(scale, 1) * 20)
    inv = fit.inverse()
    np.testing.assert_allclose(inv.apply(fit.apply(src)), src, atol=1e-8 * 20)


def test_fit_similarity_robust_drops_outlier():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(20, 3))
    truth = Similarity(2.0, random_rotation(rng), np.array([1.0, 2.0, 3.0]))
    dst = truth.apply(src) + rng.normal(scale=1e-3, size=src.shape)
    dst[5] += 5.0
    fit, inliers = fit_similarity(src, dst, robust=True, return_inliers=True)
    assert not inliers[5] and inliers.sum() == 19
    np.testing.assert_allclose(fit.rotation, truth.rotation, atol=1e-2)


def test_gradient_and_offset_transform_rules():
    rng = np.random.default_rng(4)
    pts, tris = bumpy_grid(5)
    sim = Similarity(0.1, random_rotation(rng), rng.normal(size=3))
    offsets = rng.normal(scale=0.05, size=pts.shape)
    grads = gradients_between(pts, pts + offsets, tris)
    moved = gradients_between(sim.apply(pts), sim.apply(pts + offsets), tris)
    np.testing.assert_allclose(moved, sim.apply_gradients(grads), atol=1e-9)
    np.testing.assert_allclose(sim.apply(pts + offsets) - sim.apply(pts), sim.apply_offsets(offsets), atol=1e-12)


# --------------------------------------------------------------------------- closest points

def test_closest_points_on_triangles_matches_dense_sampling():
    rng = np.random.default_rng(5)
    q = 200
    a, b, c = (rng.normal(size=(q, 3)) for _ in range(3))
    p = rng.normal(size=(q, 3)) * 2
    closest, bary = closest_points_on_triangles(p, a, b, c)
    assert (bary >= -1e-12).all() and np.allclose(bary.sum(1), 1)
    # Brute force over a fine barycentric grid: never closer than the exact answer.
    s = np.linspace(0, 1, 60)
    u, v = np.meshgrid(s, s)
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    samples = a[:, None] + u[None, :, None] * (b - a)[:, None] + v[None, :, None] * (c - a)[:, None]
    brute = np.linalg.norm(samples - p[:, None], axis=2).min(1)
    exact = np.linalg.norm(closest - p, axis=1)
    assert (exact <= brute + 1e-12).all()
    assert np.allclose(exact, brute, atol=0.05)


def test_surface_query_rejects_far_and_back_facing():
    pts, tris = bumpy_grid(8)
    query = SurfaceQuery(pts, tris)
    probe = pts[[10, 20]] + np.array([0, 0, 0.01])
    up, down = np.tile([0, 0, 1.0], (2, 1)), np.tile([0, 0, -1.0], (2, 1))
    assert (query.query(probe, up, max_distance=0.1)[0] >= 0).all()
    assert (query.query(probe, down, max_distance=0.1)[0] == -1).all()
    assert (query.query(probe + [0, 0, 1.0], up, max_distance=0.1)[0] == -1).all()


# --------------------------------------------------------------------------- correspondence on a refined copy

@pytest.fixture(scope="module")
def refined_case():
    coarse, tris = bumpy_grid(12)
    fine, fine_tris, parent = refine(coarse, tris)
    rng = np.random.default_rng(7)
    # Put the source in another frame and unit (x 10, rotated, shifted): must not matter.
    frame = Similarity(10.0, random_rotation(rng), np.array([3.0, -2.0, 5.0]))
    source = frame.apply(coarse)
    markers = grid_markers(coarse)
    corr = compute_correspondence(source, tris, fine, fine_tris, markers)
    return dict(coarse=coarse, tris=tris, fine=fine, fine_tris=fine_tris, parent=parent, frame=frame,
                source=source, markers=markers, corr=corr)


def test_refined_copy_maps_each_triangle_to_its_parent(refined_case):
    c = refined_case
    corr, parent = c["corr"], c["parent"]
    w = corr.triangles.toarray()
    assert w.shape == (len(c["fine_tris"]), len(c["tris"]))
    assert corr.covered_triangles.all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    np.testing.assert_allclose(w[np.arange(len(parent)), parent], 1.0)
    # The similarity undoes the frame, and the fit stays on the surface.
    np.testing.assert_allclose(corr.similarity.scale, 0.1, rtol=1e-9)
    assert corr.stats["fit_mean"] < 1e-3 * np.ptp(c["fine"], axis=0).max()
    # Vertex map: the original vertices map to themselves.
    v = corr.vertices.tocsr()
    n = len(c["coarse"])
    np.testing.assert_allclose(np.asarray(v[:n].sum(axis=1)).ravel(), 1.0)
    np.testing.assert_array_equal(np.asarray(v[:n].argmax(axis=1)).ravel(), np.arange(n))


def test_coarse_target_of_refined_source_uses_only_children(refined_case):
    c = refined_case
    corr = compute_correspondence(c["fine"], c["fine_tris"], c["coarse"], c["tris"],
                                  grid_markers(c["coarse"], seed=2))
    w = corr.triangles.tocoo()
    assert (c["parent"][w.col] == w.row).all()          # every weight sits on a child of its row
    np.testing.assert_allclose(np.asarray(corr.triangles.sum(axis=1)).ravel(), 1.0)
    assert np.bincount(w.row, minlength=len(c["tris"])).min() >= 2


def test_transfer_across_refined_copy_reproduces_source_shape(refined_case):
    """Tolerance 1e-8 (patch size 2, largest offset 0.29).

    The exact answer is the midpoint refinement of the deformed coarse mesh,
    whose children have their parent's gradient; the refined copy lies on
    the source surface, so the correspondence is exact too (observed ~4e-15).
    """
    c = refined_case
    coarse, tris, fine, fine_tris, corr = c["coarse"], c["tris"], c["fine"], c["fine_tris"], c["corr"]
    x, y = coarse[:, 0], coarse[:, 1]
    bump = np.exp(-4 * ((x - 0.2) ** 2 + y ** 2))
    offsets_coarse = np.stack([0.1 * bump * y, 0.05 * bump, 0.3 * bump], axis=1)
    expected, _, _ = refine(coarse + offsets_coarse, tris)
    expected -= fine
    # The shape as the source sees it: in its own frame and units.
    src_offsets = c["frame"].apply_offsets(offsets_coarse)
    grads = gradients_between(c["source"], c["source"] + src_offsets, tris)
    solver = TransferSolver(fine, fine_tris)
    result = solver.solve(corr.source_to_target_gradients(grads[None]),
                          reference_offsets=corr.source_to_target_offsets(src_offsets[None]),
                          anchor_weights=corr.covered_vertices.astype(float))[0]
    err = np.linalg.norm(result - expected, axis=1).max()
    assert err < 1e-8, err


def test_arrays_roundtrip_and_content_key(refined_case, tmp_path):
    c = refined_case
    corr = c["corr"]
    np.savez(tmp_path / "corr.npz", **corr.to_arrays())
    with np.load(tmp_path / "corr.npz") as npz:          # plain arrays: no pickle needed
        back = Correspondence.from_arrays(dict(npz))
    assert (back.triangles != corr.triangles).nnz == 0 and (back.vertices != corr.vertices).nnz == 0
    np.testing.assert_array_equal(back.deformed_source, corr.deformed_source)
    np.testing.assert_array_equal(back.vertex_fade, corr.vertex_fade)
    np.testing.assert_array_equal(back.similarity.rotation, corr.similarity.rotation)
    assert back.similarity.scale == corr.similarity.scale and back.key == corr.key and back.stats == corr.stats
    key = content_key(c["source"], c["tris"], c["fine"], c["fine_tris"], c["markers"])
    assert key == corr.key
    assert content_key(c["source"], c["tris"].astype(np.int32), c["fine"], c["fine_tris"], c["markers"]) == key
    other = CorrespondenceParams(fade_band=1.0)
    assert content_key(c["source"], c["tris"], c["fine"], c["fine_tris"], c["markers"], other) != key
    moved = c["fine"].copy()
    moved[0, 0] += 1e-9
    assert content_key(c["source"], c["tris"], moved, c["fine_tris"], c["markers"]) != key


def test_border_fade_is_smooth_and_bounded():
    """A source covering half of the target: rows fall from 1 to 0 across the band, never above 1."""
    pts, tris = bumpy_grid(16)
    half = np.flatnonzero(pts[:, 0] <= 0.05)
    remap = -np.ones(len(pts), dtype=np.int64)
    remap[half] = np.arange(len(half))
    keep = (remap[tris] >= 0).all(axis=1)
    src_pts, src_tris = pts[half], remap[tris[keep]]
    markers = Markers(np.arange(0, len(half), 9), half[np.arange(0, len(half), 9)])
    params = CorrespondenceParams(fade_band=3.0)
    corr = compute_correspondence(src_pts, src_tris, pts, tris, markers, params)
    w = np.asarray(corr.triangles.sum(axis=1)).ravel()
    assert (w <= 1 + 1e-12).all() and (w >= 0).all()
    cx = pts[tris].mean(axis=1)[:, 0]
    assert (w[cx < -0.1] == 1).all() and (w[cx > 0.9] == 0).all()
    band = (w > 0) & (w < 1)
    assert band.sum() > 10                        # a real transition band, not a step


def test_boundary_loops_outer_first():
    pts, tris = bumpy_grid(9)
    # Punch a hole: drop the triangles around the centre vertex.
    centre = 4 * 9 + 4
    keep = ~(tris == centre).any(axis=1)
    verts, loop = boundary_loops(tris[keep], len(pts))
    assert set(np.unique(loop)) == {0, 1}
    assert (loop == 0).sum() == 32 and (loop == 1).sum() == 6      # 4 x 8 border edges, a hexagon
    assert centre not in verts


def test_vertex_fade_is_one_on_covered_and_falls_to_zero():
    pts, tris = bumpy_grid(16)
    covered = pts[:, 0] < 0
    f = vertex_fade(covered, pts, tris, band=0.5)
    assert (f[covered] == 1).all() and (f[pts[:, 0] > 0.6] == 0).all()
    mid = (pts[:, 0] > 0.05) & (pts[:, 0] < 0.45)
    assert ((f[mid] > 0) & (f[mid] < 1)).all()
    # Monotone along a row of the grid.
    row = np.flatnonzero(np.isclose(pts[:, 1], pts[0, 1]))
    row = row[np.argsort(pts[row, 0])]
    assert (np.diff(f[row]) <= 1e-12).all()


def test_transfer_anchors_pick_static_covered_vertices(refined_case):
    corr = refined_case["corr"]
    n = len(refined_case["fine"])
    carried = np.zeros((2, n, 3))
    carried[0, :10] = 1.0                     # shape 0 moves the first 10 vertices
    w = corr.transfer_anchors(carried)
    assert w.shape == (2, n)
    assert (w[0, :10] == 0).all() and (w[0, 10:] == 1).all()
    assert (w[1] == 1).all()                  # nothing moves: every covered vertex anchors
    resting = np.zeros((2, n), bool)
    resting[0, 0] = True
    assert corr.transfer_anchors(carried, resting)[0, 0] == 1


# --------------------------------------------------------------------------- bad markers

@pytest.fixture(scope="module")
def grid():
    return bumpy_grid(8)


def test_markers_out_of_range(grid):
    pts, _ = grid
    m = Markers([0, 5, 9, 60], [0, 5, 9, 64], ("a", "b", "c", "d"))
    with pytest.raises(CorrespondenceError, match=r"marker 'd'.*target index 64 out of range \[0, 64\)"):
        m.validate(pts, pts)


def test_markers_duplicated(grid):
    pts, _ = grid
    m = Markers([0, 5, 9, 5, 30], [0, 5, 9, 20, 30], ("a", "b", "c", "d", "e"))
    with pytest.raises(CorrespondenceError, match=r"duplicated source marker index 5 \(markers b, d\)"):
        m.validate(pts, pts)


def test_markers_too_few(grid):
    pts, _ = grid
    with pytest.raises(CorrespondenceError, match="too few markers: 3, at least 4"):
        Markers([0, 5, 9], [0, 5, 9]).validate(pts, pts)


def test_markers_mirrored(grid):
    pts, _ = grid
    mirrored = pts * np.array([-1.0, 1.0, 1.0])
    idx = np.array([0, 7, 20, 27, 35, 50, 63])
    with pytest.raises(CorrespondenceError, match="reflection.*mirrored"):
        Markers(idx, idx).validate(pts, mirrored)


def test_markers_coplanar():
    flat = np.c_[np.random.default_rng(0).normal(size=(30, 2)), np.zeros(30)]
    idx = np.arange(6)
    with pytest.raises(CorrespondenceError, match="coplanar"):
        Markers(idx, idx).validate(flat, flat)


# --------------------------------------------------------------------------- shared data

@pytest.fixture(scope="module")
def face_data():
    require_data()
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from bench_correspondence import setup
    return setup()


def test_markers_file_is_valid_for_the_data(face_data):
    src, tgt, smesh, tmesh, markers = face_data
    assert len(markers) == 49
    sim = markers.validate(src.points, tgt.points)
    residual = np.linalg.norm(sim.apply(src.points[markers.source_indices]) - tgt.points[markers.target_indices],
                              axis=1)
    # data/README.md: RMS residual 0.0490 target units (4.9 mm).
    assert np.sqrt((residual ** 2).mean()) == pytest.approx(0.0490, abs=0.0005)


def test_real_correspondence_quality(face_data):
    """Quality only: its speed is measured by benchmarks/bench_correspondence.py, never asserted."""
    src, tgt, smesh, tmesh, markers = face_data
    corr = compute_correspondence(src.points, smesh.triangles, tgt.points, tmesh.triangles, markers)
    mm = 1000 * tgt.meters_per_unit
    assert corr.stats["fit_mean"] * mm < 0.5 and corr.stats["fit_p95"] * mm < 1.0
    non_rest = tgt.face_region != "rest"
    covered = np.zeros(tmesh.face_count, bool)
    np.logical_or.at(covered, tmesh.triangle_face, corr.covered_triangles)
    assert covered[non_rest].mean() > 0.65   # the rest are MakeHuman's mouth bag and eye sockets
    assert sp.issparse(corr.triangles) and corr.triangles.shape == (len(tmesh.triangles), len(smesh.triangles))
