"""Contacts: eyelid margins and lip lines, how far they are apart, and keeping them so.

Deformation transfer does not know that a blink closes an eye or that
``mouthClose`` seals the lips over an open jaw; different lid and lip geometry
makes it miss. This module finds the contact lines on a mesh, measures them in
every shape, and corrects a generated shape where the source closes and the
target does not (or where the target crosses and the source does not).

Features (``FEATURES``): per eye the upper and lower lid margin, for the mouth
the upper and lower inner lip line. Each margin is an ordered vertex path from
one corner to the other.

Detection (``find_contacts``): the margin is where the skin rolls over into the
eye socket or the mouth, i.e. where the surface normal points down (upper
margin) or up (lower margin). Each margin is the cheapest edge path between the
feature's two corners with edge cost ``length * (1.5 - n . d)^2``, ``d`` the
downward direction for an upper margin and upward for a lower one (edges whose
normals face the other way cost up to 25 times more), so the two paths part and
follow the two margins. Corners, and centre points that orient the feature, come
from landmark markers by their standard names (``MARKER_HINTS``), else from the
mesh's hole loops (an open eye or mouth: the hole's extremes), else the feature
is not found (``Contacts.problems`` says why; nothing raises). An authored
override (``int[] facekey:contact:<margin>`` on the mesh, read by
``usdio.contacts``) replaces the automatic path. Vertical: from the mouth
corners towards the eye corners when both are known.

Measurement (``ContactFeature.gaps``): along the corner-to-corner axis the
margins are sampled at ``SAMPLES`` fixed fractions of the central part (the
corners always meet), with interpolation weights fixed at rest (material
points). The signed gap at a sample is ``(upper - lower) . up`` with ``up`` the
feature's rest vertical; negative means crossed (pressed lips, rolled lips).
The lid gap of a shape is the smallest sample gap, the lip opening the
median, the crossings the samples whose gap is below ``-CROSSING_TOLERANCE``.

Correction (``desired_gaps``, ``ContactSolver``, ``carry_contacts``): see their docstrings.

How the constants were chosen: on ICT -> MakeHuman with the blinks held out
(trained on the other 6 of the 8 training shapes; ``benchmarks/bench_contacts.py
--sweep``), confirmed with all 8 trained and on MakeHuman -> ICT (markers
swapped). ``ACTIVE_FRACTION`` went 0.1% -> 1% -> 2%: below 2% corrections of
0.2-0.5 mm at the mouth corners (``mouthFrown*``) made those shapes 5% worse in
RMS, at 2% no shape is worse. ``PRESS_FRACTION``: ICT's fixed inner-lip
vertices read its own ``jawOpen`` + ``mouthClose`` as -8.6 mm (the lips
compress and roll), MakeHuman's artist seals at +0.1 mm; 1% of the mouth width
(0.44 mm) is about MakeHuman's ``mouthPress*`` (-0.44 mm). ``DEFAULT_WEIGHT`` and
``DEFAULT_FALLOFF`` were swept over 1-100 and 0.5-1.5: the figures move by less
than 0.1 mm and no shape gets worse anywhere in that range (mean RMS ratio
0.990-0.994), so the values sit in its middle. On the same topology the step is
off (``method.apply_contacts``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.sparse.linalg import splu

from .correspondence import boundary_loops, vertex_normals
from .mesh import degenerate_triangles
from .transfer import gradient_operator

#: feature -> (upper margin, lower margin); the margin names are the override attributes'
#: ``facekey:contact:<margin>``.
FEATURES = {"eyeLeft": ("upperLidLeft", "lowerLidLeft"),
            "eyeRight": ("upperLidRight", "lowerLidRight"),
            "lips": ("upperLip", "lowerLip")}
MARGINS = tuple(m for pair in FEATURES.values() for m in pair)
#: What a feature's figure is: ``min`` over samples for lids, clamped at 0 (the lid
#: gap: how far the eye stays open where it is closed most; lids that overlap are
#: closed, their overlap is counted as crossings), ``median`` for lips (the lip
#: opening, negative when pressed or rolled; one corner can stay open).
FIGURE = {"eyeLeft": "min", "eyeRight": "min", "lips": "median"}
#: Why the contact step is off on the same topology (``method.apply_contacts``; the job's summary says it).
SAME_TOPOLOGY_CONTACTS = "same topology: the transfer carries the source's contacts"

#: Marker names (markers_ict_makehuman.json / FaceKeySettingsAPI) that hint each feature:
#: (corner A, corner B, upper centre candidates, lower centre candidates); the first
#: centre marker present orients the feature (which side is up).
MARKER_HINTS = {
    "eyeLeft": ("eyeInnerLeft", "eyeOuterLeft", ("upperLidLeft",), ("lowerLidLeft",)),
    "eyeRight": ("eyeInnerRight", "eyeOuterRight", ("upperLidRight",), ("lowerLidRight",)),
    "lips": ("mouthCornerRight", "mouthCornerLeft", ("upperLipInner", "upperLipInnerLeft", "upperLipInnerRight"),
             ("lowerLipInner", "lowerLipInnerLeft", "lowerLipInnerRight")),
}

#: Fixed sample fractions along the corner axis: 15 points over the central 70%
#: (the corners, where the margins meet by construction, are left out).
SAMPLES = np.linspace(0.15, 0.85, 15)
#: A sample gap below -this fraction of the feature's width (corner to corner) counts
#: as a crossing (0.5%: 0.12 mm on a 23 mm eye, 0.22 mm on a 44 mm mouth).
CROSSING_TOLERANCE = 0.005


class ContactError(ValueError):
    """Contact features cannot be found or an override is wrong (one clear message)."""


@dataclass
class ContactFeature:
    """One eye or the mouth: two margins and their fixed sampling.

    Attributes
    ----------
    name : str
        Key of ``FEATURES``.
    upper, lower : (p,) int, (q,) int
        Margin vertex paths, corner A to corner B.
    origin : str
        How they were found (``"markers"``, ``"holes"``, ``"override"``).
    up : (3,) float
        Rest vertical (unit, from the lower towards the upper margin).
    upper_pairs, lower_pairs : (s, 2) int
        For every sample, the two margin vertices it lies between.
    upper_weights, lower_weights : (s,) float
        Interpolation weight of the second vertex of each pair.
    """

    name: str
    upper: np.ndarray
    lower: np.ndarray
    origin: str
    up: np.ndarray
    upper_pairs: np.ndarray
    upper_weights: np.ndarray
    lower_pairs: np.ndarray
    lower_weights: np.ndarray

    @property
    def vertices(self) -> np.ndarray:
        """Every margin vertex, ``(v,) int`` sorted."""
        return np.unique(np.concatenate([self.upper, self.lower]))

    def sample_points(self, positions: np.ndarray):
        """Upper and lower sample positions ``(..., s, 3)`` each of ``positions`` ``(..., n, 3)``."""
        def interp(pairs, w):
            a, b = positions[..., pairs[:, 0], :], positions[..., pairs[:, 1], :]
            return a + w[:, None] * (b - a)
        return interp(self.upper_pairs, self.upper_weights), interp(self.lower_pairs, self.lower_weights)

    def gaps(self, positions: np.ndarray) -> np.ndarray:
        """Signed sample gaps ``(..., s)`` of ``positions`` ``(..., n, 3)`` (rest points plus offsets)."""
        u, lo = self.sample_points(np.asarray(positions, dtype=np.float64))
        return (u - lo) @ self.up

    def figure(self, gaps: np.ndarray) -> np.ndarray:
        """The feature's one number per shape from sample gaps ``(..., s)``: signed min (lids) or median (lips).

        (``check`` clamps the lid gap at 0.)
        """
        return np.min(gaps, axis=-1) if FIGURE[self.name] == "min" else np.median(gaps, axis=-1)

    def check(self, positions: np.ndarray, rest_points: np.ndarray, meters_per_unit: float = 1.0) -> dict:
        """Contact figures of one shape in mm: ``figure`` (lid gap >= 0, or lip opening), ``min``,
        ``median`` and ``crossings`` (samples crossed by more than ``CROSSING_TOLERANCE`` of the width).

        ``positions`` ``(n, 3)`` is rest plus offsets, ``rest_points`` ``(n, 3)`` the rest.
        """
        mm = 1000.0 * float(meters_per_unit)
        g = self.gaps(positions) * mm
        tolerance = CROSSING_TOLERANCE * feature_width(self, rest_points) * mm
        figure = max(float(g.min()), 0.0) if FIGURE[self.name] == "min" else float(np.median(g))
        return {"figure": figure, "min": float(g.min()), "median": float(np.median(g)),
                "crossings": int(np.sum(g < -tolerance))}


@dataclass
class Contacts:
    """The contact features found on one mesh (a feature that could not be found is absent).

    ``problems`` says, per missing feature, why (for the one-line message).
    """

    features: dict = field(default_factory=dict)
    problems: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.features)

    def summary(self, points: np.ndarray, meters_per_unit: float = 1.0) -> dict:
        """JSON-able description: per feature how it was found, vertex counts and the rest gap in mm."""
        mm = 1000.0 * float(meters_per_unit)
        out = {}
        for name in FEATURES:
            if name in self.features:
                f = self.features[name]
                g = f.gaps(points)
                out[name] = {"found": True, "origin": f.origin, "upper_vertices": len(f.upper),
                             "lower_vertices": len(f.lower),
                             "rest_mm": float(f.figure(g) * mm), "rest_max_mm": float(g.max() * mm),
                             "upper": f.upper.tolist(), "lower": f.lower.tolist()}
            else:
                out[name] = {"found": False, "reason": self.problems.get(name, "not looked for")}
        return out


# --------------------------------------------------------------------------- detection

def _edges(triangles: np.ndarray) -> np.ndarray:
    """Unique undirected edges ``(e, 2)`` of a triangle list."""
    tri = np.asarray(triangles, dtype=np.int64)
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    e = np.unique(e, axis=0)
    return e[e[:, 0] != e[:, 1]]


def _margin_graph(points, edges, normals, direction) -> sp.csr_matrix:
    """Edge graph weighted ``length * (1.5 - n . direction)^2`` (n averaged over the edge's ends)."""
    length = np.linalg.norm(points[edges[:, 1]] - points[edges[:, 0]], axis=1)
    facing = 0.5 * (normals[edges[:, 0]] + normals[edges[:, 1]]) @ direction
    w = length * (1.5 - np.clip(facing, -1.0, 1.0)) ** 2 + 1e-12
    n = len(points)
    return sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([edges[:, 0], edges[:, 1]]),
                                                   np.concatenate([edges[:, 1], edges[:, 0]]))),
                         shape=(n, n)).tocsr()


def _path(graph: sp.csr_matrix, waypoints: Sequence[int]) -> np.ndarray:
    """Cheapest vertex path through ``waypoints`` in order, ``(p,) int`` (ContactError if disconnected)."""
    path = [int(waypoints[0])]
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        _, pred = dijkstra(graph, indices=int(a), return_predecessors=True, limit=np.inf)
        if pred[b] < 0 and a != b:
            raise ContactError(f"vertices {a} and {b} are not connected")
        leg = [int(b)]
        while leg[-1] != a:
            leg.append(int(pred[leg[-1]]))
        path.extend(leg[::-1][1:])
    # A path that doubles back over a waypoint keeps each vertex once (first visit).
    _, first = np.unique(path, return_index=True)
    return np.asarray(path, dtype=np.int64)[np.sort(first)]


def _feature_frame(points, corner_a, corner_b, upper_mid, lower_mid, normals, face_up=None):
    """Corner axis ``(3,)`` and rest vertical ``(3,)`` (unit, towards the upper margin).

    The vertical is ``face_up`` (mouth towards eyes, when both are hinted) made
    orthogonal to the axis; without it, the mean outward normal of the skin
    around the feature crossed with the axis. Its sign is set by the upper and
    lower hint points.
    """
    axis = points[corner_b] - points[corner_a]
    length = max(np.linalg.norm(axis), 1e-300)
    axis /= length
    if face_up is not None:
        up = np.asarray(face_up, dtype=np.float64) - (np.asarray(face_up) @ axis) * axis
    else:
        centre = 0.5 * (points[corner_a] + points[corner_b])
        near = np.linalg.norm(points - centre, axis=1) < length
        normal = normals[near].sum(axis=0)
        normal -= (normal @ axis) * axis
        up = np.cross(normal, axis)
    up /= max(np.linalg.norm(up), 1e-300)
    if (points[upper_mid] - points[lower_mid]) @ up < 0:
        up = -up
    return axis, up


def _sampling(points, path, origin, axis, length):
    """Pairs ``(s, 2)`` and weights ``(s,)`` of the fixed samples on one margin path."""
    t = (points[path] - origin) @ axis / length
    # Order by t; a margin that is not monotone along the axis (folds back) keeps its order
    # of first reaching each t, which np.maximum.accumulate gives.
    t_mono = np.maximum.accumulate(t)
    j = np.clip(np.searchsorted(t_mono, SAMPLES, side="right"), 1, len(path) - 1)
    t0, t1 = t_mono[j - 1], t_mono[j]
    w = np.clip(np.divide(SAMPLES - t0, t1 - t0, out=np.zeros_like(SAMPLES), where=t1 > t0), 0.0, 1.0)
    return np.stack([path[j - 1], path[j]], axis=1), w


def build_feature(name: str, points: np.ndarray, upper: np.ndarray, lower: np.ndarray, origin: str,
                  normals: np.ndarray | None = None, triangles: np.ndarray | None = None,
                  face_up: np.ndarray | None = None) -> ContactFeature:
    """A feature from two margin paths running between the same two corners (ContactError if unusable).

    ``upper`` and ``lower`` are ``(p,)`` / ``(q,)`` vertex paths; the upper one's
    ends are the corners. ``face_up`` (3,): see ``_feature_frame``.
    """
    upper = np.asarray(upper, dtype=np.int64).ravel()
    lower = np.asarray(lower, dtype=np.int64).ravel()
    n = len(points)
    for margin, path in zip(FEATURES[name], (upper, lower)):
        if len(path) < 2:
            raise ContactError(f"{margin} needs at least 2 vertices, got {len(path)}")
        if path.min() < 0 or path.max() >= n:
            raise ContactError(f"{margin} has a point index outside [0, {n})")
    if normals is None:
        normals = vertex_normals(points, triangles)
    # Corners: the two ends of the upper margin; the lower margin runs the same way.
    a, b = upper[0], upper[-1]
    if np.linalg.norm(points[lower[0]] - points[a]) > np.linalg.norm(points[lower[-1]] - points[a]):
        lower = lower[::-1]
    span = points[b] - points[a]
    length = float(np.linalg.norm(span))
    if length <= 0:
        raise ContactError(f"{FEATURES[name][0]} starts and ends at the same point")
    mid_u, mid_l = upper[len(upper) // 2], lower[len(lower) // 2]
    axis, up = _feature_frame(points, a, b, mid_u, mid_l, normals, face_up)
    up_pairs, up_w = _sampling(points, upper, points[a], axis, length)
    lo_pairs, lo_w = _sampling(points, lower, points[a], axis, length)
    return ContactFeature(name, upper, lower, origin, up, up_pairs, up_w, lo_pairs, lo_w)


def _hole_hints(points, triangles):
    """Hints from hole loops: ``{feature: (a, b, (upper mid,), (lower mid,))}`` for eye and mouth holes.

    The holes other than the outer border are classified by position: the two
    highest that mirror each other in x are the eyes (left = +x), the lowest one
    centred on the midline the mouth. Their corners are the loop's x extremes,
    their middles the loop's highest and lowest point near the middle x.
    """
    verts, loop = boundary_loops(np.asarray(triangles), len(points))
    hints = {}
    if len(verts) == 0 or loop.max() < 1:
        return hints
    holes = []
    for k in range(1, int(loop.max()) + 1):
        v = verts[loop == k]
        if len(v) >= 6:
            holes.append(v)
    if not holes:
        return hints
    width = float(np.ptp(points[:, 0]))
    centres = np.array([points[v].mean(axis=0) for v in holes])

    def extremes(v):
        p = points[v]
        a, b = v[np.argmin(p[:, 0])], v[np.argmax(p[:, 0])]
        mid = 0.5 * (p[:, 0].min() + p[:, 0].max())
        near = np.abs(p[:, 0] - mid) <= 0.15 * np.ptp(p[:, 0])
        top, bottom = v[near][np.argmax(p[near, 1])], v[near][np.argmin(p[near, 1])]
        return int(a), int(b), (int(top),), (int(bottom),)
    midline = np.abs(centres[:, 0]) < 0.05 * width
    if midline.any():
        k = int(np.flatnonzero(midline)[np.argmin(centres[midline, 1])])
        hints["lips"] = extremes(holes[k])
    for i in range(len(holes)):
        for j in range(len(holes)):
            if centres[i, 0] > 0.05 * width and centres[j, 0] < -0.05 * width and \
                    np.linalg.norm(centres[i] * [-1, 1, 1] - centres[j]) < 0.05 * width and \
                    "eyeLeft" not in hints and ("lips" not in hints or centres[i, 1] > centres[:, 1].min()):
                a, b, top, bottom = extremes(holes[i])
                hints["eyeLeft"] = (b, a, top, bottom) if points[a, 0] > points[b, 0] else (a, b, top, bottom)
                a, b, top, bottom = extremes(holes[j])
                hints["eyeRight"] = (b, a, top, bottom)   # inner (near x = 0) first, like the markers
    return hints


def find_contacts(points: np.ndarray, triangles: np.ndarray, markers: Mapping[str, int] | None = None,
                  overrides: Mapping[str, Sequence[int]] | None = None) -> Contacts:
    """Eyelid margins and lip lines of a mesh.

    Parameters
    ----------
    points : (n, 3) float
    triangles : (m, 3) int
    markers : {marker name: vertex index}, optional
        Landmarks by the standard names of ``MARKER_HINTS``.
    overrides : {margin name: vertex path}, optional
        Authored margins (``MARGINS``); both margins of a feature are needed.

    Returns
    -------
    Contacts
        Features that could not be found are listed in ``problems`` (no exception).
    """
    points = np.asarray(points, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    normals = vertex_normals(points, triangles)
    markers = dict(markers or {})
    overrides = dict(overrides or {})
    out = Contacts()
    holes = None
    plans = {}
    # 1. Per feature: the authored override, or hints (corners, waypoints) from markers or holes.
    for name, (upper_name, lower_name) in FEATURES.items():
        try:
            given = [m for m in (upper_name, lower_name) if m in overrides]
            if len(given) == 2:
                upper = np.asarray(overrides[upper_name], dtype=np.int64).ravel()
                lower = np.asarray(overrides[lower_name], dtype=np.int64).ravel()
                for margin, path in ((upper_name, upper), (lower_name, lower)):
                    if len(path) < 2 or path.min() < 0 or path.max() >= len(points):
                        raise ContactError(f"override {margin} needs at least 2 point indices in "
                                           f"[0, {len(points)})")
                plans[name] = ("override", upper[0], upper[-1], (upper[len(upper) // 2],),
                               (lower[len(lower) // 2],), upper, lower)
                continue
            if len(given) == 1:
                partner = lower_name if given[0] == upper_name else upper_name
                raise ContactError(f"override {given[0]} is authored without its partner {partner}")
            a_name, b_name, up_names, lo_names = MARKER_HINTS[name]
            if a_name in markers and b_name in markers and any(u in markers for u in up_names) \
                    and any(u in markers for u in lo_names):
                a, b = int(markers[a_name]), int(markers[b_name])
                ups = tuple(int(markers[u]) for u in up_names if u in markers)[:1]
                los = tuple(int(markers[u]) for u in lo_names if u in markers)[:1]
                origin = "markers"
            else:
                if holes is None:
                    holes = _hole_hints(points, triangles)
                if name not in holes:
                    raise ContactError("no markers name it and the mesh has no matching hole "
                                       "(give markers or the facekey:contact override)")
                a, b, ups, los = holes[name]
                origin = "holes"
            for i in (a, b) + ups + los:
                if not 0 <= i < len(points):
                    raise ContactError(f"hint vertex {i} is outside [0, {len(points)})")
            # The paths run between the corners alone; the centre hints only orient the feature
            # (a hole's top and bottom lie deep in the socket; a path forced through a marker
            # placed a little off the margin makes a kink: measured on ICT, 1.07 mm bump at the
            # lip centre with the waypoint, none without).
            plans[name] = (origin, a, b, ups, los, None, None)
        except ContactError as e:
            out.problems[name] = str(e)
    # 2. The face's vertical: from the mouth corners towards the eye corners, when both are known.
    eyes = [p for n, p in plans.items() if n != "lips"]
    face_up = None
    if eyes and "lips" in plans:
        eye_centre = np.mean([0.5 * (points[p[1]] + points[p[2]]) for p in eyes], axis=0)
        lips = plans["lips"]
        face_up = eye_centre - 0.5 * (points[lips[1]] + points[lips[2]])
    # 3. Margin paths and sampling.
    edges = None
    graphs = {}
    for name, (origin, a, b, ups, los, upper, lower) in plans.items():
        try:
            if upper is None:
                _, up = _feature_frame(points, a, b, ups[len(ups) // 2], los[len(los) // 2], normals, face_up)
                if edges is None:
                    edges = _edges(triangles)
                paths = []
                for direction in (-up, up):     # upper margin: normals facing down; lower: up
                    key = tuple(np.round(direction, 6))
                    if key not in graphs:
                        graphs[key] = _margin_graph(points, edges, normals, direction)
                    paths.append(_path(graphs[key], (a, b)))
                upper, lower = paths
            out.features[name] = build_feature(name, points, upper, lower, origin, normals, face_up=face_up)
        except ContactError as e:
            out.problems[name] = str(e)
    return out


def marker_hints(names: Sequence[str], indices: Sequence[int]) -> dict:
    """``{name: index}`` of the markers whose names ``MARKER_HINTS`` uses."""
    wanted = {n for a, b, u, lo in MARKER_HINTS.values() for n in (a, b) + u + lo}
    return {str(n): int(i) for n, i in zip(names, indices) if str(n) in wanted}


def contact_pair(source_points, source_triangles, target_points, target_triangles, source_markers=None,
                 target_markers=None, target_overrides=None, same_topology: bool = False):
    """Contacts of the source and the target, ``(source Contacts, target Contacts)``.

    On the same topology the target's margins (found, or authored) are the
    source's too, re-sampled on the source's rest points; otherwise each mesh is
    searched with its own hints. ``source_points`` must be in the target's frame.
    """
    target = find_contacts(target_points, target_triangles, target_markers, target_overrides)
    if same_topology:
        source = Contacts(problems=dict(target.problems))
        normals = vertex_normals(np.asarray(source_points, float), np.asarray(source_triangles))
        for name, f in target.features.items():
            try:
                source.features[name] = build_feature(name, np.asarray(source_points, float), f.upper, f.lower,
                                                      f.origin, normals, face_up=f.up)
            except ContactError as e:
                source.problems[name] = str(e)
    else:
        source = find_contacts(source_points, source_triangles, source_markers)
    return source, target


# --------------------------------------------------------------------------- carrying contacts over

#: Correctives (ARKit): a shape that is only meaningful on top of another. Its contact
#: is measured and enforced on the sum ``base + corrective`` (``mouthClose`` seals the
#: lips over ``jawOpen``), never alone.
CORRECTIVES = {"mouthClose": ("jawOpen",)}
#: Further combinations the checks report (not enforced: each of their shapes is on its own).
REPORTED_COMBINATIONS = (("eyeBlinkLeft", "eyeSquintLeft"), ("eyeBlinkRight", "eyeSquintRight"))

#: The source "closes" at a sample when its gap there is at most this fraction of the
#: feature's width (corner to corner): 3% is 0.7 mm on a 23 mm eye, 1.3 mm on a 44 mm mouth.
CLOSED_FRACTION = 0.03
#: A feature is "open at rest" at a sample when its rest gap exceeds CLOSED_FRACTION of
#: the width; there the target closes by the same fraction of its own rest gap, elsewhere
#: (lips that touch at rest) by the same change of gap.
#: The target may cross (press) at most this fraction of the width: the source's
#: fixed margin vertices cross far more when lips compress and roll (ICT's
#: jawOpen + mouthClose reads -9 mm), which is not interpenetration to copy.
PRESS_FRACTION = 0.01
#: Samples whose deficit is below this fraction of the width are left alone (self-transfer
#: stays exact; 2% is 0.46 mm on a 23 mm eye, 0.9 mm on a 44 mm mouth: what shows).
ACTIVE_FRACTION = 0.02
#: Soft constraint weight, relative to the mean diagonal of the cotangent Laplacian at
#: the constrained vertices (see ContactSolver and the module docstring).
DEFAULT_WEIGHT = 10.0
#: Rounds of measure-and-constrain per shape and feature: the constraints are soft, so a
#: second round settles samples that the first left just outside their tolerance.
PASSES = 2
#: Geodesic radius, as a fraction of the feature's width, beyond which the correction is
#: zero (the falloff; see the module docstring).
DEFAULT_FALLOFF = 1.0


def feature_width(feature: ContactFeature, points: np.ndarray) -> float:
    """Corner-to-corner distance of a feature at ``points`` (rest)."""
    return float(np.linalg.norm(points[feature.upper[-1]] - points[feature.upper[0]]))


def desired_gaps(source_rest: np.ndarray, source_shape: np.ndarray, target_rest: np.ndarray,
                 current: np.ndarray, source_width: float, target_width: float, held: np.ndarray | None = None):
    """Target sample gaps the source asks for, and where they apply.

    Parameters
    ----------
    source_rest, source_shape : (s,) float
        Source sample gaps at rest and in the shape (target units).
    target_rest, current : (s,) float
        Target sample gaps at rest and in the generated shape.
    source_width, target_width : float
    held : (s,) float, optional
        Target sample gaps of the shape's plain transfer: where the transfer closes
        and the source does not (the target's lips are nearer than the source's),
        the learned stages may not open them beyond it (the gap is held there).

    Returns
    -------
    desired : (s,) float
    on : (s,) bool
        Where the constraint is on: the source closes, or the target crosses
        (the samples that are on but not active are held where they are).
    active : (s,) bool
        Where the source closes and the target's gap differs by more than
        ``ACTIVE_FRACTION`` of the width, or where the target crosses (beyond its
        rest, by more than ``CROSSING_TOLERANCE``) and the source does not.
    """
    closed_s = CLOSED_FRACTION * source_width
    closing = source_shape <= closed_s
    on = closing | (current < np.minimum(target_rest, 0.0) - CROSSING_TOLERANCE * target_width)
    ratio = np.divide(source_shape, source_rest, out=np.zeros_like(source_shape), where=source_rest > closed_s)
    open_rest = (source_rest > closed_s) & (target_rest > CLOSED_FRACTION * target_width)
    equivalent = np.where(open_rest, ratio * target_rest, target_rest + (source_shape - source_rest))
    # Where the source does not cross, the target may not cross further than at its own rest.
    floor = np.minimum(target_rest, 0.0)
    source_crosses = source_shape < -CROSSING_TOLERANCE * source_width
    pressed = np.maximum(equivalent, -PRESS_FRACTION * target_width)
    # A crossing the source does not make is undone only to 80% of the crossing tolerance:
    # no further than needed, so the lips' own contact (touching, slightly pressed) stays.
    desired = np.where(closing, np.where(source_crosses, pressed, np.maximum(pressed, floor)),
                       floor - 0.8 * CROSSING_TOLERANCE * target_width)
    crossing = ~source_crosses & (current < floor - CROSSING_TOLERANCE * target_width)
    active = (closing & (np.abs(current - desired) > ACTIVE_FRACTION * target_width)) | crossing
    if held is not None:
        kept = ~closing & ~crossing & (held <= CLOSED_FRACTION * target_width)
        opened = kept & (current > held + CROSSING_TOLERANCE * target_width)
        desired = np.where(kept, np.maximum(held, floor), desired)
        on, active = on | kept, active | opened
    return desired, active, on


def _closing_split(source_base_samples, source_shape_samples, up):
    """Share of the closing done by the upper margin in the source per sample, ``(s,)`` in [0, 1].

    ``source_*_samples`` are the (upper, lower) sample positions before (rest, or the
    corrective's base) and in the shape; 0.5 where neither margin closes.
    """
    (u0, l0), (u1, l1) = source_base_samples, source_shape_samples
    down = np.maximum(-(u1 - u0) @ up, 0.0)
    rise = np.maximum((l1 - l0) @ up, 0.0)
    total = down + rise
    return np.divide(down, total, out=np.full_like(total, 0.5), where=total > 1e-12)


def deficit_split(share: np.ndarray, base_gap: np.ndarray, desired: np.ndarray, upper_closed: np.ndarray,
                  lower_closed: np.ndarray) -> np.ndarray:
    """Share of each sample's remaining deficit that the upper margin takes, ``(s,)`` in [0, 1].

    The source splits the whole closing ``base_gap - desired`` between the margins
    by ``share``; the target has already closed ``upper_closed`` / ``lower_closed``
    (``(s,)`` each, along the vertical, from its base). The remaining deficit goes
    to the margins in proportion to how far each is from its share (short of it
    when the gap is too wide, past it when the margins cross too far), so a
    margin that moved the wrong way is put right first; ``share`` itself when
    both are on their share.
    """
    total = base_gap - desired
    want_u, want_l = share * total, (1.0 - share) * total
    deficit = base_gap - upper_closed - lower_closed - desired
    sign = np.where(deficit >= 0, 1.0, -1.0)
    off_u = np.maximum(sign * (want_u - upper_closed), 0.0)
    off_l = np.maximum(sign * (want_l - lower_closed), 0.0)
    both = off_u + off_l
    return np.divide(off_u, both, out=share.astype(np.float64).copy(), where=both > 1e-12)


def contact_targets(feature: ContactFeature, current_positions: np.ndarray, desired: np.ndarray,
                    active: np.ndarray, upper_share: np.ndarray, on: np.ndarray | None = None):
    """Constrained vertices and their wanted shifts.

    The deficit ``current - desired`` of each active sample is closed by moving
    its upper pair down by ``upper_share`` of it and its lower pair up by the
    rest, along the feature's vertical; samples that are ``on`` (default: the
    active ones) but not active are held where they are (shift 0), so that the
    correction does not drag them; a vertex in several samples takes the
    weighted mean of their shifts.

    Returns
    -------
    vertices : (c,) int
    shifts : (c, 3) float
    """
    gaps = feature.gaps(current_positions)
    deficit = np.where(active, gaps - desired, 0.0)
    held = active | (active if on is None else on)
    n = len(current_positions)
    total = np.zeros((n, 3))
    weight = np.zeros(n)
    for pairs, w, sign, share in ((feature.upper_pairs, feature.upper_weights, -1.0, upper_share),
                                  (feature.lower_pairs, feature.lower_weights, 1.0, 1.0 - upper_share)):
        shift = (sign * deficit * share)[:, None] * feature.up[None]                # (s, 3)
        for column, cw in ((0, 1.0 - w), (1, w)):
            cw = np.where(held, cw, 0.0)
            np.add.at(total, pairs[:, column], cw[:, None] * shift)
            np.add.at(weight, pairs[:, column], cw)
    vertices = np.flatnonzero(weight > 1e-9)
    return vertices, total[vertices] / weight[vertices, None]


class ContactSolver:
    """Soft positional constraints added to the final solve, locally.

    The final solve minimises the gradient energy ``E(u)``; around its solution
    ``u0`` that energy is exactly ``(u - u0)^T L (u - u0) + E(u0)`` with ``L``
    the cotangent Laplacian (``transfer.TransferSolver``'s normal matrix). Adding
    ``w sum_c ||u_c - p_c||^2`` and keeping ``u = u0`` beyond a geodesic radius
    (the falloff, ``falloff * width`` of the feature) gives, for the change
    ``delta = u - u0`` on the band B inside that radius,

        (L_BB + w I_c) delta_B = w (p - u0)_c

    a small sparse system per constrained shape and feature (a few hundred to a
    few thousand vertices), solved directly. The change is harmonic: it fades
    smoothly from the margins to zero at the band's edge, so the lid or lip
    skin follows the margin as a sheet. ``w`` is ``weight`` times the mean
    diagonal of ``L`` at the constrained vertices, so it does not depend on the
    mesh's units or density.
    """

    def __init__(self, rest_points: np.ndarray, triangles: np.ndarray, weight: float = DEFAULT_WEIGHT,
                 falloff: float = DEFAULT_FALLOFF):
        self.rest_points = np.asarray(rest_points, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        degenerate = degenerate_triangles(self.rest_points, self.triangles)
        p = self.rest_points[self.triangles]
        areas = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        areas[degenerate] = 0.0
        d = gradient_operator(self.rest_points, self.triangles, degenerate)
        self.laplacian = (d.T @ sp.diags(np.tile(areas, 3)) @ d).tocsr()
        edges = _edges(self.triangles)
        length = np.linalg.norm(self.rest_points[edges[:, 1]] - self.rest_points[edges[:, 0]], axis=1)
        n = len(self.rest_points)
        self._graph = sp.coo_matrix((np.concatenate([length, length]),
                                     (np.concatenate([edges[:, 0], edges[:, 1]]),
                                      np.concatenate([edges[:, 1], edges[:, 0]]))), shape=(n, n)).tocsr()
        self.weight = float(weight)
        self.falloff = float(falloff)
        self._bands = {}

    def band(self, feature: ContactFeature) -> np.ndarray:
        """Vertices within ``falloff * width`` (geodesic, along edges) of the feature's margins, ``(b,) int``."""
        key = (feature.name, tuple(feature.vertices.tolist()))
        if key not in self._bands:
            radius = self.falloff * feature_width(feature, self.rest_points)
            dist = dijkstra(self._graph, indices=feature.vertices, min_only=True, limit=radius)
            self._bands[key] = np.flatnonzero(np.isfinite(dist))
        return self._bands[key]

    def correction(self, feature: ContactFeature, vertices: np.ndarray, shifts: np.ndarray) -> np.ndarray:
        """The change ``(n, 3)`` that moves ``vertices`` by about ``shifts`` ``(c, 3)`` and fades to zero."""
        n = len(self.rest_points)
        out = np.zeros((n, 3))
        if not len(vertices):
            return out
        band = np.union1d(self.band(feature), vertices)
        local = np.searchsorted(band, vertices)
        lbb = self.laplacian[band][:, band].tocsc()
        w = self.weight * max(float(np.mean(self.laplacian.diagonal()[vertices])), 1e-300)
        mask = np.zeros(len(band))
        mask[local] = w
        rhs = np.zeros((len(band), 3))
        rhs[local] = w * shifts
        out[band] = splu((lbb + sp.diags(mask)).tocsc()).solve(rhs)
        return out


def carry_contacts(names: Sequence[str], offsets: np.ndarray, generated: Sequence[int], source_points: np.ndarray,
                   source_offsets: np.ndarray, target_points: np.ndarray, source: Contacts, target: Contacts,
                   solver: ContactSolver, transfer: np.ndarray | None = None):
    """Correct the generated shapes where the source closes (or the target crosses), in place.

    Parameters
    ----------
    names : k shape names
    offsets : (k, n_t, 3)
        Final offsets of every expression (training rows are read, never changed).
    generated : indices of the shapes to correct
    source_points : (n_s, 3), in the target's frame
    source_offsets : (k, n_s, 3)
    target_points : (n_t, 3)
    source, target : Contacts
        The same features must be found on both to be carried.
    solver : ContactSolver
    transfer : (k, n_t, 3), optional
        Plain transfer of every expression: where it closes a feature the source
        keeps open, the shape is held no more open than it (``desired_gaps``'
        ``held``; not for correctives, whose base is the artist's).

    A corrective (``CORRECTIVES``) is measured and corrected on top of its base
    shapes (the target's: the artist's when trained), when they are among
    ``names``; alone it is left as it is.

    Returns
    -------
    report : {shape: {feature: {"source", "before", "after" (figures in target units),
              "samples" (active samples)}}}, for the shapes that were checked.
    """
    features = [f for f in FEATURES if f in source.features and f in target.features]
    report = {}
    position = {n: i for i, n in enumerate(names)}
    rest_s = {f: source.features[f].gaps(source_points) for f in features}
    rest_t = {f: target.features[f].gaps(target_points) for f in features}
    width_s = {f: feature_width(source.features[f], source_points) for f in features}
    width_t = {f: feature_width(target.features[f], target_points) for f in features}
    for e in generated:
        name = names[e]
        bases = CORRECTIVES.get(name, ())
        if bases and not all(b in position for b in bases):
            continue
        base_s = sum((source_offsets[position[b]] for b in bases), np.zeros_like(source_points))
        base_t = sum((offsets[position[b]] for b in bases), np.zeros_like(target_points))
        entry = {}
        for f in features:
            fs, ft = source.features[f], target.features[f]
            s_before, s_shape = source_points + base_s, source_points + base_s + source_offsets[e]
            g_s = fs.gaps(s_shape)
            share_s = _closing_split(fs.sample_points(s_before), fs.sample_points(s_shape), fs.up)
            before, constrained = None, np.zeros(len(SAMPLES), dtype=bool)
            held = ft.gaps(target_points + transfer[e]) if transfer is not None and not bases else None
            for _ in range(PASSES):
                current_positions = target_points + base_t + offsets[e]
                current = ft.gaps(current_positions)
                desired, active, on = desired_gaps(rest_s[f], g_s, rest_t[f], current, width_s[f], width_t[f],
                                                   held)
                before = float(ft.figure(current)) if before is None else before
                if not active.any():
                    break
                constrained |= active
                (u0, l0), (u1, l1) = ft.sample_points(target_points + base_t), ft.sample_points(current_positions)
                share = deficit_split(share_s, ft.gaps(target_points + base_t), desired,
                                      -(u1 - u0) @ ft.up, (l1 - l0) @ ft.up)
                vertices, shifts = contact_targets(ft, current_positions, desired, active, share, on | constrained)
                offsets[e] += solver.correction(ft, vertices, shifts)
            after = float(ft.figure(ft.gaps(target_points + base_t + offsets[e])))
            entry[f] = {"source": float(fs.figure(g_s)), "before": before, "after": after,
                        "samples": int(constrained.sum())}
        report[name] = entry
    return report


def summary_in_mm(pair, report: dict, meters_per_unit: float) -> dict:
    """JSON-able record of a job's contact step: features per side and, per shape, figures in mm.

    ``pair`` is ``(source Contacts, target Contacts)``, ``report`` what
    ``carry_contacts`` returned (in target units).
    """
    mm = 1000.0 * float(meters_per_unit)
    source, target = pair
    features = {name: {"source": source.features[name].origin if name in source.features else None,
                       "target": target.features[name].origin if name in target.features else None}
                for name in FEATURES}
    shapes = {shape: {f: {"source_mm": v["source"] * mm, "before_mm": v["before"] * mm,
                          "after_mm": v["after"] * mm, "constrained_samples": v["samples"]}
                      for f, v in entry.items()}
              for shape, entry in sorted(report.items()) if not shape.startswith("_")}
    return {"enabled": True, "features": features,
            "missing": {side: dict(c.problems) for side, c in (("source", source), ("target", target))
                        if c.problems},
            "corrected": sorted(s for s, entry in shapes.items()
                                if any(v["constrained_samples"] for v in entry.values())),
            "shapes": shapes}
