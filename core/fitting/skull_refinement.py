"""Refining the landmark skull fit: the skull at the tissue depths under the skin, every part inside it, the eyes
set in their sockets.

Paper §4.3 matches the reference skull to the skin by one affine transform (core.fitting.affine, from landmarks) and
carries the parts with it. A dozen landmarks leave the skull free to drift a few millimetres where none is picked
(a chin that pokes through, teeth through the lips, eyeballs through the lids). Three steps follow the landmark fit:

1. ICP with depth offsets: every facial skull vertex of the generic head lies at a known depth under the generic skin;
   on the scan it is pulled to the same depth under its closest skin point, along the skin's normal only
   (point-to-plane), and the affine is refitted to those rows together with the landmark pairs, which alone decide
   along the surface. Pairs whose normals disagree or whose depth is far from the expected one (hair, ears, the neck
   cut) are dropped at each round.
2. Containment: skull vertices (cranium, mandible) still outside the skin, or closer to it than a clearance, are
   pushed in by a smooth displacement field (Gaussian weights around the offending vertices), rounds until none is
   left; the field moves the teeth, tongue, bone landmarks and jaw joint with the bone, one warp of space. The parts
   are stored moved (in the skull frame), so the one affine of the Head stays the paper's.
3. Eyes (§4.3 footnote: only uniformly scaled): each eyeball is moved, mostly back along the head's forward axis,
   to the nearest position where no skin vertex lies inside it (the lids then rest on it, the iris forward).
"""

import time
from typing import Any, NamedTuple

import numpy as np

from ..anatomy.eyes import surface_radius
from ..anatomy.head import PART_ROLES, Head
from ..errors import MimeticError
from ..geometry.enclosure import inside_skin
from ..geometry.mesh import TriMesh, face_normals
from ..geometry.proximity import TriangleBvh, build_bvh, closest_points, ray_hits

# ICP: rounds at most, and the change (mm, the largest move of a landmark) under which it has converged.
ICP_ROUNDS = 8
ICP_TOLERANCE_MM = 0.05
# Skull vertices that take part: depth under the generic skin within this range (metres), face side only.
ICP_DEPTH_RANGE = (0.002, 0.025)
# A pair is dropped when the skin normals differ by more than this, or its depth misses the expected one by more.
ICP_NORMAL_DEG = 45.0
ICP_DEPTH_OUTLIER = 0.008
# The landmark pairs weigh this much in all against the surface pairs' total of 1 (measured on both shared scans: at 1
# the depth residual falls by a fifth to a quarter for 0.1-0.9 mm more landmark RMS; 0.5 gives 2 mm more on Igea).
ICP_LANDMARK_SHARE = 1.0
# Containment: clearance under the skin (metres) per bone part, the displacement field's radius, rounds at most.
CLEARANCE = {"cranium": 0.001, "mandible": 0.001}
CLEARANCE_TARGET = 1.25
WARP_RADIUS = 0.008
WARP_ROUNDS = 12
# Eyes: how far (metres) an eyeball may move back and sideways or up/down, the search step, the clearance left
# between it and the lids.
EYE_MAX_BACK = 0.015
EYE_SEARCH = 0.006
EYE_SEARCH_STEP = 0.0005
EYE_CLEARANCE = 0.0002


class SkullDepths(NamedTuple):
    """What the generic head says about its skull under its skin: per cranium and mandible vertex (concatenated,
    cranium first), the depth under the skin (k,) metres, the outward skin normal at its closest skin point (k, 3),
    and which take part in the ICP (k,) bool."""

    depth: np.ndarray
    normal: np.ndarray
    used: np.ndarray


def skull_depths(generic: Head) -> SkullDepths:
    """The generic head's skull depths (SkullDepths), in its own frame (its skull_to_head is the identity).

    The face side only: in front of the tragi, above the menton, below the forehead's top (the scalp and the back of
    the head are hair on most scans)."""
    parts = [generic.parts[r].vertices for r in ("cranium", "mandible") if r in generic.parts]
    if not parts:
        raise MimeticError(f"head '{generic.name}': no skull (cranium or mandible) to refine")
    skull = generic.to_head(np.concatenate(parts))
    skin = generic.skin
    _, depth, face = closest_points(skin.vertices, skin.faces, skull)
    normal = face_normals(skin.vertices, skin.faces)[face]
    lm = generic.landmark_positions()
    used = (depth > ICP_DEPTH_RANGE[0]) & (depth < ICP_DEPTH_RANGE[1])
    if "tragus_L" in lm and "tragus_R" in lm:
        used &= skull[:, 1] < 0.5 * (lm["tragus_L"][1] + lm["tragus_R"][1])
    if "chin" in lm:
        used &= skull[:, 2] > lm["chin"][2] - 0.02
    if "eye_inner_L" in lm:
        used &= skull[:, 2] < lm["eye_inner_L"][2] + 0.03
    return SkullDepths(depth, normal, used)


def _skin_frame(skin: TriMesh, bvh: TriangleBvh, points: np.ndarray, normals: np.ndarray):
    """Closest skin points (k, 3), distances (k,) and outward face normals (k, 3) of points."""
    closest, dist, face = closest_points(skin.vertices, skin.faces, points, bvh=bvh)
    return closest, dist, normals[face]


def _point_to_plane_affine(x, t, n, lsrc, ldst):
    """The affine (4, 4) minimising sum_i ((A x_i - t_i) . n_i)^2 / k + ICP_LANDMARK_SHARE / l * sum_j |A L_j - P_j|^2
    over the surface pairs x, t, n (k, 3) and the landmark pairs lsrc, ldst (l, 3): the skin only says how deep
    (along its normal) a skull point belongs, so the surface rows are point-to-plane (Chen & Medioni 1992) and the
    landmarks alone decide along the surface. None when the result mirrors or is singular."""
    k, m = len(x), len(lsrc)
    rows = np.zeros((k + 3 * m, 12))
    rhs = np.zeros(k + 3 * m)
    for i in range(3):
        rows[:k, 3 * i:3 * i + 3] = n[:, i:i + 1] * x
        rows[:k, 9 + i] = n[:, i]
        rows[k + i * m:k + (i + 1) * m, 3 * i:3 * i + 3] = lsrc
        rows[k + i * m:k + (i + 1) * m, 9 + i] = 1.0
        rhs[k + i * m:k + (i + 1) * m] = ldst[:, i]
    rhs[:k] = np.einsum("ij,ij->i", n, t)
    w = np.concatenate([np.full(k, 1.0 / k), np.full(3 * m, ICP_LANDMARK_SHARE / m)])
    sol, *_ = np.linalg.lstsq(rows * np.sqrt(w)[:, None], rhs * np.sqrt(w), rcond=None)
    A = np.eye(4)
    A[:3, :3] = sol[:9].reshape(3, 3)
    A[:3, 3] = sol[9:]
    if not np.isfinite(A).all() or np.linalg.det(A[:3, :3]) <= 1e-12:
        return None
    return A


def refine_affine(skin: TriMesh, A: np.ndarray, generic: Head, depths: SkullDepths,
                  landmark_src: np.ndarray, landmark_dst: np.ndarray,
                  bvh: TriangleBvh | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """ICP with depth offsets (module docstring, step 1).

    skin: the scan's TriMesh, head frame, metres. A: (4, 4) skull_to_head from the landmarks. generic: the generic
    Head (skull frame = its head frame). depths: skull_depths(generic). landmark_src, landmark_dst: (l, 3) metres, the
    landmark pairs of A's fit (generic skull frame -> scan head frame). Returns (A refined, report: rounds, pairs
    (used in the last round), depth residual rms/median before and after in mm (|distance to skin - expected
    depth| over the used pairs), landmark rms/max after in mm, max landmark move in mm, seconds).
    """
    t0 = time.perf_counter()
    bvh = build_bvh(skin.vertices, skin.faces) if bvh is None else bvh
    fn = face_normals(skin.vertices, skin.faces)
    parts = [generic.parts[r].vertices for r in ("cranium", "mandible") if r in generic.parts]
    src_all = np.concatenate(parts)
    src, d_exp, n_gen = src_all[depths.used], depths.depth[depths.used], depths.normal[depths.used]
    if len(src) < 20:
        return A, {"rounds": 0, "pairs": int(len(src)), "note": "too few facial skull vertices to refine"}
    cos_limit = np.cos(np.radians(ICP_NORMAL_DEG))

    def pairs(M):
        y = src @ M[:3, :3].T + M[:3, 3]
        closest, dist, n = _skin_frame(skin, bvh, y, fn)
        # The generic normal carried by the affine (inverse transpose), to compare with the scan's.
        ng = n_gen @ np.linalg.inv(M[:3, :3])
        ng /= np.maximum(np.linalg.norm(ng, axis=1, keepdims=True), 1e-300)
        inside = np.einsum("ij,ij->i", closest - y, n) > 0      # the skull point lies under the skin
        signed = np.where(inside, dist, -dist)
        keep = (np.einsum("ij,ij->i", n, ng) > cos_limit) & (np.abs(signed - d_exp) < ICP_DEPTH_OUTLIER)
        return closest - d_exp[:, None] * n, n, signed, keep

    _, _, signed0, keep0 = pairs(A)
    before = np.abs(signed0[keep0] - d_exp[keep0]) * 1000
    M = A.copy()
    rounds, move = 0, np.inf
    for rounds in range(1, ICP_ROUNDS + 1):  # noqa: B007 (the count is reported)
        target, n, _, keep = pairs(M)
        if int(keep.sum()) < 20:
            break
        M_new = _point_to_plane_affine(src[keep], target[keep], n[keep], landmark_src, landmark_dst)
        if M_new is None:
            break
        move = float(np.abs((landmark_src @ M_new[:3, :3].T + M_new[:3, 3])
                            - (landmark_src @ M[:3, :3].T + M[:3, 3])).max() * 1000)
        M = M_new
        if move < ICP_TOLERANCE_MM:
            break
    _, _, signed1, keep1 = pairs(M)
    after = np.abs(signed1[keep1] - d_exp[keep1]) * 1000
    lm_err = np.linalg.norm(landmark_src @ M[:3, :3].T + M[:3, 3] - landmark_dst, axis=1) * 1000
    report = {"rounds": rounds, "pairs": int(keep1.sum()),
              "depth_residual_before_mm": {"rms": float(np.sqrt(np.mean(before ** 2))) if len(before) else None,
                                           "median": float(np.median(before)) if len(before) else None},
              "depth_residual_after_mm": {"rms": float(np.sqrt(np.mean(after ** 2))) if len(after) else None,
                                          "median": float(np.median(after)) if len(after) else None},
              "landmark_rms_mm": float(np.sqrt(np.mean(lm_err ** 2))), "landmark_max_mm": float(lm_err.max()),
              "last_move_mm": move, "seconds": time.perf_counter() - t0}
    return M, report


def _smooth_field(sources: np.ndarray, moves: np.ndarray, points: np.ndarray, radius: float) -> np.ndarray:
    """A displacement (k, 3) at points from moves (s, 3) at sources: the moves' Gaussian-weighted mean, faded by the
    largest weight, so a source gets its own move (when alone) and points beyond a few radii get nothing."""
    out = np.zeros_like(points)
    chunk = max(1, 4_000_000 // max(len(sources), 1))
    for lo in range(0, len(points), chunk):
        p = points[lo:lo + chunk]
        d2 = ((p[:, None, :] - sources[None, :, :]) ** 2).sum(axis=2)
        w = np.exp(-0.5 * d2 / (radius * radius))
        total = w.sum(axis=1)
        fade = w.max(axis=1)
        out[lo:lo + chunk] = (w @ moves) / np.maximum(total, 1e-300)[:, None] * fade[:, None]
    return out


def _outer_side(skin: TriMesh, bvh: TriangleBvh, closest: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(k,) bool: the skin faces at closest (k, 3) are the outer surface — a ray out along normals (k, 3) from just
    outside them meets no more skin (not the wall of a mouth bag or an eye socket, which has flesh beyond it)."""
    if len(closest) == 0:
        return np.zeros(0, bool)
    t, _ = ray_hits(skin.vertices, skin.faces, closest + 1e-5 * normals, normals, bvh=bvh)
    return ~np.isfinite(t)


def contain_parts(skin: TriMesh, head: Head, bvh: TriangleBvh | None = None) -> dict[str, Any]:
    """Push the skull's vertices (cranium, mandible) that lie outside the skin, or within CLEARANCE under its outer
    surface, inside by a smooth displacement field (module docstring, step 2), which carries the other parts (teeth,
    tongue), the bone landmarks and the TMJ origin along, as one warp of space. Moves head.parts' vertices in place
    (skull frame), head.bone_landmarks and head.tmj_origin.

    skin: the head's skin TriMesh, head frame, metres. Inside means enclosed (core.fitting.head_on_scan.inside_skin:
    within the solid, or in a cavity no ray escapes, such as a scan's mouth bag). Returns report: per bone part
    {outside_before, outside_after, near_before, near_after (within the clearance under the outer surface),
    moved (vertices of that part the field moved), max_move_mm}, the other parts' moved and max_move_mm, rounds,
    seconds, and inside: per bone part (solid (k,) bool, enclosed (k,) bool) of core.fitting.head_on_scan.inside_skin
    at the final positions (each vertex tested where it is, or where it last was if it has moved by less than its
    distance to the skin since: it cannot have crossed it).
    """
    t0 = time.perf_counter()
    bvh = build_bvh(skin.vertices, skin.faces) if bvh is None else bvh
    fn = face_normals(skin.vertices, skin.faces)
    roles = [r for r in PART_ROLES if r in head.parts]
    bone = [r for r in ("cranium", "mandible") if r in head.parts]
    pts = {r: head.to_head(head.parts[r].vertices) for r in roles}
    marks = list(head.bone_landmarks)
    extra = head.to_head(np.array([head.bone_landmarks[k] for k in marks] + [head.tmj_origin], float))
    start = {r: p.copy() for r, p in pts.items()}
    # The enclosed test (winding numbers and rays) is the costly one: it is redone only for vertices that moved by
    # more than their distance to the skin at their last test (only those can have crossed it).
    tests = {r: inside_skin(skin, pts[r], bvh=bvh) for r in bone}
    solid = {r: tests[r][0] for r in bone}
    enclosed = {r: tests[r][1] for r in bone}
    tested_at = {r: pts[r].copy() for r in bone}
    tested_dist = {r: closest_points(skin.vertices, skin.faces, pts[r], bvh=bvh)[1] for r in bone}

    def state(r):
        stale = np.linalg.norm(pts[r] - tested_at[r], axis=1) >= tested_dist[r]
        if stale.any():
            solid[r][stale], enclosed[r][stale] = inside_skin(skin, pts[r][stale], bvh=bvh)
            tested_at[r][stale] = pts[r][stale]
        closest, dist, n = _skin_frame(skin, bvh, pts[r], fn)
        tested_dist[r][stale] = dist[stale]
        under = np.einsum("ij,ij->i", closest - pts[r], n) > 0
        near = enclosed[r] & under & (dist < CLEARANCE[r])
        if near.any():
            near[near] = _outer_side(skin, bvh, closest[near], n[near])
        # Moved a little deeper than the clearance asks, so a vertex on a curved skin does not stay just short.
        return ~enclosed[r], near, closest - CLEARANCE_TARGET * CLEARANCE[r] * n - pts[r]

    before = {}
    rounds = 0
    for rounds in range(1, WARP_ROUNDS + 1):  # noqa: B007 (the count is reported)
        src, mv = [], []
        for r in bone:
            outside, near, move = state(r)
            before.setdefault(r, (int(outside.sum()), int(near.sum())))
            bad = outside | near
            if bad.any():
                src.append(pts[r][bad])
                mv.append(move[bad])
        if not src:
            break
        S, Mv = np.concatenate(src), np.concatenate(mv)
        for r in roles:
            pts[r] = pts[r] + _smooth_field(S, Mv, pts[r], WARP_RADIUS)
        extra = extra + _smooth_field(S, Mv, extra, WARP_RADIUS)
    A_inv = np.linalg.inv(head.skull_to_head)
    report: dict[str, Any] = {}
    inside: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for r in roles:
        moved = np.linalg.norm(pts[r] - start[r], axis=1)
        report[r] = {"moved": int((moved > 1e-6).sum()), "max_move_mm": float(moved.max() * 1000)}
        if r in bone:
            outside, near, _ = state(r)
            report[r].update(outside_before=before[r][0], near_before=before[r][1],
                             outside_after=int(outside.sum()), near_after=int(near.sum()))
            inside[r] = (solid[r].copy(), enclosed[r].copy())
        part = head.parts[r].copy()
        part.vertices = pts[r] @ A_inv[:3, :3].T + A_inv[:3, 3]
        head.parts[r] = part
    back = extra @ A_inv[:3, :3].T + A_inv[:3, 3]
    head.bone_landmarks = {k: back[i] for i, k in enumerate(marks)}
    head.tmj_origin = back[-1]
    report["rounds"] = rounds
    report["seconds"] = time.perf_counter() - t0
    report["inside"] = inside
    return report


def _inside_eye(points: np.ndarray, centre: np.ndarray, scale: float, grow: float) -> np.ndarray:
    """(k,) bool: points (k, 3) inside the eyeball (core.anatomy.eyes' sclera and cornea profile, looking along -Y)
    of uniform scale at centre, grown by grow metres."""
    d = points - centre
    r = np.linalg.norm(d, axis=1)
    alpha = np.arccos(np.clip(-d[:, 1] / np.maximum(r, 1e-300), -1.0, 1.0))
    return r < scale * surface_radius(alpha) + grow


def seat_eyes(skin: TriMesh, head: Head) -> dict[str, Any]:
    """Seat each eyeball in its socket (module docstring, step 3): of the positions within EYE_SEARCH sideways and
    up/down and EYE_MAX_BACK backward of where the affine put it, the one with no skin vertex inside the eye
    (EYE_CLEARANCE around it) that moves it least — backward counts once, sideways twice (the landmarks placed it
    across better than in depth). Moves head.eye_centers in place (skull frame). Returns report per side:
    inside_before, inside_after (skin vertices inside the eye), moved_back_mm, moved_across_mm, seated (bool: a
    clear position was found; else the least-penetrating one is kept and inside_after says by how much); and
    seconds."""
    t0 = time.perf_counter()
    if head.eye_mesh is None or not head.eye_centers:
        return {"seconds": 0.0, "note": "no eyes"}
    s = head.uniform_scale()
    reach = s * float(surface_radius(np.zeros(1))[0]) + EYE_CLEARANCE
    A_inv = np.linalg.inv(head.skull_to_head)
    across = np.arange(-EYE_SEARCH, EYE_SEARCH + 1e-9, EYE_SEARCH_STEP)
    backs = np.arange(0.0, EYE_MAX_BACK + 1e-9, EYE_SEARCH_STEP)
    report: dict[str, Any] = {}
    for side, c_skull in list(head.eye_centers.items()):
        c0 = head.to_head(np.asarray(c_skull, float)[None])[0]
        near = np.linalg.norm(skin.vertices - c0, axis=1) < reach + EYE_SEARCH * 1.5 + EYE_MAX_BACK
        pts = skin.vertices[near]
        before = int(_inside_eye(pts, c0, s, 0.0).sum())
        best, best_count = c0, before
        # Cheapest first, so the search stops at the first clear position of each cost level.
        X, Z, B = np.meshgrid(across, across, backs, indexing="ij")
        cost = B + 2.0 * np.hypot(X, Z)
        order = np.argsort(cost.ravel(), kind="stable")
        offsets = np.stack([X.ravel(), B.ravel(), Z.ravel()], axis=1)[order]
        for off in offsets:
            c = c0 + off
            count = int(_inside_eye(pts, c, s, EYE_CLEARANCE).sum())
            if count < best_count:
                best, best_count = c, count
            if count == 0:
                best = c
                break
        head.eye_centers[side] = best @ A_inv[:3, :3].T + A_inv[:3, 3]
        report[side] = {"inside_before": before, "inside_after": int(_inside_eye(pts, best, s, 0.0).sum()),
                        "moved_back_mm": float((best - c0)[1] * 1000),
                        "moved_across_mm": float(np.hypot(*(best - c0)[[0, 2]]) * 1000),
                        "seated": best_count == 0}
    report["seconds"] = time.perf_counter() - t0
    return report
