"""A same-topology identity stand-in for ``usdfacekey.method.generate_shapes`` (tests only).

Plain transfer on identical meshes is the identity: each generated shape is
the source's offsets; 'mapped' returns the artist's offsets for training
shapes and the source's otherwise, with uniform per-region weights.
"""

from types import SimpleNamespace

import numpy as np


def generate_shapes(target_points, target_triangles, source_points, source_triangles,
                    source_offsets, source_names, training_offsets, triangle_regions,
                    region_names, correspondence=None, vertex_correspondence=None,
                    weights="auto", method="mapped"):
    assert len(target_points) == len(source_points)
    offsets = np.array(source_offsets, dtype=np.float64)
    transfer = offsets.copy()
    training = list(training_offsets)
    used = {}
    if method == "mapped":
        for i, name in enumerate(source_names):
            if name in training_offsets:
                offsets[i] = training_offsets[name]
            elif isinstance(weights, dict) and name in weights:
                used[name] = weights[name]
            else:
                used[name] = {r: {t: 1.0 / len(training) for t in training} for r in region_names}
    return SimpleNamespace(names=list(source_names), offsets=offsets, transfer=transfer,
                           weights=used, training_names=training, guards={"degenerate": 0})
