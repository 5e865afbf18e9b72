"""core.geometry.edge_paths: both ways of computing distances along edges against a plain Dijkstra."""

import heapq

import numpy as np
import pytest

from mimetic.core.geometry import edge_paths
from mimetic.core.geometry.edge_paths import edge_distances
from mimetic.core.geometry.mesh import edges_with_counts, vertex_rings
from tests.blender.conftest import icosphere


def _plain(v, edges, seeds, limit):
    nbr = {i: [] for i in range(len(v))}
    for a, b in edges:
        nbr[a].append(b)
        nbr[b].append(a)
    dist = {int(s): 0.0 for s in seeds}
    heap = [(0.0, int(s)) for s in seeds]
    while heap:
        d, i = heapq.heappop(heap)
        if d > dist.get(i, np.inf):
            continue
        for j in nbr[i]:
            nd = d + float(np.linalg.norm(v[i] - v[j]))
            if nd <= limit and nd < dist.get(j, np.inf):
                dist[j] = nd
                heapq.heappush(heap, (nd, j))
    out = np.full(len(v), np.inf)
    for i, d in dist.items():
        out[i] = d
    return out


@pytest.mark.parametrize("kernel", [False, True])
def test_distances_along_edges_match_a_plain_dijkstra(kernel, monkeypatch):
    v, f = icosphere(3, 0.1)
    v = v * np.random.default_rng(2).uniform(0.9, 1.1, (len(v), 1))       # uneven edge lengths
    edges = np.asarray(edges_with_counts(np.asarray(f))[0], np.int64)
    ptr, nbr = vertex_rings(len(v), edges)
    monkeypatch.setattr(edge_paths, "KERNEL_FROM", 0 if kernel else 10 ** 9)
    seeds = np.array([0, 17, 200])
    for limit in (0.03, 0.08, np.inf):
        got = edge_distances(v, ptr, nbr, seeds, limit)
        ref = _plain(v, edges, seeds, limit)
        assert np.array_equal(np.isinf(got), np.isinf(ref))
        np.testing.assert_allclose(got[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=1e-12, atol=1e-15)
        assert np.all(got[np.isfinite(got)] <= limit)
    # A boolean mask means the same seeds; no seed reaches nothing.
    mask = np.zeros(len(v), bool)
    mask[seeds] = True
    np.testing.assert_array_equal(edge_distances(v, ptr, nbr, mask, 0.05), edge_distances(v, ptr, nbr, seeds, 0.05))
    assert np.isinf(edge_distances(v, ptr, nbr, np.zeros(len(v), bool), 1.0)).all()
