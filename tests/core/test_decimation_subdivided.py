"""Decimation of a piecewise-flat mesh (a coarse bumpy sheet subdivided at its edge midpoints three times), the
cheap reproduction of a scan subdivided to millions of triangles: most of its edges cost nothing to the quadrics, and
the collapses that take them must not leave knots of tiny faces among large ones (the angle floor froze those and
the last collapses then stalled on them, far from the count)."""

import numpy as np

from mimetic.core.geometry.decimation import decimate


def _midpoint_subdivide(v, f):
    """Each triangle into four at its edge midpoints: the surface stays exactly where it was."""
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(e[:, 0] * len(v) + e[:, 1], return_inverse=True)
    mid = 0.5 * (v[uniq // len(v)] + v[uniq % len(v)])
    m = len(f)
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = len(v) + inv[:m], len(v) + inv[m:2 * m], len(v) + inv[2 * m:]
    faces = np.concatenate([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1),
                            np.stack([ab, bc, ca], 1)])
    return np.concatenate([v, mid]), faces


def _subdivided_sheet(n=16, levels=3):
    """A jittered n x n grid over 0.2 m on waves 2 cm high, subdivided `levels` times (512 * 4^levels faces)."""
    g = np.linspace(-0.1, 0.1, n + 1)
    x, y = np.meshgrid(g, g)
    p = np.column_stack([x.ravel(), y.ravel()])
    p += np.random.default_rng(0).uniform(-0.002, 0.002, p.shape) * (np.abs(p) < 0.099)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    v = np.column_stack([p, 0.02 * np.sin(25 * p[:, 0]) * np.cos(20 * p[:, 1])])
    for _ in range(levels):
        v, f = _midpoint_subdivide(v, f)
    return v, f


def test_subdivided_sheet_decimates_without_knots():
    v, f = _subdivided_sheet()
    assert len(f) == 32768
    for target in (300, 100):
        r = decimate(v, f, triangles=target)
        assert abs(len(r.faces) - target) <= 1
        assert r.report["stopped_by"] == "triangles"
        e = np.linalg.norm(r.vertices[r.faces] - r.vertices[np.roll(r.faces, 1, axis=1)], axis=2)
        # Before the fix the shortest edge was 8-10 % of the mean (knots of the subdivided faces left behind); the
        # unsubdivided sheet's is about half the mean.
        assert e.min() > 0.3 * e.mean()
        assert r.report["min_angle_p5_deg"] >= 18.0
        assert r.report["max_error_mm"] < 1.2
