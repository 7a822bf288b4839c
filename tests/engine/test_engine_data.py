"""The engine's properties on the real meshes of ../shared/data."""

import numpy as np
from shared_data import load_face
from test_engine import locality_core

from usdfacekey.engine.gradients import gradients_between
from usdfacekey.engine.mesh import TriangleMesh
from usdfacekey.engine.method import generate_shapes
from usdfacekey.engine.options import MethodOptions
from usdfacekey.engine.transfer import TransferSolver


def test_self_transfer_of_all_ict_shapes():
    face = load_face("ict_source.usdc")
    mesh = TriangleMesh.from_polygons(face.points, face.counts, face.indices)
    assert len(face.names) == 53
    solver = TransferSolver(mesh.points, mesh.triangles)
    grads = gradients_between(mesh.points, mesh.points[None] + face.offsets, mesh.triangles)
    out = solver.solve(grads, reference_offsets=face.offsets, anchor_weights=np.ones(mesh.point_count))
    diag = np.linalg.norm(np.ptp(face.points, axis=0))
    assert np.abs(out - face.offsets).max() < 1e-8 * diag


def test_makehuman_training_shapes_are_reproduced_from_their_mappings():
    source = load_face("makehuman_head.usdc")
    target = load_face("makehuman_head_train.usdc")
    assert len(target.names) == 8
    mesh = TriangleMesh.from_polygons(target.points, target.counts, target.indices)
    training = {name: target.shape(name) for name in target.names}
    # Each training shape, generated as if it were new, with weight 1 on its own mapping.
    weights = {name: {region: {name: 1.0} for region in target.region_names} for name in target.names}
    names = [f"{name}_copy" for name in target.names]
    offsets = np.stack([source.shape(name) for name in target.names])
    all_names = list(target.names) + names
    result = generate_shapes(target.points, mesh.triangles, source.points, mesh.triangles,
                             np.concatenate([offsets, offsets]), all_names, training,
                             target.face_regions[mesh.triangle_face], target.region_names,
                             weights={copy: weights[name] for name, copy in zip(target.names, names)},
                             options=MethodOptions.paper())
    diag = np.linalg.norm(np.ptp(target.points, axis=0))
    for i, name in enumerate(target.names):
        assert np.abs(result.offsets[8 + i] - training[name]).max() < 1e-8 * diag, name
    # ``published`` is the same arithmetic inside the locality mask (the shape's support, where
    # the training shapes pin nothing); the ``rest`` region's hold is the mask's last part.
    local = generate_shapes(target.points, mesh.triangles, source.points, mesh.triangles,
                            np.concatenate([offsets, offsets]), all_names, training,
                            target.face_regions[mesh.triangle_face], target.region_names,
                            weights={copy: weights[name] for name, copy in zip(target.names, names)},
                            options=MethodOptions.published())
    rest = np.zeros(len(target.points), dtype=bool)
    rest[mesh.triangles[target.face_regions[mesh.triangle_face] == target.region_names.index("rest")].ravel()] = True
    artist = np.stack([training[name] for name in target.names])
    for i, name in enumerate(target.names):
        core = locality_core(target.points, offsets[i], offsets, artist) & ~rest
        moving = np.linalg.norm(training[name], axis=1) > 1e-3 * np.linalg.norm(training[name], axis=1).max()
        assert (core & moving).sum() >= 0.5 * moving.sum(), name
        assert np.abs(local.offsets[8 + i][core] - training[name][core]).max() < 1e-8 * diag, name
        assert np.array_equal(local.offsets[i], training[name])
    # Same mesh: the plain transfer is the source shape itself.
    assert np.abs(result.transfer - np.concatenate([offsets, offsets])).max() < 1e-8 * diag
