"""The whole job as a Python API, for pipeline hooks.

    >>> import usdfacekey.pipeline as fk
    >>> layer = fk.generate("source.usda", "target.usda", output_path="out.usda")
    >>> fk.save_layer(layer, "out.usda")          # atomic: temp file + rename

or in one step, with a summary: ``fk.generate_file(source, target, "out.usda")``.

Inputs may be paths or ``Usd.Stage`` objects (a stage must have been
opened from a file: the output sublayers it by path). Inputs are only read,
never saved. Sublayers, references and payloads of the inputs are followed
as USD composes them.

Different topologies: markers (``--markers`` JSON, or ``facekey:marker*`` on
the target mesh) drive ``usdfacekey.correspondence``; the correspondence is
cached beside the output (``OUT.facekey-corr.npz``, keyed by its content key).

Inbetweens are passed to the engine as extra expressions named
``"<shape>@<inbetween>"`` (e.g. ``"jawOpen@half"``); an artist inbetween of
the same name on a target training shape is a training sample too.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from . import __version__
from .engine.options import GENERATE_METHODS as METHODS, GENERATE_PRESETS
from .errors import Diagnostics, UsdFaceKeyError
from .usdio.read import Character, MarkerPairs, file_sha256, read_character
from .usdio.write import (GeneratedShape, author_layer, check_output_path, relative_asset_path,
                          save_layer)

__all__ = ["generate", "generate_file", "run", "save_layer", "GenerateResult", "load_weights",
           "load_markers", "INBETWEEN_SEPARATOR"]

#: Joins a shape name and an inbetween name into the engine's expression name.
INBETWEEN_SEPARATOR = "@"


@dataclass
class GenerateResult:
    """What :func:`run` returns: the unsaved ``layer``, a JSON-able ``summary`` and the warnings."""

    layer: object
    summary: dict
    warnings: list = field(default_factory=list)
    source: Character | None = None
    target: Character | None = None


def _default_engine():
    from .engine.method import generate_shapes
    return generate_shapes


def load_json(path, what):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise UsdFaceKeyError(f"{what} file does not exist", file=path, code="missing-file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UsdFaceKeyError(f"cannot read {what} file ({e})", file=path, code="unreadable") from None
    except json.JSONDecodeError as e:
        raise UsdFaceKeyError(f"{what} file is not valid JSON (line {e.lineno}: {e.msg})",
                              file=path, code="json") from None


def load_weights(path, shapes, regions, training):
    """Read and check WEIGHTS.json: ``{shape: {region: {training shape: weight}}}``."""
    data = load_json(path, "weights")
    if not isinstance(data, dict):
        raise UsdFaceKeyError("weights must be a JSON object {shape: {region: {training: w}}}",
                              file=path, code="weights")
    out = {}
    for shape, per_region in data.items():
        if shape not in shapes:
            raise UsdFaceKeyError(f"weights given for '{shape}', which is not a shape to generate",
                                  file=path, code="weights")
        if not isinstance(per_region, dict):
            raise UsdFaceKeyError(f"weights of '{shape}' must be an object {{region: {{...}}}}",
                                  file=path, code="weights")
        out[shape] = {}
        for region, tw in per_region.items():
            if region not in regions:
                raise UsdFaceKeyError(f"weights of '{shape}' name region '{region}', not one of "
                                      f"{', '.join(regions)}", file=path, code="weights")
            if not isinstance(tw, dict):
                raise UsdFaceKeyError(f"weights of '{shape}'/'{region}' must be an object",
                                      file=path, code="weights")
            out[shape][region] = {}
            for t, w in tw.items():
                if t not in training:
                    raise UsdFaceKeyError(f"weights of '{shape}'/'{region}' use '{t}', which is not "
                                          f"a training shape ({', '.join(training) or 'none'})",
                                          file=path, code="weights")
                if not isinstance(w, (int, float)) or isinstance(w, bool) or not np.isfinite(w):
                    raise UsdFaceKeyError(f"weight of '{shape}'/'{region}'/'{t}' is not a number",
                                          file=path, code="weights")
                out[shape][region][t] = float(w)
    return out


def load_markers(path):
    """Read MARKERS.json (format of ``markers_ict_makehuman.json``) -> ``MarkerPairs``."""
    data = load_json(path, "markers")
    try:
        entries = data["markers"]
        if not isinstance(entries, list):
            raise TypeError
        src = np.array([_marker_index(m["source"]) for m in entries], dtype=np.int64)
        dst = np.array([_marker_index(m["target"]) for m in entries], dtype=np.int64)
        names = tuple(str(m.get("name", f"marker{i}")) for i, m in enumerate(entries))
    except (KeyError, TypeError, ValueError, AttributeError):
        raise UsdFaceKeyError('markers must be {"markers": [{"name", "source", "target"}, ...]} '
                              'with integer point indices', file=path, code="markers") from None
    return MarkerPairs(src, dst, names, os.fspath(path), None)


def _marker_index(value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
        raise ValueError(value)
    return int(value)


def same_topology(a: Character, b: Character) -> bool:
    return (a.point_count == b.point_count
            and np.array_equal(a.face_vertex_counts, b.face_vertex_counts)
            and np.array_equal(a.face_vertex_indices, b.face_vertex_indices))


# --- different-topology hook ------------------------------------------------------------
#: Suffix of the correspondence cache written next to the output (``OUT.facekey-corr.npz``).
CACHE_SUFFIX = ".facekey-corr.npz"


def correspondence_cache_path(output_path):
    """``keys.usdc`` -> ``keys.facekey-corr.npz`` (shared by .usda/.usdc outputs of one name)."""
    return os.path.splitext(os.fspath(output_path))[0] + CACHE_SUFFIX


def _load_cached(path, key):
    from .engine.correspondence import Correspondence
    try:
        with np.load(path, allow_pickle=False) as z:
            if "key" not in z.files or str(z["key"]) != key:
                return None
            return Correspondence.from_arrays({k: z[k] for k in z.files})
    except Exception:   # unreadable, truncated or foreign: recompute (it is only a cache)
        return None


def _save_cache(path, corr):
    import tempfile
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".npz",
                                   dir=folder)
        os.close(fd)
    except OSError:   # e.g. a read-only folder: run without caching
        return False
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        np.savez(tmp, **corr.to_arrays())
        os.replace(tmp, path)
    except OSError:
        return False
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return True


def _correspondence_for(source_char: Character, target_char: Character, markers,
                        cache_path=None, say=None):
    """Triangle/vertex correspondence between source and target (the different-topology hook).

    Parameters
    ----------
    markers : MarkerPairs or None
        From --markers, else those authored on the target mesh (FaceKeySettingsAPI).
    cache_path : str, optional
        Sidecar ``.npz`` to reuse (when its content key matches) and refresh.

    Returns
    -------
    dict with ``correspondence`` / ``vertex_correspondence`` as the engine
    takes them (None = identity), ``corr`` (a ``Correspondence`` or None),
    ``cached`` (bool) and ``seconds``.
    """
    say = say or (lambda msg: None)
    identity = {"correspondence": None, "vertex_correspondence": None, "corr": None,
                "cached": False, "seconds": 0.0}
    if same_topology(source_char, target_char):
        return identity
    if markers is None:
        raise UsdFaceKeyError(
            f"topologies differ (source {source_char.point_count} points / "
            f"{source_char.face_count} faces, target {target_char.point_count} points / "
            f"{target_char.face_count} faces); pass --markers MARKERS.json or author "
            f"facekey:markerSourceIndices/markerTargetIndices on the target mesh",
            file=target_char.file, prim_path=target_char.mesh_path, code="topology")
    from .engine.correspondence import (CorrespondenceError, CorrespondenceParams, Correspondence,
                                 Markers, compute_correspondence, content_key)
    t0 = time.perf_counter()
    where = {"file": markers.file or target_char.file,
             "prim_path": markers.prim_path or target_char.mesh_path}
    try:
        m = Markers(markers.source_indices, markers.target_indices, markers.names)
        params = CorrespondenceParams()
        src_pts, src_tris = source_char.points, source_char.mesh.triangles
        tgt_pts, tgt_tris = target_char.points, target_char.mesh.triangles
        key = content_key(src_pts, src_tris, tgt_pts, tgt_tris, m, params)
        corr = _load_cached(cache_path, key) if cache_path and os.path.isfile(cache_path) else None
        cached = corr is not None
        if not cached:
            say(f"computing the correspondence ({len(m)} markers)")
            fresh = compute_correspondence(src_pts, src_tris, tgt_pts, tgt_tris, m, params)
            # Round-trip through the stored form, so that a fresh and a cached run use
            # exactly the same arrays (byte-identical output either way).
            corr = Correspondence.from_arrays(fresh.to_arrays())
            if cache_path:
                _save_cache(cache_path, fresh)
    except CorrespondenceError as e:
        raise UsdFaceKeyError(f"bad markers: {e}", code="markers", **where) from None
    return {"correspondence": corr.triangles, "vertex_correspondence": corr.vertices,
            "corr": corr, "cached": cached, "seconds": time.perf_counter() - t0}


def fade_generated(corr, offsets, names, training):
    """Different topology: target parts the source lacks (mouth bag, eye sockets, back
    of the head) rest (``Correspondence.fade_uncovered``); the artist's shapes stay."""
    offsets = np.asarray(offsets, dtype=np.float64)
    keep = np.array([n in training for n in names], dtype=bool)
    return np.where(keep[:, None, None], offsets, corr.fade_uncovered(offsets))


def _correspondence_summary(info, target_char, mm_per_unit, marker_origin):
    corr = info["corr"]
    if corr is None:
        return {"kind": "identity"}
    st = corr.stats
    face_covered = np.zeros(target_char.face_count, dtype=bool)
    np.logical_or.at(face_covered, target_char.mesh.triangle_face, corr.covered_triangles)
    names = list(target_char.region_names)
    non_rest = np.array([names[r] != "rest" for r in target_char.face_regions], dtype=bool)
    return {"kind": "markers", "markers": marker_origin, "marker_count": int(st.get("markers_used", 0)),
            "key": corr.key, "cached": bool(info["cached"]),
            "seconds": round(info["seconds"], 3),
            "compute_seconds": round(float(st.get("seconds", 0.0)), 3),
            "coverage_triangles": round(float(st["coverage"]), 4),
            "coverage_non_rest_faces": round(float(face_covered[non_rest].mean()), 4)
            if non_rest.any() else None,
            "fit_mean_mm": round(float(st["fit_mean"]) * mm_per_unit, 4),
            "fit_p95_mm": round(float(st["fit_p95"]) * mm_per_unit, 4),
            "marker_rms_mm": round(float(st["marker_rms"]) * mm_per_unit, 4),
            "similarity_scale": float(corr.similarity.scale)}
# -------------------------------------------------------------------------------------------


#: Working memory the engine may use per batch of expressions (bytes). The
#: engine streams its gradients a few expressions at a time, but offsets, fold
#: counts and the flip repair still grow with the expressions, so a 150k-point
#: target (295k triangles) with every shape at once comes near 4 GB; batches
#: keep the peak bounded. Results do not depend on the batching (every
#: expression is solved on its own; the training samples are in every batch, in
#: the same order).
BATCH_MEMORY_BYTES = 5 << 29
#: Bytes a run needs per expression and target triangle, with margin: on the
#: 148k-point face (295k triangles) the generate process peaked at 2.87 GiB with
#: batches of 4 shapes and 3.87 GiB with batches of 29 (~150 bytes each).
BYTES_PER_EXPRESSION_TRIANGLE = 440
#: Guards that count per expression are summed over batches; the others (counts
#: over the target mesh or the training samples) are the same in every batch.
#: Guards that count generated shapes (or their triangles): summed over batches.
#: The others describe the target or the training samples, the same in every batch.
SUMMED_GUARDS = ("non_finite_shapes", "gated_shapes", "flips_before_guard", "flips_after_guard",
                 "flips_before_repair", "flip_repaired_triangles", "flips_remaining")


def _expressions_of(src, name):
    return [name] + [f"{name}{INBETWEEN_SEPARATOR}{ib.name}" for ib in src.shape(name).inbetweens]


def expression_batches(wanted, src, training_count, triangle_count,
                       budget=None):
    """Split the shapes to generate into batches that fit ``BATCH_MEMORY_BYTES``."""
    budget = BATCH_MEMORY_BYTES if budget is None else budget
    per = max(1, triangle_count) * BYTES_PER_EXPRESSION_TRIANGLE
    capacity = max(1, int(budget // per) - training_count)
    batches, current, size = [], [], 0
    for name in wanted:
        n = len(_expressions_of(src, name))
        if current and size + n > capacity:
            batches.append(current)
            current, size = [], 0
        current.append(name)
        size += n
    if current:
        batches.append(current)
    return batches


def merge_guards(total, guards):
    """Combine the guards of one batch into the running totals (see SUMMED_GUARDS)."""
    out = dict(total)
    for k, v in dict(guards).items():
        out[k] = out.get(k, 0) + v if k in SUMMED_GUARDS else out.get(k, v)
    return out


def _input_record(char_or_path, output_path, sha=None):
    path = char_or_path.file if isinstance(char_or_path, Character) else char_or_path
    rec = {}
    if path:
        rec["file"] = (relative_asset_path(path, os.path.dirname(os.path.abspath(output_path)))
                       if output_path else os.path.basename(path))
        rec["sha256"] = sha or file_sha256(path)
    return rec


def run(source, target, output_path=None, *, method="mapped", weights="auto", markers=None,
        region_primvar=None, source_mesh=None, target_mesh=None, shapes=None,
        diagnostics=None, progress=None, engine=None, cache=True,
        fade_uncovered=True) -> GenerateResult:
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
        Replaces ``usdfacekey.method.generate_shapes`` (same signature).
    cache : bool or path
        Different topology: reuse / refresh the correspondence in a sidecar
        file (True: ``OUT.facekey-corr.npz`` beside ``output_path``; a path:
        that file; False: always compute, write nothing).
    fade_uncovered : bool
        Different topology: scale generated offsets by the correspondence's
        ``vertex_fade`` so target parts the source lacks stay at rest.
    """
    say = progress or (lambda msg: None)
    diag = diagnostics if diagnostics is not None else Diagnostics()
    if method not in METHODS:
        raise UsdFaceKeyError(f"unknown method '{method}' (use {' or '.join(METHODS)})", code="usage")
    timings = {}
    t0 = time.perf_counter()
    if output_path:
        check_output_path(output_path)
    for p in (source, target):
        if output_path and isinstance(p, (str, os.PathLike)) and os.path.exists(p) \
                and os.path.exists(output_path) and os.path.samefile(p, output_path):
            raise UsdFaceKeyError("output path is an input file; choose another output",
                                  file=output_path, code="output")

    say("reading source")
    src = read_character(source, mesh_path=source_mesh, diagnostics=diag, role="source",
                         read_regions=False)
    say(f"  {src.mesh_path}: {src.point_count} points, {src.face_count} faces, "
        f"{len(src.shapes)} shapes")
    say("reading target")
    tgt = read_character(target, mesh_path=target_mesh, region_primvar=region_primvar,
                         diagnostics=diag, role="target")
    say(f"  {tgt.mesh_path}: {tgt.point_count} points, {tgt.face_count} faces, "
        f"{len(tgt.shapes)} shapes, {len(tgt.region_names)} regions")
    timings["read"] = time.perf_counter() - t0

    source_names = src.shape_names
    target_names = set(tgt.shape_names)
    training = [n for n in source_names if n in target_names]
    if shapes is not None:
        unknown = [s for s in shapes if s not in source_names]
        if unknown:
            raise UsdFaceKeyError(f"--shapes names shapes the source does not have: "
                                  f"{', '.join(unknown)}", file=src.file, prim_path=src.mesh_path,
                                  code="usage")
        wanted = [n for n in source_names if n in set(shapes) and n not in target_names]
    else:
        wanted = [n for n in source_names if n not in target_names]
    if method == "mapped" and not training:
        raise UsdFaceKeyError("no training shapes: no target BlendShape is named like a source "
                              "shape (use --method transfer for plain deformation transfer)",
                              file=tgt.file, prim_path=tgt.mesh_path, code="training")
    if not wanted:
        diag.warn("nothing to generate: the target already has every requested source shape",
                  tgt.file, tgt.mesh_path, code="nothing")

    if isinstance(weights, (str, os.PathLike)) and str(weights) != "auto":
        weights_file = os.fspath(weights)
        weights = load_weights(weights_file, wanted, tgt.region_names, training)
    else:
        weights_file = None
    if isinstance(markers, MarkerPairs):
        marker_pairs, marker_origin = markers, "api"
    elif markers:
        marker_pairs, marker_origin = load_markers(markers), "file"
    elif tgt.markers is not None:
        marker_pairs, marker_origin = tgt.markers, "usd"
    else:
        marker_pairs, marker_origin = None, None
    if cache is True:
        cache_path = correspondence_cache_path(output_path) if output_path else None
    else:
        cache_path = os.fspath(cache) if cache else None

    t1 = time.perf_counter()
    corr_info = _correspondence_for(src, tgt, marker_pairs, cache_path, say)
    corr = corr_info["corr"]
    if markers and corr is None:
        diag.warn("same topology: the markers are not needed and were ignored",
                  marker_pairs.file, code="markers")
    timings["correspond"] = time.perf_counter() - t1
    if corr is not None:
        st = corr.stats
        mm = 1000.0 * tgt.meters_per_unit
        say(f"  correspondence ({'cached' if corr_info['cached'] else 'computed'}, "
            f"{corr_info['seconds']:.1f} s): {100 * st['coverage']:.1f}% of target triangles covered, "
            f"fit mean {st['fit_mean'] * mm:.3f} mm, p95 {st['fit_p95'] * mm:.3f} mm")

    if corr is None:
        # Units: express the source in the target's units.
        scale = src.meters_per_unit / tgt.meters_per_unit
        source_points = src.points * scale
        to_target = lambda d: d * scale  # noqa: E731
    else:
        # The similarity fitted to the markers brings the source into the target's frame
        # and units (no separate metersPerUnit scaling).
        scale = float(corr.similarity.scale)
        source_points = corr.similarity.apply(src.points)
        to_target = corr.similarity.apply_offsets

    expressions, exp_offsets, train = [], [], {}
    for name in list(dict.fromkeys(training + wanted)):
        s = src.shape(name)
        expressions.append(name)
        exp_offsets.append(to_target(s.offsets))
        artist = {ib.name: ib for ib in tgt.shape(name).inbetweens} if name in target_names else {}
        if name in target_names:
            train[name] = tgt.shape(name).offsets
        for ib in s.inbetweens:
            # Inbetweens of shapes to generate are generated; those of a training shape are
            # training samples only when the artist made the same inbetween.
            if name in target_names and ib.name not in artist:
                continue
            key = f"{name}{INBETWEEN_SEPARATOR}{ib.name}"
            expressions.append(key)
            exp_offsets.append(to_target(ib.offsets))
            if ib.name in artist:
                train[key] = artist[ib.name].offsets
    exp_offsets = (np.stack(exp_offsets) if exp_offsets
                   else np.zeros((0, src.point_count, 3)))

    t2 = time.perf_counter()
    say(f"generating {len(wanted)} shapes ({method}) from {len(training)} training shapes")
    generated = []
    guards = {}
    used_weights = {}
    if wanted:
        engine_fn = engine or _default_engine()
        training_exprs = [e for e in expressions if e in train]
        batches = expression_batches(wanted, src, len(training_exprs), tgt.mesh.triangle_count)
        extra = {}
        if engine is None and (len(batches) > 1 or corr is not None):
            # One factorization of the target, reused by every batch.
            from .engine.transfer import TransferSolver
            extra["solver"] = TransferSolver(tgt.points, tgt.mesh.triangles)
        position = {e: i for i, e in enumerate(expressions)}
        for b, batch in enumerate(batches):
            if len(batches) > 1:
                say(f"  batch {b + 1}/{len(batches)}: {', '.join(batch)}")
            batch_exprs = training_exprs + [e for name in batch for e in _expressions_of(src, name)
                                            if e not in train]
            result = engine_fn(
                tgt.points, tgt.mesh.triangles, source_points, src.mesh.triangles,
                exp_offsets[[position[e] for e in batch_exprs]], batch_exprs, train,
                tgt.triangle_regions, list(tgt.region_names),
                correspondence=corr_info["correspondence"],
                vertex_correspondence=corr_info["vertex_correspondence"],
                weights=weights if isinstance(weights, dict) else "auto",
                options=GENERATE_PRESETS[method], **extra)
            index = {n: i for i, n in enumerate(result.names)}
            offsets = np.asarray(result.offsets, dtype=np.float64)
            if not np.all(np.isfinite(offsets)):
                raise UsdFaceKeyError("the engine produced NaN or infinite offsets", file=tgt.file,
                                      prim_path=tgt.mesh_path, code="numerics")
            if corr is not None and fade_uncovered:
                offsets = fade_generated(corr, offsets, result.names, train)
            guards = merge_guards(guards, getattr(result, "guards", {}) or {})
            used_weights = dict(getattr(result, "weights", {}) or {})
            for name in batch:
                ibs = [(ib.name, ib.weight,
                        offsets[index[f"{name}{INBETWEEN_SEPARATOR}{ib.name}"]].copy())
                       for ib in src.shape(name).inbetweens]
                generated.append(GeneratedShape(name, offsets[index[name]].copy(), ibs, method,
                                                used_weights.get(name, {}) if method == "mapped"
                                                else {}))
            del result, offsets
    timings["generate"] = time.perf_counter() - t2

    t3 = time.perf_counter()
    inputs = {"source": _input_record(src, output_path, src.content_hash),
              "target": _input_record(tgt, output_path, tgt.content_hash)}
    if weights_file:
        inputs["weights"] = _input_record(weights_file, output_path)
    if marker_origin == "file":
        inputs["markers"] = _input_record(marker_pairs.file, output_path)
    provenance = {
        "tool": "usdfacekey", "version": __version__, "method": method,
        "weights": "file" if weights_file else ("authored" if isinstance(weights, dict) else "auto"),
        "inputs": inputs,
        "sourceMesh": src.mesh_path, "targetMesh": tgt.mesh_path,
        "regionSource": tgt.region_source,
        "unitScale": float(scale),
        "generated": [g.name for g in generated],
        "training": list(training),
    }
    if corr is not None:
        provenance["correspondence"] = {"key": corr.key, "markers": marker_origin,
                                        "markerCount": len(marker_pairs.source_indices),
                                        "fadeUncovered": bool(fade_uncovered)}
    fmt = "usdc" if output_path and os.path.splitext(output_path)[1].lower() in (".usdc", ".usd") \
        else "usda"
    layer = author_layer(tgt, generated, output_path, provenance, fmt)
    timings["author"] = time.perf_counter() - t3

    summary = {
        "output": os.fspath(output_path) if output_path else None,
        "method": method,
        "generated": [g.name for g in generated],
        "training": list(training),
        "target_only": [n for n in tgt.shape_names if n not in set(source_names)],
        "regions": tgt.region_face_counts(),
        "region_source": tgt.region_source,
        "units": {"source_meters_per_unit": src.meters_per_unit,
                  "target_meters_per_unit": tgt.meters_per_unit, "scale": scale},
        "guards": guards,
        "correspondence": _correspondence_summary(corr_info, tgt, 1000.0 * tgt.meters_per_unit,
                                                  marker_origin),
        "timings": {k: round(v, 3) for k, v in timings.items()},
        "warnings": len(diag.warnings),
        "warning_messages": [str(w) for w in diag.warnings],
    }
    return GenerateResult(layer, summary, list(diag.warnings), src, tgt)


def generate(source, target, output_path=None, **kwargs):
    """Run the job and return the new ``Sdf.Layer`` (not saved). See :func:`run` for options."""
    return run(source, target, output_path, **kwargs).layer


def generate_file(source, target, output_path, force=False, **kwargs) -> GenerateResult:
    """Run the job and save the layer atomically at ``output_path``; returns the result.

    An existing ``output_path`` is replaced only when usdfacekey wrote it (its
    customLayerData provenance says so) or with ``force``; an output that is
    an input (or a layer the inputs use) is refused; a symbolic link at
    ``output_path`` is followed only with ``force`` (see ``usdio.safety``).
    """
    from .usdio.safety import guard_output
    t = time.perf_counter()
    paths = [p for p in (source, target, kwargs.get("markers")) if isinstance(p, (str, os.PathLike))]
    weights = kwargs.get("weights")
    if isinstance(weights, (str, os.PathLike)) and str(weights) != "auto":
        paths.append(weights)
    stages = [p for p in (source, target) if not isinstance(p, (str, os.PathLike))]
    write_path = guard_output(output_path, paths, stages, force=force)
    result = run(source, target, write_path, **kwargs)
    write_path = guard_output(output_path, paths,
                              [c.stage for c in (result.source, result.target) if c is not None],
                              force=force)
    save_layer(result.layer, write_path)
    result.summary["timings"]["write"] = round(time.perf_counter() - t - sum(
        result.summary["timings"].values()), 3)
    return result
