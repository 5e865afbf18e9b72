"""Surface error and triangle quality against analytic answers and brute force."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.geometry.geodesic import geodesic_sphere
from mimetic.core.geometry.mesh_quality import min_angles_deg, quality_report, region_density
from mimetic.core.geometry.surface_error import distance_to_surface, sample_surface, surface_error
from tests.brute_force import point_triangle_distances


def _grid(n, size, z=0.0):
    xs = np.linspace(0, size, n + 1)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


def test_samples_are_uniform_by_area_and_on_the_surface():
    v, f = _grid(4, 0.01)
    v[:, 0] *= np.where(v[:, 0] > 0.005, 3.0, 1.0)      # stretch half the grid: its triangles get bigger
    p, face = sample_surface(v, f, per_mm2=50.0, include_vertices=False, seed=3)
    assert np.allclose(p[:, 2], 0.0)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    counts = np.bincount(face, minlength=len(f))
    assert len(p) == pytest.approx(area.sum() * 1e6 * 50.0, rel=1e-6, abs=1)
    # Each face's share of the samples is its share of the area (a binomial count, 5 sigma).
    expect = len(p) * area / area.sum()
    assert np.all(np.abs(counts - expect) <= 5 * np.sqrt(expect) + 1)


def test_offset_plane_error_is_the_offset():
    v, f = _grid(6, 0.02)
    w, g = _grid(2, 0.02, z=0.0007)
    e = surface_error(v, f, w, g)
    assert e.max_mm == pytest.approx(0.7, abs=1e-9)
    assert e.rms_mm == pytest.approx(0.7, abs=1e-9) and e.mean_mm == pytest.approx(0.7, abs=1e-9)


def test_sphere_error_matches_brute_force():
    v, f = geodesic_sphere(8)
    v = v * 0.05
    w, g = geodesic_sphere(2)
    w = w * 0.05
    p, _ = sample_surface(v, f, per_mm2=0.5, seed=1)
    e = distance_to_surface(p, w, g)
    pick = np.random.default_rng(0).choice(len(p), 200, replace=False)
    assert np.allclose(e.distances[pick], point_triangle_distances(p[pick], w, g), atol=1e-12)
    # The inscribed polyhedron's worst gap is near its face centres: below the sphere's sagitta for its edge.
    assert 0 < e.max_mm < 50.0 * (1 - np.cos(np.arcsin(np.max(np.linalg.norm(w[g[:, 0]] - w[g[:, 1]], axis=1))
                                                             / 0.05)))


def test_empty_inputs_are_clear_errors():
    v, f = _grid(1, 0.01)
    with pytest.raises(MimeticError, match="no faces"):
        sample_surface(v, f[:0])
    with pytest.raises(MimeticError, match="no faces"):
        distance_to_surface(v, v, f[:0])


def test_min_angles():
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0], [0, 1, 0], [2, 0, 0]], float)
    ang = min_angles_deg(v, np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]]))
    assert ang == pytest.approx([60.0, 45.0, 0.0], abs=1e-9)


def test_quality_report_and_density():
    v, f = _grid(8, 0.08)
    r = quality_report(v, f)
    assert r["triangles"] == 128 and r["min_angle_p5_deg"] == pytest.approx(45.0)
    assert r["longest_edge_mm"] == pytest.approx(10 * np.sqrt(2))
    assert region_density(v, f, np.array([[0.04, 0.04, 0.0]]), 0.02) == pytest.approx(1.0, rel=0.2)
