"""Author generated key shapes as a new Sdf layer over the target asset.

The output contract (tests hold it):

- a NEW layer whose only sublayer is the target asset, by a path relative to
  the output file; the target's stage metadata is copied
  (``UsdUtils.CopyLayerMetadata``: upAxis, metersPerUnit, time codes, ...);
- one ``BlendShape`` per generated shape, a child of the target mesh, with
  sparse ``offsets`` / ``pointIndices`` (points whose offset, or any
  inbetween's, is longer than :data:`SPARSE_OFFSET_THRESHOLD` times the
  mesh's bounding-box diagonal) and its inbetweens; the applied API schema
  ``FaceKeyGeneratedAPI`` records the source shape, method and region weights;
- on a mesh with authored per-point normals (``vertex``/``varying``), ``normalOffsets``
  for the shape and each inbetween (``engine.normals``: the authored normal turned as the
  computed normal turns), over the same ``pointIndices`` (which then also hold the points
  whose normal turns by more than :data:`NORMAL_OFFSET_THRESHOLD` though they do not move);
- ``skel:blendShapes`` and ``skel:blendShapeTargets`` authored as FULL
  explicit lists (the target's order kept, new shapes appended) - never
  list-edited, so names and targets cannot mis-pair when the base changes;
- the SkelAnimation that drives the mesh gets ``blendShapes`` and
  ``blendShapeWeights`` re-authored (default and every time sample; the new
  shapes get weight 0), since time samples do not merge across layers;
- provenance in ``customLayerData["usdfacekey"]``: tool version, method,
  weights, relative input paths and the sha256 of their bytes. No time
  stamps and no absolute paths: the same inputs give a byte-identical layer.

The layer is built with the Sdf API (no composition) in memory;
:func:`save_layer` writes it to a temporary file in the destination folder
and renames it into place, so nothing partial is ever left.
"""

from __future__ import annotations

import errno
import json
import os
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Tf, Usd, UsdUtils, Vt

from ..engine.mesh import bounding_box_diagonal
from ..engine.normals import normal_offsets, vertex_normals
from ..errors import UsdFaceKeyError
from ..files import commit, create_exclusive, no_space, remove_stale_temps, write_error
from .normals import read_authored_normals

#: A point is kept in a generated BlendShape's sparse ``pointIndices`` when
#: the length of its offset (or of any of its inbetweens' offsets) exceeds
#: this fraction of the target mesh's bounding-box diagonal (the convention
#: of the shared data). Dropped offsets are below 1e-7 of the diagonal.
SPARSE_OFFSET_THRESHOLD = 1e-7

#: A point that does not move is still kept in ``pointIndices`` when its authored normal's offset
#: is longer than this (normals are unit: about a 1e-6 radian turn, far below what shading shows).
NORMAL_OFFSET_THRESHOLD = 1e-6

#: Name of the applied API schema on every generated BlendShape.
GENERATED_API = "FaceKeyGeneratedAPI"
#: Key of the provenance dictionary in customLayerData.
PROVENANCE_KEY = "usdfacekey"
#: Decimal places of region weights in facekey:regionWeights (keeps output stable).
WEIGHT_DIGITS = 6
#: Decimal places of facekey:predictedRatio.
CONFIDENCE_DIGITS = 4


@dataclass
class GeneratedShape:
    """A shape to author.

    Attributes
    ----------
    name : str
        Name in ``skel:blendShapes`` (the source shape's name).
    offsets : (n, 3) float
        Dense offsets on the target's points.
    inbetweens : list of (name, weight, (n, 3) offsets)
    method : str
    region_weights : dict {region: {training: weight}}
    confidence : str
        "none", "better", "level" or "fallback" (``engine.confidence``)
    predicted_ratio : float or None
        Predicted RMS error against plain transfer's.
    """

    name: str
    offsets: np.ndarray
    inbetweens: list = field(default_factory=list)
    method: str = "mapped"
    region_weights: dict = field(default_factory=dict)
    confidence: str = "none"
    predicted_ratio: float | None = None


def relative_asset_path(path, anchor_dir):
    """``path`` relative to ``anchor_dir`` as a USD anchored asset path (``./x`` or ``../x``)."""
    rel = os.path.relpath(os.path.abspath(path), os.path.abspath(anchor_dir)).replace(os.sep, "/")
    return rel if rel.startswith("../") else "./" + rel


def region_weights_json(weights) -> str:
    """Canonical JSON (sorted keys, rounded weights) of ``{region: {training: weight}}``."""
    clean = {str(r): {str(t): round(float(w), WEIGHT_DIGITS) for t, w in sorted(tw.items())}
             for r, tw in sorted((weights or {}).items())}
    return json.dumps(clean, sort_keys=True, separators=(",", ":"))


def _unique_child_name(existing, wanted):
    name = Tf.MakeValidIdentifier(wanted)
    if name not in existing:
        return name
    k = 1
    while f"{name}_generated{k}" in existing:
        k += 1
    return f"{name}_generated{k}"


def _inbetween_property_names(names) -> list:
    """Property names (after ``inbetweens:``) for inbetween ``names``: a valid namespaced name is kept
    as it is (``x:y`` stays ``x:y``), others are made valid; distinct inbetweens never share one."""
    out, used = [], set()
    for name in names:
        valid = Sdf.Path.IsValidNamespacedIdentifier(name)
        candidate = name if valid else ":".join(Tf.MakeValidIdentifier(p) for p in str(name).split(":") if p) \
            or Tf.MakeValidIdentifier(str(name))
        base, k = candidate, 1
        while candidate in used:
            candidate, k = f"{base}_{k}", k + 1
        used.add(candidate)
        out.append(candidate)
    return out


def _sparse(offsets, inbetweens, threshold):
    lengths = np.linalg.norm(offsets, axis=1)
    keep = lengths > threshold
    for _, _, ib in inbetweens:
        keep |= np.linalg.norm(ib, axis=1) > threshold
    return np.flatnonzero(keep)


def _vec3f_array(a):
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32).reshape(-1, 3))


def over_chain(layer, path):
    """Create ``over`` specs down to ``path`` (the namespace of the sublayered asset)."""
    # Iterative: a mesh nested thousands of prims deep must not exhaust Python's recursion limit.
    missing = []
    while path != Sdf.Path.absoluteRootPath and not layer.GetPrimAtPath(path):
        missing.append(path)
        path = path.GetParentPath()
    spec = layer.pseudoRoot if path == Sdf.Path.absoluteRootPath else layer.GetPrimAtPath(path)
    for p in reversed(missing):
        spec = Sdf.PrimSpec(spec, p.name, Sdf.SpecifierOver)
    return spec


def _attr(prim_spec, name, type_name, value, variability=Sdf.VariabilityUniform, custom=False):
    spec = Sdf.AttributeSpec(prim_spec, name, type_name, variability, custom)
    if value is not None:
        spec.default = value
    return spec


def author_layer(target, shapes, output_path=None, provenance=None, file_format="usda", secondary=()):
    """Build the output layer (in memory, not saved).

    Parameters
    ----------
    target : usdfacekey.usdio.read.Character
        The target character (its ``stage`` is used to read the existing
        lists and the driving SkelAnimation).
    shapes : list of GeneratedShape
        Shapes to add; none of them may already be a target shape.
    output_path : str, optional
        Where the layer will be saved; the sublayer path to the target is made
        relative to its folder. Without it the target's own path is used.
    provenance : dict, optional
        Extra entries for ``customLayerData["usdfacekey"]`` (JSON-like values).
    file_format : "usda" or "usdc"
    secondary : list of (usdio.character.SecondaryMesh, list of GeneratedShape)
        Shapes for the character's other meshes (teeth, eyes, ...), authored the same way
        under each mesh; the SkelAnimation's list gets the face's new names, then theirs.

    Returns
    -------
    Sdf.Layer
        An anonymous layer; save it with :func:`save_layer`.
    """
    stage = target.stage
    src_layer = stage.GetRootLayer()
    layer = Sdf.Layer.CreateAnonymous("usdfacekey." + file_format)
    UsdUtils.CopyLayerMetadata(src_layer, layer, True, False)
    if target.file is None:
        raise UsdFaceKeyError("the target stage has no file on disk to sublayer; save it first",
                              code="output")
    sub = relative_asset_path(target.file, os.path.dirname(os.path.abspath(output_path))) \
        if output_path else target.file.replace(os.sep, "/")
    layer.subLayerPaths.append(sub)
    layer.documentation = (f"Key shapes generated by usdfacekey over {sub}; "
                           f"provenance in customLayerData['{PROVENANCE_KEY}'].")

    existing_names = set(target.shape_names)
    clash = [s.name for s in shapes if s.name in existing_names]
    if clash:
        raise UsdFaceKeyError(f"refusing to re-author artist shapes already on the target: "
                              f"{', '.join(clash)}", target.file, target.mesh_path, code="output")

    _author_mesh_shapes(layer, stage, target, target.mesh_path, target.points, target.mesh.triangles, target.shapes,
                        shapes)
    new_names = [s.name for s in shapes]
    for part, part_shapes in secondary or ():
        clash = [s.name for s in part_shapes if s.name in set(part.shape_names)]
        if clash:
            raise UsdFaceKeyError(f"refusing to re-author artist shapes already on {part.path}: "
                                  f"{', '.join(clash)}", target.file, part.path, code="output")
        _author_mesh_shapes(layer, stage, target, part.path, part.points, part.mesh.triangles, part.shapes,
                            part_shapes)
        new_names += [s.name for s in part_shapes if s.name not in new_names]

    if target.animation_path:
        _author_animation(stage, layer, Sdf.Path(target.animation_path), new_names)

    data = dict(layer.customLayerData)
    data[PROVENANCE_KEY] = vt_dict(provenance or {})
    layer.customLayerData = data
    return layer


def _author_mesh_shapes(layer, stage, target, mesh_path_str, points, triangles, existing, shapes):
    """BlendShape children for ``shapes`` under one mesh (``points (n, 3)``, ``triangles (m, 3)``,
    as read), and its full name and target lists."""
    mesh_path = Sdf.Path(mesh_path_str)
    mesh_prim = stage.GetPrimAtPath(mesh_path)
    mesh_spec = over_chain(layer, mesh_path)
    diagonal = bounding_box_diagonal(points)
    threshold = SPARSE_OFFSET_THRESHOLD * diagonal

    normals = _offsettable_normals(mesh_prim, points, triangles)
    children = {c.GetName() for c in mesh_prim.GetAllChildren()}
    names = [s.name for s in existing]
    targets = [Sdf.Path(s.prim_path) for s in existing]
    for shape in shapes:
        child = _unique_child_name(children, shape.name)
        children.add(child)
        bs = Sdf.PrimSpec(mesh_spec, child, Sdf.SpecifierDef, "BlendShape")
        bs.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=[GENERATED_API]))
        offsets = np.asarray(shape.offsets, dtype=np.float64)
        if offsets.shape != points.shape or not np.all(np.isfinite(offsets)):
            raise UsdFaceKeyError(f"generated shape '{shape.name}' has bad offsets "
                                  f"(shape {offsets.shape}, finite={np.all(np.isfinite(offsets))})",
                                  target.file, str(bs.path), code="output")
        inbetweens = [(n, float(w), np.asarray(o, dtype=np.float64)) for n, w, o in shape.inbetweens]
        for ib_name, weight, ib_off in inbetweens:
            if ib_off.shape != points.shape or not np.all(np.isfinite(ib_off)) \
                    or not np.isfinite(weight):
                raise UsdFaceKeyError(f"generated shape '{shape.name}' has a bad inbetween "
                                      f"'{ib_name}' (non-finite or wrongly sized); refusing to "
                                      f"write it", target.file, str(bs.path), code="output")
        if not _finite_weights(shape.region_weights):
            raise UsdFaceKeyError(f"generated shape '{shape.name}' has non-finite region weights; "
                                  f"refusing to write it", target.file, str(bs.path), code="output")
        keep = _sparse(offsets, inbetweens, threshold)
        turns = None
        if normals is not None:      # (shape, inbetween, ...) normal offsets; moving normals kept too
            authored, rest_normals = normals
            turns = [normal_offsets(points, triangles, o, authored, rest_normals)
                     for o in [offsets] + [o for _, _, o in inbetweens]]
            turned = np.zeros(len(points), dtype=bool)
            for t in turns:
                turned |= np.linalg.norm(t, axis=1) > NORMAL_OFFSET_THRESHOLD
            turned[keep] = True
            keep = np.flatnonzero(turned)
        _attr(bs, "offsets", Sdf.ValueTypeNames.Vector3fArray, _vec3f_array(offsets[keep]))
        _attr(bs, "pointIndices", Sdf.ValueTypeNames.IntArray,
              Vt.IntArray.FromNumpy(keep.astype(np.int32)))
        if turns is not None:
            _attr(bs, "normalOffsets", Sdf.ValueTypeNames.Vector3fArray, _vec3f_array(turns[0][keep]))
        for k, (ib_name, weight, ib_off) in enumerate(zip(_inbetween_property_names([n for n, _, _ in inbetweens]),
                                                          [w for _, w, _ in inbetweens],
                                                          [o for _, _, o in inbetweens])):
            spec = _attr(bs, f"inbetweens:{ib_name}",
                         Sdf.ValueTypeNames.Vector3fArray, _vec3f_array(ib_off[keep]), custom=False)
            spec.SetInfo("weight", float(weight))
            if turns is not None:
                _attr(bs, f"inbetweens:{ib_name}:normalOffsets", Sdf.ValueTypeNames.Vector3fArray,
                      _vec3f_array(turns[k + 1][keep]))
        _attr(bs, "facekey:sourceShape", Sdf.ValueTypeNames.Token, shape.name)
        _attr(bs, "facekey:method", Sdf.ValueTypeNames.Token, shape.method)
        _attr(bs, "facekey:regionWeights", Sdf.ValueTypeNames.String,
              region_weights_json(shape.region_weights))
        if shape.confidence != "none":
            _attr(bs, "facekey:confidence", Sdf.ValueTypeNames.Token, shape.confidence)
        if shape.predicted_ratio is not None and np.isfinite(shape.predicted_ratio):
            _attr(bs, "facekey:predictedRatio", Sdf.ValueTypeNames.Float,
                  round(float(shape.predicted_ratio), CONFIDENCE_DIGITS))
        names.append(shape.name)
        targets.append(bs.path)

    _attr(mesh_spec, "skel:blendShapes", Sdf.ValueTypeNames.TokenArray, Vt.TokenArray(names))
    rel = Sdf.RelationshipSpec(mesh_spec, "skel:blendShapeTargets", False, Sdf.VariabilityUniform)
    rel.targetPathList.explicitItems = targets


def _offsettable_normals(mesh_prim, points, triangles):
    """``(authored normals (n, 3), rest computed normals (n, 3))`` of a mesh whose authored normals
    UsdSkel can offset (per point), else None (none, or faceVarying/uniform: the job warns about those)."""
    authored = read_authored_normals(mesh_prim, len(points))
    if authored is None or authored.values is None:
        return None
    return authored.values, vertex_normals(points, triangles)


def _finite_weights(weights):
    """True when every region weight is a finite number (the output never holds NaN/inf)."""
    try:
        return all(np.isfinite(float(w)) for tw in (weights or {}).values() for w in tw.values())
    except (TypeError, ValueError, AttributeError):
        return False


def vt_dict(value):
    """JSON-like data -> values USD dictionaries can hold (lists of str -> VtStringArray)."""
    if isinstance(value, dict):
        return {str(k): vt_dict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        if all(isinstance(v, str) for v in value):
            return Vt.StringArray(list(value))
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return Vt.DoubleArray([float(v) for v in value])
        return json.dumps(value, sort_keys=True)
    return value


def _author_animation(stage, layer, anim_path, new_names):
    """Re-author the driving SkelAnimation's blendShapes/blendShapeWeights, aligned."""
    anim = stage.GetPrimAtPath(anim_path)
    names_attr = anim.GetAttribute("blendShapes")
    weights_attr = anim.GetAttribute("blendShapeWeights")
    old = list(names_attr.Get() or []) if names_attr else []
    add = [n for n in new_names if n not in old]
    if not add:
        return
    spec = over_chain(layer, anim_path)
    _attr(spec, "blendShapes", Sdf.ValueTypeNames.TokenArray, Vt.TokenArray(old + add))
    w_spec = _attr(spec, "blendShapeWeights", Sdf.ValueTypeNames.FloatArray, None,
                   variability=Sdf.VariabilityVarying)

    def padded(value):
        w = np.zeros(len(old) + len(add), dtype=np.float32)
        if value is not None:
            v = np.asarray(value, dtype=np.float32)
            w[:min(len(v), len(old))] = v[:len(old)]
        return Vt.FloatArray.FromNumpy(w)

    if weights_attr and weights_attr.HasAuthoredValue():
        default = weights_attr.Get(Usd.TimeCode.Default())
        if default is not None:
            w_spec.default = padded(default)
        for t in weights_attr.GetTimeSamples():
            layer.SetTimeSample(w_spec.path, t, padded(weights_attr.Get(t)))
    else:
        w_spec.default = padded(None)


def author_regions_layer(target, face_regions, region_names, output_path, primvar="faceRegion", provenance=None):
    """A new layer over ``target`` (Character) with ``face_regions (f,)`` int into ``region_names``
    as an indexed uniform token primvar (``usdfacekey regions``)."""
    fmt = "usdc" if os.path.splitext(output_path)[1].lower() in (".usdc", ".usd") else "usda"
    layer = Sdf.Layer.CreateAnonymous("regions." + fmt)
    UsdUtils.CopyLayerMetadata(target.stage.GetRootLayer(), layer, True, False)
    sub = relative_asset_path(target.file, os.path.dirname(os.path.abspath(output_path)))
    layer.subLayerPaths.append(sub)
    layer.documentation = f"Automatic face regions (usdfacekey regions) over {sub}."
    mesh_spec = over_chain(layer, Sdf.Path(target.mesh_path))
    values = Sdf.AttributeSpec(mesh_spec, f"primvars:{primvar}", Sdf.ValueTypeNames.TokenArray,
                               Sdf.VariabilityUniform)
    values.default = Vt.TokenArray(list(region_names))
    values.SetInfo("interpolation", "uniform")
    indices = Sdf.AttributeSpec(mesh_spec, f"primvars:{primvar}:indices", Sdf.ValueTypeNames.IntArray,
                                Sdf.VariabilityUniform)
    indices.default = Vt.IntArray.FromNumpy(np.asarray(face_regions, dtype=np.int32))
    data = dict(layer.customLayerData)
    data[PROVENANCE_KEY] = vt_dict(provenance or {})
    layer.customLayerData = data
    return layer


def check_output_path(path):
    """Fail early (before any work) on an output path that cannot be written."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.splitext(path)[1].lower() not in (".usda", ".usdc", ".usd"):
        raise UsdFaceKeyError("output must end in .usda, .usdc or .usd", file=path, code="output")
    if not os.path.isdir(folder):
        raise UsdFaceKeyError("output folder does not exist", file=path, code="output")
    if os.path.isdir(path):
        raise UsdFaceKeyError("output is a directory", file=path, code="output")
    if not os.access(folder, os.W_OK):
        raise UsdFaceKeyError("output folder is not writable", file=path, code="output")


def layer_dependencies(layer, anchor_dir):
    """Real paths of what ``layer`` (e.g. an anonymous layer from ``author_layer``) sublayers,
    references or pays load, resolved against ``anchor_dir`` (the folder it will be saved in),
    and the ones of those that do not exist: ``(paths, missing)``."""
    paths, missing = set(), []
    for asset in list(layer.subLayerPaths) + list(layer.GetCompositionAssetDependencies()):
        if not asset or asset.startswith("anon:"):
            continue
        full = asset if os.path.isabs(asset) else os.path.join(anchor_dir, asset)
        paths.add(os.path.realpath(os.path.abspath(full)))
        if not os.path.exists(full) and asset not in missing:
            missing.append(asset)
    return paths, missing


def save_layer(layer, path):
    """Write ``layer`` to ``path`` atomically and durably (``usdfacekey.files``: an exclusive
    temporary file in the same folder, fsync, rename, fsync of the folder).

    The format follows the extension (.usda, .usdc or .usd = crate). On any
    failure the temporary file is removed and an existing ``path`` is left as it
    was; temporary files of earlier runs killed while writing this output are
    removed first. This is the low-level writer: it applies no output rules
    (``usdfacekey.pipeline.save_layer`` and the jobs do, through ``usdio.safety``).
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    check_output_path(path)
    deps, _ = layer_dependencies(layer, folder)
    if os.path.realpath(os.path.abspath(path)) in deps:
        raise UsdFaceKeyError("output path is a layer this layer sublayers (an input); refusing to "
                              "overwrite it, choose another output", file=path, code="output")
    remove_stale_temps(path)
    try:
        fd, tmp = create_exclusive(path)
        os.close(fd)
    except OSError as e:
        raise write_error(path, e, "output layer") from None
    try:
        if not _export(layer, tmp):
            raise UsdFaceKeyError("could not write the output layer" + (
                " (no space left on device)" if no_space(folder=folder) else ""), file=path, code="output")
        commit(tmp, path)
    except Tf.ErrorException as e:
        if no_space(folder=folder):
            raise write_error(path, OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), "output layer") from None
        raise UsdFaceKeyError(f"could not write the output layer ({_last_line(e)})",
                              file=path, code="output") from None
    except OSError as e:
        raise write_error(path, e, "output layer") from None
    finally:
        _remove_temp(tmp)


def _export(layer, path) -> bool:
    """``layer.Export(path)`` (one place, so that tests can stand in a full disk)."""
    return layer.Export(path)


def _last_line(error) -> str:
    lines = str(error).strip().splitlines()
    return lines[-1][:300] if lines else type(error).__name__


def _remove_temp(tmp):
    """Remove our temporary file and the one USD's exporter made beside it (``<stem>.XXXXXX``)."""
    stem = os.path.splitext(os.path.basename(tmp))[0]
    folder = os.path.dirname(tmp)
    try:
        names = os.listdir(folder)
    except OSError:
        names = []
    for name in names:
        if name == os.path.basename(tmp) or (name.startswith(stem + ".") and len(name) == len(stem) + 7):
            try:
                os.unlink(os.path.join(folder, name))
            except OSError:
                pass
