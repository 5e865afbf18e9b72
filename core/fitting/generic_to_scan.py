"""The generic head's skin fitted to a scanned skin (paper §6: "fit the generic head to a scan"): the scan gets a clean,
symmetric, animation-ready mesh whose landmarks, muscles and mouth are known.

Two stages:
1. a similarity, then an affine map of the generic head's landmarks onto the scan's (core.fitting.affine; the paper's
   §4.3 transform), which puts the template roughly in place and to size;
2. a non-rigid registration: optimal-step non-rigid ICP (Amberg, Romdhani & Vetter 2007, "Optimal Step Nonrigid ICP
   Algorithms for Surface Registration", CVPR). Every template vertex i carries its own affine map X_i (4 x 3); for a
   fixed stiffness alpha the correspondences u_i (closest points on the scan) and the maps are alternated, each step
   minimising their eq. 5
       E(X) = alpha^2 sum_{edges ij} |G (X_i - X_j)|_F^2 + sum_i w_i^2 |v_i^T X_i - u_i|^2 + beta^2 sum_l |p_l(X) - l|^2
   (G = diag(1, 1, 1, gamma) weighs the translation against the linear part, v_i = [x_i, 1] the template vertex,
   p_l(X) a template landmark's deformed position, l the scan's), a sparse linear least-squares problem solved here
   through its normal equations by block-Jacobi-preconditioned conjugate gradients, matrix-free. Alpha is annealed
   from stiff (near-affine) to soft, as in their Algorithm 1.

Correspondences that would pull the template where it must not go get weight 0 (Amberg et al. §3.2): a closest point
on a triangle touching the scan's boundary (a scan's hole or cut edge is not surface the template should snap to),
a normal disagreement above MAX_NORMAL_DEG (the far side of a thin lip or lid), or a distance far above the typical.
The generic head's openings (the mouth slit, the eye openings, the neck cut: its boundary loops) carry no data term
at all: their rim vertices follow their neighbours through the stiffness, so a scan whose eyes or mouth are closed
surfaces (a sculpture) cannot drag the rim across the closed surface and seal the opening.

A last guard (not in Amberg et al.): where a triangle turned over or collapsed to a sliver at the softest stiffness
(a landmark pulling one face, a rim folding under), the last stage is rerun with the edges around it stiffer, until
none is left (REPAIR_ROUNDS at most).

Measured (tests/benchmarks/register.py, the fixture landmarks): over the face, Igea 0.51 mm RMS / 3.5 mm max, Lee
Perry-Smith 0.85 mm RMS / 4.6 mm max (at a mouth corner), no inverted triangle, the 5th-percentile minimum angle as
good as the generic mesh's. The last two stiffnesses (0.2, 0.1; the rims held at RIM_ALPHA) took Lee Perry-Smith from
6.3 mm max (a crease beside each mouth corner the template spanned) and Igea from 4.0 mm.

Units: metres throughout (the solve runs in coordinates centred on the template and divided by its RMS radius, so
the stiffness weights do not depend on the head's size); reports give millimetres.
"""

import time
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..geometry.mesh import TriMesh, boundary_loops, edges_with_counts, face_normals, vertex_normals
from ..geometry.mesh_quality import min_angles_deg
from ..geometry.proximity import TriangleBvh, build_bvh, closest_points
from ..geometry.surface_error import distance_to_surface, sample_surface
from ..jit import LazyKernels
from .affine import fit_affine, fit_similarity
from .head_on_scan import bind_to_surface

# Stiffness schedule (Amberg et al. Algorithm 1: alpha_i decreasing), in the normalised coordinates; the last value
# lets the template follow the scan's lips and nose while the edges' stiffness still keeps the triangles' shapes.
STIFFNESS = (50.0, 25.0, 12.0, 6.0, 3.0, 1.5, 0.8, 0.4, 0.2, 0.1)
# Around the openings (edges within RIM_RINGS rings of a rim, which has no data term) the stiffness never falls under
# RIM_ALPHA: softer, the rims would be dragged open by the surface around them (the eye openings of Igea stretched
# by 37 %); elsewhere the last stages let the template into the creases beside the mouth corners.
RIM_ALPHA = 0.4
RIM_RINGS = 2
# Translation weight of G (Amberg et al. §3.1), for the unit-radius coordinates.
GAMMA = 1.0
# Landmark weight beta relative to a data term's, while the stiffness is high; it falls with the stiffness (their §4:
# the landmarks guide the early, stiff steps; the data term dominates the late ones) to LANDMARK_FLOOR of it.
LANDMARK_WEIGHT = 10.0
LANDMARK_FLOOR = 0.1
# Inner iterations per stiffness: stop when the vertices move less than STEP_TOL x the template's RMS radius.
MAX_STEPS = 6
STEP_TOL = 2e-4
# Correspondence rejection: normals more than this apart (degrees), or farther than REJECT_FACTOR x the median
# distance + REJECT_SLACK_M (and never beyond REJECT_MAX_M).
MAX_NORMAL_DEG = 60.0
REJECT_FACTOR = 3.0
REJECT_SLACK_M = 0.010
REJECT_MAX_M = 0.030
# Repair of turned or sliver triangles: up to REPAIR_ROUNDS reruns of the last stage, the edges within two rings of
# them REPAIR_GAIN times stiffer each round; a sliver is a triangle whose minimum angle fell under SLIVER_DEG.
REPAIR_ROUNDS = 6
REPAIR_GAIN = 4.0
SLIVER_DEG = 8.0
# Conjugate gradients: relative residual and iteration cap per solve.
CG_TOL = 1e-6
CG_MAX_ITER = 2000
# Face region (face_region): margins around the landmarks, metres.
FACE_MARGIN_SIDE_M = 0.010
FACE_MARGIN_TOP_M = 0.030
FACE_MARGIN_BOTTOM_M = 0.010
FACE_MARGIN_BACK_M = 0.015
FACE_REGION_LANDMARKS = ("eye_outer_L", "eye_outer_R", "chin", "nose_tip")


class Registration(NamedTuple):
    """The generic skin fitted to a scan.

    mesh: TriMesh, the generic skin's faces on the registered vertices ((n, 3) float64 metres, scan's frame).
    initial: (4, 4) float64, the landmark map (similarity or affine) the registration started from.
    landmarks: name -> (3,) float64 metres, the generic landmarks carried by the registered mesh (same faces and
    barycentric coordinates). report: dict (register_generic's docstring).
    """

    mesh: TriMesh
    initial: np.ndarray
    landmarks: dict[str, np.ndarray]
    report: dict[str, Any]


def _apply(A, p):
    return p @ A[:3, :3].T + A[:3, 3]


def face_region(points: np.ndarray, landmarks: Mapping[str, npt.ArrayLike]) -> np.ndarray:
    """Which points (q, 3) metres, head frame (+Z up, -Y forward, +X the subject's left), lie on the face.

    The face is the box, in the frame of the landmarks, from FACE_MARGIN_SIDE_M outside the outer eye corners
    (left/right), FACE_MARGIN_TOP_M above the eye corners (the brows and lower forehead) to FACE_MARGIN_BOTTOM_M
    below the chin (up/down), and from the front of the head back to FACE_MARGIN_BACK_M behind the outer eye corners
    (front/back); left/right is the outer eye corners' direction, up is the chin-to-eyes direction made
    perpendicular to it, front is their cross product. Needs eye_outer_L, eye_outer_R, chin and nose_tip. Returns
    (q,) bool.
    """
    missing = [k for k in FACE_REGION_LANDMARKS if k not in landmarks]
    if missing:
        raise MimeticError(f"face region: landmarks missing: {', '.join(missing)}")
    lm = {k: np.asarray(landmarks[k], float).reshape(3) for k in FACE_REGION_LANDMARKS}
    left = lm["eye_outer_L"] - lm["eye_outer_R"]
    left /= np.linalg.norm(left)
    eyes = 0.5 * (lm["eye_outer_L"] + lm["eye_outer_R"])
    up = eyes - lm["chin"]
    up -= (up @ left) * left
    up /= np.linalg.norm(up)
    back = np.cross(up, left)          # +X left, +Z up: back = up x left is +Y, away from the face
    if (lm["nose_tip"] - eyes) @ back > 0:
        back = -back
    d = np.asarray(points, float) - eyes
    x, z, y = d @ left, d @ up, d @ back
    half = 0.5 * float((lm["eye_outer_L"] - lm["eye_outer_R"]) @ left) + FACE_MARGIN_SIDE_M
    z_chin = float((lm["chin"] - eyes) @ up) - FACE_MARGIN_BOTTOM_M
    return (np.abs(x - 0.0) <= half) & (z <= FACE_MARGIN_TOP_M) & (z >= z_chin) & (y <= FACE_MARGIN_BACK_M)


# --- the linear least-squares step (Amberg et al. eq. 5-12), matrix-free ---------------------------------------------

class _System(NamedTuple):
    start: np.ndarray        # (n + 1,) int64 CSR offsets of each vertex's neighbours
    nbr: np.ndarray          # (2 e,) int64 neighbours
    ew: np.ndarray           # (2 e,) float64 stiffness multiplier of each (directed copy of an) edge
    vh: np.ndarray           # (n, 4) homogeneous template vertices (normalised coordinates)
    lm_vertices: np.ndarray  # (k, 3) int64 vertices of each landmark's face
    lm_coeff: np.ndarray     # (k, 3, 4): sqrt(weight) x barycentric weight x the homogeneous vertex
    g2: np.ndarray           # (4,) diagonal of G^2


_kernel = LazyKernels(globals(), fastmath=False)


@_kernel
def _normal_product(start, nbr, ew, g2, vh, w2, alpha2, beta2, lmv, lmc, X, out):
    """out = (A^T A) X for Amberg et al.'s A = [alpha M (x) G; W D; beta D_L] (their eq. 8-12), X (n, 4, 3)."""
    n = X.shape[0]
    for i in range(n):
        for r in range(4):
            for j in range(3):
                acc = 0.0
                for s in range(start[i], start[i + 1]):
                    acc += ew[s] * (X[i, r, j] - X[nbr[s], r, j])
                out[i, r, j] = alpha2 * g2[r] * acc
        for j in range(3):
            dx = vh[i, 0] * X[i, 0, j] + vh[i, 1] * X[i, 1, j] + vh[i, 2] * X[i, 2, j] + vh[i, 3] * X[i, 3, j]
            dx *= w2[i]
            for r in range(4):
                out[i, r, j] += dx * vh[i, r]
    if beta2 > 0.0:
        for k in range(lmv.shape[0]):
            for j in range(3):
                p = 0.0
                for c in range(3):
                    for r in range(4):
                        p += lmc[k, c, r] * X[lmv[k, c], r, j]
                for c in range(3):
                    for r in range(4):
                        out[lmv[k, c], r, j] += beta2 * lmc[k, c, r] * p


@_kernel
def _precondition(P, r, z):
    """z = P r per vertex (P (n, 4, 4) inverse diagonal blocks)."""
    for i in range(r.shape[0]):
        for a in range(4):
            for j in range(3):
                acc = 0.0
                for b in range(4):
                    acc += P[i, a, b] * r[i, b, j]
                z[i, a, j] = acc


@_kernel
def _column_dots(a, b, out):
    for j in range(3):
        out[j] = 0.0
    for i in range(a.shape[0]):
        for r in range(4):
            for j in range(3):
                out[j] += a[i, r, j] * b[i, r, j]


@_kernel
def _cg(start, nbr, ew, g2, vh, w2, alpha2, beta2, lmv, lmc, P, rhs, X, tol, max_iter):
    """Conjugate gradients on (A^T A) X = rhs from X (updated in place), the three columns x, y, z as three systems
    sharing the matrix; block-Jacobi preconditioned (P). Returns (iterations, worst relative residual)."""
    r = np.empty_like(X)
    z = np.empty_like(X)
    q = np.empty_like(X)
    _normal_product(start, nbr, ew, g2, vh, w2, alpha2, beta2, lmv, lmc, X, q)
    r[:] = rhs - q
    _precondition(P, r, z)
    p = z.copy()
    bb = np.empty(3)
    rz = np.empty(3)
    rr = np.empty(3)
    pq = np.empty(3)
    _column_dots(rhs, rhs, bb)
    _column_dots(r, z, rz)
    _column_dots(r, r, rr)
    for j in range(3):
        if bb[j] <= 0.0:
            bb[j] = 1.0
    it = 0
    worst = 0.0
    for j in range(3):
        worst = max(worst, np.sqrt(rr[j] / bb[j]))
    while it < max_iter and worst > tol:
        _normal_product(start, nbr, ew, g2, vh, w2, alpha2, beta2, lmv, lmc, p, q)
        _column_dots(p, q, pq)
        step = np.zeros(3)
        for j in range(3):
            if pq[j] > 0.0:
                step[j] = rz[j] / pq[j]
        for i in range(X.shape[0]):
            for a in range(4):
                for j in range(3):
                    X[i, a, j] += step[j] * p[i, a, j]
                    r[i, a, j] -= step[j] * q[i, a, j]
        _precondition(P, r, z)
        rz_old = rz.copy()
        _column_dots(r, z, rz)
        _column_dots(r, r, rr)
        for i in range(X.shape[0]):
            for a in range(4):
                for j in range(3):
                    ratio = rz[j] / rz_old[j] if rz_old[j] > 0.0 else 0.0
                    p[i, a, j] = z[i, a, j] + ratio * p[i, a, j]
        worst = 0.0
        for j in range(3):
            worst = max(worst, np.sqrt(rr[j] / bb[j]))
        it += 1
    return it, worst


def _lm_adjoint(sys_, R, n):
    """D_L^T R: (n, 4, 3) from per-landmark rows R (k, 3)."""
    out = np.zeros((n, 4, 3))
    contrib = np.einsum("kcr,kj->kcrj", sys_.lm_coeff, R)
    np.add.at(out, sys_.lm_vertices.ravel(), contrib.reshape(-1, 4, 3))
    return out


def _preconditioner(sys_, alpha2, w2, beta2):
    """Inverse of the 4 x 4 diagonal blocks of A^T A (block Jacobi), (n, 4, 4)."""
    n = len(sys_.vh)
    degree = np.bincount(np.repeat(np.arange(n), np.diff(sys_.start)), weights=sys_.ew, minlength=n)
    blocks = alpha2 * degree[:, None, None] * np.diag(sys_.g2)[None]
    blocks = blocks + w2[:, None, None] * np.einsum("nr,ns->nrs", sys_.vh, sys_.vh)
    if beta2 > 0 and len(sys_.lm_vertices):
        for c in range(3):
            q = sys_.lm_coeff[:, c]
            np.add.at(blocks, sys_.lm_vertices[:, c], beta2 * np.einsum("kr,ks->krs", q, q))
    # A vertex with no data term and no neighbour would make its block singular; the tiny ridge keeps it invertible.
    blocks += 1e-12 * np.eye(4)[None]
    return np.ascontiguousarray(np.linalg.inv(blocks))


def _solve(sys_, alpha2, w2, beta2, rhs, X0):
    """(A^T A) X = rhs by _cg from X0. Returns (X, iterations, relative residual)."""
    _kernel.compile()
    X = np.ascontiguousarray(X0, dtype=np.float64).copy()
    P = _preconditioner(sys_, alpha2, w2, beta2)
    it, res = _cg(sys_.start, sys_.nbr, sys_.ew, sys_.g2, sys_.vh, np.ascontiguousarray(w2, dtype=np.float64),
                  float(alpha2), float(beta2), sys_.lm_vertices, sys_.lm_coeff, P, np.ascontiguousarray(rhs), X,
                  CG_TOL, CG_MAX_ITER)
    return X, int(it), float(res)


# --- correspondences --------------------------------------------------------------------------------------------------

def _scan_boundary_faces(scan):
    edges, counts = edges_with_counts(scan.faces)
    on_boundary = np.zeros(len(scan.vertices), bool)
    on_boundary[edges[counts == 1].ravel()] = True
    return on_boundary[scan.faces].any(axis=1)


def _correspondences(v, f, scan, bvh, scan_normals, boundary_face, data_ok):
    """Closest scan points u (n, 3) of the vertices v and weights w (n,) in {0, 1}, with rejection counts."""
    u, d, fi = closest_points(scan.vertices, scan.faces, v, bvh=bvh)
    n_t = vertex_normals(v, f)
    cos = np.einsum("ij,ij->i", n_t, scan_normals[fi])
    bad_normal = cos < np.cos(np.radians(MAX_NORMAL_DEG))
    at_boundary = boundary_face[fi]
    ok = data_ok & ~bad_normal & ~at_boundary
    limit = REJECT_MAX_M
    if ok.any():
        limit = min(REJECT_MAX_M, REJECT_FACTOR * float(np.median(d[ok])) + REJECT_SLACK_M)
    far = d > limit
    ok &= ~far
    counts = {"normal": int((data_ok & bad_normal).sum()), "scan_boundary": int((data_ok & at_boundary).sum()),
              "far": int((data_ok & far).sum()), "used": int(ok.sum())}
    return u, ok.astype(float), counts


def _bad_faces(v, f, n_initial, angle_initial):
    """Faces turned over (normal more than 90 degrees from the initial map's) or collapsed to a sliver (minimum angle
    below SLIVER_DEG where the initial one was above it): (m,) bool."""
    turned = np.einsum("ij,ij->i", face_normals(v, f), n_initial) < 0
    ang = min_angles_deg(v, f)
    return turned | ((ang < SLIVER_DEG) & (angle_initial >= SLIVER_DEG))


def _check_mesh(mesh, what):
    v = np.asarray(mesh.vertices)
    if len(v) == 0 or len(mesh.faces) == 0:
        raise MimeticError(f"generic-to-scan registration: the {what} '{mesh.name}' is empty")
    if not np.isfinite(v).all():
        raise MimeticError(f"generic-to-scan registration: the {what} '{mesh.name}' has non-finite vertices")


def initial_map(generic_landmarks: Mapping[str, npt.ArrayLike], scan_landmarks: Mapping[str, npt.ArrayLike],
                weights: Mapping[str, float] | None = None, mode: str = "affine") -> tuple[np.ndarray, dict[str, Any]]:
    """The landmark map of the generic head onto the scan: (4, 4) float64 and its fit report (core.fitting.affine).

    generic_landmarks, scan_landmarks: name -> (3,) metres; the names in both are paired (at least 4 for "affine",
    3 for "similarity"). weights: optional name -> weight. mode: "similarity" or "affine" (the similarity is fitted
    first either way and reported as "similarity"; with fewer than 6 pairs the affine falls back to it).
    """
    names = sorted(k for k in scan_landmarks if k in generic_landmarks)
    if mode not in ("similarity", "affine"):
        raise MimeticError(f"generic-to-scan registration: unknown initial map '{mode}' (similarity or affine)")
    if len(names) < 3:
        raise MimeticError(f"generic-to-scan registration: only {len(names)} landmarks are shared by the generic "
                           f"head and the scan ({', '.join(names) or 'none'}); at least 3 are needed")
    src = np.array([np.asarray(generic_landmarks[k], float).reshape(3) for k in names])
    dst = np.array([np.asarray(scan_landmarks[k], float).reshape(3) for k in names])
    w = None if weights is None else np.array([float(weights.get(k, 1.0)) for k in names])
    S, sim = fit_similarity(src, dst, w, names)
    report: dict[str, Any] = {"names": names, "similarity": sim, "mode": "similarity"}
    if mode == "affine" and len(names) >= 6:
        A, aff = fit_affine(src, dst, w, names)
        report.update(affine=aff, mode="affine")
        return A, report
    return S, report


def register_generic(generic: TriMesh, scan: TriMesh, generic_landmarks: Mapping[str, npt.ArrayLike],
                     scan_landmarks: Mapping[str, npt.ArrayLike] | None = None, *,
                     landmark_weights: Mapping[str, float] | None = None, initial: np.ndarray | None = None,
                     initial_mode: str = "affine", stiffness: Sequence[float] = STIFFNESS,
                     scan_bvh: TriangleBvh | None = None, measure: TriMesh | None = None,
                     data_mask: np.ndarray | None = None) -> Registration:
    """Fit the generic skin to a scan: landmark map, then optimal-step non-rigid ICP (module docstring).

    generic: the generic head's skin, TriMesh, metres, head frame. scan: the scanned skin, TriMesh, metres, same
    frame convention. generic_landmarks: name -> (3,) metres on the generic skin (Head.landmark_positions()).
    scan_landmarks: name -> (3,) metres on the scan (the fixture names); they give the initial map (unless `initial`
    is given) and landmark terms in the non-rigid steps. landmark_weights: name -> weight (default 1; e.g. lower for
    estimated landmarks). initial: optional (4, 4) map of the generic onto the scan (then scan_landmarks may be
    None or partial). initial_mode: "affine" or "similarity". stiffness: the alpha schedule. scan_bvh: optional BVH
    of scan. measure: optional mesh to measure the distance against (e.g. the full scan when `scan` is a decimated
    copy; default scan). data_mask: optional (n,) bool, the generic vertices that get closest-point data terms
    (default all but the openings' rims; the rims never get one); the others follow through the stiffness.
    Returns a Registration; report: initial (the landmark fit), steps (per stiffness: alpha, beta, inner steps, CG
    iterations, worst CG residual, correspondences used and rejected by normal / scan_boundary / far),
    repair_rounds and stiffened_edges (the guard against turned triangles), landmark_terms, openings (rim lengths
    in vertices), landmark_error_mm (each landmark term's carried position to the scan's), register_seconds,
    seconds, and the measures of registration_report (face_rms_mm, face_max_mm, ..., inverted_triangles,
    min-angle statistics).
    Raises MimeticError for an empty or non-finite mesh, too few shared landmarks, or a non-finite result.
    """
    t0 = time.perf_counter()
    _check_mesh(generic, "generic skin")
    _check_mesh(scan, "scan")
    scan_landmarks = dict(scan_landmarks or {})
    if initial is None:
        if not scan_landmarks:
            raise MimeticError("generic-to-scan registration: give scan landmarks or an initial map")
        A, init_report = initial_map(generic_landmarks, scan_landmarks, landmark_weights, initial_mode)
    else:
        A = np.asarray(initial, float)
        if A.shape != (4, 4) or not np.isfinite(A).all() or not np.linalg.det(A[:3, :3]) > 0:
            raise MimeticError("generic-to-scan registration: the initial map must be a finite (4, 4) matrix that "
                               "does not mirror")
        init_report = {"mode": "given"}
    f = np.asarray(generic.faces, np.int64)
    v0 = _apply(A, np.asarray(generic.vertices, float))
    n = len(v0)
    # Normalised coordinates: centred on the mapped template, unit RMS radius.
    centre = v0.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((v0 - centre) ** 2, axis=1))))
    if not scale > 0:
        raise MimeticError(f"generic-to-scan registration: the generic skin '{generic.name}' has no extent")
    vn = (v0 - centre) / scale
    vh = np.ascontiguousarray(np.concatenate([vn, np.ones((n, 1))], axis=1))
    edges, _ = edges_with_counts(f)
    edges = edges.astype(np.int64)
    both = np.concatenate([edges, edges[:, ::-1]])
    both = both[np.lexsort((both[:, 1], both[:, 0]))]
    start = np.searchsorted(both[:, 0], np.arange(n + 1)).astype(np.int64)
    # Landmark terms: generic landmarks bound to the template's faces, paired with the scan's.
    bound, _ = bind_to_surface(TriMesh(v0, f, "template"),
                               {k: _apply(A, np.asarray(generic_landmarks[k], float)[None])[0]
                                for k in generic_landmarks if k in scan_landmarks})
    names = sorted(bound)
    lw = np.array([float((landmark_weights or {}).get(k, 1.0)) for k in names])
    lm_vertices = np.array([f[bound[k].face] for k in names], np.int64).reshape(-1, 3)
    lm_coeff = np.array([bound[k].bary[:, None] * vh[f[bound[k].face]] for k in names]).reshape(-1, 3, 4)
    lm_coeff = np.ascontiguousarray(lm_coeff * np.sqrt(lw)[:, None, None])
    lm_target = np.array([(np.asarray(scan_landmarks[k], float) - centre) / scale for k in names]).reshape(-1, 3)
    lm_target = lm_target * np.sqrt(lw)[:, None]
    sys_ = _System(start, np.ascontiguousarray(both[:, 1]), np.ones(len(both)), vh, lm_vertices, lm_coeff,
                   np.array([1.0, 1.0, 1.0, GAMMA ** 2]))
    # The openings' rims (every boundary loop of the generic skin) carry no data term.
    data_ok = np.ones(n, bool)
    if data_mask is not None:
        data_ok = np.asarray(data_mask, bool).reshape(-1).copy()
        if data_ok.shape != (n,):
            raise MimeticError(f"generic-to-scan registration: data_mask must be {n} booleans, got {data_ok.shape}")
    loops = boundary_loops(f)
    for loop in loops:
        data_ok[loop] = False
    bvh = scan_bvh if scan_bvh is not None else build_bvh(scan.vertices, scan.faces)
    scan_normals = face_normals(scan.vertices, scan.faces)
    boundary_face = _scan_boundary_faces(scan)
    X = np.zeros((n, 4, 3))
    X[:, :3, :] = np.eye(3)[None]
    v = v0.copy()
    steps: list[dict[str, Any]] = []
    near_rim = np.zeros(n, bool)
    for loop in loops:
        near_rim[loop] = True
    for _ring in range(RIM_RINGS):
        near_rim[f[near_rim[f].any(axis=1)].ravel()] = True
    rim_edge = near_rim[sys_.nbr] | near_rim[np.repeat(np.arange(n), np.diff(sys_.start))]

    def stage(alpha, beta, X, v):
        nonlocal sys_
        inner, iters, worst = 0, 0, 0.0
        counts: dict[str, int] = {}
        base = sys_.ew
        if alpha < RIM_ALPHA:
            # Edge weights scale alpha^2 per edge: (RIM_ALPHA / alpha)^2 keeps the rims' edges at RIM_ALPHA.
            sys_ = sys_._replace(ew=np.where(rim_edge, base * (RIM_ALPHA / alpha) ** 2, base))
        for _ in range(MAX_STEPS):
            u, w, counts = _correspondences(v, f, scan, bvh, scan_normals, boundary_face, data_ok)
            w2 = w * w
            rhs = (w2[:, None] * ((u - centre) / scale))[:, None, :] * vh[:, :, None]
            if names:
                rhs = rhs + beta * beta * _lm_adjoint(sys_, lm_target, n)
            X, it, res = _solve(sys_, alpha * alpha, w2, beta * beta, rhs, X)
            iters += it
            worst = max(worst, res)
            v_new = np.einsum("nr,nrj->nj", vh, X) * scale + centre
            if not np.isfinite(v_new).all():
                raise MimeticError(f"generic-to-scan registration of '{generic.name}' onto '{scan.name}': the solve "
                                   f"diverged at stiffness {alpha}")
            moved = float(np.sqrt(np.mean(np.sum((v_new - v) ** 2, axis=1)))) / scale
            v = v_new
            inner += 1
            if moved < STEP_TOL:
                break
        steps.append({"alpha": float(alpha), "beta": float(beta), "steps": inner, "cg_iterations": iters,
                      "cg_residual": worst, **counts})
        sys_ = sys_._replace(ew=base)
        return X, v

    beta = 0.0
    for alpha in stiffness:
        beta = LANDMARK_WEIGHT * max(alpha / stiffness[0], LANDMARK_FLOOR) if names else 0.0
        X, v = stage(alpha, beta, X, v)
    # Repair: where a triangle turned over or collapsed into a sliver, the last stage is rerun with the edges
    # around it REPAIR_GAIN times stiffer (a local raise of Amberg et al.'s alpha), until none is left.
    n_ini = face_normals(v0, f)
    angle0 = min_angles_deg(v0, f)
    repairs = 0
    for _ in range(REPAIR_ROUNDS):
        bad = _bad_faces(v, f, n_ini, angle0)
        if not bad.any():
            break
        near = np.zeros(n, bool)
        near[f[bad].ravel()] = True
        for _ring in range(2):
            near[f[near[f].any(axis=1)].ravel()] = True
        touched = near[sys_.nbr] | near[np.repeat(np.arange(n), np.diff(sys_.start))]
        sys_ = sys_._replace(ew=np.where(touched, sys_.ew * REPAIR_GAIN, sys_.ew))
        X, v = stage(stiffness[-1], beta, X, v)
        repairs += 1
    mesh = TriMesh(v, f, f"{generic.name} on {scan.name}")
    template_bound, _ = bind_to_surface(generic, {k: np.asarray(p, float).reshape(3)
                                                  for k, p in generic_landmarks.items()})
    landmarks = {k: b.position(mesh) for k, b in template_bound.items()}
    seconds = time.perf_counter() - t0
    report: dict[str, Any] = {"initial": init_report, "steps": steps, "register_seconds": seconds,
                              "repair_rounds": repairs, "stiffened_edges": int((sys_.ew > 1).sum() // 2),
                              "landmark_terms": names, "openings": [int(len(x)) for x in loops]}
    report.update(registration_report(mesh, measure if measure is not None else scan,
                                      TriMesh(v0, f, "initial"), generic, {**landmarks, **scan_landmarks}))
    if names:
        err = {k: float(np.linalg.norm(landmarks[k] - np.asarray(scan_landmarks[k], float)) * 1000) for k in names}
        report["landmark_error_mm"] = err
    report["seconds"] = time.perf_counter() - t0
    return Registration(mesh, A, landmarks, report)


def registration_report(result: TriMesh, scan: TriMesh, initial: TriMesh, generic: TriMesh,
                        landmarks: Mapping[str, npt.ArrayLike], per_mm2: float = 2.0) -> dict[str, Any]:
    """How well a registered mesh fits the scan over the face, and its triangles' shapes.

    result: the registered generic skin; scan: the scan (the full one); initial: the generic skin under the landmark
    map (same faces), for the orientation check; generic: the generic skin as built, for its angles; landmarks:
    name -> (3,) metres on the scan, for face_region. per_mm2: area samples per mm^2 of the result's face.
    Returns dict: face_rms_mm, face_max_mm, face_p99_mm, face_samples (result's face samples to the scan),
    scan_face_rms_mm, scan_face_max_mm (the scan's face vertices to the result: the detail the generic mesh does not
    carry; informative), inverted_triangles (faces whose normal turned more than 90 degrees from the initial map's),
    min_angle_deg, min_angle_p5_deg, min_angle_median_deg and the generic's generic_min_angle_p5_deg,
    generic_min_angle_median_deg, generic_min_angle_deg.
    """
    f = np.asarray(result.faces, np.int64)
    centroids = result.vertices[f].mean(axis=1)
    face = face_region(centroids, landmarks)
    out: dict[str, Any] = {}
    if face.any():
        pts, _ = sample_surface(result.vertices, f[face], per_mm2=per_mm2)
        err = distance_to_surface(pts, scan.vertices, scan.faces)
        out.update(face_rms_mm=err.rms_mm, face_max_mm=err.max_mm, face_p99_mm=err.p99_mm, face_samples=err.samples,
                   face_mean_mm=err.mean_mm, face_worst=[float(x) for x in err.worst])
        on_face = face_region(scan.vertices, landmarks)
        if on_face.any():
            back = distance_to_surface(scan.vertices[on_face], result.vertices, f)
            out.update(scan_face_rms_mm=back.rms_mm, scan_face_max_mm=back.max_mm, scan_face_p99_mm=back.p99_mm)
    else:
        out.update(face_rms_mm=float("nan"), face_max_mm=float("nan"), face_samples=0)
    n_res = face_normals(result.vertices, f)
    n_ini = face_normals(initial.vertices, f)
    out["inverted_triangles"] = int((np.einsum("ij,ij->i", n_res, n_ini) < 0).sum())
    ang = min_angles_deg(result.vertices, f)
    ang0 = min_angles_deg(generic.vertices, f)
    out.update(min_angle_deg=float(ang.min()), min_angle_p5_deg=float(np.percentile(ang, 5)),
               min_angle_median_deg=float(np.median(ang)), generic_min_angle_deg=float(ang0.min()),
               generic_min_angle_p5_deg=float(np.percentile(ang0, 5)),
               generic_min_angle_median_deg=float(np.median(ang0)),
               face_triangles=int(face.sum()))
    return out
