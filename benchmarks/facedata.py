"""Read the shared face data (USD) into plain arrays, for benchmarks and tests.

This is the only place in benchmarks/tests that touches pxr.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / ".." / "shared" / "data"

MESH_PATHS = {"ict_source.usdc": "/IctFace/Geom/Face",
              "makehuman_head.usdc": "/MakeHumanHead/Geom/Face",
              "makehuman_head_train.usdc": "/MakeHumanHead/Geom/Face"}

TRAINING = ("browInnerUp", "eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthFunnel",
            "mouthPucker", "mouthSmileLeft", "mouthSmileRight")


@dataclass
class Face:
    points: np.ndarray            # (n, 3)
    counts: np.ndarray            # (f,)
    indices: np.ndarray           # (sum counts,)
    meters_per_unit: float
    shapes: dict = field(default_factory=dict)   # name -> dense (n, 3) offsets
    face_region: np.ndarray | None = None        # (f,) region name per face


def load_face(name: str, mesh_path: str | None = None) -> Face:
    from pxr import Usd, UsdGeom, UsdSkel
    stage = Usd.Stage.Open(str(DATA / name))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path or MESH_PATHS[name]))
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get(), dtype=np.int64)
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64)
    face = Face(points, counts, indices, float(UsdGeom.GetStageMetersPerUnit(stage)))
    binding = UsdSkel.BindingAPI(mesh)
    names = list(binding.GetBlendShapesAttr().Get() or [])
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    assert len(names) == len(targets), "skel:blendShapes and skel:blendShapeTargets differ in length"
    for shape_name, target in zip(names, targets):
        shape = UsdSkel.BlendShape(stage.GetPrimAtPath(target))
        offsets = np.array(shape.GetOffsetsAttr().Get(), dtype=np.float64)
        index_values = shape.GetPointIndicesAttr().Get()
        dense = np.zeros_like(points)
        if index_values is None or len(index_values) == 0:
            dense[:] = offsets
        else:
            dense[np.array(index_values, dtype=np.int64)] = offsets
        face.shapes[str(shape_name)] = dense
    primvar = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("faceRegion")
    if primvar and primvar.HasValue():
        face.face_region = np.array(primvar.ComputeFlattened(), dtype=object)
    return face
