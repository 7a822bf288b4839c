"""Scoring a whole character's secondary meshes in a leave-out run (``evaluate``).

The truth's held-out shapes are hidden on every mesh (:func:`training_view`),
``jobs.secondary.generate_secondary`` makes them from the method's face
shapes, and each mesh is scored against the artist's: RMS (mm) per shape and,
for rigid parts, the fitted motions' rotation and translation errors and
amplitude ratio; plus the new-collision counts of the generated set (after
and before the guard) and of the artist's own.
"""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np

from ..engine import rigid
from ..usdio.write import GeneratedShape
from .secondary import collision_counts, generate_secondary


def training_view(truth, train):
    """``truth`` as a target with only the ``train`` shapes, on the face and on every secondary mesh."""
    keep = set(train)
    parts = [replace(m, shapes=[s for s in m.shapes if s.name in keep]) for m in truth.secondary]
    return replace(truth, shapes=[s for s in truth.shapes if s.name in keep], secondary=parts)


def evaluate_secondary(prepared, train, held, face_predictions: dict, method="mapped") -> dict:
    """Score the secondary meshes of a leave-out run against the artist's full set.

    ``prepared``: the PreparedPair of (source, truth); ``face_predictions`` ``{held shape: (n, 3)}``
    the method's face offsets. Returns per mesh and shape RMS (mm) and, for rigid parts, the rotation
    (deg) and translation (mm) error of the fitted motions and their amplitude ratio (largest point
    displacement, generated / artist), and the new-collision counts of the generated set (after and
    before the guard) and of the artist's own set."""
    truth = prepared.target
    view = training_view(truth, train)
    pair = SimpleNamespace(source=prepared.source, target=view, corr=prepared.corr, scale=prepared.scale,
                           to_target=prepared.to_target)
    generated = [GeneratedShape(n, np.array(face_predictions[n], dtype=np.float64), [], method, {}) for n in held]
    result = generate_secondary(pair, generated, None, method)
    mm = 1000.0 * truth.meters_per_unit
    by_path = {p.mesh.path: p for p in result.parts}
    meshes = {}
    for m in truth.secondary:
        part = by_path.get(m.path)
        made = {g.name: g.offsets for g in part.shapes} if part is not None else {}
        names = [n for n in dict.fromkeys(list(made) + [s.name for s in m.shapes]) if n not in set(train)]
        shapes = {}
        for n in names:
            true = m.shape(n).offsets if n in m.shape_names else np.zeros_like(m.points)
            pred = made.get(n, np.zeros_like(m.points))
            rec = {"rms_mm": float(np.sqrt(((pred - true) ** 2).sum(axis=1).mean())) * mm,
                   "truth_max_mm": float(np.linalg.norm(true, axis=1).max()) * mm,
                   "generated_max_mm": float(np.linalg.norm(pred, axis=1).max()) * mm,
                   "generated": n in made, "in_truth": n in m.shape_names}
            if m.handling in ("rigid", "eyeball"):
                est = rigid.fit_rigid(m.points, m.points + pred)
                tru = rigid.fit_rigid(m.points, m.points + true)
                err = rigid.motion_errors(est, tru, m.points)
                rec.update({"rotation_error_deg": err["rotation_deg"], "translation_error_mm": err["translation"] * mm,
                            "amplitude_ratio": (rec["generated_max_mm"] / rec["truth_max_mm"]
                                                if rec["truth_max_mm"] > 0 else None),
                            "truth_rotation_deg": tru.angle_deg, "generated_rotation_deg": est.angle_deg})
            shapes[n] = rec
        meshes[m.path] = {"role": m.role, "handling": m.handling, "how": part.how if part else "untouched",
                          "shapes": shapes}
    artist = collision_counts(truth, {s.name: s.offsets for s in truth.shapes}, {}, held)
    return {"meshes": meshes, "collisions": result.collisions,
            "artist_collisions": {"teeth_total": artist["teeth_total"], "eyes_total": artist["eyes_total"]},
            "guarded_face": {g.name: g.offsets for g in generated}}


def format_secondary(block) -> str:
    """Readable lines of :func:`evaluate_secondary`'s report (without the guarded face offsets)."""
    lines = ["", "secondary meshes: RMS mm; rigid parts: rotation error deg, translation error mm, "
             "amplitude generated/artist"]
    for path, mesh in block["meshes"].items():
        lines.append(f"  {path} ({mesh['role']}, {mesh['handling']}): {mesh['how']}")
        for n, r in mesh["shapes"].items():
            extra = ""
            if "rotation_error_deg" in r:
                amp = r["amplitude_ratio"]
                extra = (f"  rot {r['rotation_error_deg']:5.2f} deg  trans {r['translation_error_mm']:6.2f} mm  "
                         f"amp {'-' if amp is None else f'{amp:.2f}'}")
            lines.append(f"    {n:22s} {r['rms_mm']:7.3f}{extra}")
    c = block["collisions"]
    before = c.get("before_guard", c)
    lines.append(f"  new collisions (generated): teeth {c['teeth_total']}, eyes {c['eyes_total']} "
                 f"(before the guard: teeth {before['teeth_total']}, eyes {before['eyes_total']}); "
                 f"artist's own set: teeth {block['artist_collisions']['teeth_total']}, "
                 f"eyes {block['artist_collisions']['eyes_total']}")
    return "\n".join(lines)
