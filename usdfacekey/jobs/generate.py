"""The ``generate`` job: read, correspond, generate in memory-bounded batches, author.

``run(source, target, output_path)`` returns the unsaved layer and a JSON-able
summary; ``generate_file`` also saves it under the output rules of
``usdio.safety``. Inbetweens are passed to the engine as extra expressions
named by the tuple ``(shape, inbetween)`` (:func:`expression_key`), which no
shape name (a string) can equal, so a shape named ``"jawOpen@half"`` stays
itself; an artist inbetween of the same name on a target training shape is a
training sample too.
"""

from __future__ import annotations

import os
import time
from contextlib import closing
from dataclasses import dataclass, field

import numpy as np

from .. import __version__
from ..engine.contacts import SAME_TOPOLOGY_CONTACTS, summary_in_mm
from ..engine.memory import release_freed_memory, small_pages
from ..engine.method import MethodResult, apply_fitted, fit_training, generate_shapes, transfer_batch
from ..engine.options import GENERATE_METHODS, GENERATE_PRESETS
from ..engine.parallel import Beside, map_ahead, thread_count
from ..engine.transfer import TransferSolver
from ..errors import Diagnostics, UsdFaceKeyError
from ..files import remove_created
from ..usdio.contacts import read_contact_overrides
from ..usdio.normals import authored_normals
from ..usdio.read import Character, file_sha256
from ..usdio.safety import guard_output
from ..usdio.weights import load_weights, weights_file
from ..usdio.write import GeneratedShape, author_layer, check_output_path, relative_asset_path, save_layer
from .cache import correspondence_cache_path
from .contacts import contacts_for, missing_message
from .naming import as_source_names, name_match
from .prepare import PreparedPair, read_pair, relate_pair


# Inbetween expressions are keyed by tuples (a user's shape may be named "a@b").
def expression_key(shape: str, inbetween: str) -> tuple:
    """The engine's name of inbetween ``inbetween`` of ``shape``: ``(shape, inbetween)``, never a string,
    so it cannot collide with any shape name."""
    return (shape, inbetween)

#: Working memory the engine may use per batch of expressions (bytes). The
#: engine streams its gradients a few expressions at a time, but offsets, fold
#: counts and the flip repair still grow with the expressions, so a 150k-point
#: target (295k triangles) with every shape at once comes near 4 GB; batches
#: keep the peak bounded. Results do not depend on the batching (every
#: expression is solved on its own; the training samples are in every batch, in
#: the same order).
BATCH_MEMORY_BYTES = 3 << 29
# (1.5 GiB, was 2.5 GiB: the training work is fitted once, not per batch, so smaller
# batches cost little time; on the 148k-point face batches of 4 generated shapes (and the training
# transfer chunked) peaked at 2.07 GiB, against 2.28 GiB with 6 and 2.47 GiB with 12.)
#: Bytes a run needs per expression and target triangle, with margin: on the
#: 148k-point face (295k triangles) the generate process peaked at 2.87 GiB with
#: batches of 4 shapes and 3.87 GiB with batches of 29 (~150 bytes each).
BYTES_PER_EXPRESSION_TRIANGLE = 440
#: A fitted job's batches computed at once (``parallel.map_ahead``, at most the threads), each
#: single-threaded inside, with its share of the gradient chunks (``parallel.side_by_side``). On
#: the 148k-point face (12 batches of 4 shapes, 2 cores) the job peaked at 1.84 GiB this way,
#: against 1.77 GiB one batch at a time and 1.91 GiB with whole chunks per batch.
BATCHES_AT_ONCE = 2
#: Batches whose plain transfer may wait, made beside the fit (``FittedBatches``).
TRANSFERS_BESIDE_FIT = 6
#: Guards that count generated shapes (or their triangles): summed over batches.
#: The others describe the target or the training samples, the same in every batch.
SUMMED_GUARDS = ("non_finite_shapes", "gated_shapes", "flips_before_guard", "flips_after_guard",
                 "flips_before_repair", "flip_repaired_triangles", "flips_remaining", "confidence_fallbacks",
                 "source_folds_accepted", "rest_held_shapes")


@dataclass
class GenerateResult:
    """What :func:`run` returns: the unsaved ``layer``, a JSON-able ``summary`` and the warnings."""

    layer: object
    summary: dict
    warnings: list = field(default_factory=list)
    source: Character | None = None
    target: Character | None = None


@dataclass
class Expressions:
    """The engine's input: every expression (shapes and inbetweens, training first),
    their source offsets (k arrays ``(n_s, 3)``, in the target's frame and units: in the
    same units the source's own arrays, not a second copy of them) and the artist's
    offsets of the training ones."""

    names: list
    offsets: list
    training: dict

    def position(self) -> dict:
        return {e: i for i, e in enumerate(self.names)}

    def stacked(self, names) -> np.ndarray:
        """The source offsets of the expressions ``names``, ``(len(names), n_s, 3)`` (a new array)."""
        position = self.position()
        rows = [self.offsets[position[e]] for e in names]
        return np.stack(rows) if rows else np.zeros((0, self.point_count, 3))

    @property
    def point_count(self) -> int:
        return len(self.offsets[0]) if self.offsets else 0


def expressions_of(src: Character, name: str) -> list:
    """A shape's expression names: itself, then its inbetweens."""
    return [name] + [expression_key(name, ib.name) for ib in src.shape(name).inbetweens]


def expression_batches(wanted, src, training_count, triangle_count, budget=None) -> list:
    """Split the shapes to generate into batches that fit ``BATCH_MEMORY_BYTES``."""
    budget = BATCH_MEMORY_BYTES if budget is None else budget
    per = max(1, triangle_count) * BYTES_PER_EXPRESSION_TRIANGLE
    capacity = max(1, int(budget // per) - training_count)
    batches, current, size = [], [], 0
    for name in wanted:
        n = len(expressions_of(src, name))
        if current and size + n > capacity:
            batches.append(current)
            current, size = [], 0
        current.append(name)
        size += n
    if current:
        batches.append(current)
    return batches


def merge_guards(total, guards) -> dict:
    """Combine the guards of one batch into the running totals (see SUMMED_GUARDS)."""
    out = dict(total)
    for k, v in dict(guards).items():
        out[k] = out.get(k, 0) + v if k in SUMMED_GUARDS else out.get(k, v)
    return out


def input_record(char_or_path, output_path, sha=None) -> dict:
    """Provenance of one input: its path relative to the output and its sha256."""
    path = char_or_path.file if isinstance(char_or_path, Character) else char_or_path
    rec = {}
    if path:
        rec["file"] = (relative_asset_path(path, os.path.dirname(os.path.abspath(output_path)))
                       if output_path else os.path.basename(path))
        rec["sha256"] = sha or file_sha256(path)
    return rec


def _refuse_output_over_inputs(output_path, inputs):
    if output_path:
        check_output_path(output_path)
    for p in inputs:
        if output_path and isinstance(p, (str, os.PathLike)) and os.path.exists(p) \
                and os.path.exists(output_path) and os.path.samefile(p, output_path):
            raise UsdFaceKeyError("output path is an input file; choose another output",
                                  file=output_path, code="output")


def plan_shapes(src: Character, tgt: Character, shapes, method: str, diag: Diagnostics):
    """``(training, wanted)``: target shapes named like source shapes, and the source shapes to generate."""
    source_names, target_names = src.shape_names, set(tgt.shape_names)
    training = [n for n in source_names if n in target_names]
    if shapes is not None:
        unknown = [s for s in shapes if s not in source_names]
        if unknown:
            raise UsdFaceKeyError(f"--shapes names shapes the source does not have: {', '.join(unknown)}",
                                  file=src.file, prim_path=src.mesh_path, code="usage")
        wanted = [n for n in source_names if n in set(shapes) and n not in target_names]
    else:
        wanted = [n for n in source_names if n not in target_names]
    if method == "mapped" and not training:
        raise UsdFaceKeyError("no training shapes: no target BlendShape is named like a source shape (use "
                              "--method transfer for plain deformation transfer)",
                              file=tgt.file, prim_path=tgt.mesh_path, code="pair.no_common_shapes")
    if not wanted:
        diag.warn("nothing to generate: the target already has every requested source shape",
                  tgt.file, tgt.mesh_path, code="pair.nothing_to_generate")
    return training, wanted


def collect_expressions(pair: PreparedPair, training, wanted) -> Expressions:
    """Source offsets of the training and wanted shapes with their inbetweens, in the target's frame."""
    src, tgt = pair.source, pair.target
    target_names = set(tgt.shape_names)
    names, offsets, train = [], [], {}
    for name in list(dict.fromkeys(training + wanted)):
        s = src.shape(name)
        names.append(name)
        offsets.append(pair.to_target(s.offsets))
        artist = {ib.name: ib for ib in tgt.shape(name).inbetweens} if name in target_names else {}
        if name in target_names:
            train[name] = tgt.shape(name).offsets
        for ib in s.inbetweens:
            # Inbetweens of shapes to generate are generated; those of a training shape are
            # training samples only when the artist made the same inbetween.
            if name in target_names and ib.name not in artist:
                continue
            key = expression_key(name, ib.name)
            names.append(key)
            offsets.append(pair.to_target(ib.offsets))
            if ib.name in artist:
                train[key] = artist[ib.name].offsets
    return Expressions(names, offsets, train)


def generate_batches(pair: PreparedPair, exprs: Expressions, wanted, weights, method, engine, say,
                     fade_uncovered=True, contact_report: dict | None = None):
    """Run the engine batch by batch; returns ``(generated shapes, merged guards)``.

    ``contact_report`` (a dict, filled in place): the contact step's features and
    per-shape figures, ``{"pair": (source, target) Contacts, "shapes": {...}}``.
    """
    src, tgt = pair.source, pair.target
    training_exprs = [e for e in exprs.names if e in exprs.training]
    batches = expression_batches(wanted, src, len(training_exprs), tgt.mesh.triangle_count)
    extra = {}
    if engine is None and (len(batches) > 1 or pair.corr is not None):
        extra["solver"] = TransferSolver(tgt.points, tgt.mesh.triangles)   # one factorization, every batch
    if engine is None and GENERATE_PRESETS[method].contacts and pair.corr is None:
        # Same topology: the engine's contact step is off (the transfer carries the source's
        # contacts, ``method.apply_contacts``), so there is nothing to find or to report missing.
        # An authored override is still checked: bad input is an error whichever pair it is used with.
        read_contact_overrides(tgt)
        if contact_report is not None:
            contact_report["off"] = SAME_TOPOLOGY_CONTACTS
    elif engine is None and GENERATE_PRESETS[method].contacts:
        # Contacts: found once with the markers as hints, carried over by the engine.
        extra["contacts"] = contacts_for(src, tgt, pair.source_points, pair.markers, same_topology=False)
        missing = missing_message(extra["contacts"])
        if missing:
            say(f"  {missing}")
        if contact_report is not None:
            contact_report["pair"] = extra["contacts"]

    def arguments(batch):
        """``generate_shapes``' arguments for ``batch``: ``(positional, keyword)``."""
        batch_exprs = training_exprs + [e for name in batch for e in expressions_of(src, name)
                                        if e not in exprs.training]
        return ((tgt.points, tgt.mesh.triangles, pair.source_points, src.mesh.triangles,
                 exprs.stacked(batch_exprs), batch_exprs, exprs.training, tgt.triangle_regions,
                 list(tgt.region_names)),
                dict(weights=weights if isinstance(weights, dict) else "auto", options=GENERATE_PRESETS[method],
                     **pair.engine_correspondence, **extra))
    # With several batches the training work (their transfer, the style, the mappings,
    # the blend shrinkage) is fitted once and only applied per batch (same results).
    side_by_side = engine is None and len(batches) > 1
    fitted = FittedBatches(pair, extra.pop("solver"), batches, arguments) if side_by_side else None
    engine = engine or generate_shapes

    def run_batch(position):
        if fitted is not None:
            result = fitted.run(position)
        else:
            args, kwargs = arguments(batches[position])
            result = engine(*args, **kwargs)
        if isinstance(result, MethodResult):
            # What ``_collect_batches`` reads: the generated rows, not the training rows (the artist's)
            # nor the plain transfer; also all that a forked batch pickles back (14 MB, not 84 MB, at 148k).
            kept = [i for i, name in enumerate(result.names) if name not in exprs.training]
            result.names, result.offsets, result.transfer = [result.names[i] for i in kept], result.offsets[kept], None
        return result
    # The fitted job's batches run side by side, each on one core (``parallel.map_ahead``): a
    # batch's steps are mostly one after the other, so two whole batches keep both cores busier
    # than one batch's inner threads do (the 148k job's main thread waited ~20 s on its workers);
    # from the command line in forked processes (``parallel.forked_pieces``).
    # Each batch's numbers are the same either way; a caller's engine runs one batch at a time.
    positions = range(len(batches))
    ahead = map_ahead(run_batch, positions, at_most=BATCHES_AT_ONCE) if side_by_side else \
        (run_batch(position) for position in positions)
    with closing(ahead) as results:
        return _collect_batches(pair, exprs, batches, results, method, say, fade_uncovered, contact_report)


def _collect_batches(pair: PreparedPair, exprs: Expressions, batches, results, method, say, fade_uncovered,
                     contact_report):
    """``(generated shapes, merged guards)`` from the engine's ``results`` of ``batches`` (an iterator,
    in order; each result is dropped before the next is asked for: the next batch may start then)."""
    src, tgt = pair.source, pair.target
    generated, guards = [], {}
    for b, batch in enumerate(batches):
        result = next(results)
        if len(batches) > 1:
            say(f"  batch {b + 1}/{len(batches)}: {', '.join(batch)}")
        index = {n: i for i, n in enumerate(result.names)}
        offsets = np.asarray(result.offsets, dtype=np.float64)
        if not np.all(np.isfinite(offsets)):
            raise UsdFaceKeyError("the engine produced NaN or infinite offsets", file=tgt.file,
                                  prim_path=tgt.mesh_path, code="numerics")
        if pair.corr is not None and fade_uncovered:
            offsets = pair.fade_generated(offsets, result.names, exprs.training)
        guards = merge_guards(guards, getattr(result, "guards", {}) or {})
        if contact_report is not None:
            contact_report.setdefault("shapes", {}).update(
                {k: v for k, v in (getattr(result, "contacts", {}) or {}).items() if k in batch})
        used_weights = dict(getattr(result, "weights", {}) or {})
        confidence = dict(getattr(result, "confidence", {}) or {})
        for name in batch:
            inbetweens = [(ib.name, ib.weight, offsets[index[expression_key(name, ib.name)]].copy())
                          for ib in src.shape(name).inbetweens]
            c = confidence.get(name)
            label = "none" if c is None else "fallback" if c["fallback"] else c["label"]
            generated.append(GeneratedShape(name, offsets[index[name]].copy(), inbetweens, method,
                                            used_weights.get(name, {}) if method == "mapped" else {},
                                            label, None if c is None else c["predicted_ratio"]))
        del result, offsets
        release_freed_memory()
    return generated, guards


class FittedBatches:
    """A job's batches with one fit of the training samples (``method.fit_training``), each applied with
    ``method.apply_fitted``: the same results as ``generate_shapes`` per batch.

    While the models are fitted (most of it on one core) the first batches' plain transfers are made
    beside it (``parallel.Beside``, at most ``TRANSFERS_BESIDE_FIT`` waiting), on the core the fit
    leaves idle; ``arguments(batch)`` gives a batch's ``generate_shapes`` arguments.
    """

    def __init__(self, pair: PreparedPair, solver, batches, arguments):
        self._batches, self._arguments, self._beside = batches, arguments, None

        def beside(fitted):
            self._beside = Beside(lambda batch: transfer_batch(fitted, *arguments(batch)[0],
                                                               **pair.engine_correspondence),
                                  batches, TRANSFERS_BESIDE_FIT)
        # The training expressions alone: the arguments of an empty batch.
        training, fit_keywords = arguments([])
        try:
            self.fitted = fit_training(*training, weights=fit_keywords["weights"], options=fit_keywords["options"],
                                       solver=solver, transferred=beside if thread_count() > 1 else None,
                                       **pair.engine_correspondence)
        finally:
            if self._beside is not None:
                self._beside.stop()
        del training                # the stacked training offsets, freed with the fit's arrays
        release_freed_memory()      # the fit's freed arrays, before the batches allocate theirs

    def run(self, position: int) -> MethodResult:
        """The ``MethodResult`` of batch ``position`` (its transfer made beside the fit, or now)."""
        args, kwargs = self._arguments(self._batches[position])
        del kwargs["weights"], kwargs["options"]        # the fit's own
        transferred = None if self._beside is None else self._beside.take(position)
        return apply_fitted(self.fitted, *args, transferred=transferred, **kwargs)


def provenance_of(pair: PreparedPair, generated, training, method, weights, weights_path, output_path,
                  fade_uncovered) -> dict:
    """The layer's ``customLayerData["usdfacekey"]``: tool, method, inputs and their hashes."""
    src, tgt = pair.source, pair.target
    inputs = {"source": input_record(src, output_path, src.content_hash),
              "target": input_record(tgt, output_path, tgt.content_hash)}
    if weights_path:
        inputs["weights"] = input_record(weights_path, output_path)
    if pair.marker_origin == "file":
        inputs["markers"] = input_record(pair.markers.file, output_path)
    provenance = {
        "tool": "usdfacekey", "version": __version__, "method": method,
        "weights": "file" if weights_path else ("authored" if isinstance(weights, dict) else "auto"),
        "inputs": inputs,
        "sourceMesh": src.mesh_path, "targetMesh": tgt.mesh_path,
        "regionSource": tgt.region_source,
        "unitScale": float(pair.scale),
        "generated": [g.name for g in generated],
        "confidence": {g.name: {"label": g.confidence, "predicted_ratio": g.predicted_ratio}
                       for g in generated if g.confidence != "none"},
        "training": list(training),
    }
    if pair.corr is not None:
        provenance["correspondence"] = {"key": pair.corr.key, "markers": pair.marker_origin,
                                        "markerCount": len(pair.markers.source_indices),
                                        "fadeUncovered": bool(fade_uncovered)}
    return provenance


def summary_of(pair: PreparedPair, generated, training, method, guards, timings, diag, output_path) -> dict:
    """The JSON summary of a run (``generate --json``)."""
    src, tgt = pair.source, pair.target
    return {
        "output": os.fspath(output_path) if output_path else None,
        "method": method,
        "generated": [g.name for g in generated],
        "confidence": {g.name: {"label": g.confidence, "predicted_ratio": g.predicted_ratio}
                       for g in generated if g.confidence != "none"},
        "training": list(training),
        "target_only": [n for n in tgt.shape_names if n not in set(src.shape_names)],
        "regions": tgt.region_face_counts(),
        "region_source": tgt.region_source,
        "units": {"source_meters_per_unit": src.meters_per_unit,
                  "target_meters_per_unit": tgt.meters_per_unit, "scale": pair.scale},
        "guards": guards,
        "correspondence": pair.correspondence_summary(),
        "timings": {k: round(v, 3) for k, v in timings.items()},
        "warnings": len(diag.warnings),
        "warning_messages": [str(w) for w in diag.warnings],
    }


def warn_authored_normals(target: Character, diag: Diagnostics):
    """Generated shapes get normalOffsets for per-point authored normals (``usdio.write``); say so
    when the target's authored normals are of a kind UsdSkel cannot offset (faceVarying, uniform)."""
    normals = authored_normals(target.stage, target.mesh_path, len(target.points))
    if normals is not None and normals.values is None:
        diag.warn(f"the target mesh has authored {normals.attribute}: {normals.reason}; generated shapes "
                  f"carry no normalOffsets, so a renderer using the authored normals shades them with the "
                  f"rest normals (author vertex normals, or remove them to have them recomputed)",
                  target.file, target.mesh_path, code="mesh.authored_normals")


def load_hand_weights(weights, wanted, tgt: Character, training, method: str, diag: Diagnostics):
    """``(weights, weights file or None)``: a WEIGHTS.json read and checked; never ignored silently."""
    path = weights_file(weights)
    if path is None:
        return weights, None
    weights = load_weights(path, wanted, tgt.region_names, training)
    if method == "transfer":
        diag.warn("the weights file is ignored by --method transfer (plain deformation transfer blends "
                  "no training shapes)", path, code="weights.ignored")
    return weights, path


@small_pages()
def run(source, target, output_path=None, *, method="mapped", weights="auto", markers=None,
        region_primvar=None, source_mesh=None, target_mesh=None, shapes=None,
        diagnostics=None, progress=None, engine=None, cache=True,
        fade_uncovered=True, roles=None, collision_guard=True, name_map=None) -> GenerateResult:
    """Read, generate, author; return the unsaved layer and a summary.

    Parameters
    ----------
    source, target : str, os.PathLike or Usd.Stage
    output_path : str, optional
        Where the layer will be saved (anchors the relative sublayer path).
    method : "mapped" or "transfer"
    weights : "auto", a path to WEIGHTS.json, or a dict {shape: {region: {training: w}}}
    markers : path to MARKERS.json or ``MarkerPairs``, optional (different topology)
        Default: the pairs authored on the target mesh (``facekey:marker*``), if any.
    region_primvar : str, optional
        Region primvar / GeomSubset family name on the target (default faceRegion).
    source_mesh, target_mesh : str, optional
        Mesh prim paths when a stage has several face meshes.
    shapes : list of str, optional
        Generate only these source shapes (default: every source shape the target lacks).
    diagnostics : Diagnostics, optional
    progress : callable(str), optional
    engine : callable, optional
        Replaces ``usdfacekey.engine.method.generate_shapes`` (same signature).
    cache : bool or path
        Different topology: reuse / refresh the correspondence in a sidecar
        file (True: ``OUT.facekey-corr.npz`` beside ``output_path``; a path:
        that file; False: always compute, write nothing).
    fade_uncovered : bool
        Different topology: scale generated offsets by the correspondence's
        ``vertex_fade`` so target parts the source lacks stay at rest.
    roles : dict, optional
        ``{mesh path or name: role}`` for secondary meshes (``--role``, see usdio.character).
    collision_guard : bool
        Whole characters: push generated face vertices that newly enter the teeth or an
        eyeball back out (``jobs.secondary.guard_collisions``).
    name_map : path to MAP.json or dict {source shape: target shape}, optional
        Explicit pairs before the name-matching rule (``usdfacekey.names``).
    """
    say = progress or (lambda msg: None)
    diag = diagnostics if diagnostics is not None else Diagnostics()
    if method not in GENERATE_METHODS:
        raise UsdFaceKeyError(f"unknown method '{method}' (use {' or '.join(GENERATE_METHODS)})", code="usage")
    timings = {}
    t0 = time.perf_counter()
    _refuse_output_over_inputs(output_path, (source, target))
    src, written_over = read_pair(source, target, source_mesh=source_mesh, target_mesh=target_mesh,
                                  region_primvar=region_primvar, diagnostics=diag, progress=say, roles=roles)
    timings["read"] = time.perf_counter() - t0
    # The name-matching rule: planning and engine see matched shapes by source names,
    # the writer (author_layer) the target as it is.
    match = name_match(src, written_over, name_map, diag)
    tgt = as_source_names(written_over, match)
    training, wanted = plan_shapes(src, tgt, shapes, method, diag)
    if wanted:
        warn_authored_normals(written_over, diag)
    weights, weights_path = load_hand_weights(weights, wanted, tgt, training, method, diag)
    cache_path = (correspondence_cache_path(output_path) if output_path else None) if cache is True \
        else (os.fspath(cache) if cache else None)
    pair = relate_pair(src, tgt, markers, cache_path, diag, say)
    timings["correspond"] = pair.timings["correspond"]

    t2 = time.perf_counter()
    say(f"generating {len(wanted)} shapes ({method}) from {len(training)} training shapes")
    generated, guards, contact_report = [], {}, {}
    if wanted:
        exprs = collect_expressions(pair, training, wanted)
        generated, guards = generate_batches(pair, exprs, wanted, weights, method, engine, say, fade_uncovered,
                                             contact_report)
    timings["generate"] = time.perf_counter() - t2
    secondary = None
    if tgt.secondary:          # a whole character: teeth, tongue, gums, eyes after the face
        t_sec = time.perf_counter()
        # deferred: only whole characters have secondary meshes (saves the rigid/collision modules)
        from .secondary import generate_secondary

        secondary = generate_secondary(pair, generated, shapes, method, say, guard=collision_guard)
        timings["secondary"] = time.perf_counter() - t_sec

    t3 = time.perf_counter()
    provenance = provenance_of(pair, generated, training, method, weights, weights_path, output_path,
                               fade_uncovered)
    if match.by_rule():                               # the pairs the rule or the map made
        provenance["nameMatches"] = match.by_rule()
        if isinstance(name_map, (str, os.PathLike)):
            provenance["inputs"]["nameMap"] = input_record(name_map, output_path)
    if secondary is not None:
        provenance["secondary"] = {p.mesh.path: [g.name for g in p.shapes] for p in secondary.parts if p.shapes}
    fmt = "usdc" if output_path and os.path.splitext(output_path)[1].lower() in (".usdc", ".usd") else "usda"
    layer = author_layer(written_over, generated, output_path, provenance, fmt,
                         secondary=secondary.by_mesh if secondary is not None else ())
    timings["author"] = time.perf_counter() - t3
    summary = summary_of(pair, generated, training, method, guards, timings, diag, output_path)
    if secondary is not None:
        summary["secondary"] = secondary.summary()
    if "pair" in contact_report:
        summary["contacts"] = summary_in_mm(contact_report["pair"], contact_report.get("shapes", {}),
                                            tgt.meters_per_unit)
    else:
        reason = {"reason": contact_report["off"]} if "off" in contact_report else {}
        summary["contacts"] = {"enabled": False, **reason}
    summary["name_matches"] = dict(match.by_rule())
    return GenerateResult(layer, summary, list(diag.warnings), src, written_over)


def save_result_layer(layer, write_path, cache) -> None:
    """``save_layer``; if the save fails, the correspondence sidecar the run wrote beside the
    output (``cache is True``) is removed too: no orphan sidecar beside an output that was not written."""
    try:
        save_layer(layer, write_path)
    except UsdFaceKeyError:
        if cache is True:
            remove_created(correspondence_cache_path(write_path))
        raise


def generate_file(source, target, output_path, force=False, **kwargs) -> GenerateResult:
    """Run the job and save the layer atomically at ``output_path``; returns the result.

    An existing ``output_path`` is replaced only when usdfacekey wrote it (its
    customLayerData provenance says so) or with ``force``; an output that is
    an input (or a layer the inputs use) is refused; a symbolic link at
    ``output_path`` is followed only with ``force`` (see ``usdio.safety``).
    """
    t = time.perf_counter()
    cache = kwargs.get("cache", True)
    paths = [p for p in (source, target, kwargs.get("markers")) if isinstance(p, (str, os.PathLike))]
    if weights_file(kwargs.get("weights")) is not None:
        paths.append(weights_file(kwargs.get("weights")))
    stages = [p for p in (source, target) if not isinstance(p, (str, os.PathLike))]
    write_path = guard_output(output_path, paths, stages, force=force)
    result = run(source, target, write_path, **kwargs)
    write_path = guard_output(output_path, paths, [c.stage for c in (result.source, result.target) if c is not None],
                              force=force)
    save_result_layer(result.layer, write_path, cache)
    result.summary["timings"]["write"] = round(time.perf_counter() - t - sum(result.summary["timings"].values()), 3)
    return result
