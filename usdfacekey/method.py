"""The whole method, arrays in and arrays out (METHOD.md steps 2-5).

    plain transfer D^E  ->  mappings G^M = T^M (S^M)^-1 from the training samples
      ->  per-region weights w_{r,M}(E)  ->  blended G(E)  ->  solve with G S^E

The source must already be in the target's frame and units (for different
topologies the correspondence's similarity does that). Nothing here imports
pxr.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from .gradients import deformation_gradients, inverse_frames
from .mappings import PolarMappings, mappings_from_gradients
from .mesh import degenerate_triangles
from .transfer import TransferSolver, gradients_on_target
from .style import fit_shrunk_style, vertex_regions
from .weights import (WEIGHT_MODELS, authored_region_weights, log_region_weights, nonnegative_region_weights,
                      offset_region_weights, per_triangle, per_triangle_soft, region_vertex_membership,
                      soft_region_weights, weights_as_mapping)

METHODS = ("mapped", "transfer", "styled")
STYLES = ("none", "gain", "linear", "affine")
ROTATION_BLENDS = ("slerp", "log")


@dataclass
class MethodResult:
    """What ``generate_shapes`` returns.

    Attributes
    ----------
    names : list of str
        The k source expressions, in input order.
    offsets : (k, n_t, 3)
        Offsets of the chosen method; training expressions are the artist's.
    transfer : (k, n_t, 3)
        Plain deformation transfer of every expression.
    weights : dict
        ``{shape: {region: {training shape: weight}}}`` used by the mapped
        method (empty for plain transfer).
    training_names : list of str
        Training samples, in the order used by the rotation product.
    guards : dict of str -> int
        Triangles (or shapes) each numerical guard touched.
    """

    names: list
    offsets: np.ndarray
    transfer: np.ndarray
    weights: dict = field(default_factory=dict)
    training_names: list = field(default_factory=list)
    guards: dict = field(default_factory=dict)
    style: dict = field(default_factory=dict)


def source_gradients(source_points: np.ndarray, source_triangles: np.ndarray,
                     source_offsets: np.ndarray):
    """Gradients of every source expression, identity on degenerate triangles.

    Returns
    -------
    gradients : (k, m_s, 3, 3)
    degenerate : (m_s,) bool
    """
    degenerate = degenerate_triangles(source_points, source_triangles)
    inverse = inverse_frames(source_points, source_triangles, degenerate)
    grads = deformation_gradients(inverse, source_points[None] + source_offsets, source_triangles)
    grads[:, degenerate] = np.eye(3)
    return grads, degenerate


def plain_transfer(solver: TransferSolver, source_points, source_triangles, source_offsets,
                   correspondence=None, vertex_correspondence=None):
    """Deformation transfer of every source expression onto the solver's mesh.

    The translation of each result follows the source's own offsets, carried
    to the target vertices (identity, or ``vertex_correspondence``), on the
    vertices that rest and have a correspondent (all vertices when nothing
    rests, e.g. a rigid motion of the whole source).

    Returns
    -------
    offsets : (k, n_t, 3)
    guards : dict
    """
    source_offsets = np.asarray(source_offsets, dtype=np.float64)
    grads, degenerate = source_gradients(source_points, source_triangles, source_offsets)
    if correspondence is None:
        if len(source_triangles) != solver.triangle_count or len(source_points) != solver.point_count:
            raise ValueError("source and target topologies differ: a correspondence is needed")
        carried = grads
        reference, anchors = source_offsets, np.ones(solver.point_count)
    else:
        carried = gradients_on_target(correspondence, grads, solver.triangle_count)
        if vertex_correspondence is not None:
            vmap = sp.csr_matrix(vertex_correspondence)
            k, n_s = source_offsets.shape[:2]
            flat = source_offsets.transpose(1, 0, 2).reshape(n_s, 3 * k)
            reference = np.asarray(vmap @ flat).reshape(-1, k, 3).transpose(1, 0, 2)
            anchors = np.asarray(vmap.sum(axis=1)).ravel()
        else:
            reference, anchors = None, None
    # Where the source rests the transfer rests too, at the source's own offsets there.
    resting = solver.resting_vertices(carried)
    anchors = resting if anchors is None else resting * anchors[None, :]
    offsets = solver.solve(carried, reference_offsets=reference, anchor_weights=anchors)
    return offsets, {"degenerate_source_triangles": int(degenerate.sum()),
                     "degenerate_target_triangles": int(solver.degenerate.sum())}


def generate_shapes(target_points, target_triangles, source_points, source_triangles,
                    source_offsets, source_names: Sequence[str],
                    training_offsets: Mapping[str, np.ndarray],
                    triangle_regions=None, region_names: Sequence[str] | None = None,
                    correspondence=None, vertex_correspondence=None,
                    weights="auto", method: str = "mapped", rotation_blend: str = "slerp",
                    solver: TransferSolver | None = None, style: str = "gain",
                    style_options: Mapping | None = None, weight_model: str = "auto-r2",
                    weight_bound: str = "clip", soft_rings: int = 2,
                    source_triangle_regions=None, blend_shrink: bool = True) -> MethodResult:
    """Plain transfer and mapped key shapes of every source expression.

    Parameters
    ----------
    target_points : (n_t, 3)
    target_triangles : (m_t, 3)
    source_points : (n_s, 3)
        In the target's frame and units.
    source_triangles : (m_s, 3)
    source_offsets : (k, n_s, 3)
    source_names : k names
    training_offsets : {name: (n_t, 3)}
        Artist-made target offsets; names must be among ``source_names``.
        Their order (that of ``source_names``) is the rotation-product order.
    triangle_regions : (m_t,) int, optional
        Region id per target triangle (default: one region).
    region_names : R names, optional
    correspondence : None, (m_t,) int or sparse (m_t, m_s)
        None for the same topology (identity).
    vertex_correspondence : sparse (n_t, n_s), optional
        Carries source offsets to target vertices (fixes translation).
    weights : "auto" or {shape: {region: {training shape: weight}}}
        Shapes missing from the mapping get automatic weights.
    method : "mapped" or "transfer"
    rotation_blend : "slerp" or "log"
    solver : TransferSolver, optional
        A solver already built for this target neutral.
    style : "none", "gain", "linear" or "affine"
        A learned per-vertex style field (``style.py``) applied to the plain
        transfer, shrunk by leave-one-sample-out cross-validation; with
        ``method="mapped"`` the published blend is then learned relative to
        the styled transfer and applied on top, with ``method="styled"`` the
        styled transfer is the result.
    style_options : dict, optional
        ``smoothness``, ``prior``, ``pooling``, ``per_region`` (bool) for the style fit.
    weight_model : "auto" (paper: NNLS of plain-transfer offsets), "log" (NNLS of
        log-gradients), "source" (NNLS of the source's own offsets; needs the same
        topology or ``source_triangle_regions``)
    weight_bound : "clip" or "simplex" (see ``weights.bound_weights``)
    soft_rings : int
        Rings of diffusion of the region indicator across borders (0: hard regions).
    blend_shrink : bool
        Shrink the blend's change (over the styled or plain transfer) per region by
        leave-one-training-sample-out cross-validation, like the style.
    """
    if style not in STYLES:
        raise ValueError(f"style must be one of {STYLES}, got {style!r}")
    if weight_model not in WEIGHT_MODELS:
        raise ValueError(f"weight model must be one of {WEIGHT_MODELS}, got {weight_model!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if rotation_blend not in ROTATION_BLENDS:
        raise ValueError(f"rotation blend must be one of {ROTATION_BLENDS}, got {rotation_blend!r}")
    target_points = np.asarray(target_points, dtype=np.float64)
    target_triangles = np.asarray(target_triangles, dtype=np.int64)
    source_points = np.asarray(source_points, dtype=np.float64)
    source_offsets = np.asarray(source_offsets, dtype=np.float64)
    names = list(source_names)
    if source_offsets.shape != (len(names), len(source_points), 3):
        raise ValueError(f"source offsets must be ({len(names)}, {len(source_points)}, 3), "
                         f"got {source_offsets.shape}")
    unknown = [name for name in training_offsets if name not in names]
    if unknown:
        raise ValueError(f"training shapes without a source shape: {', '.join(unknown)}")
    if triangle_regions is None:
        triangle_regions = np.zeros(len(target_triangles), dtype=np.int64)
        region_names = region_names or ["face"]
    triangle_regions = np.asarray(triangle_regions, dtype=np.int64)
    region_names = list(region_names) if region_names is not None else \
        [f"region{i}" for i in range(int(triangle_regions.max()) + 1)]
    if triangle_regions.shape != (len(target_triangles),) or triangle_regions.min() < 0 \
            or triangle_regions.max() >= len(region_names):
        raise ValueError("triangle regions must give one region index per target triangle")

    if solver is None:
        solver = TransferSolver(target_points, target_triangles)
    transfer, guards = plain_transfer(solver, source_points, source_triangles, source_offsets,
                                      correspondence, vertex_correspondence)
    training_names = [name for name in names if name in training_offsets]
    training_index = [names.index(name) for name in training_names]
    artist = np.stack([np.asarray(training_offsets[name], dtype=np.float64) for name in training_names]) \
        if training_names else np.zeros((0, len(target_points), 3))
    if artist.shape[1:] != target_points.shape:
        raise ValueError(f"training offsets must be ({len(target_points)}, 3) each")

    result = MethodResult(names, transfer.copy(), transfer, {}, training_names, guards)
    if method == "transfer" or not training_names:
        result.offsets[training_index] = artist
        guards["invalid_mappings"] = 0
        return result

    # Learned style field (beyond the paper): base = plain transfer moved toward the character's style.
    base = transfer
    loo_base = transfer[training_index]
    vgroups = vertex_regions(target_triangles, triangle_regions, len(target_points))
    if style != "none":
        options = dict(style_options or {})
        per_region = options.pop("per_region", True)
        groups = vertex_regions(target_triangles, triangle_regions, len(target_points)) if per_region else None
        fitted, info = fit_shrunk_style(transfer[training_index], artist, target_triangles, groups,
                                        model=style, **options)
        base = fitted.apply(transfer)
        loo_base = info["loo"]
        guards["style_alpha_global"] = info["alpha_global"]
        result.style = {"alpha_global": info["alpha_global"],
                        "alpha_regions": dict(zip(region_names, info["alpha_groups"]))
                        if per_region else {}}
    if method == "styled":
        result.offsets = base.copy()
        result.offsets[training_index] = artist
        guards["invalid_mappings"] = 0
        return result

    inverse = inverse_frames(target_points, target_triangles, solver.degenerate)
    plain_grads = deformation_gradients(inverse, target_points[None] + transfer, target_triangles)
    transfer_grads = plain_grads if base is transfer else \
        deformation_gradients(inverse, target_points[None] + base, target_triangles)
    artist_grads = deformation_gradients(inverse, target_points[None] + artist, target_triangles)
    mappings, valid = mappings_from_gradients(artist_grads, transfer_grads[training_index])
    valid[:, solver.degenerate] = True   # degenerate triangles are outside the energy anyway
    polar = PolarMappings.from_mappings(mappings, valid)
    guards["invalid_mappings"] = int((~polar.valid).sum())

    similarity = _similarity(weight_model, transfer, plain_grads, source_offsets, source_triangles,
                             source_triangle_regions, correspondence, solver)
    region_weights = _region_weights(weights, transfer, training_index, names, training_names,
                                     region_names, target_triangles, triangle_regions, len(target_points),
                                     similarity=similarity, bound=weight_bound)
    # Training expressions are the artist's own: only the others are blended and solved.
    todo = np.array([e for e in range(len(names)) if e not in set(training_index)], dtype=np.int64)
    mapped = base.copy()
    mapped[training_index] = artist
    guards["non_finite_shapes"] = 0
    if len(todo):
        if soft_rings > 0:
            soft = soft_region_weights(target_triangles, triangle_regions, len(region_names), soft_rings)
            triangle_weights = per_triangle_soft(region_weights[todo], soft)
        else:
            triangle_weights = per_triangle(region_weights[todo], triangle_regions)
        blended = polar.blend(triangle_weights, rotation=rotation_blend)
        mapped_grads = blended @ transfer_grads[todo]
        # Translation: agree with the plain transfer where both rest.
        anchors = solver.resting_vertices(mapped_grads) & solver.resting_vertices(transfer_grads[todo])
        solved = solver.solve(mapped_grads, reference_offsets=base[todo], anchor_weights=anchors)
        bad = ~np.all(np.isfinite(solved), axis=(1, 2))
        solved[bad] = base[todo][bad]
        guards["non_finite_shapes"] = int(bad.sum())
        if blend_shrink:
            beta, beta_global = _blend_shrinkage(
                polar, similarity, weight_bound, rotation_blend, soft_rings, solver, inverse, transfer,
                training_index, artist, loo_base, target_points, target_triangles, triangle_regions,
                len(region_names), vgroups)
            solved = base[todo] + beta[None, :, None] * (solved - base[todo])
            result.style["blend_beta_global"] = beta_global
            guards["blend_beta_global"] = beta_global
        mapped[todo] = solved
    result.offsets = mapped
    result.weights = {name: weights_as_mapping(region_weights[e], region_names, training_names)
                      for e, name in enumerate(names)}
    return result


def _blend_shrinkage(polar, similarity, bound, rotation_blend, soft_rings, solver, inverse, transfer,
                     training_index, artist, loo_base, points, triangles, triangle_regions, region_count,
                     vertex_groups):
    """Per-vertex shrinkage of the blend by leave-one-training-sample-out cross-validation.

    Each training sample j is predicted by blending the OTHER samples' mappings
    (automatic weights over them) on top of j's left-out base (the styled
    transfer fitted without j, or the plain transfer); the change it makes is
    scored against the artist's sample per region.
    """
    from .style import DEFAULT_CONFIDENCE, shrinkage_from_evidence, smooth_vertex_field, vertex_laplacian
    k = len(training_index)
    count = int(vertex_groups.max()) + 1
    num, den = np.zeros(count), np.zeros(count)
    fold_num = np.zeros(k)
    if k >= 2:
        loo_grads = deformation_gradients(inverse, points[None] + loo_base, triangles)
        soft = soft_region_weights(triangles, triangle_regions, region_count, soft_rings) if soft_rings > 0 else None
        for j in range(k):
            others = [i for i in range(k) if i != j]
            w = _automatic_weights(similarity, [training_index[j]], [training_index[i] for i in others],
                                   triangles, triangle_regions, region_count, len(points), bound)  # (1, R, K-1)
            tw = per_triangle_soft(w, soft) if soft is not None else per_triangle(w, triangle_regions)
            sub = PolarMappings(polar.rotation_axes[others], polar.rotation_angles[others],
                                polar.log_stretches[others], polar.valid[others])
            g = sub.blend(tw, rotation=rotation_blend)[0] @ loo_grads[j]
            anchors = solver.resting_vertices(g) & solver.resting_vertices(loo_grads[j])
            q = solver.solve(g, reference_offsets=loo_base[j], anchor_weights=anchors)
            if not np.all(np.isfinite(q)):
                continue
            delta, target = q - loo_base[j], artist[j] - loo_base[j]
            fold = np.bincount(vertex_groups, weights=np.sum(delta * target, axis=1), minlength=count)
            fold_num[j] = fold.sum()
            num += fold
            den += np.bincount(vertex_groups, weights=np.sum(delta * delta, axis=1), minlength=count)
    beta_groups, beta_global, _ = shrinkage_from_evidence(num, den, 1.0, fold_num, DEFAULT_CONFIDENCE)
    laplacian = vertex_laplacian(triangles, len(points))
    beta = np.clip(smooth_vertex_field(beta_groups[vertex_groups], laplacian, 3), 0.0, 1.0)
    return beta, beta_global


def _automatic_weights(similarity, expr_index, train_index, triangles, triangle_regions, region_count,
                       point_count, bound) -> np.ndarray:
    """``(E, R, K)`` automatic weights of expressions over training expressions."""
    kind, data, extra = similarity
    if kind in ("offsets", "offsets-r2"):
        membership = region_vertex_membership(triangles, triangle_regions, region_count, point_count)
        return offset_region_weights(data[expr_index], data[train_index], membership, bound=bound,
                                     explained=kind == "offsets-r2")
    if kind == "source":
        s_tri, s_regions = extra
        membership = region_vertex_membership(s_tri, s_regions, region_count, data.shape[1])
        return offset_region_weights(data[expr_index], data[train_index], membership, bound=bound)
    return log_region_weights(data[expr_index], data[train_index], triangle_regions, region_count,
                              areas=extra, bound=bound)


def _similarity(weight_model, transfer, plain_grads, source_offsets, source_triangles,
                source_triangle_regions, correspondence, solver):
    """What automatic weights compare: ``(kind, data)`` for ``_region_weights``."""
    if weight_model == "auto":
        return ("offsets", transfer, None)
    if weight_model == "auto-r2":
        return ("offsets-r2", transfer, None)
    if weight_model == "log":
        return ("log", plain_grads, solver.areas)
    if weight_model == "source":
        if source_triangle_regions is None:
            if correspondence is not None:
                raise ValueError("weight_model='source' with a correspondence needs source_triangle_regions")
            return ("offsets", source_offsets, None)     # same topology: target regions apply
        return ("source", source_offsets, (np.asarray(source_triangles), np.asarray(source_triangle_regions)))
    raise ValueError(weight_model)


def _region_weights(weights, transfer, training_index, names, training_names, region_names,
                    triangles, triangle_regions, point_count, similarity=None, bound="clip") -> np.ndarray:
    """``(k, R, K)`` weights: authored where given, automatic elsewhere, 1 on self for training."""
    k, r, n_train = len(names), len(region_names), len(training_names)
    authored = {} if isinstance(weights, str) else dict(weights)
    if isinstance(weights, str) and weights != "auto":
        raise ValueError(f"weights must be 'auto' or a mapping, got {weights!r}")
    unknown = [name for name in authored if name not in names]
    if unknown:
        raise ValueError(f"weights given for shapes the source lacks: {', '.join(unknown)}")
    out = np.zeros((k, r, n_train))
    automatic = [e for e, name in enumerate(names) if name not in authored]
    if automatic:
        similarity = similarity if similarity is not None else ("offsets", transfer, None)
        out[automatic] = _automatic_weights(similarity, automatic, list(training_index), triangles,
                                            triangle_regions, r, point_count, bound)
    for e, name in enumerate(names):
        if name in authored:
            out[e] = authored_region_weights(authored[name], region_names, training_names)
    for j, e in enumerate(training_index):
        out[e] = 0.0
        out[e, :, j] = 1.0
    return out
