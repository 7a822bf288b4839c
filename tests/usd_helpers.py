"""Helpers for the USD tests: sample paths, hashing, reopening and checking written layers."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

import usdfacekey.usdio  # noqa: F401  (registers the schema before any stage is opened)

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_assets"
SOURCE = SAMPLES / "sample_source.usda"
TARGET = SAMPLES / "sample_target.usda"
BASELINE = ROOT / "tests" / "baseline"


def sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def copy_samples(folder: Path):
    """Copies of the two sample characters in ``folder`` (tests never touch the originals)."""
    src, tgt = folder / "source.usda", folder / "target.usda"
    shutil.copyfile(SOURCE, src)
    shutil.copyfile(TARGET, tgt)
    return src, tgt


def validation_messages(path) -> set:
    """Pixar's validators on the composed stage: a set of (validator, message) pairs."""
    stage = Usd.Stage.Open(str(path))
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    return {(e.GetName(), e.GetMessage()) for e in context.Validate(stage)}


def check_written_layer(path, target_path):
    """The output contract on a written layer.

    Returns (stage, mesh prim, names, {name: offsets evaluated by UsdSkel.BlendShapeQuery}).
    """
    stage = Usd.Stage.Open(str(path))
    mesh = next(p for p in stage.Traverse() if p.HasAPI(UsdSkel.BindingAPI)
                and p.GetTypeName() == "Mesh")
    binding = UsdSkel.BindingAPI(mesh)
    names = list(binding.GetBlendShapesAttr().Get())
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    assert len(names) == len(targets) == len(set(names))
    for name, target in zip(names, targets):
        prim = stage.GetPrimAtPath(target)
        assert prim and prim.IsA(UsdSkel.BlendShape), target
        if prim.HasAPI("FaceKeyGeneratedAPI"):
            assert prim.GetAttribute("facekey:sourceShape").Get() == name
    query = UsdSkel.BlendShapeQuery(binding)
    assert query.GetNumBlendShapes() == len(names)
    rest = np.asarray(UsdGeom.Mesh(mesh).GetPointsAttr().Get(), dtype=np.float32)
    sub_offsets = query.ComputeSubShapePointOffsets()
    point_indices = query.ComputeBlendShapePointIndices()
    evaluated = {}
    for i, name in enumerate(names):
        w = np.zeros(len(names), dtype=np.float32)
        w[i] = 1.0
        sub_weights, blend_idx, sub_idx = query.ComputeSubShapeWeights(Vt.FloatArray.FromNumpy(w))
        points = Vt.Vec3fArray.FromNumpy(rest.copy())
        assert query.ComputeDeformedPoints(sub_weights, blend_idx, sub_idx, point_indices,
                                           sub_offsets, points)
        deformed = np.asarray(points)
        assert np.all(np.isfinite(deformed)), name
        evaluated[name] = deformed - rest
    return stage, mesh, names, evaluated


def no_absolute_paths(path, *folders):
    text = Path(path).read_bytes()
    for folder in folders:
        assert os.fspath(folder).encode() not in text, f"absolute path {folder} in {path}"


def generated_shape_specs(layer):
    """The BlendShape prim specs a layer authors, in traversal order."""
    found = []
    layer.Traverse(Sdf.Path.absoluteRootPath, found.append)
    for path in found:
        spec = layer.GetPrimAtPath(path) if path.IsPrimPath() else None
        if spec and spec.typeName == "BlendShape":
            yield spec


def generated_shape_spec(layer, source_shape: str):
    """The first BlendShape spec of ``layer`` whose ``facekey:sourceShape`` is ``source_shape`` (KeyError if none)."""
    for spec in generated_shape_specs(layer):
        if spec.attributes["facekey:sourceShape"].default == source_shape:
            return spec
    raise KeyError(source_shape)
