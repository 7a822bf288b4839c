"""Automatic face regions as a USD layer (``usdfacekey regions``).

The segmentation itself is :func:`usdfacekey.segment.segment_regions`
(per-triangle log-gradient features of the plain transfers of every source
shape, deterministic k-means, left/right split about the mesh's mid-plane,
edge-connected patches, small pieces merged). Here: the plain transfers (same
or different topology, through the pipeline's correspondence hook), readable
region names (:func:`name_regions`: ``browLeft``, ``mouth``, ``jawRight``, ...
by which ARKit group's shapes move the region most relative to elsewhere; +x
is the character's left as in the shared data), and the new layer: the
``faceRegion`` primvar (indexed token, uniform) over the target, sublayered by
relative path, stage metadata copied, written atomically.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from .gradients import deformation_gradients, inverse_frames
from .mesh import triangle_adjacency
from .segment import segment_regions
from .weights import log_gradient_features

DEFAULT_COUNT = 6
GROUPS = ("brow", "eye", "cheek", "nose", "mouth", "jaw")


@dataclass
class Segmentation:
    face_regions: np.ndarray       # (f,) int
    region_names: list
    info: dict = field(default_factory=dict)

    def counts(self) -> dict:
        return {n: int(np.sum(self.face_regions == i)) for i, n in enumerate(self.region_names)}


def face_adjacency(triangles, triangle_face) -> np.ndarray:
    """Pairs of faces sharing an edge (from triangle adjacency), ``(p, 2)`` with i < j."""
    pairs = np.asarray(triangle_face)[triangle_adjacency(np.asarray(triangles))]
    pairs = np.sort(pairs, axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    return np.unique(pairs, axis=0) if len(pairs) else pairs.reshape(0, 2)


def name_regions(points, triangles, triangle_face, face_count, face_regions, region_names, offsets,
                 shape_names):
    """Readable names: the ARKit group whose shapes move the region most relative to their
    motion elsewhere, plus ``Left``/``Right`` off the midline; ``rest`` stays ``rest``."""
    from .gradients import deformation_gradients, inverse_frames
    inverse = inverse_frames(points, triangles)
    counts = np.maximum(np.bincount(triangle_face, minlength=face_count), 1).astype(np.float64)
    feats = np.zeros((face_count, len(offsets)))
    for start in range(0, len(offsets), 8):
        g = deformation_gradients(inverse, points[None] + offsets[start:start + 8], triangles)
        mag = np.linalg.norm(log_gradient_features(g), axis=-1)
        for j in range(mag.shape[0]):
            feats[:, start + j] = np.bincount(triangle_face, weights=mag[j], minlength=face_count) / counts
    scale = np.percentile(feats, 99, axis=0)
    feats = feats / np.where(scale > 0, scale, 1.0)
    centroids = np.zeros((face_count, 3))
    np.add.at(centroids, triangle_face, points[triangles].mean(axis=1))
    centroids /= counts[:, None]
    midline = 0.5 * (points[:, 0].min() + points[:, 0].max())
    width = np.ptp(points[:, 0]) or 1.0
    groups = np.array([_group_of(n) for n in shape_names])
    moving = np.array([region_names[r] != "rest" for r in face_regions])
    names = []
    for r, old in enumerate(region_names):
        members = face_regions == r
        if old == "rest" or not members.any() or not moving.any():
            names.append(old)
            continue
        score = {g: float(feats[members][:, groups == g].mean() /
                          max(feats[moving][:, groups == g].mean(), 1e-12)) for g in set(groups)}
        group = max(sorted(score), key=lambda g: score[g])
        off = (centroids[members, 0].mean() - midline) / width
        names.append(group + ("Left" if off > 0.05 else ("Right" if off < -0.05 else "")))
    seen, unique = {}, []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        unique.append(n if seen[n] == 1 else f"{n}{seen[n]}")
    return unique


def _group_of(name):
    m = re.match(r"[a-z]+", name)
    head = m.group(0) if m else name
    for g in GROUPS:
        if head.startswith(g):
            return g
    return "region"


def segment_pair(pair, count=None) -> Segmentation:
    """Segment ``pair.truth`` (the target) under the plain transfer of every source shape."""
    from .method import plain_transfer
    src = pair.source
    offsets = np.stack([pair.to_target(s.offsets) for s in src.shapes])
    transfer, _ = plain_transfer(pair.solver, pair.source_points, src.mesh.triangles, offsets,
                                 pair.correspondence.get("correspondence"),
                                 pair.correspondence.get("vertex_correspondence"))
    if pair.corr is not None:
        transfer = pair.corr.fade_uncovered(transfer)
    tgt = pair.truth
    tris = tgt.mesh.triangles
    count = DEFAULT_COUNT if count is None else int(count)
    grads = deformation_gradients(inverse_frames(tgt.points, tris, pair.solver.degenerate),
                                  tgt.points[None] + transfer, tris)
    face_regions, names = segment_regions(tgt.points, tris, tgt.mesh.triangle_face, tgt.face_count, grads,
                                          count=count)
    names = name_regions(tgt.points, tris, tgt.mesh.triangle_face, tgt.face_count, face_regions, names,
                         transfer, src.shape_names)
    return Segmentation(np.asarray(face_regions, dtype=np.int64), names, {"count": count})


def author_regions_layer(target, segmentation, output_path, primvar="faceRegion", provenance=None):
    """A new layer over ``target`` (Character) with the regions as an indexed uniform token primvar."""
    from pxr import Sdf, UsdUtils, Vt
    from .usdio.write import PROVENANCE_KEY, _over_chain, _vt_dict, relative_asset_path
    fmt = "usdc" if os.path.splitext(output_path)[1].lower() in (".usdc", ".usd") else "usda"
    layer = Sdf.Layer.CreateAnonymous("regions." + fmt)
    UsdUtils.CopyLayerMetadata(target.stage.GetRootLayer(), layer, True, False)
    sub = relative_asset_path(target.file, os.path.dirname(os.path.abspath(output_path)))
    layer.subLayerPaths.append(sub)
    layer.documentation = f"Automatic face regions (usdfacekey regions) over {sub}."
    mesh_spec = _over_chain(layer, Sdf.Path(target.mesh_path))
    values = Sdf.AttributeSpec(mesh_spec, f"primvars:{primvar}", Sdf.ValueTypeNames.TokenArray,
                               Sdf.VariabilityUniform)
    values.default = Vt.TokenArray(list(segmentation.region_names))
    values.SetInfo("interpolation", "uniform")
    indices = Sdf.AttributeSpec(mesh_spec, f"primvars:{primvar}:indices", Sdf.ValueTypeNames.IntArray,
                                Sdf.VariabilityUniform)
    indices.default = Vt.IntArray.FromNumpy(np.asarray(segmentation.face_regions, dtype=np.int32))
    data = dict(layer.customLayerData)
    data[PROVENANCE_KEY] = _vt_dict(provenance or {})
    layer.customLayerData = data
    return layer


def regions_file(source, target, output_path, markers=None, count=None, primvar="faceRegion",
                 diagnostics=None, progress=None, cache_path=None) -> dict:
    """Read, segment, write the regions layer atomically; returns a summary."""
    from . import __version__
    from .errors import UsdFaceKeyError
    from .evaluate import load_pair
    from .pipeline import _input_record
    from .usdio.write import check_output_path, save_layer
    check_output_path(output_path)
    for p in (source, target):
        if os.path.exists(p) and os.path.exists(output_path) and os.path.samefile(p, output_path):
            raise UsdFaceKeyError("output path is an input file; choose another output",
                                  file=output_path, code="output")
    pair = load_pair(source, target, markers, diagnostics=diagnostics, progress=progress,
                     require_common=False, read_target_regions=False, cache_path=cache_path)
    if progress:
        progress(f"segmenting {pair.truth.face_count} faces by {len(pair.source.shapes)} transferred shapes")
    seg = segment_pair(pair, count)
    inputs = {"source": _input_record(pair.source, output_path, pair.source.content_hash),
              "target": _input_record(pair.truth, output_path, pair.truth.content_hash)}
    if markers:
        inputs["markers"] = _input_record(markers, output_path)
    provenance = {"tool": "usdfacekey", "version": __version__, "command": "regions",
                  "count": seg.info["count"], "primvar": primvar, "inputs": inputs,
                  "regions": list(seg.region_names)}
    layer = author_regions_layer(pair.truth, seg, output_path, primvar, provenance)
    save_layer(layer, output_path)
    return {"output": os.fspath(output_path), "regions": seg.counts(), "primvar": primvar,
            "faces": int(pair.truth.face_count), "count": seg.info["count"]}
