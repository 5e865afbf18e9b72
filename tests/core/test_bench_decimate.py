"""The figures of `bench decimate` (tests/benchmarks/decimate.py) on small meshes with known answers: the error is
one-sided from the original to the result and in millimetres, the density "of the rest of the face" leaves the far
mesh out, the anchor wrapper returns metres, and the targets judge the numbers they are given."""

import numpy as np
import pytest

from mimetic.core.geometry.geodesic import geodesic_sphere
from mimetic.core.geometry.surface_error import sample_surface
from tests.benchmarks import decimate as bench


def _scan(vertices, faces, features):
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    return bench.Scan("test", v, f, np.asarray(features, np.float64).reshape(-1, 3), sample_surface(v, f)[0])


def _grid(n, size, origin=(0.0, 0.0)):
    xs = np.linspace(0, size, n + 1)
    x, y = np.meshgrid(xs + origin[0], xs + origin[1], indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


@pytest.fixture(scope="module")
def sphere():
    v, f = geodesic_sphere(8)
    return _scan(0.1 * v, f, [[0.0, -0.1, 0.0]])


def test_error_of_a_shrunk_sphere_is_the_shrink_in_mm(sphere):
    """A polyhedron P shrunk by s about its centre: every point of P lies between (1 - s) d_min and (1 - s) r from
    sP (d_min its closest face plane, r its radius), so the max error is known to within d_min / r."""
    v, f = sphere.vertices, sphere.faces
    same = bench.measure(sphere, bench.Result(v, f, 0.0, {}))
    assert same["max_error_mm"] < 1e-9 and same["triangles"] == len(f)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    d_min = float(np.min(np.einsum("ij,ij->i", n / np.linalg.norm(n, axis=1)[:, None], v[f[:, 0]])))
    shrunk = bench.measure(sphere, bench.Result(0.99 * v, f, 0.0, {}))
    assert 0.01 * d_min * 1e3 - 1e-9 <= shrunk["max_error_mm"] <= 0.01 * 0.1 * 1e3 + 1e-9
    assert 0.01 * d_min * 1e3 - 1e-9 <= shrunk["rms_error_mm"] <= shrunk["max_error_mm"]


def test_error_is_measured_from_the_original_to_the_result(sphere):
    """The upper half of the sphere as the 'result': the south pole of the original is at least its height below the
    lowest point of the half (z_min + R) away from it; measured the other way round (half to sphere) it would be 0."""
    v, f = sphere.vertices, sphere.faces
    upper = f[v[f].mean(axis=1)[:, 2] > 0]
    half = bench.measure(sphere, bench.Result(v, upper, 0.0, {}))
    z_min = float(v[np.unique(upper), 2].min())
    assert (z_min + 0.1) * 1e3 > 80.0
    assert (z_min + 0.1) * 1e3 <= half["max_error_mm"] <= 200.0
    assert half["triangles"] == len(upper)


def test_face_density_leaves_the_far_mesh_out():
    """A uniform face grid with one coarse patch far behind it: the head-wide ratio counts the coarse patch as 'the
    rest' and rises; the face-only ratio stays at the uniform grid's 1."""
    near_v, near_f = _grid(40, 0.16, origin=(-0.08, -0.08))             # 4 mm cells around the feature point
    far_v, far_f = _grid(2, 0.16, origin=(0.2, -0.08))                   # 80 mm cells, > FACE_RADIUS_M away
    v = np.concatenate([near_v, far_v])
    f = np.concatenate([near_f, far_f + len(near_v)])
    scan = _scan(v, f, [[0.0, 0.0, 0.0]])
    m = bench.measure(scan, bench.Result(v, f, 0.0, {}))
    assert m["face_feature_density_ratio"] == pytest.approx(1.0, abs=0.05)
    assert m["feature_density_ratio"] > 1.5


def test_fast_simplification_wrapper_returns_metres(sphere):
    pytest.importorskip("fast_simplification")
    r = bench.fast_decimate(sphere, 320)
    assert abs(len(r.faces) - 320) <= 4
    radius = np.linalg.norm(r.vertices, axis=1)
    assert 0.09 < radius.min() and radius.max() < 0.11         # metres again (quadric optima sit just outside)
    assert r.faces.max() < len(r.vertices)


def test_dominated_pairs():
    pts = [{"label": "0", "max_error_mm": 0.8, "min_angle_p5_deg": 10.0},
           {"label": "20", "max_error_mm": 1.0, "min_angle_p5_deg": 22.0}]
    assert bench.dominated(pts, [{"label": "fast", "max_error_mm": 0.9, "min_angle_p5_deg": 15.0}]) == []
    assert bench.dominated(pts, [{"label": "b", "max_error_mm": 0.7, "min_angle_p5_deg": 12.0}]) == [("b", "0")]
    # Equal on one axis is not better on it.
    assert bench.dominated(pts, [{"label": "c", "max_error_mm": 0.8, "min_angle_p5_deg": 30.0}]) == [("c", "20")]


def _row(scan, tool, **figures):
    base = {"scan": scan, "tool": tool, "target_triangles": bench.TARGET_SIZE, "triangles": bench.TARGET_SIZE,
            "seconds": 1.0,
            "max_error_mm": 1.0, "min_angle_p5_deg": 20.0, "longest_over_mean_edge": 2.0,
            "face_feature_density_ratio": 1.0}
    return dict(base, **figures)


def test_targets_judge_the_numbers_given():
    rows = [_row("igea", "mimetic", max_error_mm=0.85, min_angle_p5_deg=21.0, longest_over_mean_edge=2.5,
                 ratio_to_fast=1.5, collapse_ratio_to_fast=1.0),
            _row("igea", "fast", max_error_mm=0.92, min_angle_p5_deg=6.0, seconds=0.4),
            _row("igea", "blender", max_error_mm=1.2, min_angle_p5_deg=12.0),
            _row("leeperrysmith", "mimetic+features", max_error_mm=1.1, face_feature_density_ratio=2.5)]
    sweep = [dict(_row("igea", "mimetic", max_error_mm=e, min_angle_p5_deg=a), label=str(a))
             for e, a in ((0.8, 8.0), (0.85, 21.0), (1.3, 11.0))]
    # A setting that stopped far short of the count is left out of the comparison (it would be beaten here).
    sweep.append(dict(_row("igea", "mimetic", max_error_mm=2.0, min_angle_p5_deg=5.0, triangles=20000), label="30"))
    bound = [{"scan": "igea", "max_error_mm": 0.88, "max_error_bound_mm": 0.9, "triangles": 4000,
              "max_error_other_samples_mm": 0.9}]
    t = bench.targets(rows, sweep, bound)
    passed = {k: v["pass"] for k, v in t.items()}
    assert passed["igea 3.5k: max error <= 0.90 mm"]
    assert passed["igea 3.5k: max error <= fast-simplification's (this run)"]
    assert passed["igea 3.5k: 5th-percentile minimum angle >= 20 deg"]
    assert passed["igea 3.5k: time <= 2x fast-simplification's (median of per-repeat ratios)"]
    # Blender (1.2 mm, 12 deg) beats the sweep point (1.3 mm, 11 deg).
    key = "igea 3.5k: no anchor both more accurate and better shaped than a Mimetic sweep point"
    assert not passed[key] and t[key]["value"] == 1 and "blender beats min_angle_deg=11.0" in t[key]["note"]
    assert "min_angle_deg=30 stopped at 20000 triangles (left out)" in t[key]["note"]
    assert passed["igea 3.5k: reaches 3500 triangles (within 1%)"]
    assert not passed["leeperrysmith 3.5k (features): max error <= 1.0 mm"]
    assert passed["leeperrysmith 3.5k (features): eye/mouth density >= 2x the rest of the face"]
    assert passed[f"--max-error-mm {bench.BOUND_MM}: never exceeded on the verification samples"]
    # Nothing measured: every target fails and says so.
    empty = bench.targets([], [], [])
    assert not any(v["pass"] for v in empty.values())
    assert all(v["note"] for v in empty.values())
