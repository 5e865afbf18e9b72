"""A UV layout for a head mesh that has none: few disk-like charts with the seams where nobody looks, each flattened
by least-squares conformal maps, packed into the unit square with the face given more texels.

Method.
1. Charts. Degenerate faces (repeated vertex, or twice-area below 1e-8 of the median) are set aside. Each remaining
   face gets one of six directions of the head frame (front, back, the two sides, crown, under) by the largest
   component of a blend of its normal and its horizontal offset from the vertical axis through its component's
   bounding-box centre (offset / median horizontal radius, at most 1): the offset keeps the sides of the nose, the
   lips and the mouth's interior with the front, the normal puts the crown apart. The front gets a small bias
   (FRONT_BIAS) so that the face keeps the cheeks; a face turned more than 60° downward and well behind the most
   frontal point is under whatever the blend says, so the face's seam runs under the chin. Labels are smoothed by a
   majority of edge neighbours, and the regions are the connected pieces of a label across edges shared by exactly
   two consistently oriented faces (a non-manifold or orientation-flipping edge is always a seam). A region smaller
   than SMALL_CHART of its component's area (nostrils, ear folds, a scan's specks) is merged into the larger
   neighbour it shares the longest border with, and an island bordering a single chart fills that chart's hole;
   neighbouring regions that then face the same way are joined (the lower lip rejoins the face at the lip corners).
   The face chart is the region holding the most frontal face of the largest component; it takes in every piece of
   the rest that borders nothing but it (the mouth bag and eye sockets of a closed scan). Its faces are the face
   region that face_boost enlarges. A last majority pass straightens the charts' borders.
2. Disks. A chart is flattened only when it is a topological disk, possibly with holes (Euler characteristic 2 - b
   for b >= 1 simple boundary loops, every edge in at most two faces) and not a tube (no second loop longer than
   TUBE_RATIO of the longest). Any other chart is cut in two by the plane through its area centroid normal to its
   longest principal axis, and the pieces are checked again.
3. Flattening: LSCM (Lévy, Petitjean, Ray, Maillot 2002, "Least squares conformal maps for automatic texture atlas
   generation", §3.2-3.3): minimise Σ_T |Σ_j W_j,T U_j|² / d_T over complex vertex coordinates U, with W_j the
   complex edge opposite corner j in the triangle's own orthonormal frame and d_T its doubled area; free boundary,
   the farthest pair of boundary vertices pinned at their positions in the chart's best-fit plane (so a planar chart
   comes back as itself). The real 2n x 2n normal matrix is assembled once for all charts together (block diagonal)
   and solved by Jacobi-preconditioned conjugate gradients (a numba kernel), starting from that same projection.
4. Checks and repair: LSCM's rare fold-overs (obtuse slivers where the surface bends sharply) are first untangled
   in place, moving the flipped triangles' vertices to the mean of their neighbours. A chart still holding a
   flipped or zero-area triangle in UV, or whose triangles cover a texel twice once
   packed (a brute-force raster at the output resolution), gives up a few rings of faces around the culprits as a new
   chart (the first time), or is cut in two by the plane rule (after that); the changed charts are flattened again.
5. Packing: every chart is scaled so that UV area / 3-D area is the same for all (times face_boost² for charts that
   are mostly face region), turned to its minimum-area bounding box (rotating calipers over the convex hull) and then
   by quarter turns so that the head's up points to +v as nearly as it can; the boxes, grown by the margin, are
   placed by a bottom-left skyline packer (largest first, either way round except the face, which stays upright) on
   a few strip widths; the tightest is scaled uniformly into [0, 1]², with the margin re-solved for that final scale
   so that charts are at least margin_px texels apart at `resolution`.

Degenerate faces get a tiny counter-clockwise triangle (1e-7 wide) at the UV of one of their vertices in a chart that
vertex belongs to (or at the origin), never NaN. The layout's orientation is Blender's: u right, v up, and a face that
is counter-clockwise seen from outside is counter-clockwise in UV.
"""

import time
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..jit import LazyKernels
from .cage import face_adjacency
from .cleanup import _label_links
from .mesh import boundary_loops, edges_with_counts, vertex_rings

_kernel = LazyKernels(globals())

# The head frame's forward and up (read only).
FRONT = np.array([0.0, -1.0, 0.0])
UP = np.array([0.0, 0.0, 1.0])

# Score bias of the front direction (the face keeps the cheeks and the nose sides).
FRONT_BIAS = 0.15
# Faces whose normal is within acos(UNDER_COSINE) of straight down are under, whatever their position.
UNDER_COSINE = 0.5
# ... and lie farther behind the most frontal point than this share of the median horizontal radius.
UNDER_DEPTH = 0.3
# A region below this share of its component's area is merged into a neighbour.
SMALL_CHART = 0.01
# The face chart takes in enclosed pieces smaller than this share of it.
ENCLOSED_SHARE = 0.5
# A chart whose second-longest boundary loop exceeds this share of the longest is a tube and is cut.
TUBE_RATIO = 0.5
# Degenerate face: twice-area below this share of the median twice-area.
DEGENERATE_AREA = 1e-8
# Rings of faces given up around flipped or overlapping triangles.
DETACH_RINGS = 3
MAX_ROUNDS = 12
CG_TOLERANCE = 1e-10
CG_MAX_ITERATIONS = 20000
TINY_UV = 1e-7
UNTANGLE_PASSES = 20
LABEL_SMOOTHING_PASSES = 10


class UvLayout(NamedTuple):
    """A UV layout of a triangle mesh.

    uv: (m, 3, 2) float64, per face corner, in [0, 1]² (texture space, v up as in Blender).
    chart: (m,) int64, the chart of each face (0..charts-1).
    report: dict: charts, face_chart, seam_length_mm, angle_distortion {median_deg, p95_deg} (|corner angle in UV -
    in 3-D|), area_stretch {p5, p95} (UV area share / 3-D area share per face), face_texel_density_ratio (texels per
    metre on the face region over the rest), packing_efficiency (UV area used of the unit square), flipped_faces,
    overlapping_texels (texels covered twice at the resolution), degenerate_faces, rounds, seconds.
    """

    uv: np.ndarray
    chart: np.ndarray
    report: dict


# ---------------------------------------------------------------------------------------------------------- kernels

@_kernel
def _cg_kernel(indptr, indices, data, rhs, x, tol, max_iter):
    """Jacobi-preconditioned conjugate gradients on the symmetric CSR matrix; x is the first guess, updated."""
    n = rhs.shape[0]
    diag = np.ones(n)
    for i in range(n):
        for k in range(indptr[i], indptr[i + 1]):
            if indices[k] == i and data[k] > 0.0:
                diag[i] = data[k]
    r = np.empty(n)
    for i in range(n):
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            s += data[k] * x[indices[k]]
        r[i] = rhs[i] - s
    norm_b = 0.0
    for i in range(n):
        norm_b += rhs[i] * rhs[i]
    norm_b = max(np.sqrt(norm_b), 1e-300)
    z = r / diag
    p = z.copy()
    rz = 0.0
    for i in range(n):
        rz += r[i] * z[i]
    ap = np.empty(n)
    it = 0
    res = np.sqrt(np.sum(r * r)) / norm_b
    while res > tol and it < max_iter:
        it += 1
        pap = 0.0
        for i in range(n):
            s = 0.0
            for k in range(indptr[i], indptr[i + 1]):
                s += data[k] * p[indices[k]]
            ap[i] = s
            pap += p[i] * s
        if pap <= 0.0:
            break
        alpha = rz / pap
        rr = 0.0
        for i in range(n):
            x[i] += alpha * p[i]
            r[i] -= alpha * ap[i]
            rr += r[i] * r[i]
        res = np.sqrt(rr) / norm_b
        rz_new = 0.0
        for i in range(n):
            z[i] = r[i] / diag[i]
            rz_new += r[i] * z[i]
        beta = rz_new / rz
        rz = rz_new
        for i in range(n):
            p[i] = z[i] + beta * p[i]
    return it, res


@_kernel
def _raster_kernel(uv, resolution):
    """Brute-force coverage of the UV triangles (k, 3, 2) on a resolution² grid of texel centres (strictly inside).
    Returns (texels covered more than once, (k,) bool: the triangle shares a texel with another)."""
    owner = np.full((resolution, resolution), -1, np.int64)
    twice = np.zeros((resolution, resolution), np.bool_)
    hit = np.zeros(uv.shape[0], np.bool_)
    count = 0
    for f in range(uv.shape[0]):
        x0, y0 = uv[f, 0, 0] * resolution, uv[f, 0, 1] * resolution
        x1, y1 = uv[f, 1, 0] * resolution, uv[f, 1, 1] * resolution
        x2, y2 = uv[f, 2, 0] * resolution, uv[f, 2, 1] * resolution
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0:
            continue
        sgn = 1.0 if area > 0.0 else -1.0
        lo_x = max(int(np.floor(min(x0, x1, x2) - 0.5)), 0)
        hi_x = min(int(np.ceil(max(x0, x1, x2) - 0.5)), resolution - 1)
        lo_y = max(int(np.floor(min(y0, y1, y2) - 0.5)), 0)
        hi_y = min(int(np.ceil(max(y0, y1, y2) - 0.5)), resolution - 1)
        for j in range(lo_y, hi_y + 1):
            py = j + 0.5
            for i in range(lo_x, hi_x + 1):
                px = i + 0.5
                e0 = sgn * ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py))
                e1 = sgn * ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py))
                e2 = sgn * ((x0 - px) * (y1 - py) - (x1 - px) * (y0 - py))
                if e0 <= 0.0 or e1 <= 0.0 or e2 <= 0.0:
                    continue
                o = owner[j, i]
                if o < 0:
                    owner[j, i] = f
                else:
                    if not twice[j, i]:
                        twice[j, i] = True
                        count += 1
                    hit[f] = True
                    hit[o] = True
    return count, hit


# ------------------------------------------------------------------------------------------------------- input

def _checked(vertices, faces, resolution, margin_px, face_boost, front, up):
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces)
    if V.size == 0 and F.size == 0:
        return V.reshape(0, 3), F.reshape(0, 3).astype(np.int64), None, None
    if V.ndim != 2 or V.shape[1] != 3:
        raise MimeticError(f"unwrap: vertices must be (n, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MimeticError(f"unwrap: faces must be (m, 3) triangles, got {F.shape}")
    if F.size and not np.issubdtype(F.dtype, np.integer):
        raise MimeticError("unwrap: faces must hold integer vertex indices")
    F = F.astype(np.int64)
    if len(F) and (F.min() < 0 or F.max() >= len(V)):
        raise MimeticError(f"unwrap: a face refers to a vertex that does not exist (mesh has {len(V)} vertices)")
    if not np.isfinite(V[np.unique(F)] if len(F) else V).all():
        raise MimeticError("unwrap: some vertices used by faces are NaN or infinite")
    if int(resolution) != resolution or resolution < 8:
        raise MimeticError(f"unwrap: resolution must be an integer of at least 8 texels, got {resolution}")
    if not np.isfinite(margin_px) or margin_px < 0:
        raise MimeticError(f"unwrap: margin_px must be a finite number >= 0, got {margin_px}")
    if not np.isfinite(face_boost) or face_boost <= 0:
        raise MimeticError(f"unwrap: face_boost must be a finite number > 0, got {face_boost}")
    fr = np.asarray(front, np.float64).reshape(-1)
    u = np.asarray(up, np.float64).reshape(-1)
    if fr.shape != (3,) or u.shape != (3,) or not (np.isfinite(fr).all() and np.isfinite(u).all()):
        raise MimeticError("unwrap: front and up must be finite 3-vectors")
    u = u / max(np.linalg.norm(u), 1e-300)
    fr = fr - (fr @ u) * u
    if np.linalg.norm(u) < 0.5 or np.linalg.norm(fr) < 1e-9:
        raise MimeticError("unwrap: front and up must be non-zero and not parallel")
    return V, F, fr / np.linalg.norm(fr), u


# ---------------------------------------------------------------------------------------------------- topology

def _adjacency(F):
    """(m, 3) int64 face across the edge opposite each corner, -1 at a boundary, a non-manifold edge or an edge the
    two faces run the same way (inconsistent orientation): charts never cross such an edge."""
    adj = face_adjacency(F)
    m = len(F)
    fi, k = np.nonzero(adj >= 0)
    g = adj[fi, k]
    a = F[fi, (k + 1) % 3]
    b = F[fi, (k + 2) % 3]
    pos = np.argmax(F[g] == a[:, None], axis=1)
    same_way = F[g, (pos + 1) % 3] == b
    adj[fi[same_way], k[same_way]] = -1
    return adj.reshape(m, 3)


def _regions(adj, key):
    """(m,) int64 region ids 0..r-1: faces linked across adjacency with equal key."""
    m = len(key)
    a = np.repeat(np.arange(m, dtype=np.int64), 3)
    b = adj.ravel()
    ok = b >= 0
    a, b = a[ok], b[ok]
    same = key[a] == key[b]
    root = _label_links(a[same], b[same], m) if m else np.zeros(0, np.int64)
    return np.unique(root, return_inverse=True)[1].ravel().astype(np.int64)


# ---------------------------------------------------------------------------------------------------- charts

def _segment(V, F, adj, area, front, up):
    """Direction labels smoothed and grouped into regions, small regions merged. Returns (chart (m,), face region
    (m,) bool)."""
    m = len(F)
    side = np.cross(front, up)
    normal = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    cen = V[F].mean(axis=1)
    comp = _regions(adj, np.zeros(m, np.int64))
    # The blend of normal and horizontal offset, per component (each about its own vertical axis).
    blend = normal.copy()
    depth = np.zeros(m)
    for c in range(int(comp.max()) + 1):
        sel = comp == c
        pts = V[np.unique(F[sel])]
        centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        off = cen[sel] - centre
        off -= (off @ up)[:, None] * up
        radius = float(np.median(np.linalg.norm(pts - centre - ((pts - centre) @ up)[:, None] * up, axis=1)))
        if radius > 0:
            ahead = cen[sel] @ front
            depth[sel] = (ahead.max() - ahead) / radius
            off /= radius
            length = np.linalg.norm(off, axis=1, keepdims=True)
            off /= np.maximum(length, 1.0)
            blend[sel] += off
    axes = np.stack([front, -front, side, -side, up, -up])
    score = blend @ axes.T
    score[:, 0] += FRONT_BIAS * np.linalg.norm(blend, axis=1)
    label = np.argmax(score, axis=1)
    # What faces down well behind the front (the underside of the chin and jaw, not the lower lip) is under: the
    # face's seam runs under the chin.
    label[(normal @ up < -UNDER_COSINE) & (depth > UNDER_DEPTH)] = 5
    label = _majority(adj, label)
    chart = _regions(adj, label)
    chart = _merge_small(V, F, adj, area, chart, comp)
    # Neighbours that face the same way once the specks are gone are one chart (the lower lip and chin rejoin the
    # face through the lip corners).
    n = int(chart.max()) + 1
    dominant = np.argmax(np.bincount(chart * 6 + label, weights=area, minlength=6 * n).reshape(n, 6), axis=1)
    chart = _merge_small(V, F, adj, area, _regions(adj, dominant[chart]), comp)
    # The face: the region holding the most frontal face of the largest component.
    big = comp == np.argmax(np.bincount(comp, weights=area))
    seed = np.flatnonzero(big)[np.argmax(cen[big] @ front)]
    chart = _fill_enclosed(V, F, adj, area, chart, int(chart[seed]))
    # The charts' borders straightened the same way (a tooth of one face is a seam twice as long as needed).
    chart = _regions(adj, _majority(adj, chart))
    chart = _merge_small(V, F, adj, area, chart, comp)
    return chart, chart == chart[seed]


def _majority(adj, label):
    """Labels (m,) where two edge neighbours of a face agree on another label taken over, a few passes."""
    for _ in range(LABEL_SMOOTHING_PASSES):
        nb = np.where(adj >= 0, label[np.maximum(adj, 0)], -1)
        new = label.copy()
        for p, q in ((0, 1), (1, 2), (0, 2)):
            agree = (nb[:, p] == nb[:, q]) & (nb[:, p] >= 0) & (nb[:, p] != label)
            new[agree] = nb[agree, p]
        if np.array_equal(new, label):
            break
        label = new
    return label


def _fill_enclosed(V, F, adj, area, chart, face):
    """The face chart takes in whatever it encloses (the mouth bag and eye sockets of a closed scan, however many
    directions they face): the pieces of the rest that border nothing but the face chart and are smaller than it."""
    outside = chart != face
    piece = _regions(adj, np.where(outside, 0, -1 - np.arange(len(chart))))
    pairs, _ = _shared_borders(V, F, adj, piece)
    if len(pairs) == 0:
        return chart
    face_piece = int(piece[np.flatnonzero(~outside)[0]]) if (~outside).any() else -1
    n = int(piece.max()) + 1
    others = np.bincount(pairs[pairs[:, 1] != face_piece, 0], minlength=n)
    touches = np.bincount(pairs[pairs[:, 1] == face_piece, 0], minlength=n)
    a = np.bincount(piece, weights=area, minlength=n)
    face_area = float(area[~outside].sum())
    fill = (others == 0) & (touches > 0) & (a < ENCLOSED_SHARE * face_area)
    out = chart.copy()
    out[fill[piece] & outside] = face
    return np.unique(out, return_inverse=True)[1].ravel().astype(np.int64)


def _shared_borders(V, F, adj, chart):
    """Chart pairs (p, 2) with the length (p,) of the border between them."""
    fi, k = np.nonzero(adj >= 0)
    g = adj[fi, k]
    cross = chart[fi] != chart[g]
    fi, k, g = fi[cross], k[cross], g[cross]
    length = np.linalg.norm(V[F[fi, (k + 1) % 3]] - V[F[fi, (k + 2) % 3]], axis=1)
    pairs = np.stack([chart[fi], chart[g]], axis=1)
    if len(pairs) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    uniq, inv = np.unique(pairs, axis=0, return_inverse=True)
    return uniq, np.bincount(inv.ravel(), weights=length)


def _merge_small(V, F, adj, area, chart, comp):
    comp_area = np.bincount(comp, weights=area)
    for _ in range(64):
        n = int(chart.max()) + 1
        a = np.bincount(chart, weights=area, minlength=n)
        owner_comp = np.zeros(n, np.int64)
        owner_comp[chart] = comp
        small = a < SMALL_CHART * comp_area[owner_comp]
        pairs, length = _shared_borders(V, F, adj, chart)
        if not small.any() or len(pairs) == 0:
            break
        p, q = pairs[:, 0], pairs[:, 1]
        # Only into a larger neighbour (area, then id): the merges form no cycle.
        ok = small[p] & ((a[q] > a[p]) | ((a[q] == a[p]) & (q > p)))
        if not ok.any():
            break
        p, q, length = p[ok], q[ok], length[ok]
        order = np.lexsort((-length, p))
        first = np.ones(len(order), bool)
        first[1:] = p[order][1:] != p[order][:-1]
        target = np.arange(n)
        target[p[order][first]] = q[order][first]
        for _ in range(n):
            nxt = target[target]
            if np.array_equal(nxt, target):
                break
            target = nxt
        chart = np.unique(target[chart], return_inverse=True)[1].ravel().astype(np.int64)
    # An island whose whole border is with one chart (the mouth bag inside the lips, an eye socket) fills that
    # chart's hole, whatever its size: the lips and the mouth's interior stay in one piece.
    for _ in range(8):
        pairs, length = _shared_borders(V, F, adj, chart)
        if len(pairs) == 0:
            break
        n = int(chart.max()) + 1
        neighbours = np.bincount(pairs[:, 0], minlength=n)
        a = np.bincount(chart, weights=area, minlength=n)
        p, q = pairs[:, 0], pairs[:, 1]
        enclosed = (neighbours[p] == 1) & (a[p] < a[q])
        if not enclosed.any():
            break
        target = np.arange(n)
        target[p[enclosed]] = q[enclosed]
        chart = np.unique(target[chart], return_inverse=True)[1].ravel().astype(np.int64)
    return chart


def _is_disk(V, F):
    """Whether the faces (k, 3) form a disk, possibly with holes, that LSCM can flatten (see the module doc)."""
    e, counts = edges_with_counts(F)
    if (counts > 2).any():
        return False
    nv = len(np.unique(F))
    chi = nv - len(e) + len(F)
    try:
        loops = boundary_loops(F)
    except MimeticError:
        return False
    b = len(loops)
    if b == 0 or chi != 2 - b:
        return False
    if b >= 2:
        lengths = sorted((float(np.linalg.norm(V[lp] - V[np.roll(lp, -1)], axis=1).sum()) for lp in loops),
                         reverse=True)
        if lengths[1] > TUBE_RATIO * lengths[0]:
            return False
    return True


def _plane_split(V, F, area, faces):
    """Sub-labels 0/1 for the faces (indices) by the plane through their area centroid normal to the longest
    principal axis of their centroids (the median along it when the plane leaves one side empty)."""
    cen = V[F[faces]].mean(axis=1)
    w = np.maximum(area[faces], 1e-300)
    mean = (w[:, None] * cen).sum(axis=0) / w.sum()
    d = cen - mean
    cov = (w[:, None] * d).T @ d
    axis = np.linalg.eigh(cov)[1][:, -1]
    s = d @ axis
    side = s > 0
    if side.all() or not side.any():
        side = np.zeros(len(faces), bool)
        side[np.argsort(s, kind="stable")[len(faces) // 2:]] = True
    return side


# ------------------------------------------------------------------------------------------------------ LSCM

def _chart_vertices(F, chart, faces):
    """Chart-local vertex numbering of the given faces: (local corner index (k, 3), global vertex (nv,), chart of
    each local vertex (nv,))."""
    n = int(F.max()) + 1
    key = chart[faces][:, None] * n + F[faces]
    uniq, inv = np.unique(key.ravel(), return_inverse=True)
    return inv.reshape(-1, 3), uniq % n, uniq // n


def _plane_frames(V, F, faces, chart, local, gv, vchart):
    """Per local vertex the projection on its chart's best-fit plane (n_local, 2), orientation kept."""
    out = np.zeros((len(gv), 2))
    fc = chart[faces]
    for c in np.unique(fc):
        fs = faces[fc == c]
        sel = vchart == c
        P = V[gv[sel]]
        av = np.cross(V[F[fs, 1]] - V[F[fs, 0]], V[F[fs, 2]] - V[F[fs, 0]]).sum(axis=0)
        d = P - P.mean(axis=0)
        evec = np.linalg.eigh(d.T @ d)[1]
        n3 = av / np.linalg.norm(av) if np.linalg.norm(av) > 1e-300 else evec[:, 0]
        # The plane is normal to the mean area vector, so faces facing that way keep their orientation.
        e1 = evec[:, -1] - (evec[:, -1] @ n3) * n3
        if np.linalg.norm(e1) < 1e-9:
            e1 = evec[:, -2] - (evec[:, -2] @ n3) * n3
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n3, e1)
        out[sel] = np.stack([d @ e1, d @ e2], axis=1)
    return out


def _pins(V, gv, vchart, local, faces_chart):
    """Two pinned local vertices per chart: the farthest pair of its boundary vertices (two farthest-point sweeps)."""
    tri = local
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    e.sort(axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    on_bnd = np.zeros(len(gv), bool)
    on_bnd[uniq[counts == 1].ravel()] = True
    pins = []
    for c in np.unique(vchart):
        cand = np.flatnonzero((vchart == c) & on_bnd)
        if len(cand) < 2:
            cand = np.flatnonzero(vchart == c)
        P = V[gv[cand]]
        a = int(np.argmax(np.linalg.norm(P - P[0], axis=1)))
        b = int(np.argmax(np.linalg.norm(P - P[a], axis=1)))
        if a == b:
            b = (a + 1) % len(cand)
        pins += [cand[a], cand[b]]
    return np.array(pins, np.int64)


def _lscm(V, F, chart, faces):
    """LSCM (Lévy et al. 2002, §3.2-3.3) of every chart among the given faces at once. Returns (k, 3, 2) UV per
    corner of those faces, in units of the 3-D lengths only up to each chart's similarity."""
    _kernel.compile()
    local, gv, vchart = _chart_vertices(F, chart, faces)
    nv = len(gv)
    P = V[F[faces]]
    # The triangle's own orthonormal frame: x along edge 0->1, y in the plane toward corner 2.
    e1 = P[:, 1] - P[:, 0]
    l1 = np.maximum(np.linalg.norm(e1, axis=1), 1e-300)
    ex = e1 / l1[:, None]
    nrm = np.cross(e1, P[:, 2] - P[:, 0])
    ey = np.cross(nrm, ex)
    ey /= np.maximum(np.linalg.norm(ey, axis=1, keepdims=True), 1e-300)
    x = np.stack([np.zeros(len(faces)), l1, np.einsum("ij,ij->i", P[:, 2] - P[:, 0], ex)], axis=1)
    y = np.stack([np.zeros(len(faces)), np.zeros(len(faces)), np.einsum("ij,ij->i", P[:, 2] - P[:, 0], ey)], axis=1)
    d = x[:, 1] * y[:, 2] - x[:, 2] * y[:, 1]           # twice the area
    # W_j = z_{j+2} - z_{j+1} (Lévy et al. 2002, eq. 5)
    wa = np.roll(x, -2, axis=1) - np.roll(x, -1, axis=1)
    wb = np.roll(y, -2, axis=1) - np.roll(y, -1, axis=1)
    s = 1.0 / np.sqrt(np.maximum(d, 1e-300))
    wa, wb = wa * s[:, None], wb * s[:, None]
    # Two real rows per triangle over (u_0..u_2, v_0..v_2): Re and Im of Σ W_j (u_j + i v_j).
    r1 = np.concatenate([wa, -wb], axis=1)
    r2 = np.concatenate([wb, wa], axis=1)
    H = r1[:, :, None] * r1[:, None, :] + r2[:, :, None] * r2[:, None, :]
    var = np.concatenate([2 * local, 2 * local + 1], axis=1)
    rows = np.repeat(var, 6, axis=1).ravel()
    cols = np.tile(var, (1, 6)).ravel()
    key = rows * (2 * nv) + cols
    ukey, inv = np.unique(key, return_inverse=True)
    vals = np.bincount(inv.ravel(), weights=H.ravel())
    R, C = ukey // (2 * nv), ukey % (2 * nv)
    init = _plane_frames(V, F, faces, chart, local, gv, vchart)
    pins = _pins(V, gv, vchart, local, chart[faces])
    fixed = np.zeros(2 * nv, bool)
    fixed[2 * pins] = True
    fixed[2 * pins + 1] = True
    x0 = init.ravel().copy()
    idx = np.full(2 * nv, -1, np.int64)
    free = ~fixed
    nf = int(free.sum())
    idx[free] = np.arange(nf)
    ff = free[R] & free[C]
    fp = free[R] & fixed[C]
    rhs = -np.bincount(idx[R[fp]], weights=vals[fp] * x0[C[fp]], minlength=nf)
    Rf, Cf, Vf = idx[R[ff]], idx[C[ff]], vals[ff]
    indptr = np.searchsorted(Rf, np.arange(nf + 1)).astype(np.int64)
    xf = x0[free].copy()
    if nf:
        _cg_kernel(indptr, Cf.astype(np.int64), Vf.astype(np.float64), rhs, xf, CG_TOLERANCE, CG_MAX_ITERATIONS)
    sol = x0.copy()
    sol[free] = xf
    sol = sol.reshape(nv, 2)
    _untangle(sol, local)
    return sol[local]


def _untangle(uv, tri):
    """Local repair of LSCM's rare fold-overs (obtuse slivers where the surface bends sharply): the vertices of
    flipped triangles move, in turns, to the mean of their neighbours (one Tutte step, Tutte 1963, valid wherever
    the ring is star-shaped about its mean), the set growing by the vertices of triangles still flipped.
    uv: (nv, 2) float64, updated. tri: (k, 3) int64 local corners."""
    area = _uv_area(uv[tri])
    if not (area <= 0.0).any():
        return
    edges, _ = edges_with_counts(tri)
    ptr, nbr = vertex_rings(len(uv), edges)
    moving = np.zeros(len(uv), bool)
    for _ in range(UNTANGLE_PASSES):
        bad = _uv_area(uv[tri]) <= 0.0
        if not bad.any():
            return
        moving[tri[bad].ravel()] = True
        for v in np.flatnonzero(moving):
            ring = nbr[ptr[v]:ptr[v + 1]]
            if len(ring):
                uv[v] = uv[ring].mean(axis=0)


# ---------------------------------------------------------------------------------------------------- packing

def _hull(P):
    """Convex hull (h, 2) of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    P = np.unique(P, axis=0)
    if len(P) < 3:
        return P

    def half(pts):
        out = []
        for p in pts:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out

    lower = half(P)
    upper = half(P[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _min_box_rotation(P):
    """The rotation angle (radians) that turns the points' minimum-area bounding box axis-aligned (rotating
    calipers: one side of the optimal box lies along a hull edge, Freeman & Shapira 1975)."""
    h = _hull(P)
    if len(h) < 3:
        if len(h) == 2:
            d = h[1] - h[0]
            return -float(np.arctan2(d[1], d[0]))
        return 0.0
    e = np.roll(h, -1, axis=0) - h
    ang = -np.arctan2(e[:, 1], e[:, 0])
    c, s = np.cos(ang), np.sin(ang)
    X = c[:, None] * h[None, :, 0] - s[:, None] * h[None, :, 1]
    Y = s[:, None] * h[None, :, 0] + c[:, None] * h[None, :, 1]
    areas = np.ptp(X, axis=1) * np.ptp(Y, axis=1)
    return float(ang[np.argmin(areas)])


def _skyline(sizes, width, can_turn):
    """Bottom-left skyline packing of boxes (k, 2) into a strip of the given width, each either way round where
    can_turn (k,) bool.
    Returns (positions (k, 2) lower-left corners, turned (k,) bool, used width, height)."""
    order = np.argsort(-np.max(sizes, axis=1), kind="stable")
    sky = [(0.0, width, 0.0)]           # segments (x, w, y)
    pos = np.zeros((len(sizes), 2))
    turned = np.zeros(len(sizes), bool)
    for i in order:
        best = None
        for t in ((False, True) if can_turn[i] else (False,)):
            w, h = (sizes[i, 1], sizes[i, 0]) if t else (sizes[i, 0], sizes[i, 1])
            if w > width * (1 + 1e-12):
                continue
            for j in range(len(sky)):
                x0 = sky[j][0]
                if x0 + w > width * (1 + 1e-12):
                    break
                top = 0.0
                for x, _, y in sky[j:]:
                    if x >= x0 + w:
                        break
                    top = max(top, y)
                cand = (top + h, x0, top, t, w, h)
                if best is None or cand[:2] < best[:2]:
                    best = cand
        if best is None:
            raise MimeticError("unwrap: a chart is wider than the packing strip")
        _, x0, top, t, w, h = best
        pos[i] = (x0, top)
        turned[i] = t
        new = []
        for x, sw, y in sky:
            if x + sw <= x0 or x >= x0 + w:
                new.append((x, sw, y))
                continue
            if x < x0:
                new.append((x, x0 - x, y))
            if x + sw > x0 + w:
                new.append((x0 + w, x + sw - (x0 + w), y))
        new.append((x0, w, top + h))
        sky = sorted(new)
        merged = [sky[0]]
        for x, sw, y in sky[1:]:
            if merged[-1][2] == y:
                merged[-1] = (merged[-1][0], merged[-1][1] + sw, y)
            else:
                merged.append((x, sw, y))
        sky = merged
    ends = pos + np.where(turned[:, None], sizes[:, ::-1], sizes)
    return pos, turned, float(ends[:, 0].max()), float(ends[:, 1].max())


def _pack(uv, chart, scale, resolution, margin_px, height, upright):
    """Charts' UV (k, 3, 2) scaled by scale[chart], turned to their minimum boxes and packed into [0, 1]².
    height: (k, 3) the corners' height along the head's up; each box is turned by quarter turns so that up points
    to +v as nearly as it can, and the charts marked upright (n,) bool (the face) keep that way in the packing."""
    n = int(chart.max()) + 1
    boxes = np.zeros((n, 2))
    lows = np.zeros((n, 2))
    rot = np.zeros(n)
    out = uv * scale[chart][:, None, None]
    for c in range(n):
        sel = chart == c
        pts = out[sel].reshape(-1, 2)
        a = _min_box_rotation(pts)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        q = pts @ R.T
        # The direction of increasing height in the box: least squares h ≈ g·q + c.
        A = np.c_[q, np.ones(len(q))]
        g = np.linalg.lstsq(A, height[sel].ravel(), rcond=None)[0][:2]
        # A quarter turn k takes g to angle atan2(g) + k π/2; the best brings it nearest +v (π/2).
        k = int(np.round((np.pi / 2 - np.arctan2(g[1], g[0])) / (np.pi / 2))) % 4 if np.any(g) else 0
        a += k * np.pi / 2
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        q = pts @ R.T
        rot[c] = a
        lows[c] = q.min(axis=0)
        boxes[c] = np.ptp(q, axis=0)
    total = float(boxes.prod(axis=1).sum())
    margin = margin_px / float(resolution)
    # The margin in layout units depends on the final scale: start from a scale surely too small (margin wasteful)
    # and move up while the packing still keeps margin_px texels at its own final scale.
    extent0 = max(float(np.sqrt(max(total, 1e-300))), float(boxes.max()))
    sigma = 1.0 / (extent0 * (1.0 + 4.0 * margin * np.sqrt(n)) + 1e-300)
    best = None
    lo, hi = 0.0, np.inf
    for _ in range(12):
        pad = margin / sigma
        sizes = boxes + pad
        side = float(np.sqrt((sizes.prod(axis=1)).sum()))
        result = None
        for f in (0.9, 1.0, 1.1, 1.25, 1.5, 2.0):
            width = max(side * f, float(sizes.max()))
            pos, turned, used_w, used_h = _skyline(sizes, width, ~upright)
            extent = max(used_w, used_h)
            if result is None or extent < result[0]:
                result = (extent, pos, turned)
        extent, pos, turned = result
        final = 1.0 / extent
        if final >= sigma:
            if best is None or final > best[0]:
                best = (final, pad, pos, turned)
            lo = sigma
            target = final if final < hi else 0.5 * (lo + hi)
        else:
            hi = sigma
            target = 0.5 * (lo + hi)
        if abs(target - sigma) <= 1e-3 * sigma:
            break
        sigma = target
    if best is None:
        raise MimeticError(f"unwrap: {n} charts cannot be {margin_px:g} texels apart in a {resolution}² texture; "
                           f"raise the resolution or lower the margin")
    final, pad, pos, turned = best
    result = np.empty_like(out)
    for c in range(n):
        sel = chart == c
        a = rot[c]
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        q = out[sel].reshape(-1, 2) @ R.T - lows[c]
        if turned[c]:
            q = np.stack([boxes[c, 1] - q[:, 1], q[:, 0]], axis=1)   # a quarter turn keeps orientation
        q = (q + pos[c] + 0.5 * pad) * final
        result[sel] = q.reshape(-1, 3, 2)
    return np.clip(result, 0.0, 1.0)


# ---------------------------------------------------------------------------------------------------- measures

def _corner_angles(P):
    """(k, 3) corner angles (radians) of triangles (k, 3, d)."""
    out = np.empty(P.shape[:2])
    for j in range(3):
        a = P[:, (j + 1) % 3] - P[:, j]
        b = P[:, (j + 2) % 3] - P[:, j]
        na = np.linalg.norm(a, axis=1)
        nb = np.linalg.norm(b, axis=1)
        cos = np.einsum("ij,ij->i", a, b) / np.maximum(na * nb, 1e-300)
        out[:, j] = np.arccos(np.clip(cos, -1.0, 1.0))
    return out


def _uv_area(uv):
    return 0.5 * ((uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1])
                  - (uv[:, 2, 0] - uv[:, 0, 0]) * (uv[:, 1, 1] - uv[:, 0, 1]))


# ------------------------------------------------------------------------------------------------------- public

def unwrap(vertices: npt.ArrayLike, faces: npt.ArrayLike, *, resolution: int = 2048, margin_px: float = 4.0,
           face_boost: float = 2.0, front: npt.ArrayLike = FRONT,
           up: npt.ArrayLike = UP) -> UvLayout:
    """A UV layout for a head (or any) mesh: charts, LSCM, packing (see the module doc).

    vertices: (n, 3) float64, metres, head frame (+Z up, -Y forward). faces: (m, 3) int, counter-clockwise seen
    from outside; boundaries (neck cut, mouth slit, eye openings, holes) and several components are fine.
    resolution: texels on the side of the texture the margin is measured in. margin_px: texels between charts.
    face_boost: texel density of the face chart over the rest (linear). front, up: (3,) the head's forward and up
    directions. Returns UvLayout (uv (m, 3, 2) float64 in [0, 1]², chart (m,) int64, report).
    Raises MimeticError for malformed input (shapes, indices, NaN, parameters) or when the charts cannot be
    margin_px texels apart at this resolution.
    """
    t0 = time.perf_counter()
    V, F, fr, upv = _checked(vertices, faces, resolution, margin_px, face_boost, front, up)
    m = len(F)
    empty_report = {"charts": 0, "face_chart": -1, "seam_length_mm": 0.0,
                    "angle_distortion": {"median_deg": 0.0, "p95_deg": 0.0}, "area_stretch": {"p5": 1.0, "p95": 1.0},
                    "face_texel_density_ratio": 1.0, "packing_efficiency": 0.0, "flipped_faces": 0,
                    "overlapping_texels": 0, "degenerate_faces": 0, "rounds": 0}
    if m == 0 or fr is None or upv is None:
        return UvLayout(np.zeros((0, 3, 2)), np.zeros(0, np.int64),
                        {**empty_report, "seconds": time.perf_counter() - t0})
    _kernel.compile()
    resolution = int(resolution)
    area2_all = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    positive = area2_all[~repeated & (area2_all > 0)]
    floor = DEGENERATE_AREA * float(np.median(positive)) if len(positive) else np.inf
    good = ~repeated & (area2_all > floor)
    uv = np.zeros((m, 3, 2))
    chart_all = np.zeros(m, np.int64)
    report = dict(empty_report)
    rounds = 0
    if good.any():
        gi = np.flatnonzero(good)
        G = F[gi]
        area = 0.5 * area2_all[gi]
        adj = _adjacency(G)
        chart, face_region = _segment(V, G, adj, area, fr, upv)
        guv, chart, rounds, overlap = _flatten_and_pack(V, G, adj, area, chart, face_region, resolution, margin_px,
                                                        face_boost, upv)
        uv[gi] = guv
        chart_all[gi] = chart
        report.update(_measures(V, G, area, guv, chart, face_region, adj))
        report["overlapping_texels"] = overlap
    bad = np.flatnonzero(~good)
    if len(bad):
        _place_degenerate(F, good, uv, chart_all, bad)
    report["degenerate_faces"] = int(len(bad))
    report["rounds"] = rounds
    report["charts"] = int(chart_all.max()) + 1
    report["seconds"] = time.perf_counter() - t0
    return UvLayout(uv, chart_all, report)


def _place_degenerate(F, good, uv, chart_all, bad):
    """A tiny counter-clockwise triangle at the UV of a vertex the face shares with a good face (else the origin)."""
    m = len(F)
    corner_face = np.tile(np.arange(m)[:, None], (1, 3))
    gi = np.flatnonzero(good)
    lookup_uv = {}
    if len(gi):
        vs = F[gi].ravel()
        fs = corner_face[gi].ravel()
        ks = np.tile(np.arange(3), len(gi))
        first = np.unique(vs, return_index=True)[1]
        for v, f, k in zip(vs[first], fs[first], ks[first]):
            lookup_uv[int(v)] = (uv[f, k].copy(), int(chart_all[f]))
    for f in bad:
        base, c = np.zeros(2), 0
        for v in F[f]:
            if int(v) in lookup_uv:
                base, c = lookup_uv[int(v)]
                break
        base = np.clip(base, 0.0, 1.0 - TINY_UV)
        uv[f] = base + np.array([[0.0, 0.0], [TINY_UV, 0.0], [0.0, TINY_UV]])
        chart_all[f] = c


def _flatten_and_pack(V, G, adj, area, chart, face_region, resolution, margin_px, face_boost, up):
    """Rounds of disk checks, LSCM, flip and overlap repairs, packing. Returns (uv (k, 3, 2), chart (k,), rounds,
    overlapping texels)."""
    k = len(G)
    height = V[G] @ up
    flat = np.zeros((k, 3, 2))
    dirty = np.ones(k, bool)
    tried = set()               # charts (by a face of theirs) that already gave up rings once
    packed = flat
    overlap = 0
    for rounds in range(1, MAX_ROUNDS + 1):
        # Disks only: cut every dirty chart that is not one, until all are.
        for _ in range(64):
            cut = False
            new = chart.copy()
            top = int(chart.max()) + 1
            for c in np.unique(chart[dirty]):
                fs = np.flatnonzero(chart == c)
                if len(fs) > 1 and not _is_disk(V, G[fs]):
                    side = _plane_split(V, G, area, fs)
                    new[fs[side]] = top
                    top += 1
                    cut = True
            if not cut:
                break
            was_dirty = dirty
            chart = _regions(adj, new)
            dirty = np.isin(chart, np.unique(chart[was_dirty]))
        sel = np.flatnonzero(dirty)
        if len(sel):
            flat[sel] = _lscm(V, G, chart, sel)
        uva = _uv_area(flat)
        flipped = uva <= 0.0
        bad_faces = flipped
        if not flipped.any():
            n = int(chart.max()) + 1
            a3 = np.bincount(chart, weights=area, minlength=n)
            auv = np.bincount(chart, weights=uva, minlength=n)
            in_face = np.bincount(chart, weights=area * face_region, minlength=n) > 0.5 * a3
            boost = np.where(in_face, face_boost, 1.0)
            scale = boost * np.sqrt(a3 / np.maximum(auv, 1e-300))
            packed = _pack(flat, chart, scale, resolution, margin_px, height, in_face)
            overlap, hit = _raster_kernel(packed, resolution)
            if overlap == 0:
                return packed, chart, rounds, 0
            bad_faces = hit
        if rounds == MAX_ROUNDS:
            break
        chart, dirty = _repair(V, G, adj, area, chart, bad_faces, tried)
    # Out of rounds: every remaining bad chart falls apart into single faces (always flat, never folded).
    bad_charts = np.unique(chart[_uv_area(flat) <= 0.0]) if (_uv_area(flat) <= 0.0).any() else np.zeros(0, np.int64)
    if overlap and len(bad_charts) == 0:
        _, hit = _raster_kernel(packed, resolution)
        bad_charts = np.unique(chart[hit])
    single = np.isin(chart, bad_charts)
    key = np.where(single, -1 - np.arange(k), chart)
    chart = np.unique(key, return_inverse=True)[1].ravel().astype(np.int64)
    sel = np.flatnonzero(single)
    if len(sel):
        flat[sel] = _lscm(V, G, chart, sel)
    uva = _uv_area(flat)
    n = int(chart.max()) + 1
    a3 = np.bincount(chart, weights=area, minlength=n)
    auv = np.bincount(chart, weights=uva, minlength=n)
    in_face = np.bincount(chart, weights=area * face_region, minlength=n) > 0.5 * a3
    scale = np.where(in_face, face_boost, 1.0) * np.sqrt(a3 / np.maximum(auv, 1e-300))
    packed = _pack(flat, chart, scale, resolution, margin_px, height, in_face)
    overlap, _ = _raster_kernel(packed, resolution)
    return packed, chart, MAX_ROUNDS, int(overlap)


def _repair(V, G, adj, area, chart, bad_faces, tried):
    """Charts holding bad faces give up rings of faces around them (first time) or are cut by the plane rule."""
    new = chart.copy()
    top = int(chart.max()) + 1
    for c in np.unique(chart[bad_faces]):
        fs = np.flatnonzero(chart == c)
        tag = int(fs[0])
        if tag not in tried and len(fs) > 8:
            tried.add(tag)
            region = bad_faces & (chart == c)
            for _ in range(DETACH_RINGS):
                nb = adj[region]
                nb = nb[nb >= 0]
                nb = nb[chart[nb] == c]
                region[nb] = True
            if region.sum() < len(fs):
                new[region] = top
                top += 1
                continue
        side = _plane_split(V, G, area, fs)
        new[fs[side]] = top
        top += 1
    changed = np.unique(chart[bad_faces])
    out = _regions(adj, new)
    dirty = np.isin(chart, changed)
    return out, dirty


def _measures(V, G, area, uv, chart, face_region, adj):
    P = V[G]
    uva = _uv_area(uv)
    ang = np.abs(_corner_angles(uv) - _corner_angles(P)) * (180.0 / np.pi)
    share = (uva / max(uva.sum(), 1e-300)) / (area / max(area.sum(), 1e-300))
    fi, k = np.nonzero(adj >= 0)
    g = adj[fi, k]
    seam = (chart[fi] != chart[g]) & (fi < g)
    seam_len = float(np.linalg.norm(V[G[fi[seam], (k[seam] + 1) % 3]] - V[G[fi[seam], (k[seam] + 2) % 3]],
                                    axis=1).sum())
    # Edges across which faces are adjacent but the charts differ are seams; boundary and non-manifold edges are not.
    rest = ~face_region
    if face_region.any() and rest.any():
        dens_face = uva[face_region].sum() / area[face_region].sum()
        dens_rest = uva[rest].sum() / area[rest].sum()
        ratio = float(np.sqrt(dens_face / max(dens_rest, 1e-300)))
    else:
        ratio = 1.0
    fchart = np.bincount(chart, weights=area * face_region).argmax() if face_region.any() else -1
    return {"face_chart": int(fchart), "seam_length_mm": 1000.0 * seam_len,
            "angle_distortion": {"median_deg": float(np.median(ang)), "p95_deg": float(np.percentile(ang, 95))},
            "area_stretch": {"p5": float(np.percentile(share, 5)), "p95": float(np.percentile(share, 95))},
            "face_texel_density_ratio": ratio, "packing_efficiency": float(uva.sum()),
            "flipped_faces": int((uva <= 0.0).sum())}
