"""Shapes for a whole character's secondary meshes: teeth, gums, tongue, eyeballs, lashes, brows.

Called by the generate job after the face (:func:`generate_secondary`). For
each secondary mesh of the target (``Character.secondary``) and each shape to
generate, its motion comes from (first that applies):

1. the source's mesh of the same role, when the source has one:
   - same topology: its offsets, unchanged (scaled into the target's units);
   - rigid parts: the source part's rigid motion (Kabsch fit), carried
     through the source -> target similarity (``S M S^-1``); eyeballs turn
     about their own fitted sphere's centre by the source eyeball's rotation;
   - gums and tongue of another topology: each point takes the offset of the
     nearest source point (similarity-aligned), a smooth motion;
   - a shape the source part does not have leaves the part still (ICT's
     ``eyeLook*`` do not turn its eyeballs, so neither do the target's);
2. no such source mesh: the lower teeth, tongue and gums follow the lower jaw
   (the source's lower teeth, else, in ``jaw*`` shapes, the rigid motion of the
   target face's ``jaw`` region in the generated shape); upper teeth and
   eyeballs stay;
3. lashes and brows take the offset of the nearest face point.

Style: where the target has artist shapes on a secondary mesh (its training
shapes there), they are kept as they are (never re-authored) and the ratio of
the artist's rotation and slide to the carried ones is learned
(``engine.rigid.style_gains``) and applied to the generated shapes' rigid
motion (``engine.rigid.styled``).

Collisions (``collision_counts``): new face vertices inside the teeth's surface
in jawOpen, mouthClose, mouthPress*, mouthRoll*, and new lid vertices inside
the eyeball spheres in every shape.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from ..engine import rigid
from ..engine.alignment import Similarity, fit_similarity
from ..engine.collisions import (
    BAND_MM,
    DEPTH_MM,
    inside_sphere,
    new_sphere_collisions,
    new_surface_collisions,
    push_out_of_sphere,
    push_out_of_surface,
    surface_depth,
)
from ..engine.mesh import TriangleMesh, bounding_box_diagonal
from ..usdio.read import Shape
from ..usdio.write import GeneratedShape

#: A generated shape is authored on a secondary mesh when it moves one of its points by more
#: than this many millimetres (the shared data's convention: smaller is noise).
MIN_OFFSET_MM = 0.5
#: Shapes in which the teeth must stay inside the lips (the issue's list; glob patterns).
TEETH_COLLISION_SHAPES = ("jawOpen", "mouthClose", "mouthPress*", "mouthRoll*")
#: Without a source jaw (lower teeth), the jaw followers move with the target face's ``jaw`` region only
#: in these shapes (glob patterns): the skin there also moves in lip shapes (mouthLeft shifts the
#: MakeHuman chin 4 mm) where no jaw moves; ARKit names the jaw's own motion ``jaw*``.
FACE_JAW_SHAPES = ("jaw*",)
#: Roles that follow the lower jaw when the source has no mesh of their role.
JAW_FOLLOWERS = ("lowerTeeth", "tongue", "gums")
#: Roles whose volume is checked against the face (their surface / a fitted sphere).
TEETH_ROLES = ("upperTeeth", "lowerTeeth", "teeth")
EYE_ROLES = ("eyeLeft", "eyeRight")


@dataclass
class PartResult:
    """One target secondary mesh: ``mesh`` (SecondaryMesh), what was done (``how``), the generated
    shapes, the learned style and the source mesh used."""

    mesh: object
    how: str
    shapes: list = field(default_factory=list)
    style: object = rigid.Style()
    source_path: str | None = None


@dataclass
class SecondaryResult:
    parts: list
    collisions: dict

    def summary(self) -> dict:
        return {"meshes": [{"mesh": p.mesh.path, "role": p.mesh.role, "role_origin": p.mesh.role_origin,
                            "handling": p.mesh.handling, "how": p.how, "source_mesh": p.source_path,
                            "generated": [g.name for g in p.shapes],
                            "training": [n for n in p.mesh.shape_names],
                            "style_gains": {"rotation": round(float(p.style.rotation_gain), 4),
                                            "translation": round(float(p.style.translation_gain), 4)}}
                           for p in self.parts],
                "collisions": self.collisions}

    @property
    def by_mesh(self) -> list:
        """``[(SecondaryMesh, [GeneratedShape])]`` for ``author_layer``."""
        return [(p.mesh, p.shapes) for p in self.parts if p.shapes]


def similarity_of(pair) -> Similarity:
    """Source -> target similarity: the correspondence's (fitted to the markers); for the same topology
    the similarity fitted to the two faces' points (the faces are aligned, so a source part's hinge
    lands where the target's face puts it); the unit scale when those are degenerate."""
    if pair.corr is not None:
        return pair.corr.similarity
    try:
        return fit_similarity(pair.source.points, pair.target.points)
    except ValueError:
        return Similarity(pair.scale, np.eye(3), np.zeros(3))


def _by_role(meshes) -> dict:
    """``{role: first mesh of that role}``; a combined ``teeth`` mesh also stands for the ``upperTeeth``
    and ``lowerTeeth`` it holds when there are no such meshes (its rows, :func:`teeth_rows`)."""
    out = {}
    for m in meshes:
        if m.role is not None and m.role not in out:
            out[m.role] = m
    if "teeth" in out and "lowerTeeth" not in out and "upperTeeth" not in out:
        out["upperTeeth"], out["lowerTeeth"] = teeth_rows(out["teeth"])
    return out


def _subset(mesh, keep, role):
    """The points ``keep (n,) bool`` of a SecondaryMesh (and the triangles among them) as its own mesh."""
    index = np.full(mesh.point_count, -1, dtype=np.int64)
    index[keep] = np.arange(int(keep.sum()))
    tris = mesh.mesh.triangles
    tris = index[tris[np.all(keep[tris], axis=1)]]
    points = mesh.points[keep]
    shapes = [Shape(s.name, s.prim_path, s.offsets[keep]) for s in mesh.shapes]
    return replace(mesh, role=role, points=points, mesh=TriangleMesh.from_triangles(points, tris), shapes=shapes)


def teeth_rows(mesh):
    """``(upper, lower)``: the two rows of a combined teeth mesh as meshes of their own."""
    lower = rigid.lower_rows(mesh.points, mesh.mesh.triangles)
    return _subset(mesh, ~lower, "upperTeeth"), _subset(mesh, lower, "lowerTeeth")


def _same_topology(a, b) -> bool:
    return a.point_count == b.point_count and np.array_equal(a.mesh.triangles, b.mesh.triangles)


def jaw_anchor(char) -> np.ndarray:
    """Face point indices of the ``jaw`` region (``(k,) int64``; empty when there is none)."""
    if "jaw" not in char.region_names:
        return np.zeros(0, dtype=np.int64)
    faces = np.flatnonzero(char.face_regions == char.region_names.index("jaw"))
    return np.unique(char.mesh.triangles[np.isin(char.mesh.triangle_face, faces)])


class _Driver:
    """Per-shape motion of one target part: ``offsets(name, face_offsets)`` -> ``(n, 3)`` or None (still),
    and ``motion(name, face_offsets)`` -> RigidMotion or None (when the motion is not rigid)."""

    def __init__(self, pair, part, source_parts, sim, anchor):
        self.pair, self.part, self.sim, self.anchor = pair, part, sim, anchor
        self.centre = part.points.mean(axis=0)
        self.copy = False
        self.moving = None          # (n,) bool: the points that move (gums: those of the lower jaw)
        self.source = source_parts.get(part.role)
        self.kind = part.handling
        if self.source is not None:
            # Offsets are copied only where the neutral parts coincide (a character and its own training
            # copy); the same topology on other geometry is carried like any other source part.
            same = _same_topology(self.source, part)
            self.copy = same and bool(np.abs(self.source.points * pair.scale - part.points).max()
                                      <= 1e-6 * bounding_box_diagonal(part.points))
            if self.kind == "eyeball":
                self.src_centre, _ = rigid.fit_sphere(self.source.points)
                self.centre, _ = rigid.fit_sphere(part.points)
            elif self.kind == "smooth" and not self.copy:
                if same:
                    self.nearest = np.arange(part.point_count)
                else:
                    _, self.nearest = cKDTree(sim.apply(self.source.points)).query(part.points)
            self.how = ("copied from" if self.copy else {"rigid": "rigid motion of", "eyeball":
                        "rotation about its centre as", "smooth": "same points of" if same else
                        "nearest points of"}.get(self.kind, "")) \
                + f" source {self.source.path}"
        elif part.role in JAW_FOLLOWERS:
            self.source = source_parts.get("lowerTeeth") or source_parts.get("teeth")
            self.kind = "rigid"
            if part.role == "gums":
                self.moving = _nearer_lower_teeth(pair.target, part)
            self.how = (f"follows the lower jaw (source {self.source.path})" if self.source is not None
                        else "follows the target face's jaw region" if len(anchor) >= 3 else "stays still (no jaw)")
            if self.source is None and len(anchor) < 3:
                self.kind = "still"
        elif self.kind == "attached":
            _, self.nearest = cKDTree(pair.target.points).query(part.points)
            self.how = "takes the nearest face point's motion"
        else:
            self.kind = "still"
            self.how = "stays still (the source has no mesh of this role)"

    def source_motion(self, name):
        """The source part's rigid motion for ``name`` carried into the target frame, or None."""
        if name not in self.source.shape_names:
            return None
        pts = self.source.points
        m = rigid.fit_rigid(pts, pts + self.source.shape(name).offsets)
        s = self.sim
        if self.kind == "eyeball":
            r = s.rotation @ m.rotation @ s.rotation.T
            moved = self.centre + s.scale * s.rotation @ (m.apply(self.src_centre) - self.src_centre)
            return rigid.RigidMotion(r, moved - r @ self.centre)
        return rigid.conjugate(m, s.scale, s.rotation, s.translation)

    def motion(self, name, face_offsets):
        """Rigid motion for ``name`` before style (None: still or not rigid)."""
        if self.kind in ("rigid", "eyeball"):
            if self.source is not None:
                return self.source_motion(name)
            if face_offsets is None or not any(fnmatch.fnmatchcase(name, p) for p in FACE_JAW_SHAPES):
                return None
            pts = self.pair.target.points[self.anchor]
            return rigid.fit_rigid(pts, pts + face_offsets[self.anchor])
        return None

    def offsets(self, name, face_offsets, style):
        pts = self.part.points
        if self.kind == "attached":
            return None if face_offsets is None else face_offsets[self.nearest]
        if self.source is not None and self.copy and self.part.role == self.source.role:
            if name not in self.source.shape_names:
                return None
            off = self.pair.to_target(self.source.shape(name).offsets)
            if self.kind in ("rigid", "eyeball") and not style.neutral:
                m = rigid.fit_rigid(pts, pts + off)
                return rigid.styled(m, self.centre, style).offsets(pts)
            return off
        if self.kind == "smooth" and self.source is not None:
            if name not in self.source.shape_names:
                return None
            return self.pair.to_target(self.source.shape(name).offsets)[self.nearest]
        m = self.motion(name, face_offsets)
        if m is None:
            return None
        off = rigid.styled(m, self.centre, style).offsets(pts)
        return off if self.moving is None else off * self.moving[:, None]


def _nearer_lower_teeth(target, part):
    """``(n,) bool``: the points of ``part`` nearer the target's lower teeth than its upper teeth (all of
    them without both): the lower gum follows the jaw, the upper gum and palate stay."""
    rows = _by_role(target.secondary)
    upper, lower = rows.get("upperTeeth"), rows.get("lowerTeeth")
    if upper is None or lower is None or upper is part or lower is part:
        return None
    d_up, _ = cKDTree(upper.points).query(part.points)
    d_low, _ = cKDTree(lower.points).query(part.points)
    return d_low < d_up


def describe_handling(part, source_secondary=None, jaw_region=True) -> str:
    """How generate will move ``part`` (one line for ``inspect``); ``source_secondary``: the source's
    secondary meshes (None: no source given)."""
    if part.role is None:
        return "left untouched (no role; use --role MESH=ROLE)"
    general = {"rigid": "moves rigidly", "eyeball": "turns about its own centre", "smooth": "follows the jaw",
               "attached": "takes the motion of the nearest face point"}[part.handling]
    if part.role == "teeth" and not (source_secondary and any(m.role == "teeth" for m in source_secondary)):
        general = "split at the gap between its rows; the lower row follows the jaw, the upper stays"
    if source_secondary is None:
        return general
    parts = _by_role(source_secondary)
    if part.role in parts:
        return f"{general}, as the source's {parts[part.role].path}"
    if part.handling == "attached":
        return general
    if part.role in JAW_FOLLOWERS:
        jaw = parts.get("lowerTeeth") or parts.get("teeth")
        if jaw is not None:
            return f"follows the lower jaw (the source's {jaw.path})"
        return "follows the face's jaw region" if jaw_region else "stays still (no jaw region, no source jaw)"
    return "stays still (the source has no mesh of this role)"


def learn_gains(driver, face_training) -> rigid.Style:
    """The part's style (rotation and slide gains) from its artist shapes named like source shapes."""
    part = driver.part
    if driver.kind not in ("rigid", "eyeball") and not (driver.kind == "smooth" and driver.copy):
        return rigid.Style()
    pairs = []
    for shape in part.shapes:
        carried = None
        if driver.copy and driver.source is not None and shape.name in driver.source.shape_names:
            off = driver.pair.to_target(driver.source.shape(shape.name).offsets)
            carried = rigid.fit_rigid(part.points, part.points + off)
        elif driver.kind in ("rigid", "eyeball"):
            carried = driver.motion(shape.name, face_training.get(shape.name))
        if carried is None:
            continue
        keep = slice(None) if driver.moving is None else driver.moving
        artist = rigid.fit_rigid(part.points[keep], part.points[keep] + shape.offsets[keep])
        pairs.append((carried, artist))
    length = bounding_box_diagonal(part.points)
    style = rigid.style_gains(pairs, driver.centre, length)
    # Same motion as the source (e.g. the same character): keep the source's offsets exactly.
    return replace(style, rotation_gain=1.0 if abs(style.rotation_gain - 1.0) < 1e-6 else style.rotation_gain,
                   translation_gain=1.0 if abs(style.translation_gain - 1.0) < 1e-6 else style.translation_gain)


def secondary_names(pair, face_names, shapes=None) -> list:
    """Shapes to give the secondary meshes: the face's generated ones, then shapes that only the
    source's secondary meshes have and that no target mesh has (e.g. ``tongueOut``)."""
    src, tgt = pair.source, pair.target
    taken = set(tgt.shape_names) | {n for m in tgt.secondary for n in m.shape_names}
    extra = []
    for m in src.secondary:
        for n in m.shape_names:
            if n not in taken and n not in src.shape_names and n not in extra \
                    and (shapes is None or n in shapes):
                extra.append(n)
    return list(face_names) + extra


def generate_secondary(pair, generated, shapes=None, method="mapped", say=None, guard=True) -> SecondaryResult:
    """Shapes for every classified secondary mesh of ``pair.target`` (see the module docstring).

    ``generated``: the face's GeneratedShape list (their offsets drive jaw followers and lashes).
    ``guard``: push generated face vertices that newly enter the teeth or eyeballs back out
    (:func:`guard_collisions`; changes ``generated``' offsets)."""
    say = say or (lambda msg: None)
    tgt = pair.target
    sim = similarity_of(pair)
    source_parts = _by_role(pair.source.secondary)
    face = {g.name: np.asarray(g.offsets) for g in generated}
    face_training = {s.name: s.offsets for s in tgt.shapes}
    names = secondary_names(pair, [g.name for g in generated], shapes)
    anchor = jaw_anchor(tgt)
    threshold = MIN_OFFSET_MM / (1000.0 * tgt.meters_per_unit)
    parts = []
    for part in tgt.secondary:
        if part.role is None:
            parts.append(PartResult(part, "left untouched (no role)"))
            continue
        rows = None
        if part.role == "teeth" and "teeth" in source_parts:
            probe = _Driver(pair, part, source_parts, sim, anchor)
            rows = None if probe.copy else teeth_rows(part)
        elif part.role == "teeth":
            rows = teeth_rows(part)
        if rows is None:
            pieces = [(part, np.arange(part.point_count))]
        else:   # both rows in one mesh: each row moves as its own part (the lower one with the jaw)
            lower = rigid.lower_rows(part.points, part.mesh.triangles)
            pieces = [(rows[0], np.flatnonzero(~lower)), (rows[1], np.flatnonzero(lower))]
        drivers = [(_Driver(pair, piece, source_parts, sim, anchor), index) for piece, index in pieces]
        styles = [learn_gains(d, face_training) for d, _ in drivers]
        how = "; ".join((f"{d.part.role}: " if rows is not None else "") + d.how
                        + (f" (styled: rotation x{st.rotation_gain:.3g}, slide x{st.translation_gain:.3g})"
                           if not st.neutral else "") for (d, _), st in zip(drivers, styles))
        main = drivers[-1][0]
        result = PartResult(part, how, style=styles[-1],
                            source_path=main.source.path if main.source is not None else None)
        have = set(part.shape_names)
        for name in names:
            if name in have:
                continue
            off = np.zeros_like(part.points)
            moved = False
            for (driver, index), style in zip(drivers, styles):
                piece = driver.offsets(name, face.get(name, face_training.get(name)), style) \
                    if driver.kind != "still" else None
                if piece is not None:
                    off[index] = piece
                    moved = True
            if not moved or not np.all(np.isfinite(off)) or np.linalg.norm(off, axis=1).max() <= threshold:
                continue
            result.shapes.append(GeneratedShape(name, off, [], method, {}))
        say(f"  {part.path} ({part.role}): {how}; {len(result.shapes)} shapes")
        parts.append(result)
    part_offsets = {p.mesh.path: {g.name: g.offsets for g in p.shapes} for p in parts}
    checked = [g.name for g in generated] + [n for n in names if n not in face]
    collisions = collision_counts(tgt, {**face_training, **face}, part_offsets, checked)
    if guard:
        pushed = guard_collisions(tgt, generated, part_offsets, source_exemptions(pair))
        before = collisions
        collisions = collision_counts(tgt, {**face_training, **{g.name: g.offsets for g in generated}},
                                      part_offsets, checked)
        collisions["before_guard"] = {"teeth_total": before["teeth_total"], "eyes_total": before["eyes_total"]}
        collisions["guard_pushed_vertices"] = pushed
    return SecondaryResult(parts, collisions)


def source_exemptions(pair):
    """Same topology: ``exempt(name, role) -> (n,) bool`` marking the face vertices that the source's own
    shape already puts inside its part of that role (the guard carries the source's contacts as they
    are, so a character reproduces itself); None across topologies or without source parts."""
    src, tgt = pair.source, pair.target
    if pair.corr is not None or src.point_count != tgt.point_count:
        return None
    parts = _by_role(src.secondary)
    unit = 1.0 / (1000.0 * src.meters_per_unit)

    def exempt(name, role):
        m = parts.get(role)
        if m is None or name not in src.shape_names:
            return None
        moved = src.points + src.shape(name).offsets
        off = m.shape(name).offsets if name in m.shape_names else np.zeros_like(m.points)
        if role in TEETH_ROLES:
            return surface_depth(moved, m.points + off, m.mesh.triangles, BAND_MM * unit) > DEPTH_MM * unit
        centre, radius = rigid.fit_sphere(m.points)
        return inside_sphere(moved, rigid.fit_rigid(m.points, m.points + off).apply(centre), radius, DEPTH_MM * unit)
    return exempt


def guard_collisions(target, generated, part_offsets, exempt=None) -> dict:
    """Push the generated face shapes' vertices that newly go into the teeth or an eyeball back out
    (every generated shape; the artist's shapes are never touched; ``exempt(name, role)`` may spare
    vertices, see :func:`source_exemptions`). Changes ``generated`` in place; returns
    ``{shape: pushed vertex count}`` for the shapes it changed."""
    unit = 1.0 / (1000.0 * target.meters_per_unit)
    parts = [m for m in target.secondary if m.role in TEETH_ROLES + EYE_ROLES]
    spheres = {m.path: rigid.fit_sphere(m.points) for m in parts if m.role in EYE_ROLES}
    changed = {}
    for g in generated:
        moved = target.points + g.offsets
        pushed = np.zeros(len(moved), dtype=bool)
        for m in parts:
            off = part_offsets.get(m.path, {}).get(g.name)
            if off is None:
                off = m.shape(g.name).offsets if g.name in m.shape_names else np.zeros_like(m.points)
            spare = exempt(g.name, m.role) if exempt is not None else None
            if m.role in TEETH_ROLES:
                moved, p = push_out_of_surface(target.points, moved, m.points, m.points + off, m.mesh.triangles,
                                               DEPTH_MM * unit, BAND_MM * unit, spare)
            else:
                centre, radius = spheres[m.path]
                motion = rigid.fit_rigid(m.points, m.points + off)
                moved, p = push_out_of_sphere(target.points, moved, centre, motion.apply(centre), radius,
                                              DEPTH_MM * unit, spare)
            pushed |= p
        if pushed.any():
            moved = _pull_back_where_still_inside(target, moved, parts, spheres, part_offsets, g.name, unit, pushed)
            g.offsets = moved - target.points
            changed[g.name] = int(pushed.sum())
    return changed


def _pull_back_where_still_inside(target, moved, parts, spheres, part_offsets, name, unit, pushed):
    """Pushed vertices still newly inside some part after every part's push (pushed out of one tooth
    row into the other, e.g. an upper lip corner that a sealed ``mouthClose`` brings between both
    rows) are pulled back toward their rest position, which is outside by definition, halving their
    offset until they are out of every part."""
    tol, band = DEPTH_MM * unit, BAND_MM * unit

    def inside(points):
        hit = np.zeros(len(points), dtype=bool)
        for m in parts:
            off = part_offsets.get(m.path, {}).get(name)
            if off is None:
                off = m.shape(name).offsets if name in m.shape_names else np.zeros_like(m.points)
            if m.role in TEETH_ROLES:
                hit |= surface_depth(points, m.points + off, m.mesh.triangles, band) > tol
            else:
                centre, radius = spheres[m.path]
                hit |= inside_sphere(points, rigid.fit_rigid(m.points, m.points + off).apply(centre), radius, tol)
        return hit
    at_rest = inside(target.points)
    for _ in range(12):
        bad = np.flatnonzero(pushed & inside(moved) & ~at_rest)
        if bad.size == 0:
            break
        moved[bad] = target.points[bad] + 0.5 * (moved[bad] - target.points[bad])
    return moved


def collision_counts(target, face_offsets: dict, part_offsets: dict, names) -> dict:
    """New collisions per shape in ``names`` (the target's neutral is the reference).

    ``face_offsets`` ``{name: (n_face, 3)}``, ``part_offsets`` ``{mesh path: {name: (n, 3)}}``; a
    shape missing there is the artist's (the target's own shape on that mesh) or the rest.
    Returns ``{"teeth": {shape: count}, "eyes": {shape: count}, "teeth_total", "eyes_total"}``."""
    face_rest = target.points
    teeth = {m.path: m for m in target.secondary if m.role in TEETH_ROLES}
    eyes = {m.path: m for m in target.secondary if m.role in EYE_ROLES}
    zero = np.zeros_like(face_rest)

    def part_off(m, name):
        got = part_offsets.get(m.path, {}).get(name)
        if got is not None:
            return got
        return m.shape(name).offsets if name in m.shape_names else np.zeros_like(m.points)

    out = {"teeth": {}, "eyes": {}}
    unit = 1.0 / (1000.0 * target.meters_per_unit)     # one mm in the target's units
    spheres = {p: rigid.fit_sphere(m.points) for p, m in eyes.items()}
    for name in names:
        moved = face_rest + face_offsets.get(name, zero)
        if teeth and any(fnmatch.fnmatchcase(name, pat) for pat in TEETH_COLLISION_SHAPES):
            out["teeth"][name] = sum(new_surface_collisions(face_rest, moved, m.points, m.points + part_off(m, name),
                                                            m.mesh.triangles, DEPTH_MM * unit, BAND_MM * unit)
                                     for m in teeth.values())
        if eyes:
            count = 0
            for p, m in eyes.items():
                centre, radius = spheres[p]
                motion = rigid.fit_rigid(m.points, m.points + part_off(m, name))
                count += new_sphere_collisions(face_rest, moved, centre, motion.apply(centre), radius, DEPTH_MM * unit)
            out["eyes"][name] = count
    out["teeth_total"] = int(sum(out["teeth"].values()))
    out["eyes_total"] = int(sum(out["eyes"].values()))
    return out

