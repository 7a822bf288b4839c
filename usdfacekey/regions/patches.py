"""Cleaning a labelling of faces into patches (no pxr).

``one_patch_per_label`` (motion patterns): each label keeps its largest
edge-connected piece; other pieces, and labels smaller than ``min_faces``,
join the neighbouring label they share most edges with.
``split_and_merge_small`` (gradient k-means): every edge-connected piece is a
patch of its own; patches lighter than ``min_size`` join their most-shared
neighbour, smallest first.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


def one_patch_per_label(labels, pairs, min_faces):
    """Each label one connected patch; pieces and tiny labels join their best neighbour."""
    f = len(labels)
    for _ in range(50):
        same = labels[pairs[:, 0]] == labels[pairs[:, 1]]
        e = pairs[same]
        graph = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(f, f))
        _, comp = connected_components(graph, directed=False)
        sizes = np.bincount(comp)
        # the largest component of each label is its patch (if big enough)
        keep = np.zeros(len(sizes), dtype=bool)
        for lab in np.unique(labels):
            comps = np.unique(comp[labels == lab])
            best = comps[np.argmax(sizes[comps])]
            keep[best] = sizes[best] >= min_faces
        small = np.flatnonzero(~keep)
        if not len(small):
            return labels
        changed = False
        for c in small[np.argsort(sizes[small], kind="stable")]:
            members = comp == c
            a, b = members[pairs[:, 0]], members[pairs[:, 1]]
            border = np.concatenate([labels[pairs[a & ~b, 1]], labels[pairs[b & ~a, 0]]])
            if not len(border):
                continue     # an isolated island (its own mesh component) keeps its label
            votes = np.bincount(border)
            labels[members] = int(np.argmax(votes))
            changed = True
        if not changed:
            return labels
    return labels


def _pieces(labels: np.ndarray, pairs: np.ndarray, m: int) -> np.ndarray:
    """Split every label into edge-connected patches; returns new labels."""
    same = labels[pairs[:, 0]] == labels[pairs[:, 1]]
    p = pairs[same]
    graph = sp.coo_matrix((np.ones(len(p)), (p[:, 0], p[:, 1])), shape=(m, m))
    _, comp = connected_components(graph, directed=False)
    return comp.astype(np.int64)


def split_and_merge_small(labels: np.ndarray, pairs: np.ndarray, weights: np.ndarray, min_size: float) -> np.ndarray:
    """Split ``labels (m,)`` into edge-connected pieces (``pairs (p, 2)``), then merge pieces whose
    summed ``weights`` are below ``min_size`` into their most-shared neighbour; new labels ``(m,)``."""
    labels = _pieces(labels, pairs, len(labels))
    for _ in range(50):
        _, labels = np.unique(labels, return_inverse=True)
        size = np.bincount(labels, weights=weights)
        small = np.flatnonzero(size < min_size)
        if not small.size:
            break
        target = small[np.argmin(size[small])]
        a, b = labels[pairs[:, 0]], labels[pairs[:, 1]]
        border = np.concatenate([b[a == target], a[b == target]])
        border = border[border != target]
        if not border.size:
            labels[labels == target] = labels[labels != target][0] if (labels != target).any() else target
            continue
        labels[labels == target] = np.bincount(border).argmax()
    _, labels = np.unique(labels, return_inverse=True)
    return labels
