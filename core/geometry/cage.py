"""A dense mesh driven by a coarse cage: each dense vertex bound to a point of a cage triangle plus an offset along the
cage's smooth normal there (issue 11 step 5: the decimated mesh is simulated, the full scan is what the artist sees).

The cage surface near a triangle (a, b, c) with unit area-weighted vertex normals (na, nb, nc) is parametrised as

    x(u, v, t) = S(u, v) + t N(u, v),  S = Σ b_i v_i,  N = Σ b_i n_i,  b = (1 - u - v, u, v)

(the "shell map" of Porumbescu et al. 2005, and the normal-field projection of Phong tessellation, Boubekeur & Alexa
2008). Binding solves x(u, v, t) = p exactly for each dense vertex p: for fixed t the offset triangle a + t na,
b + t nb, c + t nc must contain p, a cubic in t (its triple product with p), whose root nearest the signed plane
distance is taken; the barycentric coordinates then come from the offset triangle. So the rest mesh is reproduced to
round-off, wherever the dense vertex lies. When p projects outside the closest triangle the search walks to the
neighbour across the most violated edge; past the cage's boundary (a neck cut, a mouth slit) the coordinates are
extrapolated from the last triangle (still exact at rest, affine beyond the edge).

The stored offset is a length: t |N(b)|, applied along the unit N(b)/|N(b)| of the deformed cage, so a rigid motion
of the cage moves the dense mesh rigidly and a bent cage keeps the scanned detail at its height above the surface.
`deform` is one numba kernel (nogil: the preview's worker thread may call it) over the cage's normals and the dense
vertices.
"""

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..jit import LazyKernels
from .barycentric import barycentric
from .proximity import closest_points

# Faces the binding may walk across from the closest one before it settles for the least violated.
MAX_WALK = 12
# A barycentric coordinate this far below zero still counts as inside (the dense vertex sits on a shared edge).
INSIDE_EPS = 1e-9
# Newton on the cubic: iterations, and the step (relative to the triangle's size) that counts as converged.
NEWTON_ITERATIONS = 40
NEWTON_TOL = 1e-13


class CageBinding(NamedTuple):
    """Each of d dense vertices on the cage: face (d,) int32 cage triangle, barycentric (d, 3) float64 weights of its
    corners (sum 1; slightly negative past the cage's boundary), offset (d,) float64 metres along the cage's unit
    interpolated normal. Bound in the cage's frame: deform with cage positions in that same frame."""

    face: np.ndarray
    barycentric: np.ndarray
    offset: np.ndarray


_kernel = LazyKernels(globals())


@_kernel
def _vertex_normals(V, F, out):
    """Unit area-weighted vertex normals of V (n, 3), F (m, 3) into out (n, 3) float64 (zero for a vertex of no
    face), the same as core.geometry.mesh.vertex_normals."""
    out[:] = 0.0
    for f in range(F.shape[0]):
        i, j, k = F[f, 0], F[f, 1], F[f, 2]
        e1x, e1y, e1z = V[j, 0] - V[i, 0], V[j, 1] - V[i, 1], V[j, 2] - V[i, 2]
        e2x, e2y, e2z = V[k, 0] - V[i, 0], V[k, 1] - V[i, 1], V[k, 2] - V[i, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        for c in (i, j, k):
            out[c, 0] += nx
            out[c, 1] += ny
            out[c, 2] += nz
    for v in range(out.shape[0]):
        s = np.sqrt(out[v, 0] ** 2 + out[v, 1] ** 2 + out[v, 2] ** 2)
        if s > 1e-300:
            out[v, 0] /= s
            out[v, 1] /= s
            out[v, 2] /= s


# fastmath: the sums and the one sqrt per vertex may be reordered and vectorised (the result moves by round-off).
@_kernel(fastmath=True)
def _deform_kernel(face, bary, offset, V, F, normals, out):
    _vertex_normals(V, F, normals)
    for i in range(face.shape[0]):
        f = face[i]
        px = py = pz = 0.0
        nx = ny = nz = 0.0
        for k in range(3):
            c = F[f, k]
            w = bary[i, k]
            px += w * V[c, 0]
            py += w * V[c, 1]
            pz += w * V[c, 2]
            nx += w * normals[c, 0]
            ny += w * normals[c, 1]
            nz += w * normals[c, 2]
        s = np.sqrt(nx * nx + ny * ny + nz * nz)
        h = offset[i] / s if s > 1e-300 else 0.0
        out[i, 0] = px + h * nx
        out[i, 1] = py + h * ny
        out[i, 2] = pz + h * nz


@_kernel
def _solve_on_face(p, V, F, normals, f, t0, scale, res):
    """Solve S(b) + t N(b) = p on face f by Newton on the cubic in t from t0; res = (b0, b1, b2, t). Returns False
    when the cubic has no usable root near t0 (a degenerate face)."""
    a, b, c = F[f, 0], F[f, 1], F[f, 2]
    A = np.empty(3)
    B = np.empty(3)
    C = np.empty(3)
    nA = np.empty(3)
    nB = np.empty(3)
    nC = np.empty(3)
    for k in range(3):
        A[k] = V[a, k] - p[k]
        B[k] = V[b, k] - V[a, k]
        C[k] = V[c, k] - V[a, k]
        nA[k] = normals[a, k]
        nB[k] = normals[b, k] - normals[a, k]
        nC[k] = normals[c, k] - normals[a, k]
    # (B + t nB) x (C + t nC) . (A + t nA) = c0 + c1 t + c2 t^2 + c3 t^3.
    BC = np.array([B[1] * C[2] - B[2] * C[1], B[2] * C[0] - B[0] * C[2], B[0] * C[1] - B[1] * C[0]])
    X1 = np.array([B[1] * nC[2] - B[2] * nC[1] + nB[1] * C[2] - nB[2] * C[1],
                   B[2] * nC[0] - B[0] * nC[2] + nB[2] * C[0] - nB[0] * C[2],
                   B[0] * nC[1] - B[1] * nC[0] + nB[0] * C[1] - nB[1] * C[0]])
    X2 = np.array([nB[1] * nC[2] - nB[2] * nC[1], nB[2] * nC[0] - nB[0] * nC[2], nB[0] * nC[1] - nB[1] * nC[0]])
    c0 = BC[0] * A[0] + BC[1] * A[1] + BC[2] * A[2]
    c1 = BC[0] * nA[0] + BC[1] * nA[1] + BC[2] * nA[2] + X1[0] * A[0] + X1[1] * A[1] + X1[2] * A[2]
    c2 = X1[0] * nA[0] + X1[1] * nA[1] + X1[2] * nA[2] + X2[0] * A[0] + X2[1] * A[1] + X2[2] * A[2]
    c3 = X2[0] * nA[0] + X2[1] * nA[1] + X2[2] * nA[2]
    t = t0
    ok = False
    for _ in range(NEWTON_ITERATIONS):
        g = c0 + t * (c1 + t * (c2 + t * c3))
        dg = c1 + t * (2.0 * c2 + 3.0 * t * c3)
        if dg == 0.0 or not np.isfinite(dg):
            return False
        step = g / dg
        # A step longer than the triangle is leaving the shell around it: no root of this face near t0.
        if abs(step) > 4.0 * scale:
            step = 4.0 * scale * np.sign(step)
        t -= step
        if abs(step) <= NEWTON_TOL * scale:
            ok = True
            break
    if not ok or abs(t) > 8.0 * scale:
        return False
    # Barycentric weights of p in the offset triangle (coplanar with p now): least squares on its two edges.
    e1 = np.empty(3)
    e2 = np.empty(3)
    r = np.empty(3)
    for k in range(3):
        e1[k] = B[k] + t * nB[k]
        e2[k] = C[k] + t * nC[k]
        r[k] = -(A[k] + t * nA[k])
    d11 = e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]
    d12 = e1[0] * e2[0] + e1[1] * e2[1] + e1[2] * e2[2]
    d22 = e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2]
    r1 = r[0] * e1[0] + r[1] * e1[1] + r[2] * e1[2]
    r2 = r[0] * e2[0] + r[1] * e2[1] + r[2] * e2[2]
    den = d11 * d22 - d12 * d12
    if den <= 1e-24 * d11 * d22 or den == 0.0:
        return False
    u = (d22 * r1 - d12 * r2) / den
    v = (d11 * r2 - d12 * r1) / den
    res[0] = 1.0 - u - v
    res[1] = u
    res[2] = v
    res[3] = t
    return True


@_kernel
def _bind_kernel(P, V, F, normals, adjacency, ring_start, ring_faces, start_face, t_start, scale, out_face, out_bary,
                 out_t, out_ok):
    res = np.empty(4)
    visited = np.empty(MAX_WALK, np.int64)
    for i in range(P.shape[0]):
        p = P[i]
        f = start_face[i]
        best_violation = np.inf
        n_visited = 0
        t0 = t_start[i]
        for _ in range(MAX_WALK):
            visited[n_visited] = f
            n_visited += 1
            if not _solve_on_face(p, V, F, normals, f, t0, scale[f], res):
                break
            low = min(res[0], min(res[1], res[2]))
            violation = max(0.0, -low)
            if violation < best_violation:
                best_violation = violation
                out_face[i] = f
                out_bary[i, 0] = res[0]
                out_bary[i, 1] = res[1]
                out_bary[i, 2] = res[2]
                out_t[i] = res[3]
                out_ok[i] = True
            if low >= -INSIDE_EPS:
                break
            k = 0
            if res[1] < res[k]:
                k = 1
            if res[2] < res[k]:
                k = 2
            g = adjacency[f, k]
            seen = False
            for j in range(n_visited):
                if visited[j] == g:
                    seen = True
            if g < 0 or seen:
                break
            f = g
            t0 = res[3]
        if best_violation <= INSIDE_EPS:
            continue
        # The walk left no face containing the point (a fold, a concave corner, a boundary): every face around the
        # closest one's corners is a candidate, the least violated wins.
        f0 = start_face[i]
        for k in range(3):
            c = F[f0, k]
            for r in range(ring_start[c], ring_start[c + 1]):
                g = ring_faces[r]
                if not _solve_on_face(p, V, F, normals, g, t_start[i], scale[g], res):
                    continue
                violation = max(0.0, -min(res[0], min(res[1], res[2])))
                if violation < best_violation:
                    best_violation = violation
                    out_face[i] = g
                    out_bary[i, 0] = res[0]
                    out_bary[i, 1] = res[1]
                    out_bary[i, 2] = res[2]
                    out_t[i] = res[3]
                    out_ok[i] = True


def face_adjacency(faces: npt.ArrayLike) -> np.ndarray:
    """(m, 3) int64: the face across the edge opposite each corner of each face, -1 where that edge is a boundary
    or is shared by more than two faces. faces: (m, 3) int vertex indices."""
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    m = len(f)
    # Edge opposite corner k joins corners k+1 and k+2.
    a = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    b = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    # Slot 3 f + k: face f's corner k.
    slot = np.concatenate([np.arange(m) * 3 + k for k in range(3)])
    key = np.minimum(a, b) * (int(f.max(initial=0)) + 1) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    adj = np.full(3 * m, -1, np.int64)
    if len(ks) == 0:
        return adj.reshape(m, 3)
    starts = np.r_[0, np.nonzero(np.diff(ks))[0] + 1]
    counts = np.diff(np.r_[starts, len(ks)])
    pairs = starts[counts == 2]
    s0, s1 = slot[order[pairs]], slot[order[pairs + 1]]
    adj[s0] = s1 // 3
    adj[s1] = s0 // 3
    return adj.reshape(m, 3)


def _check_cage(vertices, faces, what="cage"):
    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int32)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MimeticError(f"{what}: vertices must be (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise MimeticError(f"{what}: needs (m, 3) triangles, got {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise MimeticError(f"{what}: a face refers to a vertex that does not exist")
    if not np.isfinite(v).all():
        raise MimeticError(f"{what}: {int((~np.isfinite(v)).any(axis=1).sum())} vertices are not finite")
    return v, f


def bind_to_cage(dense_vertices: npt.ArrayLike, cage_vertices: npt.ArrayLike,
                 cage_faces: npt.ArrayLike) -> CageBinding:
    """Bind every dense vertex to the cage surface (module doc): exact at rest wherever the cubic has a root.

    dense_vertices: (d, 3) float64 metres. cage_vertices: (n, 3) float64 metres, the same frame. cage_faces: (m, 3)
    int. Returns a CageBinding. Vertices where no face gives a root (degenerate cage triangles all round) fall back
    to the closest point with the offset along the interpolated normal, which reproduces them only to within their
    tangential distance. Raises MimeticError for a cage with no faces, bad indices or non-finite positions, or
    non-finite dense vertices.
    """
    V, F = _check_cage(cage_vertices, cage_faces)
    P = np.ascontiguousarray(dense_vertices, np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise MimeticError(f"dense mesh: vertices must be (d, 3), got {P.shape}")
    if not np.isfinite(P).all():
        raise MimeticError(f"dense mesh: {int((~np.isfinite(P)).any(axis=1).sum())} vertices are not finite")
    d = len(P)
    if d == 0:
        return CageBinding(np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros(0))
    _kernel.compile()
    normals = np.empty_like(V)
    _vertex_normals(V, F, normals)
    closest, _, face = closest_points(V, F, P)
    tri = V[F]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    t_start = np.einsum("ij,ij->i", P - closest, fn[face])
    scale = np.linalg.norm(tri - tri.mean(axis=1, keepdims=True), axis=2).max(axis=1)
    scale = np.maximum(scale, 1e-12)
    out_face = face.astype(np.int32)
    out_bary = np.zeros((d, 3))
    out_t = np.zeros(d)
    ok = np.zeros(d, np.bool_)
    # The faces around each cage vertex, as CSR: ring_faces[ring_start[v]:ring_start[v + 1]].
    ring_faces = np.argsort(F.ravel(), kind="stable") // 3
    ring_start = np.r_[0, np.cumsum(np.bincount(F.ravel(), minlength=len(V)))]
    _bind_kernel(P, V, F, normals, face_adjacency(F), ring_start, ring_faces, face.astype(np.int64), t_start, scale,
                 out_face, out_bary, out_t, ok)
    nb = np.einsum("ij,ijk->ik", out_bary, normals[F[out_face]])
    offset = out_t * np.linalg.norm(nb, axis=1)
    for i in np.nonzero(~ok)[0]:
        f = int(face[i])
        w = barycentric(tri[f], P[i])
        n = w @ normals[F[f]]
        n_len = np.linalg.norm(n)
        out_face[i], out_bary[i] = f, w
        offset[i] = float((P[i] - closest[i]) @ n / n_len) if n_len > 1e-300 else 0.0
    return CageBinding(out_face, out_bary, offset)


def deform(binding: CageBinding, cage_vertices: npt.ArrayLike, cage_faces: npt.ArrayLike,
           out: np.ndarray | None = None) -> np.ndarray:
    """(d, 3) dense positions on the deformed cage: Σ b_i v_i + offset · N/|N|, N = Σ b_i n_i with n_i the deformed
    cage's unit area-weighted vertex normals (module doc).

    binding: from bind_to_cage on a cage of the same topology. cage_vertices: (n, 3) float32 or float64 metres, the
    binding's frame. cage_faces: (m, 3) int32 (int64 is converted each call). out: optional (d, 3) float32 or float64
    C-contiguous array written in place (the preview passes Blender's position buffer). Returns out.
    """
    V = np.asarray(cage_vertices)
    if V.dtype not in (np.float32, np.float64):
        V = V.astype(np.float64)
    V = np.ascontiguousarray(V)
    F = np.ascontiguousarray(cage_faces, np.int32)
    d = len(binding.face)
    if out is None:
        out = np.empty((d, 3), np.float64)
    elif out.shape != (d, 3) or not out.flags.c_contiguous or out.dtype not in (np.float32, np.float64):
        raise MimeticError(f"cage deform: out must be a C-contiguous ({d}, 3) float array, got {out.shape} "
                           f"{out.dtype}")
    if V.ndim != 2 or V.shape[1] != 3 or (len(F) and F.max() >= len(V)):
        raise MimeticError(f"cage deform: the cage positions {V.shape} do not fit its faces")
    if d and int(binding.face.max()) >= len(F):
        raise MimeticError(f"cage deform: the binding refers to face {int(binding.face.max())}, the cage has "
                           f"{len(F)} (it was bound to another cage)")
    if d == 0:
        return out
    _kernel.compile()
    _deform_kernel(binding.face, binding.barycentric, binding.offset, V, F, np.empty((len(V), 3)), out)
    return out


def rest_error(binding: CageBinding, cage_vertices: npt.ArrayLike, cage_faces: npt.ArrayLike,
               dense_vertices: npt.ArrayLike) -> np.ndarray:
    """(d,) float64 metres: how far deform of the rest cage lands from each dense rest vertex (the binding's own
    error; round-off where the binding is exact)."""
    x = deform(binding, np.asarray(cage_vertices, np.float64), cage_faces)
    return np.linalg.norm(x - np.asarray(dense_vertices, np.float64), axis=1)
