"""Brute-force references for the geometry tests: every point against every triangle, no acceleration structure
and none of core's code, so a check against it cannot share a bug with what it checks."""

import numpy as np


def point_triangle_distances(points, vertices, faces, chunk=256):
    """(q,) float64: the distance of each point (q, 3) to the nearest of the triangles vertices[faces] — the plane
    distance where the point projects inside a triangle, else the nearest of its three edges."""
    p = np.asarray(points, float)
    t = np.asarray(vertices, float)[np.asarray(faces)]
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1)
    ok = nn > 0
    n = np.where(ok[:, None], n / np.where(ok, nn, 1.0)[:, None], 0.0)
    out = np.empty(len(p))
    for s in range(0, len(p), chunk):
        q = p[s:s + chunk, None, :]                                     # (k, 1, 3)
        h = np.einsum("kmi,mi->km", q - a, n)                           # signed plane distance (k, m)
        x = q - h[..., None] * n                                        # projection
        inside = np.broadcast_to(ok[None, :], h.shape).copy()
        for u, v in ((a, b), (b, c), (c, a)):
            inside &= np.einsum("kmi,mi->km", np.cross(v - u, x - u), n) >= 0
        best = np.where(inside, np.abs(h), np.inf)
        for u, v in ((a, b), (b, c), (c, a)):
            e = v - u
            ee = np.maximum(np.einsum("mi,mi->m", e, e), 1e-300)
            s_ = np.clip(np.einsum("kmi,mi->km", q - u, e) / ee, 0.0, 1.0)
            d = np.linalg.norm(q - (u + s_[..., None] * e), axis=2)
            best = np.minimum(best, d)
        out[s:s + chunk] = best.min(axis=1)
    return out
