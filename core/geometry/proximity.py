"""Proximity queries against a triangle mesh: closest points, first ray hits, generalized winding numbers, hole caps.

The queries share one bounding-volume hierarchy over the triangles' axis-aligned boxes (`build_bvh`). Every search
through it is exact, not approximate: a subtree is skipped only when its box is provably farther than, or later along
the ray than, the best answer found so far, and a winding-number subtree is replaced only by a surface with exactly
the same solid angle. The numba kernels are compiled on first use (cache=True, nogil=True) and run on a few threads;
importing this module costs only numpy.
"""

import math
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..jit import LazyKernels
from .mesh import boundary_loops

# Relative tolerance on barycentric coordinates in the ray test: a ray through a shared edge hits one of its faces.
_BARY_EPS = 1e-10
# Boxes grow by this fraction of the mesh's bounding diagonal so that rounding never drops a touching triangle.
_BOX_PAD = 1e-9
# Below this many queries per thread, starting threads costs more than it saves.
_MIN_CHUNK = 1024
# What winding_boundaries returns: per BVH node (k nodes) the start and count (k,) of its boundary edges in edges
# (e, 2) int64, and the centre (k, 3) of its fan.
_Boundaries = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class TriangleBvh(NamedTuple):
    """A bounding-volume hierarchy over triangles (median split on the longest centroid axis).

    order: (m,) int64 face indices, arranged so that every node's faces are contiguous, order[start:start + count].
    lo, hi: (k, 3) float64 node box corners, metres (padded outward by a hair). left: (k,) int64 first child, -1 for a
    leaf; the second child is always left + 1. start, count: (k,) int64 range of the node's faces in order.
    depth: edges on the longest root-to-leaf path. face_lo, face_hi: (m, 3) float64 padded per-face boxes, metres.
    """

    order: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    left: np.ndarray
    start: np.ndarray
    count: np.ndarray
    depth: int
    face_lo: np.ndarray
    face_hi: np.ndarray


# --------------------------------------------------------------------------------------------------------------------
# Numba kernels, compiled on first use (core.jit): module-level functions, so that kernels calling each other resolve
# to compiled code and numba can cache them on disk (closures do not cache).

_kernel = LazyKernels(globals())


def run_in_threads(kernel: Callable[..., Any], n: int, *args: Any) -> None:
    """Call kernel(lo, hi, *args) over [0, n) in a few contiguous chunks on threads (core.jit's kernels release the
    GIL); each chunk must write only its own part of the outputs."""
    workers = max(1, min(os.cpu_count() or 1, 8, n // _MIN_CHUNK))
    if workers == 1:
        kernel(0, n, *args)
        return
    bounds = np.linspace(0, n, workers + 1).astype(np.int64)
    with ThreadPoolExecutor(workers) as pool:
        jobs = [pool.submit(kernel, bounds[k], bounds[k + 1], *args) for k in range(workers)]
        for job in jobs:
            job.result()


@_kernel
def _row(x, i):
    return (x[i, 0], x[i, 1], x[i, 2])


@_kernel
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@_kernel
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@_kernel
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@_kernel
def _axpy(s, a, b):
    """b + s a."""
    return (b[0] + s * a[0], b[1] + s * a[1], b[2] + s * a[2])


@_kernel
def _build_bvh_kernel(tlo, thi, cen, leaf_size):
    m = tlo.shape[0]
    order = np.arange(m)
    cap = max(2 * m, 1)
    nlo = np.empty((cap, 3))
    nhi = np.empty((cap, 3))
    left = np.full(cap, -1, np.int64)
    start = np.zeros(cap, np.int64)
    count = np.zeros(cap, np.int64)
    ndepth = np.zeros(cap, np.int64)
    stack = np.empty(cap, np.int64)
    count[0] = m
    n_nodes = 1
    stack[0] = 0
    sp = 1
    max_depth = 0
    while sp > 0:
        sp -= 1
        node = stack[sp]
        s = start[node]
        e = s + count[node]
        lo0 = lo1 = lo2 = np.inf
        hi0 = hi1 = hi2 = -np.inf
        c_lo0 = c_lo1 = c_lo2 = np.inf
        c_hi0 = c_hi1 = c_hi2 = -np.inf
        for k in range(s, e):
            f = order[k]
            lo0 = min(lo0, tlo[f, 0])
            lo1 = min(lo1, tlo[f, 1])
            lo2 = min(lo2, tlo[f, 2])
            hi0 = max(hi0, thi[f, 0])
            hi1 = max(hi1, thi[f, 1])
            hi2 = max(hi2, thi[f, 2])
            c_lo0 = min(c_lo0, cen[f, 0])
            c_lo1 = min(c_lo1, cen[f, 1])
            c_lo2 = min(c_lo2, cen[f, 2])
            c_hi0 = max(c_hi0, cen[f, 0])
            c_hi1 = max(c_hi1, cen[f, 1])
            c_hi2 = max(c_hi2, cen[f, 2])
        nlo[node, 0] = lo0
        nlo[node, 1] = lo1
        nlo[node, 2] = lo2
        nhi[node, 0] = hi0
        nhi[node, 1] = hi1
        nhi[node, 2] = hi2
        max_depth = max(max_depth, ndepth[node])
        if e - s <= leaf_size:
            continue
        ext0 = c_hi0 - c_lo0
        ext1 = c_hi1 - c_lo1
        ext2 = c_hi2 - c_lo2
        axis = 0
        if ext1 > ext0 and ext1 >= ext2:
            axis = 1
        elif ext2 > ext0 and ext2 > ext1:
            axis = 2
        keys = np.empty(e - s)
        for k in range(s, e):
            keys[k - s] = cen[order[k], axis]
        # A median split keeps the tree balanced, which bounds the traversal stacks by the depth.
        idx = np.argsort(keys)
        tmp = order[s:e].copy()
        for k in range(e - s):
            order[s + k] = tmp[idx[k]]
        mid = (s + e) // 2
        l = n_nodes
        n_nodes += 2
        left[node] = l
        start[l] = s
        count[l] = mid - s
        start[l + 1] = mid
        count[l + 1] = e - mid
        ndepth[l] = ndepth[node] + 1
        ndepth[l + 1] = ndepth[node] + 1
        stack[sp] = l
        stack[sp + 1] = l + 1
        sp += 2
    return (order, nlo[:n_nodes].copy(), nhi[:n_nodes].copy(), left[:n_nodes].copy(), start[:n_nodes].copy(),
            count[:n_nodes].copy(), max_depth)


@_kernel
def _box_d2(p, lo, hi, node):
    """Squared distance from p to the node's box (0 inside): a lower bound for every face below the node."""
    d2 = 0.0
    for k in range(3):
        if p[k] < lo[node, k]:
            d2 += (lo[node, k] - p[k]) ** 2
        elif p[k] > hi[node, k]:
            d2 += (p[k] - hi[node, k]) ** 2
    return d2


@_kernel
def _closest_on_segment(p, a, b):
    ab = _sub(b, a)
    den = _dot(ab, ab)
    if den <= 0.0:
        return a
    t = min(max(_dot(_sub(p, a), ab) / den, 0.0), 1.0)
    return _axpy(t, ab, a)


@_kernel
def _closest_on_triangle(p, a, b, c):
    """Closest point of triangle abc to p, by Voronoi regions (Ericson, Real-Time Collision Detection §5.1.5)."""
    ab = _sub(b, a)
    ac = _sub(c, a)
    n = _cross(ab, ac)
    if _dot(n, n) <= 1e-28 * _dot(ab, ab) * _dot(ac, ac):
        # Collinear corners: the region tests below would divide by zero; the triangle is its three edges.
        q = _closest_on_segment(p, a, b)
        best = _dot(_sub(p, q), _sub(p, q))
        q2 = _closest_on_segment(p, b, c)
        d2 = _dot(_sub(p, q2), _sub(p, q2))
        if d2 < best:
            q, best = q2, d2
        q3 = _closest_on_segment(p, c, a)
        if _dot(_sub(p, q3), _sub(p, q3)) < best:
            q = q3
        return q
    ap = _sub(p, a)
    d1 = _dot(ab, ap)
    d2 = _dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = _sub(p, b)
    d3 = _dot(ab, bp)
    d4 = _dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return _axpy(d1 / (d1 - d3), ab, a)
    cp = _sub(p, c)
    d5 = _dot(ab, cp)
    d6 = _dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return _axpy(d2 / (d2 - d6), ac, a)
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        return _axpy((d4 - d3) / ((d4 - d3) + (d5 - d6)), _sub(c, b), b)
    inv = 1.0 / (va + vb + vc)
    return _axpy(vc * inv, ac, _axpy(vb * inv, ab, a))


@_kernel
def _closest_kernel(i0, i1, V, F, order, nlo, nhi, left, start, count, depth, P, out_q, out_d2, out_f):
    # Each pop pushes at most two children, so a depth-first stack never holds more than depth + 1 nodes.
    stack = np.empty(depth + 2, np.int64)
    for i in range(i0, i1):
        p = _row(P, i)
        best = np.inf
        best_f = -1
        bq = (np.nan, np.nan, np.nan)
        stack[0] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            node = stack[sp]
            if _box_d2(p, nlo, nhi, node) >= best:
                continue
            l = left[node]
            if l < 0:
                for k in range(start[node], start[node] + count[node]):
                    f = order[k]
                    q = _closest_on_triangle(p, _row(V, F[f, 0]), _row(V, F[f, 1]), _row(V, F[f, 2]))
                    d = _sub(p, q)
                    d2 = _dot(d, d)
                    if d2 < best:
                        best, best_f, bq = d2, f, q
                continue
            dl = _box_d2(p, nlo, nhi, l)
            dr = _box_d2(p, nlo, nhi, l + 1)
            # Visit the nearer child first: it tightens `best`, which then prunes the farther one.
            if dl <= dr:
                if dr < best:
                    stack[sp] = l + 1
                    sp += 1
                if dl < best:
                    stack[sp] = l
                    sp += 1
            else:
                if dl < best:
                    stack[sp] = l
                    sp += 1
                if dr < best:
                    stack[sp] = l + 1
                    sp += 1
        out_q[i, 0] = bq[0]
        out_q[i, 1] = bq[1]
        out_q[i, 2] = bq[2]
        out_d2[i] = best
        out_f[i] = best_f


@_kernel
def _slab(o, inv, lo, hi, node, t0, t1):
    """Entry parameter of the ray into the node's box within [t0, t1], or inf if it misses (Kay & Kajiya slabs)."""
    for k in range(3):
        ta = (lo[node, k] - o[k]) * inv[k]
        tb = (hi[node, k] - o[k]) * inv[k]
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
    if t0 <= t1:
        return t0
    return np.inf


@_kernel
def _ray_triangle(o, d, a, b, c):
    """Ray parameter t of the hit on triangle abc, inf if none; two-sided (Möller & Trumbore 1997)."""
    e1 = _sub(b, a)
    e2 = _sub(c, a)
    pv = _cross(d, e2)
    det = _dot(e1, pv)
    # A ray parallel to the plane (or a zero-area triangle) has no single hit point.
    if det * det <= 1e-28 * _dot(d, d) * _dot(e1, e1) * _dot(e2, e2):
        return np.inf
    inv = 1.0 / det
    tv = _sub(o, a)
    u = _dot(tv, pv) * inv
    if u < -_BARY_EPS or u > 1.0 + _BARY_EPS:
        return np.inf
    qv = _cross(tv, e1)
    v = _dot(d, qv) * inv
    if v < -_BARY_EPS or u + v > 1.0 + _BARY_EPS:
        return np.inf
    return _dot(e2, qv) * inv


@_kernel
def _ray_kernel(i0, i1, V, F, order, nlo, nhi, left, start, count, depth, O, D, t_min, t_max, out_t, out_f):
    stack = np.empty(depth + 2, np.int64)
    for i in range(i0, i1):
        o = _row(O, i)
        d = _row(D, i)
        # 1/0 would raise in numba; a huge finite slope makes the slab either everything or nothing, as it should.
        inv = (1.0 / d[0] if d[0] != 0.0 else math.copysign(1e300, d[0]),
               1.0 / d[1] if d[1] != 0.0 else math.copysign(1e300, d[1]),
               1.0 / d[2] if d[2] != 0.0 else math.copysign(1e300, d[2]))
        best = t_max
        best_f = -1
        sp = 0
        if _slab(o, inv, nlo, nhi, 0, t_min, best) < np.inf:
            stack[0] = 0
            sp = 1
        while sp > 0:
            sp -= 1
            node = stack[sp]
            if _slab(o, inv, nlo, nhi, node, t_min, best) == np.inf:
                continue
            l = left[node]
            if l < 0:
                for k in range(start[node], start[node] + count[node]):
                    f = order[k]
                    t = _ray_triangle(o, d, _row(V, F[f, 0]), _row(V, F[f, 1]), _row(V, F[f, 2]))
                    # t <= best keeps a hit at exactly t_max; inf is the miss marker, never a hit.
                    if t_min <= t <= best and t < np.inf and (t < best or best_f < 0):
                        best, best_f = t, f
                continue
            tl = _slab(o, inv, nlo, nhi, l, t_min, best)
            tr = _slab(o, inv, nlo, nhi, l + 1, t_min, best)
            if tl <= tr:
                if tr < np.inf:
                    stack[sp] = l + 1
                    sp += 1
                if tl < np.inf:
                    stack[sp] = l
                    sp += 1
            else:
                if tl < np.inf:
                    stack[sp] = l
                    sp += 1
                if tr < np.inf:
                    stack[sp] = l + 1
                    sp += 1
        out_t[i] = best if best_f >= 0 else np.inf
        out_f[i] = best_f


@_kernel
def _cancel_edges(tmp, n_vertices):
    """The boundary chain of a set of directed edges: opposite edges cancel, what is left keeps its multiplicity."""
    k = tmp.shape[0]
    keys = np.empty(k, np.int64)
    for j in range(k):
        a, b = tmp[j, 0], tmp[j, 1]
        keys[j] = min(a, b) * n_vertices + max(a, b)
    idx = np.argsort(keys)
    out = np.empty((k, 2), np.int64)
    n_out = 0
    j = 0
    while j < k:
        key = keys[idx[j]]
        net = 0
        lo = hi = 0
        while j < k and keys[idx[j]] == key:
            a, b = tmp[idx[j], 0], tmp[idx[j], 1]
            lo, hi = min(a, b), max(a, b)
            net += 1 if a < b else -1
            j += 1
        for _ in range(abs(net)):
            if net > 0:
                out[n_out, 0], out[n_out, 1] = lo, hi
            else:
                out[n_out, 0], out[n_out, 1] = hi, lo
            n_out += 1
    return out[:n_out]


@_kernel
def _node_boundaries(V, F, order, left, start, count):
    k = left.shape[0]
    n_vertices = V.shape[0]
    bstart = np.zeros(k, np.int64)
    bcount = np.zeros(k, np.int64)
    centre = np.zeros((k, 3))
    edges = np.empty((max(64, 4 * F.shape[0]), 2), np.int64)
    used = 0
    # Children always have larger indices than their parent, so a reverse sweep sees both children first.
    for node in range(k - 1, -1, -1):
        l = left[node]
        if l < 0:
            tmp = np.empty((3 * count[node], 2), np.int64)
            for j in range(count[node]):
                f = order[start[node] + j]
                for c in range(3):
                    tmp[3 * j + c, 0] = F[f, c]
                    tmp[3 * j + c, 1] = F[f, (c + 1) % 3]
        else:
            nl, nr = bcount[l], bcount[l + 1]
            tmp = np.empty((nl + nr, 2), np.int64)
            tmp[:nl] = edges[bstart[l]:bstart[l] + nl]
            tmp[nl:] = edges[bstart[l + 1]:bstart[l + 1] + nr]
        bnd = _cancel_edges(tmp, n_vertices)
        nb = bnd.shape[0]
        if used + nb > edges.shape[0]:
            grown = np.empty((2 * (used + nb), 2), np.int64)
            grown[:used] = edges[:used]
            edges = grown
        edges[used:used + nb] = bnd
        bstart[node] = used
        bcount[node] = nb
        used += nb
        for j in range(nb):
            for c in range(3):
                centre[node, c] += V[bnd[j, 0], c] / nb
    return bstart, bcount, edges[:used].copy(), centre


@_kernel
def _solid_angle(p, a, b, c):
    """Signed solid angle of triangle abc seen from p (Van Oosterom & Strackee 1983)."""
    a = _sub(a, p)
    b = _sub(b, p)
    c = _sub(c, p)
    la = math.sqrt(_dot(a, a))
    lb = math.sqrt(_dot(b, b))
    lc = math.sqrt(_dot(c, c))
    det = _dot(a, _cross(b, c))
    den = la * lb * lc + _dot(a, b) * lc + _dot(b, c) * la + _dot(c, a) * lb
    return 2.0 * math.atan2(det, den)


@_kernel
def _winding_kernel(i0, i1, V, F, order, nlo, nhi, left, start, count, depth, bstart, bcount, bedges, bcentre, P,
                    out):
    stack = np.empty(depth + 2, np.int64)
    for i in range(i0, i1):
        p = _row(P, i)
        w = 0.0
        stack[0] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            node = stack[sp]
            if bcount[node] < count[node] and _box_d2(p, nlo, nhi, node) > 0.0:
                # Patch plus the fan over its boundary is closed and lies inside the box, so from outside the box its
                # winding number is 0 and the patch's equals the fan's, reversed (Jacobson et al. 2013, §3.2).
                c = _row(bcentre, node)
                for j in range(bstart[node], bstart[node] + bcount[node]):
                    w += _solid_angle(p, c, _row(V, bedges[j, 0]), _row(V, bedges[j, 1]))
                continue
            l = left[node]
            if l < 0:
                for k in range(start[node], start[node] + count[node]):
                    f = order[k]
                    w += _solid_angle(p, _row(V, F[f, 0]), _row(V, F[f, 1]), _row(V, F[f, 2]))
                continue
            stack[sp] = l
            stack[sp + 1] = l + 1
            sp += 2
        out[i] = w / (4.0 * math.pi)


# --------------------------------------------------------------------------------------------------------------------
# Public API.

def _as_mesh(vertices, faces):
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MimeticError(f"vertices must be (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise MimeticError(f"faces must be (m, 3) triangles, got {f.shape}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise MimeticError("a face refers to a vertex that does not exist")
    return v, f


def _as_points(points, what="points"):
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise MimeticError(f"{what} must be (n, 3), got {p.shape}")
    return p


def build_bvh(vertices: npt.ArrayLike, faces: npt.ArrayLike, leaf_size: int = 4) -> TriangleBvh:
    """The bounding-volume hierarchy the queries here use; build it once to run several queries on one mesh.

    vertices: (n, 3) float64, metres. faces: (m, 3) int vertex indices, m >= 1. leaf_size: faces per leaf at most.
    Returns a TriangleBvh. It stays valid as long as neither vertices nor faces change.
    """
    _kernel.compile()
    v, f = _as_mesh(vertices, faces)
    if len(f) == 0:
        raise MimeticError("cannot build a BVH over a mesh with no faces")
    tri = v[f]
    pad = _BOX_PAD * float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    tlo = np.ascontiguousarray(tri.min(axis=1) - pad)
    thi = np.ascontiguousarray(tri.max(axis=1) + pad)
    cen = np.ascontiguousarray(tri.mean(axis=1))
    order, lo, hi, left, start, count, depth = _build_bvh_kernel(tlo, thi, cen, int(leaf_size))
    return TriangleBvh(order, lo, hi, left, start, count, int(depth), tlo, thi)


def closest_points(vertices: npt.ArrayLike, faces: npt.ArrayLike, points: npt.ArrayLike,
                   bvh: TriangleBvh | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closest point of the mesh surface to each query point (exact; Ericson §5.1.5 per triangle).

    vertices: (n, 3) float64, metres. faces: (m, 3) int vertex indices. points: (q, 3) float64, metres.
    bvh: optional TriangleBvh from build_bvh(vertices, faces), to reuse across queries.
    Returns closest (q, 3) float64 metres, distance (q,) float64 metres and face_index (q,) int64: the face the
    closest point lies on (one of them when several tie). With no faces: nan points, inf distances, index -1.
    """
    v, f = _as_mesh(vertices, faces)
    p = _as_points(points)
    q = len(p)
    closest = np.full((q, 3), np.nan)
    d2 = np.full(q, np.inf)
    face = np.full(q, -1, np.int64)
    if len(f) == 0 or q == 0:
        return closest, d2, face
    bvh = build_bvh(v, f) if bvh is None else bvh
    _kernel.compile()
    run_in_threads(_closest_kernel, q, v, f, bvh.order, bvh.lo, bvh.hi, bvh.left, bvh.start, bvh.count, bvh.depth,
                    p, closest, d2, face)
    return closest, np.sqrt(d2), face


def ray_hits(vertices: npt.ArrayLike, faces: npt.ArrayLike, origins: npt.ArrayLike, directions: npt.ArrayLike,
             t_min: float = 0.0, t_max: float = np.inf,
             bvh: TriangleBvh | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The first face each ray meets (Möller & Trumbore 1997, both sides of a face count).

    vertices: (n, 3) float64, metres. faces: (m, 3) int vertex indices. origins: (q, 3) float64, metres.
    directions: (q, 3) float64, any length; the hit point is origin + t * direction, so t is in units of the direction's
    length (metres when it is unit). Only hits with t_min <= t <= t_max count (raise t_min a little to leave a surface
    the rays start on). bvh: optional TriangleBvh from build_bvh(vertices, faces).
    Returns t (q,) float64, inf where the ray hits nothing, and face_index (q,) int64, -1 where it hits nothing.
    """
    v, f = _as_mesh(vertices, faces)
    o = _as_points(origins, "origins")
    d = _as_points(directions, "directions")
    if o.shape != d.shape:
        raise MimeticError(f"origins {o.shape} and directions {d.shape} differ in shape")
    q = len(o)
    t = np.full(q, np.inf)
    face = np.full(q, -1, np.int64)
    if len(f) == 0 or q == 0:
        return t, face
    bvh = build_bvh(v, f) if bvh is None else bvh
    _kernel.compile()
    run_in_threads(_ray_kernel, q, v, f, bvh.order, bvh.lo, bvh.hi, bvh.left, bvh.start, bvh.count, bvh.depth,
                    o, d, float(t_min), float(t_max), t, face)
    return t, face


def winding_boundaries(vertices: npt.ArrayLike, faces: npt.ArrayLike, bvh: TriangleBvh) -> _Boundaries:
    """The boundary fans that stand for every BVH node's faces in winding_numbers, for a mesh asked many times (the
    fans depend on the mesh only, and cost about as much as a few thousand queries). Pass as boundaries=."""
    v, f = _as_mesh(vertices, faces)
    _kernel.compile()
    return _node_boundaries(v, f, bvh.order, bvh.left, bvh.start, bvh.count)


def winding_numbers(vertices: npt.ArrayLike, faces: npt.ArrayLike, points: npt.ArrayLike,
                    bvh: TriangleBvh | None = None, boundaries: _Boundaries | None = None) -> np.ndarray:
    """Generalized winding number of the mesh at each point (Jacobson et al. 2013): the signed solid angle of all
    faces (Van Oosterom & Strackee 1983) over 4π.

    ~1 inside and ~0 outside a closed mesh whose faces are counter-clockwise seen from outside, 0.5 on its surface;
    for an open mesh it varies smoothly across the holes (cap them with cap_boundary_loops for a sharp inside test).
    Exact, not a far-field approximation: a subtree whose box excludes the point is replaced by the fan over its
    boundary, which subtends exactly the same solid angle.
    vertices: (n, 3) float64, metres. faces: (m, 3) int vertex indices. points: (q, 3) float64, metres.
    bvh: optional TriangleBvh from build_bvh(vertices, faces); boundaries: optional winding_boundaries() of it.
    Returns (q,) float64, dimensionless.
    """
    v, f = _as_mesh(vertices, faces)
    p = _as_points(points)
    out = np.zeros(len(p))
    if len(f) == 0 or len(p) == 0:
        return out
    if bvh is None:
        bvh, boundaries = build_bvh(v, f), None
    _kernel.compile()
    if boundaries is None:
        boundaries = _node_boundaries(v, f, bvh.order, bvh.left, bvh.start, bvh.count)
    bstart, bcount, bedges, bcentre = boundaries
    run_in_threads(_winding_kernel, len(p), v, f, bvh.order, bvh.lo, bvh.hi, bvh.left, bvh.start, bvh.count,
                    bvh.depth, bstart, bcount, bedges, bcentre, p, out)
    return out


def cap_boundary_loops(vertices: npt.ArrayLike, faces: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Close every hole of the mesh with a fan of triangles around a new vertex at the hole's centroid.

    The caps reuse each boundary edge in the opposite direction, so they are oriented consistently with the mesh
    (outward when the mesh is counter-clockwise seen from outside). vertices: (n, 3) float64, metres.
    faces: (m, 3) int vertex indices. Returns new arrays vertices2 (n + h, 3) float64 and faces2 (m + e, 3) with the
    dtype of faces: the input rows first, then one vertex per hole (h holes) and one face per boundary edge (e edges).
    Raises MimeticError when the boundary is not a set of simple loops (see mesh.boundary_loops).
    """
    v = np.array(vertices, dtype=np.float64)
    f = np.asarray(faces)
    loops = boundary_loops(f) if len(f) else []
    new_vertices, new_faces = [v], [f]
    n = len(v)
    for loop in loops:
        centre = n
        n += 1
        new_vertices.append(v[loop].mean(axis=0)[None])
        nxt = np.roll(loop, -1)
        # The mesh runs the boundary a -> b; the cap must run it b -> a.
        new_faces.append(np.stack([nxt, loop, np.full(len(loop), centre)], axis=1).astype(f.dtype))
    return np.concatenate(new_vertices), np.concatenate(new_faces).astype(f.dtype, copy=False)
