"""Decimation of a scanned surface by edge collapse on quadrics, with a guaranteed distance bound (paper §3.1: "a
decimated version with a few thousand triangles ... 1–2 mm distance error from the point of the original mesh to the
surface of the new mesh", triangles of similar size, detail kept at the eyes and mouth).

The collapse order is Garland & Heckbert 1997 ("Surface simplification using quadric error metrics"): each vertex
carries the area-weighted sum of the squared-distance quadrics of its faces' planes, an edge's cost is the smallest
value of the summed quadric of its ends (3x3 solve, endpoints or midpoint when it is ill-conditioned), and the
cheapest edge goes first - exactly for the last collapses (a heap), in sweeps for the bulk of them: each sweep
collapses, in memory order, the edges under a threshold (a low quantile of the live edges' costs), at most one
collapse around a vertex per sweep, the way Forstmann's "Fast Quadric Mesh Simplification" orders its collapses;
memory order keeps a scan's neighbourhoods in the cache, where cheapest-first jumps across the mesh every time.
Open boundaries (neck cut, mouth slit, eye openings) get constraint quadrics (planes through each boundary edge
perpendicular to its face, G&H §6.1), boundary vertices only slide along their boundary, and an interior vertex
collapsing onto a boundary goes to the boundary vertex. With a count and no bound, a bound still steers: it starts
low and loosens by a few percent whenever nothing fits under it, so the collapses that would leave the largest
distance (a thin fold or pocket, cheap to the quadrics for its small area) wait until nothing else is left.

A collapse is refused when it would flip or fold a face (normal change over a limit), make a triangle sharper than an
angle floor (unless a face around the edge is that sharp already: a scan's slivers must not freeze their
neighbourhood; nor when the edge is far shorter than those around it, a knot of small faces left among large ones),
make an edge longer than a cap, break the link condition (Dey et al. 1999: the result stays a
2-manifold) or, with a distance bound, move the surface away from the original by more than the bound. The bound is
tracked on points of the original surface (its vertices plus coarse area samples), each assigned to the current face
nearest to it: a collapse re-measures the points of the faces it changes against the new local faces only, which
over-estimates the true distance (the nearest face could be elsewhere), so the check errs on the safe side. After the
collapses, edge flips that raise the minimum angle run under the same checks. Then a fitting step (Hoppe et al. 1993,
"Mesh optimization", the E_dist term) moves the vertices toward the original: points of the original (vertices plus
the coarse samples) are projected onto their nearest current faces and each vertex goes to the least-squares position
of the points on its faces, with a tangential spring toward its neighbours' centroid that keeps the solve well posed
and evens the triangles; a move passes the same fold, floor and bound checks, and the flips run once more. The result
is then verified on dense area-uniform samples (core.geometry.surface_error), and rerun, tracking the dense points
too, when one between the tracked ones is found beyond the bound.
"""

import math
import time
from typing import Any, NamedTuple

import numpy as np

from ..errors import MimeticError
from ..jit import LazyKernels
from .mesh_quality import quality_report
from .proximity import closest_points
from .surface_error import distance_to_surface, sample_surface

# The internal bound is this fraction of the asked one, leaving room for the dense verification samples that lie
# between the tracked ones.
_BOUND_MARGIN = 0.92
# Tracked area samples per mm^2 on top of the original vertices: the vertices of a scan are already
# far denser than the decimated mesh, the samples (1.4 mm apart) cover long thin triangles of the original.
_TRACK_PER_MM2 = 0.5
# Each rerun also lowers the internal bound by this factor.
_RETRY_TIGHTEN = 0.95
# Original faces with a verification sample beyond this fraction of the bound are sampled again at this density
# (0.25 mm apart), to catch the peaks of the distance between the samples.
_HOT_FRACTION = 0.8
_HOT_PER_MM2 = 16.0
# Verification failures are rerun at most this many times: tracking the verification points beyond these fractions
# of the bound, then (the last one, rarely needed) every verification point.
_MAX_RETRIES = 3
_NEAR_FRACTIONS = (0.8, 0.6)
# Boundary constraint planes weigh this much per squared metre of boundary edge (G&H §6.1 use a large penalty; the
# plane quadrics weigh their face's area, so this keeps boundaries about ten times stiffer than the surface).
_BOUNDARY_WEIGHT = 10.0
# An optimal position farther than this many edge lengths from the edge's midpoint is an ill-conditioned solve.
_MAX_JUMP = 1.5
# Faces around one vertex the kernels handle; a vertex with more neighbours is left alone.
_RING = 256
# The sweeps (_collapse_kernel's phase 0) run while more faces remain than this many times the target (or this
# fraction of the input without one); each sweep's threshold is this quantile of the live edges' costs, estimated on
# this many of them (a stride over all the slots, but never fewer than the second count of live ones), and rises at
# least this much after a sweep that collapsed fewer than this fraction of the live faces.
_SWEEP_UNTIL = 4.0
_SWEEP_UNTIL_FRACTION = 0.05
_SWEEP_FRACTION = 0.1
_SWEEP_SAMPLE = 4096
_SWEEP_SAMPLE_MIN = 128
_SWEEP_RISE = 1.5
_SWEEP_STALL = 0.02
# An edge shorter than this fraction of the longest edge of the faces around its ends passes the angle floor.
_KNOT = 0.2
# A flip must raise the smaller minimum angle of its two faces by this much (radians), so flips do not oscillate.
_FLIP_GAIN = math.radians(0.5)
# Flips keep the surface nearly where it was: the two faces' normals differ by at most this (degrees) before a flip,
# on top of the normal-change limit (without a distance bound this is what keeps flips from cutting corners).
_FLIP_DIHEDRAL_DEG = 20.0
_FLIP_PASSES = 4
# The fitting step (Hoppe et al. 1993): projection / least-squares rounds, and the tangential spring's strength
# against the data term (relative: 1 puts a vertex halfway between its data optimum and its neighbours' centroid).
_FIT_ITERATIONS = 4
_FIT_POINTS_PER_FACE = 1000
# Steering a count without a bound (decimate's steer): the bound starts at this fraction of the edge of an even
# mesh at the target count and grows by this factor whenever no collapse fits under it; it is kept on this many
# points per target face, or one per this many input faces, or as many as this work (points times collapses) allows,
# whichever is most.
_STEER_START = 0.03
_STEER_EDGE_CAP = 3.0
_STEER_RELAX = 1.1
_STEER_POINTS_PER_FACE = 10
_STEER_INPUT_FACES = 250
_STEER_WORK = 3e9
# Steps of the walk that finds a point's nearest face again between fitting rounds.
_WALK_STEPS = 3
_FIT_SPRING = 0.03
# Relative area below which a triangle counts as degenerate (against the squared mean edge length).
_DEGENERATE = 1e-10

_STOPPED = ("triangles", "max_error", "no_valid_collapse")


class Decimation(NamedTuple):
    """A decimated mesh: vertices (k, 3) float64 metres, faces (t, 3) int32 (counter-clockwise as the input), and
    report, a dict of what was done (counts, errors in mm, quality, seconds, why it stopped)."""

    vertices: np.ndarray
    faces: np.ndarray
    report: dict[str, Any]


# --------------------------------------------------------------------------------------------------------------------
# Numba kernels (core.jit). The small vector helpers are repeated here rather than imported: numba's disk cache only
# notices edits to the kernel's own file.

_kernel = LazyKernels(globals())


@_kernel
def _pt(x, i):
    return (x[i, 0], x[i, 1], x[i, 2])


@_kernel
def _minus(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@_kernel
def _inner(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@_kernel
def _outer(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@_kernel
def _segment_d2(p, a, b):
    ab = _minus(b, a)
    ap = _minus(p, a)
    den = _inner(ab, ab)
    t = 0.0 if den <= 0.0 else min(max(_inner(ap, ab) / den, 0.0), 1.0)
    d = (ap[0] - t * ab[0], ap[1] - t * ab[1], ap[2] - t * ab[2])
    return _inner(d, d)


@_kernel
def _triangle_d2(p, a, b, c):
    """Squared distance from p to triangle abc: to its plane when p projects inside, else to its nearest side."""
    e0 = _minus(b, a)
    e1 = _minus(c, a)
    n = _outer(e0, e1)
    nn = _inner(n, n)
    w = _minus(p, a)
    if nn > 0.0:
        # Barycentric coordinates of the projection from the areas it spans with each side (s along e0, t along e1).
        s = _inner(_outer(w, e1), n) / nn
        t = _inner(_outer(e0, w), n) / nn
        if s >= 0.0 and t >= 0.0 and s + t <= 1.0:
            h = _inner(w, n)
            return h * h / nn
    return min(_segment_d2(p, a, b), min(_segment_d2(p, b, c), _segment_d2(p, c, a)))


@_kernel
def _min_angle(a, b, c):
    """The smallest interior angle of triangle abc, radians: the one opposite its shortest side."""
    la = _inner(_minus(c, b), _minus(c, b))
    lb = _inner(_minus(a, c), _minus(a, c))
    lc = _inner(_minus(b, a), _minus(b, a))
    if la <= lb and la <= lc:
        u, v = _minus(b, a), _minus(c, a)
    elif lb <= lc:
        u, v = _minus(c, b), _minus(a, b)
    else:
        u, v = _minus(a, c), _minus(b, c)
    x = _outer(u, v)
    return math.atan2(math.sqrt(_inner(x, x)), _inner(u, v))


@_kernel
def _face_change_ok(o0, o1, o2, q0, q1, q2, cos_limit, min_angle, sharp_ok):
    """Whether triangle o0 o1 o2 may become q0 q1 q2: not degenerate, not turned past the normal limit (nor
    flipped), and not sharper than the floor min_angle unless no sharper than sharp_ok (radians)."""
    no = _outer(_minus(o1, o0), _minus(o2, o0))
    e1 = _minus(q1, q0)
    e2 = _minus(q2, q0)
    nn = _outer(e1, e2)
    lo = math.sqrt(_inner(no, no))
    ln = math.sqrt(_inner(nn, nn))
    if ln <= 1e-12 * (_inner(e1, e1) + _inner(e2, e2)):
        return False
    if lo > 0.0:
        cosn = _inner(no, nn) / (lo * ln)
        if cosn < cos_limit or cosn <= 0.0:
            return False
    if min_angle > 0.0:
        ang = _min_angle(q0, q1, q2)
        if ang < min_angle and ang < sharp_ok:
            return False
    return True


@_kernel
def _min_sin2(a, b, c):
    """The squared sine of the smallest interior angle of triangle abc (the one opposite its shortest side, at most
    60 degrees, where the sine grows with the angle): no trigonometry, no square root."""
    la = _inner(_minus(c, b), _minus(c, b))
    lb = _inner(_minus(a, c), _minus(a, c))
    lc = _inner(_minus(b, a), _minus(b, a))
    if la <= lb and la <= lc:
        u, v, lu, lv = _minus(b, a), _minus(c, a), lc, lb
    elif lb <= lc:
        u, v, lu, lv = _minus(c, b), _minus(a, b), la, lc
    else:
        u, v, lu, lv = _minus(a, c), _minus(b, c), lb, la
    den = lu * lv
    if den <= 0.0:
        return 0.0
    x = _outer(u, v)
    return _inner(x, x) / den


@_kernel
def _face_change(o0, o1, o2, q0, q1, q2, cos_limit, measure):
    """Triangle o0 o1 o2 becoming q0 q1 q2: -1 when the new one is degenerate or turned past the normal limit (or
    flipped), else its smallest angle's squared sine (_min_sin2) when measure, 1 otherwise."""
    no = _outer(_minus(o1, o0), _minus(o2, o0))
    e1 = _minus(q1, q0)
    e2 = _minus(q2, q0)
    nn = _outer(e1, e2)
    lo2 = _inner(no, no)
    ln2 = _inner(nn, nn)
    s = _inner(e1, e1) + _inner(e2, e2)
    if ln2 <= 1e-24 * s * s:
        return -1.0
    if lo2 > 0.0:
        dot = _inner(no, nn)
        # cos = dot / (|no| |nn|) against the limit, squared to leave out the roots (dot > 0 first: not flipped).
        if dot <= 0.0:
            return -1.0
        if cos_limit > 0.0 and dot * dot < cos_limit * cos_limit * lo2 * ln2:
            return -1.0
    return _min_sin2(q0, q1, q2) if measure else 1.0


@_kernel
def _longest_at(p, q0, q1, q2):
    """The squared length of the longest edge at the moved vertex p of triangle q0 q1 q2 (one of them is p; only
    its edges change length, and p - p counts zero)."""
    d0, d1, d2 = _minus(q0, p), _minus(q1, p), _minus(q2, p)
    return max(_inner(d0, d0), max(_inner(d1, d1), _inner(d2, d2)))


@_kernel
def _quadric_value(q, x):
    """x^T A x + 2 b.x + c for the quadric q = (A00 A01 A02 b0 A11 A12 b1 A22 b2 c)."""
    return (q[0] * x[0] * x[0] + 2.0 * q[1] * x[0] * x[1] + 2.0 * q[2] * x[0] * x[2] + 2.0 * q[3] * x[0]
            + q[4] * x[1] * x[1] + 2.0 * q[5] * x[1] * x[2] + 2.0 * q[6] * x[1]
            + q[7] * x[2] * x[2] + 2.0 * q[8] * x[2] + q[9])


@_kernel
def _add_plane(Q, v, n, d, w):
    """Add w times the squared distance to the plane n.x + d = 0 (n unit) to vertex v's quadric."""
    Q[v, 0] += w * n[0] * n[0]
    Q[v, 1] += w * n[0] * n[1]
    Q[v, 2] += w * n[0] * n[2]
    Q[v, 3] += w * n[0] * d
    Q[v, 4] += w * n[1] * n[1]
    Q[v, 5] += w * n[1] * n[2]
    Q[v, 6] += w * n[1] * d
    Q[v, 7] += w * n[2] * n[2]
    Q[v, 8] += w * n[2] * d
    Q[v, 9] += w * d * d


@_kernel
def _initial_quadrics(V, F, boundary_weight):
    """Per-vertex quadrics (n, 10), boundary flags (n,) and the corner lists (head (n,), next (3m,)) of the mesh."""
    n = V.shape[0]
    m = F.shape[0]
    Q = np.zeros((n, 10))
    vhead = np.full(n, -1, np.int64)
    cnext = np.full(3 * m, -1, np.int64)
    for f in range(m):
        for k in range(3):
            c = 3 * f + k
            v = F[f, k]
            cnext[c] = vhead[v]
            vhead[v] = c
    normals = np.zeros((m, 3))
    for f in range(m):
        a, b, c = _pt(V, F[f, 0]), _pt(V, F[f, 1]), _pt(V, F[f, 2])
        x = _outer(_minus(b, a), _minus(c, a))
        ln = math.sqrt(_inner(x, x))
        if ln <= 0.0:
            continue
        nu = (x[0] / ln, x[1] / ln, x[2] / ln)
        normals[f, 0], normals[f, 1], normals[f, 2] = nu
        d = -_inner(nu, a)
        for k in range(3):
            _add_plane(Q, F[f, k], nu, d, 0.5 * ln)
    # Boundary edges: a directed edge whose reverse no face uses. Found per vertex from its corner list.
    bnd = np.zeros(n, np.bool_)
    for f in range(m):
        for k in range(3):
            i = F[f, k]
            j = F[f, (k + 1) % 3]
            twin = False
            c = vhead[j]
            while c >= 0:
                g = c // 3
                if F[g, (c % 3 + 1) % 3] == i:
                    twin = True
                    break
                c = cnext[c]
            if twin:
                continue
            bnd[i] = True
            bnd[j] = True
            e = _minus(_pt(V, j), _pt(V, i))
            nf = (normals[f, 0], normals[f, 1], normals[f, 2])
            x = _outer(e, nf)
            ln = math.sqrt(_inner(x, x))
            if ln <= 0.0:
                continue
            nu = (x[0] / ln, x[1] / ln, x[2] / ln)
            d = -_inner(nu, _pt(V, i))
            w = boundary_weight * _inner(e, e)
            _add_plane(Q, i, nu, d, w)
            _add_plane(Q, j, nu, d, w)
    return Q, bnd, vhead, cnext


@_kernel
def _ring(u, vhead, cnext, fdead, out):
    """The live faces around vertex u into out (when it has room); unlinks dead faces' corners. Returns the count."""
    n = 0
    prev = -1
    c = vhead[u]
    while c >= 0:
        nxt = cnext[c]
        if fdead[c // 3]:
            if prev < 0:
                vhead[u] = nxt
            else:
                cnext[prev] = nxt
        else:
            if n < out.shape[0]:
                out[n] = c // 3
            n += 1
            prev = c
        c = nxt
    return n


@_kernel
def _neighbours(u, faces, nf, F, out, shared):
    """The distinct vertices next to u over faces[:nf] into out, and in shared how many of those faces each is on.
    Returns the count (-1 when out is too small)."""
    k = 0
    for i in range(nf):
        f = faces[i]
        for s in range(3):
            w = F[f, s]
            if w == u:
                continue
            found = -1
            for j in range(k):
                if out[j] == w:
                    found = j
                    break
            if found >= 0:
                shared[found] += 1
            else:
                if k >= out.shape[0]:
                    return -1
                out[k] = w
                shared[k] = 1
                k += 1
    return k


@_kernel
def _target(a, b, V, Q, bnd, boundary_edge, weight):
    """Where edge ab collapses to and what it costs (weighted quadric error); cost inf when it must not collapse."""
    q = (Q[a, 0] + Q[b, 0], Q[a, 1] + Q[b, 1], Q[a, 2] + Q[b, 2], Q[a, 3] + Q[b, 3], Q[a, 4] + Q[b, 4],
         Q[a, 5] + Q[b, 5], Q[a, 6] + Q[b, 6], Q[a, 7] + Q[b, 7], Q[a, 8] + Q[b, 8], Q[a, 9] + Q[b, 9])
    pa = _pt(V, a)
    pb = _pt(V, b)
    mid = (0.5 * (pa[0] + pb[0]), 0.5 * (pa[1] + pb[1]), 0.5 * (pa[2] + pb[2]))
    e = _minus(pb, pa)
    if bnd[a] and bnd[b]:
        if not boundary_edge:
            return np.inf, mid
        # Along the boundary edge only: minimise the quadric on the segment a + t e, t in [0, 1].
        ae0 = q[0] * e[0] + q[1] * e[1] + q[2] * e[2]
        ae1 = q[1] * e[0] + q[4] * e[1] + q[5] * e[2]
        ae2 = q[2] * e[0] + q[5] * e[1] + q[7] * e[2]
        den = ae0 * e[0] + ae1 * e[1] + ae2 * e[2]
        slope = (ae0 * pa[0] + ae1 * pa[1] + ae2 * pa[2]) + (q[3] * e[0] + q[6] * e[1] + q[8] * e[2])
        t = 0.5 if den <= 1e-300 else min(max(-slope / den, 0.0), 1.0)
        p = (pa[0] + t * e[0], pa[1] + t * e[1], pa[2] + t * e[2])
        return weight * max(_quadric_value(q, p), 0.0), p
    if bnd[a]:
        return weight * max(_quadric_value(q, pa), 0.0), pa
    if bnd[b]:
        return weight * max(_quadric_value(q, pb), 0.0), pb
    # Optimal point: A x = -b by the adjugate, when A is well conditioned against its own scale.
    a00, a01, a02, a11, a12, a22 = q[0], q[1], q[2], q[4], q[5], q[7]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    tr = a00 + a11 + a22
    if tr > 0.0 and abs(det) > 1e-9 * tr * tr * tr:
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        r0, r1, r2 = -q[3], -q[6], -q[8]
        p = ((c00 * r0 + c01 * r1 + c02 * r2) / det, (c01 * r0 + c11 * r1 + c12 * r2) / det,
             (c02 * r0 + c12 * r1 + c22 * r2) / det)
        dm = _minus(p, mid)
        if _inner(dm, dm) <= _MAX_JUMP * _MAX_JUMP * _inner(e, e):
            return weight * max(_quadric_value(q, p), 0.0), p
    best = _quadric_value(q, mid)
    p = mid
    ca = _quadric_value(q, pa)
    if ca < best:
        best, p = ca, pa
    cb = _quadric_value(q, pb)
    if cb < best:
        best, p = cb, pb
    return weight * max(best, 0.0), p


@_kernel
def _heap_push(H, size, key, payload):
    """Push onto a 4-ary min-heap of rows (key, payload) in H (cap, 2) int64, growing it when full; returns (H,
    size). Four children share a cache line, so a sift touches about one line per level."""
    if size >= H.shape[0]:
        grown = np.empty((2 * H.shape[0] + 16, 2), np.int64)
        grown[:size] = H[:size]
        H = grown
    i = size
    while i > 0:
        parent = (i - 1) >> 2
        if H[parent, 0] <= key:
            break
        H[i, 0] = H[parent, 0]
        H[i, 1] = H[parent, 1]
        i = parent
    H[i, 0] = key
    H[i, 1] = payload
    return H, size + 1


@_kernel
def _heap_pop(H, size):
    """Remove the top row of the heap (read it before); returns the new size."""
    size -= 1
    if size == 0:
        return 0
    key = H[size, 0]
    payload = H[size, 1]
    i = 0
    while True:
        first = 4 * i + 1
        if first >= size:
            break
        child = first
        last = min(first + 4, size)
        for c in range(first + 1, last):
            if H[c, 0] < H[child, 0]:
                child = c
        if H[child, 0] >= key:
            break
        H[i, 0] = H[child, 0]
        H[i, 1] = H[child, 1]
        i = child
    H[i, 0] = key
    H[i, 1] = payload
    return size


@_kernel
def _pack(a, b, stamp):
    """An edge and the sum of its ends' stamps in one int64 (26 + 26 + 11 bits): a stamp that wrapped around can
    only let a stale entry through, and every popped entry is checked again from scratch."""
    return a | (b << 26) | ((stamp & 2047) << 52)


@_kernel
def _push_ring(u, V, Q, bnd, W, F, vhead, cnext, fdead, stamp, H, size, kbuf, kbits, rf, nb, sh):
    """Push every edge around u with its current cost (its float64 bits as the key: for costs >= 0 they sort as the
    numbers do)."""
    nf = _ring(u, vhead, cnext, fdead, rf)
    if nf > rf.shape[0]:
        return H, size
    k = _neighbours(u, rf, nf, F, nb, sh)
    for i in range(k):
        w = nb[i]
        cost, _ = _target(u, w, V, Q, bnd, sh[i] == 1, max(W[u], W[w]))
        if cost < np.inf:
            kbuf[0] = cost
            H, size = _heap_push(H, size, kbits[0], _pack(u, w, stamp[u] + stamp[w]))
    return H, size


@_kernel
def _points_fit(old, nold, nnew, nv, V, p, a, P, phead, pnext, bound2, scratch, best, bestd, moves, keep, pbound,
                fgrow):
    """Whether every tracked point on faces old[:nold] (P (q, 4): position and weight; a point's bound is the bound
    over its weight) is within its bound of one of the faces nv[:nnew] (vertex triples, with vertex a at p); fills
    scratch with those points, best with each one's new face (its slot) and bestd with the squared distance to it
    (or a bound on it). A point whose own bound (pbound + fgrow of its face) plus its face's move moves[i] stays
    within its bound is not measured: it goes to slot keep[i] (its face, or the one its face shrinks onto) with that
    sum; moves[i] = inf measures them all. Returns the number of points, or -1 when one is too far."""
    k = 0
    guess = 0
    quick2 = 0.25 * bound2
    bound = math.sqrt(bound2)
    for i in range(nold):
        j = phead[old[i]]
        base = fgrow[old[i]] + moves[i]
        while j >= 0:
            bj = pbound[j] + base
            # A weighted point (P[j, 3] > 1, decimate's weights) must stay that many times nearer.
            wj = P[j, 3]
            if bj * wj <= bound:
                scratch[k] = j
                best[k] = keep[i]
                bestd[k] = bj * bj
                k += 1
                j = pnext[j]
                continue
            x = _pt(P, j)
            # Neighbouring points of a list usually share a face: try the last one's first, and keep it when it is
            # well inside the bound (any face within the bound keeps the guarantee; the nearest is only tidier).
            c0 = nv[guess, 0]
            c1 = nv[guess, 1]
            c2 = nv[guess, 2]
            d2 = _triangle_d2(x, p if c0 == a else _pt(V, c0), p if c1 == a else _pt(V, c1),
                              p if c2 == a else _pt(V, c2))
            if d2 * wj * wj <= quick2:
                scratch[k] = j
                best[k] = guess
                bestd[k] = d2
                k += 1
                j = pnext[j]
                continue
            dmin = np.inf
            bi = 0
            for t in range(nnew):
                c0 = nv[t, 0]
                c1 = nv[t, 1]
                c2 = nv[t, 2]
                q0 = p if c0 == a else _pt(V, c0)
                q1 = p if c1 == a else _pt(V, c1)
                q2 = p if c2 == a else _pt(V, c2)
                d2 = _triangle_d2(x, q0, q1, q2)
                if d2 < dmin:
                    dmin = d2
                    bi = t
            if dmin * wj * wj > bound2:
                return -1
            scratch[k] = j
            best[k] = bi
            bestd[k] = dmin
            guess = bi
            k += 1
            j = pnext[j]
    return k


@_kernel
def _reassign(measured, nmeasured, newf, npts, scratch, best, bestd, phead, ptail, pnext, emax, pbound, fgrow):
    """Move the points _points_fit measured (those of faces measured[:nmeasured]) onto their new faces
    (newf[best]); the measured faces start from an empty list, and a face's emax grows to its points' distances.
    A point's bound is pbound + fgrow of its face: the measured faces start again from fgrow 0."""
    for i in range(nmeasured):
        f = measured[i]
        phead[f] = -1
        ptail[f] = -1
        emax[f] = 0.0
        fgrow[f] = 0.0
    for i in range(npts):
        j = scratch[i]
        f = newf[best[i]]
        pnext[j] = phead[f]
        if phead[f] < 0:
            ptail[f] = j
        phead[f] = j
        d = math.sqrt(bestd[i])
        pbound[j] = d - fgrow[f]
        emax[f] = max(emax[f], d)


@_kernel
def _edge_cost(i, j, V, Q, bnd, W, F, vhead, cnext, fdead):
    """The collapse cost of the edge from i to j of a live face (inf when it must not collapse); a boundary edge when
    no live face has the reverse edge j -> i (only looked for when both ends are on a boundary)."""
    boundary_edge = False
    if bnd[i] and bnd[j]:
        boundary_edge = True
        c = vhead[j]
        while c >= 0:
            g = c // 3
            if not fdead[g] and F[g, (c % 3 + 1) % 3] == i and F[g, c % 3] == j:
                boundary_edge = False
                break
            c = cnext[c]
    cost, _ = _target(i, j, V, Q, bnd, boundary_edge, max(W[i], W[j]))
    return cost


@_kernel
def _collapse_kernel(V, F, W, target_faces, bound2, max_edge2, min_angle, cos_limit, P, pface, boundary_weight,
                     sweep_faces, sweep_fraction, relax, bound_cap):
    """Collapse edges cheapest first until target_faces remain or none is allowed. Moves V and rewrites F in place.
    relax > 1: when no collapse is left within the bound, multiply the bound by relax (up to bound_cap, metres) and
    go on (the bound then steers the collapses toward the smallest largest error that reaches the target; only the
    cap is guaranteed).
    Returns (fdead (m,), vdead (n,), live faces, stop code (index in _STOPPED), phead, ptail, pnext, emax, bound
    rejections, the bound in the end (metres))."""
    n = V.shape[0]
    m = F.shape[0]
    Q, bnd, vhead, cnext = _initial_quadrics(V, F, boundary_weight)
    fdead = np.zeros(m, np.bool_)
    vdead = np.zeros(n, np.bool_)
    stamp = np.zeros(n, np.int64)
    dirty = np.zeros(n, np.bool_)
    npts = P.shape[0]
    phead = np.full(m, -1, np.int64)
    ptail = np.full(m, -1, np.int64)
    pnext = np.full(npts, -1, np.int64)
    for j in range(npts):
        f = pface[j]
        pnext[j] = phead[f]
        if phead[f] < 0:
            ptail[f] = j
        phead[f] = j
    # emax[f]: an upper bound on the distance from each point assigned to face f to the current surface.
    emax = np.zeros(m)
    # pbound[j] + fgrow[f]: an upper bound on the distance from point j to its face f (fgrow[f] sums the moves of f
    # since its points were last measured), so a face's points near the bound are measured and the rest are not.
    pbound = np.zeros(npts)
    fgrow = np.zeros(m)
    # The largest point weight (P[:, 3]): a face whose stored bound times it stays within the bound needs no look.
    pmax = 1.0
    for j in range(npts):
        pmax = max(pmax, P[j, 3])
    bound = math.sqrt(bound2) if bound2 >= 0.0 else np.inf
    relaxed_at = 0
    scratch = np.empty(npts, np.int64)
    best = np.empty(npts, np.int64)
    bestd = np.empty(npts)
    track = npts > 0 and bound2 >= 0.0
    # The angle floor as the squared sine of the smallest angle (_min_sin2).
    floor2 = math.sin(min_angle) ** 2 if min_angle > 0.0 else -1.0
    ra = np.empty(_RING, np.int64)
    rb = np.empty(_RING, np.int64)
    na = np.empty(2 * _RING, np.int64)
    sa = np.empty(2 * _RING, np.int64)
    nbv = np.empty(2 * _RING, np.int64)
    sb = np.empty(2 * _RING, np.int64)
    old = np.empty(2 * _RING, np.int64)
    exactf = np.empty(2 * _RING, np.int64)
    emoves = np.empty(2 * _RING)
    ekeep = np.empty(2 * _RING, np.int64)
    newf = np.empty(2 * _RING, np.int64)
    nv = np.empty((2 * _RING, 3), np.int64)
    cap = 4 * m + 16
    H = np.empty((cap, 2), np.int64)
    kbuf = np.empty(1)
    kbits = kbuf.view(np.int64)
    size = 0
    live = m
    stop = 2
    bound_rejections = 0
    # Phase 0, the sweeps: while more than sweep_faces remain, the edges cheaper than a threshold collapse in memory
    # order (a scan's neighbours are near each other in memory, so this runs from the cache, where the cheapest-first
    # order of the heap jumps across the whole mesh for every collapse), at most one collapse around a vertex per
    # sweep; the threshold is the sweep_fraction quantile of the live edges' costs, so each sweep takes the cheapest
    # part of what is left. The last collapses, where the order matters most, go cheapest first off the heap.
    # ecost[f, k]: the cost of face f's edge (F[f, k], F[f, k + 1]).
    phase = 0 if live > sweep_faces else 1
    ecost = np.empty((m if phase == 0 else 0, 3))
    mark = np.zeros(n if phase == 0 else 0, np.int64)
    sample = np.empty(2 * _SWEEP_SAMPLE)
    if phase == 0:
        for f in range(m):
            for k in range(3):
                i = F[f, k]
                j = F[f, (k + 1) % 3]
                ecost[f, k] = _edge_cost(i, j, V, Q, bnd, W, F, vhead, cnext, fdead)
    sweep = 0
    cursor = 3 * m
    tau = -1.0
    tau_finite = -1.0
    made = 1
    heap_built = False
    while True:
        if live <= target_faces:
            stop = 0
            break
        if phase == 0:
            if live <= sweep_faces:
                phase = 1
                continue
            a = -1
            b = -1
            while cursor < 3 * m:
                f = cursor // 3
                k = cursor % 3
                cursor += 1
                if fdead[f] or ecost[f, k] > tau:
                    continue
                i = F[f, k]
                j = F[f, (k + 1) % 3]
                if mark[i] == sweep or mark[j] == sweep:
                    continue
                a = i
                b = j
                break
            if a < 0:
                if made == 0 and sweep > 0:
                    if tau < np.inf:
                        # Nothing under the threshold fits: offer every edge once.
                        tau = np.inf
                        sweep += 1
                        cursor = 0
                        continue
                    if relax > 1.0 and bound_rejections > relaxed_at and bound < bound_cap:
                        # Nothing at all fits under the bound: loosen it (see relax) and sweep on.
                        relaxed_at = bound_rejections
                        bound = min(bound * relax, bound_cap)
                        bound2 = bound * bound
                        tau = tau_finite
                    else:
                        phase = 1                 # the heap takes the rest
                        continue
                # Next sweep: the threshold from a strided sample of the live edges' costs. The stride shortens
                # with the live count to keep at least _SWEEP_SAMPLE_MIN of them: on a large input the live faces
                # are a small fraction of the slots by the last sweeps, and a stride over all of them would sample
                # a handful of edges, or none.
                cnt = 0
                stride = max(1, min((3 * m) // _SWEEP_SAMPLE, (3 * live) // _SWEEP_SAMPLE_MIN))
                for c in range(0, 3 * m, stride):
                    if not fdead[c // 3] and cnt < sample.shape[0]:
                        sample[cnt] = ecost[c // 3, c % 3]
                        cnt += 1
                if cnt == 0:
                    phase = 1
                    continue
                srt = np.sort(sample[:cnt])
                # Never falling; and rising at least geometrically after a sweep that collapsed little: edges the
                # checks refuse stay among the cheapest and would hold the quantile back. (Rising every sweep
                # outruns the quantile on a large mesh, which needs many sweeps: the last ones then collapse in
                # memory order whatever the cost.)
                # (After the sweep that offered every edge, from the last finite threshold; and from a threshold of
                # zero - a piecewise-flat mesh, such as a subdivided one, has many edges that cost nothing - to the
                # next cost in the sample, which no factor reaches.)
                rise = 1.0 if made >= _SWEEP_STALL * live else _SWEEP_RISE
                last = tau if tau < np.inf else tau_finite
                tau = max(srt[min(cnt - 1, int(sweep_fraction * cnt))], rise * last)
                if rise > 1.0:
                    for c in range(cnt):
                        if srt[c] > last:
                            tau = max(tau, srt[c])
                            break
                if tau == np.inf:
                    phase = 1
                    continue
                tau_finite = tau
                sweep += 1
                cursor = 0
                made = 0
                continue
        else:
            if not heap_built:
                heap_built = True
                dirty[:] = False
                for u in range(n):
                    if vdead[u]:
                        continue
                    nf = _ring(u, vhead, cnext, fdead, ra)
                    if nf == 0 or nf > _RING:
                        continue
                    k = _neighbours(u, ra, nf, F, na, sa)
                    for i in range(k):
                        w = na[i]
                        if w < u:
                            continue
                        cost, _ = _target(u, w, V, Q, bnd, sa[i] == 1, max(W[u], W[w]))
                        if cost < np.inf:
                            kbuf[0] = cost
                            H, size = _heap_push(H, size, kbits[0], _pack(u, w, stamp[u] + stamp[w]))
            if size == 0:
                if relax > 1.0 and bound_rejections > relaxed_at and bound < bound_cap:
                    # Stuck at the bound: loosen it and offer every live edge again.
                    relaxed_at = bound_rejections
                    bound = min(bound * relax, bound_cap)
                    bound2 = bound * bound
                    heap_built = False
                    continue
                break
            payload = H[0, 1]
            size = _heap_pop(H, size)
            a = payload & 67108863
            b = (payload >> 26) & 67108863
            if vdead[a] or vdead[b] or (stamp[a] + stamp[b]) & 2047 != payload >> 52:
                continue
        nfa = _ring(a, vhead, cnext, fdead, ra)
        nfb = _ring(b, vhead, cnext, fdead, rb)
        if nfa > _RING or nfb > _RING:
            continue
        ka = _neighbours(a, ra, nfa, F, na, sa)
        kb = _neighbours(b, rb, nfb, F, nbv, sb)
        if ka < 0 or kb < 0:
            continue
        shared_faces = 0
        for i in range(ka):
            if na[i] == b:
                shared_faces = sa[i]
        if shared_faces == 0 or shared_faces > 2:
            continue
        # Link condition: the vertices next to both ends are exactly the far corners of the faces on the edge.
        common = 0
        for i in range(ka):
            for j in range(kb):
                if na[i] == nbv[j] and na[i] != b:
                    common += 1
        if common != shared_faces:
            dirty[a] = True
            dirty[b] = True
            continue
        if live - shared_faces < 2:
            continue
        cost, p = _target(a, b, V, Q, bnd, shared_faces == 1, 1.0)
        if cost == np.inf:
            continue
        # The faces that survive, with b renamed a; each checked for folding, sharpness and long edges.
        nnew = 0
        nold = 0
        ok = True
        sharpest = np.inf
        for side in range(2):
            ring = ra if side == 0 else rb
            cnt = nfa if side == 0 else nfb
            for i in range(cnt):
                f = ring[i]
                has_a = F[f, 0] == a or F[f, 1] == a or F[f, 2] == a
                has_b = F[f, 0] == b or F[f, 1] == b or F[f, 2] == b
                if side == 1 and has_a:
                    continue                      # on the edge: already listed from a's side
                old[nold] = f
                nold += 1
                if has_a and has_b:
                    continue                      # on the edge: it disappears
                for s3 in range(3):
                    nv[nnew, s3] = a if F[f, s3] == b else F[f, s3]
                newf[nnew] = f
                nnew += 1
                q0 = p if nv[nnew - 1, 0] == a else _pt(V, nv[nnew - 1, 0])
                q1 = p if nv[nnew - 1, 1] == a else _pt(V, nv[nnew - 1, 1])
                q2 = p if nv[nnew - 1, 2] == a else _pt(V, nv[nnew - 1, 2])
                o0, o1, o2 = _pt(V, F[f, 0]), _pt(V, F[f, 1]), _pt(V, F[f, 2])
                s2 = _face_change(o0, o1, o2, q0, q1, q2, cos_limit, floor2 > 0.0)
                if s2 < 0.0:
                    ok = False
                    break
                sharpest = min(sharpest, s2)
                if max_edge2 > 0.0 and _longest_at(p, q0, q1, q2) > max_edge2:
                    ok = False
                    break
            if not ok:
                break
        if ok and sharpest < floor2:
            # A triangle sharper than the floor is allowed when the neighbourhood already has one as sharp (a scan's
            # slivers would otherwise block every collapse around them) - the result is never worse than the input.
            worst_old = np.inf
            longest2 = 0.0
            for side in range(2):
                ring = ra if side == 0 else rb
                cnt = nfa if side == 0 else nfb
                for i in range(cnt):
                    f = ring[i]
                    o0, o1, o2 = _pt(V, F[f, 0]), _pt(V, F[f, 1]), _pt(V, F[f, 2])
                    worst_old = min(worst_old, _min_sin2(o0, o1, o2))
                    longest2 = max(longest2, _longest_at(o0, o0, o1, o2), _longest_at(o1, o0, o1, o2))
            # An edge far shorter than the edges around it (a knot of small faces left among large ones, which the
            # zero-cost collapses of a piecewise-flat mesh leave behind) collapses whatever angles it makes: the
            # faces it leaves sharp have short sides that collapse in turn, where the floor would freeze the knot.
            ab = _minus(_pt(V, a), _pt(V, b))
            ok = sharpest >= worst_old or _inner(ab, ab) < _KNOT * _KNOT * longest2
        if ok:
            # No two surviving faces on the same three vertices (a collapsed tetrahedron, a folded-over pair).
            for i in range(nnew):
                for j in range(i + 1, nnew):
                    same = 0
                    for s3 in range(3):
                        x = nv[i, s3]
                        if x == nv[j, 0] or x == nv[j, 1] or x == nv[j, 2]:
                            same += 1
                    if same == 3:
                        ok = False
        if not ok:
            dirty[a] = True
            dirty[b] = True
            continue
        if track:
            # A face that keeps its corners but has one of them moved by d moves no point by more than d, and a face
            # on the edge shrinks onto its far side (p, c), a side of a surviving face; so a face's stored bound plus
            # its move bounds its points' new distances. Only faces where that breaks the bound are measured.
            da = math.sqrt(_inner(_minus(p, _pt(V, a)), _minus(p, _pt(V, a))))
            db = math.sqrt(_inner(_minus(p, _pt(V, b)), _minus(p, _pt(V, b))))
            nexact = 0
            for i in range(nold):
                f = old[i]
                if phead[f] < 0:
                    continue
                ha = F[f, 0] == a or F[f, 1] == a or F[f, 2] == a
                hb = F[f, 0] == b or F[f, 1] == b or F[f, 2] == b
                move = max(da, db) if ha and hb else (da if ha else db)
                if (emax[f] + move) * pmax > bound:
                    # Its points go to the face itself, or (on the edge) to the surviving face on its far side.
                    c = F[f, 0] + F[f, 1] + F[f, 2] - a - b if ha and hb else -1
                    slot = 0
                    for t in range(nnew):
                        if (newf[t] == f) if c < 0 else (nv[t, 0] == c or nv[t, 1] == c or nv[t, 2] == c):
                            slot = t
                            break
                    exactf[nexact] = f
                    emoves[nexact] = move
                    ekeep[nexact] = slot
                    nexact += 1
            npt = 0
            if nexact:
                npt = _points_fit(exactf, nexact, nnew, nv, V, p, a, P, phead, pnext, bound2, scratch, best, bestd,
                                  emoves, ekeep, pbound, fgrow)
                if npt < 0:
                    bound_rejections += 1
                    dirty[a] = True
                    dirty[b] = True
                    continue
            for t in range(nnew):
                f = newf[t]
                ha = F[f, 0] == a or F[f, 1] == a or F[f, 2] == a
                emax[f] += da if ha else db
                fgrow[f] += da if ha else db
            if nexact:
                _reassign(exactf, nexact, newf, npt, scratch, best, bestd, phead, ptail, pnext, emax, pbound, fgrow)
            for i in range(nold):
                f = old[i]
                if phead[f] < 0:
                    continue
                ha = F[f, 0] == a or F[f, 1] == a or F[f, 2] == a
                hb = F[f, 0] == b or F[f, 1] == b or F[f, 2] == b
                if not (ha and hb):
                    continue
                # A face on the edge whose points were not measured: they go to a surviving face on its far side.
                c = F[f, 0] + F[f, 1] + F[f, 2] - a - b
                r = -1
                for t in range(nnew):
                    if nv[t, 0] == c or nv[t, 1] == c or nv[t, 2] == c:
                        r = newf[t]
                        break
                if r < 0:
                    continue                      # cannot happen: the link condition keeps a face on side (p, c)
                # Their bounds are now against r's fgrow.
                shift = fgrow[f] + max(da, db) - fgrow[r]
                j = phead[f]
                while j >= 0:
                    pbound[j] += shift
                    j = pnext[j]
                pnext[ptail[f]] = phead[r]
                if phead[r] < 0:
                    ptail[r] = ptail[f]
                phead[r] = phead[f]
                phead[f] = -1
                ptail[f] = -1
                emax[r] = max(emax[r], emax[f] + max(da, db))
        # Apply: faces on the edge die, b's faces take a, b's corners join a's list.
        for i in range(nfa):
            f = ra[i]
            if F[f, 0] == b or F[f, 1] == b or F[f, 2] == b:
                fdead[f] = True
                live -= 1
        c = vhead[b]
        tail = -1
        while c >= 0:
            F[c // 3, c % 3] = a
            tail = c
            c = cnext[c]
        if tail >= 0:
            cnext[tail] = vhead[a]
            vhead[a] = vhead[b]
        vhead[b] = -1
        vdead[b] = True
        V[a, 0], V[a, 1], V[a, 2] = p
        for k10 in range(10):
            Q[a, k10] += Q[b, k10]
        W[a] = max(W[a], W[b])
        bnd[a] = bnd[a] or bnd[b]
        stamp[a] += 1
        if phase == 0:
            # Only the edges at a changed: those of a's faces are costed again; a waits for the next sweep.
            mark[a] = sweep
            made += 1
            nfa = _ring(a, vhead, cnext, fdead, ra)
            for i in range(min(nfa, _RING)):
                f = ra[i]
                for k in range(3):
                    if F[f, k] == a or F[f, (k + 1) % 3] == a:
                        ecost[f, k] = _edge_cost(F[f, k], F[f, (k + 1) % 3], V, Q, bnd, W, F, vhead, cnext, fdead)
            continue
        H, size = _push_ring(a, V, Q, bnd, W, F, vhead, cnext, fdead, stamp, H, size, kbuf, kbits, ra, na, sa)
        # Edges refused earlier near here may be allowed now that their neighbourhood changed.
        nfa = _ring(a, vhead, cnext, fdead, ra)
        ka = _neighbours(a, ra, min(nfa, _RING), F, nbv, sb)
        for i in range(max(ka, 0)):
            w = nbv[i]
            if dirty[w]:
                dirty[w] = False
                H, size = _push_ring(w, V, Q, bnd, W, F, vhead, cnext, fdead, stamp, H, size, kbuf, kbits, rb, na,
                                     sa)
    if live <= target_faces:
        stop = 0
    elif stop == 2 and bound_rejections > relaxed_at:
        stop = 1                                  # (a steering bound that relaxed since is not what stopped it)
    for f in range(m):
        j = phead[f]
        while j >= 0:
            pbound[j] += fgrow[f]
            j = pnext[j]
    return fdead, vdead, live, stop, phead, ptail, pnext, emax, bound_rejections, bound, pbound


@_kernel
def _point_buffers(npts, bound2):
    """Whether npts tracked points are checked against the bound bound2, and _points_fit's work arrays for them
    (with moves of inf: every point measured)."""
    n = max(npts, 1)
    return (npts > 0 and bound2 >= 0.0, np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n),
            np.full(_RING, np.inf), np.zeros(_RING, np.int64))


@_kernel
def _flip_kernel(V, F, fdead, P, phead, ptail, pnext, emax, pbound, fgrow, bound2, cos_limit, cos_dihedral, passes,
                 gain, max_edge2):
    """Flip interior edges where that raises the smaller minimum angle of the two faces by more than gain, keeping
    normals within the limit and, when bound2 >= 0, every tracked point within the bound. Returns flips done."""
    m = F.shape[0]
    track, scratch, best, bestd, every, keep = _point_buffers(P.shape[0], bound2)
    # Face across each side: rebuilt per pass from a hash of directed edges sorted by their first vertex.
    flips = 0
    old = np.empty(2, np.int64)
    newf = np.empty(2, np.int64)
    nv = np.empty((2, 3), np.int64)
    for _ in range(passes):
        keys = np.empty(3 * m, np.int64)
        n = V.shape[0]
        for f in range(m):
            for k in range(3):
                if fdead[f]:
                    keys[3 * f + k] = -1
                else:
                    keys[3 * f + k] = F[f, k] * n + F[f, (k + 1) % 3]
        order = np.argsort(keys)
        sorted_keys = keys[order]
        done = 0
        for f in range(m):
            if fdead[f]:
                continue
            for k in range(3):
                a = F[f, k]
                b = F[f, (k + 1) % 3]
                c = F[f, (k + 2) % 3]
                if a > b:
                    continue
                want = b * n + a
                pos = np.searchsorted(sorted_keys, want)
                if pos >= 3 * m or sorted_keys[pos] != want:
                    continue
                g = order[pos] // 3
                kg = order[pos] % 3
                if F[g, kg] != b or F[g, (kg + 1) % 3] != a:
                    continue                       # stale entry: g was flipped in this pass
                d = F[g, (kg + 2) % 3]
                if c == d:
                    continue
                # The new edge c-d must not exist already.
                exists = np.searchsorted(sorted_keys, c * n + d)
                if exists < 3 * m and sorted_keys[exists] == c * n + d:
                    continue
                exists = np.searchsorted(sorted_keys, d * n + c)
                if exists < 3 * m and sorted_keys[exists] == d * n + c:
                    continue
                pa, pb, pc, pd = _pt(V, a), _pt(V, b), _pt(V, c), _pt(V, d)
                before = min(_min_angle(pa, pb, pc), _min_angle(pb, pa, pd))
                after = min(_min_angle(pa, pd, pc), _min_angle(pd, pb, pc))
                if max_edge2 > 0.0 and _inner(_minus(pd, pc), _minus(pd, pc)) > max_edge2:
                    continue                      # the new diagonal would break the edge cap
                if after <= before + gain:
                    continue
                n1 = _outer(_minus(pb, pa), _minus(pc, pa))
                n2 = _outer(_minus(pa, pb), _minus(pd, pb))
                m1 = _outer(_minus(pd, pa), _minus(pc, pa))
                m2 = _outer(_minus(pb, pd), _minus(pc, pd))
                l1 = math.sqrt(_inner(n1, n1))
                l2 = math.sqrt(_inner(n2, n2))
                k1 = math.sqrt(_inner(m1, m1))
                k2 = math.sqrt(_inner(m2, m2))
                if l1 <= 0.0 or l2 <= 0.0 or k1 <= 0.0 or k2 <= 0.0:
                    continue
                if _inner(n1, n2) < cos_dihedral * l1 * l2:
                    continue
                if (_inner(n1, m1) < cos_limit * l1 * k1 or _inner(n1, m2) < cos_limit * l1 * k2
                        or _inner(n2, m1) < cos_limit * l2 * k1 or _inner(n2, m2) < cos_limit * l2 * k2):
                    continue
                if _inner(m1, m2) <= 0.0:
                    continue
                old[0] = f
                old[1] = g
                newf[0] = f
                newf[1] = g
                nv[0, 0], nv[0, 1], nv[0, 2] = a, d, c
                nv[1, 0], nv[1, 1], nv[1, 2] = d, b, c
                npt = 0
                if track:
                    npt = _points_fit(old, 2, 2, nv, V, pa, -1, P, phead, pnext, bound2, scratch, best, bestd,
                                      every, keep, pbound, fgrow)
                    if npt < 0:
                        continue
                    _reassign(old, 2, newf, npt, scratch, best, bestd, phead, ptail, pnext, emax, pbound, fgrow)
                F[f, 0], F[f, 1], F[f, 2] = a, d, c
                F[g, 0], F[g, 1], F[g, 2] = d, b, c
                done += 1
                break
        flips += done
        if done == 0:
            break
    return flips


@_kernel
def _fit_sweep(V, F, fixed, vstart, vfaces, pstart, porder, P, B, min_angle, cos_limit, spring, TP, phead, ptail,
               pnext, emax, pbound, fgrow, bound2, max_edge2):
    """One Gauss-Seidel sweep of the fitting step (Hoppe et al. 1993, E_dist with the projections held): each free
    vertex moves to the least-squares position of the fit points P (q, 3) on its faces, each at barycentric B (q, 3)
    of its face (porder[pstart[f]:pstart[f + 1]] lists face f's points), plus a tangential spring of relative
    strength `spring` toward its neighbours' centroid. A move is kept only when no face folds, turns past the
    normal limit or gets sharper than the floor (unless already sharper), and, when bound2 >= 0, every tracked
    point TP of its faces stays within the bound (the lists follow). Returns the vertices moved."""
    nring_max = _RING
    ring = np.empty(nring_max, np.int64)
    nv = np.empty((nring_max, 3), np.int64)
    track, scratch, best, bestd, every, keep = _point_buffers(TP.shape[0], bound2)
    moved = 0
    for v in range(V.shape[0]):
        if fixed[v]:
            continue
        nr = vstart[v + 1] - vstart[v]
        if nr == 0 or nr > nring_max:
            continue
        A = 0.0
        R0 = R1 = R2 = 0.0
        nx = ny = nz = 0.0
        cx = cy = cz = 0.0
        for i in range(nr):
            f = vfaces[vstart[v] + i]
            ring[i] = f
            nv[i, 0], nv[i, 1], nv[i, 2] = F[f, 0], F[f, 1], F[f, 2]
            k = 0 if F[f, 0] == v else (1 if F[f, 1] == v else 2)
            o1 = F[f, (k + 1) % 3]
            o2 = F[f, (k + 2) % 3]
            cx += V[o1, 0] + V[o2, 0]
            cy += V[o1, 1] + V[o2, 1]
            cz += V[o1, 2] + V[o2, 2]
            x = _outer(_minus(_pt(V, o1), _pt(V, v)), _minus(_pt(V, o2), _pt(V, v)))
            nx += x[0]
            ny += x[1]
            nz += x[2]
            for s in range(pstart[f], pstart[f + 1]):
                j = porder[s]
                bk = B[j, k]
                b1 = B[j, (k + 1) % 3]
                b2 = B[j, (k + 2) % 3]
                A += bk * bk
                R0 += bk * (P[j, 0] - b1 * V[o1, 0] - b2 * V[o2, 0])
                R1 += bk * (P[j, 1] - b1 * V[o1, 1] - b2 * V[o2, 1])
                R2 += bk * (P[j, 2] - b1 * V[o1, 2] - b2 * V[o2, 2])
        ln = math.sqrt(nx * nx + ny * ny + nz * nz)
        if A <= 1e-6 or ln <= 0.0:
            continue
        n = (nx / ln, ny / ln, nz / ln)
        cx /= 2 * nr
        cy /= 2 * nr
        cz /= 2 * nr
        # Along the normal the data alone decide; across it the spring keeps the system well posed and the
        # triangles even (a spring along the normal would shrink curved parts).
        o = _pt(V, v)
        dv = (R0 / A - o[0], R1 / A - o[1], R2 / A - o[2])
        dc = (cx - o[0], cy - o[1], cz - o[2])
        hn = _inner(dv, n)
        cn = _inner(dc, n)
        w = 1.0 / (1.0 + spring)
        p = (o[0] + hn * n[0] + w * (dv[0] - hn * n[0]) + (1.0 - w) * (dc[0] - cn * n[0]),
             o[1] + hn * n[1] + w * (dv[1] - hn * n[1]) + (1.0 - w) * (dc[1] - cn * n[1]),
             o[2] + hn * n[2] + w * (dv[2] - hn * n[2]) + (1.0 - w) * (dc[2] - cn * n[2]))
        ok = True
        for i in range(nr):
            f = ring[i]
            q0 = p if nv[i, 0] == v else _pt(V, nv[i, 0])
            q1 = p if nv[i, 1] == v else _pt(V, nv[i, 1])
            q2 = p if nv[i, 2] == v else _pt(V, nv[i, 2])
            o0, o1, o2 = _pt(V, nv[i, 0]), _pt(V, nv[i, 1]), _pt(V, nv[i, 2])
            sharp = _min_angle(o0, o1, o2) if min_angle > 0.0 else 0.0
            if not _face_change_ok(o0, o1, o2, q0, q1, q2, cos_limit, min_angle, sharp):
                ok = False
                break
            if max_edge2 > 0.0 and _longest_at(p, q0, q1, q2) > max_edge2:
                ok = False
                break
        if not ok:
            continue
        if track:
            npt = _points_fit(ring, nr, nr, nv, V, p, v, TP, phead, pnext, bound2, scratch, best, bestd, every,
                              keep, pbound, fgrow)
            if npt < 0:
                continue
            _reassign(ring, nr, ring, npt, scratch, best, bestd, phead, ptail, pnext, emax, pbound, fgrow)
        V[v, 0], V[v, 1], V[v, 2] = p
        moved += 1
    return moved


@_kernel
def _reproject(V, F, vstart, vfaces, P, face):
    """Move each point's face (face (q,), updated in place) to the nearest face of P's point among those sharing a
    corner with it, walking while that improves (at most _WALK_STEPS steps), unless it still projects inside its
    face: the fitting step's projection after its first round, when the vertices have moved by a fraction of an
    edge."""
    for j in range(P.shape[0]):
        g = face[j]
        x = _pt(P, j)
        a = _pt(V, F[g, 0])
        e0 = _minus(_pt(V, F[g, 1]), a)
        e1 = _minus(_pt(V, F[g, 2]), a)
        n = _outer(e0, e1)
        nn = _inner(n, n)
        if nn > 0.0:
            w = _minus(x, a)
            s = _inner(_outer(w, e1), n) / nn
            t = _inner(_outer(e0, w), n) / nn
            if s >= 0.0 and t >= 0.0 and s + t <= 1.0:
                continue                          # still over its face: kept (on a smooth surface, its nearest)
        best = _triangle_d2(x, a, _pt(V, F[g, 1]), _pt(V, F[g, 2]))
        for _ in range(_WALK_STEPS):
            start = g
            for s in range(3):
                u = F[start, s]
                for i in range(vstart[u], vstart[u + 1]):
                    h = vfaces[i]
                    if h == g:
                        continue
                    d2 = _triangle_d2(x, _pt(V, F[h, 0]), _pt(V, F[h, 1]), _pt(V, F[h, 2]))
                    if d2 < best:
                        best = d2
                        g = h
            if g == start:
                break
        face[j] = g


@_kernel
def _barycentrics(V, F, face, Q, B):
    """Barycentric coordinates B (q, 3) of the points Q (q, 3), each on (or nearest to) its face face[i]."""
    for i in range(Q.shape[0]):
        f = face[i]
        a = _pt(V, F[f, 0])
        e0 = _minus(_pt(V, F[f, 1]), a)
        e1 = _minus(_pt(V, F[f, 2]), a)
        w = _minus(_pt(Q, i), a)
        d00 = _inner(e0, e0)
        d01 = _inner(e0, e1)
        d11 = _inner(e1, e1)
        den = d00 * d11 - d01 * d01
        if den <= 0.0:
            B[i, 0], B[i, 1], B[i, 2] = 1.0, 0.0, 0.0
            continue
        d20 = _inner(w, e0)
        d21 = _inner(w, e1)
        s = max((d11 * d20 - d01 * d21) / den, 0.0)
        t = max((d00 * d21 - d01 * d20) / den, 0.0)
        r = max(1.0 - s - t, 0.0)
        tot = r + s + t
        B[i, 0], B[i, 1], B[i, 2] = r / tot, s / tot, t / tot


# --------------------------------------------------------------------------------------------------------------------
# Public API.

def feature_weights(vertices: np.ndarray, points: np.ndarray, radius_m: float, gain: float) -> np.ndarray:
    """A per-vertex weight field that keeps more resolution near feature points (eyes, mouth) when passed to
    decimate(weights=...): it multiplies the collapse cost.

    vertices: (n, 3) float64 metres. points: (k, 3) float64 metres. radius_m: metres, where the weight has fallen
    back to 1. gain: the weight at a point (>= 1). Returns (n,) float64: 1 + (gain - 1) (1 - (d / radius)^2)^2 for
    the distance d to the nearest point within radius, 1 beyond (smooth, with zero slope at both ends).
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not (radius_m > 0 and np.isfinite(radius_m)):
        raise MimeticError(f"feature weights: the radius must be a positive length in metres, got {radius_m}")
    if not (gain >= 1 and np.isfinite(gain)):
        raise MimeticError(f"feature weights: the gain must be at least 1, got {gain}")
    if not np.isfinite(pts).all():
        raise MimeticError("feature weights: a feature point is not finite")
    w = np.ones(len(v))
    for p in pts:
        s = np.clip(1.0 - np.sum((v - p) ** 2, axis=1) / (radius_m * radius_m), 0.0, 1.0)
        w = np.maximum(w, 1.0 + (gain - 1.0) * s * s)
    return w


def _edge_problems(f, n):
    """What stops the collapses from working on faces f (m, 3): repeated corners, edges on more than two faces,
    neighbours that disagree on orientation. (core.geometry.mesh.manifold_problems also finds vertices where two fans
    of faces meet, but in Python loops that take seconds on a scan; those are not looked for here.)"""
    problems = []
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])):
        problems.append("a face repeats a vertex")
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    lo, hi = directed.min(axis=1), directed.max(axis=1)
    _, counts = np.unique(lo * n + hi, return_counts=True)
    if np.any(counts > 2):
        problems.append(f"{int(np.sum(counts > 2))} edges shared by more than two faces")
    _, dcounts = np.unique(directed[:, 0] * n + directed[:, 1], return_counts=True)
    if np.any(dcounts > 1):
        problems.append(f"{int(np.sum(dcounts > 1))} directed edges repeat (inconsistent orientation)")
    return problems


@_kernel
def _manifold_edges(F, n):
    """Whether faces F (m, 3) over n vertices have no repeated corner, no edge on more than two faces and no two
    faces with the same directed edge (the quick test; _edge_problems says what is wrong)."""
    m = F.shape[0]
    vhead = np.full(n, -1, np.int64)
    cnext = np.full(3 * m, -1, np.int64)
    for f in range(m):
        if F[f, 0] == F[f, 1] or F[f, 1] == F[f, 2] or F[f, 0] == F[f, 2]:
            return False
        for k in range(3):
            c = 3 * f + k
            cnext[c] = vhead[F[f, k]]
            vhead[F[f, k]] = c
    for f in range(m):
        for k in range(3):
            i = F[f, k]
            j = F[f, (k + 1) % 3]
            same = 0
            faces = 0
            c = vhead[i]
            while c >= 0:
                g = c // 3
                if F[g, (c % 3 + 1) % 3] == j:
                    same += 1
                    faces += 1
                elif F[g, (c % 3 + 2) % 3] == j:
                    faces += 1
                c = cnext[c]
            if same > 1 or faces > 2:
                return False
    return True


def _checked_input(vertices, faces, weights):
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MimeticError(f"decimate: vertices must be (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise MimeticError(f"decimate: faces must be (m, 3) integer vertex indices, got {f.shape} {f.dtype}")
    f = np.ascontiguousarray(f, dtype=np.int64)
    if len(f) == 0:
        raise MimeticError("decimate: the mesh has no faces")
    if f.min() < 0 or f.max() >= len(v):
        raise MimeticError("decimate: a face refers to a vertex that does not exist")
    if len(v) >= 1 << 26:
        raise MimeticError(f"decimate: {len(v)} vertices is more than the {1 << 26} this decimator indexes")
    if not np.isfinite(v).all() and not np.isfinite(v[np.unique(f)]).all():
        raise MimeticError(f"decimate: {int((~np.isfinite(v)).any(axis=1).sum())} vertices are not finite (NaN "
                           f"or infinite coordinates)")
    problems = [] if _manifold_edges(f, len(v)) else _edge_problems(f, len(v))
    if problems:
        raise MimeticError(f"decimate: the mesh is not a manifold ({'; '.join(problems)}); clean it up first "
                           f"(merge vertices, remove degenerate faces, repair non-manifold edges)")
    if weights is None:
        w = np.ones(len(v))
    else:
        w = np.ascontiguousarray(weights, dtype=np.float64).reshape(-1)
        if len(w) != len(v):
            raise MimeticError(f"decimate: weights must give one value per vertex ({len(v)}), got {len(w)}")
        if not (np.isfinite(w).all() and (w > 0).all()):
            raise MimeticError("decimate: weights must be positive finite numbers")
    return v, f, w


def _boundary_vertices(faces, n):
    """(n,) bool: the vertices on an edge that only one of faces (m, 3) uses."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    key, counts = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    out = np.zeros(n, bool)
    once = key[counts == 1]
    out[once // n] = True
    out[once % n] = True
    return out


def _fit(V, faces, fit_points, min_angle, cos_limit, tracked, bound2, max_edge2):
    """The fitting step: alternate projecting fit_points (q, 3) metres onto their nearest faces of (V, faces) and
    a least-squares sweep over the vertices (_fit_sweep), _FIT_ITERATIONS times. tracked: (points, phead, ptail,
    pnext, emax) of the distance bound, kept up to date. Moves V in place; returns the vertex moves made."""
    n, m = len(V), len(faces)
    if len(fit_points) == 0 or m == 0:
        return 0
    flat = faces.ravel()
    vfaces = np.argsort(flat, kind="stable") // 3
    vstart = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(flat, minlength=n), out=vstart[1:])
    fixed = _boundary_vertices(faces, n)
    tp, phead, ptail, pnext, emax, pbound, fgrow = tracked
    if len(fit_points) > _FIT_POINTS_PER_FACE * m:
        # Far more points than the faces need to be placed: a subset (the same one every call).
        pick = np.random.default_rng(3).choice(len(fit_points), _FIT_POINTS_PER_FACE * m, replace=False)
        fit_points = fit_points[np.sort(pick)]
    B = np.empty((len(fit_points), 3))
    moves = 0
    face = np.zeros(0, np.int64)
    for it in range(_FIT_ITERATIONS):
        if it == 0:
            closest, _, face = closest_points(V, faces, fit_points)
            _barycentrics(V, faces, face, closest, B)
        else:
            # The vertices moved by a fraction of an edge: each point's nearest face is its last one or near it.
            _reproject(V, faces, vstart, vfaces, fit_points, face)
            _barycentrics(V, faces, face, fit_points, B)
        porder = np.argsort(face, kind="stable")
        pstart = np.zeros(m + 1, np.int64)
        np.cumsum(np.bincount(face, minlength=m), out=pstart[1:])
        moves += int(_fit_sweep(V, faces, fixed, vstart, vfaces, pstart, porder, fit_points, B, min_angle,
                                cos_limit, _FIT_SPRING, tp, phead, ptail, pnext, emax, pbound, fgrow, bound2,
                                max_edge2))
    return moves


def _run(v, f, w, target, bound_m, max_edge_m, min_angle_deg, max_normal_deg, points, point_faces, fit_points,
         relax=0.0, bound_cap=np.inf):
    """One decimation pass (relax, bound_cap: _collapse_kernel's); returns (vertices, faces, stopped_by, flips, bound
    rejections, fitting moves, the bound in the end in metres or None)."""
    V = v.copy()
    F = f.copy()
    W = w.copy()
    bound2 = -1.0 if bound_m is None else bound_m * bound_m
    max_edge2 = -1.0 if max_edge_m is None else max_edge_m * max_edge_m
    min_angle = -1.0 if min_angle_deg is None else math.radians(min_angle_deg)
    cos_limit = -2.0 if max_normal_deg is None else math.cos(math.radians(max_normal_deg))
    sweep_faces = int(_SWEEP_UNTIL * target) if target else int(_SWEEP_UNTIL_FRACTION * len(F))
    # The points with their weights: a steering bound is that many times tighter where the weights ask for more
    # resolution (the square root: the weights multiply a squared distance).
    points = np.column_stack([points, np.sqrt(w[f[point_faces]].max(axis=1)) if relax > 1.0 and len(points)
                              else np.ones(len(points))])
    fdead, _, _, stop, phead, ptail, pnext, emax, rejected, bound_end, pbound = _collapse_kernel(
        V, F, W, int(target), bound2, max_edge2, min_angle, cos_limit, points, point_faces, _BOUNDARY_WEIGHT,
        sweep_faces, _SWEEP_FRACTION, relax, bound_cap)
    if bound_m is not None:
        bound2 = bound_end * bound_end
    cos_dihedral = math.cos(math.radians(_FLIP_DIHEDRAL_DEG if max_normal_deg is None
                                         else min(_FLIP_DIHEDRAL_DEG, max_normal_deg)))
    # Flips and fitting run on the live faces only (a few thousand, not the input's count); the point lists follow
    # their faces.
    alive = ~fdead
    faces = np.ascontiguousarray(F[alive])
    tracked = (points, np.ascontiguousarray(phead[alive]), np.ascontiguousarray(ptail[alive]), pnext,
               np.ascontiguousarray(emax[alive]), pbound, np.zeros(int(alive.sum())))
    no_dead = np.zeros(len(faces), np.bool_)
    flips = _flip_kernel(V, faces, no_dead, *tracked, bound2, cos_limit, cos_dihedral, _FLIP_PASSES, _FLIP_GAIN,
                         max_edge2)
    moves = _fit(V, faces, fit_points, min_angle, cos_limit, tracked, bound2, max_edge2)
    if moves:
        flips += _flip_kernel(V, faces, no_dead, *tracked, bound2, cos_limit, cos_dihedral, _FLIP_PASSES,
                              _FLIP_GAIN, max_edge2)
    used = np.zeros(len(V), bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return (V[used], remap[faces].astype(np.int32), _STOPPED[stop], int(flips), int(rejected), moves,
            None if bound_m is None else float(bound_end))


def decimate(vertices: np.ndarray, faces: np.ndarray, *, triangles: int | None = None,
             max_error_mm: float | None = None, max_edge_mm: float | None = None,
             min_angle_deg: float | None = 10.0, max_normal_change_deg: float | None = 60.0,
             weights: np.ndarray | None = None, symmetry_plane_x: float | None = None,
             verify: bool = True, fit: bool = True, steer: bool = True) -> Decimation:
    """Decimate a triangle mesh by quadric edge collapse (module docstring), to a triangle count, a distance bound,
    or whichever comes first.

    vertices: (n, 3) float64 metres. faces: (m, 3) int, counter-clockwise; a manifold (boundaries allowed).
    triangles: stop at this many triangles. max_error_mm: the largest distance, millimetres, from any point of the
    original surface to the result (a guarantee, verified on dense samples when verify). max_edge_mm: no new edge
    longer. min_angle_deg: no new triangle sharper, unless a face it replaces was as sharp (None: no floor; the
    default 10 lets the collapses reach the accurate positions, the flips and the fitting then even the triangles).
    max_normal_change_deg: no face turns more in one collapse (None: only flips refused). weights: (n,) float64 > 0
    per vertex, multiplying the collapse cost (feature_weights) and, under a steering bound (steer), holding the
    original's points on their faces sqrt(weight) times nearer. symmetry_plane_x: metres; a triangulation that is
    its own mirror image across the plane x = symmetry_plane_x (core.geometry.symmetric_decimation, whose report it
    returns).
    verify: measure the result on dense area-uniform samples of the original (core.geometry.surface_error); with
    max_error_mm, a verification over the bound reruns the decimation tracking those samples too, so the bound holds
    on them. Without verify the bound rests on the tracked points (vertices and coarse samples) alone. fit: run
    the fitting step after the collapses (module docstring); False leaves the vertices where the quadrics put them.
    steer: with a count, steer the collapses by a bound that starts at a fraction of the even mesh's edge and
    loosens by a few percent whenever nothing more fits under it, up to max_error_mm when given (a smaller largest
    error for the same count; its last value is the report's steering_bound_mm); False: the quadrics' order alone.
    Returns Decimation(vertices (k, 3) float64 metres, faces (t, 3) int32, report dict: triangles, vertices,
    input_triangles, max/rms/mean/p99_error_mm (of the verification; nan without it), stopped_by ("triangles",
    "max_error" or "no_valid_collapse"), seconds (the decimation runs), verify_seconds, retries, flips,
    tracked_points, and core.geometry.mesh_quality.quality_report's fields).
    """
    if triangles is None and max_error_mm is None:
        raise MimeticError("decimate: give a target triangle count, a max error in mm, or both")
    if triangles is not None and not (int(triangles) == triangles and triangles >= 1):
        raise MimeticError(f"decimate: the triangle count must be a positive whole number, got {triangles}")
    for name, value in (("max_error_mm", max_error_mm), ("max_edge_mm", max_edge_mm)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise MimeticError(f"decimate: {name} must be a positive number of millimetres, got {value}")
    if min_angle_deg is not None and not (0 <= min_angle_deg < 60):
        raise MimeticError(f"decimate: min_angle_deg must be in [0, 60), got {min_angle_deg}")
    if max_normal_change_deg is not None and not (0 < max_normal_change_deg <= 180):
        raise MimeticError(f"decimate: max_normal_change_deg must be in (0, 180], got {max_normal_change_deg}")
    if symmetry_plane_x is not None:
        from .symmetric_decimation import symmetric_decimate
        return Decimation(*symmetric_decimate(vertices, faces, symmetry_plane_x, decimate, triangles=triangles,
                                              max_error_mm=max_error_mm, weights=weights, max_edge_mm=max_edge_mm,
                                              min_angle_deg=min_angle_deg, verify=verify, fit=fit,
                                              max_normal_change_deg=max_normal_change_deg))
    _kernel.compile()
    v, f, w = _checked_input(vertices, faces, weights)
    target = 0 if triangles is None else int(triangles)
    bound_m = None if max_error_mm is None else max_error_mm * 1e-3 * _BOUND_MARGIN
    max_edge_m = None if max_edge_mm is None else max_edge_mm * 1e-3
    points, point_faces = sample_surface(v, f, per_mm2=_TRACK_PER_MM2, seed=1)
    fit_points = points if fit else np.zeros((0, 3))
    steering = target > 0 and steer
    run_bound, relax, cap, start = bound_m, 0.0, np.inf, 0.0
    if steering:
        # A count: a bound that starts low and loosens whenever nothing fits under it steers the collapses toward
        # the smallest largest error that reaches the count (QEM's order alone lets a thin fold or pocket, cheap for
        # its small area, go flat first), never past max_error_mm when that is given. Without one it only steers,
        # so a subset of the points is enough.
        # The start: a small fraction of the edge an even mesh of the target count would have (equilateral
        # triangles of the mean area).
        area = 0.5 * float(np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum())
        even_edge = math.sqrt(4.0 * area / (math.sqrt(3.0) * target))
        start = _STEER_START * even_edge
        run_bound = start if bound_m is None else min(start, bound_m)
        cap = np.inf if bound_m is None else bound_m
        if max_edge_m is None:
            # The bound pushes the collapses out of the detailed parts into the flat ones; a cap keeps the
            # triangles there from growing long.
            max_edge_m = _STEER_EDGE_CAP * even_edge
        relax = _STEER_RELAX
        if bound_m is None:
            # Its work grows with points times collapses: a small mesh keeps them all, a large one a subset.
            # (A very large input, millions of faces, keeps one per _STEER_INPUT_FACES of its faces: the points
            # left per face of the result are what the bound holds between.)
            keep = min(len(points), max(_STEER_POINTS_PER_FACE * target, len(f) // _STEER_INPUT_FACES,
                                        int(_STEER_WORK / max(len(f) - target, 1))))
            pick = np.sort(np.random.default_rng(4).choice(len(points), keep, replace=False))
            points, point_faces = points[pick], point_faces[pick]
    elif bound_m is None:
        # Without a bound the points are not tracked through the collapses, only fitted to afterwards.
        points, point_faces = np.zeros((0, 3)), np.zeros(0, np.int64)
    retries = 0
    seconds = verify_seconds = 0.0
    dense = None
    steer_end = None
    while True:
        t0 = time.perf_counter()
        out_v, out_f, stopped_by, flips, rejected, moves, bound_end = _run(
            v, f, w, target, run_bound, max_edge_m, min_angle_deg, max_normal_change_deg, points, point_faces,
            fit_points if bound_m is None or not fit else points, relax, cap)
        if steering:
            steer_end = bound_end
        seconds += time.perf_counter() - t0
        err = None
        if verify:
            t0 = time.perf_counter()
            if dense is None:
                dense = sample_surface(v, f)
            err = distance_to_surface(dense[0], out_v, out_f)
            if max_error_mm is not None:
                # The distance can peak between samples (it grows up to the spacing times the sine of the tilt
                # between the surfaces), so the original faces whose samples come near the bound are sampled
                # again, finer; those points join the verification for good.
                # (Not after the last rerun: that one tracked every verification point, so the bound holds on all
                # of them by construction, and new ones could only find what no rerun is left to fix.)
                hot = np.unique(dense[1][err.distances > _HOT_FRACTION * max_error_mm * 1e-3])
                if len(hot) and retries < _MAX_RETRIES:
                    extra, extra_faces = sample_surface(v, f[hot], per_mm2=_HOT_PER_MM2, seed=2 + retries,
                                                        include_vertices=False)
                    dense = (np.concatenate([dense[0], extra]), np.concatenate([dense[1], hot[extra_faces]]))
                    err = distance_to_surface(dense[0], out_v, out_f)
            verify_seconds += time.perf_counter() - t0
        if err is None or max_error_mm is None or err.max_mm <= max_error_mm or retries >= _MAX_RETRIES:
            break
        # Dense points between the tracked ones ended up beyond the bound: track those near it too and run again;
        # the last retry tracks every verification point, which makes the verification hold by construction.
        retries += 1
        assert bound_m is not None and dense is not None
        near = (err.distances > _NEAR_FRACTIONS[retries - 1] * bound_m if retries < _MAX_RETRIES
                else np.ones(len(dense[0]), bool))
        points = np.concatenate([points, dense[0][near]])
        point_faces = np.concatenate([point_faces, dense[1][near]])
        # What lies between the tracked points exceeded the margin once: leave it more room.
        bound_m *= _RETRY_TIGHTEN
        run_bound = min(start, bound_m) if steering else bound_m
        cap = bound_m if steering else np.inf
    report: dict[str, Any] = {"input_triangles": int(len(f)), "input_vertices": int(len(np.unique(f)))}
    report.update(quality_report(out_v, out_f))
    report.update(stopped_by=stopped_by, seconds=seconds, verify_seconds=verify_seconds, retries=retries,
                  flips=flips, fit_moves=moves, bound_rejections=rejected, verified=err is not None,
                  tracked_points=int(len(points)),
                  internal_bound_mm=None if bound_m is None else bound_m * 1e3,
                  steering_bound_mm=None if steer_end is None else steer_end * 1e3)
    if err is not None:
        report.update(err.as_dict())
    else:
        report.update(max_error_mm=float("nan"), mean_error_mm=float("nan"), rms_error_mm=float("nan"))
    if err is not None and max_error_mm is not None and err.max_mm > max_error_mm:
        raise MimeticError(f"decimate: could not keep the error within {max_error_mm} mm (verified "
                           f"{err.max_mm:.3f} mm after {retries} reruns)")
    if retries:
        report["note"] = (f"the first run's verified error exceeded {max_error_mm} mm between the tracked points; "
                          + ("rerun tracking the dense points near the bound" if retries < _MAX_RETRIES else
                             "rerun tracking the dense points near the bound, then all of them"))
    return Decimation(out_v, out_f, report)

