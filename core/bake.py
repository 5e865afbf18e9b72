"""Bake maths: a performance (skin positions per frame) as shape keys, and what each way of storing it costs in error.

Three representations of the same frames, each compared with the exact one (every frame reproduced):
- compressed: K shape keys from a truncated SVD of the per-frame displacements (Eckart–Young: the best rank-K
  approximation in the Frobenius norm), plus a weight per key per frame. Keys are scaled so that every weight lies in
  [-1, 1] (a shape key's value is clamped to its slider range).
- muscles: one shape key per articulator parameter at its full value (the static equilibrium of that parameter alone),
  weights = the parameter's curve / its full value; a linear blend, so the error includes the model's nonlinearity
  and the skin's dynamics.
Errors are Euclidean per vertex, in millimetres: RMS over every vertex of every frame, and the maximum.
"""

import time
from dataclasses import dataclass

import numpy as np

from .errors import MimeticError

KEY_COUNTS = (4, 8, 16, 32)


@dataclass
class Compression:
    """basis: (k, n, 3) float64 metres, the keys' displacements; weights: (frames, k) float64 in [-1, 1];
    rms_mm, max_mm: error against the exact frames; wall_s: time of the decomposition; energy: the share of the
    displacements' squared norm the k keys hold."""

    basis: np.ndarray
    weights: np.ndarray
    rms_mm: float
    max_mm: float
    wall_s: float
    energy: float

    @property
    def keys(self):
        return int(self.basis.shape[0])

    def reconstruct(self):
        """(frames, n, 3) float64 metres: the displacements the keys give."""
        return blend(self.basis, self.weights)


def blend(basis, weights):
    """Σ_k weights[f, k] · basis[k]: (frames, n, 3) float64 from basis (k, n, 3) and weights (frames, k)."""
    basis = np.asarray(basis, np.float64)
    weights = np.asarray(weights, np.float64)
    k, n, _ = basis.shape
    return (weights @ basis.reshape(k, 3 * n)).reshape(len(weights), n, 3)


def frame_error(approx, exact):
    """(rms_mm, max_mm) of per-vertex distances between two (frames, n, 3) metre arrays."""
    d = np.linalg.norm(np.asarray(approx, np.float64) - np.asarray(exact, np.float64), axis=-1)
    if d.size == 0:
        return 0.0, 0.0
    return float(np.sqrt(np.mean(d * d)) * 1e3), float(d.max() * 1e3)


def decompose(displacements):
    """The thin SVD of (frames, n, 3) metre displacements as (U, S, Vt, wall_s): one decomposition serves every K."""
    D = np.asarray(displacements, np.float64)
    if D.ndim != 3 or D.shape[2] != 3:
        raise MimeticError(f"bake: displacements must be (frames, n, 3), got {D.shape}")
    t = time.perf_counter()
    U, S, Vt = np.linalg.svd(D.reshape(len(D), -1), full_matrices=False)
    return U, S, Vt, time.perf_counter() - t


def compress(displacements, keys, svd=None):
    """Truncated SVD of (frames, n, 3) metre displacements into `keys` shape keys (fewer when the frames span less).
    svd: decompose(displacements), when already made. Returns a Compression (wall_s: the decomposition's time plus
    this truncation's)."""
    D = np.asarray(displacements, np.float64)
    keys = int(keys)
    if keys < 1:
        raise MimeticError(f"bake: the number of shape keys must be at least 1, got {keys}")
    U, S, Vt, svd_s = svd if svd is not None else decompose(D)
    t = time.perf_counter()
    frames, n, _ = D.shape
    rank = int(np.sum(S > S[0] * 1e-12)) if len(S) and S[0] > 0 else 0
    k = min(keys, max(rank, 1)) if len(S) else 0
    W = U[:, :k] * S[:k]
    B = Vt[:k]
    # Scale each key so that its weights fill [-1, 1]; the product is unchanged.
    peak = np.maximum(np.abs(W).max(axis=0), 1e-300) if k else np.ones(0)
    W = W / peak
    B = B * peak[:, None]
    basis = B.reshape(k, n, 3)
    wall = svd_s + time.perf_counter() - t
    rms, mx = frame_error(blend(basis, W), D)
    total = float(np.sum(S * S))
    energy = float(np.sum(S[:k] ** 2) / total) if total > 0 else 1.0
    return Compression(basis, W, rms, mx, wall, energy)


def compression_table(displacements, key_counts=KEY_COUNTS, svd=None):
    """Rows {keys, keys_asked, rms_mm, max_mm, wall_s, energy} for each K from one SVD: the compressed mode's error
    against time (wall_s: the decomposition plus that truncation)."""
    svd = svd if svd is not None else decompose(displacements)
    rows = []
    for k in key_counts:
        c = compress(displacements, k, svd)
        rows.append({"keys": c.keys, "keys_asked": int(k), "rms_mm": c.rms_mm, "max_mm": c.max_mm,
                     "wall_s": c.wall_s, "energy": c.energy})
    return rows


def linear_weights(curves, full_values):
    """(frames, p) weights of the muscles mode: each curve (frames,) divided by its parameter's full value.
    curves: name -> (frames,) array; full_values: name -> the value its key holds (nonzero). Names in the order of
    full_values."""
    cols = []
    for name, full in full_values.items():
        if full == 0:
            raise MimeticError(f"bake: parameter '{name}' has a zero full value")
        cols.append(np.asarray(curves[name], np.float64) / float(full))
    return np.stack(cols, axis=1) if cols else np.zeros((0, 0))
