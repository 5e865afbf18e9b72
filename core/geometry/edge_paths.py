"""Shortest distances along a mesh's edges from a set of seed vertices, up to a limit.

Small meshes relax every edge at once with numpy (Bellman–Ford, one sweep per ring of growth); large ones run
Dijkstra's algorithm in a numba kernel (compiled on first use), whose cost grows with the vertices reached rather
than with rings × edges.
"""

import heapq

import numpy as np

from ..jit import LazyKernels

_kernel = LazyKernels(globals())

# Above this many vertices the compiled Dijkstra pays for its compilation (measured: a 134k-vertex scan, 60 mm limit,
# 1 mm edges: the numpy sweeps take ~5 s).
KERNEL_FROM = 20000


def edge_distances(vertices: np.ndarray, ring_ptr: np.ndarray, ring_nbr: np.ndarray, seeds: np.ndarray,
                   limit: float) -> np.ndarray:
    """(n,) float64: the shortest distance along edges from the nearest seed, inf where it exceeds `limit`.

    vertices: (n, 3) float64 (distances in its unit). ring_ptr (n + 1,) int64, ring_nbr (2e,) int64: the CSR edge
    adjacency, each edge in both directions. seeds: (n,) bool or indices."""
    n = len(vertices)
    mask = np.zeros(n, bool)
    mask[seeds] = True
    if not mask.any():
        return np.full(n, np.inf)
    if n >= KERNEL_FROM:
        _kernel.compile()
        return _dijkstra(np.ascontiguousarray(vertices, np.float64), np.ascontiguousarray(ring_ptr, np.int64),
                         np.ascontiguousarray(ring_nbr, np.int64), mask, float(limit))
    return _sweeps(vertices, ring_ptr, ring_nbr, mask, limit)


def _sweeps(vertices, ring_ptr, ring_nbr, mask, limit):
    n = len(vertices)
    dist = np.where(mask, 0.0, np.inf)
    a = np.repeat(np.arange(n), np.diff(ring_ptr))
    b = ring_nbr
    length = np.linalg.norm(vertices[a] - vertices[b], axis=1)
    for _ in range(n):
        reach = dist[a] + length
        useful = (reach < dist[b]) & (reach <= limit)
        if not useful.any():
            break
        np.minimum.at(dist, b[useful], reach[useful])
    return dist


@_kernel
def _dijkstra(vertices, ring_ptr, ring_nbr, mask, limit):
    n = len(vertices)
    dist = np.full(n, np.inf)
    heap = [(0.0, np.int64(0))]
    heap.pop()
    for i in range(n):
        if mask[i]:
            dist[i] = 0.0
            heap.append((0.0, np.int64(i)))
    heapq.heapify(heap)
    while heap:
        d, i = heapq.heappop(heap)
        if d > dist[i]:
            continue
        for k in range(ring_ptr[i], ring_ptr[i + 1]):
            j = ring_nbr[k]
            dx = vertices[i, 0] - vertices[j, 0]
            dy = vertices[i, 1] - vertices[j, 1]
            dz = vertices[i, 2] - vertices[j, 2]
            nd = d + np.sqrt(dx * dx + dy * dy + dz * dz)
            if nd < dist[j] and nd <= limit:
                dist[j] = nd
                heapq.heappush(heap, (nd, j))
    return dist
