"""core.geometry.holes: a hole cut in a sphere is closed watertight and its faired patch lies near the sphere; long
loops are kept."""

import numpy as np
import pytest

from mimetic.core.geometry.cleanup import clean_mesh, drop_unreferenced_vertices
from mimetic.core.geometry.geodesic import geodesic_sphere
from mimetic.core.geometry.holes import fill_holes
from mimetic.core.geometry.mesh import edge_lengths, edges_with_counts, manifold_problems

R = 0.1


def _holed_sphere(cut_z):
    v, f = geodesic_sphere(16)
    v = v * R
    keep = v[f].mean(axis=1)[:, 2] < cut_z
    v2, f2, _ = drop_unreferenced_vertices(v, f[keep])
    return v2, f2


@pytest.mark.parametrize("cut_z", [0.095, 0.085])
def test_a_hole_in_a_sphere_is_filled_watertight_close_to_the_sphere(cut_z):
    v, f = _holed_sphere(cut_z)
    assert (edges_with_counts(f)[1] == 1).any()
    v2, f2, r = fill_holes(v, f, max_perimeter=1.0)
    assert r["holes_filled"] == 1 and r["holes_kept"] == 0
    assert (edges_with_counts(f2)[1] == 2).all() and manifold_problems(f2, len(v2)) == []
    new = v2[len(v):]
    assert len(new) == r["filled"][0]["new_vertices"] > 0
    radial = np.linalg.norm(new, axis=1) - R
    cap = R - cut_z                                           # the cap's height: the scale of the missing surface
    print(f"\ncut at z={cut_z}: {len(new)} new vertices, radius error max {np.abs(radial).max() * 1000:.2f} mm, "
          f"mean {np.abs(radial).mean() * 1000:.2f} mm, cap height {cap * 1000:.1f} mm")
    assert np.abs(radial).max() < 0.2 * cap + 1e-4 and np.abs(radial).mean() < 0.08 * cap + 5e-5
    # Far better than the flat triangulation the fill starts from (the loop's plane is ~cap below the pole).
    assert np.linalg.norm(new, axis=1).max() > cut_z + 0.5 * cap
    # Refined to the surrounding edge length (Liepa's density control).
    patch = f2[len(f):]
    ratio = edge_lengths(v2, patch).mean() / edge_lengths(v, f).mean()
    assert 0.6 < ratio < 1.6
    # Oriented like the rest: the closed mesh encloses a positive volume close to the sphere's.
    t = v2[f2]
    volume = np.einsum("ij,ij->", t[:, 0], np.cross(t[:, 1], t[:, 2])) / 6.0
    assert volume == pytest.approx(4 / 3 * np.pi * R ** 3, rel=0.02)


def test_long_loops_are_kept_and_reported():
    v, f = _holed_sphere(0.085)
    v2, f2, r = fill_holes(v, f, max_perimeter=0.3)            # the loop is ~0.49 m round
    assert r["holes_filled"] == 0 and r["holes_kept"] == 1 and np.array_equal(f2, f)
    circle_mm = 2 * np.pi * np.sqrt(R ** 2 - 0.085 ** 2) * 1000    # the loop zig-zags along the cut: longer
    assert circle_mm < r["kept_perimeters_mm"][0] < 1.6 * circle_mm
    _, f3, rep = clean_mesh(v, f, fill_holes_max_mm=600.0)
    assert rep["holes_filled"] == 1 and (edges_with_counts(f3)[1] == 2).all()


def test_a_hole_cut_in_a_real_scan_is_filled_near_the_cut_surface(shared_data):
    from mimetic.core.geometry.proximity import closest_points
    from mimetic.core.io.scan import load_scan
    path = shared_data / "heads" / "leeperrysmith_mm.ply"
    if not path.is_file():
        pytest.skip(f"scan {path} is absent")
    mesh, _ = load_scan(path)
    v, f = mesh.vertices, mesh.faces.astype(np.int64)
    cheek = v[np.argmin(np.linalg.norm(v - [0.05, -0.09, 0.06], axis=1))]
    keep = np.linalg.norm(v[f].mean(axis=1) - cheek, axis=1) > 0.02           # a 40 mm wide hole in the cheek
    v2, f2, _ = drop_unreferenced_vertices(v, f[keep])
    v3, f3, r = clean_mesh(v2, f2, fill_holes_max_mm=250.0)
    assert r["holes_filled"] >= 1 and r["holes_kept"] == 0
    assert (edges_with_counts(f3)[1] == 2).all() and manifold_problems(f3, len(v3)) == []
    new = v3[len(v2):]
    _, d, _ = closest_points(v, f, new)                                       # against the surface that was cut
    print(f"\ncheek hole: {len(new)} new vertices, {d.max() * 1000:.2f} mm max, {d.mean() * 1000:.2f} mm mean")
    assert len(new) > 20 and d.max() < 0.0025 and d.mean() < 0.001
