"""Mouth and eye openings of a scanned head (paper §3.1 step 4): "the range scans are taken from a model with a neutral
expression and a closed mouth. Thus we have to cut the mesh open between the lips. In addition, the part of the mesh
representing the eyeballs is flattened to allow for proper insertion of our synthetic eye models" (§4.1).

Mouth: the lip contact line is the cheapest path on the surface's edges from one lip corner to the other, inside a
band between the upper and lower lip landmarks, where an edge costs its length times a factor that is small in a
concave crease (the lips meet in a groove). The mesh is split along it (the path's interior vertices duplicated, so
the upper and lower lips get edges of their own that meet at the corners), and the opening is closed from behind by
a tube grown from the opening's loop: the first rings roll the lip edges inward (inner lip surfaces), the later rings
widen into a pouch reaching back toward the teeth, and a fan closes it (the mouth bag). The jaw can then open without
tearing the skin, and the surface stays a closed 2-manifold if it was one.

Eyes: the scanned eyeball surface between the lids (an almond between the eye corners, shaped like the generic
head's palpebral fissure) is pushed back along the view direction until it lies behind the front of the synthetic
eyeball, or removed, leaving an eye opening; the lid rim is not moved, so the lids keep their thickness. The eye
centre and size come from the eye corners as the generic head places them.

A scan that already has an opening (a boundary loop there, or a cavity behind closed lips as in game meshes with a
mouth bag and eye sockets) is left as it is; the report says what was found.
"""

import heapq
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..anatomy.generic_head import Slit
from ..anatomy.reference import EYE_RADIUS
from ..errors import MimeticError
from ..geometry.cleanup import cut_faces
from ..geometry.intersection import self_intersections
from ..geometry.mesh import boundary_loops, edges_with_counts, vertex_normals, vertex_rings
from ..geometry.proximity import build_bvh, cap_boundary_loops, winding_boundaries, winding_numbers

# Eye centre from the eye corners, measured on the generic head (core.anatomy.generic_head: reference.EYE_CENTER_L
# against its eye_inner/eye_outer landmarks), in fissure widths along (inner -> outer, up, back).
EYE_CENTRE_FROM_CORNERS = (0.0468, -0.0103, 0.2516)
GENERIC_FISSURE_WIDTH = 0.02855         # m, the generic head's eye corner distance
# The almond between the lids, in fissure widths (generic_head.eye_slit: 5.6 mm up, 4.2 mm down over 27 mm).
FISSURE_UP, FISSURE_DOWN = 0.207, 0.156
CORNEA_BULGE = 0.0011                   # m, corneal apex beyond the eyeball sphere (core.anatomy.eyes)
EYE_CLEARANCE = 0.0005                  # m, flattened surface this far behind the eye's front
# The bag as rings behind the lip line, in mouth half-widths (25 mm on an average adult): depth back, opening up or
# down at the middle of the mouth, lateral scale. The first two rings are the inner lip surfaces rolling inward; the
# pouch reaches ~17 mm back, past the incisors (about 8 mm behind the lip surface), ±9 mm high. The rings draw in
# from the corners at once: straight behind a corner lies the cheek's skin, curving back around the commissure.
_BAG_RINGS = ((0.06, 0.015, 0.95), (0.14, 0.06, 0.92), (0.26, 0.20, 0.90), (0.40, 0.30, 0.88), (0.54, 0.36, 0.85),
              (0.66, 0.32, 0.79), (0.76, 0.20, 0.71))
_BAG_CAP_DEPTH = 0.86
# Crease cost: an edge costs length * exp(-CREASE_GAIN * concavity), concavity in local edge lengths (clipped).
CREASE_GAIN = 3.0
# Landmark names each step needs.
MOUTH_LANDMARKS = ("lip_corner_L", "lip_corner_R", "upper_lip", "lower_lip")
EYE_LANDMARKS = ("eye_inner_L", "eye_outer_L", "eye_inner_R", "eye_outer_R")
EYE_MODES = ("flatten", "remove", "keep")


def _check_input(vertices, faces, landmarks, needed):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise MimeticError(f"openings: vertices must be a non-empty (n, 3) array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise MimeticError(f"openings: faces must be a non-empty (m, 3) array of triangles, got shape {f.shape}")
    if not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= len(v):
        raise MimeticError("openings: a face refers to a vertex that does not exist")
    if not np.isfinite(v).all():
        raise MimeticError(f"openings: {int((~np.isfinite(v)).any(axis=1).sum())} vertices are not finite")
    missing = [k for k in needed if k not in landmarks]
    if missing:
        raise MimeticError(f"openings: missing landmarks {', '.join(missing)} (needed to place the "
                           f"{'mouth cut' if missing[0] in MOUTH_LANDMARKS else 'eye openings'})")
    lm = {}
    for k in needed:
        p = np.asarray(landmarks[k], dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise MimeticError(f"openings: landmark {k} must be three finite numbers, got {landmarks[k]!r}")
        lm[k] = p
    return v, f, lm


def _frame(a, b, up_hint, back_hint):
    """Orthonormal rows (lateral a->b, up, back) and the distance |b - a|."""
    x = b - a
    width = float(np.linalg.norm(x))
    if width < 1e-6:
        raise MimeticError("openings: two corner landmarks coincide")
    x = x / width
    up = up_hint - (up_hint @ x) * x
    up /= max(np.linalg.norm(up), 1e-300)
    back = back_hint - (back_hint @ x) * x - (back_hint @ up) * up
    n = np.linalg.norm(back)
    back = back / n if n > 1e-9 else np.cross(up, x)
    return np.stack([x, up, back]), width


class _Solid:
    """Inside test of the scan (winding number; holes capped so that it is sharp on an open scan)."""

    def __init__(self, v, f, has_boundary):
        self.v, self.f = cap_boundary_loops(v, f) if has_boundary else (v, f)
        self.bvh = build_bvh(self.v, self.f)
        self.fans = winding_boundaries(self.v, self.f, self.bvh)

    def inside(self, p):
        return winding_numbers(self.v, self.f, np.asarray(p, float).reshape(-1, 3), bvh=self.bvh,
                               boundaries=self.fans) > 0.5


def _loop_near(v, loops, centre, radius):
    for loop in loops:
        if np.linalg.norm(v[loop].mean(axis=0) - centre) < radius:
            return loop
    return None


def _concavity(v, f, start, nbr):
    """(n,) how far a vertex lies below its neighbours' mean along its outward normal, in local edge lengths
    (positive in a groove), averaged once over the 1-ring to calm scan noise."""
    n = len(v)
    deg = np.diff(start)
    owner = np.repeat(np.arange(n), deg)
    mean = np.zeros((n, 3))
    np.add.at(mean, owner, v[nbr])
    mean /= np.maximum(deg, 1)[:, None]
    elen = np.zeros(n)
    np.add.at(elen, owner, np.linalg.norm(v[nbr] - v[owner], axis=1))
    elen /= np.maximum(deg, 1)
    c = np.einsum("ij,ij->i", vertex_normals(v, f), mean - v) / np.maximum(elen, 1e-12)
    smooth = np.zeros(n)
    np.add.at(smooth, owner, c[nbr])
    return 0.5 * c + 0.5 * smooth / np.maximum(deg, 1)


def _dijkstra(src, dst, allowed, start, nbr, v, factor):
    """Cheapest vertex path src -> dst through allowed vertices; an edge costs length * mean factor of its ends."""
    dist = {src: 0.0}
    prev = {}
    heap = [(0.0, src)]
    done = set()
    while heap:
        d, a = heapq.heappop(heap)
        if a in done:
            continue
        done.add(a)
        if a == dst:
            break
        for b in nbr[start[a]:start[a + 1]]:
            b = int(b)
            if not allowed[b] or b in done:
                continue
            nd = d + float(np.linalg.norm(v[a] - v[b])) * 0.5 * (factor[a] + factor[b])
            if nd < dist.get(b, np.inf):
                dist[b] = nd
                prev[b] = a
                heapq.heappush(heap, (nd, b))
    if dst not in done:
        return None
    path = [dst]
    while path[-1] != src:
        path.append(prev[path[-1]])
    return path[::-1]


def _lip_path(v, f, lm, axes, origin, half, lip_line):
    """Vertex path from the right lip corner to the left along the lip contact line (see the module docstring)."""
    q = (v - origin) @ axes.T
    start, nbr = vertex_rings(len(v), edges_with_counts(f)[0])
    upper = (lm["upper_lip"] - origin) @ axes.T
    lower = (lm["lower_lip"] - origin) @ axes.T
    s = np.clip(q[:, 0] / half, -1.0, 1.0)
    g = np.sqrt(1.0 - s ** 2)
    margin = 0.08 * half
    band = ((np.abs(q[:, 0]) <= 1.06 * half) & (q[:, 1] <= upper[1] * g + margin) & (q[:, 1] >= lower[1] * g - margin)
            & (q[:, 2] <= 0.25 * half))
    normals = vertex_normals(v, f)
    band &= normals @ axes[2] < 0.3                   # front-facing or a crease wall, not the inside of a cavity
    if lip_line is not None:
        line = np.asarray(lip_line, dtype=np.float64)
        if line.ndim != 2 or line.shape[1] != 3 or len(line) < 2 or not np.isfinite(line).all():
            raise MimeticError(f"openings: lip_line must be a (k, 3) polyline of finite points, k >= 2; got shape "
                               f"{line.shape}")
        d = _distance_to_polyline(v, line)
        elen = float(np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)))
        band = (d <= max(0.06 * half, 3 * elen)) & (np.abs(q[:, 0]) <= 1.06 * half)
        # Off the artist's line an edge costs more, quadratically: the path keeps to the line, not to the crease.
        factor = 1.0 + 4.0 * (d / max(elen, 1e-9)) ** 2
        corners = (line[0], line[-1]) if line[0] @ axes[0] < line[-1] @ axes[0] else (line[-1], line[0])
    else:
        c = np.clip(_concavity(v, f, start, nbr), -1.0, 1.0)
        factor = np.exp(-CREASE_GAIN * c)
        corners = (lm["lip_corner_R"], lm["lip_corner_L"])
    ends = []
    for p in corners:
        cand = np.nonzero(band)[0]
        if len(cand) == 0:
            raise MimeticError("openings: no surface between the lip landmarks — the lip contact line cannot be "
                               "found (are the landmarks on this mesh, in metres, in the head frame?)")
        k = cand[np.argmin(np.linalg.norm(v[cand] - p, axis=1))]
        if np.linalg.norm(v[k] - p) > 0.25 * half:
            raise MimeticError(f"openings: the lip corner at {np.round(p * 1000, 1)} mm is "
                               f"{np.linalg.norm(v[k] - p) * 1000:.1f} mm from the surface between the lips — the "
                               f"lip contact line cannot be found")
        ends.append(int(k))
    path = _dijkstra(ends[0], ends[1], band, start, nbr, v, factor) if ends[0] != ends[1] else None
    if path is None or len(path) < 3:
        raise MimeticError("openings: the lip contact line cannot be found — no path on the surface joins the lip "
                           "corners between the upper and lower lip (check the lip landmarks, or give lip_line)")
    return np.array(path, dtype=np.int64)


def _distance_to_polyline(p, line):
    best = np.full(len(p), np.inf)
    for a, b in zip(line[:-1], line[1:]):
        ab = b - a
        t = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-300), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + t[:, None] * ab), axis=1))
    return best


def _split_along(v, f, path, up_dir):
    """Duplicate the path's interior vertices; the copies go to the faces below the path. Returns (v, f, lower
    chain (k,) vertex indices, corners shared)."""
    f = f.copy()
    on_path = {int(p): i for i, p in enumerate(path)}
    incident = [[] for _ in range(len(path))]
    for fi in np.nonzero(np.isin(f, path[1:-1]).any(axis=1))[0]:
        for x in f[fi]:
            i = on_path.get(int(x))
            if i is not None and 0 < i < len(path) - 1:
                incident[i].append(int(fi))
    n = len(v)
    v = np.concatenate([v, v[path[1:-1]]])
    lower = [int(path[0])]
    for i in range(1, len(path) - 1):
        p, a, b = int(path[i]), int(path[i - 1]), int(path[i + 1])
        fl = incident[i]
        parent = {fi: fi for fi in fl}

        def find(x):
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        by_edge = {}
        for fi in fl:
            for w in f[fi]:
                w = int(w)
                if w != p and w not in (a, b):
                    by_edge.setdefault(w, []).append(fi)
        for group in by_edge.values():
            for other in group[1:]:
                parent[find(other)] = find(group[0])
        roots = {}
        for fi in fl:
            roots.setdefault(find(fi), []).append(fi)
        if len(roots) != 2:
            raise MimeticError(f"openings: the lip contact line cannot be cut at vertex {p} (its faces do not split "
                               f"into an upper and a lower side; the mesh there is not a manifold surface)")
        groups = list(roots.values())
        height = [np.mean([(v[f[fi]].mean(axis=0) - v[p]) @ up_dir for fi in grp]) for grp in groups]
        low = groups[int(np.argmin(height))]
        for fi in low:
            f[fi][f[fi] == p] = n + i - 1
        lower.append(n + i - 1)
    lower.append(int(path[-1]))
    return v, f, np.array(lower, dtype=np.int64)


def _bag(v, f, upper, lower, axes, half, scale):
    """Rings of the mouth bag grown from the opening loop and a closing fan (module docstring). Returns (new
    vertices (r, 3), new faces (t, 3), rings (R + 1, N) vertex indices, sides (N,) +1 upper / -1 lower / 0 corner)."""
    # The opening's loop as the skin runs it: the upper chain one way and the lower chain back, or the reverse.
    loop = np.concatenate([upper[:-1], lower[::-1][:-1]])
    at = f[np.isin(f, upper[:2]).sum(axis=1) == 2]
    runs_forward = any(int(r[k]) == upper[0] and int(r[(k + 1) % 3]) == upper[1] for r in at for k in range(3))
    if not runs_forward:
        loop = np.concatenate([loop[:1], loop[1:][::-1]])
    up_set, low_set = set(upper[1:-1].tolist()), set(lower[1:-1].tolist())
    sides = np.array([1.0 if x in up_set else (-1.0 if x in low_set else 0.0) for x in loop])
    base = v[loop]
    origin = 0.5 * (v[upper[0]] + v[upper[-1]])
    q = (base - origin) @ axes.T
    s = np.clip(q[:, 0] / half, -1.0, 1.0)
    g = np.maximum(1.0 - s ** 2, 0.05)
    n0 = len(v)
    rings = [loop]
    pts = []
    for depth, opening, lateral in _BAG_RINGS:
        r = q.copy()
        r[:, 0] = q[:, 0] * lateral
        r[:, 1] = q[:, 1] + sides * opening * half * scale * g
        r[:, 2] = q[:, 2] + depth * half * scale
        rings.append(n0 + len(pts) * len(loop) + np.arange(len(loop)))
        pts.append(origin + r @ axes)
    cap = origin + (q.mean(axis=0) + np.array([0.0, 0.0, _BAG_CAP_DEPTH * half * scale])) @ axes
    centre = n0 + len(pts) * len(loop)
    faces = []
    for r0, r1 in zip(rings[:-1], rings[1:]):
        a, b = r0, np.roll(r0, -1)
        a1, b1 = r1, np.roll(r1, -1)
        # The skin runs each ring edge a -> b; the bag runs it b -> a so the orientation carries on.
        faces.append(np.stack([b, a, a1], axis=1))
        faces.append(np.stack([b, a1, b1], axis=1))
    last = rings[-1]
    faces.append(np.stack([np.roll(last, -1), last, np.full(len(last), centre)], axis=1))
    return (np.concatenate(pts + [cap[None]]), np.concatenate(faces).astype(np.int64), np.array(rings),
            sides)


def _cut_mouth(v, f, lm, solid, lip_line, report):
    cR, cL = lm["lip_corner_R"], lm["lip_corner_L"]
    axes, width = _frame(cR, cL, lm["upper_lip"] - lm["lower_lip"], np.array([0.0, 1.0, 0.0]))
    half = 0.5 * width
    origin = 0.5 * (cR + cL)
    path = _lip_path(v, f, lm, axes, origin, half, lip_line)
    cut_length = float(np.sum(np.linalg.norm(np.diff(v[path], axis=0), axis=1)))
    v2, f2, lower = _split_along(v, f, path, axes[1])
    upper = path
    # Self-intersections are judged near the mouth only (the rest of the scan is not ours to judge).
    local = np.nonzero(np.linalg.norm(v2[f2].mean(axis=1) - origin, axis=1) < 2.5 * half)[0]
    scale = 1.0
    while True:
        pts, bag_faces, rings, sides = _bag(v2, f2, upper, lower, axes, half, scale)
        outside = int((~solid.inside(pts)).sum())
        v3 = np.concatenate([v2, pts])
        f3 = np.concatenate([f2, bag_faces.astype(f2.dtype)])
        pairs = self_intersections(v3, np.concatenate([f2[local], bag_faces]))
        # A bag that pokes through the skin is made smaller, down to a third of its size.
        if (outside == 0 and len(pairs) == 0) or scale < 0.35:
            break
        scale *= 0.8
    report.update(action="cut", cut_length_mm=cut_length * 1000.0, cut_vertices=int(len(path)),
                  vertices_added=int(len(v3) - len(v)), bag_triangles=int(len(bag_faces)),
                  bag_depth_mm=float(_BAG_CAP_DEPTH * half * scale * 1000.0),
                  bag_height_mm=float(2 * max(o for _, o, _ in _BAG_RINGS) * half * scale * 1000.0),
                  bag_width_mm=float(2 * half * 1000.0),
                  bag_scale=float(scale), bag_vertices_outside_skin=outside,
                  self_intersections_near_mouth=int(len(pairs)),
                  upper_chain=upper.tolist(), lower_chain=lower.tolist(), bag_rings=rings.tolist(),
                  bag_sides=sides.tolist(), bag_faces=[int(len(f2)), int(len(f3))])
    return v3, f3


def estimate_eye(inner: np.ndarray, outer: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, float]:
    """Centre and radius of the generic eyeball placed from one eye's corners, as the generic head has them.

    inner, outer: (3,) metres, head frame. Returns (centre (3,) metres, radius metres, axes (3, 3) rows
    inner->outer, up, back, fissure width metres). The radius scales the generic 12 mm with the fissure width
    (clipped to ±25 %): paper §4.3 scales eyes uniformly only.
    """
    axes, width = _frame(inner, outer, np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]))
    centre = 0.5 * (inner + outer) + width * (np.array(EYE_CENTRE_FROM_CORNERS) @ axes)
    radius = EYE_RADIUS * float(np.clip(width / GENERIC_FISSURE_WIDTH, 0.75, 1.25))
    return centre, radius, axes, width


def _eye_region(v, inner, axes, width, centre, radius):
    q = (v - inner) @ axes.T
    slit = Slit(0.0, 0.0, width, 0.0, FISSURE_UP * width, FISSURE_DOWN * width)
    return slit.inside(q[:, 0], q[:, 1]) & ((v - centre) @ axes[2] < 0) & \
        (np.linalg.norm(v - centre, axis=1) < radius + 0.35 * width)


def _open_eye(v, f, side, lm, mode, report):
    inner, outer = lm[f"eye_inner_{side}"], lm[f"eye_outer_{side}"]
    centre, radius, axes, width = estimate_eye(inner, outer)
    region = _eye_region(v, inner, axes, width, centre, radius)
    report.update(centre_m=centre.tolist(), radius_mm=radius * 1000.0, region_vertices=int(region.sum()))
    if not region.any():
        raise MimeticError(f"openings: no surface between the {side} eye's corners — is the eye landmark pair on "
                           f"this mesh?")
    if mode == "flatten":
        # Along the view axis through each vertex, the eye's front (sphere plus corneal bulge) lies at depth
        # c_b - sqrt(R'^2 - rho^2).
        back = axes[2]
        rel = v[region] - centre
        along = rel @ back
        rho2 = np.sum(rel ** 2, axis=1) - along ** 2
        r_front = radius + CORNEA_BULGE
        # Only where the eye will be in front: past its silhouette (toward the canthi) the scan stays.
        target = -np.sqrt(np.maximum(r_front ** 2 - rho2, 0.0)) + EYE_CLEARANCE
        shift = np.where(rho2 < (r_front - EYE_CLEARANCE) ** 2, np.maximum(target - along, 0.0), 0.0)
        v = v.copy()
        idx = np.nonzero(region)[0]
        v[idx] += shift[:, None] * back
        report.update(action="flatten", vertices_moved=int((shift > 0).sum()),
                      max_displacement_mm=float(shift.max() * 1000.0))
        return v, f
    remove = region[f].any(axis=1)
    try:
        f2 = cut_faces(f, remove, "eye opening")
    except MimeticError as exc:
        raise MimeticError(f"openings: the {side} eye opening could not be cut cleanly ({exc})") from exc
    used = np.zeros(len(v), bool)
    used[f2.ravel()] = True
    remap = np.cumsum(used) - 1
    report.update(action="remove", faces_removed=int(len(f) - len(f2)), vertices_removed=int((~used).sum()))
    return v[used], remap[f2]


def prepare_openings(vertices: np.ndarray, faces: np.ndarray, landmarks: Mapping[str, np.ndarray], *,
                     cut_mouth: bool = True, eyes: str = "flatten", mouth_bag: bool = True,
                     lip_line: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Cut a closed mouth open and make room for the synthetic eyes (paper §3.1 step 4, §4.1).

    vertices: (n, 3) float64, metres, head frame (+Z up, -Y forward, +X the subject's left). faces: (m, 3) int vertex
    indices, counter-clockwise seen from outside. landmarks: name -> (3,) metres, the generic head's names; the mouth
    needs lip_corner_L/R, upper_lip, lower_lip, the eyes eye_inner_L/R and eye_outer_L/R.
    cut_mouth: split a closed mouth along the lip contact line. mouth_bag: close the cut from behind with inner lip
    surfaces and a mouth bag (without it the cut is left as a boundary loop, the mouth opening). lip_line: optional
    (k, 3) metres polyline from one lip corner to the other to cut along instead of the found crease.
    eyes: "flatten" (push the scanned eyeball surfaces behind the synthetic eyes' front), "remove" (leave eye
    openings, boundary loops) or "keep".
    Returns (vertices (n', 3) float64 metres, faces (m', 3) with the input's dtype, report). When nothing is done
    (openings found already, or keep) the arrays equal the input exactly. The report has vertices/faces before and
    after, seconds, "mouth" (found: "closed", "boundary loop" or "cavity behind the lips"; action; cut_length_mm,
    cut_vertices, vertices_added, bag_triangles, bag_depth_mm, bag_height_mm, self_intersections_near_mouth, the
    upper_chain and lower_chain vertex indices, bag_rings (R + 1, N) indices with bag_sides (N,), bag_faces [first,
    end) face range) and "eye_L"/"eye_R" (found: "closed", "boundary loop" or "socket cavity"; action;
    vertices_moved, max_displacement_mm or faces_removed, vertices_removed; centre_m, radius_mm).
    Raises MimeticError for bad arrays, a missing landmark (named), or a lip line that cannot be found.
    """
    t0 = time.perf_counter()
    if eyes not in EYE_MODES:
        raise MimeticError(f"openings: eyes must be one of {', '.join(EYE_MODES)}, got {eyes!r}")
    needed = (MOUTH_LANDMARKS if cut_mouth else ()) + (EYE_LANDMARKS if eyes != "keep" else ())
    v_in, f_in, lm = _check_input(vertices, faces, landmarks, needed)
    v, f = v_in, f_in.astype(np.int64)
    report: dict[str, Any] = {"vertices_before": int(len(v)), "faces_before": int(len(f))}
    try:
        loops = boundary_loops(f)
        solid = _Solid(v, f, bool(loops))
    except MimeticError:
        # A pinched boundary cannot be capped: the winding number is then smooth across its holes, still ~1 deep
        # inside the head where the probes are.
        loops, solid = [], _Solid(v, f, False)
    changed = False
    if eyes != "keep":
        for side in ("L", "R"):
            rep: dict[str, Any] = {}
            centre, _, axes, width = estimate_eye(lm[f"eye_inner_{side}"], lm[f"eye_outer_{side}"])
            probes = 0.5 * (lm[f"eye_inner_{side}"] + lm[f"eye_outer_{side}"]) + \
                np.outer(np.linspace(0.1, 0.5, 9) * width, axes[2])
            if _loop_near(v_in, loops, centre, 0.6 * width) is not None:
                rep.update(found="boundary loop", action="left as it is")
            elif not solid.inside(probes).all():
                rep.update(found="socket cavity", action="left as it is")
            else:
                rep["found"] = "closed"
                v, f = _open_eye(v, f, side, lm, eyes, rep)
                changed = True
            report[f"eye_{side}"] = rep
    if cut_mouth:
        rep = {}
        half = 0.5 * float(np.linalg.norm(lm["lip_corner_L"] - lm["lip_corner_R"]))
        stomion = 0.5 * (lm["upper_lip"] + lm["lower_lip"])
        axes, _ = _frame(lm["lip_corner_R"], lm["lip_corner_L"], lm["upper_lip"] - lm["lower_lip"],
                         np.array([0.0, 1.0, 0.0]))
        probes = stomion + np.outer(np.linspace(0.25, 1.2, 12) * half, axes[2])
        if _loop_near(v_in, loops, 0.5 * (lm["lip_corner_L"] + lm["lip_corner_R"]), 0.8 * half) is not None:
            rep.update(found="boundary loop", action="left as it is")
        elif not solid.inside(probes).all():
            rep.update(found="cavity behind the lips", action="left as it is")
        else:
            rep["found"] = "closed"
            if changed:
                solid = _Solid(v, f, True) if eyes == "remove" else solid
            if mouth_bag:
                v, f = _cut_mouth(v, f, lm, solid, lip_line, rep)
            else:
                cR, cL = lm["lip_corner_R"], lm["lip_corner_L"]
                ax, width = _frame(cR, cL, lm["upper_lip"] - lm["lower_lip"], np.array([0.0, 1.0, 0.0]))
                path = _lip_path(v, f, lm, ax, 0.5 * (cR + cL), 0.5 * width, lip_line)
                v, f, lower = _split_along(v, f, path, ax[1])
                rep.update(action="cut, no bag", cut_vertices=int(len(path)), vertices_added=int(len(path) - 2),
                           cut_length_mm=float(np.sum(np.linalg.norm(np.diff(v[path], axis=0), axis=1)) * 1000),
                           upper_chain=path.tolist(), lower_chain=lower.tolist(), bag_triangles=0)
            changed = True
        report["mouth"] = rep
    if not changed:
        v_out, f_out = np.array(vertices, dtype=np.float64, copy=True), np.array(faces, copy=True)
    else:
        v_out, f_out = v, f.astype(np.asarray(faces).dtype)
    report.update(vertices_after=int(len(v_out)), faces_after=int(len(f_out)), seconds=time.perf_counter() - t0)
    return v_out, f_out, report
