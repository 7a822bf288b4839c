"""Automatic face regions as a USD layer (``usdfacekey regions``).

Two segmentations of the target's faces by how they move under the plain
transfer of every source shape, both deterministic:

- ``patterns`` (default, :func:`segment_motion_patterns`): per face the
  log-gradient magnitude of every shape, each shape normalised by its 99th
  percentile and square-rooted, smoothed over 3 rings; faces below
  ``REST_LEVEL`` are ``rest``; k-means (farthest-point init from the most
  active face) on the row-normalised pattern of *which* shapes move a face;
  left/right split by x about the bounding-box midline when each side holds
  ``SPLIT_SHARE``; one connected patch per label, pieces and labels under
  ``MIN_SHARE`` of the faces join the neighbour sharing most edges;
- ``segment`` (:func:`usdfacekey.segment.segment_regions`, style branch):
  PCA of the full log-gradient features, k-means, left/right, patches.

Here also: the plain transfers (same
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

from ..engine.gradients import deformation_gradients, inverse_frames
from ..engine.mesh import triangle_adjacency
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from .segment import segment_regions
from ..engine.weights import log_gradient_features

DEFAULT_COUNT = 6
GROUPS = ("brow", "eye", "cheek", "nose", "mouth", "jaw")

#: constants of :func:`segment_motion_patterns`
REST_LEVEL = 0.08
SPLIT_SHARE = 0.15
MIN_SHARE = 0.005
SMOOTH_PASSES = 3
ALGORITHMS = ("patterns", "segment")
#: ``patterns`` by measurement and by looking (see README "How good is it"): on the real
#: pair ``segment`` gave two half-face regions and 6-face fragments.
DEFAULT_ALGORITHM = "patterns"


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
    from ..engine.gradients import deformation_gradients, inverse_frames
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


def _pattern_features(points, triangles, triangle_face, face_count, offsets) -> np.ndarray:
    """``(f, k)`` per-face log-gradient magnitude of each shape's offsets."""
    inverse = inverse_frames(points, triangles)
    per_face = np.zeros((face_count, len(offsets)))
    counts = np.bincount(triangle_face, minlength=face_count).astype(np.float64)
    for start in range(0, len(offsets), 8):    # chunks keep memory small
        g = deformation_gradients(inverse, points[None] + offsets[start:start + 8], triangles)
        mag = np.linalg.norm(log_gradient_features(g), axis=-1)        # (c, m)
        for j in range(mag.shape[0]):
            per_face[:, start + j] = np.bincount(triangle_face, weights=mag[j], minlength=face_count)
    return per_face / np.maximum(counts, 1)[:, None]


def _kmeans(x, count, seed_index, iterations=30):
    centers = [x[seed_index]]
    dist = np.sum((x - centers[0]) ** 2, axis=1)
    for _ in range(1, min(count, len(x))):
        i = int(np.argmax(dist))
        centers.append(x[i])
        dist = np.minimum(dist, np.sum((x - x[i]) ** 2, axis=1))
    centers = np.array(centers)
    labels = np.zeros(len(x), dtype=np.int64)
    for _ in range(iterations):
        d = ((x[:, None, :] - centers[None]) ** 2).sum(-1)
        new = np.argmin(d, axis=1)
        if np.array_equal(new, labels) and _ > 0:
            break
        labels = new
        for c in range(len(centers)):
            if np.any(labels == c):
                centers[c] = x[labels == c].mean(axis=0)
    return labels


def _merge_pieces(labels, pairs, min_faces):
    """Each label one connected patch; pieces and tiny labels join their best neighbour."""
    f = len(labels)
    for _ in range(50):
        same = labels[pairs[:, 0]] == labels[pairs[:, 1]]
        e = pairs[same]
        graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(f, f))
        _, comp = connected_components(graph, directed=False)
        sizes = np.bincount(comp)
        # the largest component of each label is its patch (if big enough)
        keep = np.zeros(len(sizes), dtype=bool)
        for lab in np.unique(labels):
            comps = np.unique(comp[labels == lab])
            best = comps[np.argmax(sizes[comps])]
            keep[best] = sizes[best] >= min_faces
        small = np.flatnonzero(~keep)
        if not len(small):
            return labels
        changed = False
        for c in small[np.argsort(sizes[small], kind="stable")]:
            members = comp == c
            a, b = members[pairs[:, 0]], members[pairs[:, 1]]
            border = np.concatenate([labels[pairs[a & ~b, 1]], labels[pairs[b & ~a, 0]]])
            if not len(border):
                continue     # an isolated island (its own mesh component) keeps its label
            votes = np.bincount(border)
            labels[members] = int(np.argmax(votes))
            changed = True
        if not changed:
            return labels
    return labels


def segment_motion_patterns(points, triangles, triangle_face, face_count, offsets, shape_names, count=None,
            face_centroids=None) -> Segmentation:
    """Segment the faces of a mesh by the motion of ``offsets`` ``(k, n, 3)`` (plain transfers)."""
    count = DEFAULT_COUNT if count is None else int(count)
    points = np.asarray(points, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    triangle_face = np.asarray(triangle_face, dtype=np.int64)
    feats = _pattern_features(points, triangles, triangle_face, face_count, np.asarray(offsets))
    scale = np.percentile(feats, 99, axis=0)
    feats = np.sqrt(feats / np.where(scale > 0, scale, 1.0))
    pairs = face_adjacency(triangles, triangle_face)
    if len(pairs):
        adj = sp.coo_matrix((np.ones(2 * len(pairs)), (np.r_[pairs[:, 0], pairs[:, 1]],
                                                       np.r_[pairs[:, 1], pairs[:, 0]])),
                            shape=(face_count, face_count)).tocsr()
        adj = adj + sp.identity(face_count, format="csr")
        norm = np.asarray(adj.sum(axis=1)).ravel()
        for _ in range(SMOOTH_PASSES):
            feats = (adj @ feats) / norm[:, None]
    activity = feats.max(axis=1) if feats.size else np.zeros(face_count)
    moving = activity >= REST_LEVEL
    labels = np.full(face_count, -1, dtype=np.int64)
    if face_centroids is None:
        face_centroids = np.zeros((face_count, 3))
        np.add.at(face_centroids, triangle_face, points[triangles].mean(axis=1))
        face_centroids /= np.maximum(np.bincount(triangle_face, minlength=face_count), 1)[:, None]
    midline = 0.5 * (points[:, 0].min() + points[:, 0].max())
    width = np.ptp(points[:, 0]) or 1.0
    left = face_centroids[:, 0] >= midline
    next_label = 1     # 0 is rest
    if moving.any():
        x = feats[moving]
        x = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
        clusters = _kmeans(x, count, int(np.argmax(activity[moving])))
        idx = np.flatnonzero(moving)
        for c in np.unique(clusters):
            members = idx[clusters == c]
            share = left[members].mean()
            if min(share, 1 - share) >= SPLIT_SHARE:
                labels[members[left[members]]] = next_label
                labels[members[~left[members]]] = next_label + 1
                next_label += 2
            else:
                labels[members] = next_label
                next_label += 1
    labels[~moving] = 0
    if len(pairs):
        labels = _merge_pieces(labels, pairs, max(1, int(MIN_SHARE * face_count)))
    used = np.unique(labels)
    remap = {int(v): i for i, v in enumerate(used)}
    labels = np.array([remap[int(v)] for v in labels], dtype=np.int64)
    # names
    groups = np.array([_group_of(n) for n in shape_names])
    names = []
    for i, v in enumerate(used):
        members = labels == i
        if v == 0:
            names.append("rest")
            continue
        # enrichment: the group's mean motion here over its mean motion on all moving faces
        score = {g: float(feats[members][:, groups == g].mean() /
                          max(feats[labels > 0][:, groups == g].mean(), 1e-12)) for g in set(groups)}
        group = max(sorted(score), key=lambda g: score[g])
        off = (face_centroids[members, 0].mean() - midline) / width
        side = "Left" if off > 0.05 else ("Right" if off < -0.05 else "")
        names.append(group + side)
    seen = {}
    unique = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        unique.append(n if seen[n] == 1 else f"{n}{seen[n]}")
    return Segmentation(labels, unique, {"count": count, "midline_x": float(midline),
                                         "rest_level": REST_LEVEL})


def segment_pair(pair, count=None, algorithm=DEFAULT_ALGORITHM) -> Segmentation:
    """Segment ``pair.truth`` (the target) under the plain transfer of every source shape.

    ``algorithm``: ``"segment"`` (:func:`usdfacekey.segment.segment_regions`) or
    ``"patterns"`` (:func:`segment_motion_patterns`).
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    from ..engine.method import plain_transfer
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
    if algorithm == "patterns":
        seg = segment_motion_patterns(tgt.points, tris, tgt.mesh.triangle_face, tgt.face_count, transfer,
                                      src.shape_names, count)
        seg.info["algorithm"] = algorithm
        return seg
    grads = deformation_gradients(inverse_frames(tgt.points, tris, pair.solver.degenerate),
                                  tgt.points[None] + transfer, tris)
    face_regions, names = segment_regions(tgt.points, tris, tgt.mesh.triangle_face, tgt.face_count, grads,
                                          count=count)
    names = name_regions(tgt.points, tris, tgt.mesh.triangle_face, tgt.face_count, face_regions, names,
                         transfer, src.shape_names)
    return Segmentation(np.asarray(face_regions, dtype=np.int64), names, {"count": count, "algorithm": algorithm})


def author_regions_layer(target, segmentation, output_path, primvar="faceRegion", provenance=None):
    """A new layer over ``target`` (Character) with the regions as an indexed uniform token primvar."""
    from pxr import Sdf, UsdUtils, Vt
    from ..usdio.write import PROVENANCE_KEY, _over_chain, _vt_dict, relative_asset_path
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
                 diagnostics=None, progress=None, cache_path=None, algorithm=DEFAULT_ALGORITHM) -> dict:
    """Read, segment, write the regions layer atomically; returns a summary."""
    from .. import __version__
    from ..errors import UsdFaceKeyError
    from ..jobs.evaluate import load_pair
    from ..pipeline import _input_record
    from ..usdio.write import check_output_path, save_layer
    check_output_path(output_path)
    for p in (source, target):
        if os.path.exists(p) and os.path.exists(output_path) and os.path.samefile(p, output_path):
            raise UsdFaceKeyError("output path is an input file; choose another output",
                                  file=output_path, code="output")
    pair = load_pair(source, target, markers, diagnostics=diagnostics, progress=progress,
                     require_common=False, read_target_regions=False, cache_path=cache_path)
    if progress:
        progress(f"segmenting {pair.truth.face_count} faces by {len(pair.source.shapes)} transferred shapes")
    seg = segment_pair(pair, count, algorithm)
    inputs = {"source": _input_record(pair.source, output_path, pair.source.content_hash),
              "target": _input_record(pair.truth, output_path, pair.truth.content_hash)}
    if markers:
        inputs["markers"] = _input_record(markers, output_path)
    provenance = {"tool": "usdfacekey", "version": __version__, "command": "regions",
                  "count": seg.info["count"], "algorithm": algorithm, "primvar": primvar, "inputs": inputs,
                  "regions": list(seg.region_names)}
    layer = author_regions_layer(pair.truth, seg, output_path, primvar, provenance)
    save_layer(layer, output_path)
    return {"output": os.fspath(output_path), "regions": seg.counts(), "primvar": primvar,
            "faces": int(pair.truth.face_count), "count": seg.info["count"]}
