"""core.geometry.denoise: Taubin smoothing of a noisy sphere removes the noise without shrinking it; boundaries stay."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.geometry.cleanup import clean_mesh, drop_unreferenced_vertices
from mimetic.core.geometry.denoise import taubin_smooth
from mimetic.core.geometry.geodesic import geodesic_sphere

R = 0.1
NOISE = 0.0005          # 0.5 mm radial noise


def _volume(v, f):
    t = v[f]
    return float(np.einsum("ij,ij->", t[:, 0], np.cross(t[:, 1], t[:, 2])) / 6.0)


def _noisy_sphere(seed=0):
    v, f = geodesic_sphere(24)
    rng = np.random.default_rng(seed)
    return v * (R + NOISE * rng.standard_normal(len(v)))[:, None], f.astype(np.int64)


@pytest.mark.parametrize("keep_volume", [True, False])
def test_taubin_removes_noise_and_keeps_the_volume(keep_volume):
    v, f = _noisy_sphere()
    smooth, r = taubin_smooth(v, f, amount_mm=0.4, keep_volume=keep_volume)
    before, after = np.linalg.norm(v, axis=1), np.linalg.norm(smooth, axis=1)
    print(f"\nkeep_volume={keep_volume}: radius sd {before.std() * 1000:.3f} -> {after.std() * 1000:.3f} mm in "
          f"{r['iterations']} pairs, mean displacement {r['mean_displacement_mm']:.3f} mm, volume "
          f"{r['volume_change_before_correction_pct']:.3f}% -> {r['volume_change_pct']:.3f}%")
    assert after.std() < 0.35 * before.std()
    assert abs(after.mean() - before.mean()) < 0.3 * NOISE          # no shrinking (Laplacian smoothing shrinks)
    change = _volume(smooth, f) / _volume(v, f) - 1.0
    assert abs(change) < (1e-4 if keep_volume else 0.01)
    assert r["volume_change_pct"] == pytest.approx(100 * change, abs=1e-6)
    d = np.linalg.norm(smooth - v, axis=1) * 1000
    assert r["mean_displacement_mm"] == pytest.approx(d.mean()) and r["max_displacement_mm"] == pytest.approx(d.max())
    assert 0.2 < r["mean_displacement_mm"] < 0.6


def test_boundary_vertices_stay_and_bad_amounts_are_refused():
    v, f = _noisy_sphere(1)
    v2, f2, _ = drop_unreferenced_vertices(v, f[v[f].mean(axis=1)[:, 2] < 0.05])
    smooth, r = taubin_smooth(v2, f2, iterations=10)
    loop = np.unique(np.concatenate([e for e in _boundary_edges(f2)]))
    assert r["boundary_vertices_fixed"] == len(loop) > 0
    assert np.array_equal(smooth[loop], v2[loop]) and not np.allclose(smooth, v2)
    assert r["volume_change_pct"] is None and r["iterations"] == 10
    with pytest.raises(MimeticError, match="positive number of millimetres"):
        taubin_smooth(v2, f2, amount_mm=-1.0)
    with pytest.raises(MimeticError, match="either amount_mm or iterations"):
        taubin_smooth(v2, f2)
    _, _, rep = clean_mesh(v, f, denoise_mm=0.3)
    assert rep["steps"][-1]["step"] == "denoise" and rep["steps"][-1]["mean_displacement_mm"] > 0.1


def _boundary_edges(f):
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    return u[c == 1]
