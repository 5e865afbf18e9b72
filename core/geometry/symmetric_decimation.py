"""Left/right symmetric decimation: a cage whose triangulation is its own mirror image across the plane x = x0 of
the head frame (+X the subject's left), so that left and right get the same resolution and the same triangles
(issue 11, "optional left/right symmetry"; paper §3.1 decimation).

The mesh is cut exactly along the plane (crossing triangles split at interpolated points on it, after vertices
within a tiny tolerance are snapped onto it and corners right beside a crossing slid along their edge onto it, so no
slivers are left beside the cut) and the x >= x0 half is decimated by core.geometry.decimation.decimate to half the
triangles. The cut is an open boundary there, and
decimate keeps boundary vertices on their boundary polyline (collapses slide along it, the fitting leaves them
alone), so the seam stays in the plane; it is snapped onto it exactly. The half is then mirrored (winding reversed)
and welded along the seam, which makes the topology exactly mirror-symmetric. A scan is never exactly symmetric, so
each mirrored vertex is then moved onto the original's right side: to the closest point of the original surface plus
its left twin's own offset from the surface, mirrored (the decimation places vertices slightly off the surface to
balance the chords; the twin's offset keeps that balance), then fitted to the original by least squares, the seam
vertices with them within the plane. A move that would fold a face or sharpen it far past its mirror image is
scaled back. The result is verified like decimate's, one-sided from dense area-uniform samples of the ORIGINAL
whole mesh (core.geometry.surface_error); with a bound given, a violation reruns the half with a tighter bound and
finally raises MimeticError.
"""

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import MimeticError
from .mesh import face_normals, manifold_problems, vertex_normals
from .mesh_quality import min_angles_deg, quality_report
from .proximity import build_bvh, closest_points
from .surface_error import distance_to_surface, sample_surface

# Vertices closer to the plane than this fraction of the median edge (and never more than _SNAP_MAX_M) are moved
# onto it before cutting: a crossing point that close to a corner would leave a sliver.
_SNAP_FRACTION = 0.01
_SNAP_MAX_M = 1e-5
# A crossing nearer than this fraction of its edge to a corner moves that corner along the edge onto the plane
# instead (passes: a moved corner's other crossings change).
_SLIDE_FRACTION = 0.2
_SLIDE_PASSES = 3
# A boundary vertex of the decimated half this close to the plane is on the seam (decimate slides seam vertices along
# seam edges, which keeps them in the plane to rounding).
_SEAM_TOLERANCE_M = 1e-7
# Reruns of the half with a tighter bound when the whole misses it: the miss sets the tightening, by no more than
# _RETRY_MIN_FACTOR at once (the miss is the right side's, which a finer half only helps indirectly).
_MAX_RETRIES = 3
_RETRY_SAFETY = 0.97
_RETRY_MIN_FACTOR = 0.8
# A rerun that does not bring the miss below this fraction of the one before ends the reruns.
_RETRY_PROGRESS = 0.95
# A fitted face may turn at most this far from where the exact mirror image had it (a fold, not the scan's own
# asymmetry, which the fitting is there to follow), and its minimum angle may fall to no less than this fraction of
# that face's; beyond, the moves of its corners are scaled back (halved, then zero). Measured at 3.5k triangles on
# Igea: 30 deg and 0.5 held most moves back (max error 5.0 mm); these give 3.0 mm (3.4 mm with the floor below)
# with the same 5th-percentile minimum angle.
_MAX_TURN_DEG = 85.0
_MIN_ANGLE_KEPT = 0.3
# ... and no fitted face ends sharper than the floor (degrees; min_angle_deg, by default decimate's default) unless it
# was already: measured at 3.5k triangles, the minimum angle stays 10 deg instead of 3.4 (Igea), 7.1 (Lee Perry-Smith).
_ANGLE_FLOOR_DEG = 10.0
_BACKOFF_STEPS = 6
# The fitting of the right side and the seam: rounds, the Jacobi step's damping, samples per mm^2 of the original.
_FIT_ITERATIONS = 6
_FIT_DAMPING = 0.8
_FIT_PER_MM2 = 0.5
# ... and the tangential pull back toward the exact mirror image in each step (Hoppe et al.'s spring term, toward
# the left half's triangle shapes rather than the neighbours' centroid, so that a symmetric scan stays symmetric):
# measured at 3.5k triangles, Lee Perry-Smith's max error 1.63 mm without, 1.44 mm with (Igea 3.40, 3.65 mm).
_FIT_SPRING = 0.1


def _mirror(points: np.ndarray, x0: float) -> np.ndarray:
    out = np.array(points, dtype=np.float64, copy=True)
    out[..., 0] = 2.0 * x0 - out[..., 0]
    return out


def split_at_plane(vertices: np.ndarray, faces: np.ndarray, x0: float,
                   snap_m: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The part of a triangle mesh on the side x >= x0 of the plane x = x0, cut exactly along the plane.

    vertices: (n, 3) float64 metres. faces: (m, 3) int, counter-clockwise. x0: metres. snap_m: vertices within this
    distance of the plane are moved onto it first (metres; default 1% of the median edge, at most 0.01 mm); then a
    vertex whose edge crosses the plane within _SLIDE_FRACTION of the edge from it slides along that edge onto the
    plane (staying on the surface), so that no crossing point falls next to a corner and leaves a sliver. A triangle
    crossing the plane is cut at the points where its edges cross it (one point per edge, shared by both faces of
    the edge); its x >= x0 piece is kept (a quadrilateral split along the diagonal that gives the larger minimum
    angle). Faces lying in the plane are dropped.
    Returns (vertices (k, 3) float64 metres, faces (t, 3) int64 with the input's orientation, ends (k, 2) int64 and
    t (k,) float64: vertex i is (1 - t) vertices[ends[i, 0]] + t vertices[ends[i, 1]] of the input after snapping
    and sliding, so per-vertex data interpolates the same way; a slid vertex keeps its own). Raises MimeticError
    when no face lies on that side.
    """
    v = np.array(vertices, dtype=np.float64, copy=True)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        raise MimeticError("plane split: the mesh has no faces")
    if snap_m is None:
        # Over the faces' sides (interior edges twice): the same median to a few per cent, without sorting edges.
        median = float(np.median(np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=2)))
        snap_m = min(_SNAP_FRACTION * median, _SNAP_MAX_M)
    s = v[:, 0] - x0
    near = np.abs(s) <= snap_m
    v[near, 0] = x0
    s[near] = 0.0
    sign = np.sign(s).astype(np.int64)
    n = len(v)
    for _ in range(_SLIDE_PASSES):
        cut, e_lo, e_hi, t = _crossings(f, sign, s, n)
        close = (t < _SLIDE_FRACTION) | (t > 1.0 - _SLIDE_FRACTION)
        if not close.any():
            break
        # A crossing this near a corner would leave a sliver: the corner slides along that edge onto the plane
        # instead (it stays on the surface, on its edge; the nearest of its crossings when it has several).
        end = np.where(t < 0.5, e_lo, e_hi)[close]
        p = v[e_lo[close]] + t[close, None] * (v[e_hi[close]] - v[e_lo[close]])
        order = np.lexsort((np.linalg.norm(p - v[end], axis=1), end))
        _, first = np.unique(end[order], return_index=True)
        pick = order[first]
        v[end[pick]] = p[pick]
        v[end[pick], 0] = x0
        s[end[pick]] = 0.0
        sign[end[pick]] = 0
    sf = sign[f]
    whole = f[(sf > 0).any(axis=1) & ~(sf < 0).any(axis=1)]
    cut, e_lo, e_hi, t = _crossings(f, sign, s, n)
    keys = e_lo * n + e_hi
    new = v[e_lo] + t[:, None] * (v[e_hi] - v[e_lo])
    new[:, 0] = x0

    def point(a, b):
        return n + np.searchsorted(keys, np.minimum(a, b) * n + np.maximum(a, b))

    all_v = np.concatenate([v, new])
    pieces = [whole]
    # Rotate each cut face so that its lone corner (the one whose sign no other corner shares) comes first.
    for pattern in ((1, -1, -1), (-1, 1, 1), (0, 1, -1), (0, -1, 1)):
        for r in range(3):
            rot = np.roll(cut, -r, axis=1)
            sel = rot[(sign[rot] == pattern).all(axis=1)]
            if len(sel) == 0:
                continue
            a, b, c = sel[:, 0], sel[:, 1], sel[:, 2]
            if pattern == (1, -1, -1):
                pieces.append(np.column_stack([a, point(a, b), point(a, c)]))
            elif pattern == (0, 1, -1):
                pieces.append(np.column_stack([a, b, point(b, c)]))
            elif pattern == (0, -1, 1):
                pieces.append(np.column_stack([a, point(b, c), c]))
            else:
                ab, ca = point(a, b), point(c, a)
                one = (np.column_stack([ab, b, c]), np.column_stack([ab, c, ca]))
                two = (np.column_stack([ab, b, ca]), np.column_stack([b, c, ca]))
                q1 = np.minimum(min_angles_deg(all_v, one[0]), min_angles_deg(all_v, one[1]))
                q2 = np.minimum(min_angles_deg(all_v, two[0]), min_angles_deg(all_v, two[1]))
                better = q1 >= q2
                pieces.append(np.concatenate([one[0][better], one[1][better], two[0][~better], two[1][~better]]))
    half = np.concatenate(pieces)
    if len(half) == 0:
        raise MimeticError(f"plane split: no part of the mesh lies on the side x >= {x0 * 1e3:.3f} mm")
    ends = np.concatenate([np.column_stack([np.arange(n), np.arange(n)]), np.column_stack([e_lo, e_hi])])
    tt = np.concatenate([np.zeros(n), t])
    used = np.zeros(len(all_v), bool)
    used[half.ravel()] = True
    remap = np.cumsum(used) - 1
    return all_v[used], remap[half], ends[used], tt[used]


def _crossings(f, sign, s, n):
    """The faces of f (m, 3) that cross the plane (corners of both signs), and their crossed edges, each once:
    (cut faces (c, 3), e_lo (e,), e_hi (e,) with e_lo * n + e_hi ascending, t (e,): the crossing's fraction of
    the way from e_lo to e_hi by the signed distances s (n,))."""
    sf = sign[f]
    cut = f[(sf > 0).any(axis=1) & (sf < 0).any(axis=1)]
    ea = np.concatenate([cut[:, [0, 1]], cut[:, [1, 2]], cut[:, [2, 0]]])
    ea = ea[sign[ea[:, 0]] * sign[ea[:, 1]] < 0]
    lo, hi = ea.min(axis=1), ea.max(axis=1)
    _, first = np.unique(lo * n + hi, return_index=True)
    e_lo, e_hi = lo[first], hi[first]
    return cut, e_lo, e_hi, s[e_lo] / (s[e_lo] - s[e_hi])


def mirror_plane_x(vertices: np.ndarray, faces: np.ndarray, iterations: int = 12, samples: int = 20000) -> float:
    """An estimate of the mirror plane x = x0 of a roughly left/right-symmetric mesh in the head frame, metres.

    vertices: (n, 3) float64 metres. faces: (m, 3) int. Starting from the middle of the x range, points of the mesh
    (up to `samples` vertices) are mirrored, their closest points on the mesh found, and x0 moved by the point-to-plane
    least-squares step (the mirror moves with 2 dx0), over the points nearer than three times the median distance,
    `iterations` times. Returns x0, metres.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        raise MimeticError("symmetry plane: the mesh has no faces")
    used = np.unique(f)
    p = v[used[np.linspace(0, len(used) - 1, min(samples, len(used))).astype(np.int64)]]
    if not np.isfinite(p).all():
        raise MimeticError("symmetry plane: the mesh has vertices that are not finite")
    x0 = 0.5 * float(p[:, 0].min() + p[:, 0].max())
    bvh = build_bvh(v, f)
    normals = face_normals(v, f)
    for _ in range(iterations):
        m = _mirror(p, x0)
        q, d, face = closest_points(v, f, m, bvh=bvh)
        keep = d <= 3.0 * max(float(np.median(d)), 1e-9)
        nrm = normals[face[keep]]
        r = np.einsum("ij,ij->i", nrm, q[keep] - m[keep])
        den = 2.0 * float(np.sum(nrm[:, 0] ** 2))
        if den <= 0.0:
            break
        step = float(np.sum(nrm[:, 0] * r)) / den
        x0 += step
        if abs(step) < 1e-7:
            break
    return x0


def _boundary_edges(faces, n):
    """(b, 2) int64: the edges of faces (m, 3) over n vertices that only one face uses."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key, counts = np.unique(e.min(axis=1) * n + e.max(axis=1), return_counts=True)
    once = key[counts == 1]
    return np.column_stack([once // n, once % n])


def _seam(faces, vertices, x0):
    """The half's seam: its boundary edges with both ends in the plane. Returns (seam vertex mask (k,), the largest
    distance of those vertices from the plane, metres, before they are snapped onto it)."""
    bnd = _boundary_edges(faces, len(vertices))
    on = np.abs(vertices[:, 0] - x0) <= _SEAM_TOLERANCE_M
    seam_edges = bnd[on[bnd[:, 0]] & on[bnd[:, 1]]]
    mask = np.zeros(len(vertices), bool)
    mask[seam_edges.ravel()] = True
    offset = float(np.abs(vertices[mask, 0] - x0).max()) if mask.any() else 0.0
    return mask, offset


def _bad_faces(out_v, faces, ref_n, limit):
    """(t,) bool: faces of out_v that turned more than _MAX_TURN_DEG from ref_n (t, 3) unit normals, or whose
    minimum angle fell below limit (t,) degrees."""
    turned = np.einsum("ij,ij->i", face_normals(out_v, faces), ref_n) < math.cos(math.radians(_MAX_TURN_DEG))
    return turned | (min_angles_deg(out_v, faces) < limit)


def _checked_move(out_v, faces, movable, target, ref_n, limit):
    """Move out_v[movable] toward target (p, 3) in place, halving the moves of the corners of faces (t, 3) that
    _bad_faces flags until none is (zero at last). Returns how many moves were scaled back."""
    start = out_v[movable].copy()
    move = target - start
    scale = np.ones(len(movable))
    slot = np.full(len(out_v), -1)
    slot[movable] = np.arange(len(movable))
    for step in range(_BACKOFF_STEPS + 1):
        out_v[movable] = start + scale[:, None] * move
        bad = slot[faces[_bad_faces(out_v, faces, ref_n, limit)].ravel()]
        bad = np.unique(bad[bad >= 0])
        if len(bad) == 0:
            break
        scale[bad] = 0.0 if step >= _BACKOFF_STEPS - 1 else 0.5 * scale[bad]
    return int(np.sum(scale < 1.0))


def _fit_other_side(out_v, out_f, left, right, seam, x0, v, f, bvh, points, floor_deg):
    """Move the mirrored vertices out_v[right] onto the original (v, f), and the seam vertices out_v[seam] within
    the plane, in place. First each right vertex goes to its closest point of the original plus its twin
    out_v[left]'s own offset from the original, mirrored; then _FIT_ITERATIONS rounds of the fitting of Hoppe et al.
    1993 ("Mesh optimization", the E_dist term): points (q, 3) of the original, both sides, are projected onto the
    result and each right or seam vertex goes (a damped Jacobi step) to the least-squares position of the points on
    its faces, plus a tangential pull back toward the exact mirror image (_FIT_SPRING), a seam vertex with its x
    kept at x0 (the coordinates separate, so that is the constrained optimum).
    decimate holds the seam fixed as a boundary; in the whole it is interior and, like any vertex, sits best a
    little off the surface to balance its chords. The whole's own boundary stays where decimate put it (its mirror
    images only follow the closest point). Every move is checked against folding and sharpening relative to
    the result before fitting (_checked_move). Returns how many moves were scaled back."""
    n_half = len(out_f) // 2
    mf = out_f[n_half:]
    ref_n = face_normals(out_v, out_f)
    ref_angle = min_angles_deg(out_v, out_f)
    # No face sharper than _MIN_ANGLE_KEPT of its angle before, nor than the floor unless it was already.
    limit = np.maximum(_MIN_ANGLE_KEPT * ref_angle, np.minimum(floor_deg, ref_angle))
    start = out_v.copy()
    twin = out_v[left]
    c_twin, _, _ = closest_points(v, f, twin, bvh=bvh)
    c_right, _, _ = closest_points(v, f, out_v[right], bvh=bvh)
    scaled = _checked_move(out_v, mf, right, c_right + _mirror(twin - c_twin, 0.0), ref_n[n_half:],
                           limit[n_half:])
    # The whole's own boundary (a neck cut, the openings) stays put, as decimate keeps it.
    rim = np.zeros(len(out_v), bool)
    rim[_boundary_edges(out_f, len(out_v)).ravel()] = True
    seam_in = np.nonzero(seam & ~rim[:len(seam)])[0]
    movable = np.concatenate([seam_in, right[~rim[right]]])
    on_seam = np.zeros(len(movable), bool)
    on_seam[:len(seam_in)] = True
    home = start[movable]
    slot = np.full(len(out_v), -1)
    slot[movable] = np.arange(len(movable))
    for _ in range(_FIT_ITERATIONS):
        q, _, face = closest_points(out_v, out_f, points)
        b = _barycentrics(out_v[out_f[face]], q)
        corners = out_f[face]
        num = np.zeros((len(movable), 3))
        den = np.zeros(len(movable))
        fitted = b[:, :, None] * out_v[corners]                         # (q, 3, 3): each corner's share of q
        for k in range(3):
            s = slot[corners[:, k]]
            ok = s >= 0
            # What the point asks of corner k with the other two corners held: p minus their share.
            rest = points[ok] - (fitted[ok].sum(axis=1) - fitted[ok, k])
            np.add.at(num, s[ok], b[ok, k, None] * rest)
            np.add.at(den, s[ok], b[ok, k] ** 2)
        has = den > 1e-12 * max(float(den.max()), 1e-300)
        target = out_v[movable].copy()
        target[has] = num[has] / den[has, None]
        target = out_v[movable] + _FIT_DAMPING * (target - out_v[movable])
        # Tangentially, back toward the exact mirror image: the data term moves the vertices across the surface
        # mostly, and the mirror image has the left half's (decimate's) triangle shapes.
        pull = home - out_v[movable]
        nrm = vertex_normals(out_v, out_f)[movable]
        pull -= np.einsum("ij,ij->i", pull, nrm)[:, None] * nrm
        target += _FIT_SPRING * pull
        target[on_seam, 0] = x0
        scaled += _checked_move(out_v, out_f, movable, target, ref_n, limit)
    return scaled


def _barycentrics(tri, p):
    """(q, 3) barycentric coordinates of points p (q, 3) lying on triangles tri (q, 3, 3), from the areas they
    span with each side (a degenerate triangle gives its first corner)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.einsum("ij,ij->i", n, n)
    safe = np.where(nn > 0, nn, 1.0)
    u = np.einsum("ij,ij->i", np.cross(c - b, p - b), n) / safe
    w = np.einsum("ij,ij->i", np.cross(a - c, p - c), n) / safe
    out = np.clip(np.column_stack([u, w, 1.0 - u - w]), 0.0, 1.0)
    out[nn <= 0] = (1.0, 0.0, 0.0)
    return out / out.sum(axis=1, keepdims=True)


def symmetric_decimate(vertices: np.ndarray, faces: np.ndarray, x0: float, decimate: Callable[..., Any], *,
                       triangles: int | None = None, max_error_mm: float | None = None,
                       weights: np.ndarray | None = None, fit_other_side: bool = True,
                       **options: Any) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Decimate a mesh into a cage whose triangulation is mirror-symmetric across the plane x = x0 (module docstring).

    vertices: (n, 3) float64 metres, head frame (+X the subject's left). faces: (m, 3) int, counter-clockwise; a
    manifold that crosses the plane. x0: the plane, metres (mirror_plane_x estimates it). triangles: the whole
    result's count (the half gets triangles // 2, so the result has an even count at most `triangles`).
    max_error_mm: the bound from the original whole surface to the result, millimetres, verified on dense samples of
    the original; the half is decimated to it and, when the whole misses it (the scan's own asymmetry adds to the
    right side's error), rerun up to _MAX_RETRIES times with the bound tightened by the miss; then MimeticError.
    weights: (n,) per-vertex collapse weights as decimate's (interpolated onto the cut). fit_other_side: move the
    mirrored vertices onto the original's right side (False: an exact mirror image of the left half). options: the
    rest of decimate's keywords (max_edge_mm, min_angle_deg, max_normal_change_deg, fit), passed to the half, and
    verify (default True; False skips both verifications, the errors are then nan and the bound rests on the half's
    tracked points alone, not on the right side).
    Returns (vertices (k, 3) float64 metres, faces (t, 3) int32 (the half's faces, then their mirrors in the same
    order, so face i + t/2 is the mirror of face i), report): decimate's keys for the whole result
    (triangles, vertices, max/mean/rms/p99_error_mm on dense samples of the original, quality) plus seconds,
    verify_seconds, retries, symmetry_plane_x_mm, seam_vertices (on the plane, shared by both sides), mirror_pairs
    (left vertices with a right twin), asymmetry_max_mm and asymmetry_rms_mm (how far the right vertices are from
    the exact mirror images of their left twins), seam_offset_mm (how far the seam was from the plane before it was
    snapped onto it), left_max_error_mm / right_max_error_mm (the verification split at the plane),
    scaled_back_moves (fitting moves shortened by the fold checks), half_bound_mm (the half's last bound) and the
    half's own report under "half"). Vertex order: the half's vertices (seam and left) as decimate gave them, then
    the right twins, vertex k_half + i the twin of the i-th non-seam half vertex.
    """
    verify = bool(options.pop("verify", True))
    floor_deg = options.get("min_angle_deg", _ANGLE_FLOOR_DEG) or 0.0
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise MimeticError(f"symmetric decimate: vertices must be (n, 3) and faces (m, 3), got {v.shape} and "
                           f"{f.shape}")
    if len(f) == 0:
        raise MimeticError("symmetric decimate: the mesh has no faces")
    if not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= len(v):
        raise MimeticError("symmetric decimate: a face refers to a vertex that does not exist")
    f = f.astype(np.int64)
    if not np.isfinite(v[np.unique(f)]).all():
        raise MimeticError("symmetric decimate: vertices are not finite (NaN or infinite coordinates)")
    if not np.isfinite(x0):
        raise MimeticError(f"symmetric decimate: the symmetry plane x = {x0} is not a finite position")
    if triangles is not None and not (int(triangles) == triangles and triangles >= 2):
        raise MimeticError(f"symmetric decimate: the triangle count must be a whole number of at least 2 (one per "
                           f"side), got {triangles}")
    x = v[np.unique(f), 0]
    if x.min() >= x0 or x.max() <= x0:
        raise MimeticError(f"symmetric decimate: the mesh does not cross the symmetry plane x = {x0 * 1e3:.2f} mm "
                           f"(it spans x = {x.min() * 1e3:.2f} to {x.max() * 1e3:.2f} mm); give the plane through "
                           f"the middle of the head")
    t_all = time.perf_counter()
    hv, hf, ends, tt = split_at_plane(v, f, x0)
    hw = None
    if weights is not None:
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if len(w) != len(v):
            raise MimeticError(f"symmetric decimate: weights must give one value per vertex ({len(v)}), got {len(w)}")
        hw = (1.0 - tt) * w[ends[:, 0]] + tt * w[ends[:, 1]]
    seam_in, _ = _seam(hf, hv, x0)
    if not seam_in.any():
        raise MimeticError(f"symmetric decimate: the mesh has no surface across the plane x = {x0 * 1e3:.2f} mm to "
                           f"weld the halves along (its parts only touch the plane)")
    half_triangles = None if triangles is None else max(1, int(triangles) // 2)
    t0 = time.perf_counter()
    dense = sample_surface(v, f)[0] if verify else np.zeros((0, 3))
    side = dense[:, 0] >= x0
    verify_seconds = time.perf_counter() - t0
    bvh = build_bvh(v, f)
    fit_points, _ = sample_surface(v, f, per_mm2=_FIT_PER_MM2, seed=3)
    bound = max_error_mm
    retries = 0
    last_max = math.inf
    best = None
    while True:
        try:
            half = decimate(hv, hf, triangles=half_triangles, max_error_mm=bound, weights=hw, verify=verify,
                            **options)
        except MimeticError as e:
            if not retries:
                raise MimeticError(f"symmetric decimate: the half x >= {x0 * 1e3:.2f} mm: {e}") from None
            # The tightened rerun could not be done: the best result so far stands (reported as missing the bound).
            break
        used_bound = bound
        out_v, out_f, seam, seam_offset, left, right = _mirrored(half, x0)
        problems = manifold_problems(out_f, len(out_v))
        if problems:
            raise MimeticError(f"symmetric decimate: welding the mirrored halves along x = {x0 * 1e3:.2f} mm did "
                               f"not give a manifold ({'; '.join(problems)})")
        twin = _mirror(out_v[left], x0)
        scaled = (_fit_other_side(out_v, out_f, left, right, seam, x0, v, f, bvh, fit_points, floor_deg)
                  if fit_other_side else 0)
        verify_seconds += half.report.get("verify_seconds", 0.0)
        if not verify:
            err = None
            break
        t0 = time.perf_counter()
        err = distance_to_surface(dense, out_v, out_f)
        verify_seconds += time.perf_counter() - t0
        if best is None or err.max_mm < best[0].max_mm:
            best = (err, half, out_v, out_f, seam, seam_offset, left, right, twin, scaled, used_bound)
        if max_error_mm is None or err.max_mm <= max_error_mm or retries >= _MAX_RETRIES:
            break
        if retries and err.max_mm > _RETRY_PROGRESS * last_max:
            # A finer half no longer helps: what is left is the right side's own shape, not resolution.
            break
        last_max = err.max_mm
        retries += 1
        assert bound is not None
        if err.max_mm > 0:
            bound *= max(_RETRY_MIN_FACTOR, min(1.0, _RETRY_SAFETY * max_error_mm / err.max_mm))
    if best is not None:
        err, half, out_v, out_f, seam, seam_offset, left, right, twin, scaled, used_bound = best
    report: dict[str, Any] = {"input_triangles": int(len(f)), "input_vertices": int(len(np.unique(f)))}
    report.update(quality_report(out_v, out_f))
    nan = float("nan")
    if err is not None:
        report.update(err.as_dict())
        mm = err.distances * 1e3
    else:
        report.update(max_error_mm=nan, mean_error_mm=nan, rms_error_mm=nan)
        mm = np.zeros(0)
    asym = np.linalg.norm(out_v[right] - twin, axis=1) * 1e3
    report.update(
        stopped_by=half.report.get("stopped_by"), seconds=time.perf_counter() - t_all - verify_seconds,
        verify_seconds=verify_seconds, retries=retries, symmetry_plane_x_mm=x0 * 1e3,
        seam_vertices=int(seam.sum()), mirror_pairs=int(len(right)),
        asymmetry_max_mm=float(asym.max()) if len(asym) else 0.0,
        asymmetry_rms_mm=float(np.sqrt(np.mean(asym ** 2))) if len(asym) else 0.0,
        seam_offset_mm=seam_offset * 1e3, scaled_back_moves=scaled,
        left_max_error_mm=float(mm[side].max()) if side.any() else nan,
        right_max_error_mm=float(mm[~side].max()) if (~side).any() else nan,
        half_bound_mm=used_bound, half={k: val for k, val in half.report.items() if not isinstance(val, np.ndarray)})
    if err is not None and max_error_mm is not None and err.max_mm > max_error_mm:
        raise MimeticError(f"symmetric decimate: could not keep the error within {max_error_mm} mm with a mirror-"
                           f"symmetric triangulation (verified {err.max_mm:.3f} mm: left side "
                           f"{report['left_max_error_mm']:.3f} mm, right side {report['right_max_error_mm']:.3f} mm "
                           f"after {retries} reruns); the scan is too asymmetric about x = {x0 * 1e3:.2f} mm for "
                           f"that bound — decimate without symmetry, move the plane, or allow a larger error")
    return out_v, out_f.astype(np.int32), report


def _mirrored(half, x0):
    """The decimated half welded to its mirror image along the seam. Returns (vertices (k, 3), faces (t, 3) int64,
    seam mask over the half's vertices, the seam's distance from the plane before snapping (metres), left and right
    (p,) int64: the non-seam half vertices and their mirror twins' indices in the result)."""
    hv = np.array(half.vertices, dtype=np.float64, copy=True)
    hf = np.asarray(half.faces, dtype=np.int64)
    seam, offset = _seam(hf, hv, x0)
    hv[seam, 0] = x0
    left = np.nonzero(~seam)[0]
    twin = np.arange(len(hv))
    twin[left] = len(hv) + np.arange(len(left))
    out_v = np.concatenate([hv, _mirror(hv[left], x0)])
    out_f = np.concatenate([hf, twin[hf][:, ::-1]])
    return out_v, out_f, seam, offset, left, twin[left]
