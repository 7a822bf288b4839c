"""Leave-out metrics: how close generated key shapes are to the artist's.

Everything is arrays in, numbers out (no pxr). Distances are reported in
millimetres: pass the stage's ``meters_per_unit``.

Per shape (and per region, over the region's vertices):

- ``rms``: root mean square of the per-vertex error over all points (headline);
- ``moving``: mean error over the points whose true offset exceeds
  ``moving_mm`` (0.1 mm);
- ``leak``: mean error over the points that do not move in the truth;
- ``cosine``: cosine between the flattened predicted and true displacement
  fields (1 = same direction everywhere, weighted by magnitude);
- ``peak``: max |pred| / max |true| (peak-motion ratio);
- ``flips``: triangles whose normal is reversed against the neutral in the
  prediction but not in the truth (the artist's own flips are not counted).

``zero`` scores the zero shape (no motion) for scale.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .mesh import reversed_normals

#: Points whose true offset is below this many millimetres "do not move".
MOVING_MM = 0.1

METRICS = ("rms", "moving", "leak", "cosine", "peak", "flips")


def flipped_triangles(rest_points: np.ndarray, triangles: np.ndarray, offsets: np.ndarray,
                      rest_cross: np.ndarray | None = None) -> np.ndarray:
    """Mask of triangles whose normal points against the neutral's, ``(..., m) bool``.

    ``offsets`` is ``(..., n, 3)``. Degenerate rest triangles never count. ``rest_cross``
    ``(3, m)``: the neutral's ``mesh.triangle_cross_components`` when the caller keeps it.
    """
    offsets = np.asarray(offsets, dtype=np.float64)
    lead = offsets.shape[:-2]
    flat = offsets.reshape((-1,) + offsets.shape[-2:])
    return reversed_normals(rest_points, triangles, flat, rest_cross=rest_cross).reshape(lead + (len(triangles),))


def shape_metrics(pred: np.ndarray, true: np.ndarray, meters_per_unit: float = 1.0,
                  rest_points: np.ndarray | None = None, triangles: np.ndarray | None = None,
                  point_mask: np.ndarray | None = None, triangle_mask: np.ndarray | None = None,
                  moving_mm: float = MOVING_MM) -> dict:
    """Metrics of one predicted shape against the truth (``(n, 3)`` offsets each).

    ``point_mask`` / ``triangle_mask`` restrict the figures to a region.
    Undefined figures (no moving point, zero motion) are NaN.
    """
    mm = 1000.0 * float(meters_per_unit)
    pred = np.asarray(pred, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    if point_mask is not None:
        p, t = pred[point_mask], true[point_mask]
    else:
        p, t = pred, true
    err = np.linalg.norm(p - t, axis=-1) * mm
    true_len = np.linalg.norm(t, axis=-1) * mm
    pred_len = np.linalg.norm(p, axis=-1) * mm
    moving = true_len > moving_mm
    out = {
        "rms": float(np.sqrt(np.mean(err ** 2))) if err.size else float("nan"),
        "moving": float(err[moving].mean()) if moving.any() else float("nan"),
        "leak": float(err[~moving].mean()) if (~moving).any() else float("nan"),
    }
    norm = np.linalg.norm(p) * np.linalg.norm(t)
    out["cosine"] = float(np.sum(p * t) / norm) if norm > 0 else float("nan")
    peak_true = true_len.max() if true_len.size else 0.0
    out["peak"] = float(pred_len.max() / peak_true) if peak_true > 0 else float("nan")
    if rest_points is not None and triangles is not None:
        flipped = flipped_triangles(rest_points, triangles, np.stack([pred, true]))
        excess = flipped[0] & ~flipped[1]
        if triangle_mask is not None:
            excess = excess[triangle_mask]
        out["flips"] = int(excess.sum())
    else:
        out["flips"] = 0
    return out


@dataclass
class Evaluation:
    """Per-shape and per-region figures of one method on held-out shapes.

    Attributes
    ----------
    names : held-out shape names
    shapes : {name: metrics dict}
    regions : {name: {region: metrics dict}}
    mean : metrics averaged over shapes (NaNs ignored; flips summed)
    """

    names: list
    shapes: dict
    regions: dict = field(default_factory=dict)
    mean: dict = field(default_factory=dict)

    def column(self, metric: str) -> np.ndarray:
        return np.array([self.shapes[name][metric] for name in self.names], dtype=np.float64)


def aggregate(per_shape: Sequence[dict]) -> dict:
    """Mean of each metric over shapes (NaN ignored); ``flips`` is the total."""
    out = {}
    for metric in METRICS:
        values = np.array([s[metric] for s in per_shape], dtype=np.float64)
        if metric == "flips":
            out[metric] = int(np.nansum(values))
        else:
            out[metric] = float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")
    return out


def evaluate(pred: np.ndarray, true: np.ndarray, names: Sequence[str], meters_per_unit: float,
             rest_points: np.ndarray | None = None, triangles: np.ndarray | None = None,
             triangle_regions: np.ndarray | None = None, region_names: Sequence[str] | None = None,
             moving_mm: float = MOVING_MM) -> Evaluation:
    """Score predicted shapes ``(k, n, 3)`` against the truth ``(k, n, 3)``.

    Regions (per triangle ids) give per-region figures over the vertices of
    the region's triangles.
    """
    pred = np.asarray(pred, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    names = list(names)
    if pred.shape != true.shape or pred.shape[0] != len(names):
        raise ValueError(f"pred {pred.shape} and true {true.shape} must match and have {len(names)} shapes")
    shapes, regions = {}, {}
    masks = []
    if triangle_regions is not None and triangles is not None:
        triangle_regions = np.asarray(triangle_regions, dtype=np.int64)
        region_names = list(region_names) if region_names is not None else \
            [f"region{i}" for i in range(int(triangle_regions.max()) + 1)]
        n = pred.shape[1]
        for r, region in enumerate(region_names):
            tri = triangle_regions == r
            pts = np.zeros(n, dtype=bool)
            pts[np.asarray(triangles)[tri].ravel()] = True
            if pts.any():
                masks.append((region, pts, tri))
    for e, name in enumerate(names):
        shapes[name] = shape_metrics(pred[e], true[e], meters_per_unit, rest_points, triangles,
                                     moving_mm=moving_mm)
        if masks:
            regions[name] = {region: shape_metrics(pred[e], true[e], meters_per_unit, rest_points, triangles,
                                                   point_mask=pts, triangle_mask=tri, moving_mm=moving_mm)
                             for region, pts, tri in masks}
    return Evaluation(names, shapes, regions, aggregate([shapes[n_] for n_ in names]))


def zero_shape(true: np.ndarray, names: Sequence[str], meters_per_unit: float, **kwargs) -> Evaluation:
    """Scores of predicting no motion at all (for scale)."""
    true = np.asarray(true, dtype=np.float64)
    return evaluate(np.zeros_like(true), true, names, meters_per_unit, **kwargs)


def worse_count(method: Evaluation, baseline: Evaluation, factor: float = 1.10, metric: str = "rms") -> int:
    """Shapes whose ``metric`` is more than ``factor`` times the baseline's."""
    a, b = method.column(metric), baseline.column(metric)
    return int(np.sum(a > factor * b))


def summary(method: Evaluation, baseline: Evaluation | None = None) -> dict:
    """Means plus, against a baseline, the RMS ratio and the count of shapes >10% worse."""
    out = dict(method.mean)
    if baseline is not None:
        out["rms_ratio"] = method.mean["rms"] / baseline.mean["rms"] if baseline.mean["rms"] > 0 else float("nan")
        out["worse10"] = worse_count(method, baseline)
        out["peak_vs_baseline"] = method.mean["peak"] / baseline.mean["peak"] \
            if baseline.mean["peak"] > 0 else float("nan")
    return out


# ----------------------------------------------------------------------------- contacts

#: The contact checks ``evaluate`` reports: single shapes and the source's combinations
#: (a corrective on its base, blink with squint), with the feature each concerns.
CONTACT_CHECKS = (
    (("eyeBlinkLeft",), "eyeLeft"), (("eyeBlinkRight",), "eyeRight"),
    (("eyeBlinkLeft", "eyeSquintLeft"), "eyeLeft"), (("eyeBlinkRight", "eyeSquintRight"), "eyeRight"),
    (("jawOpen", "mouthClose"), "lips"), (("mouthPressLeft",), "lips"), (("mouthPressRight",), "lips"),
    (("mouthRollUpper",), "lips"), (("mouthRollLower",), "lips"),
)


def contact_checks(names, held_out, predictions: dict, truth, target_points, target_contacts,
                   meters_per_unit: float, source_points=None, source_offsets=None, source_contacts=None) -> dict:
    """Lid gaps, lip openings and crossings per check and method, against the artist's (mm).

    Parameters
    ----------
    names : k shape names (rows of every offsets array)
    held_out : names of the generated shapes (a check is reported when it includes one)
    predictions : {method: (k, n_t, 3) offsets}
    truth : (k, n_t, 3) artist offsets
    target_points : (n_t, 3)
    target_contacts, source_contacts : contacts.Contacts
    source_points : (n_s, 3) in the target's frame; source_offsets : (k, n_s, 3)

    Returns
    -------
    {"checks": {label: {"feature", "artist": figures, "source": figures, method: figures}},
     "crossings": {method or "artist": {shape: {feature: excess crossings over the source's}}},
     "excess_crossings": {method or "artist": total}}
    where figures are ``ContactFeature.check``'s dicts.
    """
    index = {n: i for i, n in enumerate(names)}
    held = set(held_out)
    out = {"checks": {}, "crossings": {}, "excess_crossings": {}}

    def source_check(feature, shapes):
        if source_contacts is None or feature not in source_contacts.features or source_offsets is None:
            return None
        f = source_contacts.features[feature]
        offsets = sum(source_offsets[index[s]] for s in shapes)
        return f.check(source_points + offsets, source_points, meters_per_unit)

    for shapes, feature in CONTACT_CHECKS:
        if feature not in target_contacts.features or not all(s in index for s in shapes) \
                or not held.intersection(shapes):
            continue
        f = target_contacts.features[feature]
        entry = {"feature": feature,
                 "artist": f.check(target_points + sum(truth[index[s]] for s in shapes), target_points,
                                   meters_per_unit),
                 "source": source_check(feature, shapes)}
        for method, offsets in predictions.items():
            entry[method] = f.check(target_points + sum(offsets[index[s]] for s in shapes), target_points,
                                    meters_per_unit)
        out["checks"]["+".join(shapes)] = entry
    features = [name for name in target_contacts.features
                if source_contacts is not None and name in source_contacts.features]
    source_cross = {s: {name: (source_check(name, (s,)) or {"crossings": 0})["crossings"] for name in features}
                    for s in held_out}
    for method, offsets in list(predictions.items()) + [("artist", truth)]:
        per_shape = {}
        for s in held_out:
            excess = {}
            for name in features:
                f = target_contacts.features[name]
                count = f.check(target_points + offsets[index[s]], target_points, meters_per_unit)["crossings"]
                if count > source_cross[s][name]:
                    excess[name] = count - source_cross[s][name]
            if excess:
                per_shape[s] = excess
        out["crossings"][method] = per_shape
        out["excess_crossings"][method] = int(sum(sum(v.values()) for v in per_shape.values()))
    return out
