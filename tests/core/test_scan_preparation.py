"""The scan chain (core.io.scan_preparation) on small meshes: steps in order, each reported with its counts and
seconds, the chain's figures at the top level and against brute force, and errors that name the scan and the step."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.geometry.geodesic import geodesic_sphere
from mimetic.core.geometry.mesh import TriMesh, edges_with_counts
from mimetic.core.io.scan_preparation import ScanSettings, prepare_scan, summary
from tests.brute_force import point_triangle_distances


def _blob():
    """A head-sized ellipsoid (metres) with a small hole and ten duplicated corners."""
    v, f = geodesic_sphere(16)
    v = v * np.array([0.08, 0.1, 0.12])
    keep = np.ones(len(f), bool)
    keep[np.argsort(-v[f].mean(axis=1)[:, 0])[:6]] = False
    f = f[keep].copy()
    extra = len(v)
    v = np.concatenate([v, v[f[:10, 0]]])
    f[:10, 0] = extra + np.arange(10)
    return TriMesh(v, f, name="blob")


def test_clean_then_decimate_reports_each_step():
    mesh = _blob()
    prepared = prepare_scan(mesh, None, ScanSettings(openings=False, triangles=600, max_error_mm=2.0))
    r = prepared.report
    assert list(r["steps"]) == ["clean", "decimate"]
    clean, dec = r["steps"]["clean"], r["steps"]["decimate"]
    assert clean["before"] == {"vertices": len(mesh.vertices), "triangles": len(mesh.faces)}
    assert clean["merged_vertices"] == 10 and clean["holes_filled"] == 1
    _, counts = edges_with_counts(prepared.dense.faces)
    assert (counts == 2).all()                                              # the hole filled
    assert dec["after"]["triangles"] == len(prepared.cage.faces) == r["triangles"] <= 600
    assert r["max_error_mm"] == dec["max_error_mm"] <= 2.0
    # The reported error is the dense mesh's distance to the cage: brute force on the dense vertices agrees.
    d = point_triangle_distances(prepared.dense.vertices, prepared.cage.vertices, prepared.cage.faces) * 1000
    assert d.max() <= r["max_error_mm"] + 1e-9
    assert prepared.decimated and r["seconds"] >= clean["seconds"] + dec["seconds"]
    assert "clean:" in summary(r) and "decimate:" in summary(r)


def test_denoising_is_measured_against_the_scan():
    mesh = _blob()
    rng = np.random.default_rng(1)
    noisy = mesh.copy(mesh.vertices + rng.normal(0, 0.0003, mesh.vertices.shape))
    prepared = prepare_scan(noisy, None, ScanSettings(openings=False, decimate=False, denoise_mm=0.2))
    step = prepared.report["steps"]["clean"]
    assert 0 < step["max_error_mm"] < 3.0 and prepared.report["max_error_mm"] == step["max_error_mm"]
    assert not prepared.decimated and prepared.report["triangles"] == len(prepared.dense.faces)


def test_errors_name_the_scan_and_the_step():
    with pytest.raises(MimeticError, match=r"blob: openings: .*lip"):
        prepare_scan(_blob(), {}, ScanSettings(clean=False, decimate=False))
    empty = TriMesh(np.zeros((0, 3)), np.zeros((0, 3), int), name="nothing")
    with pytest.raises(MimeticError, match="nothing"):
        prepare_scan(empty, None, ScanSettings(openings=False))
