"""WEIGHTS.json: hand-set region weights ``{shape: {region: {training shape: weight}}}``."""

from __future__ import annotations

import numpy as np

from ..errors import UsdFaceKeyError
from .jsonfile import load_json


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
                if not isinstance(w, (int, float)) or isinstance(w, bool) or not np.isfinite(w):
                    raise UsdFaceKeyError(f"weight of '{shape}'/'{region}'/'{t}' is not a number",
                                          file=path, code="weights.format")
                out[shape][region][t] = float(w)
    return out
