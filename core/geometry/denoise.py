"""Scan noise smoothed without shrinking: Taubin's lambda|mu filter (Taubin 1995, "A signal processing approach to
fair surface design", SIGGRAPH), a low-pass filter on the mesh: a Laplacian step with lambda > 0 then one with
mu < -lambda, so high frequencies (scanner noise) are damped and low ones (the head's shape) pass nearly unchanged.
The remaining volume drift of a closed surface is undone by a uniform offset along the vertex normals.
"""

import time
from typing import Any

import numpy as np

from ..errors import MimeticError
from ..jit import LazyKernels
from .edge_table import boundary_edges
from .mesh import vertex_normals

# Taubin's values: pass-band frequency k_PB = 1/lambda + 1/mu ~ 0.1.
TAUBIN_LAMBDA = 0.5
TAUBIN_MU = -0.53
MAX_ITERATIONS = 200          # lambda|mu pairs

_kernel = LazyKernels(globals(), fastmath=True)


@_kernel
def _umbrella_step(src, dst, indptr, nbr, movable, factor):
    """dst = src + factor * (mean of the neighbours - src) at movable vertices (the uniform umbrella operator)."""
    for i in range(src.shape[0]):
        k0, k1 = indptr[i], indptr[i + 1]
        if not movable[i] or k1 == k0:
            for d in range(3):
                dst[i, d] = src[i, d]
            continue
        for d in range(3):
            acc = 0.0
            for k in range(k0, k1):
                acc += src[nbr[k], d]
            dst[i, d] = src[i, d] + factor * (acc / (k1 - k0) - src[i, d])


@_kernel
def _mean_distance(a, b):
    total = 0.0
    for i in range(a.shape[0]):
        total += np.sqrt((a[i, 0] - b[i, 0]) ** 2 + (a[i, 1] - b[i, 1]) ** 2 + (a[i, 2] - b[i, 2]) ** 2)
    return total / max(a.shape[0], 1)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume of a closed, outward-oriented mesh (divergence theorem), m^3 for vertices in metres."""
    tri = vertices[faces]
    return float(np.einsum("ij,ij->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0)


def taubin_smooth(vertices: np.ndarray, faces: np.ndarray, amount_mm: float | None = None,
                  iterations: int | None = None, keep_volume: bool = True) -> tuple[np.ndarray, dict[str, Any]]:
    """Taubin lambda|mu smoothing (uniform umbrella weights), boundary vertices fixed.

    vertices: (n, 3) float64, metres. faces: (m, 3) int. amount_mm: target mean displacement (mm): pairs of steps run
    until the mean vertex displacement reaches it (or MAX_ITERATIONS pairs, or the filter stops moving the mesh).
    iterations: a fixed number of lambda|mu pairs instead. keep_volume: for a closed mesh, offset every vertex along
    its normal by the volume change over the area, so the enclosed volume is kept.
    Returns (vertices (n, 3) float64 metres, report: iterations, mean/max displacement_mm, volume_change_pct (after
    the volume correction; None for an open mesh), volume_change_before_correction_pct, seconds).
    """
    t0 = time.perf_counter()
    if (amount_mm is None) == (iterations is None):
        raise MimeticError("denoise: give either amount_mm or iterations")
    if amount_mm is not None and not (np.isfinite(amount_mm) and amount_mm > 0):
        raise MimeticError(f"denoise: the amount must be a positive number of millimetres, got {amount_mm}")
    _kernel.compile()
    f = np.asarray(faces, dtype=np.int64)
    v0 = np.ascontiguousarray(vertices, dtype=np.float64)
    n = len(v0)
    boundary = np.zeros(n, bool)
    boundary[boundary_edges(f, n).ravel()] = True
    closed = not boundary.any()
    # Neighbour lists (CSR) from the unique undirected edges.
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.unique(np.minimum(e[:, 0], e[:, 1]) * np.int64(n) + np.maximum(e[:, 0], e[:, 1]))
    a = np.concatenate([key // n, key % n])
    b = np.concatenate([key % n, key // n])
    order = np.argsort(a, kind="stable")
    nbr = np.ascontiguousarray(b[order])
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(a, minlength=n), out=indptr[1:])
    movable = ~boundary

    v = v0.copy()
    tmp = np.empty_like(v)
    target = None if amount_mm is None else amount_mm / 1000.0
    limit = MAX_ITERATIONS if iterations is None else int(iterations)
    done = 0
    previous = 0.0
    while done < limit:
        done += 1
        _umbrella_step(v, tmp, indptr, nbr, movable, TAUBIN_LAMBDA)
        _umbrella_step(tmp, v, indptr, nbr, movable, TAUBIN_MU)
        if target is not None:
            mean = _mean_distance(v, v0)
            # Past the noise the filter barely moves the mesh; more pairs would only creep, so stop there too.
            if mean >= target or mean - previous < 1e-4 * target:
                break
            previous = mean
    report: dict[str, Any] = {"iterations": done, "volume_change_pct": None,
                              "volume_change_before_correction_pct": None}
    if closed:
        vol0 = signed_volume(v0, f)
        vol = signed_volume(v, f)
        if abs(vol0) > 0:
            report["volume_change_before_correction_pct"] = 100.0 * (vol - vol0) / abs(vol0)
            if keep_volume:
                tri = v[f]
                area = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                                  axis=1).sum())
                v = v + vertex_normals(v, f) * ((vol0 - vol) / max(area, 1e-300))
                vol = signed_volume(v, f)
            report["volume_change_pct"] = 100.0 * (vol - vol0) / abs(vol0)
    d = np.linalg.norm(v - v0, axis=1)
    report.update(mean_displacement_mm=float(d.mean() * 1000.0), max_displacement_mm=float(d.max() * 1000.0),
                  boundary_vertices_fixed=int(boundary.sum()), seconds=time.perf_counter() - t0)
    return v, report
