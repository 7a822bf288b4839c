"""Properties the geometry engine must hold, on synthetic meshes."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from synthetic import bump_offsets, grid_patch, smooth_warp

from usdfacekey.engine.gradients import gradients_between, triangle_frames
from usdfacekey.engine.locality import mobility, support_weights
from usdfacekey.engine.mappings import (
    PolarMappings,
    mappings_from_gradients,
    polar_decomposition,
    quaternion_from_rotation,
    quaternion_from_rotation_vector,
    rotation_from_quaternion,
    rotation_vector_from_quaternion,
    slerp_from_identity,
    symmetric_exp,
    symmetric_log,
)
from usdfacekey.engine.mesh import (
    MeshError,
    TriangleMesh,
    degenerate_triangles,
    triangle_adjacency,
    triangle_areas,
    triangle_normals,
    triangulate,
)
from usdfacekey.engine.method import generate_shapes
from usdfacekey.engine.options import GENERATE_PRESETS, VARIANTS, MethodOptions
from usdfacekey.engine.transfer import TransferSolver, gradients_on_target
from usdfacekey.engine.weights import authored_region_weights, nonnegative_region_weights, region_vertex_membership


def random_rotation(rng, size=()):
    q = rng.normal(size=size + (4,))
    return rotation_from_quaternion(q)


@pytest.fixture
def patch():
    points, counts, indices = grid_patch()
    return TriangleMesh.from_polygons(points, counts, indices)


# ---- meshes -----------------------------------------------------------------

def test_fan_triangulation_of_mixed_polygons():
    counts = [3, 4, 5]
    indices = [0, 1, 2, 2, 1, 3, 4, 4, 3, 5, 6, 7]
    tris, faces = triangulate(counts, indices)
    assert tris.tolist() == [[0, 1, 2], [2, 1, 3], [2, 3, 4], [4, 3, 5], [4, 5, 6], [4, 6, 7]]
    assert faces.tolist() == [0, 1, 1, 2, 2, 2]
    left, _ = triangulate(counts, indices, left_handed=True)
    assert left.tolist() == [[0, 2, 1], [2, 3, 1], [2, 4, 3], [4, 5, 3], [4, 6, 5], [4, 7, 6]]


def test_triangulation_rejects_inconsistent_arrays():
    with pytest.raises(MeshError, match="sums to"):
        triangulate([4, 4], [0, 1, 2, 3, 4])
    with pytest.raises(MeshError, match="out of range"):
        triangulate([3], [0, 1, 9], point_count=3)


def test_areas_normals_and_degenerate_detection():
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [1e-20, 0, 0]], float)
    tris = np.array([[0, 1, 2], [0, 1, 3], [0, 0, 2], [0, 4, 2]])
    assert triangle_areas(points, tris)[0] == pytest.approx(0.5)
    assert np.allclose(triangle_normals(points, tris)[0], [0, 0, 1])
    assert np.allclose(triangle_normals(points, tris)[1], 0)   # collinear: zero normal, not NaN
    assert degenerate_triangles(points, tris).tolist() == [False, True, True, True]


def test_triangle_adjacency_of_a_grid(patch):
    pairs = triangle_adjacency(patch.triangles)
    # A 7 x 9 quad grid split in two: interior edges = 2 per quad (diagonal) ... count from formula.
    quads = 7 * 9
    interior_quad_edges = 7 * 8 + 6 * 9
    assert len(pairs) == quads + interior_quad_edges
    assert np.all(pairs[:, 0] < pairs[:, 1])


# ---- gradients and transfer -----------------------------------------------------

def test_gradient_of_an_affine_map_is_its_matrix(patch):
    rng = np.random.default_rng(1)
    a = random_rotation(rng) @ np.diag([1.3, 0.8, 1.1])
    grads = gradients_between(patch.points, patch.points @ a.T + 0.5, patch.triangles)
    # In-plane the gradient is exact; with Sumner's normal column, a rotation is exact everywhere.
    r = random_rotation(rng)
    grads_r = gradients_between(patch.points, patch.points @ r.T, patch.triangles)
    assert np.allclose(grads_r, r, atol=1e-12)
    frames = triangle_frames(patch.points, patch.triangles)
    assert np.allclose(grads @ frames[:, :, :2], a @ frames[:, :, :2], atol=1e-12)


def self_transfer(mesh, offsets):
    solver = TransferSolver(mesh.points, mesh.triangles)
    grads = gradients_between(mesh.points, mesh.points + offsets, mesh.triangles)
    return solver.solve(grads, reference_offsets=offsets, anchor_weights=np.ones(mesh.point_count))


def test_self_transfer_reproduces_shapes(patch):
    shapes = np.stack([bump_offsets(patch.points, [0.2, 0.1, 0.3], 0.7, [0, 0.1, 0.2]),
                       bump_offsets(patch.points, [-0.5, 0.5, 0.1], 0.9, [0.15, 0, -0.1])])
    out = self_transfer(patch, shapes)
    diag = np.linalg.norm(np.ptp(patch.points, axis=0))
    assert np.abs(out - shapes).max() < 1e-8 * diag


def test_default_translation_keeps_resting_parts_at_rest(patch):
    shape = bump_offsets(patch.points, [0.0, 0.0, 0.3], 0.6, [0, 0, 0.2])
    solver = TransferSolver(patch.points, patch.triangles)
    out = solver.solve(gradients_between(patch.points, patch.points + shape, patch.triangles))
    assert np.abs(out - shape).max() < 1e-10


def test_rigid_motion_transfers_to_the_same_rigid_motion(patch):
    rng = np.random.default_rng(7)
    r, t = random_rotation(rng), np.array([0.3, -0.2, 0.5])
    moved = patch.points @ r.T + t
    offsets = (moved - patch.points)[None]
    target = TriangleMesh(smooth_warp(patch.points), patch.triangles, patch.triangle_face, patch.face_count)
    result = generate_shapes(target.points, target.triangles, patch.points, patch.triangles, offsets,
                             ["rigid"], {}, options=MethodOptions.transfer())
    solved = target.points + result.offsets[0]
    # Same rotation (gradients), and the translation follows the source on average.
    expected = target.points @ r.T
    shift = (solved - expected).mean(axis=0)
    assert np.abs(solved - expected - shift).max() < 1e-9
    assert np.allclose(result.offsets[0].mean(axis=0), offsets[0].mean(axis=0), atol=1e-9)


def test_solver_handles_degenerate_triangles_and_isolated_vertices(patch):
    points = np.vstack([patch.points, [[5.0, 5.0, 5.0]]])         # an isolated vertex
    tris = np.vstack([patch.triangles, [[0, 0, 1]]])              # a triangle repeating a vertex
    solver = TransferSolver(points, tris)
    assert solver.degenerate.tolist()[-1] and solver.degenerate.sum() == 1
    shape = np.vstack([bump_offsets(patch.points, [0, 0, 0.3], 0.6, [0, 0, 0.2]), [[0, 0, 0]]])
    grads = gradients_between(points, points + shape, tris, solver.degenerate)
    out = solver.solve(grads)
    assert np.all(np.isfinite(out))
    assert np.abs(out - shape).max() < 1e-10
    assert np.allclose(out[-1], 0)


def test_correspondence_forms_agree(patch):
    rng = np.random.default_rng(3)
    grads = rng.normal(size=(2, patch.triangle_count, 3, 3))
    index = np.arange(patch.triangle_count)
    index[::5] = -1
    from_index = gradients_on_target(index, grads)
    matrix = sp.csr_matrix((np.ones((index >= 0).sum()), (np.flatnonzero(index >= 0), index[index >= 0])),
                           shape=(patch.triangle_count, patch.triangle_count))
    assert np.allclose(from_index, gradients_on_target(matrix, grads))
    assert np.allclose(from_index[:, ::5], np.eye(3))


# ---- mappings ----------------------------------------------------------------------

matrices = arrays(np.float64, (6, 3, 3), elements=st.floats(-2, 2, allow_nan=False, width=64))


@settings(max_examples=60, deadline=None)
@given(matrices)
def test_polar_decomposition_round_trip(m):
    m = m + 3 * np.eye(3)          # keep det > 0 mostly
    m = m[np.linalg.det(m) > 1e-3]
    if not len(m):
        return
    r, u = polar_decomposition(m)
    assert np.allclose(r @ u, m, atol=1e-9)
    assert np.allclose(r @ np.swapaxes(r, 1, 2), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(r), 1)
    assert np.all(np.linalg.eigvalsh(u) > 0)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (8, 4), elements=st.floats(-1, 1, allow_nan=False, width=64)))
def test_quaternion_round_trips(q):
    q = q[np.linalg.norm(q, axis=1) > 1e-3]
    r = rotation_from_quaternion(q)
    q2 = quaternion_from_rotation(r)
    assert np.allclose(rotation_from_quaternion(q2), r, atol=1e-10)
    assert np.all(q2[:, 0] >= 0)
    rotvec = rotation_vector_from_quaternion(q2)
    assert np.allclose(rotation_from_quaternion(quaternion_from_rotation_vector(rotvec)), r, atol=1e-10)


def test_slerp_endpoints_and_midpoint():
    rng = np.random.default_rng(0)
    q = quaternion_from_rotation(random_rotation(rng, (5,)))
    assert np.allclose(slerp_from_identity(q, np.zeros(5)), [1, 0, 0, 0])
    assert np.allclose(rotation_from_quaternion(slerp_from_identity(q, np.ones(5))), rotation_from_quaternion(q))
    half = rotation_from_quaternion(slerp_from_identity(q, np.full(5, 0.5)))
    assert np.allclose(half @ half, rotation_from_quaternion(q), atol=1e-10)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (6, 3, 3), elements=st.floats(-1.5, 1.5, allow_nan=False, width=64)))
def test_symmetric_log_exp_round_trip(a):
    sym = 0.5 * (a + np.swapaxes(a, 1, 2))
    spd = symmetric_exp(sym)
    assert np.all(np.linalg.eigvalsh(spd) > 0)
    assert np.allclose(symmetric_log(spd), sym, atol=1e-9)
    values, vectors = np.linalg.eigh(sym)
    reference = (vectors * np.exp(values)[:, None, :]) @ np.swapaxes(vectors, 1, 2)
    assert np.allclose(spd, reference, rtol=1e-11, atol=1e-12)


def random_mappings(rng, k, m):
    rotations = random_rotation(rng, (k, m))
    a = rng.normal(scale=0.4, size=(k, m, 3, 3))
    return rotations @ symmetric_exp(0.5 * (a + np.swapaxes(a, -1, -2)))


@pytest.mark.parametrize("rotation", ["slerp", "log"])
def test_blend_endpoints(rotation):
    rng = np.random.default_rng(5)
    g = random_mappings(rng, 3, 40)
    polar = PolarMappings.from_mappings(g)
    one_hot = np.zeros((40, 3))
    one_hot[:, 1] = 1
    assert np.allclose(polar.blend(one_hot, rotation), g[1], atol=1e-10)
    assert np.allclose(polar.blend(np.zeros((40, 3)), rotation), np.eye(3), atol=1e-14)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.sampled_from(["slerp", "log"]))
def test_blended_mappings_never_flip(seed, rotation):
    rng = np.random.default_rng(seed)
    g = random_mappings(rng, 4, 50)
    g[0, :5] = -g[0, :5]               # inverted samples must be excluded, not blended
    polar = PolarMappings.from_mappings(g)
    assert not polar.valid[0, :5].any()
    blended = polar.blend(rng.uniform(0, 1, size=(3, 50, 4)), rotation)
    assert np.all(np.linalg.det(blended) > 0)


def test_mappings_guard_singular_and_inverted_gradients():
    t = np.broadcast_to(np.eye(3), (1, 3, 3, 3)).copy()
    s = t.copy()
    s[0, 1] = np.diag([1, 1, 0])       # singular transfer gradient
    s[0, 2] = np.diag([1, 1, -1])      # inverted
    g, valid = mappings_from_gradients(t, s)
    assert valid.tolist() == [[True, False, False]]
    assert np.allclose(g[0, 1:], np.eye(3))


# ---- weights and the whole method ------------------------------------------------

def test_nonnegative_weights_recover_a_blend(patch):
    a = bump_offsets(patch.points, [0.3, 0, 0.3], 0.8, [0, 0, 0.2])
    b = bump_offsets(patch.points, [-0.3, 0, 0.3], 0.8, [0, 0.1, 0])
    regions = (patch.points[patch.triangles].mean(axis=1)[:, 0] > 0).astype(int)
    member = region_vertex_membership(patch.triangles, regions, 2, patch.point_count)
    expr = (0.6 * a + 0.3 * b)[None]
    w = nonnegative_region_weights(expr, np.stack([a, b]), member)
    assert np.allclose(w[0], [[0.6, 0.3], [0.6, 0.3]], atol=1e-8)
    neg = nonnegative_region_weights((-a)[None], np.stack([a, b]), member)
    assert np.all(neg >= 0)


def test_authored_weights_are_checked():
    w = authored_region_weights({"mouth": {"jawOpen": 0.5}}, ["mouth", "eyes"], ["jawOpen", "eyeBlink"])
    assert w.tolist() == [[0.5, 0.0], [0.0, 0.0]]
    with pytest.raises(ValueError, match="unknown region"):
        authored_region_weights({"nose": {"jawOpen": 1}}, ["mouth"], ["jawOpen"])
    with pytest.raises(ValueError, match="not a training shape"):
        authored_region_weights({"mouth": {"smile": 1}}, ["mouth"], ["jawOpen"])


def synthetic_character(rows=10, columns=12):
    points, counts, indices = grid_patch(rows, columns)
    source = TriangleMesh.from_polygons(points, counts, indices)
    target_points = smooth_warp(points)
    names = ["open", "smile", "blink", "mix"]
    src = np.stack([bump_offsets(points, [0, -0.5, 0.3], 0.7, [0, -0.2, 0.05]),
                    bump_offsets(points, [0.5, -0.3, 0.2], 0.6, [0.1, 0.1, 0]),
                    bump_offsets(points, [-0.4, 0.5, 0.2], 0.5, [0, -0.1, 0])])
    src = np.concatenate([src, (0.5 * src[0] + 0.5 * src[1])[None]])
    # The "artist" exaggerates everything in a style of their own.
    artist = {"open": 1.4 * bump_offsets(target_points, [0, -0.5, 0.3], 0.7, [0.02, -0.2, 0.05]),
              "smile": 1.2 * bump_offsets(target_points, [0.5, -0.3, 0.2], 0.6, [0.1, 0.15, 0])}
    regions = (points[source.triangles].mean(axis=1)[:, 1] > 0).astype(int)
    return source, target_points, names, src, artist, regions


def locality_core(points, source_offsets, training_source, training_artist):
    """``(n,)`` bool: where the locality rule leaves a shape whose (same-mesh) source offsets are
    ``source_offsets`` (n, 3) untouched: its support weight is 1 and the training shapes pin nothing."""
    motion = np.linalg.norm(source_offsets, axis=-1)[None]
    core = support_weights(points, motion)[0] == 1.0
    free = mobility(points, training_source, training_artist)
    return core if free is None else core & (free.weights(motion)[0] == 1.0)


def _mix_borrows_open(same_mesh):
    """The synthetic character with "mix" given the source of "open" and weight 1 on it everywhere,
    so that G^open S^open = T^open: ``(source, target points, names, sources, artist, regions, weights)``."""
    source, target_points, names, src, artist, regions = synthetic_character()
    if same_mesh:
        target_points = source.points
        artist = {"open": 1.4 * bump_offsets(target_points, [0, -0.5, 0.3], 0.7, [0.02, -0.2, 0.05])}
    weights = {"mix": {"low": {"open": 1.0}, "high": {"open": 1.0}}}
    src_open = src.copy()
    src_open[3] = src[0]
    return source, target_points, names, src_open, artist, regions, weights


@pytest.mark.parametrize("same_mesh", [True, False])
def test_training_shape_with_weight_one_reproduces_the_artist(same_mesh):
    source, target_points, names, src_open, artist, regions, weights = _mix_borrows_open(same_mesh)
    result = generate_shapes(target_points, source.triangles, source.points, source.triangles, src_open, names,
                             artist, regions, ["low", "high"], weights=weights, options=MethodOptions.paper())
    diag = np.linalg.norm(np.ptp(target_points, axis=0))
    error = result.offsets[3] - artist["open"]
    if not same_mesh:
        # Gradients carry no translation: where the shape rests it follows the plain
        # transfer, which spreads a little residual on a different mesh.
        error = error - error.mean(axis=0)
    assert np.abs(error).max() < 1e-8 * diag
    assert np.array_equal(result.offsets[0], artist["open"])    # training shapes are the artist's


@pytest.mark.parametrize("same_mesh", [True, False])
def test_published_is_the_paper_inside_its_locality_mask(same_mesh):
    """``published`` keeps the paper's arithmetic (weight 1 on a training shape's own mapping gives
    the artist's shape) wherever the locality rule leaves the shape alone, and moves nothing
    where the source does not."""
    source, target_points, names, src_open, artist, regions, weights = _mix_borrows_open(same_mesh)
    result = generate_shapes(target_points, source.triangles, source.points, source.triangles, src_open, names,
                             artist, regions, ["low", "high"], weights=weights, options=MethodOptions.published())
    train = [names.index(n) for n in names if n in artist]
    core = locality_core(target_points, src_open[3], src_open[train], np.stack([artist[names[e]] for e in train]))
    moving = np.linalg.norm(artist["open"], axis=1) > 0
    assert (core & moving).sum() >= 0.5 * moving.sum()          # the core is most of the shape
    diag = np.linalg.norm(np.ptp(target_points, axis=0))
    assert np.abs(result.offsets[3][core] - artist["open"][core]).max() < 1e-8 * diag
    # Where the source does not move, neither does any generated shape.
    still = np.linalg.norm(src_open, axis=-1) == 0
    generated = [e for e in range(len(names)) if e not in train]
    assert np.all(result.offsets[generated][still[generated]] == 0.0)
    assert np.array_equal(result.offsets[0], artist["open"])


def test_zero_weights_return_the_plain_transfer():
    source, target_points, names, src, artist, regions = synthetic_character()
    zero = {name: {} for name in names}
    result = generate_shapes(target_points, source.triangles, source.points, source.triangles, src, names,
                             artist, regions, ["low", "high"], weights=zero, options=MethodOptions.paper())
    assert np.abs(result.offsets[2:] - result.transfer[2:]).max() < 1e-10


@pytest.mark.parametrize("once", [True, False])
def test_published_with_zero_weights_is_the_transfer_in_the_falloff_band_too(once):
    """The locality weight applies once: the mapped methods start from the localized transfer and
    their last pass fades only their change to it, so zero weights give the transfer everywhere;
    fading the shape again (``localize_once=False``) squares the weight in the falloff band."""
    source, target_points, names, src, artist, regions = synthetic_character(40, 48)   # a band of points
    zero = {name: {} for name in names}
    options = MethodOptions.published().with_(localize_once=once)
    args = (target_points, source.triangles, source.points, source.triangles, src, names, artist, regions,
            ["low", "high"])
    published = generate_shapes(*args, weights=zero, options=options)
    transfer = generate_shapes(*args, options=options.with_(method="transfer"))
    generated = [names.index(n) for n in names if n not in artist]
    motion = np.linalg.norm(src[generated], axis=-1)
    band = (support_weights(target_points, motion) > 0) & (support_weights(target_points, motion) < 1)
    assert band.sum() >= 10                          # the test sees a falloff band
    error = np.linalg.norm(published.offsets[generated] - transfer.offsets[generated], axis=-1)
    scale = np.linalg.norm(transfer.offsets[generated], axis=-1).max()
    if once:
        assert error.max() < 1e-8 * scale
    else:
        assert error[band].max() > 1e-4 * scale


def test_mapped_differs_from_transfer_and_stays_finite():
    source, target_points, names, src, artist, regions = synthetic_character()
    result = generate_shapes(target_points, source.triangles, source.points, source.triangles, src, names,
                             artist, regions, ["low", "high"], options=MethodOptions.published())
    assert result.guards["invalid_mappings"] == 0
    assert np.all(np.isfinite(result.offsets))
    assert set(result.weights) == set(names)
    # "mix" is half open, half smile: the learned exaggeration moves it further than plain transfer.
    assert np.linalg.norm(result.offsets[3]) > np.linalg.norm(result.transfer[3])


def test_every_offered_method_is_local():
    """Issue 15's rest-region goal holds for every method a user can choose: each is local; the
    unmasked paper is a reference only."""
    offered = list(GENERATE_PRESETS.values()) + list(VARIANTS.values())
    assert all(options.localize for options in offered)
    assert MethodOptions.published() == MethodOptions.paper().with_(localize=True)
    assert MethodOptions.paper() not in offered


def test_bad_method_inputs_are_value_errors():
    source, target_points, names, src, artist, regions = synthetic_character()
    with pytest.raises(ValueError, match="method"):
        MethodOptions(method="magic")
    with pytest.raises(ValueError, match="weight model"):
        MethodOptions.default().with_(weight_model="magic")
    with pytest.raises(ValueError, match="soft rings"):
        MethodOptions(soft_rings=-1)
    with pytest.raises(ValueError, match="without a source shape"):
        generate_shapes(target_points, source.triangles, source.points, source.triangles, src, names,
                        {"frown": artist["open"]})
    with pytest.raises(ValueError, match="source offsets"):
        generate_shapes(target_points, source.triangles, source.points, source.triangles, src[:2], names, {})
