"""Symmetric decimation: the plane split against exact areas, the result mapping onto itself under the mirror with
face correspondence (brute force), the seam on the plane, manifold output, the bound on brute-force distances, an
asymmetric surface, bad input, the plane estimate, the Lee Perry-Smith scan, and the CLI's --symmetric."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.geometry.decimation import Decimation, decimate
from mimetic.core.geometry.geodesic import geodesic_sphere
from mimetic.core.geometry.mesh import boundary_loops, euler_characteristic, face_normals, manifold_problems
from mimetic.core.geometry.symmetric_decimation import mirror_plane_x, split_at_plane
from mimetic.core.geometry.symmetric_decimation import symmetric_decimate as _symmetric
from tests.brute_force import point_triangle_distances
from tests.conftest import ROOT


def _sheet(k=24, a=0.05, x0=0.0, bump=0.0):
    """A (2k x 2k)-cell height field over [x0 - a, x0 + a] x [0, 2a] metres, mirror-symmetric about x = x0 in its
    vertices and its triangulation (diagonals mirrored), plus an optional bump of `bump` metres on the x < x0 side."""
    xs = a * np.arange(-k, k + 1) / k
    ys = a * np.arange(0, 2 * k + 1) / k
    x, y = np.meshgrid(xs, ys, indexing="ij")
    z = (0.01 * np.exp(-((np.abs(x) - 0.02) ** 2 + (y - 0.05) ** 2) / 0.0002) + 0.004 * np.cos(9 * y)
         + bump * np.exp(-((x + 0.02) ** 2 + (y - 0.03) ** 2) / 0.0001))
    v = np.column_stack([x.ravel() + x0, y.ravel(), z.ravel()])
    idx = np.arange(len(v)).reshape(x.shape)
    a_, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    right = np.broadcast_to(((xs[:-1] + xs[1:]) > 0)[:, None, None], a_.shape + (3,))
    f1 = np.where(right, np.stack([a_, b, c], -1), np.stack([a_, b, d], -1)).reshape(-1, 3)
    f2 = np.where(right, np.stack([a_, c, d], -1), np.stack([b, c, d], -1)).reshape(-1, 3)
    return v, np.concatenate([f1, f2]).astype(np.int64)


def symmetric_decimate(v, f, x0, **options):
    """The module's function with decimate as its half decimator, as decimate(symmetry_plane_x=x0) calls it."""
    return Decimation(*_symmetric(v, f, x0, decimate, **options))


def _samples(v, f, count, seed):
    """Area-uniform points of the mesh drawn here (not with core's sampler), plus its vertices."""
    rng = np.random.default_rng(seed)
    t = v[f]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    which = rng.choice(len(f), size=count, p=area / area.sum())
    w = rng.dirichlet(np.ones(3), count)
    return np.concatenate([np.einsum("ki,kij->kj", w, t[which]), v[np.unique(f)]])


def _mirror_correspondence(v, f, x0, atol):
    """Brute force: the vertex each vertex's mirror image lands on (within atol metres), and whether the mirrored
    faces are exactly the faces (as vertex sets). Returns (partner (k,), faces match)."""
    m = v.copy()
    m[:, 0] = 2 * x0 - m[:, 0]
    d = np.linalg.norm(m[:, None, :] - v[None, :, :], axis=2)
    partner = d.argmin(axis=1)
    assert d[np.arange(len(v)), partner].max() <= atol
    assert np.array_equal(partner[partner], np.arange(len(v)))
    faces = {tuple(sorted(t)) for t in f.tolist()}
    mirrored = {tuple(sorted(t)) for t in partner[f].tolist()}
    return partner, faces == mirrored


def test_split_keeps_the_exact_half():
    # A flat jittered grid over [-0.05, 0.05] x [0, 0.1]: the kept part is the rectangle x >= x0, area exactly known.
    v, f = _sheet(k=10)
    rng = np.random.default_rng(0)
    v = v.copy()
    inner = (np.abs(v[:, 0]) < 0.049) & (v[:, 1] > 0.001) & (v[:, 1] < 0.099)
    v[inner, :2] += rng.uniform(-0.001, 0.001, (inner.sum(), 2))
    v[:, 2] = 0.0
    x0 = 0.0123
    hv, hf, ends, t = split_at_plane(v, f, x0)
    area = 0.5 * np.linalg.norm(np.cross(hv[hf[:, 1]] - hv[hf[:, 0]], hv[hf[:, 2]] - hv[hf[:, 0]]), axis=1)
    assert area.sum() == pytest.approx((0.05 - x0) * 0.1, rel=1e-9)
    assert hv[:, 0].min() >= x0
    # Orientation kept (all faces still face +z), a manifold, and the cut is the straight seam on the plane.
    assert (face_normals(hv, hf)[:, 2] > 0.999).all()
    assert manifold_problems(hf, len(hv)) == []
    on = np.isclose(hv[:, 0], x0, atol=0)
    assert on.sum() >= 11 and np.all(hv[on, 0] == x0)
    # The interpolation record: the input's own vertices where nothing slid, interpolated ones on the plane.
    own = ends[:, 0] == ends[:, 1]
    unmoved = own & np.all(hv == v[ends[:, 0]], axis=1)
    assert unmoved.sum() >= 0.7 * own.sum() and np.all((t >= 0) & (t <= 1)) and np.all(hv[~own, 0] == x0)
    assert np.allclose((1 - t[~own])[:, None] * v[ends[~own, 0]] + t[~own, None] * v[ends[~own, 1]], hv[~own],
                       atol=0.002)
    # No slivers beside the cut: crossings near a corner slid the corner instead.
    from mimetic.core.geometry.mesh_quality import min_angles_deg
    assert min_angles_deg(hv, hf).min() > 0.5 * min_angles_deg(v, f).min()


def test_split_snaps_near_plane_vertices():
    v, f = _sheet(k=8)
    v = v.copy()
    v[np.isclose(v[:, 0], 0.0), 0] += 1e-9          # a hair off the plane: snapped, not cut beside it
    hv, hf, _, _ = split_at_plane(v, f, 0.0)
    assert len(hv) == int((v[:, 0] >= -1e-8).sum())
    assert np.all(hv[:, 0] >= 0.0)


@pytest.fixture(scope="module")
def symmetric_sheet():
    v, f = _sheet()
    return v, f, symmetric_decimate(v, f, 0.0, triangles=400, max_error_mm=0.4, fit_other_side=False)


def test_result_maps_onto_itself_under_the_mirror(symmetric_sheet):
    v, f, r = symmetric_sheet
    assert abs(len(r.faces) - 400) <= 2
    _, match = _mirror_correspondence(r.vertices, r.faces, 0.0, atol=1e-12)
    assert match
    # Face i + t/2 is the mirror of face i, with the winding reversed (a consistent orientation).
    t = len(r.faces) // 2
    n = face_normals(r.vertices, r.faces)
    assert np.allclose(n[t:] * [-1, 1, 1], n[:t], atol=1e-9)
    assert manifold_problems(r.faces, len(r.vertices)) == []
    assert r.report["asymmetry_max_mm"] == 0.0 and r.report["mirror_pairs"] * 2 + r.report["seam_vertices"] == \
        len(r.vertices)


def test_seam_lies_on_the_plane_and_is_welded(symmetric_sheet):
    v, f, r = symmetric_sheet
    on = r.vertices[:, 0] == 0.0
    assert on.sum() == r.report["seam_vertices"] >= 3
    # One boundary loop (the sheet's rim): the seam is interior, its ends on the rim.
    loops = boundary_loops(r.faces.astype(np.int64))
    assert len(loops) == 1
    rim = set(loops[0].tolist())
    seam = np.nonzero(on)[0]
    assert sum(int(s in rim) for s in seam) == 2
    # The seam runs the whole height of the sheet.
    assert r.vertices[on, 1].min() == pytest.approx(0.0, abs=1e-8)
    assert r.vertices[on, 1].max() == pytest.approx(0.1, abs=1e-8)


def test_bound_holds_against_brute_force(symmetric_sheet):
    v, f, r = symmetric_sheet
    d = point_triangle_distances(_samples(v, f, 30000, seed=5), r.vertices, r.faces)
    assert d.max() * 1000 <= 0.4
    assert r.report["max_error_mm"] <= 0.4


def test_fitting_keeps_a_symmetric_input_nearly_symmetric():
    v, f = _sheet()
    r = symmetric_decimate(v, f, 0.0, triangles=400)
    k = len(r.vertices) - r.report["mirror_pairs"]
    left = np.nonzero(r.vertices[:k, 0] > 0)[0]
    twins = r.vertices[k:]
    assert len(left) == len(twins)
    assert r.report["asymmetry_max_mm"] < 0.2
    _, match = _mirror_correspondence(r.vertices, r.faces, 0.0, atol=0.2e-3)
    assert match


def test_closed_ellipsoid_stays_closed_and_counts_are_met():
    v, f = geodesic_sphere(12)
    v = v * np.array([0.07, 0.09, 0.11]) + [0.004, 0, 0]
    r = decimate(v, f.astype(np.int64), triangles=600, symmetry_plane_x=0.004)
    assert abs(len(r.faces) - 600) <= 2
    assert manifold_problems(r.faces, len(r.vertices)) == []
    assert euler_characteristic(len(r.vertices), r.faces) == 2
    assert r.report["seam_vertices"] >= 8 and "asymmetry_max_mm" in r.report
    # Topologically mirrored: the left vertices' twins (index order) carry the mirrored faces.
    k = len(r.vertices) - r.report["mirror_pairs"]
    twin = np.arange(len(r.vertices))
    off = np.nonzero(r.vertices[:k, 0] != 0.004)[0]
    twin[off] = k + np.arange(len(off))
    twin[k + np.arange(len(off))] = off
    t = len(r.faces) // 2
    assert np.array_equal(np.sort(twin[r.faces[:t]], axis=1), np.sort(r.faces[t:], axis=1))
    d = point_triangle_distances(_samples(v, f, 20000, seed=2), r.vertices, r.faces)
    assert d.max() * 1000 == pytest.approx(r.report["max_error_mm"], rel=0.25)


def test_asymmetric_surface_is_followed_with_a_mirrored_topology():
    # (With a bound instead of a count, whether the mirrored triangulation can follow the bump depends on where the
    # half's decimation happened to leave vertices over its flat side; a miss is the clear error tested below.)
    v, f = _sheet(bump=0.001)
    r = symmetric_decimate(v, f, 0.0, triangles=300)
    d = point_triangle_distances(_samples(v, f, 30000, seed=9), r.vertices, r.faces)
    assert d.max() * 1000 <= 0.5 and r.report["max_error_mm"] <= 0.5
    assert r.report["asymmetry_max_mm"] > 0.5          # the bump's side moved off the mirror image
    assert manifold_problems(r.faces, len(r.vertices)) == []
    # The exact mirror image of the left half would miss the bump by about its height.
    e = symmetric_decimate(v, f, 0.0, max_error_mm=None, triangles=len(r.faces), fit_other_side=False)
    assert e.report["right_max_error_mm"] > 0.8


def test_bad_input_gives_clear_errors():
    v, f = _sheet(k=6)
    with pytest.raises(MimeticError, match="does not cross"):
        symmetric_decimate(v, f, 0.2, triangles=50)
    with pytest.raises(MimeticError, match="does not cross"):
        decimate(v, f, triangles=50, symmetry_plane_x=float(v[:, 0].min()))     # only the rim touches the plane
    with pytest.raises(MimeticError, match="no faces"):
        symmetric_decimate(np.zeros((0, 3)), np.zeros((0, 3), np.int64), 0.0, triangles=10)
    bad = v.copy()
    bad[3] = np.nan
    with pytest.raises(MimeticError, match="not finite"):
        symmetric_decimate(bad, f, 0.0, triangles=50)
    with pytest.raises(MimeticError, match="at least 2"):
        symmetric_decimate(v, f, 0.0, triangles=1)
    with pytest.raises(MimeticError, match="finite position"):
        symmetric_decimate(v, f, float("nan"), triangles=50)
    with pytest.raises(MimeticError, match="weights"):
        symmetric_decimate(v, f, 0.0, triangles=50, weights=np.ones(3))
    # A bound the mirrored topology cannot meet at that count: one clear message naming both sides.
    vb, fb = _sheet(bump=0.004)
    with pytest.raises(MimeticError, match="right side"):
        symmetric_decimate(vb, fb, 0.0, triangles=60, max_error_mm=0.2)


def test_mirror_plane_estimate():
    v, f = _sheet(x0=0.0123)
    assert mirror_plane_x(v, f) == pytest.approx(0.0123, abs=1e-4)


@pytest.fixture(scope="module")
def lps(shared_data):
    path = shared_data / "heads" / "leeperrysmith_mm.ply"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    from mimetic.core.io.scan import load_scan
    mesh, _ = load_scan(path, units="mm", up="+y", forward="+z")
    return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)


def test_lee_perry_smith_cage_is_mirrored_and_manifold(lps):
    v, f = lps
    x0 = mirror_plane_x(v, f)
    assert abs(x0) < 0.01
    r = decimate(v, f, triangles=3500, symmetry_plane_x=x0)
    rep = r.report
    assert abs(rep["triangles"] - 3500) <= 2 and manifold_problems(r.faces, len(r.vertices)) == []
    k = len(r.vertices) - rep["mirror_pairs"]
    assert np.all(r.vertices[:k, 0] >= x0) and np.all(r.vertices[r.vertices[:, 0] == x0, 0] == x0)
    # The scan is not exactly symmetric: the right side was fitted, a few mm from the mirror images at most, and
    # the whole stays within a few mm (at the same count the plain decimation reaches ~1.45 mm).
    assert 0 < rep["asymmetry_max_mm"] < 15 and rep["max_error_mm"] < 3.0 and rep["rms_error_mm"] < 0.3
    d = point_triangle_distances(_samples(v, f, 3000, seed=4)[:3000], r.vertices, r.faces)
    assert d.max() * 1000 <= rep["max_error_mm"] + 1e-6


def test_cli_symmetric(shared_data, tmp_path):
    path = shared_data / "heads" / "leeperrysmith_mm.ply"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    out, rep = tmp_path / "lps.ply", tmp_path / "r.json"
    run = subprocess.run([sys.executable, "-m", "mimetic", "decimate", str(path), "--triangles", "2000",
                          "--symmetric", "--out", str(out), "--json", str(rep)], capture_output=True, text=True,
                         cwd=ROOT.parent, timeout=600, env={**os.environ, "MIMETIC_DEBUG": ""})
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(rep.read_text())
    step = report["steps"]["decimate"]
    assert step["seam_vertices"] > 10 and report["triangles"] <= 2000
    assert {"triangles", "max_error_mm", "rms_error_mm", "seconds"} <= set(report)
