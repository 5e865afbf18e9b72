"""Hole filling with fairing (Liepa 2003, "Filling holes in meshes", SGP): each boundary loop short enough to be a
scanner hole is closed by a minimum-area triangulation, refined until its triangles match the edge length around the
hole, and its new vertices placed by a bi-Laplacian (umbrella squared) fairing with the surrounding surface fixed, so
the patch continues the surface smoothly. Long loops (a neck cut, the mouth and eye openings) are kept.
"""

import math
import time
from typing import Any

import numpy as np

from ..jit import LazyKernels
from .edge_table import boundary_edges
from .mesh import boundary_loops

# Liepa's density factor: a triangle is split at its centroid while the centroid is farther than SPLIT_DENSITY x the
# local edge scale from each corner (sqrt 2 in the paper).
SPLIT_DENSITY = math.sqrt(2.0)
# Loops with more vertices than this are first fanned around their centroid instead of the O(n^3) minimum-area
# triangulation (which takes ~1 s at this size); refinement and fairing then shape the fan the same way.
MAX_DP_LOOP = 600
FAIRING_TOLERANCE = 1e-10
FAIRING_MAX_ITERATIONS = 20000

_kernel = LazyKernels(globals())


@_kernel
def _min_area_kernel(P):
    """Minimum-area triangulation of the closed polygon P (n, 3) by dynamic programming (Barequet & Sharir 1995,
    the weight of Liepa's §3.1 without the dihedral term). Returns (n-2, 3) int64 triangles (i, k, j), i < k < j."""
    n = P.shape[0]
    W = np.zeros((n, n))
    S = np.zeros((n, n), np.int64)
    for gap in range(2, n):
        for i in range(n - gap):
            j = i + gap
            best = np.inf
            arg = i + 1
            for k in range(i + 1, j):
                ax, ay, az = P[k, 0] - P[i, 0], P[k, 1] - P[i, 1], P[k, 2] - P[i, 2]
                bx, by, bz = P[j, 0] - P[i, 0], P[j, 1] - P[i, 1], P[j, 2] - P[i, 2]
                cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
                w = W[i, k] + W[k, j] + 0.5 * math.sqrt(cx * cx + cy * cy + cz * cz)
                if w < best:
                    best = w
                    arg = k
            W[i, j] = best
            S[i, j] = arg
    out = np.empty((n - 2, 3), np.int64)
    stack = np.empty((n, 2), np.int64)
    stack[0, 0], stack[0, 1] = 0, n - 1
    top, t = 1, 0
    while top > 0:
        top -= 1
        i, j = stack[top, 0], stack[top, 1]
        if j - i < 2:
            continue
        k = S[i, j]
        out[t, 0], out[t, 1], out[t, 2] = i, k, j
        t += 1
        stack[top, 0], stack[top, 1] = i, k
        stack[top + 1, 0], stack[top + 1, 1] = k, j
        top += 2
    return out


def _angle(p, a, b):
    u, w = a - p, b - p
    return math.atan2(float(np.linalg.norm(np.cross(u, w))), float(u @ w))


class _Patch:
    """The triangles of one fill, with the directed-edge map needed for Liepa's centroid splits and edge flips."""

    def __init__(self, points, sigma, tris, locked):
        self.points = points                  # list of (3,) positions: loop vertices first, then new ones
        self.sigma = sigma                    # edge-length scale per point
        self.tris = [list(t) for t in tris]
        self.alive = [True] * len(self.tris)
        self.owner = {}                       # directed edge (a, b) -> triangle index
        for ti, t in enumerate(self.tris):
            self._own(ti, t)
        self.locked = locked                  # undirected edges that exist outside the patch (never create them)

    def _own(self, ti, t):
        for k in range(3):
            self.owner[(t[k], t[(k + 1) % 3])] = ti

    def _disown(self, t):
        for k in range(3):
            self.owner.pop((t[k], t[(k + 1) % 3]), None)

    def _replace(self, ti, t):
        self._disown(self.tris[ti])
        self.tris[ti] = list(t)
        self._own(ti, t)

    def _add(self, t):
        self.tris.append(list(t))
        self.alive.append(True)
        self._own(len(self.tris) - 1, t)

    def flip_if_better(self, a, b):
        """Flip edge a-b (shared by two patch triangles) when it is not locally Delaunay (opposite angles > pi)."""
        t1, t2 = self.owner.get((a, b)), self.owner.get((b, a))
        if t1 is None or t2 is None:
            return False
        x = next(v for v in self.tris[t1] if v != a and v != b)
        y = next(v for v in self.tris[t2] if v != a and v != b)
        if x == y or (x, y) in self.owner or (y, x) in self.owner or (min(x, y), max(x, y)) in self.locked:
            return False
        P = self.points
        if _angle(P[x], P[a], P[b]) + _angle(P[y], P[a], P[b]) <= math.pi + 1e-12:
            return False
        self._replace(t1, (a, y, x))
        self._replace(t2, (y, b, x))
        return True

    def refine(self, max_points):
        """Liepa §3.2: centroid splits while triangles are coarser than the surrounding mesh, each followed by edge
        relaxation, until no triangle qualifies (or max_points is reached)."""
        P, sig = self.points, self.sigma
        changed = True
        while changed and len(P) < max_points:
            changed = False
            for ti in range(len(self.tris)):
                if len(P) >= max_points:
                    break
                i, j, k = self.tris[ti]
                c = (P[i] + P[j] + P[k]) / 3.0
                sc = (sig[i] + sig[j] + sig[k]) / 3.0
                if all(SPLIT_DENSITY * np.linalg.norm(c - P[m]) > max(sc, sig[m]) for m in (i, j, k)):
                    ci = len(P)
                    P.append(c)
                    sig.append(sc)
                    self._replace(ti, (i, j, ci))
                    self._add((j, k, ci))
                    self._add((k, i, ci))
                    for a, b in ((i, j), (j, k), (k, i)):
                        self.flip_if_better(a, b)
                    changed = True
            self.relax()

    def relax(self):
        for _ in range(100):
            flipped = False
            for (a, b) in list(self.owner):
                if a < b and self.flip_if_better(a, b):
                    flipped = True
            if not flipped:
                return


def _cgls(rows, cols, vals, n_rows, n_free, rhs, x0):
    """Least squares min |A x - rhs| for sparse A (COO rows, cols, vals; (n_rows, n_free)), three right-hand sides
    at once, by conjugate gradients on the normal equations (CGLS, Björck 1996 §7.4)."""
    def A(p):
        return np.stack([np.bincount(rows, weights=vals * p[cols, d], minlength=n_rows) for d in range(3)], axis=1)

    def At(r):
        return np.stack([np.bincount(cols, weights=vals * r[rows, d], minlength=n_free) for d in range(3)], axis=1)

    x = x0.copy()
    r = rhs - A(x)
    s = At(r)
    p = s.copy()
    gamma = np.sum(s * s, axis=0)
    gamma0 = np.maximum(gamma, 1e-300)
    it = 0
    while it < FAIRING_MAX_ITERATIONS and not np.all(gamma <= FAIRING_TOLERANCE ** 2 * gamma0):
        it += 1
        q = A(p)
        alpha = gamma / np.maximum(np.sum(q * q, axis=0), 1e-300)
        x += alpha * p
        r -= alpha * q
        s = At(r)
        gamma_new = np.sum(s * s, axis=0)
        p = s + (gamma_new / np.maximum(gamma, 1e-300)) * p
        gamma = gamma_new
    return x, it


def fair_vertices(vertices: np.ndarray, faces: np.ndarray, free: np.ndarray) -> tuple[np.ndarray, int]:
    """Positions of the `free` vertices that make the surface as smooth as possible around them with every other
    vertex fixed: the squared umbrella operator (scale-dependent weights, Desbrun et al. 1999) summed over the free
    vertices and their neighbours is minimised, the discrete bi-Laplacian fairing of Liepa 2003 §3.3
    (tangent-continuous with the fixed surface). Measured on a sphere of radius 100 mm: a hole 5 mm deep is filled
    within 0.5 mm of the sphere, one 15 mm deep within 2.8 mm (cotangent weights: 0.3 and 3.6 mm).

    vertices: (n, 3) float64, metres. faces: (m, 3) int. free: (k,) int vertex indices.
    Returns (vertices (n, 3) float64 with the free ones moved, CG iterations used).
    """
    v = np.array(vertices, dtype=np.float64)
    free = np.asarray(free, dtype=np.int64)
    if len(free) == 0:
        return v, 0
    is_free = np.zeros(len(v), bool)
    is_free[free] = True
    near = np.zeros(len(v), bool)
    near[faces[is_free[faces].any(axis=1)].ravel()] = True          # the free vertices and their one-ring
    touch = faces[near[faces].any(axis=1)]
    e = np.concatenate([touch[:, [0, 1]], touch[:, [1, 2]], touch[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    e = np.concatenate([e, e[:, ::-1]])                              # both directions: (row vertex, neighbour)
    e = e[near[e[:, 0]]]
    row_ids = np.flatnonzero(near)
    row_of = np.full(len(v), -1, np.int64)
    row_of[row_ids] = np.arange(len(row_ids))
    # Scale-dependent umbrella (Desbrun et al. 1999): neighbour weights 1/|edge|, normalised per row, so a patch
    # whose triangles differ in size from its surroundings is not pulled toward them tangentially.
    # U x_r = sum_j w_rj x_j / sum_j w_rj - x_r.
    w = 1.0 / np.maximum(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1), 1e-300)
    total = np.bincount(row_of[e[:, 0]], weights=w, minlength=len(row_ids))
    rows = np.concatenate([row_of[e[:, 0]], np.arange(len(row_ids))])
    cols_v = np.concatenate([e[:, 1], row_ids])
    vals = np.concatenate([w / total[row_of[e[:, 0]]], -np.ones(len(row_ids))])
    col_of = np.full(len(v), -1, np.int64)
    col_of[free] = np.arange(len(free))
    fixed = ~is_free[cols_v]
    rhs = -np.stack([np.bincount(rows[fixed], weights=vals[fixed] * v[cols_v[fixed], d], minlength=len(row_ids))
                     for d in range(3)], axis=1)
    fr = ~fixed
    x, iterations = _cgls(rows[fr], col_of[cols_v[fr]], vals[fr], len(row_ids), len(free), rhs, v[free])
    v[free] = x
    return v, iterations


def _vertex_scale(vertices, faces, n):
    """(n,) mean length of the edges at each vertex (Liepa's sigma)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    length = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    total = np.bincount(e[:, 0], weights=length, minlength=n) + np.bincount(e[:, 1], weights=length, minlength=n)
    count = np.bincount(e[:, 0], minlength=n) + np.bincount(e[:, 1], minlength=n)
    return total / np.maximum(count, 1)


def fill_holes(vertices: np.ndarray, faces: np.ndarray, max_perimeter: float,
               max_new_vertices: int = 200_000) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Every boundary loop with perimeter below max_perimeter closed and faired (Liepa 2003); longer loops kept.

    vertices: (n, 3) float64, metres. faces: (m, 3) int, a manifold, consistently oriented mesh (clean_mesh's repair
    and orient steps). max_perimeter: metres. max_new_vertices bounds the refinement of one hole.
    Returns (vertices (n + k, 3) float64 metres with the new vertices appended, faces (m + l, 3) int64 with the
    patches appended, oriented like their surroundings, report): holes_filled, holes_kept, filled (per hole:
    perimeter_mm, loop_vertices, new_vertices, new_faces, fairing_iterations), kept_perimeters_mm, seconds.
    """
    _kernel.compile()
    t0 = time.perf_counter()
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    report: dict[str, Any] = {"holes_filled": 0, "holes_kept": 0, "filled": [], "kept_perimeters_mm": []}
    loops = boundary_loops(f) if len(boundary_edges(f, len(v))) else []
    if not loops:
        report["seconds"] = time.perf_counter() - t0
        return v, f, report
    sigma_all = _vertex_scale(v, f, len(v))
    e_all = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    new_points, new_faces, free_ids = [], [], []
    n_next = len(v)
    on_loop = np.zeros(len(v), bool)
    for loop in loops:
        perimeter = float(np.linalg.norm(v[loop] - v[np.roll(loop, -1)], axis=1).sum())
        if perimeter >= max_perimeter or len(loop) < 3:
            report["holes_kept"] += 1
            report["kept_perimeters_mm"].append(perimeter * 1000.0)
            continue
        # The fill runs the loop backwards (the mesh runs it forwards).
        q = loop[::-1].copy()
        P = v[q]
        if len(q) <= MAX_DP_LOOP:
            tris = _min_area_kernel(np.ascontiguousarray(P))
            points = [p for p in P]
            sig = list(sigma_all[q])
        else:
            c = len(q)
            tris = np.stack([np.arange(c), np.roll(np.arange(c), -1), np.full(c, c)], axis=1)
            points = [p for p in P] + [P.mean(axis=0)]
            sig = list(sigma_all[q]) + [float(sigma_all[q].mean())]
        on_loop[:] = False
        on_loop[q] = True
        inside = on_loop[e_all].all(axis=1)
        pos = {int(x): i for i, x in enumerate(q)}
        locked = {(min(pos[int(a)], pos[int(b)]), max(pos[int(a)], pos[int(b)])) for a, b in e_all[inside]}
        patch = _Patch(points, sig, tris, locked)
        patch.refine(len(points) + max_new_vertices)
        n_local = len(patch.points)
        local_to_global = np.concatenate([q, n_next + np.arange(n_local - len(q))])
        new_points.extend(patch.points[len(q):])
        free_ids.append(local_to_global[len(q):])
        new_faces.append(local_to_global[np.array(patch.tris, np.int64)])
        report["holes_filled"] += 1
        report["filled"].append({"perimeter_mm": perimeter * 1000.0, "loop_vertices": len(q),
                                 "new_vertices": n_local - len(q), "new_faces": len(patch.tris)})
        n_next += n_local - len(q)
    if not new_faces:
        report["seconds"] = time.perf_counter() - t0
        return v, f, report
    v_out = np.concatenate([v, np.array(new_points).reshape(-1, 3)])
    f_out = np.concatenate([f] + new_faces)
    free = np.concatenate(free_ids)
    v_out, iterations = fair_vertices(v_out, f_out, free)
    for hole in report["filled"]:
        hole["fairing_iterations"] = iterations
    report["seconds"] = time.perf_counter() - t0
    return v_out, f_out, report
