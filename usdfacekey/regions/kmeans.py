"""Deterministic k-means, shared by the segmenters (no pxr)."""

from __future__ import annotations

import numpy as np


def kmeans(x: np.ndarray, count: int, seed_index: int | None = None, iterations: int = 30) -> np.ndarray:
    """Labels ``(N,)`` of ``x (N, d)`` in ``count`` clusters.

    Farthest-point initialisation from ``seed_index`` (default: the row of
    largest norm), then Lloyd iterations until the labels stop changing (at
    most ``iterations``). Distances are exact squared differences, one centre
    at a time (memory ``N d``), so ties break the same way on every machine.
    """
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    count = max(1, min(int(count), n))
    first = int(np.argmax(np.linalg.norm(x, axis=1))) if seed_index is None else int(seed_index)
    centers = [x[first]]
    dist = np.sum((x - centers[0]) ** 2, axis=1)
    for _ in range(1, count):
        nxt = int(np.argmax(dist))
        centers.append(x[nxt])
        dist = np.minimum(dist, np.sum((x - x[nxt]) ** 2, axis=1))
    centers = np.array(centers)
    labels = np.zeros(n, dtype=np.int64)
    for step in range(iterations):
        d = np.stack([np.sum((x - c) ** 2, axis=1) for c in centers], axis=1)
        new = np.argmin(d, axis=1)
        if step > 0 and np.array_equal(new, labels):
            break
        labels = new
        for c in range(len(centers)):
            members = labels == c
            if members.any():
                centers[c] = x[members].mean(axis=0)
    return labels
