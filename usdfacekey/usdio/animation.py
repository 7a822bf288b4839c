"""A review animation for usdview or a DCC: every generated shape in turn, 0 -> 1 -> 0.

:func:`review_animation_layer` builds a NEW small layer that sublayers the
generated layer (relative path; its stage metadata copied) and adds

- a ``SkelAnimation`` (``<Skeleton>/FaceKeyReview``) whose ``blendShapes`` are
  the generated shapes, in the layer's order, and whose ``blendShapeWeights``
  are time-sampled: shape ``k`` (0-based) is 0 at frame ``start + k * F``,
  exactly 1 at its peak frame ``start + k * F + F / 2`` (every other shape 0
  there) and back to 0 at ``start + (k + 1) * F``, where ``F`` is the frames per
  shape; joint transforms are the Skeleton's rest pose;
- ``skel:animationSource`` pointing to it, authored where the asset authors
  it (the Skeleton or the ancestor, usually the SkelRoot, that binds the
  current animation; the Skeleton itself if none does), since UsdSkel takes
  the animation of a Skeleton from there;
- ``startTimeCode`` / ``endTimeCode`` = the frame range, and in
  ``customLayerData["usdfacekey"]`` the table: ``kind`` = ``"reviewAnimation"``,
  ``layer`` (the sublayer), ``animation`` (prim path), ``framesPerShape``,
  ``frameRange`` [start, end], ``order`` (shape names) and ``frames``
  {shape: [start, peak, end]}.

The generated layer itself is not touched.
"""

from __future__ import annotations

import os

import numpy as np
from pxr import Sdf, Usd, UsdSkel, UsdUtils, Vt

from .. import __version__
from ..errors import UsdFaceKeyError
from .read import read_character
from .write import GENERATED_API, PROVENANCE_KEY, _attr, over_chain, relative_asset_path

#: Default frames per shape (0 -> 1 over half of them, 1 -> 0 over the other half).
FRAMES_PER_SHAPE = 6
#: Name of the review SkelAnimation prim (a child of the Skeleton).
ANIMATION_NAME = "FaceKeyReview"


def generated_shape_names(char):
    """Names of the shapes usdfacekey generated on the character's mesh (FaceKeyGeneratedAPI)."""
    names = []
    for s in char.shapes:
        prim = char.stage.GetPrimAtPath(s.prim_path)
        if prim and GENERATED_API in prim.GetAppliedSchemas():
            names.append(s.name)
    return names


def frame_table(names, frames_per_shape=FRAMES_PER_SHAPE, start=1):
    """``{name: (start, peak, end)}`` and the frame range ``(start, end)``."""
    f = int(frames_per_shape)
    if f < 2 or f % 2:
        raise UsdFaceKeyError("frames per shape must be an even number >= 2", code="usage")
    table = {n: (start + k * f, start + k * f + f // 2, start + (k + 1) * f)
             for k, n in enumerate(names)}
    return table, (start, start + len(names) * f)


def _binding_prim(skel_prim):
    """The prim that authors the Skeleton's ``skel:animationSource`` (or the Skeleton)."""
    p = skel_prim
    while p and not p.IsPseudoRoot():
        rel = p.GetRelationship("skel:animationSource")
        if rel and rel.HasAuthoredTargets():
            return p
        p = p.GetParent()
    return skel_prim


def review_animation_layer(layer_path, output_path, frames_per_shape=FRAMES_PER_SHAPE, start=1,
                           mesh=None, shapes=None):
    """Build the review animation layer (in memory; save it with ``write.save_layer``).

    Parameters
    ----------
    layer_path : str
        The generated layer (saved on disk).
    output_path : str
        Where the new layer will be saved (its sublayer path is relative to it).
    frames_per_shape : int
        Even, >= 2.
    start : int
        First frame.
    mesh : str, optional
        Face mesh prim path.
    shapes : list of str, optional
        The shapes to step through (default: every generated shape).

    Returns
    -------
    (Sdf.Layer, dict)
        The layer and its frame table (as in customLayerData).
    """
    char = read_character(layer_path, mesh_path=mesh, role="layer", read_regions=False)
    names = generated_shape_names(char) if shapes is None else list(shapes)
    missing = [n for n in names if n not in char.shape_names]
    if missing:
        raise UsdFaceKeyError(f"no such shapes on the mesh: {', '.join(missing)}", layer_path,
                              char.mesh_path, code="usage")
    if not names:
        raise UsdFaceKeyError("the layer has no generated shapes (no BlendShape with "
                              f"{GENERATED_API}) to animate", layer_path, char.mesh_path,
                              code="usage")
    stage = char.stage
    mesh_prim = stage.GetPrimAtPath(char.mesh_path)
    skel = UsdSkel.BindingAPI(mesh_prim).GetInheritedSkeleton()
    if not skel:
        raise UsdFaceKeyError("the face mesh is bound to no Skeleton (skel:skeleton); a review "
                              "animation needs one", layer_path, char.mesh_path, code="stage.no_skeleton")
    table, (first, last) = frame_table(names, frames_per_shape, start)

    src_layer = stage.GetRootLayer()
    layer = Sdf.Layer.CreateAnonymous("review.usda")
    UsdUtils.CopyLayerMetadata(src_layer, layer, True, False)
    sub = relative_asset_path(layer_path, os.path.dirname(os.path.abspath(output_path)))
    layer.subLayerPaths.append(sub)
    layer.startTimeCode, layer.endTimeCode = float(first), float(last)
    layer.documentation = (f"Review animation over {sub}: every generated shape in turn, 0 -> 1 -> 0 "
                           f"over {frames_per_shape} frames; table in customLayerData"
                           f"['{PROVENANCE_KEY}'].")

    skel_path = skel.GetPrim().GetPath()
    existing = {c.GetName() for c in skel.GetPrim().GetAllChildren()}
    name = ANIMATION_NAME
    k = 1
    while name in existing:
        name, k = f"{ANIMATION_NAME}{k}", k + 1
    anim_path = skel_path.AppendChild(name)
    anim_spec = Sdf.PrimSpec(over_chain(layer, skel_path), name, Sdf.SpecifierDef, "SkelAnimation")

    joints = list(skel.GetJointsAttr().Get() or [])
    rest = skel.GetRestTransformsAttr().Get()
    _attr(anim_spec, "joints", Sdf.ValueTypeNames.TokenArray, Vt.TokenArray(joints))
    if joints:
        if rest is None or len(rest) != len(joints):
            raise UsdFaceKeyError("the Skeleton's restTransforms do not match its joints",
                                  layer_path, str(skel_path), code="stage.rest_transforms")
        decomposed = UsdSkel.DecomposeTransforms(rest)
        if not decomposed:
            raise UsdFaceKeyError("the Skeleton's restTransforms cannot be decomposed",
                                  layer_path, str(skel_path), code="stage.rest_transforms")
        translations, rotations, scales = decomposed
        for attr, type_name, value in (("translations", Sdf.ValueTypeNames.Float3Array, translations),
                                       ("rotations", Sdf.ValueTypeNames.QuatfArray, rotations),
                                       ("scales", Sdf.ValueTypeNames.Half3Array, scales)):
            _attr(anim_spec, attr, type_name, value, variability=Sdf.VariabilityVarying)
    _attr(anim_spec, "blendShapes", Sdf.ValueTypeNames.TokenArray, Vt.TokenArray(names))
    weights = _attr(anim_spec, "blendShapeWeights", Sdf.ValueTypeNames.FloatArray,
                    Vt.FloatArray(len(names), 0.0), variability=Sdf.VariabilityVarying)
    zero = np.zeros(len(names), dtype=np.float32)
    for k, n in enumerate(names):
        s, peak, _ = table[n]
        layer.SetTimeSample(weights.path, float(s), Vt.FloatArray.FromNumpy(zero))
        w = zero.copy()
        w[k] = 1.0
        layer.SetTimeSample(weights.path, float(peak), Vt.FloatArray.FromNumpy(w))
    layer.SetTimeSample(weights.path, float(last), Vt.FloatArray.FromNumpy(zero))

    bind = _binding_prim(skel.GetPrim())
    bind_spec = over_chain(layer, bind.GetPath())
    if "SkelBindingAPI" not in bind.GetAppliedSchemas():
        bind_spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["SkelBindingAPI"]))
    rel = Sdf.RelationshipSpec(bind_spec, "skel:animationSource", False, Sdf.VariabilityUniform)
    rel.targetPathList.explicitItems = [anim_path]

    record = {"tool": "usdfacekey", "version": __version__, "kind": "reviewAnimation",
              "layer": sub, "animation": str(anim_path), "mesh": char.mesh_path,
              "framesPerShape": int(frames_per_shape), "frameRange": [float(first), float(last)],
              "order": names, "frames": {n: [float(x) for x in table[n]] for n in names}}
    data = dict(layer.customLayerData)
    data[PROVENANCE_KEY] = {
        **{k: v for k, v in record.items() if k not in ("order", "frameRange", "frames")},
        "order": Vt.StringArray(names), "frameRange": Vt.DoubleArray([float(first), float(last)]),
        "frames": {n: Vt.DoubleArray([float(x) for x in table[n]]) for n in names}}
    layer.customLayerData = data
    return layer, record


def weights_at(stage_path, frame):
    """``{shape: weight}`` the review animation gives the face mesh at ``frame`` (for checks)."""
    stage = Usd.Stage.Open(os.fspath(stage_path))
    char = read_character(stage, read_regions=False)
    mesh_prim = stage.GetPrimAtPath(char.mesh_path)
    cache = UsdSkel.Cache()
    root = UsdSkel.Root.Find(mesh_prim)
    cache.Populate(root, Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(UsdSkel.BindingAPI(mesh_prim).GetInheritedSkeleton())
    anim = query.GetAnimQuery()
    values = anim.ComputeBlendShapeWeights(Usd.TimeCode(frame))
    return dict(zip(list(anim.GetBlendShapeOrder()), [float(v) for v in values]))
