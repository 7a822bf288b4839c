"""A coarse proxy of a dense mesh, on which the style fields are fitted (``style.learn_style``).

The style fields are smooth by construction (a Laplacian-regularised ridge
fit), yet on a dense mesh their fit is most of the job's time: every one of
``style.CANDIDATES`` is solved once on all training samples and once per
cross-validation fold, over every vertex. On a mesh of ``MIN_POINTS`` points
or more, the fits run instead on a proxy of about ``PROXY_POINTS`` nodes:

- the nodes are connected patches of the mesh graph (``multilevel.aggregates``
  with the smallest ring radius that gives at most ``PROXY_POINTS`` patches),
  two nodes are neighbours when an edge joins their patches (unit weights: the
  proxy is a mesh graph like any other, so the fit's unit-free smoothness and
  prior mean what they mean on the usual face meshes);
- a node's data is the mean of its patch's (the training shapes' transfer and
  the artist's offsets), its region the most frequent among its vertices, its
  mirror twin the patch most of its vertices' twins fall in (none when fewer
  than half of them have a twin);
- a field fitted on the proxy comes back to the mesh by one rule
  (``Proxy.lift``): every vertex takes its patch's value, then as many rings of
  neighbour averaging as the patches' radius (the patch steps become ramps as
  wide as a patch; linear in the values, so ``lift`` of a constant is that
  constant).

The proxy has about ``PROXY_POINTS`` nodes whatever the mesh's resolution: a
mesh subdivided twice gets about the same proxy as once. Everything the fit
scores (the left-out predictions, the per-region strength, the chosen models)
is computed on the mesh itself, with the lifted fields.

Why not fit on every vertex: the fit's smoothness term (a combinatorial Laplacian) and its
data term scale differently with the resolution (subdividing a face 1->4 keeps the first and
quadruples the second), so on a dense mesh the fields came out rougher than the same face's
at the resolution its constants were chosen at. ``benchmarks/bench_proxy.py`` (ICT ->
ict_stylized, 45 held-out shapes, compared on the coarse face's own points): subdivided once
(37k points), the fit on every point was 0.203 (median) / 4.87 (worst shape) of the coarse
fit's change away from it, held-out error 0.422x transfer against the coarse face's 0.414x;
on the proxy (3,135 nodes) 0.151 / 0.728 and 0.419x, and the fit took 4.2 s instead of 33 s.

Constants: ``MIN_POINTS`` is ``multilevel.MIN_POINTS`` (the usual face meshes,
9k-20k points, keep their exact results); ``PROXY_POINTS`` is about the shared
ICT face's resolution (9,409 points), at which the style's constants were
chosen. The node budget was tried on the ICT face subdivided once and twice
(the nearest size to 10k instead: 11,762 nodes at 37k points, 0.411x; 12,430 at 148k,
0.417x with one region's style lost; at most 10k: 3,135 and 6,305 nodes, 0.419x and
0.413x against the coarse face's 0.414x); ``tests/engine/test_proxy.py`` checks the 37k case.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .multilevel import MIN_POINTS as MULTILEVEL_MIN_POINTS
from .multilevel import aggregates

#: Meshes with at least this many points are fitted on a proxy (below: on the mesh itself).
MIN_POINTS = MULTILEVEL_MIN_POINTS
#: At most this many proxy nodes (the patches' ring radius is the smallest that gives no more).
PROXY_POINTS = 10000
#: The largest patch radius tried (a 20M-point mesh at 10k nodes needs about radius 30).
MAX_RADIUS = 64


@dataclass
class Proxy:
    """A coarse proxy of a mesh graph.

    Attributes
    ----------
    labels : (n,) int, the node (patch) of every mesh vertex
    radius : int, the patches' ring radius (also the lift's smoothing rings)
    laplacian : (m, m) graph Laplacian of the nodes (unit weights)
    fine_laplacian : (n, n) the mesh's graph Laplacian
    sizes : (m,) vertices per patch
    """

    labels: np.ndarray
    radius: int
    laplacian: sp.csr_matrix
    fine_laplacian: sp.csr_matrix
    sizes: np.ndarray

    def __post_init__(self):
        n = len(self.labels)
        adjacency = sp.csr_matrix(sp.diags(self.fine_laplacian.diagonal()) - self.fine_laplacian + sp.identity(n))
        # One averaging step, row-normalised: (n, n).
        self._average = sp.csr_matrix(sp.diags(1.0 / np.asarray(adjacency.sum(axis=1)).ravel()) @ adjacency)

    @property
    def node_count(self) -> int:
        return len(self.sizes)

    def restrict(self, values: np.ndarray) -> np.ndarray:
        """Patch means of per-vertex ``values`` ``(..., n, d)``, ``(..., m, d)``."""
        values = np.asarray(values, dtype=np.float64)
        n, m = len(self.labels), self.node_count
        lead, tail = values.shape[:-2], values.shape[-1]
        flat = np.moveaxis(values, -2, 0).reshape(n, -1)
        mean = sp.csr_matrix((1.0 / self.sizes[self.labels], (self.labels, np.arange(n))), shape=(m, n)) @ flat
        return np.moveaxis(np.asarray(mean).reshape((m,) + lead + (tail,)), 0, -2)

    def majority(self, values: np.ndarray) -> np.ndarray:
        """The most frequent of the int ``values`` (n,) >= 0 in every patch (ties: the lowest), ``(m,)``."""
        values = np.asarray(values, dtype=np.int64)
        counts = sp.csr_matrix((np.ones(len(values)), (self.labels, values)),
                               shape=(self.node_count, int(values.max()) + 1)).toarray()
        return counts.argmax(axis=1).astype(np.int64)

    def twins(self, twin: np.ndarray | None) -> np.ndarray | None:
        """Every node's mirror twin from the vertices' (``twin`` (n,), -1: none), ``(m,)``."""
        if twin is None:
            return None
        twin = np.asarray(twin, dtype=np.int64)
        has = twin >= 0
        m = self.node_count
        if not has.any():
            return -np.ones(m, dtype=np.int64)
        pairs = sp.csr_matrix((np.ones(int(has.sum())), (self.labels[has], self.labels[twin[has]])),
                              shape=(m, m))
        paired = np.asarray(pairs.sum(axis=1)).ravel()
        best = np.asarray(pairs.argmax(axis=1)).ravel().astype(np.int64)
        return np.where(paired >= 0.5 * self.sizes, best, -1)

    def lift(self, values: np.ndarray) -> np.ndarray:
        """A per-node field ``(m, ...)`` on the mesh, ``(n, ...)``: the patch's value, then
        ``radius`` rings of averaging each vertex with its edge neighbours (``style.smooth_vertex_field``'s
        rule, its normalisation folded into one matrix)."""
        values = np.asarray(values, dtype=np.float64)
        shape = values.shape[1:]
        field = values.reshape(len(values), -1)[self.labels]
        for _ in range(self.radius):
            field = self._average @ field
        return field.reshape((len(self.labels),) + shape)


def wants_proxy(point_count: int) -> bool:
    """Whether a mesh of ``point_count`` points is fitted on a proxy."""
    return point_count >= MIN_POINTS


def build_proxy(laplacian: sp.spmatrix, target: int = PROXY_POINTS) -> Proxy:
    """The proxy of the mesh graph of ``laplacian`` (n, n) with at most ``target`` nodes (when the
    largest radius tried gets there)."""
    graph = sp.csr_matrix(laplacian)
    n = graph.shape[0]
    radius, labels = 1, aggregates(graph, 1)
    while int(labels.max()) + 1 > target and radius < MAX_RADIUS:
        radius += 1
        labels = aggregates(graph, radius)
    m = int(labels.max()) + 1
    restrict = sp.csr_matrix((np.ones(n), (labels, np.arange(n))), shape=(m, n))
    pattern = sp.csr_matrix((np.ones(graph.nnz), graph.indices, graph.indptr), shape=(n, n))
    touching = (restrict @ pattern @ restrict.T).tocsr()
    touching.setdiag(0)
    touching.eliminate_zeros()
    touching.data[:] = 1.0
    coarse = (sp.diags(np.asarray(touching.sum(axis=1)).ravel()) - touching).tocsr()
    return Proxy(labels, radius, coarse, graph, np.bincount(labels, minlength=m).astype(np.float64))
