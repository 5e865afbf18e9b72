"""Landmarks found on a skin mesh without clicks (issue 12 item 1): geometry first, then the generic head registered
onto the skin carries its own landmarks over, then the midline ones are put back on their definitions.

1. The head frame (core.fitting.head_frame.detect_head_frame): the mirror plane and the direction the nose points.
   The nose tip is the skin's most anterior point near the mirror plane.
2. A similarity of the generic head's face onto the skin by trimmed iterated closest points (Besl & McKay 1992 with
   Umeyama's 1991 similarity per step, core.fitting.affine.fit_similarity), started from the two frames with the
   nose tips together, at the generic's size.
3. The generic skin registered onto the skin from there, with no landmark terms (core.fitting.generic_to_scan,
   optimal-step non-rigid ICP); the generic head's landmarks, bound to its faces, ride along.
4. The midline landmarks re-found on the skin's own midline profile (the most anterior surface point at each height
   in the mirror plane) near where the registration put them, by the definitions the fixtures and the generic head
   use: nose_tip the most anterior point of the nose; upper_lip / lower_lip the most anterior points above / below
   the stomion; subnasale the deepest point behind the chord from the nose tip to the upper lip; chin the most anterior
   point below the mentolabial fold (the deepest point under the lower lip). The paired landmarks (eye and lip
   corners, gonion, tragus) keep the registration's positions.
Every landmark ends on the skin surface (its closest point). Positions are metres in the skin's frame.
"""

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..geometry.mesh import TriMesh, face_normals, vertex_normals
from ..geometry.proximity import build_bvh, closest_points, ray_hits
from .affine import fit_similarity
from .generic_to_scan import face_region, register_generic
from .head_frame import detect_head_frame

# Vertices within this distance of the mirror plane count for the nose tip (metres).
MIDLINE_BAND_M = 0.012
# Similarity ICP: iterations, the kept fraction of the closest pairs (trimmed ICP), normal agreement.
ICP_ITERATIONS = 30
ICP_KEEP = 0.8
ICP_MAX_NORMAL_DEG = 60.0
# Midline profile: heights sampled every PROFILE_STEP_M; each midline landmark is searched within WINDOW_M
# (up/down) of where the registration put it.
PROFILE_STEP_M = 0.0005
WINDOW_M = 0.008
MIDLINE = ("nose_tip", "subnasale", "upper_lip", "lower_lip", "chin")
# Stiffness schedule of the registration (generic_to_scan.STIFFNESS's stiff end): with no landmark terms, the soft
# stages let the template slide along the surface, and the carried landmarks with it.
STIFFNESS = (50.0, 25.0, 12.0, 6.0, 3.0)
# The confidence of detect_head_frame below which the frame is not trusted.
MIN_FRAME_CONFIDENCE = 0.2


def _to_frame(R, origin, p):
    return (np.asarray(p, float) - origin) @ R.T


def _from_frame(R, origin, q):
    return np.asarray(q, float) @ R + origin


def _similarity_icp(generic_points, generic_normals, skin, bvh, skin_normals, S):
    """Refine the similarity S (4, 4) of generic_points (k, 3) onto the skin by trimmed ICP. Returns (S, rms_mm)."""
    rms = float("nan")
    for _ in range(ICP_ITERATIONS):
        p = generic_points @ S[:3, :3].T + S[:3, 3]
        n = generic_normals @ S[:3, :3].T
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        q, d, fi = closest_points(skin.vertices, skin.faces, p, bvh=bvh)
        agree = np.einsum("ij,ij->i", n, skin_normals[fi]) > np.cos(np.radians(ICP_MAX_NORMAL_DEG))
        if agree.sum() < 10:
            break
        keep = agree & (d <= np.quantile(d[agree], ICP_KEEP))
        S_new, rep = fit_similarity(generic_points[keep], q[keep])
        rms = rep["rms_mm"]
        change = np.abs(S_new - S).max()
        S = S_new
        if change < 1e-6:
            break
    return S, rms


def _profile(skin, bvh, R, origin, z_lo, z_hi):
    """The midline profile between heights z_lo and z_hi (frame coordinates, metres): heights (h,) and the most
    anterior surface point at each (h, 3) in frame coordinates (rows of nan where the ray misses)."""
    zs = np.arange(z_lo, z_hi + PROFILE_STEP_M / 2, PROFILE_STEP_M)
    start_y = -1.0                                         # a metre in front of the face: outside any head
    origins = np.stack([np.zeros_like(zs), np.full_like(zs, start_y), zs], axis=1)
    dirs = np.tile([0.0, 1.0, 0.0], (len(zs), 1))
    t, _ = ray_hits(skin.vertices, skin.faces, _from_frame(R, origin, origins), dirs @ R, bvh=bvh)
    pts = origins + t[:, None] * dirs
    pts[~np.isfinite(t)] = np.nan
    return zs, pts


def _most_anterior(pts, mask):
    """Index of the most anterior (smallest y) point under mask, or -1."""
    y = np.where(mask & np.isfinite(pts[:, 1]), pts[:, 1], np.inf)
    i = int(np.argmin(y))
    return i if np.isfinite(y[i]) else -1


def _refine_midline(skin, bvh, R, origin, carried):
    """Midline landmarks on their definitions (module docstring, step 4), near the carried positions (frame
    coordinates). Returns name -> (3,) frame coordinates and the names found."""
    out = {}
    z = {k: float(carried[k][2]) for k in MIDLINE}
    zs, prof = _profile(skin, bvh, R, origin, z["chin"] - 2 * WINDOW_M, z["nose_tip"] + 2 * WINDOW_M)
    near = {k: np.abs(zs - z[k]) <= WINDOW_M for k in MIDLINE}
    i_tip = _most_anterior(prof, near["nose_tip"])
    if i_tip < 0:
        return out
    out["nose_tip"] = prof[i_tip]
    stomion = 0.5 * (z["upper_lip"] + z["lower_lip"])
    i_ul = _most_anterior(prof, near["upper_lip"] & (zs > stomion) & (zs < zs[i_tip]))
    if i_ul >= 0:
        out["upper_lip"] = prof[i_ul]
        # Subnasale: the deepest point behind the chord from the nose tip to the upper lip.
        between = (zs < zs[i_tip]) & (zs > zs[i_ul]) & np.isfinite(prof[:, 1])
        if between.any():
            a, b = prof[i_tip, 1:], prof[i_ul, 1:]
            chord = (b - a) / np.linalg.norm(b - a)
            rel = prof[between][:, 1:] - a
            depth = rel[:, 0] * chord[1] - rel[:, 1] * chord[0]       # signed distance behind the chord (+y side)
            out["subnasale"] = prof[between][int(np.argmax(depth))]
    i_ll = _most_anterior(prof, near["lower_lip"] & (zs < stomion))
    if i_ll >= 0:
        out["lower_lip"] = prof[i_ll]
        # Mentolabial fold: the deepest point below the lower lip, above the chin's window; the chin below it.
        fold_zone = (zs < zs[i_ll]) & (zs > z["chin"]) & np.isfinite(prof[:, 1])
        fold_z = zs[fold_zone][int(np.argmax(prof[fold_zone, 1]))] if fold_zone.any() else z["chin"] + WINDOW_M
        i_ch = _most_anterior(prof, near["chin"] & (zs < fold_z))
        if i_ch >= 0:
            out["chin"] = prof[i_ch]
    return out


def find_landmarks(skin: TriMesh, generic: TriMesh, generic_landmarks: Mapping[str, npt.ArrayLike], *,
                   refine: bool = True, stiffness: tuple[float, ...] = STIFFNESS) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Landmarks on a skin mesh found automatically (module docstring).

    skin: the scanned skin, TriMesh, metres, head frame (+Z up, -Y forward, +X the subject's left; a small tilt or
    turn is found by the mirror-plane search). generic: the generic head's skin (Head.skin of
    core.anatomy.generic_head.shared_generic_head()), metres. generic_landmarks: its landmarks, name -> (3,) metres
    (Head.landmark_positions()). stiffness: the registration's schedule. refine: re-find the midline landmarks on the skin's profile (step 4).
    Returns (name -> (3,) float64 metres on the skin surface, report): report has frame (detect_head_frame's rotation,
    confidence, doubts), icp_rms_mm, registration (generic_to_scan's report: face_rms_mm, ...), refined (names
    moved by step 4 and how far, mm), seconds.
    Raises MimeticError for an empty or non-finite mesh, or a mesh whose head frame cannot be found (not a head).
    """
    t0 = time.perf_counter()
    v = np.asarray(skin.vertices, float)
    if len(v) == 0 or len(skin.faces) == 0:
        raise MimeticError(f"automatic landmarks: the skin '{skin.name}' is empty")
    if not np.isfinite(v).all():
        raise MimeticError(f"automatic landmarks: the skin '{skin.name}' has non-finite vertices")
    guess = detect_head_frame(v, np.asarray(skin.faces, np.int64))
    if guess.confidence < MIN_FRAME_CONFIDENCE:
        raise MimeticError(f"automatic landmarks: '{skin.name}' does not look like a head facing a known way "
                           f"({'; '.join(guess.doubts) or guess.reason}); pick the landmarks by hand")
    R, origin = guess.rotation, guess.origin
    # The frame's rows are the skin's left, back and up directions; the skin is already in the head frame, so R is
    # close to the identity: a larger turn means the axes given on import were wrong.
    if np.trace(R) < 2.0:
        raise MimeticError(f"automatic landmarks: '{skin.name}' is not upright and facing -Y (the face looks "
                           f"{np.round(-R[1], 2).tolist()}); import it with the right up and forward axes")
    bvh = build_bvh(v, skin.faces)
    local = _to_frame(R, origin, v)
    band = np.abs(local[:, 0]) <= MIDLINE_BAND_M
    if not band.any():
        raise MimeticError(f"automatic landmarks: no surface of '{skin.name}' lies on its mirror plane")
    tip = v[np.flatnonzero(band)[int(np.argmin(local[band, 1]))]]
    gl = {k: np.asarray(p, float).reshape(3) for k, p in generic_landmarks.items()}
    if "nose_tip" not in gl:
        raise MimeticError("automatic landmarks: the generic head has no nose_tip landmark")
    # Start: the generic's head frame onto the skin's frame, nose tips together, the generic's size.
    S = np.eye(4)
    S[:3, :3] = R.T
    S[:3, 3] = tip - R.T @ gl["nose_tip"]
    gv = np.asarray(generic.vertices, float)
    on_face = face_region(gv, gl)
    gn = vertex_normals(gv, np.asarray(generic.faces, np.int64))
    skin_normals = face_normals(v, np.asarray(skin.faces, np.int64))
    S, icp_rms = _similarity_icp(gv[on_face], gn[on_face], skin, bvh, skin_normals, S)
    reg = register_generic(generic, skin, gl, None, initial=S, scan_bvh=bvh, stiffness=stiffness)
    carried = reg.landmarks
    found = dict(carried)
    refined: dict[str, float] = {}
    if refine and all(k in carried for k in MIDLINE):
        c_local = {k: _to_frame(R, origin, carried[k]) for k in MIDLINE}
        for k, q in _refine_midline(skin, bvh, R, origin, c_local).items():
            p = _from_frame(R, origin, q)
            refined[k] = float(np.linalg.norm(p - carried[k]) * 1000)
            found[k] = p
    names = sorted(found)
    q, _, _ = closest_points(v, skin.faces, np.array([found[k] for k in names]), bvh=bvh)
    out = {k: q[i].copy() for i, k in enumerate(names)}
    report = {"frame": {"rotation": R.tolist(), "confidence": guess.confidence, "doubts": guess.doubts},
              "icp_rms_mm": icp_rms, "similarity": S.tolist(),
              "registration": {k: val for k, val in reg.report.items() if k != "steps"},
              "refined_mm": refined, "seconds": time.perf_counter() - t0}
    return out, report


def landmark_errors(found: Mapping[str, npt.ArrayLike], reference: Mapping[str, npt.ArrayLike]) -> dict[str, float]:
    """Distance in mm from each found landmark (3,) metres to the reference one, for the names in both."""
    return {k: float(np.linalg.norm(np.asarray(found[k], float) - np.asarray(reference[k], float)) * 1000)
            for k in sorted(found) if k in reference}
