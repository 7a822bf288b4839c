"""WEIGHTS.json: hand-set region weights ``{shape: {region: {training shape: weight}}}``.

Policy (README "Region weights"): every weight is a number in [0, 1]
(:data:`MAX_HAND_WEIGHT`, the bound of the automatic weights: larger weights
extrapolate the mappings through their exponentials); anything else is a
located error of the file. A shape's regions that the file does not name get
automatic weights; a region named with ``{}`` gets no training (plain transfer).
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import UsdFaceKeyError
from .jsonfile import load_json

#: Largest hand weight (``engine.weights.DEFAULT_MAX_WEIGHT``, the clip of the automatic weights).
MAX_HAND_WEIGHT = 1.0


def weights_file(weights) -> str | None:
    """The WEIGHTS.json path that a ``weights`` option names: a path other than "auto", else None
    (None, "auto" and a dict of weights name no file)."""
    if isinstance(weights, (str, os.PathLike)) and os.fspath(weights) != "auto":
        return os.fspath(weights)
    return None


def _number(value):
    """A JSON number as a float, or None (booleans, strings, integers too large for a float)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        value = float(value)
    except OverflowError:
        return None
    return value if np.isfinite(value) else None


def load_weights(path, shapes, regions, training):
    """Read and check WEIGHTS.json: ``{shape: {region: {training shape: weight}}}``."""
    data = load_json(path, "weights")
    if not isinstance(data, dict):
        raise UsdFaceKeyError("weights must be a JSON object {shape: {region: {training: w}}}",
                              file=path, code="weights.format")
    out = {}
    for shape, per_region in data.items():
        if shape not in shapes:
            raise UsdFaceKeyError(f"weights given for '{shape}', which is not a shape to generate",
                                  file=path, code="weights.format")
        if not isinstance(per_region, dict):
            raise UsdFaceKeyError(f"weights of '{shape}' must be an object {{region: {{...}}}}",
                                  file=path, code="weights.format")
        out[shape] = {}
        for region, tw in per_region.items():
            if region not in regions:
                raise UsdFaceKeyError(f"weights of '{shape}' name region '{region}', not one of "
                                      f"{', '.join(regions)}", file=path, code="weights.format")
            if not isinstance(tw, dict):
                raise UsdFaceKeyError(f"weights of '{shape}'/'{region}' must be an object",
                                      file=path, code="weights.format")
            out[shape][region] = {}
            for t, w in tw.items():
                if t not in training:
                    raise UsdFaceKeyError(f"weights of '{shape}'/'{region}' use '{t}', which is not "
                                          f"a training shape ({', '.join(training) or 'none'})",
                                          file=path, code="weights.format")
                value = _number(w)
                if value is None:
                    raise UsdFaceKeyError(f"weight of '{shape}'/'{region}'/'{t}' is not a finite number",
                                          file=path, code="weights.format")
                if not 0 <= value <= MAX_HAND_WEIGHT:
                    raise UsdFaceKeyError(f"weight of '{shape}'/'{region}'/'{t}' is {value:g}; weights must be "
                                          f"between 0 and {MAX_HAND_WEIGHT:g}", file=path, code="weights.range")
                out[shape][region][t] = value
    return out
