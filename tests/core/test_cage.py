"""core.geometry.cage: a dense mesh bound to a coarse cage reproduces its rest exactly, follows rigid motions rigidly,
keeps its height above a bent cage, and rejects bad input clearly."""

import numpy as np
import pytest
import trimesh

from mimetic.core.errors import MimeticError
from mimetic.core.geometry.cage import CageBinding, bind_to_cage, deform, face_adjacency, rest_error
from mimetic.core.geometry.mesh import vertex_normals

REST_TOL_M = 1e-5           # issue 11: the binding reproduces the dense rest within 0.01 mm


def _icosphere(subdivisions, radius=0.1):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int32)


def _bumpy_sphere():
    """A dense sphere with scanned-like relief (±2 mm) around a coarse icosphere cage (80 triangles)."""
    v, f = _icosphere(5)
    r = 1.0 + 0.02 * np.sin(40 * v[:, 0]) * np.cos(30 * v[:, 1])
    return v * r[:, None], f


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_a_sphere_on_an_icosphere_cage_is_reproduced_and_stays_inside_its_triangles():
    cv, cf = _icosphere(1)
    dv, _ = _bumpy_sphere()
    b = bind_to_cage(dv, cv, cf)
    assert b.face.dtype == np.int32 and b.barycentric.shape == (len(dv), 3) and b.offset.shape == (len(dv),)
    assert rest_error(b, cv, cf, dv).max() < 1e-12
    # A closed convex cage: every vertex finds a triangle whose shell contains it (no extrapolation).
    assert b.barycentric.min() > -1e-8
    np.testing.assert_allclose(b.barycentric.sum(axis=1), 1.0, atol=1e-12)
    # The offset is the height above the cage along its smooth normal: about radius minus the chord's depth.
    radial = np.linalg.norm(dv, axis=1)
    assert np.all(np.abs(b.offset) < 0.1 * 0.25) and np.corrcoef(b.offset, radial)[0, 1] > 0.5


def test_the_binding_is_exact_against_a_brute_force_reconstruction():
    cv, cf = _icosphere(1)
    dv, _ = _bumpy_sphere()
    b = bind_to_cage(dv[::50], cv, cf)
    n = vertex_normals(cv, cf)
    for i in range(0, len(b.face), 7):
        w = b.barycentric[i]
        corners = cf[b.face[i]]
        nb = w @ n[corners]
        p = w @ cv[corners] + b.offset[i] * nb / np.linalg.norm(nb)
        np.testing.assert_allclose(p, dv[::50][i], atol=1e-13)


def test_a_rigid_motion_of_the_cage_moves_the_dense_mesh_rigidly():
    cv, cf = _icosphere(1)
    dv, _ = _bumpy_sphere()
    b = bind_to_cage(dv, cv, cf)
    R, t = _rotation(3), np.array([0.3, -0.2, 0.05])
    moved = deform(b, cv @ R.T + t, cf)
    np.testing.assert_allclose(moved, dv @ R.T + t, atol=1e-12)


def _strip(nx=41, ny=5, length=0.08, width=0.02):
    """A flat cage in z = 0: a grid of (nx, ny) vertices, x in [0, length], y in [0, width]."""
    x, y = np.meshgrid(np.linspace(0, length, nx), np.linspace(0, width, ny), indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.int32)
    return v, f, idx


def test_on_a_flat_cage_the_offset_is_the_height_and_a_bend_keeps_it():
    cv, cf, idx = _strip()
    rng = np.random.default_rng(1)
    # Dense points over interior cage vertices (exact there under bending) and anywhere over the middle rows.
    at_vertices = cv[idx[5:-5, 1:-1].ravel()]
    anywhere = np.column_stack([rng.uniform(0.01, 0.07, 200), rng.uniform(0.006, 0.014, 200), np.zeros(200)])
    heights = rng.uniform(-0.002, 0.002, len(at_vertices) + 200)
    dense = np.concatenate([at_vertices, anywhere]) + np.outer(heights, [0, 0, 1])
    b = bind_to_cage(dense, cv, cf)
    np.testing.assert_allclose(b.offset, heights, atol=1e-15)
    np.testing.assert_allclose(np.einsum("ij,ijk->ik", b.barycentric, cv[cf[b.face]])[:, :2], dense[:, :2],
                               atol=1e-15)
    # Bend the strip onto a cylinder of radius R about the line y-axis at z = R: arc length x keeps its length.
    R = 0.03

    def bend(p, h=0.0):
        phi = p[:, 0] / R
        return np.column_stack([(R - h) * np.sin(phi), p[:, 1], R - (R - h) * np.cos(phi)])

    bent = deform(b, bend(cv), cf)
    # Over an interior vertex the area-weighted normal of the regular cylinder mesh is exactly radial.
    k = len(at_vertices)
    np.testing.assert_allclose(bent[:k], bend(at_vertices, heights[:k]), atol=1e-12)
    # Elsewhere the chords sag by at most R (1 - cos(dphi / 2)) below the circle (dphi: one cage column).
    sag = R * (1 - np.cos(0.08 / 40 / R / 2))
    radius = np.hypot(bent[k:, 0], R - bent[k:, 2])
    assert np.all(np.abs(radius - (R - heights[k:])) < sag + 1e-9)


def test_past_the_cage_boundary_the_binding_extrapolates_exactly():
    cv, cf, _ = _strip()
    beyond = np.array([[0.085, 0.01, 0.001], [-0.004, 0.005, -0.001], [0.04, 0.023, 0.0005]])
    b = bind_to_cage(beyond, cv, cf)
    assert rest_error(b, cv, cf, beyond).max() < 1e-14
    assert b.barycentric.min() < -0.1           # outside every triangle: extrapolated from the nearest
    R = _rotation(5)
    np.testing.assert_allclose(deform(b, cv @ R.T, cf), beyond @ R.T, atol=1e-14)


def test_face_adjacency_matches_brute_force():
    _, f = _icosphere(2)
    f = f[:-7]                                           # some boundary edges too
    adj = face_adjacency(f)
    edges = {}
    for i, tri in enumerate(f):
        for k in range(3):
            edges.setdefault(frozenset((tri[(k + 1) % 3], tri[(k + 2) % 3])), []).append(i)
    for i, tri in enumerate(f):
        for k in range(3):
            users = edges[frozenset((tri[(k + 1) % 3], tri[(k + 2) % 3]))]
            expect = next((j for j in users if j != i), -1) if len(users) == 2 else -1
            assert adj[i, k] == expect


def test_float32_positions_and_an_out_buffer_give_the_float64_result():
    cv, cf = _icosphere(1)
    dv, _ = _bumpy_sphere()
    b = bind_to_cage(dv, cv, cf)
    out = np.empty((len(dv), 3), np.float32)
    r = deform(b, cv.astype(np.float32), cf, out=out)
    assert r is out
    np.testing.assert_allclose(out, dv, atol=1e-7)
    # The binding stored as Blender stores it (float32 attributes) still reproduces the rest within 0.01 mm.
    b32 = CageBinding(b.face, b.barycentric.astype(np.float32).astype(float), b.offset.astype(np.float32).astype(float))
    assert rest_error(b32, cv.astype(np.float32).astype(float), cf, dv).max() < REST_TOL_M


def test_degenerate_cage_triangles_leave_a_finite_exact_binding():
    cv, cf = _icosphere(1)
    dv, _ = _bumpy_sphere()
    # A sliver: one extra vertex on an edge midpoint, and a zero-area face using it.
    mid = 0.5 * (cv[cf[0, 0]] + cv[cf[0, 1]])
    cv2 = np.vstack([cv, mid])
    cf2 = np.vstack([cf, [[cf[0, 0], len(cv), cf[0, 1]]]]).astype(np.int32)
    b = bind_to_cage(dv, cv2, cf2)
    assert np.isfinite(b.barycentric).all() and np.isfinite(b.offset).all()
    assert rest_error(b, cv2, cf2, dv).max() < REST_TOL_M


def test_bad_input_is_a_clear_error():
    cv, cf = _icosphere(1)
    dv, _ = _bumpy_sphere()
    with pytest.raises(MimeticError, match="cage: needs"):
        bind_to_cage(dv, cv, np.zeros((0, 3), np.int32))
    bad = cv.copy()
    bad[3] = np.nan
    with pytest.raises(MimeticError, match="not finite"):
        bind_to_cage(dv, bad, cf)
    nan_dense = dv.copy()
    nan_dense[0, 1] = np.inf
    with pytest.raises(MimeticError, match="dense mesh"):
        bind_to_cage(nan_dense, cv, cf)
    with pytest.raises(MimeticError, match="does not exist"):
        bind_to_cage(dv, cv, cf + 100)
    empty = bind_to_cage(np.zeros((0, 3)), cv, cf)
    assert len(empty.face) == 0 and deform(empty, cv, cf).shape == (0, 3)
    b = bind_to_cage(dv, cv, cf)
    small_v, small_f = _icosphere(0)
    with pytest.raises(MimeticError, match="another cage"):
        deform(b, small_v, small_f)
    with pytest.raises(MimeticError, match="out must be"):
        deform(b, cv, cf, out=np.empty((3, 3)))


# --- the real scan ------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def lee_cage(shared_data):
    """Lee Perry-Smith's scan in metres and a ~3.5k-triangle decimated cage of it."""
    from mimetic.core.io.scan import load_scan
    from tests.benchmarks.cage import make_cage

    skin, _ = load_scan(shared_data / "heads" / "leeperrysmith_mm.ply")
    cv, cf, _ = make_cage(skin.vertices, skin.faces, 3500)
    return skin, cv, cf


def test_the_scan_bound_to_its_decimated_cage_reproduces_its_rest(lee_cage):
    skin, cv, cf = lee_cage
    assert len(cf) < 0.3 * len(skin.faces)
    b = bind_to_cage(skin.vertices, cv, cf)
    assert rest_error(b, cv, cf, skin.vertices).max() < REST_TOL_M
    # Vertices are bound close by: the offset along the smooth normal stays near the distance to the cage (brute
    # force), the decimation's own error — except at sharp creases (the ears' rims), where the smooth normal leans
    # far from the faces' and the shell map's offset grows (measured: 57 of 8,844 vertices, up to 8.6 mm).
    from tests.brute_force import point_triangle_distances

    d = point_triangle_distances(skin.vertices, cv, cf)
    off = np.abs(b.offset)
    assert np.mean(off > 3.0 * d + 0.0005) < 0.01 and off.max() < 0.012
    R, t = _rotation(7), np.array([0.01, 0.02, -0.03])
    np.testing.assert_allclose(deform(b, cv @ R.T + t, cf), skin.vertices @ R.T + t, atol=1e-12)
