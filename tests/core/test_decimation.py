"""Decimation: the distance bound against a brute-force distance check, counts, triangle quality, boundaries,
feature weights, bad input, and the bound on the Igea scan."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.geometry.decimation import decimate, feature_weights
from mimetic.core.geometry.geodesic import geodesic_sphere
from mimetic.core.geometry.mesh import boundary_loops, euler_characteristic, face_normals, manifold_problems
from mimetic.core.geometry.mesh_quality import min_angles_deg, region_density


def _ellipsoid(frequency=16):
    v, f = geodesic_sphere(frequency)
    return v * np.array([0.04, 0.05, 0.06]), f.astype(np.int64)


def _wavy_sheet(n=40, size=0.1, hole=None):
    """An n x n grid over size metres (right isosceles triangles, min angle 45 deg) on a gentle bump, optionally
    with a round hole of radius `hole` metres cut at its centre."""
    xs = np.linspace(0, size, n + 1)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    z = 0.01 * np.sin(np.pi * x / size) * np.sin(np.pi * y / size)
    v = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    if hole is not None:
        centre = v[f].mean(axis=1)[:, :2] - size / 2
        f = f[np.linalg.norm(centre, axis=1) > hole]
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    return v[used], remap[f]


def _samples(v, f, count, seed):
    """Area-uniform points of the mesh, drawn here (not with the decimator's sampler), plus its vertices."""
    rng = np.random.default_rng(seed)
    t = v[f]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    which = rng.choice(len(f), size=count, p=area / area.sum())
    r = rng.random((count, 2))
    r = np.where(r.sum(axis=1, keepdims=True) > 1, 1 - r, r)
    tw = t[which]
    p = tw[:, 0] + r[:, :1] * (tw[:, 1] - tw[:, 0]) + r[:, 1:] * (tw[:, 2] - tw[:, 0])
    return np.concatenate([p, v[np.unique(f)]])


def _segment_distance(p, a, b):
    ab = b - a
    t = np.clip(np.einsum("qtk,qtk->qt", p - a, ab) / np.maximum(np.einsum("qtk,qtk->qt", ab, ab), 1e-300), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def _brute_distance(points, v, f):
    """Distance from each point to the mesh, every point against every triangle: min over the triangles of the
    plane distance when the projection falls inside, else the distance to the nearest side."""
    out = np.empty(len(points))
    tri = v[f]
    for s in range(0, len(points), 500):
        p = points[s:s + 500, None, :]
        shape = (len(p), len(f), 3)
        a, b, c = (np.broadcast_to(tri[None, :, k], shape) for k in range(3))
        pp = np.broadcast_to(p, shape)
        n = np.cross(b - a, c - a)
        nn = np.einsum("qtk,qtk->qt", n, n)
        w = pp - a
        # Barycentric coordinates of the projection from the sub-triangle areas.
        u = np.einsum("qtk,qtk->qt", np.cross(w, c - a), n) / nn
        t = np.einsum("qtk,qtk->qt", np.cross(b - a, w), n) / nn
        inside = (u >= 0) & (t >= 0) & (u + t <= 1)
        plane = np.abs(np.einsum("qtk,qtk->qt", w, n)) / np.sqrt(nn)
        side = np.minimum(np.minimum(_segment_distance(pp, a, b), _segment_distance(pp, b, c)),
                          _segment_distance(pp, c, a))
        out[s:s + 500] = np.where(inside, np.minimum(plane, side), side).min(axis=1)
    return out


def _boundary_edges(f):
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq[counts == 1]


@pytest.fixture(scope="module")
def ellipsoid():
    return _ellipsoid()


def test_count_target_met_manifold_and_oriented(ellipsoid):
    v, f = ellipsoid
    r = decimate(v, f, triangles=500)
    assert r.report["triangles"] == len(r.faces) == 500
    assert r.report["stopped_by"] == "triangles"
    assert r.faces.dtype == np.int32 and r.vertices.dtype == np.float64
    assert manifold_problems(r.faces, len(r.vertices)) == []
    assert euler_characteristic(len(r.vertices), r.faces) == 2
    # Counter-clockwise seen from outside, as the input: every normal points away from the centre.
    centre = r.vertices[r.faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", face_normals(r.vertices, r.faces), centre) > 0)
    assert min_angles_deg(r.vertices, r.faces).min() > 5.0
    assert r.report["input_triangles"] == len(f)
    for key in ("vertices", "max_error_mm", "rms_error_mm", "mean_error_mm", "seconds", "verify_seconds",
                "min_angle_p5_deg", "longest_over_mean_edge"):
        assert np.isfinite(r.report[key]), key


def test_bound_holds_against_brute_force(ellipsoid):
    v, f = ellipsoid
    r = decimate(v, f, max_error_mm=0.5)
    assert r.report["stopped_by"] == "max_error"
    assert len(r.faces) < len(f) / 4             # the bound still lets it remove most triangles
    d = _brute_distance(_samples(v, f, 6000, seed=7), r.vertices, r.faces)
    assert d.max() * 1000 <= 0.5
    assert r.report["max_error_mm"] <= 0.5
    # The bound is used, not met by accident: the worst point is near it.
    assert d.max() * 1000 > 0.25
    assert manifold_problems(r.faces, len(r.vertices)) == []


def test_count_and_bound_stop_at_whichever_comes_first(ellipsoid):
    v, f = ellipsoid
    loose = decimate(v, f, triangles=2000, max_error_mm=5.0, verify=False)
    assert loose.report["stopped_by"] == "triangles" and len(loose.faces) == 2000
    tight = decimate(v, f, triangles=50, max_error_mm=0.3)
    assert tight.report["stopped_by"] == "max_error" and len(tight.faces) > 50
    assert tight.report["max_error_mm"] <= 0.3


def test_edge_cap_and_angle_floor():
    v, f = _wavy_sheet()
    assert min_angles_deg(v, f).min() >= 43.0
    r = decimate(v, f, triangles=300, max_edge_mm=12.0, min_angle_deg=25.0)
    e = np.sort(np.concatenate([r.faces[:, [0, 1]], r.faces[:, [1, 2]], r.faces[:, [2, 0]]]), axis=1)
    e = np.unique(e, axis=0)
    assert np.linalg.norm(r.vertices[e[:, 0]] - r.vertices[e[:, 1]], axis=1).max() <= 12.0e-3 + 1e-12
    assert min_angles_deg(r.vertices, r.faces).min() >= 25.0 - 1e-9
    # Without the cap the same count has longer edges: the cap did something.
    free = decimate(v, f, triangles=300, min_angle_deg=25.0, verify=False)
    e2 = np.unique(np.sort(np.concatenate([free.faces[:, [0, 1]], free.faces[:, [1, 2]], free.faces[:, [2, 0]]]),
                           axis=1), axis=0)
    assert np.linalg.norm(free.vertices[e2[:, 0]] - free.vertices[e2[:, 1]], axis=1).max() > 12.0e-3


def test_boundaries_kept_on_the_original_boundary():
    v, f = _wavy_sheet(hole=0.02)
    loops_in = boundary_loops(f)
    assert len(loops_in) == 2
    r = decimate(v, f, max_error_mm=0.5)
    assert len(boundary_loops(r.faces)) == 2
    assert manifold_problems(r.faces, len(r.vertices)) == []
    # Every boundary vertex of the result lies on the original boundary polyline (within the bound).
    seg = _boundary_edges(f)
    bv = r.vertices[np.unique(_boundary_edges(r.faces))]
    shape = (len(bv), len(seg), 3)
    a, b = (np.broadcast_to(v[seg[:, k]][None], shape) for k in range(2))
    d = _segment_distance(np.broadcast_to(bv[:, None], shape), a, b).min(axis=1)
    assert d.max() * 1000 <= 0.5
    d = _brute_distance(_samples(v, f, 5000, seed=3), r.vertices, r.faces)
    assert d.max() * 1000 <= 0.5


def test_feature_weights_keep_resolution_near_features(ellipsoid):
    v, f = ellipsoid
    point = v[np.argmax(v[:, 2])]
    w = feature_weights(v, point[None], 0.015, 8.0)
    assert w.max() == pytest.approx(8.0) and w.min() == 1.0
    d = np.linalg.norm(v - point, axis=1)
    assert np.all(w[d >= 0.015] == 1.0)
    order = np.argsort(d)
    assert np.all(np.diff(w[order]) <= 1e-12)              # falls off monotonically with distance
    plain = decimate(v, f, triangles=600, verify=False)
    dense = decimate(v, f, triangles=600, weights=w, verify=False)
    ratio_plain = region_density(plain.vertices, plain.faces, point[None], 0.012)
    ratio = region_density(dense.vertices, dense.faces, point[None], 0.012)
    # (The steering bound already keeps more of the curved cap than the flanks, so the plain run is denser there
    # than the quadrics alone would leave it; the weights add a third on top.)
    assert ratio >= 2.0 and ratio > 1.3 * ratio_plain


def test_bad_input_is_a_clear_error_or_a_clean_result(ellipsoid):
    v, f = ellipsoid
    with pytest.raises(MimeticError, match="count"):
        decimate(v, f)
    with pytest.raises(MimeticError, match="no faces"):
        decimate(np.zeros((0, 3)), np.zeros((0, 3), int), triangles=10)
    bad = v.copy()
    bad[5] = np.nan
    with pytest.raises(MimeticError, match="not finite"):
        decimate(bad, f, triangles=100)
    with pytest.raises(MimeticError, match="does not exist"):
        decimate(v, np.vstack([f, [0, 1, len(v)]]), triangles=100)
    with pytest.raises(MimeticError, match="manifold"):
        decimate(v, np.vstack([f, f[:1]]), triangles=100)
    with pytest.raises(MimeticError, match="triangle count"):
        decimate(v, f, triangles=0)
    with pytest.raises(MimeticError, match="weights"):
        decimate(v, f, triangles=100, weights=np.ones(3))
    with pytest.raises(MimeticError, match="does not cross"):
        decimate(v, f, triangles=100, symmetry_plane_x=1.0)
    # A single triangle: nothing can collapse, and it says so.
    one = decimate(np.eye(3) * 0.01, np.array([[0, 1, 2]]), triangles=1)
    assert len(one.faces) == 1
    one = decimate(np.eye(3) * 0.01, np.array([[0, 1, 2]]), max_error_mm=1.0)
    assert len(one.faces) == 1 and one.report["stopped_by"] == "no_valid_collapse"
    # Unreferenced duplicate vertices are dropped from the result.
    dup = decimate(np.vstack([v, v[:10]]), f, triangles=400, verify=False)
    assert len(dup.vertices) == len(np.unique(dup.faces)) and len(dup.faces) == 400


def test_zero_area_faces_are_removed():
    v, f = _wavy_sheet(n=12)
    v = v.copy()
    # Move one interior vertex onto the segment between two neighbours it shares a face with: that face has zero
    # area (its corners are collinear).
    g = f[100]
    v[g[0]] = 0.5 * (v[g[1]] + v[g[2]])
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert area.min() < 1e-15
    r = decimate(v, f, triangles=100)
    assert min_angles_deg(r.vertices, r.faces).min() > 1.0
    assert manifold_problems(r.faces, len(r.vertices)) == []


@pytest.fixture(scope="module")
def igea(shared_data):
    path = shared_data / "heads" / "igea_mm.ply"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    import trimesh
    mesh = trimesh.load(str(path), process=False)
    return np.asarray(mesh.vertices, float) * 1e-3, np.asarray(mesh.faces, np.int64)


def test_igea_bound_holds_on_the_verification_samples(igea):
    from mimetic.core.geometry.proximity import closest_points
    v, f = igea
    r = decimate(v, f, max_error_mm=1.0)
    assert r.report["max_error_mm"] <= 1.0
    assert r.report["triangles"] < 5000
    assert manifold_problems(r.faces, len(r.vertices)) == []
    # And on other dense samples than the decimator verified with.
    _, d, _ = closest_points(r.vertices, r.faces, _samples(v, f, 400_000, seed=11))
    assert d.max() * 1000 <= 1.0


def test_fitting_lowers_the_error_against_brute_force():
    # The bumpy sheet keeps curvature everywhere, so the quadric positions leave room the fitting step can take.
    v, f = _wavy_sheet(30)
    pts = _samples(v, f, 3000, seed=3)
    plain = decimate(v, f, triangles=150, fit=False)
    fitted = decimate(v, f, triangles=150)
    # The same collapses (a boundary collapse removes one face, so the count may land one short).
    assert len(plain.faces) == len(fitted.faces) and abs(len(fitted.faces) - 150) <= 1
    assert plain.report["fit_moves"] == 0 < fitted.report["fit_moves"]
    d0 = _brute_distance(pts, plain.vertices, plain.faces)
    d1 = _brute_distance(pts, fitted.vertices, fitted.faces)
    rms0, rms1 = np.sqrt(np.mean(d0 ** 2)), np.sqrt(np.mean(d1 ** 2))
    assert rms1 < 0.8 * rms0
    assert d1.max() < d0.max()
    # The moves kept the faces unfolded and the triangles no worse than the floor allows.
    assert np.all(face_normals(fitted.vertices, fitted.faces)[:, 2] > 0)
    assert min_angles_deg(fitted.vertices, fitted.faces).min() >= min(10.0, min_angles_deg(plain.vertices,
                                                                                          plain.faces).min()) - 1e-6
    assert manifold_problems(fitted.faces, len(fitted.vertices)) == []


def test_fitting_keeps_the_bound_against_brute_force():
    v, f = _wavy_sheet(30)
    r = decimate(v, f, max_error_mm=0.3)
    assert r.report["fit_moves"] > 0
    d = _brute_distance(_samples(v, f, 4000, seed=11), r.vertices, r.faces)
    assert d.max() * 1000 <= 0.3
