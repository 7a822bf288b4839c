"""The whole method, arrays in and arrays out (METHOD.md steps 2-5).

    plain transfer D^E  ->  mappings G^M = T^M (S^M)^-1 from the training samples
      ->  per-region weights w_{r,M}(E)  ->  blended G(E)  ->  solve with G S^E

The source must already be in the target's frame and units (for different
topologies the correspondence's similarity does that). Nothing here imports
pxr.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from . import contacts as contact_module
from .confidence import coverage, kept_fraction, predicted_ratio, regional_shares
from .confidence import labels as confidence_labels
from .flips import FOLD_CHUNK, folded_triangles
from .flips import repair_flips as repair_flips_of
from .gradients import gradient_components, inverse_frames
from .guards import (
    DEFAULT_FLIP_ITERATIONS,
    DEFAULT_WIDEN_ROUNDS,
    FINE_STEPS,
    STEPS,
    accepted_folds,
    accepts_source_folds,
    change_gate,
    flip_guard,
    learned_fold_precision,
    vertex_adjacency,
)
from .locality import Mobility, carried_offsets, localize, mobility, rest_hold, support_weights
from .mappings import BLEND_DTYPE, PolarMappings, block_edges
from .memory import small_pages
from .mesh import cross_components, degenerate_triangles, touching_triangles, triangle_cross_components, vector_lengths
from .options import MethodOptions
from .parallel import map_threads, pipelined, side_by_side
from .proxy import build_proxy, wants_proxy
from .style import (
    DEFAULT_CONFIDENCE,
    fit_shrunk_style,
    learn_style,
    regional_shrinkage,
    shrinkage_from_evidence,
    smooth_vertex_field,
    vertex_laplacian,
    vertex_regions,
)
from .symmetry import find_symmetry, no_symmetry
from .transfer import TransferSolver, components_on_target
from .weights import (
    authored_region_weights,
    explained_fraction,
    log_region_weights,
    offset_region_weights,
    per_triangle,
    per_triangle_soft,
    region_vertex_membership,
    soft_region_weights,
    weights_as_mapping,
)

#: Across topologies, covered target vertices whose carried source offset is at
#: most this fraction of the shape's largest also pin its translation
#: (measured on ICT -> MakeHuman: 0.869 mm mean RMS against 0.906 without).
STATIC_FRACTION = 0.02

#: Expressions whose gradients are held at once (memory stays bounded; each is 9 m floats).
_EXPRESSION_CHUNK = 8
#: At most this many bytes of gradients per chunk (3 expressions at 295k triangles,
#: 8 on the usual 18k-triangle faces).
_CHUNK_BYTES = 64 << 20

#: Rounds of the mapped shapes' flip guard across topologies (see ``_safety``).
ACROSS_TOPOLOGY_FLIP_ITERATIONS = 8

#: Rounds of contacts then flip guard (``apply_contacts``): on ICT -> MakeHuman with
#: the blinks held out, jawOpen + mouthClose reopens to 0.98 mm after one round's
#: guard, 0.91 after two and -0.06 after three, with no flip beyond the unconstrained
#: shape's (benchmarks/bench_contacts.py).
CONTACT_ROUNDS = 3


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
    learned : dict
        What cross-validation chose: the style's ``alpha_global`` and
        ``alpha_regions``, the blend's ``blend_beta_global``.
    change_kept : dict of str -> float
        Per generated shape, the factor the change gate kept of its change (1: all).
    contacts : dict
        ``{shape: {feature: {source, before, after, samples}}}`` of the contact
        step (figures in target units; see ``contacts.carry_contacts``), and under
        ``"_missing"`` the features that could not be found and why.
    confidence : dict of str -> dict
        Per generated shape (``style="auto"``): ``predicted_ratio`` (its RMS error
        against plain transfer's, predicted by the cross-validation), ``label``
        ("better", "level", "worse") and ``fallback`` (True: it is plain transfer).
    """

    names: list
    offsets: np.ndarray
    transfer: np.ndarray
    weights: dict = field(default_factory=dict)
    training_names: list = field(default_factory=list)
    guards: dict = field(default_factory=dict)
    learned: dict = field(default_factory=dict)
    change_kept: dict = field(default_factory=dict)
    contacts: dict = field(default_factory=dict)
    confidence: dict = field(default_factory=dict)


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
    grads = _gradients_at_rest_where_degenerate(inverse, degenerate, source_points, source_offsets, source_triangles)
    return np.ascontiguousarray(np.moveaxis(grads, -1, 1)), degenerate


def _gradients_at_rest_where_degenerate(inverse, degenerate, points, offsets, triangles, out=None) -> np.ndarray:
    """``gradient_components`` of ``points + offsets``, the identity on degenerate triangles, ``(k, 3, 3, m)``
    (into ``out`` when given)."""
    grads = gradient_components(inverse, points[None] + offsets, triangles, out=out)
    if degenerate.any():
        grads[..., degenerate] = np.eye(3)[None, :, :, None]
    return grads


def source_frames(solver: TransferSolver, source_points: np.ndarray, source_triangles: np.ndarray):
    """The source's degenerate triangles ``(m_s,) bool`` and inverse rest frames, computed once per
    source mesh for ``solver`` (a batched job transfers every batch from the same source)."""
    triangles = np.ascontiguousarray(source_triangles, dtype=np.int64)
    key = hashlib.sha1(np.ascontiguousarray(source_points).tobytes() + triangles.tobytes()).hexdigest()
    memo = getattr(solver, "memo", None)
    if memo is not None and memo.get("source_frames", (None,))[0] == key:
        return memo["source_frames"][1]
    degenerate = degenerate_triangles(source_points, triangles)
    frames = (degenerate, inverse_frames(source_points, triangles, degenerate))
    if memo is not None:
        memo["source_frames"] = (key, frames)
    return frames


def plain_transfer(solver: TransferSolver, source_points, source_triangles, source_offsets,
                   correspondence=None, vertex_correspondence=None, repair_flips: bool = True,
                   counted=None):
    """Deformation transfer of every source expression onto the solver's mesh.

    The translation of each result follows the source's own offsets, carried
    to the target vertices (identity, or ``vertex_correspondence``), on the
    vertices that rest, and across topologies also on the covered vertices the
    source keeps still (``STATIC_FRACTION``); all vertices when nothing rests,
    e.g. a rigid motion of the whole source.

    ``repair_flips`` (beyond the paper): shapes whose solve flips triangles are
    repaired in the gradient domain (``flips.repair_flips``); shapes without
    flips are untouched. False gives the published transfer exactly.
    ``counted`` (k,) bool: the expressions the flip guards count (default all;
    ``generate_shapes`` counts the generated ones, not the training samples).

    Returns
    -------
    offsets : (k, n_t, 3)
    guards : dict
    """
    source_offsets = np.asarray(source_offsets, dtype=np.float64)
    source_points = np.asarray(source_points, dtype=np.float64)
    degenerate, inverse = source_frames(solver, source_points, source_triangles)
    static = None
    if correspondence is None:
        if len(source_triangles) != solver.triangle_count or len(source_points) != solver.point_count:
            raise ValueError("source and target topologies differ: a correspondence is needed")
        reference = source_offsets
    else:
        reference = None
        if vertex_correspondence is not None:
            vmap = sp.csr_matrix(vertex_correspondence)
            k, n_s = source_offsets.shape[:2]
            flat = source_offsets.transpose(1, 0, 2).reshape(n_s, 3 * k)
            reference = np.asarray(vmap @ flat).reshape(-1, k, 3).transpose(1, 0, 2)
            # Covered vertices the source keeps (nearly) still also pin the translation:
            # what the source holds still stays still, rather than the whole covered part
            # matching the source's mean motion.
            covered = np.asarray(vmap.sum(axis=1)).ravel() > 0
            length = vector_lengths(reference)
            static = covered & (length <= STATIC_FRACTION * length.max(axis=-1, keepdims=True))

    def carried(index, out=None):
        """Target gradients ``(b, 3, 3, m_t)`` of the expressions ``index`` (the source's into ``out``)."""
        grads = _gradients_at_rest_where_degenerate(inverse, degenerate, source_points, source_offsets[index],
                                                    source_triangles, out)
        return grads if correspondence is None else components_on_target(correspondence, grads,
                                                                          solver.triangle_count)

    def anchors(components, index):
        """Anchor weights ``(b, n_t)`` of the expressions ``index`` from their target gradients."""
        # Where the source rests the transfer rests too, at the source's own offsets there.
        resting = solver.resting_components(components)
        return resting if static is None else resting | static[index]

    def solve(components, index):
        """Offsets of the expressions ``index`` from their target gradients ``(b, 3, 3, m_t)``."""
        return solver.solve_components(components, reference_offsets=None if reference is None else reference[index],
                                       anchor_weights=anchors(components, index))

    # Up to _EXPRESSION_CHUNK expressions per factor solve (CHOLMOD's is faster per column with
    # more columns), their gradients built a few at a time (``_batches``: at most _CHUNK_BYTES,
    # all 53 ICT shapes' gradients at once are 70 MB) and dropped once their right-hand sides
    # are made. The worker prepares the next group (gradients, anchors, right-hand sides)
    # while the calling thread solves this one; only the (b, 3, n) right-hand sides cross, so
    # one gradient buffer (on the same mesh) and one right-hand-side scratch serve every group
    # (fresh ones per batch were 64 and 42 MB of pages the kernel zeroes at 148k points). The
    # groups depend on the expression count alone (CHOLMOD's bits depend on a solve's columns).
    offsets = np.empty((len(source_offsets), solver.point_count, 3))
    step = len(_batches(len(source_offsets), solver.triangle_count)[0]) if len(source_offsets) else 1
    # Across topologies the carried gradients are a new array anyway: no source buffer.
    gradient_buffer = None if correspondence is not None else \
        np.empty((min(step, len(source_offsets)), 3, 3, len(source_triangles)))
    rhs_buffer = np.empty(solver.rhs_buffer_size)

    def produce(group):
        return _stepped_right_hand_sides(
            solver, group, step, lambda index: carried(index, None if gradient_buffer is None
                                                       else gradient_buffer[:len(index)]),
            anchors, rhs_buffer)

    # The repair's first fold check, group by group on the calling thread while the worker
    # prepares the next group (at 148k points the check of 53 shapes was ~2 s after the solves);
    # groups start at multiples of FOLD_CHUNK, so its rotations are grouped as in one call.
    folds = np.empty((len(source_offsets), solver.triangle_count), dtype=bool) \
        if repair_flips and _EXPRESSION_CHUNK % FOLD_CHUNK == 0 else None
    rest_cross = None if folds is None else triangle_cross_components(solver.rest_points, solver.triangles)

    def solve_group(group, prepared):
        rhs, weights = prepared
        rows = slice(group[0], group[-1] + 1)          # consecutive: views, not copies of (b, n, 3) rows
        offsets[rows] = solver.solve_right_hand_sides(rhs, None if reference is None else reference[rows], weights)
        if folds is not None:
            folds[rows] = folded_triangles(solver.rest_points, solver.triangles, offsets[rows], rest_cross)
    pipelined(produce, solve_group, _batches(len(source_offsets)))
    gradient_buffer = rhs_buffer = None          # not kept through the flip repair
    guards = {"degenerate_source_triangles": int(degenerate.sum()),
              "degenerate_target_triangles": int(solver.degenerate.sum())}
    if repair_flips:
        # On the source's own mesh a fold of the source's shape is the artist's (lips
        # pressed together): it is reproduced, not repaired. Across topologies the
        # source's folds have no counterpart and every flip is repaired.
        accepted = (lambda index: folded_triangles(source_points, source_triangles, source_offsets[index])) \
            if correspondence is None else None
        offsets, info = repair_flips_of(solve, carried, offsets, solver.rest_points, solver.triangles,
                                        ~solver.degenerate, accepted, components=True,
                                        memo=getattr(solver, "memo", None), overwrite=True, folds=folds)
        counted = slice(None) if counted is None else np.asarray(counted, dtype=bool)
        guards["flips_before_repair"] = int(info["flips_before"][counted].sum())
        guards["flip_repaired_triangles"] = int(info["repaired_triangles"][counted].sum())
        guards["flips_remaining"] = int(info["flips_after"][counted].sum())
    return offsets, guards


@dataclass
class Problem:
    """The checked inputs of one job (see ``generate_shapes`` for their shapes)."""

    target_points: np.ndarray
    target_triangles: np.ndarray
    source_points: np.ndarray
    source_triangles: np.ndarray
    source_offsets: np.ndarray
    names: list
    triangle_regions: np.ndarray
    region_names: list
    training_names: list
    training_index: list
    artist: np.ndarray
    correspondence: object = None
    vertex_correspondence: object = None
    source_triangle_regions: object = None
    #: What ``_localized`` computed for a set of rows (the same rows are made local twice per job).
    locality_cache: dict = field(default_factory=dict, repr=False, compare=False)
    #: Figures of the target mesh alone (``_mesh_figure``), shared by every batch of a job
    #: (``FittedMethod.memo``).
    memo: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def todo(self) -> np.ndarray:
        """Indices of the expressions to generate (all but the training ones)."""
        train = set(self.training_index)
        return np.array([e for e in range(len(self.names)) if e not in train], dtype=np.int64)

    @property
    def across_topologies(self) -> bool:
        return self.correspondence is not None


def make_problem(target_points, target_triangles, source_points, source_triangles, source_offsets,
                 source_names: Sequence[str], training_offsets: Mapping[str, np.ndarray],
                 triangle_regions=None, region_names: Sequence[str] | None = None,
                 correspondence=None, vertex_correspondence=None, source_triangle_regions=None) -> Problem:
    """Check and convert the arrays of a job (ValueError on a mismatch)."""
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
    training_names = [name for name in names if name in training_offsets]
    artist = np.stack([np.asarray(training_offsets[name], dtype=np.float64) for name in training_names]) \
        if training_names else np.zeros((0, len(target_points), 3))
    if artist.shape[1:] != target_points.shape:
        raise ValueError(f"training offsets must be ({len(target_points)}, 3) each")
    return Problem(target_points, target_triangles, source_points, source_triangles, source_offsets, names,
                   triangle_regions, region_names, training_names, [names.index(n) for n in training_names],
                   artist, correspondence, vertex_correspondence, source_triangle_regions)


@small_pages()
def generate_shapes(target_points, target_triangles, source_points, source_triangles,
                    source_offsets, source_names: Sequence[str],
                    training_offsets: Mapping[str, np.ndarray],
                    triangle_regions=None, region_names: Sequence[str] | None = None,
                    correspondence=None, vertex_correspondence=None, weights="auto",
                    options: MethodOptions | None = None, solver: TransferSolver | None = None,
                    source_triangle_regions=None, contacts=None) -> MethodResult:
    """Plain transfer and generated key shapes of every source expression.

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
        Shapes missing from the mapping get automatic weights, and so do the regions a
        shape's mapping does not name; ``{}`` for a shape is the plain transfer.
    options : MethodOptions, optional
        Default ``MethodOptions.default()``; ``MethodOptions.published()`` is the paper.
    solver : TransferSolver, optional
        A solver already built for this target neutral.
    source_triangle_regions : (m_s,) int, optional
        Source regions for ``weight_model="source"`` across topologies.
    contacts : (Contacts, Contacts), optional
        Source and target contact features (``contacts.contact_pair``, with the
        markers as hints); default: found from the meshes alone. Used when
        ``options.contacts``.

    The job runs in three stages: the plain transfer of every expression, the
    fit (``fit_style``, ``fit_mappings``: what the training samples teach) and
    the apply (``apply_mappings``, ``apply_guards``).
    """
    options = options or MethodOptions.default()
    problem = make_problem(target_points, target_triangles, source_points, source_triangles, source_offsets,
                           source_names, training_offsets, triangle_regions, region_names, correspondence,
                           vertex_correspondence, source_triangle_regions)
    if solver is None:
        solver = TransferSolver(problem.target_points, problem.target_triangles)
    transfer, guards = plain_transfer(solver, problem.source_points, problem.source_triangles,
                                      problem.source_offsets, correspondence, vertex_correspondence,
                                      repair_flips=options.repair_flips,
                                      counted=[name not in training_offsets for name in problem.names])
    free = _mobility(problem, options, transfer)
    transfer = _localized(problem, transfer, options, free=free, out=transfer)   # nothing else holds it
    fitted = fit_method(problem, transfer, solver, weights, options)
    fitted.free = free
    return apply_method(fitted, problem, transfer, guards, contacts)


# --- fit once, apply per batch
#
# What the training samples teach (their plain transfer, the style fit, the polar mappings, the
# soft memberships and the blend shrinkage's cross-validation) depends on the training samples
# only, so a job that generates its shapes in memory-bounded batches fits once (``fit_method``)
# and applies per batch (``apply_method``); ``generate_shapes`` is the two in one call.

@dataclass
class FittedMethod:
    """The fit of one job: everything that depends only on the training samples.

    ``training`` the training names in order; ``transfer`` their plain
    transfer ``(K, n_t, 3)``; ``style`` the learned style (or None);
    ``mappings`` the polar mappings, inverse rest frames and soft memberships
    (or None for the transfer / styled methods); ``shrinkage`` the blend's
    per-vertex shrinkage ``(n_t,)`` and its global value (or None); ``free`` the
    locality's ``Mobility`` learned from the training shapes (or None).
    """

    options: MethodOptions
    solver: TransferSolver
    weights: object
    training: list
    transfer: np.ndarray
    style: FittedStyle | None = None
    mappings: FittedMappings | None = None
    shrinkage: tuple | None = None
    free: object = None
    #: ``Problem.memo`` of the fit, handed to every batch's problem (``apply_fitted``).
    memo: dict = field(default_factory=dict, repr=False, compare=False)


def fit_method(problem: Problem, transfer: np.ndarray, solver: TransferSolver, weights="auto",
               options: MethodOptions | None = None) -> FittedMethod:
    """Fit on the training rows of ``problem`` and ``transfer`` (k, n_t, 3); other rows are not read."""
    return _fit_models(_fitted_transfer(problem, transfer, solver, weights, options), problem, transfer)


def _fitted_transfer(problem: Problem, transfer: np.ndarray, solver: TransferSolver, weights,
                     options: MethodOptions | None) -> FittedMethod:
    """The ``FittedMethod`` of the training transfer alone (no models yet): all ``transfer_batch`` reads."""
    options = options or MethodOptions.default()
    train = problem.training_index
    problem.memo.setdefault("mesh", _mesh_key(problem))
    problem.memo.setdefault("artist", (list(problem.training_names), problem.artist))
    # All rows are training rows (``fit_training``): the array itself, which the mappings' similarity
    # also holds (28 MB less through the batches at 148k points); else a copy of the training rows.
    whole = list(train) == list(range(len(transfer)))
    return FittedMethod(options, solver, weights, list(problem.training_names),
                        transfer if whole else transfer[train], memo=problem.memo)


def _fit_models(fitted: FittedMethod, problem: Problem, transfer: np.ndarray) -> FittedMethod:
    """``fitted`` (``_fitted_transfer``'s) with its style, mappings and shrinkage fitted, in place: the
    fields ``transfer_batch`` reads are not written."""
    options, solver, weights = fitted.options, fitted.solver, fitted.weights
    if options.method == "transfer" or not problem.training_names:
        return fitted
    fitted.style = fit_style(problem, transfer, options, training_only=True)
    if options.method == "styled":
        return fitted
    fitted.mappings = fit_mappings(problem, transfer, fitted.style, solver, weights, options, training_only=True)
    if options.blend_shrink:
        fitted.shrinkage = _blend_shrinkage(problem, fitted.mappings, fitted.style, solver, options, transfer)
    return fitted


@small_pages()
def fit_training(target_points, target_triangles, source_points, source_triangles, training_source_offsets,
                 training_names: Sequence[str], training_offsets: Mapping[str, np.ndarray],
                 triangle_regions=None, region_names: Sequence[str] | None = None,
                 correspondence=None, vertex_correspondence=None, weights="auto",
                 options: MethodOptions | None = None, solver: TransferSolver | None = None,
                 source_triangle_regions=None,
                 transferred: Callable[[FittedMethod], None] | None = None) -> FittedMethod:
    """``fit_method`` from the training expressions alone (``generate_shapes``' arguments, k = K):
    their plain transfer (flips counted nowhere: the generated shapes count) and the fit.

    ``transferred(fitted)``: called once the training transfer is made, before the models are
    fitted, with the ``FittedMethod`` the fit then completes in place; ``transfer_batch`` may run
    on it from then on, on another thread (e.g. the batches' plain transfers beside the fit)."""
    options = options or MethodOptions.default()
    problem = make_problem(target_points, target_triangles, source_points, source_triangles,
                           training_source_offsets, training_names, training_offsets, triangle_regions,
                           region_names, correspondence, vertex_correspondence, source_triangle_regions)
    if solver is None:
        solver = TransferSolver(problem.target_points, problem.target_triangles)
    # A few expressions at a time (the flip repair holds gradients of all it repairs): the same
    # numbers, each expression is transferred on its own.
    transfer = np.empty((len(problem.names),) + problem.target_points.shape)
    for index in _batches(len(problem.names), solver.triangle_count):
        transfer[index], _ = plain_transfer(solver, problem.source_points, problem.source_triangles,
                                            problem.source_offsets[index], correspondence, vertex_correspondence,
                                            repair_flips=options.repair_flips,
                                            counted=np.zeros(len(index), dtype=bool))
    free = _mobility(problem, options, transfer)
    transfer = _localized(problem, transfer, options, free=free)
    fitted = _fitted_transfer(problem, transfer, solver, weights, options)
    fitted.free = free
    if transferred is not None:
        transferred(fitted)
    return _fit_models(fitted, problem, transfer)


@dataclass
class BatchTransfer:
    """A batch's plain transfer (``transfer_batch``): what ``apply_fitted`` computes before it reads the
    fit's models. ``rows`` ``(len(todo), n_t, 3)`` the generated expressions' localized transfer,
    ``guards`` the transfer's, ``locality_cache`` its problem's (``_locality_weights``, used again)."""

    names: list
    rows: np.ndarray
    guards: dict
    locality_cache: dict


def _batch_problem(fitted: FittedMethod, *arguments) -> Problem:
    """``make_problem`` of a batch of ``fitted``'s job, sharing the fit's mesh figures and artist stack."""
    problem = make_problem(*arguments)
    if problem.training_names != fitted.training:
        raise ValueError("the batch's training expressions differ from the fitted ones")
    if _same_mesh(problem, fitted.memo):
        problem.memo = fitted.memo
    names, artist = fitted.memo.get("artist", (None, None))
    if names == problem.training_names and np.array_equal(artist, problem.artist):
        problem.artist = artist       # the fit's array, not a copy per batch (28 MB at 148k points)
    return problem


def _transfer_rows(fitted: FittedMethod, problem: Problem) -> BatchTransfer:
    todo = problem.todo
    if not len(todo):
        guards = {"degenerate_source_triangles": int(degenerate_triangles(problem.source_points,
                                                                          problem.source_triangles).sum()),
                  "degenerate_target_triangles": int(fitted.solver.degenerate.sum())}
        return BatchTransfer(list(problem.names), np.empty((0,) + problem.target_points.shape), guards, {})
    rows, guards = plain_transfer(fitted.solver, problem.source_points, problem.source_triangles,
                                  problem.source_offsets[todo], problem.correspondence,
                                  problem.vertex_correspondence, repair_flips=fitted.options.repair_flips)
    rows = _localized(problem, rows, fitted.options, todo, fitted.free)
    return BatchTransfer(list(problem.names), rows, guards, problem.locality_cache)


@small_pages()
def transfer_batch(fitted: FittedMethod, target_points, target_triangles, source_points, source_triangles,
                   source_offsets, source_names: Sequence[str], training_offsets: Mapping[str, np.ndarray],
                   triangle_regions=None, region_names: Sequence[str] | None = None, correspondence=None,
                   vertex_correspondence=None, source_triangle_regions=None) -> BatchTransfer:
    """The first part of ``apply_fitted`` on the same arguments, its ``transferred``: the batch's plain
    transfer, which needs only the training transfer of ``fitted`` (not its models: it may run
    while they are fitted, see ``fit_training``'s ``transferred``)."""
    return _transfer_rows(fitted, _batch_problem(
        fitted, target_points, target_triangles, source_points, source_triangles, source_offsets, source_names,
        training_offsets, triangle_regions, region_names, correspondence, vertex_correspondence,
        source_triangle_regions))


@small_pages()
def apply_fitted(fitted: FittedMethod, target_points, target_triangles, source_points, source_triangles,
                 source_offsets, source_names: Sequence[str], training_offsets: Mapping[str, np.ndarray],
                 triangle_regions=None, region_names: Sequence[str] | None = None, correspondence=None,
                 vertex_correspondence=None, source_triangle_regions=None, contacts=None,
                 transferred: BatchTransfer | None = None) -> MethodResult:
    """``generate_shapes`` of a batch with the training work of ``fitted`` reused.

    ``source_names`` must hold the fitted training names (their rows of
    ``source_offsets`` are not transferred again); the result is that of
    ``generate_shapes`` on the same arguments: bit for bit with SuperLU, to the last
    bits with CHOLMOD, whose solution of a column depends on how many columns its solve
    has (the two solve the training shapes in other groups; each way is deterministic).
    ``transferred``: ``transfer_batch`` of the same arguments, made before (not again here).
    """
    problem = _batch_problem(fitted, target_points, target_triangles, source_points, source_triangles,
                             source_offsets, source_names, training_offsets, triangle_regions, region_names,
                             correspondence, vertex_correspondence, source_triangle_regions)
    if transferred is None:
        transferred = _transfer_rows(fitted, problem)
    elif transferred.names != problem.names:
        raise ValueError("the batch's transfer was made for other expressions")
    transfer = np.empty((len(problem.names),) + problem.target_points.shape)
    transfer[problem.training_index] = fitted.transfer
    transfer[problem.todo] = transferred.rows
    problem.locality_cache = transferred.locality_cache
    return apply_method(fitted, problem, transfer, transferred.guards, contacts)


def apply_method(fitted: FittedMethod, problem: Problem, transfer: np.ndarray, guards: dict,
                 contacts=None) -> MethodResult:
    """The generated shapes of ``problem`` (k expressions, its training rows those of ``fitted``);
    ``contacts`` as ``generate_shapes`` takes them."""
    options, solver = fitted.options, fitted.solver
    plain = options.method == "transfer" or not problem.training_names
    # The other methods set the offsets below: no (k, n_t, 3) copy of the transfer for them.
    result = MethodResult(problem.names, transfer.copy() if plain else None, transfer, {}, problem.training_names,
                          guards)
    if plain:
        result.offsets[problem.training_index] = problem.artist
        guards["invalid_mappings"] = 0
        apply_contacts(result, problem, options, contacts)
        _held(result, problem, options, fitted.free)
        return result
    style = fitted.style.applied(transfer, problem.training_index)
    model = None
    result.learned.update(style.info)
    if style.info:
        guards["style_alpha_global"] = style.info["alpha_global"]
    if options.method == "styled":
        result.offsets = style.base.copy()
        guards["invalid_mappings"] = 0
    else:
        model = fitted.mappings.with_expressions(problem, transfer, solver, fitted.weights, options)
        guards["invalid_mappings"] = int((~model.polar.valid).sum())
        result.offsets = apply_mappings(problem, model, style, solver, options, result, fitted.shrinkage,
                                        fitted.free)
        result.weights = {name: weights_as_mapping(model.region_weights[e], problem.region_names,
                                                   problem.training_names)
                          for e, name in enumerate(problem.names)}
    # The styled transfer is in the offsets now: the later steps do not read it.
    style = replace(style, base=None)
    result.offsets[problem.training_index] = problem.artist
    apply_confidence(result, problem, style, model, options)
    apply_guards(result, problem, options, style)
    apply_contacts(result, problem, options, contacts)
    if options.localize and len(problem.todo):   # the generated shapes stay local, after every step
        start = transfer[problem.todo] if options.localize_once else None
        result.offsets[problem.todo] = _localized(problem, result.offsets[problem.todo], options, problem.todo,
                                                  fitted.free, start)
    _held(result, problem, options, fitted.free)
    return result


def _mesh_key(problem: Problem) -> tuple:
    return problem.target_points, problem.target_triangles, problem.triangle_regions, list(problem.region_names)


def _same_mesh(problem: Problem, memo: dict) -> bool:
    """Whether ``problem`` has the target mesh and regions of the fit whose memo is ``memo``
    (the memo's figures then apply to it)."""
    if "mesh" not in memo:
        return False
    points, triangles, regions, names = memo["mesh"]
    return names == list(problem.region_names) and all(
        a.shape == b.shape and np.array_equal(a, b) for a, b in
        ((points, problem.target_points), (triangles, problem.target_triangles), (regions, problem.triangle_regions)))


def _mesh_figure(problem: Problem, key: str, make):
    """``make()``, a figure of the target mesh (and regions) alone, computed once per job:
    kept in ``problem.memo``, which every batch of a fitted job shares."""
    if key not in problem.memo:
        problem.memo[key] = make()
    return problem.memo[key]


def _rest_normals(problem: Problem) -> np.ndarray:
    """``(3, m)`` the target's rest triangle normals (``mesh.triangle_cross_components``), once per job."""
    return _mesh_figure(problem, "rest_normals",
                        lambda: triangle_cross_components(problem.target_points, problem.target_triangles))


def _localized(problem: Problem, offsets: np.ndarray, options: MethodOptions, rows=None,
               free=None, start=None, out=None) -> np.ndarray:
    """``offsets`` (of the expressions ``rows``, default all) made local (``locality.py``),
    pinned where the training shapes keep the target still (``free``: ``_mobility``'s).

    ``start`` (len(rows), n_t, 3): the localized transfer the offsets were made from; only
    the change from it is faded (``locality.localize``'s ``start``), by the pinned weight.
    ``out``: the array to write (``offsets`` itself: in place, a few shapes at a time, no
    (k, n_t, 3) array of fresh pages); the pinned pass only, else a new array is returned.
    """
    if not options.localize:
        return offsets
    rows = np.arange(len(problem.names)) if rows is None else np.asarray(rows)
    if not len(rows):
        return offsets
    carried, support, factor = _locality(problem, rows, free)
    if free is None:
        return localize(offsets, support, carried, start=start)
    rest_normals = _rest_normals(problem)
    out = np.empty(np.shape(offsets)) if out is None else out

    # A few shapes at a time (on the thread pool): every step is per shape, so the numbers are
    # those of the whole stack, and the temporaries stay a few MB instead of (k, n, 3) arrays of
    # fresh pages (53 shapes at 148k points: 189 MB each).
    def chunk(first):
        s = slice(first, first + _LOCAL_CHUNK)
        begun = None if start is None else start[s]
        local = localize(offsets[s], support[s], carried[s], start=begun)
        if start is None:
            pinned = localize(offsets[s] * factor[s], support[s], carried[s] * factor[s])
        else:   # start is pinned already: the change fades by the pin too, the carried motion as the first pass's
            pinned = localize(offsets[s], support[s] * factor[s, ..., 0], carried[s] * factor[s], start=begun)
        # The pin never folds what the shape did not fold without it (on ICT -> MakeHuman with the
        # blinks held out, the pin's edge beside the closing lids folded 5 triangles per blink).
        folding = _folds_more(problem.target_points, problem.target_triangles, local, pinned, rest_normals)
        pinned[folding] = local[folding]
        out[s] = pinned
    map_threads(chunk, range(0, len(rows), _LOCAL_CHUNK))
    return out


#: Shapes made local at a time (``_localized``).
_LOCAL_CHUNK = 4


def _locality(problem: Problem, rows: np.ndarray, free=None):
    """The locality's inputs for the expressions ``rows``: their carried source offsets ``(b, n_t, 3)``
    and ``_locality_weights``."""
    carried = carried_offsets(problem.source_offsets[rows], problem.vertex_correspondence)
    return (carried, *_locality_weights(problem, rows, free, carried))


def _locality_weights(problem: Problem, rows: np.ndarray, free=None, carried=None):
    """Support weights ``(b, n_t)`` (``locality.support_weights``) and pinned factors ``(b, n_t, 1)``
    (None without ``free``) of the expressions ``rows``. Figures of the source's rows only, computed
    once per job and rows (``_localized`` makes the same rows local twice; ``apply_mappings`` reads
    their support); the carried offsets, quick to carry again, are not kept through a batch
    (``carried``: those of ``rows`` when the caller has them, else carried here if needed)."""
    key = (rows.tobytes(), id(free))
    if key not in problem.locality_cache:
        if carried is None:
            carried = carried_offsets(problem.source_offsets[rows], problem.vertex_correspondence)
        motion = vector_lengths(carried)
        factor = None if free is None else free.weights(motion)[..., None]
        problem.locality_cache = {key: (support_weights(problem.target_points, motion), factor, free)}
    support, factor, _ = problem.locality_cache[key]
    return support, factor


def _held(result: MethodResult, problem: Problem, options: MethodOptions, free) -> None:
    """The generated shapes' ``rest`` points keep only the share of their motion the artist's
    training shapes kept there (``locality.rest_hold``), where their transfer moves them no more
    than the training shapes' transfers did (fading out by twice that: the evidence covers no
    more, ``Mobility.held``), in place, last step; a shape the hold would fold more than it is
    folded keeps its motion."""
    todo = problem.todo
    if not options.localize or free is None or free.hold is None or not len(todo):
        return
    rest_normals = _rest_normals(problem)

    # A few shapes at a time on the thread pool, as ``_localized`` (every step is per shape: the
    # same numbers as on the whole stack, without (k, n, 3) temporaries of fresh pages: 160 MB
    # each for 45 shapes at 148k points).
    def chunk(first):
        rows = todo[first:first + _LOCAL_CHUNK]
        offsets = result.offsets[rows]
        held = offsets * free.held(vector_lengths(result.transfer[rows]))[..., None]
        folding = _folds_more(problem.target_points, problem.target_triangles, offsets, held, rest_normals)
        held[folding] = offsets[folding]
        result.offsets[rows] = held
        return int(np.sum(~folding))
    result.guards["rest_held_shapes"] = sum(map_threads(chunk, range(0, len(todo), _LOCAL_CHUNK)))


def _folds_more(points: np.ndarray, triangles: np.ndarray, before: np.ndarray, after: np.ndarray,
                rest_normals: np.ndarray | None = None) -> np.ndarray:
    """``(k,) bool``: shapes whose offsets ``after`` fold more triangles than ``before`` (both (k, n, 3));
    ``rest_normals`` (3, m): ``triangle_cross_components(points, triangles)`` if the caller has it.

    Counted per shape on the triangles with a corner where the two differ: elsewhere both fold
    alike, so the comparison is that of ``metrics.flipped_triangles`` on the whole mesh (the
    same arithmetic, in the same order) at a fraction of its cost."""
    k, n = before.shape[:2]
    tri = np.asarray(triangles, dtype=np.int64)
    # Per component and per corner rather than any() over the short last axes (numpy reduces
    # those slowly: 0.75 s of these tests at 148k points for the same booleans).
    moved = (before[..., 0] != after[..., 0]) | (before[..., 1] != after[..., 1])
    moved |= before[..., 2] != after[..., 2]                                         # (k, n)
    changed = touching_triangles(moved, tri)                                          # (k, m)
    shape, face = np.nonzero(changed)                                                # changed (shape, triangle)
    if not len(shape):
        return np.zeros(k, dtype=bool)
    rest_all = triangle_cross_components(points, tri) if rest_normals is None else rest_normals   # (3, m)
    before_rows, after_rows = before.reshape(k * n, 3), after.reshape(k * n, 3)
    change = np.zeros(k)                      # sums of -1, 0, 1: exact
    for start in range(0, len(shape), _FOLD_PAIRS):       # bounded temporaries: (pairs, 3, 3) each
        s, f = shape[start:start + _FOLD_PAIRS], face[start:start + _FOLD_PAIRS]
        rest = rest_all[:, f]                                                        # (3, p)
        live = np.any(rest != 0, axis=0)
        corners, flat = points[tri[f]], s[:, None] * n + tri[f]                      # (p, 3, 3), (p, 3)

        def folded(rows):
            # metrics.flipped_triangles: corners of points + offsets, edges from the first, cross, dot.
            c = np.moveaxis(corners + rows[flat], -1, 0)                             # (3, p, 3)
            deformed = cross_components(c[:, :, 1] - c[:, :, 0], c[:, :, 2] - c[:, :, 0])
            return ((deformed[0] * rest[0] + deformed[1] * rest[1] + deformed[2] * rest[2]) < 0) & live

        change += np.bincount(s, folded(after_rows).astype(np.int64) - folded(before_rows), minlength=k)
    return change > 0


#: ``_folds_more`` checks this many (shape, triangle) pairs at a time (about 19 MB per temporary).
_FOLD_PAIRS = 1 << 18


def _mobility(problem: Problem, options: MethodOptions, transfer: np.ndarray | None = None):
    """``locality.mobility`` from the training shapes: their source's motion carried to the
    target and the artist's (None: nothing pinned); with ``transfer`` (k, n_t, 3) also the
    ``rest`` region's hold (``locality.rest_hold``)."""
    if not options.localize or not problem.training_names:
        return None
    train = problem.training_index
    carried = carried_offsets(problem.source_offsets[train], problem.vertex_correspondence)
    free = mobility(problem.target_points, carried, problem.artist)
    if transfer is None or "rest" not in problem.region_names:
        return free
    # Every corner of a rest triangle, its seam with the face included: on ICT -> MakeHuman
    # the error sits on the neck points next to the jaw (points only rest triangles touch:
    # rest-region error 0.056 -> 0.052 mm; every corner: 0.027 mm).
    n = len(problem.target_points)
    rest = np.zeros(n, dtype=bool)
    rest[problem.target_triangles[problem.triangle_regions == problem.region_names.index("rest")].ravel()] = True
    hold = rest_hold(problem.target_points, transfer[train], problem.artist, rest)
    if hold is None:
        return free
    reach = vector_lengths(transfer[train]).max(axis=0)
    if free is None:
        return Mobility(np.zeros(n), np.zeros(n), hold, reach)
    return Mobility(free.pin, free.reach, hold, reach)


@dataclass
class FittedStyle:
    """The learned style's effect: ``base`` (k, n_t, 3) the styled transfer of every
    expression, ``loo_base`` (K, n_t, 3) each training sample's styled transfer fitted
    without it (the plain transfer when no style), ``info`` what was learned.

    With ``style="auto"``: ``folds`` (index arrays into the training samples)
    are the cross-validation's groups of similar shapes, left out together by the
    blend's cross-validation too; ``consistent`` (n_t,) in [0, 1] is where the style
    stage found a consistent style (None: everywhere), which is where the blend may
    act; ``learned`` the ``style.LearnedStyle``; ``blend_gain`` the blend's per-sample
    regional gains and residuals (``confidence.predicted_ratio``)."""

    base: np.ndarray
    loo_base: np.ndarray
    info: dict
    model: object = None
    folds: list = None
    consistent: np.ndarray | None = None
    learned: object = None
    blend_gain: tuple | None = None
    #: Figures of the fit computed once and shared by every ``applied`` copy (``fold_precision``,
    #: the target's ``laplacian``).
    memo: dict = field(default_factory=dict, repr=False, compare=False)

    def applied(self, transfer: np.ndarray, training_rows=None) -> FittedStyle:
        """The same style on the expressions of ``transfer`` (k, n_t, 3).

        ``training_rows`` (K,): the rows of ``transfer`` that are the fitted training samples
        when ``base`` holds their styled transfer (``fit_style(training_only=True)``): those
        rows are taken from ``base`` instead of being styled again in every batch (the style
        acts on each row alone: the same numbers).
        """
        if self.model is None:
            base = transfer
        elif training_rows is None or len(training_rows) != len(self.base):
            base = self.model.apply(transfer)
        else:
            others = np.setdiff1d(np.arange(len(transfer)), training_rows)
            base = np.empty_like(transfer)
            base[training_rows] = self.base
            if len(others):
                base[others] = self.model.apply(transfer[others])
        return FittedStyle(base, self.loo_base, self.info, self.model, self.folds, self.consistent, self.learned,
                           self.blend_gain, self.memo)


def fit_style(problem: Problem, transfer: np.ndarray, options: MethodOptions,
              training_only: bool = False) -> FittedStyle:
    """Learned style field (beyond the paper): the plain transfer moved toward the character's style.

    ``training_only``: ``base`` holds the training rows only (``applied`` gives the others).
    """
    train = problem.training_index
    if options.style == "none":
        return FittedStyle(transfer[train] if training_only else transfer, transfer[train], {})
    if options.style == "auto":
        return _fit_auto_style(problem, transfer, options, training_only)
    per_region = options.style_options.per_region
    groups = _vertex_regions(problem) if per_region else None
    fitted, info = fit_shrunk_style(transfer[train], problem.artist, problem.target_triangles,
                                    groups, model=options.style, **options.style_options.fit_arguments())
    learned = {"alpha_global": info["alpha_global"],
               "alpha_regions": dict(zip(problem.region_names, info["alpha_groups"])) if per_region else {}}
    return FittedStyle(fitted.apply(transfer[train] if training_only else transfer), info["loo"], learned, fitted)


def _fit_auto_style(problem: Problem, transfer: np.ndarray, options: MethodOptions,
                    training_only: bool = False) -> FittedStyle:
    """``style="auto"``: a model per region chosen by grouped, scale-free cross-validation (``style.learn_style``)."""
    n = len(problem.target_points)
    train = problem.training_index
    groups = _vertex_regions(problem)
    laplacian = vertex_laplacian(problem.target_triangles, n)
    symmetry = find_symmetry(problem.target_points, problem.target_triangles) if options.mirror \
        else no_symmetry(n)
    # Dense meshes: the fields are fitted on a coarse proxy and lifted back (``proxy.py``).
    proxy = build_proxy(laplacian) if options.style_proxy and wants_proxy(n) else None
    learned = learn_style(transfer[train], problem.artist, laplacian, groups, symmetry, proxy=proxy)
    consistent = np.clip(learned.strength.sum(axis=0), 0.0, 1.0) > 0
    consistent = np.clip(smooth_vertex_field(consistent.astype(np.float64), laplacian, 3), 0.0, 1.0)
    names = problem.region_names
    info = {"alpha_global": float(np.mean(learned.alpha_groups)) if len(learned.alpha_groups) else 0.0,
            "alpha_regions": {names[g]: float(a) for g, a in enumerate(learned.alpha_groups) if g < len(names)},
            "style_models": {names[g]: (learned.candidates[c].label if c >= 0 else "transfer")
                             for g, c in enumerate(learned.choice) if g < len(names)},
            "folds": [[problem.training_names[j] for j in fold] for fold in learned.folds],
            "mirror_paired": symmetry.paired_fraction}
    base = learned.apply(transfer[train] if training_only else transfer)
    return FittedStyle(base, learned.loo, info, learned, learned.folds, consistent, learned,
                       memo={"laplacian": laplacian})   # the blend's shrinkage smooths with it too


@dataclass
class FittedMappings:
    """What the training samples teach the blend: their polar mappings, the automatic
    weights' similarity data, the ``(k, R, K)`` region weights of every expression and
    the target's inverse rest frames (by component)."""

    polar: PolarMappings
    similarity: tuple
    region_weights: np.ndarray
    inverse: np.ndarray
    soft: np.ndarray | None

    def gradients_of(self, problem: Problem, offsets: np.ndarray) -> np.ndarray:
        """Target gradients ``(b, 3, 3, m)`` of ``offsets`` (b, n_t, 3)."""
        return gradient_components(self.inverse, problem.target_points[None] + offsets, problem.target_triangles)

    def with_expressions(self, problem: Problem, transfer: np.ndarray, solver: TransferSolver, weights,
                         options: MethodOptions) -> FittedMappings:
        """The same mappings with the similarity and region weights of ``problem``'s expressions."""
        if isinstance(weights, Mapping):   # authored weights of shapes in other batches are not this one's
            weights = {name: w for name, w in weights.items() if name in set(problem.names)}
        similarity = _similarity(options.weight_model, transfer, lambda offsets: self.gradients_of(problem, offsets),
                                 problem.source_offsets, problem.source_triangles,
                                 problem.source_triangle_regions, problem.correspondence, solver)
        region_weights = _region_weights(weights, transfer, problem.training_index, problem.names,
                                         problem.training_names, problem.region_names, problem.target_triangles,
                                         problem.triangle_regions, len(problem.target_points),
                                         similarity=similarity, bound=options.weight_bound,
                                         membership=_region_membership(problem))
        return FittedMappings(self.polar, similarity, region_weights, self.inverse, self.soft)


def fit_mappings(problem: Problem, transfer: np.ndarray, style: FittedStyle, solver: TransferSolver,
                 weights, options: MethodOptions, training_only: bool = False) -> FittedMappings:
    """Mappings G^M = T^M (S^M)^-1 relative to the styled transfer, and the region weights (METHOD.md 3-4).

    ``training_only``: ``style.base`` holds the training rows only and the
    region weights are left for ``FittedMappings.with_expressions``.
    """
    inverse = inverse_frames(problem.target_points, problem.target_triangles, solver.degenerate)

    def gradients_of(offsets):
        return gradient_components(inverse, problem.target_points[None] + offsets, problem.target_triangles)

    styled_training = style.base if training_only else style.base[problem.training_index]
    # One training sample at a time, its mappings and polar parts in blocks of triangles
    # (``PolarMappings.fill_sample``): all K at once peaked at +1.2 GB on the 295k-triangle face
    # (every step is per sample and triangle: the same numbers).
    k, m = len(problem.artist), len(problem.target_triangles)
    # Filled sample by sample (not a list of parts and their concatenation: 190 MB less at 295k triangles).
    # Stored in single precision (``mappings.BLEND_DTYPE``): the blend, most of a batch's arithmetic,
    # computes in it.
    part = BLEND_DTYPE
    polar = PolarMappings(np.empty((k, 3, m), part), np.empty((k, m), part), np.empty((k, 6, m), part),
                          np.empty((k, m), dtype=bool))
    for j in range(k):
        # Degenerate triangles are outside the energy anyway: valid whatever their mapping.
        polar.fill_sample(j, gradients_of(problem.artist[j:j + 1])[0], gradients_of(styled_training[j:j + 1])[0],
                          always_valid=solver.degenerate)
    soft = soft_region_weights(problem.target_triangles, problem.triangle_regions, len(problem.region_names),
                               options.soft_rings) if options.soft_rings > 0 else None
    model = FittedMappings(polar, None, None, inverse, soft)
    model.similarity = _similarity(options.weight_model, transfer, gradients_of, problem.source_offsets,
                                   problem.source_triangles, problem.source_triangle_regions,
                                   problem.correspondence, solver)
    if not training_only:
        model.region_weights = _region_weights(weights, transfer, problem.training_index, problem.names,
                                               problem.training_names, problem.region_names,
                                               problem.target_triangles, problem.triangle_regions,
                                               len(problem.target_points), similarity=model.similarity,
                                               bound=options.weight_bound)
    return model


def apply_mappings(problem: Problem, model: FittedMappings, style: FittedStyle, solver: TransferSolver,
                   options: MethodOptions, result: MethodResult, shrinkage=None, free=None) -> np.ndarray:
    """Blend the mappings per expression, solve with G S^E, shrink by cross-validation (METHOD.md 4-5).

    ``shrinkage``: the blend shrinkage ``(beta, beta_global)`` already cross-validated
    (``fit_method``); computed here when None and ``options.blend_shrink``.
    ``free``: the locality's ``Mobility`` (``_localized``'s), whose support weights the
    blend on dense meshes reads (``_blends_on_support``).

    Returns the ``(k, n_t, 3)`` offsets (training rows still the styled transfer).
    """
    base, todo = style.base, problem.todo
    result.guards["non_finite_shapes"] = 0
    if not len(todo):
        return base.copy()
    triangles = problem.target_triangles
    solved = np.empty((len(todo),) + base.shape[1:])
    support = _locality_weights(problem, todo, free)[0] if _blends_on_support(problem, options) else None

    def blend_batch(batch):
        """G(E) S^E of the expressions ``todo[batch]``, one per thread, ``(b, 3, 3, m)``."""
        grads = np.empty((len(batch), 3, 3, len(triangles)))

        def blend(i):
            e = todo[batch[i]]
            # The styled base's gradients become G @ them in place: no second (3, 3, m) copy.
            mapped_gradients = grads[i]
            mapped_gradients[...] = model.gradients_of(problem, base[e][None])[0]
            weights = _triangle_weights(model.region_weights[e], model.soft, problem.triangle_regions)
            if support is not None:     # weight 0: the triangle keeps the styled base's gradient, without work
                weights[~touching_triangles(support[batch[i]] > 0, triangles)] = 0.0
            model.polar.blend_components(weights, options.rotation_blend, right=mapped_gradients,
                                         out=mapped_gradients)
        map_threads(blend, range(len(batch)))
        return grads

    # Solved in the groups a job alone would blend at once (``share=1``), blended a few at a time
    # (``step``: their gradients within the memory budget, a share of it beside other batches)
    # into right-hand sides, which are small. CHOLMOD's solution of a column depends on how many
    # columns its call has (on OpenBLAS, by a few ulps), so groups sized by the memory share
    # made a batch's bits depend on whether it ran beside another (one generate against a batch
    # worker's single thread). Groups of that size (not all the batch's expressions at once)
    # keep the next group's blend beside this one's solve.
    groups = _batches(len(todo), len(triangles), share=1)
    step = len(_batches(len(todo), len(triangles))[0])
    rhs_buffer = np.empty(solver.rhs_buffer_size)

    def blend_group(group):
        """Right-hand sides ``(b, 3, n_free)`` and anchor weights ``(b, n_t)`` of ``todo[group]``."""
        # Translation: where the mapped field rests the shape agrees with the styled
        # transfer; a component with no resting vertex keeps its mean offset.
        return _stepped_right_hand_sides(solver, group, step, blend_batch,
                                         lambda grads, index: solver.resting_components(grads), rhs_buffer)

    def solve_group(group, prepared):
        rhs, anchors = prepared
        solved[group] = solver.solve_right_hand_sides(rhs, reference_offsets=base[todo[group]],
                                                      anchor_weights=anchors)
    # The next group is blended while this one is solved.
    pipelined(blend_group, solve_group, groups)
    rhs_buffer = None
    start = base[todo]
    bad = ~np.all(np.isfinite(solved), axis=(1, 2))
    solved[bad] = start[bad]
    result.guards["non_finite_shapes"] = int(bad.sum())
    if options.blend_shrink:
        beta, beta_global = shrinkage if shrinkage is not None else \
            _blend_shrinkage(problem, model, style, solver, options, result.transfer)
        # start + beta (solved - start), in place: the same operations in the same order.
        np.subtract(solved, start, out=solved)
        np.multiply(beta[None, :, None], solved, out=solved)
        np.add(start, solved, out=solved)
        result.learned["blend_beta_global"] = beta_global
        result.guards["blend_beta_global"] = beta_global
    del start
    if not np.shares_memory(base, result.transfer):
        # The styled base is the style's own array, which the caller drops after this: the solved
        # rows go into it (a new (k, n_t, 3) array was 42 MB more of each batch's peak at 148k points).
        base[todo] = solved
        return base
    # Made after the solves, so that it is not alive beside their gradients.
    mapped = np.empty_like(base)
    mapped[problem.training_index] = base[problem.training_index]
    mapped[todo] = solved
    return mapped


def _blends_on_support(problem: Problem, options: MethodOptions) -> bool:
    """Whether ``apply_mappings`` blends each expression's mappings only on the triangles with a corner
    in its locality support (``options.support_blend``, dense meshes: ``proxy.wants_proxy``).

    Why: beyond the support ``_localized`` overwrites the generated shape with the localized
    transfer anyway, and at 148k points the support covers 12-81% of the points (44.5% on
    average); the blend was about a quarter of each batch's CPU there (one shape's blend
    0.18 -> 0.06-0.08 s where its support touches 15-21% of the triangles). The mappings beyond
    it still reached the support through the global solve: there they are the styled base's
    own gradients instead (the blend's identity). No margin beyond the support (it already
    reaches ``locality.FALLOFF`` past the moving points). Checked on ICT -> ict_stylized
    subdivided to 37k and 148k points, 45 held-out shapes (benchmarks/bench_support_blend.py):
    error / transfer 0.5131 -> 0.5116 and 0.4798 -> 0.4768, cosine, shapes 10% worse and flips
    unchanged; confirmed on makehuman_head -> makehuman_stiff / makehuman_stylized subdivided
    to 68k points (0.5166 -> 0.5152 and 0.6509 -> 0.6518, cosine, shapes 10% worse and flips
    unchanged). Below ``proxy.MIN_POINTS`` every result is unchanged.
    """
    return options.support_blend and options.localize and wants_proxy(len(problem.target_points))


def _triangle_weights(region_weights: np.ndarray, soft, triangle_regions: np.ndarray) -> np.ndarray:
    """``(..., R, K)`` region weights per triangle, ``(..., m, K)``: through the soft memberships, or hard regions."""
    if soft is not None:
        return per_triangle_soft(region_weights, soft)
    return per_triangle(region_weights, triangle_regions)


def _stepped_right_hand_sides(solver: TransferSolver, group: np.ndarray, step: int, gradients, anchors,
                              buffer: np.ndarray) -> tuple:
    """Right-hand sides ``(b, 3, n_free)`` and anchor weights ``(b, n_t)`` of the expressions
    ``group`` (b,), their gradients ``gradients(index) -> (b', 3, 3, m)`` made ``step`` at a time
    and dropped once used; ``anchors(gradients, index) -> (b', n_t)``; ``buffer`` the solver's
    right-hand-side scratch (``TransferSolver.rhs_buffer_size``)."""
    parts = []
    for first in range(0, len(group), step):
        index = group[first:first + step]
        grads = gradients(index)
        parts.append((solver.right_hand_sides(grads, buffer), anchors(grads, index)))
        del grads
    if len(parts) == 1:
        return parts[0]
    return np.concatenate([b for b, _ in parts]), np.concatenate([w for _, w in parts])


def _batches(count: int, triangles: int = 0, share: int | None = None) -> list:
    """Index arrays of consecutive expressions covering ``range(count)``: ``_EXPRESSION_CHUNK``, fewer
    on big meshes so that a chunk's gradients stay within ``_CHUNK_BYTES`` (two chunks are alive at
    once: one solved while the next is built), and a ``share`` of that (default
    ``parallel.side_by_side``: beside other batches of the job). Every expression is built on its
    own; solves are grouped by chunks of ``share=1`` (CHOLMOD's bits depend on a call's columns)."""
    share = side_by_side() if share is None else share
    size = int(np.clip(_CHUNK_BYTES // share // max(1, 72 * triangles), 1, _EXPRESSION_CHUNK))
    return [np.arange(start, min(start + size, count)) for start in range(0, count, size)]


def _vertex_regions(problem: Problem) -> np.ndarray:
    """``(n_t,)`` each target vertex's region (``style.vertex_regions``), once per job."""
    return _mesh_figure(problem, "vertex_regions", lambda: vertex_regions(
        problem.target_triangles, problem.triangle_regions, len(problem.target_points)))


def _region_membership(problem: Problem):
    """``weights.region_vertex_membership`` of the target's regions, once per job."""
    return _mesh_figure(problem, "region_membership", lambda: region_vertex_membership(
        problem.target_triangles, problem.triangle_regions, len(problem.region_names), len(problem.target_points)))


def apply_confidence(result: MethodResult, problem: Problem, style: FittedStyle, model, options: MethodOptions):
    """Per generated shape, the cross-validated prediction of its error against transfer, in place;
    shapes predicted worse than transfer fall back toward it (``confidence.kept_fraction``)."""
    learned = style.learned
    todo = problem.todo
    if learned is None or not len(todo):
        return
    groups = _vertex_regions(problem)
    count = learned.fold_gain.shape[1]
    shares = regional_shares(result.transfer[todo], groups, count)
    k_train = len(problem.training_index)
    similarity = model.region_weights[todo][:, :count] if model is not None else np.zeros((len(todo), count, k_train))
    blend_gain = style.blend_gain
    explained = None
    if model is not None:   # how much of each shape's transferred motion the region weights' fit explains
        membership = _region_membership(problem)
        explained = explained_fraction(result.transfer[todo], result.transfer[problem.training_index], membership,
                                       model.region_weights[todo])[:, :count]
    ratios = predicted_ratio(shares, similarity, [(learned.fold_gain, learned.fold_residual), blend_gain], explained)
    tags = confidence_labels(ratios, coverage(shares, similarity, explained))
    kept = kept_fraction(ratios) if options.confidence_fallback else np.ones(len(todo))
    fallback = 0
    for i, e in enumerate(todo):
        back = bool(kept[i] < 1.0)
        if back:
            result.offsets[e] = result.transfer[e] + kept[i] * (result.offsets[e] - result.transfer[e])
            fallback += 1
        result.confidence[problem.names[e]] = {"predicted_ratio": float(ratios[i]), "label": tags[i],
                                               "fallback": back, "kept": float(kept[i])}
    result.guards["confidence_fallbacks"] = fallback


def apply_guards(result: MethodResult, problem: Problem, options: MethodOptions, style: FittedStyle | None = None):
    """Per-shape change gate and flip guard on the generated (non-training) shapes, in place.

    Across topologies the plain transfer is fold-free (``repair_flips``) and the
    source's folds have no counterpart, so the guard runs until the mapped shape
    folds nothing the transfer does not (``ACROSS_TOPOLOGY_FLIP_ITERATIONS``);
    on the same topology a couple of rounds, since there the artist's own
    shapes fold more than their transfer where lips press together.

    With ``style="auto"`` on the same mesh the training shapes decide whether
    the shape may fold where its source folds (``guards.accepted_folds``): if the
    style's leave-one-out predictions fold mostly where the artist folds too
    (``guards.learned_fold_precision``), the source's folds are the character's.
    """
    todo = problem.todo
    if not len(todo):
        return
    offsets, transfer = result.offsets[todo], result.transfer[todo]
    if options.change_floor > 0:
        offsets, factors = change_gate(offsets, transfer, options.change_floor)
        result.guards["gated_shapes"] = int(np.sum(factors < 1.0))
        result.change_kept = dict(zip([result.names[e] for e in todo], factors.tolist()))
    if options.guard_flips:
        # The learned per-region fields (style="auto") fold lip margins the gain did not:
        # they get the guard's full rounds on the same topology too.
        # Finer steps, so that less style is given up, and what those rounds leave folded
        # gets wider, gentler fallbacks (``widen``).
        full = problem.across_topologies or options.style == "auto"
        rounds = ACROSS_TOPOLOGY_FLIP_ITERATIONS if full else DEFAULT_FLIP_ITERATIONS
        accepted = None
        if options.style == "auto" and not problem.across_topologies and style is not None \
                and len(style.loo_base) == len(problem.training_index):
            train = problem.training_index
            if "fold_precision" not in style.memo:      # training inputs only: the same in every batch
                style.memo["fold_precision"] = learned_fold_precision(
                    problem.target_points, problem.target_triangles, style.loo_base, result.transfer[train],
                    problem.artist)
            precision = style.memo["fold_precision"]
            # The source's folds are looked for only when they would be accepted (none are otherwise).
            accepted = accepted_folds(precision, folded_triangles(problem.source_points, problem.source_triangles,
                                                                  problem.source_offsets[todo])) \
                if accepts_source_folds(precision) else None
            result.guards["learned_fold_precision"] = precision if np.isfinite(precision) else -1.0
            result.guards["source_folds_accepted"] = 0 if accepted is None else int(accepted.sum())
        adjacency = _mesh_figure(problem, "vertex_adjacency", lambda: vertex_adjacency(
            problem.target_triangles, len(problem.target_points)))
        offsets, before, after = flip_guard(problem.target_points, problem.target_triangles, offsets, transfer,
                                            iterations=rounds, widen=DEFAULT_WIDEN_ROUNDS if full else 0,
                                            steps=FINE_STEPS if full else STEPS, accepted=accepted,
                                            adjacency=adjacency, rest_normals=_rest_normals(problem))
        result.guards["flips_before_guard"] = int(before.sum())
        result.guards["flips_after_guard"] = int(after.sum())
    result.offsets[todo] = offsets


# ----------------------------------------------------------------------------- contacts

def apply_contacts(result: MethodResult, problem: Problem, options: MethodOptions, contacts=None):
    """The source's lid and lip contacts carried over to the generated shapes, in place (last step).

    Soft positional constraints are added to the final solve where the source
    closes (``contacts.ContactSolver``); training shapes are never changed, and
    correctives are closed on top of their (trained) base shape.
    """
    if not options.contacts or not len(problem.todo):
        return
    if not problem.across_topologies:
        # Same topology: the transfer carries the source's gradients, hence its contacts, by
        # construction (self-transfer is exact). Measured on the three same-mesh pairs
        # (benchmarks/bench_contacts.py), constraints there only pulled the target's own style
        # (stylized lips press further than the source's) back: RMS up to 4.6x worse.
        result.contacts["_off"] = contact_module.SAME_TOPOLOGY_CONTACTS
        result.guards["contact_shapes"] = 0
        return
    if contacts is None:
        contacts = contact_module.contact_pair(problem.source_points, problem.source_triangles,
                                               problem.target_points, problem.target_triangles,
                                               same_topology=not problem.across_topologies)
    source, target = contacts
    missing = {side: dict(c.problems) for side, c in (("source", source), ("target", target)) if c.problems}
    if missing:
        result.contacts["_missing"] = missing
    if not (set(source.features) & set(target.features)):
        result.guards["contact_shapes"] = 0
        return
    solver = contact_module.ContactSolver(problem.target_points, problem.target_triangles)
    todo = problem.todo
    before = result.offsets[todo].copy()
    report, folded_total = {}, 0
    for _ in range(CONTACT_ROUNDS if options.guard_flips else 1):
        step = contact_module.carry_contacts(problem.names, result.offsets, todo, problem.source_points,
                                             problem.source_offsets, problem.target_points, source, target, solver,
                                             result.transfer)
        for shape, entry in step.items():   # first round's "before", last round's "after", any round's samples
            for feature, v in entry.items():
                kept = report.setdefault(shape, {}).setdefault(feature, dict(v))
                kept["after"], kept["samples"] = v["after"], max(kept["samples"], v["samples"])
        if not options.guard_flips or not any(v["samples"] for e in step.values() for v in e.values()):
            break
        # The constraints fold nothing the shape did not fold before them: where they do (a
        # corrective that seals on its base crosses the lips alone, e.g. mouthClose), the flip
        # guard blends back toward the shape before the constraints, locally; the next round
        # closes again what that reopened.
        guarded, folded, _ = flip_guard(problem.target_points, problem.target_triangles, result.offsets[todo],
                                        before, iterations=ACROSS_TOPOLOGY_FLIP_ITERATIONS)
        result.offsets[todo] = guarded
        folded_total += int(folded.sum())
    result.contacts.update(report)
    result.guards["contact_shapes"] = sum(any(v["samples"] for v in entry.values()) for entry in report.values())
    result.guards["contact_flips_guarded"] = folded_total


def _blend_shrinkage(problem: Problem, model: FittedMappings, style: FittedStyle, solver: TransferSolver,
                     options: MethodOptions, transfer: np.ndarray):
    """Per-vertex shrinkage of the blend by leave-one-training-sample-out cross-validation.

    Each training sample j is predicted by blending the OTHER samples' mappings
    (automatic weights over them) on top of j's left-out base (the styled
    transfer fitted without j, or the plain transfer); the change it makes is
    scored against the artist's sample per region. Returns the per-vertex
    shrinkage ``(n_t,)`` in [0, 1] and its global value.

    With ``style="auto"`` (``style.folds`` set) the samples of j's fold (similar
    shapes, e.g. mouthFunnel / mouthPucker) are left out with it, each sample is
    scored scale-free and every region gets its own shrinkage (no pooling,
    ``style.regional_shrinkage``), and the blend acts only where the style
    stage found a consistent style (``style.consistent``). With
    ``options.blend_scores`` ``"acting"`` (the default) or ``"gradients"`` those
    regional scores are of the blended gradients (``_gradient_scores``), credited
    to the regions whose weights act on each triangle (``_acting_shares``,
    ``_acting_shrinkage``) or per hard triangle region; the solved offsets'
    scores still give the confidence its regional gains.
    """
    points, triangles, triangle_regions = problem.target_points, problem.target_triangles, problem.triangle_regions
    training_index, artist, loo_base = problem.training_index, problem.artist, style.loo_base
    polar, soft = model.polar, model.soft
    region_count = len(problem.region_names)
    vertex_groups = _vertex_regions(problem)
    k = len(training_index)
    count = int(vertex_groups.max()) + 1
    grouped = style.folds is not None
    fold_of = np.arange(k)
    if grouped:
        for f, members in enumerate(style.folds):
            fold_of[members] = f
    num, den = np.zeros((k, count)), np.zeros((k, count))
    fold_num, fold_scale = np.zeros(k), np.zeros(k)
    # The same scores per triangle region, of the gradients (``_gradient_scores``).
    by_gradients = grouped and options.blend_scores in ("gradients", "acting")
    acting = by_gradients and options.blend_scores == "acting" and soft is not None
    grad_num, grad_den, grad_scale = np.zeros((k, count)), np.zeros((k, count)), np.zeros(k)
    if k >= 2 and len(np.unique(fold_of)) >= 2:
        # The same for every fold (the automatic weights' regions).
        membership = _region_membership(problem) if model.similarity[0] in ("offsets", "offsets-r2") else None

        def blend_fold(j):
            """Gradients ``(1, 3, 3, m)`` predicting sample j from the others' mappings, j's left-out base's
            gradients ``(3, 3, m)`` and the ``_acting_shares`` (None unless ``acting``)."""
            # One sample's gradients per fold, dropped once it is scored: the same numbers as all K
            # at once, whose two (K, 3, 3, m) stacks (with the artist's) were 340 MB of the fit's
            # peak at 295k triangles.
            loo_j = model.gradients_of(problem, loo_base[j:j + 1])[0]
            others = [i for i in range(k) if fold_of[i] != fold_of[j]]
            w = _automatic_weights(model.similarity, [training_index[j]], [training_index[i] for i in others],
                                   triangles, triangle_regions, region_count, len(points),
                                   options.weight_bound, membership=membership)  # (1, R, K-1)
            # All K samples' mappings with the fold's at weight 0: a sample enters a blend only
            # where its weight is not 0 (``blend_components``), so this is the blend of the
            # others alone, without copying their mappings (~165 MB per fold at 295k triangles).
            weights_k = np.zeros((len(triangles), k))
            weights_k[:, others] = _triangle_weights(w[0], soft, triangle_regions)
            g = polar.blend_components(weights_k, options.rotation_blend, right=loo_j)[None]
            del weights_k
            return g, loo_j, _acting_shares(w[0], soft, triangle_regions) if acting else None

        def score_fold(j, blended):
            g, loo_j, share = blended
            if by_gradients:
                grad_num[j], grad_den[j], grad_scale[j] = _gradient_scores(
                    g[0], loo_j, model.gradients_of(problem, artist[j:j + 1])[0], solver.areas, triangle_regions,
                    count, share)
            q = solver.solve_components(g, reference_offsets=loo_base[j],
                                        anchor_weights=solver.resting_components(g))[0]
            if not np.all(np.isfinite(q)):
                return
            delta, target = q - loo_base[j], artist[j] - loo_base[j]
            num[j] = np.bincount(vertex_groups, weights=np.sum(delta * target, axis=1), minlength=count)
            fold_num[j] = num[j].sum()
            fold_scale[j] = np.sum(target * target)
            den[j] = np.bincount(vertex_groups, weights=np.sum(delta * delta, axis=1), minlength=count)
        # The next fold is blended while this one is solved; folds are scored in order.
        pipelined(blend_fold, score_fold, range(k))
    laplacian = style.memo.get("laplacian")
    if laplacian is None:
        laplacian = vertex_laplacian(triangles, len(points))
    if by_gradients:
        inv = np.where(grad_scale > 0, 1.0 / np.maximum(grad_scale, 1e-300), 0.0)[:, None]
        beta_groups = (_acting_shrinkage if acting else regional_shrinkage)(grad_num * inv, grad_den * inv,
                                                                            style.folds)
        beta_global = float(np.mean(beta_groups))
    elif grouped:
        inv = np.where(fold_scale > 0, 1.0 / np.maximum(fold_scale, 1e-300), 0.0)[:, None]
        beta_groups = regional_shrinkage(num * inv, den * inv, style.folds)
        beta_global = float(np.mean(beta_groups))
    else:
        beta_groups, beta_global, _ = shrinkage_from_evidence(num.sum(axis=0), den.sum(axis=0), 1.0, fold_num,
                                                              DEFAULT_CONFIDENCE, fold_scale)
    beta = np.clip(smooth_vertex_field(beta_groups[vertex_groups], laplacian, 3), 0.0, 1.0)
    if style.consistent is not None:
        beta = beta * style.consistent
    # Per sample and region, the fraction of its residual the applied blend removed (confidence).
    applied = np.bincount(vertex_groups, beta, count) / np.maximum(np.bincount(vertex_groups, minlength=count), 1)
    residual = np.zeros((k, count))
    for j in range(k):
        residual[j] = np.bincount(vertex_groups, np.sum((artist[j] - loo_base[j]) ** 2, axis=1), count)
    with np.errstate(invalid="ignore", divide="ignore"):
        gain = np.where(residual > 0, (2.0 * applied * num - applied ** 2 * den) / residual, 0.0)
    style.blend_gain = (gain, residual)
    return beta, beta_global


def _acting_shrinkage(num: np.ndarray, den: np.ndarray, folds) -> np.ndarray:
    """``style.regional_shrinkage`` of scores shared by ``_acting_shares`` ``(K, G)``, where a region
    no fold's weights acted on (``den`` 0 throughout) takes the whole face's (all regions pooled).

    Such a region has no evidence of its own: with hard-region scores it got its neighbours'
    (their blend spilling across the soft border), and refusing it instead (strength 0) cost
    makehuman_stylized at K = 8 0.173 -> 0.210 mm (no fold's mouth weights act there).
    """
    beta = regional_shrinkage(num, den, folds)
    empty = den.sum(axis=0) <= 0
    if empty.any():
        pooled = regional_shrinkage(num.sum(axis=1, keepdims=True), den.sum(axis=1, keepdims=True), folds)[0]
        beta = np.where(empty, pooled, beta)
    return beta


def _acting_shares(region_weights: np.ndarray, soft: np.ndarray, triangle_regions: np.ndarray) -> np.ndarray:
    """Per triangle, how much of its blend each region's weights make, ``(m, R)``, rows summing to 1.

    ``region_weights`` (R, K) reach triangle t through the soft memberships ``soft`` (m, R) as
    ``sum_r soft[t, r] w_r``; region r's share is ``soft[t, r] |w_r|_1`` over the row's sum (the
    triangle's own hard region where no region lends). A border triangle of the mouth moved by
    the cheek's weights is the cheek's evidence, not the mouth's.

    Why: on makehuman_stylized with 16 training shapes the cheekSquintLeft fold's cheek blend
    spilled over the two soft rings into the mouth's border triangles and scored against the
    artist there (hard-region score -0.21 of its den, most of its mouth den), which took the
    mouth's blend strength to 0.56 and the jaw's to 0 (K = 16 0.194 mm against K = 8 0.173).
    Shared by the acting weights (with ``_acting_shrinkage``): K = 16 0.194 -> 0.181 mm, K = 8
    level (0.1733). Chosen there; confirmed at K = 8 and 16 on ict_stylized (K = 8 identical,
    K = 16 0.1307 -> 0.1304), makehuman_stiff (0.0870 -> 0.0871, 0.0868 level) and the real
    pair (0.8090 -> 0.8098, 0.8303 -> 0.8310: level within 0.1%; benchmarks/bench_families.py).
    """
    mass = soft * np.abs(np.asarray(region_weights)).sum(axis=-1)[None]     # (m, R)
    total = mass.sum(axis=1, keepdims=True)
    lent = total > 0
    shares = np.divide(mass, np.where(lent, total, 1.0), out=mass)
    alone = np.flatnonzero(~lent[:, 0])         # the rows no region lends to: their own region
    shares[alone] = 0.0
    shares[alone, np.asarray(triangle_regions, dtype=np.int64)[alone]] = 1.0
    return shares


def _gradient_scores(blended: np.ndarray, base: np.ndarray, artist: np.ndarray, areas: np.ndarray,
                     triangle_regions: np.ndarray, count: int, share: np.ndarray | None = None):
    """One fold's blend scored where it acts: per triangle region, on the deformation gradients.

    ``blended``, ``base``, ``artist`` ``(3, 3, m)``: the fold's blended gradients, those of its
    left-out base and the artist's; ``areas`` (m,). Returns ``num``, ``den`` ``(count,)`` (area
    weighted ``<c, t>_F`` and ``|c|^2_F`` of the change c = blended - base against the wanted
    change t = artist - base, per region; regions from ``count`` on are left out) and the
    sample's scale ``sum area |artist - I|^2_F``.

    Why not on the solved offsets: the solve is global, so a region's offsets also carry what
    the OTHER regions' blends moved there. On makehuman_stylized with 16 training shapes the
    two cheekSquint folds' cheek blend spilled into the mouth and its offsets there went against
    the artist's (scale-free scores -0.24 and -0.14 of the mouth's), which refused the mouth's
    blend for every shape (K = 16 worse than K = 8); their mouth gradients scored about 0. The
    scale is the sample's own motion, not its residual after the style: a sample the style
    already predicts almost exactly would otherwise weigh any small change of it as much as
    jawOpen's whole fit. Both choices were made on makehuman_stylized's learning curve (K = 16:
    0.219 -> 0.193 mm, K = 8 level) and confirmed at K = 8 on ict_stylized, makehuman_stiff and
    the real pair (ratios level or better; benchmarks/bench_families.py); ict_stylized's K = 16
    went 0.127 -> 0.131 mm.
    """
    along, change_sq, motion_sq = _gradient_products(blended, base, artist)
    if share is not None:   # (m, R) shares of the regions acting on each triangle (``_acting_shares``)
        s = share[:, :count]
        num = (areas * along) @ s
        den = (areas * change_sq) @ s
        return num, den, float(np.sum(areas * motion_sq))
    keep = triangle_regions < count
    regions = triangle_regions[keep]
    num = np.bincount(regions, (areas * along)[keep], minlength=count)
    den = np.bincount(regions, (areas * change_sq)[keep], minlength=count)
    return num, den, float(np.sum(areas * motion_sq))


#: ``_gradient_products`` works on this many triangles at a time (three 590 kB buffers).
_SCORE_BLOCK = 8192


def _gradient_products(blended: np.ndarray, base: np.ndarray, artist: np.ndarray):
    """Per triangle ``<c, t>_F``, ``|c|^2_F`` and ``|artist - I|^2_F`` of ``(3, 3, m)`` gradients, with
    c = blended - base and t = artist - base: three ``(m,)`` arrays. Block by block (each entry is
    its own triangle's sum over the 9 components, in the same order: the numbers of the whole-array
    expressions) instead of three fresh (3, 3, m) differences (21 MB each at 295k triangles).

    No block holds a single triangle (``mappings.block_edges``).
    """
    m = blended.shape[-1]
    along, change_sq, motion_sq = np.empty(m), np.empty(m), np.empty(m)
    identity = np.eye(3)[:, :, None]
    edges = block_edges(m, _SCORE_BLOCK)
    for start, stop in zip(edges[:-1], edges[1:]):
        rows = slice(start, stop)
        change = blended[..., rows] - base[..., rows]
        wanted = artist[..., rows] - base[..., rows]
        along[rows] = np.einsum("abm,abm->m", change, wanted)
        change_sq[rows] = np.einsum("abm,abm->m", change, change)
        motion = np.subtract(artist[..., rows], identity, out=wanted)
        motion_sq[rows] = np.einsum("abm,abm->m", motion, motion)
    return along, change_sq, motion_sq


def _automatic_weights(similarity, expr_index, train_index, triangles, triangle_regions, region_count,
                       point_count, bound, membership=None) -> np.ndarray:
    """``(E, R, K)`` automatic weights of expressions over training expressions.

    ``membership``: the target's ``region_vertex_membership`` when the caller has it (offset models).
    """
    kind, data, extra = similarity
    if kind in ("offsets", "offsets-r2"):
        if membership is None:
            membership = region_vertex_membership(triangles, triangle_regions, region_count, point_count)
        return offset_region_weights(data[expr_index], data[train_index], membership, bound=bound,
                                     explained=kind == "offsets-r2")
    if kind == "source":
        s_tri, s_regions = extra
        membership = region_vertex_membership(s_tri, s_regions, region_count, data.shape[1])
        return offset_region_weights(data[expr_index], data[train_index], membership, bound=bound)
    return log_region_weights(data[expr_index], data[train_index], triangle_regions, region_count,
                              areas=extra, bound=bound)


def _similarity(weight_model, transfer, gradients_of, source_offsets, source_triangles,
                source_triangle_regions, correspondence, solver):
    """What automatic weights compare: ``(kind, data)`` for ``_region_weights``.

    ``gradients_of(offsets)`` gives target gradients by component (the log model only).
    """
    if weight_model == "auto":
        return ("offsets", transfer, None)
    if weight_model == "auto-r2":
        return ("offsets-r2", transfer, None)
    if weight_model == "log":
        return ("log", np.moveaxis(gradients_of(transfer), -1, 1), solver.areas)
    if weight_model == "source":
        if source_triangle_regions is None:
            if correspondence is not None:
                raise ValueError("weight_model='source' with a correspondence needs source_triangle_regions")
            return ("offsets", source_offsets, None)     # same topology: target regions apply
        return ("source", source_offsets, (np.asarray(source_triangles), np.asarray(source_triangle_regions)))
    raise ValueError(weight_model)


def _region_weights(weights, transfer, training_index, names, training_names, region_names,
                    triangles, triangle_regions, point_count, similarity=None, bound="clip",
                    membership=None) -> np.ndarray:
    """``(k, R, K)`` weights: authored where given, automatic elsewhere, 1 on self for training
    (``membership``: ``_automatic_weights``')."""
    k, r, n_train = len(names), len(region_names), len(training_names)
    authored = {} if isinstance(weights, str) else dict(weights)
    if isinstance(weights, str) and weights != "auto":
        raise ValueError(f"weights must be 'auto' or a mapping, got {weights!r}")
    unknown = [name for name in authored if name not in names]
    if unknown:
        raise ValueError(f"weights given for shapes the source lacks: {', '.join(unknown)}")
    out = np.zeros((k, r, n_train))
    # Training rows are 1 on themselves (below): their automatic weights are not computed.
    # Automatic weights for every other expression not authored, and for the regions an authored
    # mapping leaves out (an empty mapping {} is the plain transfer everywhere).
    trained = set(training_index)
    automatic = [e for e, name in enumerate(names) if e not in trained and
                 (name not in authored or (authored[name] and set(authored[name]) != set(region_names)))]
    if automatic:
        similarity = similarity if similarity is not None else ("offsets", transfer, None)
        out[automatic] = _automatic_weights(similarity, automatic, list(training_index), triangles,
                                            triangle_regions, r, point_count, bound, membership)
    for e, name in enumerate(names):
        if name in authored:
            given = [i for i, region in enumerate(region_names) if region in authored[name]]
            out[e, given] = authored_region_weights(authored[name], region_names, training_names)[given]
    for j, e in enumerate(training_index):
        out[e] = 0.0
        out[e, :, j] = 1.0
    return out
