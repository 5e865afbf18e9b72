"""Harmonic fields on a mesh's edge graph: the smoothest scalar field taking given values on some vertices.

The field minimises the Dirichlet energy Σ_edges w_ij (u_i - u_j)² with u fixed where given, i.e. solves the graph
Laplace equation L u = 0 on the free vertices (Jacobson et al. 2011, "Bounded biharmonic weights", §2, use the same
energy one order lower for skinning weights). With edge weights w_ij = 1 / |e_ij| the energy approximates the continuous
∫|∇u|² on a near-uniform mesh whatever its resolution, so a band of a given width in metres gets the same transition
on a coarse and a fine mesh. By the maximum principle the field stays within the range of the fixed values.
"""

import numpy as np
from numpy.typing import ArrayLike

from ..errors import MimeticError


def harmonic_field(vertices: ArrayLike, edges: ArrayLike, fixed: ArrayLike, values: ArrayLike,
                   tol: float = 1e-8, max_iter: int = 5000) -> tuple[np.ndarray, dict[str, float | int]]:
    """The harmonic interpolation of `values` at the `fixed` vertices over the rest.

    vertices: (n, 3) float64, any length unit. edges: (e, 2) int, each undirected edge once. fixed: (n,) bool.
    values: (n,) float64, read where fixed. Vertices in no edge and free components with no fixed vertex get 0 (a
    screening term of 1e-9 of the mean weight per vertex pulls free values toward 0 without measurably changing a
    field that has fixed values to follow).
    Returns (u (n,) float64, info {"iterations", "residual"}: relative residual of the free equations).
    Conjugate gradients on the free block with a Jacobi preconditioner; matrix-free (bincount over the edges).
    """
    V = np.asarray(vertices, np.float64)
    E = np.asarray(edges, np.int64).reshape(-1, 2)
    fix = np.asarray(fixed, bool)
    u = np.where(fix, np.asarray(values, np.float64), 0.0)
    n = len(V)
    if fix.shape != (n,) or u.shape != (n,):
        raise MimeticError(f"harmonic field: fixed and values must have shape ({n},)")
    if not np.isfinite(u).all():
        raise MimeticError("harmonic field: non-finite fixed values")
    if len(E) == 0 or fix.all():
        return u, {"iterations": 0, "residual": 0.0}
    length = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    positive = length > 0
    scale = float(np.median(length[positive])) if positive.any() else 1.0
    # A null edge joins coincident vertices: as stiff as the shortest real edge, not infinitely.
    w = 1.0 / np.maximum(length, 1e-3 * scale)
    free = ~fix
    # Only the free block is solved: L_ff u_f = -L_fc u_c, on the free vertices' own numbering.
    fa, fb = free[E[:, 0]], free[E[:, 1]]
    touch = fa | fb
    E, w, fa, fb = E[touch], w[touch], fa[touch], fb[touch]
    idx = np.full(n, -1, np.int64)
    nf = int(free.sum())
    idx[free] = np.arange(nf)
    diag = np.zeros(nf)
    np.add.at(diag, idx[E[fa, 0]], w[fa])
    np.add.at(diag, idx[E[fb, 1]], w[fb])
    diag += 1e-9 * float(diag.mean()) if nf else 0.0
    rhs = np.zeros(nf)
    # A fixed neighbour's value moves to the right-hand side.
    np.add.at(rhs, idx[E[fa & ~fb, 0]], w[fa & ~fb] * u[E[fa & ~fb, 1]])
    np.add.at(rhs, idx[E[fb & ~fa, 1]], w[fb & ~fa] * u[E[fb & ~fa, 0]])
    both = fa & fb
    a, b, wb = idx[E[both, 0]], idx[E[both, 1]], w[both]
    diag = np.maximum(diag, 1e-300)

    def operator(x):
        return diag * x - np.bincount(a, wb * x[b], nf) - np.bincount(b, wb * x[a], nf)

    norm_rhs = float(np.linalg.norm(rhs))
    if nf == 0 or norm_rhs == 0.0:
        return u, {"iterations": 0, "residual": 0.0}
    inv_d = 1.0 / diag
    x = inv_d * rhs                     # the Jacobi step as the first guess
    r = rhs - operator(x)
    z = inv_d * r
    p = z.copy()
    rz = float(r @ z)
    it = 0
    res = float(np.linalg.norm(r)) / norm_rhs
    while res >= tol and it < max_iter:
        it += 1
        Ap = operator(p)
        alpha = rz / float(p @ Ap)
        x += alpha * p
        r -= alpha * Ap
        res = float(np.linalg.norm(r)) / norm_rhs
        z = inv_d * r
        rz_new = float(r @ z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    u[free] = x
    return u, {"iterations": it, "residual": res}
