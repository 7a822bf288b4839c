"""Automatic face regions: segmenters of a target's faces by how they move (no pxr).

The registry (``SEGMENTERS``) is what ``usdfacekey regions --algorithm`` and
``evaluate --auto-regions`` offer. A segmenter is a function

    segmenter(points, triangles, triangle_face, face_count, offsets, shape_names, count) -> Segmentation

of the target neutral and the ``(k, n, 3)`` plain transfers of the source's
shapes. To add one: write its module here and add a line to ``SEGMENTERS``.
This module is pure Python, so the command line can list the choices without
loading numpy; :func:`segmenter` imports the chosen one.
"""

from __future__ import annotations

from importlib import import_module

#: name -> (module in this package, function, one-line description)
SEGMENTERS = {
    "patterns": ("motion_patterns", "segment_motion_patterns",
                 "k-means of which shapes move each face (smoothed, normalised)"),
    "segment": ("gradient_kmeans", "segment_by_gradients",
                "k-means of the PCA of per-triangle log-gradient features"),
}
#: ``patterns`` by measurement and by looking (see README "How good is it"): on the real
#: pair ``segment`` gave two half-face regions and 6-face fragments.
DEFAULT_SEGMENTER = "patterns"
#: Clusters among moving faces before the left/right split.
DEFAULT_COUNT = 6


def segmenter(name: str):
    """The segmenter function registered as ``name`` (ValueError for an unknown name)."""
    if name not in SEGMENTERS:
        raise ValueError(f"algorithm must be one of {tuple(SEGMENTERS)}, got {name!r}")
    module, function, _ = SEGMENTERS[name]
    return getattr(import_module(f"{__name__}.{module}"), function)
