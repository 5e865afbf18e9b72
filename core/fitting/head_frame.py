"""Which way a scanned head faces, from the mesh itself (issue 11 step 1): the rotation from a scan file's axes to the
head frame (+Z up, -Y forward = where the face looks, +X the subject's left; core.anatomy.head).

Without landmarks the guess is built from three cues, each checked and turned into a doubt when weak:
1. the left/right mirror plane: a mirror-symmetric shape has its mirror normal as a principal axis of its surface's
   second moments, so the three area-weighted principal axes are tried as mirror normals (the one whose reflection
   lands closest to the surface wins) and the plane is refined by iterated closest points on the reflection;
2. the nose: in the mid-sagittal plane, the direction whose extreme point is the narrowest protrusion (the nose tip
   is ~3 cm wide 15 mm behind its tip; the crown, the back of the head or a shoulder are far wider); forward is the
   bisector of the range of directions in which the nose tip stays the extreme point (its normal cone);
3. up: of the two directions perpendicular to forward in that plane, the one with the rounder, narrower end (the
   skull's dome; the other end is a neck cut or shoulders), and the one away from a large open boundary (a neck cut).
With landmarks (eye corners, lip corners, nose_tip, chin ...) the frame comes from them instead.
"""

from typing import NamedTuple

import numpy as np

from ..errors import MimeticError
from ..geometry.edge_table import boundary_edges
from ..geometry.mesh import boundary_loops
from ..geometry.proximity import build_bvh, closest_points

SAMPLES = 3000                 # surface points for the mirror search
PROFILE_POINTS = 60000         # vertices (at most) for the sagittal-profile cues
# Depth of the cap behind an extreme point, as a fraction of the RMS radius of the surface (~90 mm for a head, so
# ~20 mm: the nose's length).
CAP_DEPTH = 0.22
# Confidence scale: a mirror residual (median distance / RMS radius) at this value halves the mirror cue's score.
MIRROR_RESIDUAL = 0.03
# The nose tip: the extreme point of a direction whose normal cone spans at least MIN_CONE_DEG (points within
# TIP_RADIUS x the RMS radius of each other count as one tip) and whose cap TIP_DEPTH deep is the narrowest across the
# mirror plane; it must be at most NOSE_WIDTH_RATIO as wide as the next narrowest protrusion.
MIN_CONE_DEG = 15
TIP_RADIUS = 0.05
TIP_DEPTH = 0.05
NOSE_WIDTH_RATIO = 0.85
CHIN_WIDTH = 2.5
# How far the eye-corner-to-chin line leans back from vertical in a head standing upright: 17.9 deg on the Lee
# Perry-Smith scan, 11.2 deg on Igea (their landmark files), so ~14.5 +- 3.5 deg; applied when up comes from landmarks.
EYE_CHIN_TILT_DEG = 14.5
LANDMARK_PAIRS = ("eye_outer", "eye_inner", "lip_corner", "gonion", "tragus")


class HeadFrameGuess(NamedTuple):
    """rotation: (3, 3) float64 taking file vectors to the head frame (rows: the file's left, back (+Y) and up
    directions; det +1). origin: (3,) float64, file units: the surface's centroid (on the mirror plane when found).
    confidence: in [0, 1]. doubts: what the guess is unsure of, in plain words (empty when sure). reason: how it
    was found."""

    rotation: np.ndarray
    origin: np.ndarray
    confidence: float
    doubts: list[str]
    reason: str


def _surface_moments(v, f):
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = float(area.sum())
    if not total > 0:
        raise MimeticError("the mesh has no surface area (every face is degenerate)")
    centre = (area[:, None] * tri.mean(axis=1)).sum(axis=0) / total
    d = tri - centre
    s = d.sum(axis=1)
    # Exact second moment of a triangle: A/12 (sum_i d_i d_i^T + s s^T), s = sum_i d_i.
    M = (np.einsum("f,fki,fkj->ij", area, d, d) + np.einsum("f,fi,fj->ij", area, s, s)) / (12.0 * total)
    return centre, M, area


def _frame_from_landmarks(landmarks):
    lefts = []
    for k in LANDMARK_PAIRS:
        a, b = landmarks.get(f"{k}_L"), landmarks.get(f"{k}_R")
        if a is not None and b is not None:
            d = np.asarray(a, float) - np.asarray(b, float)
            if np.linalg.norm(d) > 0:
                lefts.append(d / np.linalg.norm(d))
    eyes = [np.asarray(landmarks[k], float) for k in ("eye_outer_L", "eye_outer_R", "eye_inner_L", "eye_inner_R")
            if k in landmarks]
    low = next((np.asarray(landmarks[k], float) for k in ("chin", "lower_lip", "upper_lip", "subnasale")
                if k in landmarks), None)
    if not lefts or not eyes or low is None:
        raise MimeticError("landmarks need a left/right pair (eye, lip corner, gonion or tragus _L and _R), an eye "
                           "corner and a chin or lip point to give the head's axes")
    left = np.mean(lefts, axis=0)
    left /= np.linalg.norm(left)
    up = np.mean(eyes, axis=0) - low
    up -= (up @ left) * left
    if np.linalg.norm(up) == 0:
        raise MimeticError("the landmarks' eyes and chin lie on the left/right line: no up direction")
    up /= np.linalg.norm(up)
    forward = np.cross(left, up)
    # The eye-to-chin line leans back from the vertical of the head frame (the chin is ahead of the eyes).
    tilt = np.radians(EYE_CHIN_TILT_DEG)
    up = np.cos(tilt) * up + np.sin(tilt) * forward
    forward = np.cross(left, up)
    doubts = []
    if "nose_tip" in landmarks and (np.asarray(landmarks["nose_tip"], float) - np.mean(eyes, axis=0)) @ forward < 0:
        doubts.append("the nose tip is behind the eyes in the landmark frame: are left and right swapped?")
    return np.stack([left, -forward, up]), doubts


def _reflect(p, n, o):
    return p - 2.0 * ((p @ n) - o)[:, None] * n


def _mirror_plane(v, f, samples, centre, axes, scale):
    """(normal, offset, residual per axis tried, refined residual): the mirror plane n.x = o, refined by ICP."""
    bvh = build_bvh(v, f)
    residuals = []
    for k in range(3):
        n = axes[:, k]
        _, d, _ = closest_points(v, f, _reflect(samples, n, n @ centre), bvh)
        residuals.append(float(np.median(d)) / scale)
    best = int(np.argmin(residuals))
    n, o = axes[:, best].copy(), float(axes[:, best] @ centre)
    for _ in range(12):
        q, d, _ = closest_points(v, f, _reflect(samples, n, o), bvh)
        # q, the surface point nearest the sample's reflection, is its mirror partner: the plane bisects them.
        keep = d <= np.quantile(d, 0.8)
        diff = samples[keep] - q[keep]
        w, e = np.linalg.eigh(diff.T @ diff)
        n_new = e[:, 2] * np.sign(e[:, 2] @ n)
        if np.linalg.norm(diff, axis=1).max() < 1e-12 * scale:
            break
        mid = 0.5 * (samples[keep] + q[keep])
        o_new = float(np.median(mid @ n_new))
        moved = np.degrees(np.arccos(np.clip(n_new @ n, -1, 1)))
        n, o = n_new, o_new
        if moved < 0.01:
            break
    _, d, _ = closest_points(v, f, _reflect(samples, n, o), bvh)
    return n, o, residuals, float(np.median(d)) / scale


def _cap_widths(points2, lateral, directions, depth):
    """For each direction (k, 2): the extreme point's index and the lateral half-width of the cap within `depth`
    of it (the points' spread across the mirror plane)."""
    h = directions @ points2.T                         # (k, n): rows contiguous for the reductions
    extreme = h.argmax(axis=1)
    top = h[np.arange(len(directions)), extreme]
    width = np.empty(len(directions))
    for i in range(len(directions)):
        width[i] = np.abs(lateral[h[i] >= top[i] - depth]).max()
    return extreme, width


def detect_head_frame(vertices: np.ndarray, faces: np.ndarray,
                      landmarks: dict[str, np.ndarray] | None = None) -> HeadFrameGuess:
    """The rotation from a scan's file axes to the head frame, found from the mesh (or from landmarks when given).

    vertices: (n, 3) float64 in the file's units and axes. faces: (m, 3) int. landmarks: optional name -> (3,) in
    the same coordinates (the fixture names: eye_outer_L, eye_inner_R, lip_corner_L, nose_tip, chin, ...).
    Returns a HeadFrameGuess; its confidence is low and its doubts say why for shapes that are not a head (a sphere,
    a cube, a plane: no single mirror plane or no nose). Raises MimeticError for an empty or non-finite mesh.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise MimeticError(f"head axes: the mesh is empty ({v.shape} vertices, {f.shape} faces)")
    if not np.isfinite(v).all():
        raise MimeticError("head axes: the mesh has vertices that are not finite numbers")
    centre, M, area = _surface_moments(v, f)
    if landmarks:
        R, doubts = _frame_from_landmarks(landmarks)
        return HeadFrameGuess(R, centre, 1.0 if not doubts else 0.5, doubts,
                              "from the landmarks: left from the left/right pairs, up from the chin to the eyes")
    eigval, axes = np.linalg.eigh(M)
    scale = float(np.sqrt(eigval.sum()))
    if eigval[0] < 1e-6 * eigval[2]:
        return HeadFrameGuess(np.eye(3), centre, 0.0,
                              ["the mesh is flat (a plane or sheet), not a head: its axes cannot be guessed"],
                              "flat mesh: axes left as in the file")
    rng = np.random.default_rng(0)
    pick = rng.choice(len(f), size=min(SAMPLES, len(f)), p=area / area.sum())
    r1, r2 = rng.random(len(pick)), rng.random(len(pick))
    s = np.sqrt(r1)
    tri = v[f[pick]]
    samples = (1 - s)[:, None] * tri[:, 0] + (s * (1 - r2))[:, None] * tri[:, 1] + (s * r2)[:, None] * tri[:, 2]
    doubts: list[str] = []
    n, o, tried, residual = _mirror_plane(v, f, samples, centre, axes, scale)
    ranked = sorted(tried)
    mirror_conf = float(1.0 / (1.0 + (residual / MIRROR_RESIDUAL) ** 2))
    if residual > MIRROR_RESIDUAL:
        doubts.append(f"no clear left/right mirror plane (median mirror mismatch {residual:.1%} of the size)")
    if ranked[1] < max(2.0 * ranked[0], 0.5 * MIRROR_RESIDUAL):
        doubts.append("more than one plane mirrors the mesh about equally well (a symmetric solid, not a head): "
                      "left/right is a guess")
        mirror_conf = min(mirror_conf, 0.2)
    # Sagittal plane coordinates.
    others = [k for k in np.argsort(-eigval) if abs(axes[:, k] @ n) < 0.9][:1]
    u1 = axes[:, others[0]] if others else np.cross(n, [1.0, 0, 0])
    u1 = u1 - (u1 @ n) * n
    u1 /= np.linalg.norm(u1)
    u2 = np.cross(n, u1)
    sub = v if len(v) <= PROFILE_POINTS else v[rng.choice(len(v), PROFILE_POINTS, replace=False)]
    p2 = np.stack([(sub - centre) @ u1, (sub - centre) @ u2], axis=1)
    lateral = sub @ n - o
    theta = np.radians(np.arange(0.0, 360.0, 1.0))
    dirs = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    depth = CAP_DEPTH * scale
    extreme, width = _cap_widths(p2, lateral, dirs, TIP_DEPTH * scale)
    # Normal cone of each direction's extreme point: the run of directions whose extreme stays within TIP_RADIUS.
    tips = p2[extreme]
    cone_lo, cone_hi = np.zeros(360, np.int64), np.zeros(360, np.int64)
    for i in range(360):
        near = np.linalg.norm(tips - tips[i], axis=1) <= TIP_RADIUS * scale
        lo = hi = 0
        while lo > -179 and near[(i + lo - 1) % 360]:
            lo -= 1
        while hi < 179 and near[(i + hi + 1) % 360]:
            hi += 1
        cone_lo[i], cone_hi[i] = lo, hi
    cone = cone_hi - cone_lo
    # The nose: of the protrusions (wide normal cone), the narrowest tip; compare with the narrowest one at least
    # 60 degrees away (the chin, a bun of hair, a corner of the neck cut).
    candidate = cone >= MIN_CONE_DEG
    if not candidate.any():
        candidate[:] = True
    i_nose = int(np.flatnonzero(candidate)[np.argmin(width[candidate])])
    apart = candidate & (np.abs((np.arange(360) - i_nose + 180) % 360 - 180) >= 60)
    ratio = float(width[i_nose] / max(width[apart].min(), 1e-300)) if apart.any() else 0.0
    nose_conf = float(np.clip((1.0 - ratio) / (1.0 - NOSE_WIDTH_RATIO), 0.0, 1.0))
    if ratio > NOSE_WIDTH_RATIO:
        doubts.append(f"no single nose-like protrusion (the narrowest tip is {ratio:.0%} as wide as the next): "
                      f"forward is a guess")
    # Forward: bisector of the directions in which the nose tip stays the extreme point.
    lo, hi = int(cone_lo[i_nose]), int(cone_hi[i_nose])
    bis = theta[i_nose] + np.radians(0.5 * (lo + hi))
    forward = np.cos(bis) * u1 + np.sin(bis) * u2
    # Up: the end with the narrower (dome) cap; a large open boundary (a neck cut) is at the bottom.
    up_a = np.cross(forward, n)
    up_a /= np.linalg.norm(up_a)
    a2 = np.array([up_a @ u1, up_a @ u2])
    _, end_width = _cap_widths(p2, lateral, np.stack([a2, -a2]), depth)
    vote = float(np.log(end_width[1] / max(end_width[0], 1e-300)))       # > 0: +up_a is the narrower end
    up_reason = f"cap widths {end_width[0] / scale:.2f} vs {end_width[1] / scale:.2f} of the size"
    try:
        loops = boundary_loops(f) if len(boundary_edges(f, len(v))) else []
    except MimeticError:                                 # a pinched boundary: no neck-cut cue
        loops = []
    if loops:
        lengths = [float(np.linalg.norm(v[lp] - v[np.roll(lp, -1)], axis=1).sum()) for lp in loops]
        big = loops[int(np.argmax(lengths))]
        if max(lengths) > 2.0 * scale:                   # a neck cut runs around the neck
            side = float((v[big].mean(axis=0) - centre) @ up_a) / scale
            vote -= 4.0 * side
            where = "below" if side < 0 else "above"
            up_reason += f"; the largest opening ({max(lengths) / scale:.1f} x the size) lies {where}"
    # The chin: a second, slightly wider tip 25-80 degrees from the nose, on the lower side.
    offset = (np.arange(360) - i_nose + 180) % 360 - 180
    chin = candidate & (np.abs(offset) >= 25) & (np.abs(offset) <= 80) & (width <= CHIN_WIDTH * width[i_nose])
    if chin.any():
        j = int(np.flatnonzero(chin)[np.argmin(width[chin])])
        below = float((tips[j] - tips[i_nose]) @ a2)
        vote -= np.sign(below) * 1.0
        where = "below" if below < 0 else "above"
        up_reason += f"; a chin-like tip {abs(int(offset[j]))} degrees from the nose lies {where} it"
    up = up_a if vote >= 0 else -up_a
    up_conf = float(np.clip(abs(vote) / 0.3, 0.0, 1.0))
    if up_conf < 0.5:
        doubts.append(f"which end is up is unclear ({up_reason})")
    left = np.cross(up, forward)
    R = np.stack([left, -forward, up])
    origin = centre - ((centre @ n) - o) * n
    confidence = float(min(mirror_conf, nose_conf, up_conf))
    reason = (f"mirror plane from the principal axes (mismatch {residual:.1%} of the size), forward along the nose "
              f"(its cap {ratio:.0%} as wide as the next narrowest, normal cone {hi - lo} degrees), up by {up_reason}")
    return HeadFrameGuess(R, origin, confidence, doubts, reason)
