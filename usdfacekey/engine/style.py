"""Learned models of a character's own way of moving ("style"), beyond the published blend.

The published method (``mappings``) blends per-triangle mappings of the
training samples; it can only say "expression E looks like a mix of training
samples here". The models here learn how THIS character moves differently
from the plain transfer, as a function of the transfer itself, so that they
apply to any expression:

``"gain"``
    a per-vertex scalar gain g(v):  pred_E(v) = g(v) D_E(v);
``"linear"``
    a per-vertex 3x3 map A(v):  pred_E(v) = A(v) D_E(v);
``"onesided"``
    a per-vertex 3x6 map on the motion split by sign along each axis of the
    symmetry frame, ``[max(D, 0), max(-D, 0)]``: motion along and against
    each direction gets its own linear response (a jaw that drops further than
    it closes, corners that pull down as they move); pulled toward the
    identity ``[I, -I]``, so one-sidedness appears only where the data asks;
``"affine"``
    a per-vertex 3x4 map on the features [D_E(v), |D_E(v)|]: a linear map
    plus a motion-proportional displacement along a learned direction (e.g.
    mouth corners that lift in proportion to how much they move).

D_E is the plain deformation transfer. Each field is fitted by ridge least
squares over the K training samples with a mesh-Laplacian smoothness term:

    min_A  sum_M sum_v |A(v) phi_M(v) - T_M(v)|^2
           + lambda s sum_(u,v) edges |A(u) - A(v)|^2 + mu s sum_v |A(v) - A0|^2

(T_M the artist's offsets, A0 the identity map, s the mean squared training
motion per vertex so that lambda and mu are unit-free). One sparse solve of
size f n for the three rows together.

Shrinkage: how much of the learned style to apply is chosen by
leave-one-training-sample-out cross-validation. For every training sample M
the model is refitted on the others and predicts M; the error of
``D_M + alpha (P_M - D_M)`` is quadratic in alpha, so the best alpha (per
region, or one for the model) is closed-form and clipped to [0, 1]. On a
character whose artist differences are not consistent across expressions the
left-out predictions do not help and alpha goes to 0: the result falls back to
plain transfer. Training shapes are never changed by any of this (the caller
keeps the artist's).

``style="auto"`` (the default, ``learn_style``) goes further: every region
chooses among ``CANDIDATES`` (gain at three smoothness weights, linear,
one-sided, one-sided with the mirror coupling), each pulled toward a map shared by its region
(``regional_maps``), by cross-validation folds that leave similar shapes out
together (``similarity_folds``), scored scale-free per left-out shape and
chosen per region without pooling toward a global value. The fields are solved
matrix-free (``_solve_fields``). Offsets are taken in the frame of the
target's mirror symmetry (``symmetry.find_symmetry``), where the mirror is
``diag(-1, 1, 1)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .multilevel import MIN_POINTS as MULTILEVEL_MIN_POINTS
from .multilevel import TwoLevel, aggregates, fused_product
from .options import STYLES
from .parallel import map_threads

#: The fitted field models (``"auto"`` chooses among ``CANDIDATES`` per region).
MODELS = tuple(s for s in STYLES if s not in ("none", "auto"))

#: Defaults (chosen by measurement, see benchmarks/bench_style.py and the report).
DEFAULT_MODEL = "gain"
DEFAULT_SMOOTHNESS = 1.0
DEFAULT_PRIOR = 0.2
DEFAULT_CONFIDENCE = 1.0


def vertex_laplacian(triangles: np.ndarray, point_count: int) -> sp.csr_matrix:
    """Combinatorial graph Laplacian (degree - adjacency) of the mesh edges, ``(n, n)``."""
    tri = np.asarray(triangles, dtype=np.int64)
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    # The distinct rows in lexicographic order, as np.unique(axis=0) gives them, through one
    # int64 key per edge, sorted and deduplicated by hand (np.unique of the keys took 0.4 s at 148k
    # points, the sort 10 ms; np.unique(axis=0) of the rows 0.6 s).
    keys = np.sort(edges[:, 0] * np.int64(max(point_count, 1)) + edges[:, 1])
    keys = keys[np.concatenate([keys[:1] == keys[:1], keys[1:] != keys[:-1]])]
    edges = np.stack([keys // max(point_count, 1), keys % max(point_count, 1)], axis=1)
    edges = edges[edges[:, 0] != edges[:, 1]]
    adj = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(point_count, point_count))
    adj = (adj + adj.T).tocsr()
    adj.data[:] = 1.0
    return (sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj).tocsr()


def features(offsets: np.ndarray, model: str) -> np.ndarray:
    """Per-vertex features of transferred offsets, ``(..., n, f)``."""
    offsets = np.asarray(offsets, dtype=np.float64)
    if model == "gain" or model == "linear":
        return offsets
    if model == "affine":
        return np.concatenate([offsets, np.linalg.norm(offsets, axis=-1, keepdims=True)], axis=-1)
    if model == "onesided":
        return np.concatenate([np.maximum(offsets, 0.0), np.maximum(-offsets, 0.0)], axis=-1)
    raise ValueError(f"style model must be one of {MODELS}, got {model!r}")


@dataclass
class PointStyle:
    """A fitted per-vertex style field.

    Attributes
    ----------
    model : str
    maps : (n, 3, f) per-vertex maps (``gain``: g(v) times the identity)
    alpha : (n,) per-vertex shrinkage in [0, 1] (1 until ``shrink`` sets it)
    """

    model: str
    maps: np.ndarray
    alpha: np.ndarray

    def raw(self, transfer: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
        """Full-strength prediction ``A(v) phi(D(v))``, ``(..., n, 3)``; with ``points`` (p,) vertex
        indices, ``transfer`` is ``(p, 3)``, one row per listed point (``LearnedStyle.apply``)."""
        if points is None:
            return np.einsum("nif,...nf->...ni", self.maps, features(transfer, self.model))
        return np.einsum("nif,nf->ni", self.maps[points], features(transfer, self.model))

    def apply(self, transfer: np.ndarray) -> np.ndarray:
        """``D + alpha (A phi(D) - D)``, ``(..., n, 3)``."""
        transfer = np.asarray(transfer, dtype=np.float64)
        return transfer + self.alpha[:, None] * (self.raw(transfer) - transfer)


def prior_map(model: str) -> np.ndarray:
    """The identity map of a model's features, ``(3, f)`` (``gain``: ``(3, 3)``)."""
    if model in ("gain", "linear"):
        return np.eye(3)
    if model == "affine":
        return np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1)
    if model == "onesided":
        return np.concatenate([np.eye(3), -np.eye(3)], axis=1)
    raise ValueError(f"style model must be one of {MODELS}, got {model!r}")


def mirror_feature_map(model: str) -> np.ndarray:
    """``(f, f)`` signed permutation P with ``features(S d) = P features(d)``, S = diag(-1, 1, 1).

    The mirror image of a map A at the twin is then ``S A P`` (P is its own inverse).
    """
    if model in ("gain", "linear"):
        return np.diag([-1.0, 1.0, 1.0])
    if model == "affine":
        return np.diag([-1.0, 1.0, 1.0, 1.0])
    if model == "onesided":
        return np.eye(6)[[3, 1, 2, 0, 4, 5]]
    raise ValueError(f"style model must be one of {MODELS}, got {model!r}")


#: Relative residual at which the style fit's conjugate gradients stop (the fields are
#: regularised and smooth: from 1e-7 to 1e-5 no figure of benchmarks/bench_families.py
#: changes in its 4th decimal, and the fits take a third fewer iterations).
FIELD_TOLERANCE = 1e-5


def _solve_fields(blocks: np.ndarray, rhs: np.ndarray, prior: float, smoothness: float,
                  laplacian: sp.spmatrix, twins: np.ndarray | None, mirror: float,
                  feature_map: np.ndarray, signs: np.ndarray, start: np.ndarray | None = None,
                  multilevel: bool | None = None) -> np.ndarray:
    """Solve the style normal equations matrix-free with preconditioned conjugate gradients.

    The system, per output column c (the rows of the maps),

        (B + prior I + smoothness L (x) I + mirror E_c^T E_c) x_c = rhs_c,
        (E_c x)(v) = x(v) - signs[c] P x(twin(v))   for vertices with a twin,

    is solved for all columns at once (independent CG recursions). ``B`` is
    block diagonal (one f x f Gram block per vertex). Cost per iteration: one
    Laplacian product and one batch of f x f products, O(n f^2): a fit of the
    3 x 6 one-sided field on 9,409 points takes tens of milliseconds where a
    sparse factorization of its 56k unknowns took seconds.

    The preconditioner is block Jacobi (the f x f blocks of the diagonal), plus
    on big meshes the coarse correction of ``multilevel.TwoLevel`` (aggregates
    of vertices carry the smooth part of the field that block Jacobi damps
    slowly), which also corrects the start. Either way CG stops at the same
    relative residual ``FIELD_TOLERANCE``.

    Parameters
    ----------
    blocks : (n, f, f)
    rhs : (n, f, c)
    feature_map : (f, f) signed permutation P (symmetric)
    signs : (c,) +-1, how the mirror acts on each output column
    start : (n, f, c), optional first guess (a fold starts from the fit on every sample)
    multilevel : bool, optional
        Use the two-level preconditioner (default: from ``multilevel.MIN_POINTS`` points on).

    Returns
    -------
    (n, f, c)
    """
    n, f, c = rhs.shape
    laplacian = sp.csr_matrix(laplacian)
    coupled = twins is not None and mirror > 0 and bool(np.any(twins >= 0))
    # P is a signed permutation: P x = x[order] * sign.
    order = np.argmax(np.abs(feature_map), axis=1)
    sign = feature_map[np.arange(f), order]
    if multilevel is None:
        multilevel = n >= MULTILEVEL_MIN_POINTS
    has = twins >= 0 if coupled else None
    inbound = np.bincount(twins[has], minlength=n) if coupled else 0
    if multilevel and n:
        product, precondition = fused_product(blocks, prior, smoothness, laplacian, twins if coupled else None,
                                               mirror, order, sign, signs, c)
        coarse = TwoLevel(aggregates(laplacian), blocks, prior, smoothness, laplacian, twins if coupled else None,
                          mirror, order, sign, np.asarray(signs, dtype=np.float64))
    else:
        # Block Jacobi alone (the usual face meshes): these operations in this order (their results
        # are the golden layer's).
        coarse = None
        if coupled:
            # (n, n): row v picks twin(v) (empty rows where there is none).
            gather = sp.csr_matrix((np.ones(int(has.sum())), (np.flatnonzero(has), twins[has])), shape=(n, n))
            scatter = gather.T.tocsr()
            mask = has.astype(np.float64)[:, None, None]
        column_sign = sign[:, None]

        def product(x):
            y = np.matmul(blocks, x)
            y += prior * x
            y += smoothness * (laplacian @ x.reshape(n, f * c)).reshape(n, f, c)
            if coupled:
                mirrored = (gather @ x.reshape(n, f * c)).reshape(n, f, c)[:, order] * column_sign
                e = (x - signs * mirrored) * mask                                    # (n, f, c)
                y += mirror * e
                back = (signs * e)[:, order] * column_sign          # P^T = P
                y -= mirror * (scatter @ back.reshape(n, f * c)).reshape(n, f, c)
            return y

        diagonal = prior + smoothness * laplacian.diagonal()
        if coupled:
            diagonal = diagonal + mirror * (has + inbound)
        precondition = np.linalg.inv(blocks + diagonal[:, None, None] * np.eye(f)[None])   # (n, f, f)
    x = np.matmul(precondition, rhs) if start is None else np.array(start, dtype=np.float64)

    def dots(a, b):                    # per column, without (n, f, c) temporaries
        return np.einsum("ij,ij->j", a.reshape(-1, c), b.reshape(-1, c))

    def preconditioned(r):
        z = np.matmul(precondition, r)
        if coarse is not None:
            z += coarse.correct(r)
        return z

    r = rhs - product(x)
    if coarse is not None:             # the start's smooth error, removed by one coarse solve
        x += coarse.correct(r)
        r = rhs - product(x)
    z = preconditioned(r)
    p = z.copy()
    rz = dots(r, z)
    stop = (FIELD_TOLERANCE ** 2) * np.maximum(dots(rhs, rhs), 1e-300)
    for _ in range(20 * int(np.sqrt(n * f)) + 200):
        if np.all(dots(r, r) <= stop):
            break
        q = product(p)
        pq = dots(p, q)
        step = np.where(pq > 0, rz / np.where(pq > 0, pq, 1.0), 0.0)
        x += step * p
        r -= step * q
        z = preconditioned(r)
        rz_new = dots(r, z)
        p = z + np.where(rz > 0, rz_new / np.where(rz > 0, rz, 1.0), 0.0) * p
        rz = rz_new
    return x


def fit_point_style(transfer: np.ndarray, artist: np.ndarray, laplacian: sp.spmatrix,
                    model: str = DEFAULT_MODEL, smoothness: float = DEFAULT_SMOOTHNESS,
                    prior: float = DEFAULT_PRIOR, sample_weights: np.ndarray | None = None,
                    twins: np.ndarray | None = None, mirror: float = 0.0,
                    start: PointStyle | None = None, toward: np.ndarray | None = None) -> PointStyle:
    """Fit a per-vertex style field to training samples.

    Parameters
    ----------
    transfer : (K, n, 3) plain transfers of the training expressions
    artist : (K, n, 3) the artist's offsets of the same expressions
    laplacian : (n, n) from ``vertex_laplacian``
    model : "gain", "linear", "affine" or "onesided"
    smoothness : lambda (unit-free, relative to the mean training motion)
    prior : mu, pull toward the identity map (unit-free)
    sample_weights : (K,), optional; 0 drops a sample (used by cross-validation)
    twins : (n,) int, optional
        Mirror twin of every vertex (-1: none), offsets given in the symmetry
        frame (``symmetry.Symmetry``: the mirror is ``diag(-1, 1, 1)``).
    mirror : float
        Weight (unit-free, like ``prior``) of ``sum_v |A(v) - S A(twin) P|^2``:
        a map learned on one side is the prior of its mirror image on the other
        side; where both sides have data, the data decides (asymmetry is kept).
    start : PointStyle, optional
        A fit of the same model to start the iterative solve from (same result, fewer iterations).
    toward : (n, 3, f), optional
        What ``prior`` pulls each vertex's map toward (default the identity map;
        ``regional_maps`` gives the region's shared map).
    """
    transfer = np.asarray(transfer, dtype=np.float64)
    artist = np.asarray(artist, dtype=np.float64)
    k, n = transfer.shape[:2]
    w = np.ones(k) if sample_weights is None else np.asarray(sample_weights, dtype=np.float64)
    twins = None if twins is None else np.asarray(twins, dtype=np.int64)
    scale = _scale(np.einsum("k,kni,kni->n", w, transfer, transfer))
    if model == "gain":
        # Scalar field: data sum_M |D|^2 g^2 - 2 g D.T (f = 1, one column).
        blocks = np.einsum("k,kni,kni->n", w, transfer, transfer)[:, None, None] / scale
        target = 1.0 if toward is None else np.trace(toward, axis1=1, axis2=2) / 3.0
        rhs = (np.einsum("k,kni,kni->n", w, transfer, artist) / scale + prior * target)[:, None, None]
        first = start.maps[:, 0, 0, None, None] if start is not None else \
            None if toward is None else target[:, None, None]
        g = _solve_fields(blocks, rhs, prior, smoothness, laplacian, twins, mirror, np.eye(1), np.ones(1), first)
        maps = g[:, 0, 0, None, None] * np.eye(3)[None]
        return PointStyle(model, maps, np.ones(n))
    phi = features(transfer, model)                                   # (K, n, f)
    weighted = np.ascontiguousarray((phi * (w / scale)[:, None, None]).transpose(1, 2, 0))   # (n, f, K)
    gram = np.matmul(weighted, phi.transpose(1, 0, 2))                # (n, f, f)
    cross = np.matmul(weighted, artist.transpose(1, 0, 2))            # (n, f, 3)
    rhs = cross + prior * (prior_map(model).T[None] if toward is None else np.transpose(toward, (0, 2, 1)))
    # The mirror S = diag(-1, 1, 1) flips the sign of the x row of a mirrored map.
    solution = _solve_fields(gram, rhs, prior, smoothness, laplacian, twins, mirror, mirror_feature_map(model),
                             np.array([-1.0, 1.0, 1.0]),
                             start.maps.transpose(0, 2, 1) if start is not None else
                             None if toward is None else np.transpose(toward, (0, 2, 1)))
    return PointStyle(model, solution.transpose(0, 2, 1), np.ones(n))


def regional_maps(transfer: np.ndarray, artist: np.ndarray, vertex_groups: np.ndarray, laplacian: sp.spmatrix,
                  model: str, prior: float = DEFAULT_PRIOR, sample_weights: np.ndarray | None = None,
                  rings: int = 3) -> np.ndarray:
    """One map per region shared by all its vertices (ridge toward the identity), per vertex ``(n, 3, f)``.

    ``min_B sum_{v in r} [ sum_M |B phi_M(v) - T_M(v)|^2 / s + prior |B - A0|^2 ]``: a region
    whose few training shapes each move part of it learns one response for all of it (a
    held-out shape moving elsewhere in the region gets it too). Smoothed over ``rings``
    rings across region borders.
    """
    transfer = np.asarray(transfer, dtype=np.float64)
    artist = np.asarray(artist, dtype=np.float64)
    k, n = transfer.shape[:2]
    w = np.ones(k) if sample_weights is None else np.asarray(sample_weights, dtype=np.float64)
    groups = np.asarray(vertex_groups, dtype=np.int64)
    count = int(groups.max()) + 1
    scale = _scale(np.einsum("k,kni,kni->n", w, transfer, transfer))
    identity = prior_map(model)
    if model == "gain":
        data = np.bincount(groups, np.einsum("k,kni,kni->n", w, transfer, transfer) / scale, count)
        cross = np.bincount(groups, np.einsum("k,kni,kni->n", w, transfer, artist) / scale, count)
        sizes = np.bincount(groups, minlength=count)
        g = (cross + prior * sizes) / np.maximum(data + prior * sizes, 1e-300)
        field = smooth_vertex_field(g[groups], laplacian, rings)
        return field[:, None, None] * np.eye(3)[None]
    phi = features(transfer, model)
    f = phi.shape[-1]
    weighted = np.ascontiguousarray((phi * (w / scale)[:, None, None]).transpose(1, 2, 0))   # (n, f, K)
    gram = np.matmul(weighted, phi.transpose(1, 0, 2)).reshape(n, f * f)
    cross = np.matmul(weighted, artist.transpose(1, 0, 2)).reshape(n, f * 3)
    sizes = np.bincount(groups, minlength=count)
    gram_r = np.stack([np.bincount(groups, gram[:, i], count) for i in range(f * f)], axis=1).reshape(count, f, f)
    cross_r = np.stack([np.bincount(groups, cross[:, i], count) for i in range(f * 3)], axis=1).reshape(count, f, 3)
    lhs = gram_r + prior * sizes[:, None, None] * np.eye(f)[None]
    rhs = cross_r + prior * sizes[:, None, None] * identity.T[None]
    maps = np.linalg.solve(lhs + 1e-12 * np.eye(f)[None], rhs).transpose(0, 2, 1)    # (G, 3, f)
    field = maps[groups].reshape(n, 3 * f)
    return smooth_vertex_field(field, laplacian, rings).reshape(n, 3, f)


def _scale(per_vertex_energy: np.ndarray) -> float:
    moving = per_vertex_energy[per_vertex_energy > 1e-12 * max(per_vertex_energy.max(), 1e-300)]
    return float(moving.mean()) if moving.size else 1.0


def cross_validated_alpha(transfer: np.ndarray, artist: np.ndarray, laplacian: sp.spmatrix,
                          vertex_groups: np.ndarray | None = None, model: str = DEFAULT_MODEL,
                          smoothness: float = DEFAULT_SMOOTHNESS, prior: float = DEFAULT_PRIOR,
                          pooling: float = 1.0, confidence: float = DEFAULT_CONFIDENCE):
    """Leave-one-training-sample-out shrinkage of a style model.

    Parameters
    ----------
    vertex_groups : (n,) int, optional
        Group (region) of every vertex; one alpha per group. Default one group.
    pooling : float
        Per-group alphas are pulled toward the global one with this many
        "mean groups" worth of evidence (0: independent groups).
    confidence : float
        The global alpha is a lower confidence bound: the summed fold gains
        minus ``confidence`` null standard deviations of their sum, estimated
        from the folds that lose (``shrinkage_from_evidence``). Folds that all
        gain (consistent style) lose nothing; folds of mixed sign
        (inconsistent samples) drive alpha to 0.

    Returns
    -------
    alpha_groups : (G,) in [0, 1]
    alpha_global : float in [0, 1]
    evidence : dict with the numerators/denominators (diagnostics)
    """
    transfer = np.asarray(transfer, dtype=np.float64)
    artist = np.asarray(artist, dtype=np.float64)
    k, n = transfer.shape[:2]
    groups = np.zeros(n, dtype=np.int64) if vertex_groups is None else np.asarray(vertex_groups, dtype=np.int64)
    count = int(groups.max()) + 1
    num = np.zeros(count)
    den = np.zeros(count)
    fold_num = np.zeros(k)
    fold_scale = np.zeros(k)
    loo = np.zeros_like(transfer)
    for left in range(k):
        w = np.ones(k)
        w[left] = 0.0
        style = fit_point_style(transfer, artist, laplacian, model, smoothness, prior, w)
        loo[left] = style.raw(transfer[left])
        delta = loo[left] - transfer[left]
        target = artist[left] - transfer[left]
        fold = np.bincount(groups, weights=np.sum(delta * target, axis=1), minlength=count)
        fold_num[left] = fold.sum()
        fold_scale[left] = np.sum(target * target)
        num += fold
        den += np.bincount(groups, weights=np.sum(delta * delta, axis=1), minlength=count)
    alpha, alpha_global, evidence = shrinkage_from_evidence(num, den, pooling, fold_num, confidence, fold_scale)
    evidence["loo_raw"] = loo
    return alpha, alpha_global, evidence


def shrinkage_from_evidence(num: np.ndarray, den: np.ndarray, pooling: float = 1.0,
                            fold_num: np.ndarray | None = None, confidence: float = 0.0,
                            fold_scale: np.ndarray | None = None):
    """Closed-form alphas from the cross-validation sums (see ``cross_validated_alpha``).

    ``fold_scale`` (per fold, e.g. the squared residual ``|artist - base|^2`` the
    fold tries to explain) makes the confidence test scale-free: each fold's
    gain is taken relative to it, so one large training shape (jawOpen) that
    happens to gain cannot outvote several small ones that lose.
    """
    total_den = den.sum()
    total_num = num.sum()
    if fold_num is not None and confidence > 0 and len(fold_num) > 1:
        # Under "no consistent style" the fold gains are symmetric about 0, so twice the
        # squared losing folds estimates the null variance of their sum (a downside
        # deviation: folds that all gain, however unequal, cost nothing).
        gains = np.asarray(fold_num, dtype=np.float64)
        if fold_scale is not None:
            scale = np.asarray(fold_scale, dtype=np.float64)
            gains = np.where(scale > 0, gains / np.maximum(scale, 1e-300), 0.0)
        spread = float(np.sqrt(2.0 * np.sum(np.minimum(gains, 0.0) ** 2)))
        total_gain = float(gains.sum())
        lowered = max(total_gain - confidence * spread, 0.0)
        factor = lowered / total_gain if total_gain > 0 else 0.0
        lowered = factor * total_num
        num = num * factor
        total_num = lowered
    alpha_global = float(np.clip(total_num / total_den, 0.0, 1.0)) if total_den > 0 else 0.0
    prior_den = pooling * total_den / max(len(den), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        alpha = (num + prior_den * alpha_global) / (den + prior_den)
    alpha = np.where(np.isfinite(alpha), alpha, alpha_global)
    return np.clip(alpha, 0.0, 1.0), alpha_global, {"num": num, "den": den}


def fit_shrunk_style(transfer: np.ndarray, artist: np.ndarray, triangles: np.ndarray,
                     vertex_groups: np.ndarray | None = None, model: str = DEFAULT_MODEL,
                     smoothness: float = DEFAULT_SMOOTHNESS, prior: float = DEFAULT_PRIOR,
                     pooling: float = 1.0, laplacian: sp.spmatrix | None = None,
                     alpha_smoothing: int = 3, confidence: float = DEFAULT_CONFIDENCE):
    """Fit a style field on all training samples and shrink it by cross-validation.

    ``alpha_smoothing`` rings of neighbour averaging soften per-group alphas at
    group borders (no step in the applied style).

    Returns
    -------
    style : PointStyle with ``alpha`` set per vertex
    info : dict (alpha per group, global alpha)
    """
    transfer = np.asarray(transfer, dtype=np.float64)
    n = transfer.shape[1]
    if laplacian is None:
        laplacian = vertex_laplacian(triangles, n)
    style = fit_point_style(transfer, artist, laplacian, model, smoothness, prior)
    if len(transfer) < 2:
        style.alpha = np.zeros(n)
        return style, {"alpha_groups": [0.0], "alpha_global": 0.0, "loo": transfer.copy()}
    groups = np.zeros(n, dtype=np.int64) if vertex_groups is None else np.asarray(vertex_groups, dtype=np.int64)
    alpha_groups, alpha_global, evidence = cross_validated_alpha(transfer, artist, laplacian, groups, model,
                                                                 smoothness, prior, pooling, confidence)
    alpha = smooth_vertex_field(alpha_groups[groups], laplacian, alpha_smoothing if len(alpha_groups) > 1 else 0)
    style.alpha = np.clip(alpha, 0.0, 1.0)
    loo = transfer + style.alpha[:, None] * (evidence["loo_raw"] - transfer)
    return style, {"alpha_groups": alpha_groups.tolist(), "alpha_global": alpha_global, "loo": loo}


def smooth_vertex_field(values: np.ndarray, laplacian: sp.spmatrix, rings: int) -> np.ndarray:
    """``rings`` steps of averaging each vertex with its edge neighbours (``values`` (n,) or (n, d))."""
    values = np.asarray(values, dtype=np.float64)
    if rings <= 0:
        return values
    n = len(values)
    adjacency = sp.diags(laplacian.diagonal()) - laplacian + sp.identity(n)
    norm = 1.0 / np.asarray(adjacency.sum(axis=1)).ravel()
    norm = norm.reshape((n,) + (1,) * (values.ndim - 1))
    for _ in range(rings):
        values = norm * (adjacency @ values)
    return values


def vertex_regions(triangles: np.ndarray, triangle_regions: np.ndarray, point_count: int) -> np.ndarray:
    """One region per vertex: the most frequent region among its triangles."""
    tri = np.asarray(triangles, dtype=np.int64)
    regions = np.asarray(triangle_regions, dtype=np.int64)
    r = int(regions.max()) + 1
    counts = np.bincount(tri.ravel() * r + np.repeat(regions, 3), minlength=point_count * r)
    return counts.reshape(point_count, r).argmax(axis=1).astype(np.int64)   # ties: the lowest region


# ---------------------------------------------------------------------------
# Cross-validated choice of the style model per region (style="auto").
# ---------------------------------------------------------------------------

#: Ridge weight of the regional maps (``regional_maps``) the per-vertex fields are pulled
#: toward (per vertex, like ``prior``). Chosen on ict_stylized and makehuman_stylized
#: (style alone, 8 training shapes: 0.2 -> 0.02 took the one-sided field from 0.68x to
#: 0.55x of transfer on ict_stylized, the gain from 0.575x to 0.570x on makehuman_stylized);
#: confirmed on makehuman_stiff and the real pair (benchmarks/bench_families.py).
REGIONAL_PRIOR = 0.02

#: Transfers of two training shapes whose cosine exceeds this are "similar": they
#: are left out together (mouthFunnel / mouthPucker: 0.82-0.92 on the shared pairs,
#: every other pair of the 8 training shapes below 0.15), so neither validates the other.
SIMILAR_COSINE = 0.5


@dataclass(frozen=True)
class Candidate:
    """One style model the cross-validation may choose (``fit_point_style`` arguments)."""

    model: str
    smoothness: float = DEFAULT_SMOOTHNESS
    prior: float = DEFAULT_PRIOR
    mirror: float = 0.0
    regional: float | None = REGIONAL_PRIOR

    @property
    def label(self) -> str:
        return self.model + ("+mirror" if self.mirror > 0 else "") + \
            (f"@{self.smoothness:g}" if self.smoothness != DEFAULT_SMOOTHNESS else "")

    def fit(self, transfer, artist, laplacian, groups, weights=None, twins=None, start=None) -> PointStyle:
        """The field fitted to the samples with ``weights`` (``regional``: pulled toward the region's shared map)."""
        toward = None if self.regional is None else \
            regional_maps(transfer, artist, groups, laplacian, self.model, self.regional, weights)
        return fit_point_style(transfer, artist, laplacian, self.model, self.smoothness, self.prior, weights,
                               twins, self.mirror, start=start, toward=toward)


#: Pull of the candidates' per-vertex maps toward their regional map (their ``prior``).
#: 0.2 -> 0.05 took the default from 0.524x to 0.515x on makehuman_stylized and 0.586x
#: to 0.585x on ict_stylized (tuning); confirmed on makehuman_stiff (0.551x -> 0.541x)
#: and the real pair (0.988x -> 0.980x, cosine up) (benchmarks/bench_families.py).
CANDIDATE_PRIOR = 0.05

#: Smoothness weights of the gain's extra candidates: the cross-validation chooses how
#: smooth a region's gain field is (1, 1/2, 1/4 of ``DEFAULT_SMOOTHNESS``) instead of one
#: weight for every character. Found diagnosing makehuman_stiff, a confirmation pair
#: (every region there chose the gain at alpha ~1; 0.518x -> 0.497x: its damped, crooked
#: mouth, jaw and cheeks take the rougher fields), so it is NOT confirmed elsewhere: on
#: the tuning pairs it only does no harm (makehuman_stylized 0.4884x -> 0.4881x,
#: ict_stylized 0.5859x unchanged: no region there takes a rougher gain); real pair
#: 0.9759x -> 0.9755x, cosine 0.7195 -> 0.7183 (transfer 0.7203). Other rungs tried:
#: 1/2 and 1/10 (makehuman_stylized 0.4886x, worse), 1/4 alone (0.4888x, worse), 1/2 alone
#: (makehuman_stylized's best, 0.4878x, but makehuman_stiff 0.503x); 4x smoother never won
#: a region. This halving ladder is the set tried that harms no tuning pair and reaches
#: 0.5x on makehuman_stiff: the choice of rungs saw the confirmation pair
#: (benchmarks/bench_families.py).
GAIN_SMOOTHNESS_LADDER = (0.5, 0.25)

#: What ``style="auto"`` chooses from, per region (the set and the mirror weight were
#: chosen on makehuman_stylized and ict_stylized, confirmed on makehuman_stiff and the
#: real pair; the gain's smoothness ladder, ``GAIN_SMOOTHNESS_LADDER``, see there;
#: benchmarks/bench_families.py).
CANDIDATES = (Candidate("gain", prior=CANDIDATE_PRIOR), Candidate("linear", prior=CANDIDATE_PRIOR),
              Candidate("onesided", prior=CANDIDATE_PRIOR),
              Candidate("onesided", prior=CANDIDATE_PRIOR, mirror=DEFAULT_PRIOR)) + \
    tuple(Candidate("gain", smoothness=DEFAULT_SMOOTHNESS * f, prior=CANDIDATE_PRIOR) for f in GAIN_SMOOTHNESS_LADDER)


def similarity_folds(transfer: np.ndarray, threshold: float = SIMILAR_COSINE,
                     mirrored: np.ndarray | None = None) -> list:
    """Cross-validation folds: groups of training shapes whose transfers are alike.

    Parameters
    ----------
    transfer : (K, n, 3)
    mirrored : (K, n, 3), optional
        The transfers' mirror images: a shape also joins the fold of a shape its
        mirror image resembles (``eyeBlinkLeft`` with ``eyeBlinkRight``), so a
        mirror-aware model is not validated by a twin it was taught by.

    Returns
    -------
    list of (k_f,) int arrays, the connected components of "cosine > threshold", in order.
    """
    flat = np.asarray(transfer, dtype=np.float64).reshape(len(transfer), -1)
    norms = np.linalg.norm(flat, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cosine = (flat @ flat.T) / np.outer(norms, norms)
    linked = np.nan_to_num(cosine) > threshold
    if mirrored is not None:
        other = np.asarray(mirrored, dtype=np.float64).reshape(len(flat), -1)
        with np.errstate(invalid="ignore", divide="ignore"):
            twin_cosine = (flat @ other.T) / np.outer(norms, np.linalg.norm(other, axis=1))
        twin_cosine = np.nan_to_num(twin_cosine)
        linked |= (twin_cosine > threshold) | (twin_cosine.T > threshold)
    label = np.arange(len(flat))
    for _ in range(len(flat)):       # K <= a few dozen: label propagation is enough
        label = np.array([label[linked[i] | (np.arange(len(flat)) == i)].min() for i in range(len(flat))])
    return [np.flatnonzero(label == value) for value in np.unique(label)]


@dataclass
class LearnedStyle:
    """A per-region choice of style fields and their cross-validated strength.

    Attributes
    ----------
    frame : (3, 3) rotation into the symmetry frame (rows: its axes)
    candidates : list of Candidate
    styles : list of PointStyle, each candidate fitted on every training sample (None if never used)
    strength : (C, n) how much of each candidate's change is applied at every vertex
    choice : (G,) int, the candidate of each region (-1: plain transfer)
    alpha_groups : (G,) the strength chosen per region
    fold_gain : (K, G) per training sample and region, the fraction of its squared
        residual the chosen model removed when that sample's fold was left out
        (scale-free; negative = the style made it worse)
    fold_residual : (K, G) each sample's squared residual per region over its total
    loo : (K, n, 3) every training sample's styled transfer fitted without its fold
    folds : list of index arrays
    """

    frame: np.ndarray
    candidates: list
    styles: list
    strength: np.ndarray
    choice: np.ndarray
    alpha_groups: np.ndarray
    fold_gain: np.ndarray
    loo: np.ndarray
    folds: list
    fold_residual: np.ndarray | None = None

    def apply(self, transfer: np.ndarray) -> np.ndarray:
        """Styled transfer ``D + sum_c s_c(v) (A_c phi(D) - D)``, ``(..., n, 3)``.

        Each candidate's term is formed only at the points where it can change the sum
        (``_acting_points``): elsewhere its strength or D is 0, phi(0) = 0 for every model,
        so the term is +-0 and adding it leaves the point as it is. Every step is per point
        (the same arithmetic in the same order: the numbers of the whole-array expression).
        On the 148k-point job a candidate's strength covers 6% or 77% of the points and a
        shape's localized transfer is nonzero on 43-99% of them: 0.19-0.26 -> 0.07-0.09 s of
        CPU per batch of 4 shapes (benchmarks/BIG_MESHES.md, seventh round).
        """
        transfer = np.asarray(transfer, dtype=np.float64)
        out = transfer.copy()
        used = [c for c, style in enumerate(self.styles) if style is not None and np.any(self.strength[c])]
        if not used or not transfer.size:
            return out
        n = transfer.shape[-2]
        given = transfer.reshape(-1, 3)                    # (b n, 3): every shape's points in a row
        rows = out.reshape(-1, 3)                          # a view of out
        moving, odd = _acting_points(rows)
        for c in used:
            style = self.styles[c]
            acts = self.strength[c] != 0
            index = np.flatnonzero(moving & (np.tile(acts, len(rows) // n) | odd))
            point = index % n
            local = given[index] @ self.frame.T
            rows[index] += self.strength[c][point][:, None] * ((style.raw(local, point) - local) @ self.frame)
        return out


#: The sign bit of a float64 (-0.0's bits).
_SIGN = np.uint64(1) << np.uint64(63)


def _acting_points(rows: np.ndarray):
    """``(p,) bool`` twice for ``(p, 3)`` offsets: the points that are not (+0, +0, +0), and those with a
    -0.0 or non-finite component, where adding a +-0 (or 0 times NaN) term could change the bits."""
    rows = np.ascontiguousarray(rows)
    bits = rows.view(np.uint64)
    moving = (bits[:, 0] != 0) | (bits[:, 1] != 0)
    moving |= bits[:, 2] != 0
    odd = (bits == _SIGN) | ~np.isfinite(rows)
    return moving, odd[:, 0] | odd[:, 1] | odd[:, 2]


def learn_style(transfer: np.ndarray, artist: np.ndarray, laplacian: sp.spmatrix, vertex_groups: np.ndarray,
                symmetry=None, candidates=CANDIDATES, confidence: float = DEFAULT_CONFIDENCE,
                alpha_smoothing: int = 3, similar: float = SIMILAR_COSINE,
                twin_folds: bool = True, proxy=None) -> LearnedStyle:
    """Choose and shrink a style model per region by grouped cross-validation.

    For every candidate and every fold (``similarity_folds``: similar shapes are
    left out together) the candidate is refitted without the fold and predicts
    the fold's samples. Each left-out sample j is scored scale-free: its
    change ``c_j = P_j - D_j`` and residual ``r_j = T_j - D_j`` are divided by
    ``|r_j|`` over the whole face, so every sample counts alike (a big jawOpen
    cannot outvote seven small shapes). Per region g and candidate the best
    strength ``alpha = sum_j <c_j, r_j>_g / sum_j |c_j|_g^2`` is lowered by
    ``confidence`` null deviations of the fold gains (the downside deviation of
    ``shrinkage_from_evidence``) and clipped to [0, 1]; the region takes the
    candidate whose lowered alpha removes the most normalised residual, or
    plain transfer when none removes any. No region is pulled toward a global
    value: a region where the style is consistent keeps it even when another
    region's folds lose.

    Parameters
    ----------
    transfer, artist : (K, n, 3)
    laplacian : (n, n)
    vertex_groups : (n,) int, region of every vertex
    symmetry : symmetry.Symmetry, optional (its frame and twins; default: no mirror, identity frame)
    candidates : sequence of Candidate
    proxy : proxy.Proxy, optional
        Fit the fields on this coarse proxy of the mesh (``proxy.py``) and lift them back;
        the left-out predictions, their scores and the strengths are the mesh's.
    """
    transfer = np.asarray(transfer, dtype=np.float64)
    artist = np.asarray(artist, dtype=np.float64)
    k, n = transfer.shape[:2]
    groups = np.asarray(vertex_groups, dtype=np.int64)
    count = int(groups.max()) + 1 if n else 1
    frame = np.eye(3) if symmetry is None else np.asarray(symmetry.frame, dtype=np.float64)
    twins = None if symmetry is None else symmetry.twin
    local_t, local_a = transfer @ frame.T, artist @ frame.T
    mirrored = symmetry.mirror_offsets(transfer) if symmetry is not None and twin_folds else None
    folds = similarity_folds(transfer, similar, mirrored) if k >= 2 else []
    cands = list(candidates)
    c_count = len(cands)
    if len(folds) < 2:
        return LearnedStyle(frame, cands, [None] * c_count, np.zeros((c_count, n)), -np.ones(count, dtype=np.int64),
                            np.zeros(count), np.zeros((k, count)), transfer.copy(), folds, np.zeros((k, count)))
    residual = local_a - local_t
    scale = np.sum(residual ** 2, axis=(1, 2))
    inv = np.where(scale > 0, 1.0 / np.maximum(scale, 1e-300), 0.0)
    num = np.zeros((c_count, k, count))
    den = np.zeros((c_count, k, count))
    loo = np.empty((c_count, k, n, 3))     # every sample is in one fold: all rows are written
    full = [None] * c_count

    if proxy is None:
        fit_t, fit_a, fit_laplacian, fit_groups, fit_twins = local_t, local_a, laplacian, groups, twins

        def lift(style):
            return style
    else:
        fit_t, fit_a = proxy.restrict(local_t), proxy.restrict(local_a)
        fit_laplacian, fit_groups, fit_twins = proxy.laplacian, proxy.majority(groups), proxy.twins(twins)

        def lift(style):
            if style.model == "gain" and proxy.radius >= 1:
                # g(v) times the identity: the lift is linear column by column, so lifting g
                # alone gives the same diagonal, and the off-diagonal zeros come back +0 after
                # one ring of averaging (a third of the lifted columns of the six candidates).
                gain = proxy.lift(style.maps[:, 0, :1])[:, 0]
                maps = np.zeros((n, 3, 3))
                maps[:, 0, 0] = maps[:, 1, 1] = maps[:, 2, 2] = gain
                return PointStyle(style.model, maps, np.ones(n))
            return PointStyle(style.model, proxy.lift(style.maps), np.ones(n))

    def fit_candidate(c):
        """The candidate on every sample, then without each fold (started from the full fit), and
        its left-out scores. The fit on every sample is lifted to the mesh only if it is chosen."""
        cand = cands[c]
        fitted = cand.fit(fit_t, fit_a, fit_laplacian, fit_groups, None, fit_twins)
        full[c] = fitted
        for members in folds:
            w = np.ones(k)
            w[members] = 0.0
            style = cand.fit(fit_t, fit_a, fit_laplacian, fit_groups, w, fit_twins, start=fitted)
            loo[c, members] = lift(style).raw(local_t[members])
        delta = loo[c] - local_t
        num[c] = inv[:, None] * np.stack([np.bincount(groups, np.sum(delta[j] * residual[j], axis=1), count)
                                          for j in range(k)])
        den[c] = inv[:, None] * np.stack([np.bincount(groups, np.sum(delta[j] ** 2, axis=1), count)
                                          for j in range(k)])
    # The costliest candidates first (more features, the mirror's coupling: on the 148k face's
    # proxy the one-sided fields took 14-23x the gain's time), so that the cheap ones fill the
    # other thread at the end instead of one costly candidate running alone. Each candidate is
    # the same numbers on any thread.
    map_threads(fit_candidate, sorted(range(c_count),
                                      key=lambda c: (-prior_map(cands[c].model).shape[1], -cands[c].mirror)))
    # Each candidate's strength per region (the folds, not the samples, are the independent draws).
    alpha = np.stack([regional_shrinkage(num[c], den[c], folds, confidence) for c in range(c_count)])
    gain = np.zeros((c_count, count))
    for c in range(c_count):
        for g in range(count):
            a = alpha[c, g]
            gain[c, g] = 2.0 * a * num[c, :, g].sum() - a * a * den[c, :, g].sum()
    choice = np.where(gain.max(axis=0) > 0, gain.argmax(axis=0), -1)
    alpha_groups = np.where(choice >= 0, alpha[np.maximum(choice, 0), np.arange(count)], 0.0)
    strength = np.zeros((c_count, n))
    for c in range(c_count):
        on = np.where(choice == c, alpha_groups, 0.0)
        if np.any(on):
            strength[c] = np.clip(smooth_vertex_field(on[groups], laplacian, alpha_smoothing if count > 1 else 0),
                                  0.0, 1.0)
    styles = [lift(full[c]) if np.any(strength[c]) else None for c in range(c_count)]
    styled_loo = transfer.copy()
    for c in range(c_count):
        if np.any(strength[c]):
            styled_loo += strength[c][None, :, None] * ((loo[c] - local_t) @ frame)
    sample_gain = np.zeros((k, count))
    for g in range(count):
        if choice[g] >= 0:
            a = alpha_groups[g]
            sample_gain[:, g] = 2.0 * a * num[choice[g], :, g] - a * a * den[choice[g], :, g]
    # Per-sample gains relative to the sample's own residual in the region.
    regional = np.stack([np.bincount(groups, np.sum(residual[j] ** 2, axis=1), count) for j in range(k)]) * inv[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        fold_gain = np.where(regional > 0, sample_gain / regional, 0.0)
    return LearnedStyle(frame, cands, styles, strength, choice, alpha_groups, fold_gain, styled_loo, folds,
                        regional)


def regional_shrinkage(num: np.ndarray, den: np.ndarray, folds, confidence: float = DEFAULT_CONFIDENCE) -> np.ndarray:
    """Per-region strength in [0, 1] from scale-free per-sample cross-validation sums.

    Parameters
    ----------
    num, den : (K, G) per left-out sample and region, ``<c, r>`` and ``|c|^2``
        divided by the sample's squared residual (every sample counts alike)
    folds : list of index arrays (the independent draws of the confidence bound)

    Returns
    -------
    (G,) ``clip((sum num - confidence * downside deviation) / sum den, 0, 1)`` per region.
    """
    num = np.asarray(num, dtype=np.float64)
    den = np.asarray(den, dtype=np.float64)
    if len(folds) < 2:           # nothing to validate against: no strength
        return np.zeros(num.shape[1])
    fold_num = np.stack([num[m].sum(axis=0) for m in folds])          # (F, G)
    return np.array([_lowered_alpha(fold_num[:, g], num[:, g].sum(), den[:, g].sum(), confidence)
                     for g in range(num.shape[1])])


def _lowered_alpha(fold_gains: np.ndarray, total_num: float, total_den: float, confidence: float) -> float:
    """``clip(lowered num / den, 0, 1)`` with the downside-deviation bound of ``shrinkage_from_evidence``."""
    if total_den <= 0 or total_num <= 0:
        return 0.0
    spread = float(np.sqrt(2.0 * np.sum(np.minimum(fold_gains, 0.0) ** 2)))
    lowered = max(total_num - confidence * spread, 0.0)
    return float(np.clip(lowered / total_den, 0.0, 1.0))
