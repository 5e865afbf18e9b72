"""core.texture.visibility against a brute-force ray cast: a vertex is seen when the segment from the camera centre
to it meets no other surface first."""

import numpy as np
import pytest

from mimetic.core.geometry.mesh import vertex_normals
from mimetic.core.geometry.proximity import build_bvh, ray_hits
from mimetic.core.texture.calibration import PhotoCamera
from mimetic.core.texture.visibility import visible_vertices

W, H = 3000, 2000


def camera(eye, target, focal=2600.0):
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, -1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return PhotoCamera("photo", (W, H), np.array([[focal, 0, W / 2], [0, focal, H / 2], [0, 0, 1.0]]), R,
                       -R @ np.asarray(eye, float))


def seen_by_rays(v, f, normals, cam):
    """Brute force: in the photo, facing the camera, and the ray from the camera centre hits nothing before it."""
    uv, z = cam.project(v)
    c = cam.centre
    d = v - c
    dist = np.linalg.norm(d, axis=1)
    t, _ = ray_hits(v, f, np.repeat(c[None], len(v), 0), d / dist[:, None], bvh=build_bvh(v, f))
    facing = np.einsum("ij,ij->i", normals, -d) > 0
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    # Allow a hit on the vertex's own triangles (t within 1 mm of it).
    return inside & facing & (t >= dist - 1e-3)


@pytest.mark.parametrize("eye", [(0.0, -0.7, 0.0), (0.45, -0.45, 0.05), (0.7, 0.05, 0.0)])
def test_the_zbuffer_agrees_with_a_ray_cast_per_vertex(head, eye):
    v, f = head.skin.vertices, np.asarray(head.skin.faces, np.int64)
    n = vertex_normals(v, f)
    cam = camera(np.array(eye), [0.0, -0.02, 0.0])
    got = visible_vertices(v, f, n, cam)
    want = seen_by_rays(v, f, n, cam)
    disagree = got != want
    # Both see a good share of the head, and disagree only on a sliver (grazing vertices at the silhouette, where a
    # raster pixel and a ray differ).
    assert 0.2 < want.mean() < 0.8
    assert disagree.mean() < 0.01, (int(disagree.sum()), int(want.sum()))     # measured 2-8 of 1897


def test_an_occluder_hides_what_is_behind_it_and_nothing_is_seen_from_behind_the_camera(head):
    v, f = head.skin.vertices, np.asarray(head.skin.faces, np.int64)
    n = vertex_normals(v, f)
    cam = camera(np.array([0.0, -0.7, 0.0]), [0.0, -0.02, 0.0])
    base = visible_vertices(v, f, n, cam)
    # A square card 40 mm wide held 0.2 m in front of the face, facing the camera.
    s = 0.02
    card_v = np.array([[-s, -0.5, -s], [s, -0.5, -s], [s, -0.5, s], [-s, -0.5, s]])
    card_f = np.array([[0, 1, 2], [0, 2, 3]]) + len(v)
    V = np.concatenate([v, card_v])
    F = np.concatenate([f, card_f])
    N = np.concatenate([n, np.tile([0.0, -1.0, 0.0], (4, 1))])
    hidden = visible_vertices(V, F, N, cam)[:len(v)]
    want = seen_by_rays(V, F, N, cam)[:len(v)]
    assert (base & ~hidden).sum() > 20
    assert (hidden != want).mean() < 0.02
    behind = camera(np.array([0.0, -0.7, 0.0]), [0.0, -1.5, 0.0])        # looking away from the head
    assert not visible_vertices(v, f, n, behind).any()
