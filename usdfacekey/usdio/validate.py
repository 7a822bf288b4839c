"""Validate face assets without generating anything (``usdfacekey check``).

``check_asset(path_or_stage)`` looks at one asset and ``check_pair(source,
target, markers)`` at a source/target pair; both return a :class:`Report`,
a list of :class:`Finding` (severity ``error`` | ``warning`` | ``info``, a
stable ``code`` such as ``"blendshape.names_targets_length"``, the file, the
prim path, a one-line message and optionally a location such as the first
offending face indices and their count). Unlike the reader, which stops at
the first problem, the checks collect every problem they can find.

Array sizes are compared BEFORE anything is allocated from them (dense
offsets, triangulations, per-face tables), so a hostile file declaring
inconsistent sizes is refused without using memory for it.

Severity policy: an *error* stops ``generate`` before any work; a *warning*
is something the tool handles by a documented policy (degenerate faces are
left out of the deformation energy, isolated points stay at rest,
normalOffsets are ignored, a missing metersPerUnit is taken as 0.01) and is
reported and counted; *info* says what will happen (training samples, shapes
to be generated, where the regions come from).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, UsdGeom, UsdSkel

from ..engine.correspondence import MIN_MARKERS
from ..engine.mesh import bounding_box_diagonal, degenerate_triangles, triangulate, vector_lengths
from ..errors import UsdFaceKeyError
from ..names import check_name_map, match_names
from .budget import bounded_reads
from .jsonfile import load_json
from .markers import has_marker_attributes, parse_markers_json
from .read import DEFAULT_METERS_PER_UNIT
from .stage import attribute_value, choose_mesh, open_stage, summarise

#: Offsets longer than this many mesh bounding-box diagonals are absurd (an error).
ABSURD_OFFSET_DIAGONALS = 10.0
#: How many offending items a finding lists (the count is always complete).
LOCATION_MAX = 20

SEVERITIES = ("error", "warning", "info")


@dataclass
class Finding:
    """One located finding of a check.

    Attributes
    ----------
    severity : "error", "warning" or "info"
    code : str
        Stable identifier, e.g. ``"offsets.point_indices_range"``.
    message : str
    file : str or None
    prim : str or None
        Prim (or property) path, e.g. ``/Head/Geom/Face/jawOpen``.
    location : dict or None
        ``{"kind": "faces", "items": [...first LOCATION_MAX...], "count": N}``.
    """

    severity: str
    code: str
    message: str
    file: str | None = None
    prim: str | None = None
    location: dict | None = None

    def to_dict(self):
        return {"severity": self.severity, "code": self.code, "file": self.file,
                "prim": self.prim, "message": self.message, "location": self.location}

    def headline(self):
        """``file: <prim>: message`` (the one line ``generate`` prints)."""
        parts = [str(x) for x in (self.file, self.prim and f"<{self.prim}>") if x]
        return ": ".join(parts + [self.message])

    def __str__(self):
        text = f"{self.severity}: {self.headline()} [{self.code}]"
        if self.location:
            items = ", ".join(str(i) for i in self.location["items"])
            more = f", ... ({self.location['count']} in all)" \
                if self.location["count"] > len(self.location["items"]) else ""
            text += f"\n    {self.location['kind']}: {items}{more}"
        return text


def locate(kind, items):
    """A location dict of at most LOCATION_MAX items plus the full count."""
    items = np.asarray(items).ravel().tolist() if not isinstance(items, list) else items
    return {"kind": kind, "items": [i if isinstance(i, str) else int(i) for i in items[:LOCATION_MAX]],
            "count": len(items)}


class Report(list):
    """A list of :class:`Finding` with summaries.

    ``unreadable`` is True when a file could not be read at all (exit code 2).
    ``facts`` holds what the checks learnt (shape names, training samples,
    shapes to generate, counts), for the JSON output.
    """

    def __init__(self, findings=()):
        super().__init__(findings)
        self.facts = {}

    def add(self, severity, code, message, file=None, prim=None, location=None):
        assert severity in SEVERITIES, severity
        finding = Finding(severity, code, message, None if file is None else str(file),
                          None if prim is None else str(prim), location)
        self.append(finding)
        return finding

    def error(self, *a, **k):
        return self.add("error", *a, **k)

    def warning(self, *a, **k):
        return self.add("warning", *a, **k)

    def info(self, *a, **k):
        return self.add("info", *a, **k)

    def merge(self, other):
        self.extend(other)
        self.facts.update(other.facts)
        return self

    @property
    def errors(self):
        return [f for f in self if f.severity == "error"]

    @property
    def warnings(self):
        return [f for f in self if f.severity == "warning"]

    @property
    def has_errors(self):
        return any(f.severity == "error" for f in self)

    @property
    def unreadable(self):
        return any(f.code.startswith("file.") and f.severity == "error" for f in self)

    @property
    def exit_code(self):
        """0 clean (warnings allowed), 1 problems, 2 a file could not be read."""
        return 2 if self.unreadable else (1 if self.has_errors else 0)

    def counts(self):
        return {s: sum(1 for f in self if f.severity == s) for s in SEVERITIES}

    def to_json(self, **kwargs):
        return json.dumps({"ok": not self.has_errors, "exit_code": self.exit_code,
                           "counts": self.counts(), "findings": [f.to_dict() for f in self],
                           "facts": self.facts}, **kwargs)

    def format(self, verbose=True):
        """Human-readable report: errors, then warnings, then (if verbose) info."""
        order = {s: i for i, s in enumerate(SEVERITIES)}
        lines = [str(f) for f in sorted(self, key=lambda f: order[f.severity])
                 if verbose or f.severity != "info"]
        c = self.counts()
        lines.append(f"{c['error']} error(s), {c['warning']} warning(s), {c['info']} note(s): "
                     + ("problems found" if self.has_errors else "OK"))
        return "\n".join(lines)


# --------------------------------------------------------------------------- opening


def open_stage_checked(path_or_stage, report, load_payloads=True, role="input"):
    """Open a stage (never saved) or report why not. Returns ``(stage, file)`` or ``(None, file)``."""
    try:
        opened = open_stage(path_or_stage, role, load_payloads)
    except UsdFaceKeyError as e:
        report.error(e.code, e.message, e.file)
        return None, e.file
    for code, message in opened.notes:
        report.warning(code, message, opened.file)
    return opened.stage, opened.file


# --------------------------------------------------------------------------- one asset


@dataclass
class AssetFacts:
    """What :func:`_check_asset` learnt, for the pair checks."""

    file: str | None = None
    stage: object = None
    mesh_path: str | None = None
    point_count: int = 0
    face_count: int = 0
    counts: np.ndarray | None = None
    indices: np.ndarray | None = None
    names: list = field(default_factory=list)
    meters_per_unit: float | None = None
    usable: bool = False


def _choose_mesh(stage, file, mesh_path, report):
    try:
        return choose_mesh(stage, file, mesh_path)
    except UsdFaceKeyError as e:
        candidates = (e.details or {}).get("candidates")
        if candidates:   # the complete list goes to the location, not the headline
            report.error(e.code, "several face meshes; choose one with --mesh PRIMPATH", file,
                         location=locate("meshes", candidates))
        else:
            report.error(e.code, e.message, e.file, e.prim_path)
        return None


def polygon_edges(counts, indices):
    """Undirected and directed edges of polygons: ``(e, 2)`` sorted pairs, ``(e, 2)`` directed, face id."""
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    face = np.repeat(np.arange(len(counts), dtype=np.int64), counts)
    pos = np.arange(len(indices), dtype=np.int64)
    last = (starts + counts - 1)[face]
    nxt = np.where(pos == last, starts[face], pos + 1)
    directed = np.stack([indices, indices[nxt]], axis=1)
    return np.sort(directed, axis=1), directed, face


def _check_mesh(prim, file, report, facts):
    path = str(prim.GetPath())
    mesh = UsdGeom.Mesh(prim)
    pts = attribute_value(mesh.GetPointsAttr())
    if pts is None or len(pts) == 0:
        report.error("mesh.no_points", "mesh has no points", file, path)
        return None
    points = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    n = len(points)
    facts.point_count = n
    bad = np.flatnonzero(~np.all(np.isfinite(points), axis=1))
    if bad.size:
        report.error("mesh.points_not_finite", f"{bad.size} point(s) are NaN or infinite", file,
                     path, locate("points", bad))
    counts_v = attribute_value(mesh.GetFaceVertexCountsAttr())
    indices_v = attribute_value(mesh.GetFaceVertexIndicesAttr())
    if not counts_v:
        report.error("mesh.no_faces", "mesh has no faces (faceVertexCounts is empty)", file, path)
        return None
    # Sizes first: nothing is allocated from inconsistent sizes.
    n_counts, n_indices = len(counts_v), len(indices_v or [])
    ok, reason = UsdGeom.Mesh.ValidateTopology(indices_v or [], counts_v, n)
    counts = np.asarray(counts_v, dtype=np.int64)
    if counts.min() < 0 or int(counts.sum()) != n_indices:
        report.error("mesh.topology", f"invalid topology: faceVertexCounts sums to "
                     f"{int(counts[counts > 0].sum())} but faceVertexIndices has {n_indices} entries"
                     if counts.min() >= 0 else
                     f"invalid topology: faceVertexCounts holds negative counts (faces "
                     f"{summarise(np.flatnonzero(counts < 0).tolist())})", file, path)
        return None
    indices = np.asarray(indices_v, dtype=np.int64)
    out = np.flatnonzero((indices < 0) | (indices >= n))
    if out.size:
        report.error("mesh.topology", f"invalid topology: faceVertexIndices out of range [0, {n}) "
                     f"({reason})", file, path, locate("indices", indices[out].tolist()))
        return None
    if not ok:
        report.error("mesh.topology", f"invalid topology: {reason}", file, path)
        return None
    facts.face_count, facts.counts, facts.indices = n_counts, counts, indices

    small = np.flatnonzero(counts < 3)
    if small.size:
        report.warning("mesh.degenerate_faces", f"{small.size} face(s) have fewer than 3 vertices "
                       f"(ignored)", file, path, locate("faces", small))
    orientation = mesh.GetOrientationAttr().Get()
    triangles, tri_face = triangulate(counts, indices, n, orientation == UsdGeom.Tokens.leftHanded)
    if len(triangles) == 0:
        report.error("mesh.no_triangles", "mesh has no triangles (every face has fewer than 3 "
                     "vertices)", file, path)
        return None
    finite_points = np.where(np.isfinite(points), points, 0.0)
    degenerate = degenerate_triangles(finite_points, triangles)
    # A polygon is degenerate when it repeats a vertex or all its fan triangles are degenerate.
    edges, directed, edge_face = polygon_edges(counts, indices)
    repeated_faces = np.unique(edge_face[edges[:, 0] == edges[:, 1]])
    tri_per_face = np.bincount(tri_face, minlength=n_counts)
    deg_per_face = np.bincount(tri_face, weights=degenerate.astype(np.float64), minlength=n_counts)
    zero_area = np.flatnonzero((tri_per_face > 0) & (deg_per_face == tri_per_face))
    zero_area = np.setdiff1d(zero_area, repeated_faces)
    if repeated_faces.size:
        report.warning("mesh.repeated_vertex_faces", f"{repeated_faces.size} face(s) repeat a vertex; "
                       f"their degenerate triangles are left out of the deformation energy",
                       file, path, locate("faces", repeated_faces))
    if zero_area.size:
        report.warning("mesh.zero_area_faces", f"{zero_area.size} face(s) have (near) zero area; "
                       f"they are left out of the deformation energy and move with their "
                       f"neighbours", file, path, locate("faces", zero_area))
    if degenerate.all():
        report.error("mesh.all_degenerate", "every triangle of the mesh is degenerate", file, path)
    # Non-manifold edges: an edge shared by more than two faces.
    proper = edges[:, 0] != edges[:, 1]
    key = edges[proper, 0] * np.int64(n) + edges[proper, 1]
    uniq, inverse, ecount = np.unique(key, return_inverse=True, return_counts=True)
    nonmanifold = np.flatnonzero(ecount > 2)
    if nonmanifold.size:
        faces = np.unique(edge_face[proper][np.isin(inverse, nonmanifold)])
        pairs = [f"{int(u // n)}-{int(u % n)}" for u in uniq[nonmanifold]]
        report.warning("mesh.non_manifold_edges", f"{nonmanifold.size} non-manifold edge(s) (shared "
                       f"by more than two faces), on {faces.size} face(s)", file, path,
                       locate("edges", pairs))
    dkey = directed[proper, 0] * np.int64(n) + directed[proper, 1]
    _, dcount = np.unique(dkey, return_counts=True)
    flipped = int((dcount > 1).sum())
    if flipped and not nonmanifold.size:
        report.warning("mesh.inconsistent_winding", f"{flipped} edge(s) are traversed twice in the "
                       f"same direction (neighbouring faces wound inconsistently)", file, path)
    used = np.zeros(n, dtype=bool)
    used[indices] = True
    isolated = np.flatnonzero(~used)
    if isolated.size:
        report.warning("mesh.isolated_points", f"{isolated.size} point(s) belong to no face; they "
                       f"stay at rest in generated shapes", file, path, locate("points", isolated))
    return points


def _check_shapes(stage, prim, points, file, report, facts):
    path = str(prim.GetPath())
    n = len(points)
    binding = UsdSkel.BindingAPI(prim)
    names_attr = binding.GetBlendShapesAttr()
    names = [str(x) for x in (names_attr.Get() or [])] if names_attr else []
    rel = binding.GetBlendShapeTargetsRel()
    targets = [str(t) for t in (rel.GetForwardedTargets() if rel else [])]
    facts.names = names
    if not names and not targets:
        report.warning("blendshape.none", "mesh has no blend shapes (skel:blendShapes is empty)",
                       file, path)
        return
    lists_ok = True
    if len(names) != len(targets):
        report.error("blendshape.names_targets_length", f"skel:blendShapes has {len(names)} names "
                     f"but skel:blendShapeTargets has {len(targets)} targets (they must pair up one "
                     f"to one, in order)", file, path)
        lists_ok = False
    dupes = _repeated(names)
    if dupes:
        report.error("blendshape.duplicate_names", "duplicate names in skel:blendShapes",
                     file, path, locate("names", dupes))
    tdupes = _repeated(targets)
    if tdupes:
        report.warning("blendshape.duplicate_targets", "the same BlendShape prim is targeted by "
                       "several names", file, path, locate("targets", tdupes))
    diagonal = bounding_box_diagonal(np.where(np.isfinite(points), points, 0.0))
    limit = ABSURD_OFFSET_DIAGONALS * diagonal
    for i, target in enumerate(targets):
        name = names[i] if lists_ok or i < len(names) else f"<target {i}>"
        bprim = stage.GetPrimAtPath(target)
        if not bprim or not bprim.IsValid():
            report.error("blendshape.missing_prim", f"blend shape '{name}' targets a missing prim",
                         file, target)
            continue
        if not bprim.IsA(UsdSkel.BlendShape):
            report.error("blendshape.not_a_blendshape", f"blend shape '{name}' targets a "
                         f"{bprim.GetTypeName() or 'typeless'} prim, not a BlendShape", file, target)
            continue
        bs = UsdSkel.BlendShape(bprim)
        pi_v = attribute_value(bs.GetPointIndicesAttr())
        pi = None
        if pi_v is not None and bs.GetPointIndicesAttr().HasAuthoredValue():
            pi = np.asarray(pi_v, dtype=np.int64)
            bad = np.flatnonzero((pi < 0) | (pi >= n))
            if bad.size:
                report.error("offsets.point_indices_range", f"'{name}': {bad.size} pointIndices out "
                             f"of range [0, {n})", file, target, locate("pointIndices", pi[bad]))
            distinct = _distinct_count(pi, n, bad.size == 0)
            if distinct != pi.size:
                report.warning("offsets.duplicate_point_indices", f"'{name}': pointIndices repeat "
                               f"{pi.size - distinct} point(s); their offsets are summed",
                               file, target)
        _check_offsets(attribute_value(bs.GetOffsetsAttr()), pi, n, limit, diagonal, file, target,
                       f"'{name}' offsets", report, required=True)
        if bs.GetNormalOffsetsAttr().HasAuthoredValue():
            report.info("blendshape.normal_offsets_ignored", f"'{name}': normalOffsets are ignored "
                        f"(normals are recomputed)", file, target)
        weights = []
        for ib in bs.GetInbetweens():
            attr = ib.GetAttr()
            w = ib.GetWeight()
            what = f"'{name}' inbetween {attr.GetName().split(':', 1)[-1]}"
            if w is None or not np.isfinite(w):
                report.error("inbetween.weight", f"{what} has no finite weight", file, target)
            else:
                if not 0.0 < w < 1.0:
                    report.warning("inbetween.weight_range", f"{what} has weight {w}, outside (0, 1) "
                                   f"where UsdSkel places inbetweens", file, target)
                if w in weights:
                    report.error("inbetween.duplicate_weight", f"{what} repeats weight {w}",
                                 file, target)
                weights.append(w)
            _check_offsets(attribute_value(attr), pi, n, limit, diagonal, file, target, what, report,
                           required=True)


def _distinct_count(indices: np.ndarray, n: int, in_range: bool) -> int:
    """How many distinct values ``indices`` (int64) holds: by marking them in ``[0, n)`` when they all
    lie there (no sort: 148k-point shapes took 20 ms each in ``np.unique``), else by ``np.unique``."""
    if in_range:
        seen = np.zeros(n, dtype=bool)
        seen[indices] = True
        return int(np.count_nonzero(seen))
    return int(np.unique(indices).size)


def _check_offsets(value, pi, n, limit, diagonal, file, target, what, report, required):
    if value is None:
        if required:
            report.error("offsets.missing", f"{what}: no value authored", file, target)
        return
    expected = n if pi is None else len(pi)
    if len(value) != expected:
        base = "the mesh's points" if pi is None else "pointIndices"
        report.error("offsets.length", f"{what}: {len(value)} entries but {base} has {expected}",
                     file, target)
        return
    off = np.asarray(value, dtype=np.float64).reshape(-1, 3)
    # The rows only when some value is not finite (a reduction over rows of 3 is slow).
    bad = np.flatnonzero(~np.all(np.isfinite(off), axis=1)) if not np.isfinite(off).all() else np.zeros(0, int)
    if bad.size:
        report.error("offsets.not_finite", f"{what}: {bad.size} offset(s) are NaN or infinite",
                     file, target, locate("points", bad if pi is None else pi[bad]))
        off = np.where(np.isfinite(off), off, 0.0)
    length = vector_lengths(off)        # np.linalg.norm's numbers
    huge = np.flatnonzero(length > limit)
    if huge.size and diagonal > 0:
        report.error("offsets.absurd_magnitude", f"{what}: {huge.size} offset(s) longer than "
                     f"{ABSURD_OFFSET_DIAGONALS:g}x the mesh's bounding-box diagonal "
                     f"(max {length.max():.4g}, diagonal {diagonal:.4g})", file, target,
                     locate("points", huge if pi is None else pi[huge]))


def _check_regions(prim, face_count, file, region_primvar, report):
    path = str(prim.GetPath())
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(region_primvar)
    subsets = UsdGeom.Subset.GetGeomSubsets(UsdGeom.Imageable(prim), UsdGeom.Tokens.face,
                                            region_primvar)
    if pv and pv.HasAuthoredValue():
        where = f"{path}.{pv.GetAttr().GetName()}"
        if subsets:
            report.info("regions.both", f"both a primvar and a GeomSubset family "
                        f"'{region_primvar}' exist; the primvar is used", file, path)
        interp = pv.GetInterpolation()
        if interp != UsdGeom.Tokens.uniform:
            report.error("regions.interpolation", f"region primvar '{region_primvar}' has "
                         f"interpolation '{interp}', expected 'uniform' (one value per face)",
                         file, where)
        scalar = pv.GetTypeName().scalarType
        if scalar not in (Sdf.ValueTypeNames.Token, Sdf.ValueTypeNames.String, Sdf.ValueTypeNames.Int,
                          Sdf.ValueTypeNames.UInt, Sdf.ValueTypeNames.Int64, Sdf.ValueTypeNames.UChar):
            report.error("regions.type", f"region primvar '{region_primvar}' has type "
                         f"{pv.GetTypeName()}; expected token[], string[] or int[]", file, where)
            return
        values = list(pv.Get() or [])
        if pv.IsIndexed():
            idx_v = pv.GetIndices()
            if len(idx_v) != face_count:
                report.error("regions.length", f"region primvar '{region_primvar}' has "
                             f"{len(idx_v)} indices but the mesh has {face_count} faces", file, where)
                return
            idx = np.asarray(idx_v, dtype=np.int64)
            bad = np.flatnonzero((idx < 0) | (idx >= len(values)))
            if bad.size:
                report.error("regions.unassigned_faces", f"{bad.size} face(s) are in no region "
                             f"(index out of range [0, {len(values)}))", file, where,
                             locate("faces", bad))
            used = np.bincount(idx[(idx >= 0) & (idx < len(values))], minlength=len(values))
            labels = [str(v) for v in values]
            per_name = {}
            for v, c in zip(labels, used):
                per_name[v] = per_name.get(v, 0) + int(c)
        else:
            if len(values) != face_count:
                report.error("regions.length", f"region primvar '{region_primvar}' has "
                             f"{len(values)} values but the mesh has {face_count} faces", file, where)
                return
            per_name = {}
            for v in values:
                per_name[str(v)] = per_name.get(str(v), 0) + 1
        empty = [k for k, c in per_name.items() if c == 0]
        if empty:
            report.warning("regions.empty", f"{len(empty)} region(s) have no faces", file, where,
                           locate("regions", empty))
        report.facts_regions = per_name
        report.info("regions.summary", f"{len(per_name) - len(empty)} regions from primvar "
                    f"'{region_primvar}': " + ", ".join(f"{k} {c}" for k, c in per_name.items() if c),
                    file, where)
        return
    if subsets:
        family_type = UsdGeom.Subset.GetFamilyType(UsdGeom.Imageable(prim), region_primvar)
        if family_type != UsdGeom.Tokens.partition:
            report.warning("regions.family_type", f"GeomSubset family '{region_primvar}' has "
                           f"familyType '{family_type}', not 'partition'", file, path)
        owner = np.full(face_count, -1, dtype=np.int64)
        twice = set()
        per_name = {}
        for k, subset in enumerate(subsets):
            spath = str(subset.GetPath())
            idx = np.asarray(subset.GetIndicesAttr().Get() or [], dtype=np.int64)
            bad = idx[(idx < 0) | (idx >= face_count)]
            if bad.size:
                report.error("regions.subset_indices_range", f"GeomSubset indices out of range "
                             f"[0, {face_count})", file, spath, locate("faces", bad))
            idx = idx[(idx >= 0) & (idx < face_count)]
            twice.update(idx[owner[idx] >= 0].tolist())
            owner[idx] = k
            per_name[subset.GetPrim().GetName()] = int(idx.size)
            if idx.size == 0:
                report.warning("regions.empty", "GeomSubset region has no faces", file, spath)
        if twice:
            report.error("regions.face_in_two_regions", f"{len(twice)} face(s) are in two regions "
                         f"of GeomSubset family '{region_primvar}'", file, path,
                         locate("faces", sorted(twice)))
        none = np.flatnonzero(owner < 0)
        if none.size:
            report.error("regions.unassigned_faces", f"{none.size} face(s) are in no region of "
                         f"GeomSubset family '{region_primvar}'", file, path, locate("faces", none))
        if not twice and not none.size:
            valid, reason = UsdGeom.Subset.ValidateFamily(UsdGeom.Imageable(prim),
                                                          UsdGeom.Tokens.face, region_primvar)
            if not valid:
                report.error("regions.subset_family", f"GeomSubset family '{region_primvar}' is "
                             f"not valid: {' '.join(str(reason).split())}", file, path)
        report.info("regions.summary", f"{len(per_name)} regions from GeomSubset family "
                    f"'{region_primvar}': " + ", ".join(f"{k} {c}" for k, c in per_name.items()),
                    file, path)
        return
    report.info("regions.none", f"no region data (primvar or GeomSubset family "
                f"'{region_primvar}'); the whole face is one region", file, path)


@bounded_reads   # declared sizes bounded by the file size
def _check_asset(path_or_stage, region_primvar="faceRegion", mesh_path=None, load_payloads=True,
                 role="input", regions=True):
    report = Report()
    facts = AssetFacts()
    stage, file = open_stage_checked(path_or_stage, report, load_payloads, role)
    facts.file, facts.stage = file, stage
    if stage is None:
        return report, facts
    if stage.HasAuthoredMetadata(UsdGeom.Tokens.metersPerUnit):
        mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
        if not (np.isfinite(mpu) and mpu > 0):
            report.error("units.meters_per_unit", f"metersPerUnit is {mpu}; it must be positive",
                         file)
        facts.meters_per_unit = mpu
    else:
        report.warning("units.missing_meters_per_unit", f"stage has no metersPerUnit; "
                       f"{DEFAULT_METERS_PER_UNIT} (centimetres) is assumed", file)
        facts.meters_per_unit = DEFAULT_METERS_PER_UNIT
    prim = _choose_mesh(stage, file, mesh_path, report)
    if prim is None:
        composed = [f for f in report if f.code.startswith("stage.")]
        if composed and report.errors:   # say why the mesh may be missing
            report.errors[-1].message += f" (note: {composed[0].message})"
        return report, facts
    facts.mesh_path = str(prim.GetPath())
    points = _check_mesh(prim, file, report, facts)
    if points is None:
        return report, facts
    _check_shapes(stage, prim, points, file, report, facts)
    if regions and facts.counts is not None:
        _check_regions(prim, facts.face_count, file, region_primvar, report)
    facts.usable = not report.has_errors
    report.facts = {"file": file, "mesh": facts.mesh_path, "points": facts.point_count,
                    "faces": facts.face_count, "shapes": list(facts.names),
                    "meters_per_unit": facts.meters_per_unit}
    if getattr(report, "facts_regions", None) is not None:
        report.facts["regions"] = report.facts_regions
    return report, facts


def check_asset(path_or_stage, region_primvar="faceRegion", mesh_path=None, load_payloads=True):
    """Check one asset; returns a :class:`Report` (``report.stage`` keeps the stage alive).

    Parameters
    ----------
    path_or_stage : str, os.PathLike or Usd.Stage
    region_primvar : str
        Region primvar / GeomSubset family name.
    mesh_path : str, optional
        The face mesh, when a stage has several.
    load_payloads : bool
        False opens with ``Usd.Stage.LoadNone``.
    """
    report, facts = _check_asset(path_or_stage, region_primvar, mesh_path, load_payloads)
    report.stage = facts.stage
    return report


# --------------------------------------------------------------------------- markers


def check_markers(path, report, source_points=None, target_points=None, mesh_paths=(None, None)):
    """Check a MARKERS.json (format of markers_ict_makehuman.json); ranges when counts are given.

    ``mesh_paths``: the source and target mesh prims, named in range errors. Returns the
    ``ParsedMarkers``, or None when the file as a whole cannot be read.
    """
    path = os.fspath(path)
    try:
        parsed = parse_markers_json(path)
    except UsdFaceKeyError as e:
        report.error(e.code, e.message, path)
        return None
    if parsed.bad_entries:
        report.error("markers.format", f"{len(parsed.bad_entries)} marker(s) lack integer 'source' and "
                     f"'target' point indices", path, location=locate("markers", parsed.bad_entries))
    names = parsed.names
    arr = parsed.pairs
    between = f" (markers from <{mesh_paths[0]}> to <{mesh_paths[1]}>)" if all(mesh_paths) else ""
    if len(arr) < MIN_MARKERS:
        report.error("markers.too_few", f"{len(arr)} marker(s); at least {MIN_MARKERS} are "
                     f"needed{between}", path)
    for col, side, n in ((0, "source", source_points), (1, "target", target_points)):
        if not len(arr):
            continue
        if n is not None:
            out = np.flatnonzero((arr[:, col] < 0) | (arr[:, col] >= n))
            if out.size:
                report.error("markers.range", f"{out.size} marker(s) have {side} point indices out "
                             f"of range [0, {n}){between}", path, location=locate(
                                 "markers", [f"{names[i]}={arr[i, col]}" for i in out]))
        elif (arr[:, col] < 0).any():
            out = np.flatnonzero(arr[:, col] < 0)
            report.error("markers.range", f"{out.size} marker(s) have negative {side} point "
                         f"indices", path, location=locate(
                             "markers", [f"{names[i]}={arr[i, col]}" for i in out]))
        vals, cnt = np.unique(arr[:, col], return_counts=True)
        dup = vals[cnt > 1]
        if dup.size:
            report.error("markers.duplicate", f"duplicated markers: {dup.size} {side} point(s) "
                         f"are used by several markers{between}", path, location=locate("points", dup))
    dn = sorted(_repeated(names))
    if dn:
        report.warning("markers.duplicate_names", "marker names repeat", path,
                       location=locate("names", dn))
    return parsed


# --------------------------------------------------------------------------- pair


def _repeated(items) -> list:
    """Items that occur more than once, each listed once, in order of first repeat."""
    seen, repeated = set(), []
    for item in items:
        if item in seen and item not in repeated:
            repeated.append(item)
        seen.add(item)
    return repeated


def _has_authored_markers(asset) -> bool:
    """The target mesh carries marker pairs through the schema (``facekey:marker*``)."""
    return bool(asset.stage and asset.mesh_path and has_marker_attributes(asset.stage.GetPrimAtPath(asset.mesh_path)))


def check_pair(source, target, markers=None, region_primvar="faceRegion", source_mesh=None,
               target_mesh=None, load_payloads=True, method="mapped", shapes=None, name_map=None):
    """Check a source/target pair; returns a :class:`Report`.

    Besides each asset's checks (the source's regions are not used and not
    checked), it says which target shapes serve as training samples (names
    matching source shapes) and which source shapes will be generated. No
    shape name in common is an error for the mapped method; different
    topologies without markers are an error.

    ``report.stages`` keeps ``(source_stage, target_stage)`` alive.
    """
    src_report, src = _check_asset(source, region_primvar, source_mesh, load_payloads, "source",
                                   regions=False)
    tgt_report, tgt = _check_asset(target, region_primvar, target_mesh, load_payloads, "target")
    report = Report()
    report.extend(src_report)
    report.extend(tgt_report)
    report.facts = {"source": src_report.facts, "target": tgt_report.facts}
    report.stages = (src.stage, tgt.stage)
    same_file = (src.file and tgt.file and os.path.exists(src.file) and os.path.exists(tgt.file)
                 and os.path.samefile(src.file, tgt.file))
    if same_file:
        report.warning("pair.same_file", "source and target are the same file", tgt.file)
    parsed = None
    if markers is not None:
        parsed = check_markers(markers, report, src.point_count if src.counts is not None else None,
                               tgt.point_count if tgt.counts is not None else None,
                               (src.mesh_path, tgt.mesh_path))
    swapped = _markers_name_swapped(parsed, src.file, tgt.file)
    if swapped:
        report.error("pair.swapped", swapped, os.fspath(markers))
    if src.counts is None or tgt.counts is None:
        return report
    same_topology = (src.point_count == tgt.point_count and np.array_equal(src.counts, tgt.counts)
                     and np.array_equal(src.indices, tgt.indices))
    report.facts["same_topology"] = bool(same_topology)
    if not same_topology:
        what = (f"source {src.point_count} points / {src.face_count} faces, target "
                f"{tgt.point_count} points / {tgt.face_count} faces")
        if markers is None and not _has_authored_markers(tgt):
            report.error("pair.topology_mismatch_no_markers", f"topologies differ ({what}); pass "
                         f"--markers MARKERS.json, or author facekey:markerSourceIndices and "
                         f"facekey:markerTargetIndices on the target mesh, for a marker-guided "
                         f"correspondence", tgt.file, tgt.mesh_path)
        else:
            report.info("pair.topology_marker_guided", f"topologies differ ({what}); the markers "
                        f"guide the correspondence", tgt.file, tgt.mesh_path)
    elif markers is not None:
        report.info("pair.markers_unused", "same topology: the markers are not needed (identity "
                    "correspondence)", os.fspath(markers))
    src_names = list(src.names)
    # the name-matching rule (usdfacekey.names): map, exact, then prefix/case ignored
    match = match_names(src_names, list(tgt.names), _name_map(name_map, src_names, list(tgt.names), report))
    training = list(match.pairs)
    wanted = [x for x in src_names if x not in match.pairs]
    for s, t in match.by_rule().items():
        report.info("names.matched", f"source shape '{s}' is trained by target shape '{t}' "
                    f"({'--name-map' if match.how[s] == 'map' else 'prefix and case ignored'})", tgt.file,
                    tgt.mesh_path)
    for key, ss, ts in match.ambiguous:
        report.warning("names.ambiguous", f"shape names {', '.join(ss)} (source) and {', '.join(ts)} (target) "
                       f"match only ignoring prefix and case, ambiguously; none is paired (use --name-map)",
                       tgt.file, tgt.mesh_path)
    if shapes is not None:
        unknown = [s for s in shapes if s not in src_names]
        if unknown:
            report.error("pair.unknown_shapes", "--shapes names shapes the source does not have",
                         src.file, src.mesh_path, locate("shapes", unknown))
        wanted = [x for x in wanted if x in set(shapes)]
    target_only = [x for x in tgt.names if x not in set(match.pairs.values())]
    report.facts.update({"training": training, "generated": wanted, "target_only": target_only})
    if not training:
        (report.error if method == "mapped" else report.info)(
            "pair.no_common_shapes", "no shape names in common: no target BlendShape is named like a "
            "source shape, so there are no training shapes"
            + (" (use --method transfer for plain deformation transfer)" if method == "mapped" else ""),
            tgt.file, tgt.mesh_path)
    else:
        report.info("pair.training", f"{len(training)} target shape(s) serve as training samples",
                    tgt.file, tgt.mesh_path, locate("shapes", training))
    if wanted:
        report.info("pair.generated", f"{len(wanted)} source shape(s) will be generated",
                    src.file, src.mesh_path, locate("shapes", wanted))
    elif src_names and len(tgt.names) > len(match.pairs) and shapes is None:
        # the target has every source shape and more: almost surely SOURCE and TARGET swapped
        report.error("pair.swapped", f"nothing to generate, and the target has {len(tgt.names) - len(match.pairs)} "
                     f"shape(s) the source lacks: are SOURCE and TARGET swapped? (usage: generate SOURCE TARGET, "
                     f"the source has the full shape set)", tgt.file, tgt.mesh_path)
    elif src_names:
        report.warning("pair.nothing_to_generate", "nothing to generate: the target already has "
                       "every source shape", tgt.file, tgt.mesh_path)
    if target_only:
        report.info("pair.target_only", f"{len(target_only)} target shape(s) have no source shape "
                    f"and are left alone", tgt.file, tgt.mesh_path, locate("shapes", target_only))
    if src.meters_per_unit and tgt.meters_per_unit and src.meters_per_unit != tgt.meters_per_unit:
        report.info("units.scaled", f"units differ (source metersPerUnit {src.meters_per_unit:g}, "
                    f"target {tgt.meters_per_unit:g}); the source is scaled by "
                    f"{src.meters_per_unit / tgt.meters_per_unit:g}", tgt.file)
    return report


def _markers_name_swapped(parsed, source_file, target_file) -> str | None:
    """A message when MARKERS.json's "source"/"target" file names are the given target/source."""
    if parsed is None or None in parsed.named_files or not source_file or not target_file:
        return None
    base = os.path.basename
    named_s, named_t = map(base, parsed.named_files)
    if named_s != named_t and named_s == base(target_file) and named_t == base(source_file):
        return (f"the markers file pairs source {parsed.named_files[0]} with target {parsed.named_files[1]}, "
                f"but they were given the other way round: are SOURCE and TARGET swapped? "
                f"(usage: generate SOURCE TARGET)")
    return None


def _name_map(name_map, source_names, target_names, report) -> dict:
    """A --name-map MAP.json (or dict) checked against the pair; problems are errors of the report."""
    if name_map is None:
        return {}
    path = os.fspath(name_map) if isinstance(name_map, (str, os.PathLike)) else None
    try:
        data = load_json(path, "names") if path else name_map
    except UsdFaceKeyError as e:
        report.error(e.code, e.message, e.file)
        return {}
    problems = check_name_map(data, source_names, target_names)
    for p in problems:
        report.error("names.map", p, path)
    return {} if problems else dict(data)


def preflight(source, target, markers=None, region_primvar=None, source_mesh=None,
              target_mesh=None, load_payloads=True, method="mapped", shapes=None, warn=None, name_map=None):
    """Validate a generate job before any work.

    Returns
    -------
    report : Report
        ``report.stages`` holds the opened (source, target) stages.

    Raises
    ------
    UsdFaceKeyError
        The first error, located (file, prim, problem), with the count of the others.
    """
    report = check_pair(source, target, markers=markers, region_primvar=region_primvar or "faceRegion",
                        source_mesh=source_mesh, target_mesh=target_mesh,
                        load_payloads=load_payloads, method=method, shapes=shapes, name_map=name_map)
    errors = report.errors
    if errors:
        first = errors[0]
        more = (f" (and {len(errors) - 1} more problem(s); run 'usdfacekey check SOURCE TARGET' "
                f"for the full report)") if len(errors) > 1 else ""
        loc = first.location
        where = ""
        if loc and loc.get("items"):
            items = ", ".join(str(i) for i in loc["items"][:5])
            where = f" [{loc['kind']}: {items}{', ...' if loc['count'] > 5 else ''}]"
        raise UsdFaceKeyError(first.message + where + more, file=first.file, prim_path=first.prim,
                              code=first.code, details={"report": report.to_json()})
    if warn is not None:
        for w in report.warnings:
            warn(f"warning: {w.headline()}")
    return report
