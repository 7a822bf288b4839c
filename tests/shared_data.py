"""Access to ../shared/data for tests and benchmarks.

Missing data skips a test with a clear reason, except in CI (CI=true), where
it fails. The loader reads USD with pxr; the engine under test does not.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"

#: The training subset of makehuman_head_train.usdc / makehuman_stylized_train.usdc.
TRAINING = ("browInnerUp", "eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthFunnel",
            "mouthPucker", "mouthSmileLeft", "mouthSmileRight")


def data_path(name: str) -> Path:
    path = (DATA / name).resolve()
    if not path.exists():
        message = f"shared data file {path} is missing (expected ../shared/data beside the project)"
        if os.environ.get("CI", "").lower() == "true":
            raise FileNotFoundError(message)
        import pytest
        pytest.skip(message)
    return path


@dataclass
class Face:
    points: np.ndarray          # (n, 3)
    counts: np.ndarray
    indices: np.ndarray
    names: list
    offsets: np.ndarray         # (k, n, 3)
    face_regions: np.ndarray    # (f,) int
    region_names: list
    meters_per_unit: float

    def shape(self, name: str) -> np.ndarray:
        return self.offsets[self.names.index(name)]

    @property
    def shapes(self) -> dict:
        """``{name: (n, 3) offsets}``."""
        return dict(zip(self.names, self.offsets))

    @property
    def face_region(self) -> np.ndarray:
        """Region name per face, ``(f,) object``."""
        return np.array(self.region_names, dtype=object)[self.face_regions]


def load_face(name: str) -> Face:
    from pxr import Usd, UsdGeom, UsdSkel
    stage = Usd.Stage.Open(str(data_path(name)))
    mesh_prim = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    mesh = UsdGeom.Mesh(mesh_prim)
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    binding = UsdSkel.BindingAPI(mesh_prim)
    names = list(binding.GetBlendShapesAttr().Get() or [])
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    offsets = np.zeros((len(names), len(points), 3))
    for i, target in enumerate(targets):
        shape = UsdSkel.BlendShape(stage.GetPrimAtPath(target))
        values = np.array(shape.GetOffsetsAttr().Get(), dtype=np.float64)
        indices = shape.GetPointIndicesAttr().Get()
        if indices is None or len(indices) == 0:   # dense offsets
            offsets[i] = values
        else:
            offsets[i, np.array(indices, dtype=np.int64)] = values
    primvar = UsdGeom.PrimvarsAPI(mesh_prim).GetPrimvar("faceRegion")
    region_names = list(primvar.Get())
    face_regions = np.array(primvar.GetIndices(), dtype=np.int64)
    return Face(points, np.array(mesh.GetFaceVertexCountsAttr().Get()),
                np.array(mesh.GetFaceVertexIndicesAttr().Get()), names, offsets, face_regions,
                region_names, UsdGeom.GetStageMetersPerUnit(stage))
