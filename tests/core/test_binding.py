"""core.texture.binding on the generic head photographed from the front and both sides: the seen vertices take the
photo that gives them the most texels, the unseen ones the photo most of their nearest bound neighbours took (paper
§3.2), checked against independent recomputations."""

from collections import Counter

import numpy as np
import pytest

from mimetic.core.geometry.mesh import vertex_normals
from mimetic.core.texture.binding import bind_vertices
from tests.core.test_visibility import camera


@pytest.fixture(scope="module")
def bound(head):
    v, f = head.skin.vertices, np.asarray(head.skin.faces, np.int64)
    n = vertex_normals(v, f)
    cams = [camera(np.array(e), [0.0, -0.02, 0.0]) for e in ((0.0, -0.7, 0.0), (0.6, -0.35, 0.0), (-0.6, -0.35, 0.0))]
    for c, name in zip(cams, ("front", "left", "right")):
        object.__setattr__(c, "name", name)
    return v, f, n, cams, bind_vertices(v, f, n, cams)


def test_seen_vertices_take_the_photo_with_the_most_texels(bound):
    v, f, n, cams, b = bound
    seen = b.score.max(axis=1) > 0
    assert seen.mean() > 0.5 and b.report["seen"] == int(seen.sum())
    for i in np.nonzero(seen)[0][::7]:
        dens = []
        for k, c in enumerate(cams):
            if b.score[i, k] == 0:
                dens.append(0.0)
                continue
            d = c.centre - v[i]
            depth = (c.rotation @ v[i] + c.translation)[2]
            dens.append(float(n[i] @ d / np.linalg.norm(d)) * c.focal_px / depth)
        assert b.photo[i] == int(np.argmax(dens))
        np.testing.assert_allclose(b.uv[i], cams[b.photo[i]].project(v[i])[0][0])
    # The nose tip faces the front camera; the far side of each cheek its own side's camera.
    tip = np.argmin(v[:, 1])
    assert b.photo[tip] == 0
    assert b.photo[np.argmax(v[:, 0])] == 1 and b.photo[np.argmin(v[:, 0])] == 2


def test_unseen_vertices_take_the_photo_of_most_of_their_nearest_bound_ring(bound):
    v, f, n, cams, b = bound
    seen = b.score.max(axis=1) > 0
    grown = np.nonzero(b.grown)[0]
    assert len(grown) > 50 and b.report["unbound"] == 0
    assert not (b.grown & seen).any()
    # Independent BFS by rings over the edges: the first ring holding seen vertices, and its majority photo.
    nbrs = [set() for _ in range(len(v))]
    for a, c in np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]):
        nbrs[a].add(c)
        nbrs[c].add(a)
    for i in grown[::5]:
        done, ring = {int(i)}, {int(i)}
        while True:
            ring = {c for a in ring for c in nbrs[a]} - done
            done |= ring
            hits = [c for c in ring if seen[c]]
            if hits:
                break
        counts = Counter(int(b.photo[c]) for c in hits)
        top = max(counts.values())
        assert counts[int(b.photo[i])] == top, (int(i), counts)
        W, H = cams[b.photo[i]].image_size
        assert 0 <= b.uv[i, 0] < W and 0 <= b.uv[i, 1] < H
    # Seeded: the same binding again.
    again = bind_vertices(v, f, n, cams)
    np.testing.assert_array_equal(again.photo, b.photo)
