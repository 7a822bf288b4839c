"""Everything a job needs before the engine runs, shared by generate, evaluate and regions.

``prepare_pair(source, target, markers=...)`` reads both characters, picks
the markers (a MARKERS.json, the target's ``facekey:marker*`` attributes, or
``MarkerPairs`` from the API), computes or reuses the correspondence (identity
for the same topology) and brings the source into the target's frame and
units. The result is a :class:`PreparedPair`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..engine.correspondence import (
    Correspondence,
    CorrespondenceError,
    CorrespondenceParams,
    compute_correspondence,
    content_key,
)
from ..errors import Diagnostics, UsdFaceKeyError
from ..usdio.markers import MarkerPairs, read_markers_json
from ..usdio.read import Character, read_character
from ..usdio.safety import input_layer_paths
from .cache import cache_file, load_cached, save_cache


def same_topology(a: Character, b: Character) -> bool:
    """Same points count and the same polygons: the identity correspondence applies."""
    return (a.point_count == b.point_count
            and np.array_equal(a.face_vertex_counts, b.face_vertex_counts)
            and np.array_equal(a.face_vertex_indices, b.face_vertex_indices))


@dataclass
class PreparedPair:
    """A source and a target read and related.

    Attributes
    ----------
    source, target : Character
    markers : MarkerPairs or None
    marker_origin : "file", "usd", "api" or None
    corr : Correspondence or None
        None for the same topology (identity).
    cached : bool
        The correspondence came from the cache.
    correspond_seconds : float
    scale : float
        Source units -> target units (the similarity's scale across topologies).
    source_points : (n_s, 3)
        The source neutral in the target's frame and units.
    timings : dict
    """

    source: Character
    target: Character
    markers: MarkerPairs | None
    marker_origin: str | None
    corr: Correspondence | None
    cached: bool
    correspond_seconds: float
    scale: float
    source_points: np.ndarray
    timings: dict = field(default_factory=dict)

    def to_target(self, offsets: np.ndarray) -> np.ndarray:
        """Source offsets ``(..., n_s, 3)`` in the target's frame and units."""
        offsets = np.asarray(offsets, dtype=np.float64)
        if self.corr is not None:
            return self.corr.similarity.apply_offsets(offsets)
        # Same units: the offsets themselves (x * 1.0 is x), not a second copy of every shape.
        return offsets if self.scale == 1.0 else offsets * self.scale

    @property
    def engine_correspondence(self) -> dict:
        """``correspondence`` and ``vertex_correspondence`` as ``generate_shapes`` takes them."""
        if self.corr is None:
            return {"correspondence": None, "vertex_correspondence": None}
        return {"correspondence": self.corr.triangles, "vertex_correspondence": self.corr.vertices}

    def correspondence_summary(self) -> dict:
        """The JSON summary's ``correspondence`` entry (mm from the target's metersPerUnit)."""
        corr = self.corr
        if corr is None:
            return {"kind": "identity"}
        mm = 1000.0 * self.target.meters_per_unit
        st = corr.stats
        face_covered = np.zeros(self.target.face_count, dtype=bool)
        np.logical_or.at(face_covered, self.target.mesh.triangle_face, corr.covered_triangles)
        names = list(self.target.region_names)
        non_rest = np.array([names[r] != "rest" for r in self.target.face_regions], dtype=bool)
        return {"kind": "markers", "markers": self.marker_origin,
                "marker_count": int(st.get("markers_used", 0)),
                "key": corr.key, "cached": bool(self.cached),
                "seconds": round(self.correspond_seconds, 3),
                "compute_seconds": round(float(st.get("seconds", 0.0)), 3),
                "coverage_triangles": round(float(st["coverage"]), 4),
                "coverage_non_rest_faces": round(float(face_covered[non_rest].mean()), 4)
                if non_rest.any() else None,
                "fit_mean_mm": round(float(st["fit_mean"]) * mm, 4),
                "fit_p95_mm": round(float(st["fit_p95"]) * mm, 4),
                "marker_rms_mm": round(float(st["marker_rms"]) * mm, 4),
                "similarity_scale": float(corr.similarity.scale)}

    def fade_generated(self, offsets: np.ndarray, names, training) -> np.ndarray:
        """Different topology: target parts the source lacks (mouth bag, eye sockets, back of
        the head) rest (``Correspondence.fade_uncovered``); the artist's shapes stay."""
        return fade_generated(self.corr, offsets, names, training)


def fade_generated(corr, offsets, names, training) -> np.ndarray:
    """``offsets (k, n_t, 3)`` faded beyond ``corr``'s footprint, except the ``training`` names."""
    offsets = np.asarray(offsets, dtype=np.float64)
    keep = np.array([n in training for n in names], dtype=bool)
    return np.where(keep[:, None, None], offsets, corr.fade_uncovered(offsets))


def choose_markers(markers, target: Character):
    """``(MarkerPairs or None, origin)``: the API's pairs, a MARKERS.json, or the target's attributes."""
    if isinstance(markers, MarkerPairs):
        return markers, "api"
    if markers:
        return read_markers_json(markers), "file"
    if target.markers is not None:
        return target.markers, "usd"
    return None, None


def correspond(source: Character, target: Character, markers: MarkerPairs | None, cache_path=None,
               say=None, diagnostics: Diagnostics | None = None):
    """``(Correspondence or None, cached)``: identity (None) for the same topology, else
    marker-guided, reused from ``cache_path`` when its content key matches."""
    say = say or (lambda msg: None)
    if same_topology(source, target):
        return None, False
    if markers is None:
        raise UsdFaceKeyError(
            f"topologies differ (source {source.point_count} points / {source.face_count} faces, "
            f"target {target.point_count} points / {target.face_count} faces); pass --markers "
            f"MARKERS.json or author facekey:markerSourceIndices/markerTargetIndices on the target mesh",
            file=target.file, prim_path=target.mesh_path, code="pair.topology_mismatch_no_markers")
    where = {"file": markers.file or target.file, "prim_path": markers.prim_path or target.mesh_path}
    try:
        m = markers.as_markers()
        params = CorrespondenceParams()
        src_pts, src_tris = source.points, source.mesh.triangles
        tgt_pts, tgt_tris = target.points, target.mesh.triangles
        key = content_key(src_pts, src_tris, tgt_pts, tgt_tris, m, params)
        # the cache is checked against these meshes; never written over an input
        cache_path = cache_file(cache_path, key) if cache_path else None   # a folder: one file per key
        warn = (lambda msg: diagnostics.warn(msg, cache_path, code="correspondence.cache")) \
            if diagnostics is not None else None
        sizes = (len(src_pts), len(src_tris), len(tgt_pts), len(tgt_tris))
        corr = load_cached(cache_path, key, sizes, warn) if cache_path else None
        if corr is not None:
            return corr, True
        say(f"computing the correspondence ({len(m)} markers)")
        fresh = compute_correspondence(src_pts, src_tris, tgt_pts, tgt_tris, m, params)
        if cache_path:
            protected = input_layer_paths([source.file, target.file, markers.file],
                                          [c.stage for c in (source, target) if c.stage is not None])
            save_cache(cache_path, fresh, protected, warn)
        # Round-trip through the stored form, so that a fresh and a cached run use
        # exactly the same arrays (byte-identical output either way).
        return Correspondence.from_arrays(fresh.to_arrays()), False
    except CorrespondenceError as e:
        raise UsdFaceKeyError(f"bad markers: {e}", code="markers", **where) from None


def read_pair(source, target, *, source_mesh=None, target_mesh=None, region_primvar=None,
              diagnostics: Diagnostics | None = None, progress=None, target_role="target",
              read_target_regions=True, load_payloads=True, roles=None):
    """``(source, target)`` Characters read from paths or stages (the source's regions are not read).

    ``target_role`` names the target in messages ("target", or "truth" for evaluate); ``roles``
    ``{mesh path or name: role}`` classifies secondary meshes of either (``--role``).
    """
    say = progress or (lambda msg: None)
    diag = diagnostics if diagnostics is not None else Diagnostics()
    say("reading source")
    # A Character already read (batch: the source is read once per worker) is used as it is.
    src = source if isinstance(source, Character) else \
        read_character(source, mesh_path=source_mesh, diagnostics=diag, role="source", read_regions=False,
                       load_payloads=load_payloads, roles=roles)
    say(f"  {src.mesh_path}: {src.point_count} points, {src.face_count} faces, {len(src.shapes)} shapes")
    say(f"reading {target_role}")
    tgt = read_character(target, mesh_path=target_mesh, region_primvar=region_primvar, diagnostics=diag,
                         role=target_role, read_regions=read_target_regions, load_payloads=load_payloads,
                         roles=roles)
    say(f"  {tgt.mesh_path}: {tgt.point_count} points, {tgt.face_count} faces, "
        f"{len(tgt.shapes)} shapes, {len(tgt.region_names)} regions")
    return src, tgt


def relate_pair(src: Character, tgt: Character, markers=None, cache_path=None,
                diagnostics: Diagnostics | None = None, progress=None) -> PreparedPair:
    """Choose the markers, correspond (or reuse the cache) and relate the units of a read pair."""
    say = progress or (lambda msg: None)
    diag = diagnostics if diagnostics is not None else Diagnostics()
    marker_pairs, origin = choose_markers(markers, tgt)
    t1 = time.perf_counter()
    corr, cached = correspond(src, tgt, marker_pairs, cache_path, say, diag)
    seconds = time.perf_counter() - t1
    if markers and corr is None:
        diag.warn("same topology: the markers are not needed and were ignored", marker_pairs.file,
                  code="markers")
    if corr is None:
        scale = src.meters_per_unit / tgt.meters_per_unit
        source_points = src.points * scale
    else:
        # The similarity fitted to the markers brings the source into the target's frame
        # and units (no separate metersPerUnit scaling).
        st, mm = corr.stats, 1000.0 * tgt.meters_per_unit
        say(f"  correspondence ({'cached' if cached else 'computed'}, {seconds:.1f} s): "
            f"{100 * st['coverage']:.1f}% of target triangles covered, "
            f"fit mean {st['fit_mean'] * mm:.3f} mm, p95 {st['fit_p95'] * mm:.3f} mm")
        scale = float(corr.similarity.scale)
        source_points = corr.similarity.apply(src.points)
    return PreparedPair(src, tgt, marker_pairs, origin, corr, cached, seconds, scale, source_points,
                        {"correspond": seconds})


def prepare_pair(source, target, *, markers=None, cache_path=None, diagnostics: Diagnostics | None = None,
                 progress=None, **read_options) -> PreparedPair:
    """``read_pair`` then ``relate_pair``; ``read_options`` are ``read_pair``'s keywords."""
    diag = diagnostics if diagnostics is not None else Diagnostics()
    t0 = time.perf_counter()
    src, tgt = read_pair(source, target, diagnostics=diag, progress=progress, **read_options)
    read_seconds = time.perf_counter() - t0
    pair = relate_pair(src, tgt, markers, cache_path, diag, progress)
    pair.timings = {"read": read_seconds, **pair.timings}
    return pair
