"""Measures of the mouth on posed skin: lip gap, lip protrusion, mouth width, lower lip to upper teeth, jaw opening
(what the speech targets of core.speech.coarticulation are tuned against, paper §5.2: "the target of a muscle for a
certain phoneme is given by the contraction and/or protrusion the muscle should take on if the phoneme was pronounced
isolatedly").

Every measure is in metres, in the head frame (core.anatomy.head: +Z up, -Y forward, +X the subject's left). Positions
are the skin's vertex positions, (n, 3) float64 metres — or (f, n, 3) for f frames at once, which gives (f,) results.

Where the lips are. The skin landmarks `upper_lip` and `lower_lip` (the most forward points of the lips, labrale
superius and inferius), `lip_corner_L`, `lip_corner_R` (the cheilion) and `subnasale`, `chin` locate the mouth. A skin
with a mouth opening (the generic head's cut between the lips, core.anatomy.generic_head) has its boundary loop split at
the two corners into the upper lip's lower edge and the lower lip's upper edge. A scan is usually closed (watertight,
core.scan): then the lip edges are not on the surface, and the measures that need them fall back on landmarks, as each
function says. `mouth_of(head)` finds all this once; every function takes either the Head or that Mouth.
"""

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..anatomy.lips import opening_edges
from ..anatomy.teeth import incisal_edges
from ..errors import MimeticError

if TYPE_CHECKING:
    from ..anatomy.head import Head

UP = np.array([0.0, 0.0, 1.0])
FORWARD = np.array([0.0, -1.0, 0.0])
# The lower lip's part that meets the teeth: the points within this fraction of the half mouth width of the midline.
CENTRAL_FRACTION = 0.5
LIP_LANDMARKS = ("upper_lip", "lower_lip", "lip_corner_L", "lip_corner_R")


@dataclass
class Mouth:
    """The mouth of one head, found once (mouth_of).

    head: the core.anatomy.head.Head. landmarks: name -> (face, bary (3,)) of the lip landmarks and, when present,
    subnasale and chin. upper_edge, lower_edge: vertex indices of the mouth opening's upper lip lower edge and lower
    lip upper edge, each ordered from corner R to corner L (None when the skin has no mouth opening). lower_patch:
    vertex indices of the lower lip's central part, the points that can meet the upper incisors. incisal_vertices,
    incisal_faces: the upper central incisors' incisal edges as a small closed-crown mesh in the head frame (None
    without upper teeth); crowns_vertices, crowns_faces: those crowns whole (for inside tests).
    """

    head: "Head"
    landmarks: dict
    upper_edge: np.ndarray | None
    lower_edge: np.ndarray | None
    lower_patch: np.ndarray
    incisal_vertices: np.ndarray | None
    incisal_faces: np.ndarray | None
    crowns_vertices: np.ndarray | None
    crowns_faces: np.ndarray | None

    @property
    def has_opening(self) -> bool:
        return self.upper_edge is not None


def mouth_of(head: "Head | Mouth") -> Mouth:
    """The Mouth of a core.anatomy.head.Head (a Mouth is returned as it is). Raises MimeticError when a lip landmark is
    missing."""
    if isinstance(head, Mouth):
        return head
    missing = [k for k in LIP_LANDMARKS if k not in head.landmarks]
    if missing:
        raise MimeticError(f"head '{head.name}': cannot measure the mouth without the skin landmarks "
                           f"{', '.join(missing)}")
    skin = head.skin
    rest = skin.vertices
    lms = {k: (int(lm.face), np.asarray(lm.bary, float)) for k, lm in head.landmarks.items()
           if k in LIP_LANDMARKS + ("subnasale", "chin")}
    pos = {k: lm.position(skin) for k, lm in head.landmarks.items() if k in lms}
    upper, lower = opening_edges(head)
    corner_r, corner_l = pos["lip_corner_R"], pos["lip_corner_L"]
    mid = 0.5 * (corner_r + corner_l)
    half = 0.5 * np.linalg.norm(corner_l - corner_r)
    lateral = _unit(corner_l - corner_r)
    if lower is not None:
        s = (rest[lower] - mid) @ lateral
        patch = lower[np.abs(s) <= CENTRAL_FRACTION * half]
    else:
        # No lip edge on the surface: the lower lip's front between its most forward point and the corners' height,
        # near the midline and in front of the corners (a mouth bag behind closed lips is not lip).
        rel = rest - mid
        z = rel @ UP
        z_low = (pos["lower_lip"] - mid) @ UP
        patch = np.nonzero((np.abs(rel @ lateral) <= CENTRAL_FRACTION * half) & (z <= 0.0) & (z >= z_low)
                           & (rel @ FORWARD >= 0.0))[0]
    if len(patch) == 0:
        patch = np.array([head.skin.faces[lms["lower_lip"][0]][int(np.argmax(lms["lower_lip"][1]))]])
    incisal = incisal_edges(head)
    return Mouth(head, lms, upper, lower, patch, *(incisal or (None,) * 4))


def _unit(v):
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise MimeticError("the lip corners coincide: cannot orient the mouth")
    return v / n


def _frames(positions, n):
    x = np.asarray(positions, float)
    if x.ndim not in (2, 3) or x.shape[-2:] != (n, 3):
        raise MimeticError(f"skin positions must be (n, 3) or (frames, n, 3) with n = {n} vertices, got shape "
                           f"{x.shape}")
    return x


def _landmark(mouth, name, x):
    """(..., 3) position of a landmark on skin positions x (..., n, 3)."""
    face, bary = mouth.landmarks[name]
    tri = x[..., mouth.head.skin.faces[face], :]
    return np.einsum("k,...kd->...d", bary, tri)


def _midline_height(x, chain, mid, lateral):
    """Height (...,) along UP where the chain (k,) of skin positions x (..., n, 3) crosses the midline plane through
    mid (..., 3) with normal lateral (..., 3); the crossing nearest the chain's middle."""
    p = x[..., chain, :]
    s = np.einsum("...kd,...d->...k", p - mid[..., None, :], lateral)
    z = p @ UP
    s0, s1 = s[..., :-1], s[..., 1:]
    cross = (s0 <= 0) & (s1 > 0) | (s0 >= 0) & (s1 < 0)
    k = np.arange(s0.shape[-1])
    # Of several crossings (a folded edge), the one nearest the middle of the chain.
    rank = np.where(cross, np.abs(k - 0.5 * (len(chain) - 2)), np.inf)
    j = np.argmin(rank, axis=-1)
    if np.any(~np.take_along_axis(cross, j[..., None], -1)):
        raise MimeticError("the lip edge does not cross the midline: the mouth is too distorted to measure")
    a = np.take_along_axis(s0, j[..., None], -1)[..., 0]
    b = np.take_along_axis(s1, j[..., None], -1)[..., 0]
    t = np.where(b != a, -a / np.where(b != a, b - a, 1.0), 0.5)
    za = np.take_along_axis(z[..., :-1], j[..., None], -1)[..., 0]
    zb = np.take_along_axis(z[..., 1:], j[..., None], -1)[..., 0]
    return za + t * (zb - za)


def _corners(mouth, x):
    cr, cl = _landmark(mouth, "lip_corner_R", x), _landmark(mouth, "lip_corner_L", x)
    d = cl - cr
    return cr, cl, 0.5 * (cr + cl), d / np.linalg.norm(d, axis=-1, keepdims=True)


def lip_gap(head: "Head | Mouth", positions: ArrayLike) -> float | np.ndarray:
    """The vertical opening of the lips at the midline, metres: the height of the upper lip's lower edge above the
    lower lip's upper edge, where each crosses the plane halfway between the lip corners (normal to the corner-to-
    corner line). 0 when the edges meet, negative when one lip is pressed past the other.

    head: core.anatomy.head.Head or its Mouth. positions: (n, 3) or (f, n, 3) float64 metres. Returns float or (f,).
    Without a mouth opening (a closed scan) the lips are taken as closed at rest and the gap is how much farther
    apart vertically the `upper_lip` and `lower_lip` landmarks are than on the rest skin (can be negative).
    """
    m = mouth_of(head)
    x = _frames(positions, len(m.head.skin.vertices))
    if m.has_opening:
        _, _, mid, lateral = _corners(m, x)
        gap = _midline_height(x, m.upper_edge, mid, lateral) - _midline_height(x, m.lower_edge, mid, lateral)
    else:
        rest = m.head.skin.vertices

        def height(p):
            return (_landmark(m, "upper_lip", p) - _landmark(m, "lower_lip", p)) @ UP

        gap = height(x) - height(rest)
    return float(gap) if np.ndim(gap) == 0 else gap


# The lip contact lines are compared over this middle fraction of the mouth width (corner to corner).
CONTACT_FRACTION = 0.6
# The front view is rasterised at this pixel size (m) to find the mouth's open area.
AREA_PIXEL = 1e-4
# ... from the skin at most this far behind the mouth opening's deepest point (m): the lips and the face around them.
AREA_DEPTH = 0.01


def _point_polyline_distance(points, chain):
    """(..., k) distances from points (..., k, 3) to the polyline chain (..., c, 3) (its c - 1 segments)."""
    a, b = chain[..., :-1, :], chain[..., 1:, :]
    ab = b - a
    den = np.maximum(np.einsum("...sd,...sd->...s", ab, ab), 1e-30)
    ap = points[..., :, None, :] - a[..., None, :, :]                       # (..., k, s, 3)
    t = np.clip(np.einsum("...ksd,...sd->...ks", ap, ab) / den[..., None, :], 0.0, 1.0)
    q = a[..., None, :, :] + t[..., None] * ab[..., None, :, :]
    return np.linalg.norm(points[..., :, None, :] - q, axis=-1).min(axis=-1)


def contact_gap(upper: ArrayLike, lower: ArrayLike, corner_r: ArrayLike, corner_l: ArrayLike,
                fraction: float = CONTACT_FRACTION) -> tuple[np.ndarray, np.ndarray]:
    """The 3-D gap between two lip contact lines, metres: each line's points that lie within the middle `fraction`
    of the corner-to-corner width (measured along the corner-to-corner line from the midpoint) are taken with
    their distance to the other line (a polyline); returns (max, median) of those distances.

    upper, lower: (..., k, 3) float64 metres, the lines' points in order; corner_r, corner_l: (..., 3). Returns two
    (...,) arrays. This is what a person sees of a seal: 0 where the lines touch, whichever way they are apart."""
    u, lo = np.asarray(upper, float), np.asarray(lower, float)
    cr, cl = np.asarray(corner_r, float), np.asarray(corner_l, float)
    mid = 0.5 * (cr + cl)
    d = cl - cr
    half = 0.5 * np.linalg.norm(d, axis=-1)
    lateral = d / np.maximum(2.0 * half, 1e-12)[..., None]
    parts = []
    for pts, other in ((u, lo), (lo, u)):
        s = np.einsum("...kd,...d->...k", pts - mid[..., None, :], lateral)
        dist = _point_polyline_distance(pts, other)
        parts.append(np.where(np.abs(s) <= fraction * half[..., None], dist, np.nan))
    dist = np.concatenate(parts, axis=-1)
    if np.all(np.isnan(dist)):
        raise MimeticError("no lip edge point lies in the middle of the mouth: cannot measure the lip contact")
    return np.nanmax(dist, axis=-1), np.nanmedian(dist, axis=-1)


def lip_contact_gap(head: "Head | Mouth", positions: ArrayLike) -> tuple[float, float] | tuple[np.ndarray, np.ndarray]:
    """The 3-D distance between the upper lip's lower edge and the lower lip's upper edge over the middle
    CONTACT_FRACTION (60 %) of the mouth width, metres: (max, median) over the edge points there (contact_gap).
    Unlike lip_gap (the vertical opening at the midline) it sees a lower lip that rose behind the upper one.

    Needs a mouth opening (raises MimeticError on a closed skin: its lips have no edges). positions: (n, 3) or
    (f, n, 3) float64 metres. Returns floats or two (f,) arrays."""
    m = mouth_of(head)
    if not m.has_opening:
        raise MimeticError(f"head '{m.head.name}': its skin has no mouth opening, so no lip edges to measure the "
                           f"lip contact between")
    assert m.upper_edge is not None and m.lower_edge is not None
    x = _frames(positions, len(m.head.skin.vertices))
    cr, cl, _, _ = _corners(m, x)
    mx, md = contact_gap(x[..., m.upper_edge, :], x[..., m.lower_edge, :], cr, cl)
    if np.ndim(mx) == 0:
        return float(mx), float(md)
    return mx, md


def open_area(vertices: ArrayLike, faces: ArrayLike, loop: ArrayLike, pixel: float = AREA_PIXEL,
              depth: float = AREA_DEPTH) -> float:
    """The open area of a hole seen from the front, m²: the surface (vertices (n, 3) float64 metres, faces (m, 3)) is
    projected onto the XZ plane (the view along +Y, core.anatomy.head's forward is -Y) and rasterised at `pixel`
    over the bounding box of the hole's boundary loop (loop: (k,) vertex indices) grown by two pixels; the
    pixels whose centre no triangle covers, times the pixel's area.

    Why a raster and not the loop's polygon area: when the lips meet the lower edge may rise in front of or behind
    the upper one, so the projected loop overlaps itself and its signed area no longer says what is open; which
    triangles cover a pixel does. Every triangle counts (front- or back-facing): any skin there hides what is behind.
    Only the skin in front of the hole counts: triangles with a vertex at most `depth` (m) behind the loop's deepest
    point (+Y is back), so that the back of the head, seen through the opening in a projection, does not close it.
    The hole is taken as the only uncovered part of that box (true of a mouth inside a face)."""
    return float(_uncovered(vertices, faces, loop, pixel, depth).sum()) * pixel * pixel


def _uncovered(vertices, faces, loop, pixel, depth):
    """(X, Z) bool raster of open_area: True where no triangle covers the pixel's centre."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    xz = v[:, [0, 2]]
    lp = xz[np.asarray(loop, np.int64)]
    lo = lp.min(axis=0) - 2 * pixel
    hi = lp.max(axis=0) + 2 * pixel
    shape = np.maximum(np.ceil((hi - lo) / pixel).astype(int), 1)
    covered = np.zeros((shape[0], shape[1]), bool)
    tri = xz[f]                                                            # (m, 3, 2)
    tlo, thi = tri.min(axis=1), tri.max(axis=1)
    back = v[np.asarray(loop, np.int64), 1].max() + depth
    near = np.all(thi >= lo, axis=1) & np.all(tlo <= hi, axis=1) & (v[f, 1].min(axis=1) <= back)
    for t in tri[near]:
        a, b, c = t
        den = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
        if abs(den) < 1e-18:
            continue                                                       # edge-on: covers nothing
        i0, j0 = np.maximum(np.floor((t.min(axis=0) - lo) / pixel).astype(int), 0)
        i1, j1 = np.minimum(np.ceil((t.max(axis=0) - lo) / pixel).astype(int), shape)
        if i1 <= i0 or j1 <= j0:
            continue
        px = lo[0] + (np.arange(i0, i1) + 0.5) * pixel
        pz = lo[1] + (np.arange(j0, j1) + 0.5) * pixel
        X, Z = np.meshgrid(px, pz, indexing="ij")
        w0 = ((b[1] - c[1]) * (X - c[0]) + (c[0] - b[0]) * (Z - c[1])) / den
        w1 = ((c[1] - a[1]) * (X - c[0]) + (a[0] - c[0]) * (Z - c[1])) / den
        eps = 1e-9
        inside = (w0 >= -eps) & (w1 >= -eps) & (1.0 - w0 - w1 >= -eps)
        covered[i0:i1, j0:j1] |= inside
    return ~covered


def mouth_open_area(head: "Head | Mouth", positions: ArrayLike, pixel: float = AREA_PIXEL,
                    depth: float = AREA_DEPTH) -> float | np.ndarray:
    """The mouth's open area in the front view, m² (open_area of the mouth opening's loop on the posed skin): what
    shows of the teeth and the dark behind between the lips. Needs a mouth opening (MimeticError on a closed
    skin). positions: (n, 3) or (f, n, 3) float64 metres. Returns float or (f,)."""
    m = mouth_of(head)
    if not m.has_opening:
        raise MimeticError(f"head '{m.head.name}': its skin has no mouth opening to measure the open area of")
    assert m.upper_edge is not None and m.lower_edge is not None
    x = _frames(positions, len(m.head.skin.vertices))
    loop = np.concatenate([m.upper_edge, m.lower_edge[::-1][1:-1]])
    faces = m.head.skin.faces
    if x.ndim == 2:
        return open_area(x, faces, loop, pixel, depth)
    return np.array([open_area(xi, faces, loop, pixel, depth) for xi in x])


def opening_shape(vertices: ArrayLike, faces: ArrayLike, loop: ArrayLike, pixel: float = AREA_PIXEL,
                  depth: float = AREA_DEPTH) -> tuple[float, float, float]:
    """The largest open part of a hole seen from the front (the raster of open_area, its 8-connected pieces): (area
    m², width m — its extent across (X) —, height m — its tallest column (Z)). (0, 0, 0) when nothing is open. A
    slit is wide and low; a rounded mouth's opening is narrow and about half as high as it is wide."""
    import cv2

    open_ = _uncovered(vertices, faces, loop, pixel, depth)
    if not open_.any():
        return 0.0, 0.0, 0.0
    n, labels, stats, _ = cv2.connectedComponentsWithStats(open_.astype(np.uint8), connectivity=8)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    part = labels == best
    columns = part.sum(axis=1)                     # per X column, the open pixels along Z
    xs = np.nonzero(columns)[0]
    return (float(part.sum()) * pixel * pixel, float(xs[-1] - xs[0] + 1) * pixel, float(columns.max()) * pixel)


def mouth_opening(head: "Head | Mouth", positions: ArrayLike, pixel: float = AREA_PIXEL,
                  depth: float = AREA_DEPTH) -> tuple[float, float, float]:
    """The mouth's largest open part in the front view (opening_shape on the mouth opening's loop): (area m², width
    m, height m). Its height over its width says how round it is. Needs a mouth opening (MimeticError on a closed
    skin). positions: (n, 3) float64 metres."""
    m = mouth_of(head)
    if not m.has_opening:
        raise MimeticError(f"head '{m.head.name}': its skin has no mouth opening to measure")
    assert m.upper_edge is not None and m.lower_edge is not None
    loop = np.concatenate([m.upper_edge, m.lower_edge[::-1][1:-1]])
    return opening_shape(np.asarray(positions, float), m.head.skin.faces, loop, pixel, depth)


def lip_protrusion(head: "Head | Mouth", positions: ArrayLike, rest: ArrayLike | None = None,
                   lip: str = "both") -> float | np.ndarray:
    """How far forward (-Y) the middle of the lips moved from rest, metres (negative: drawn back).

    The `upper_lip` and `lower_lip` landmarks (the lips' most forward points at rest) are followed on the skin; lip:
    "upper", "lower" or "both" (their mean). rest: the rest skin (n, 3) (default: the head's skin).
    Returns float or (f,) for (f, n, 3) positions.
    """
    m = mouth_of(head)
    n = len(m.head.skin.vertices)
    x = _frames(positions, n)
    r = m.head.skin.vertices if rest is None else _frames(rest, n)
    names = {"upper": ("upper_lip",), "lower": ("lower_lip",), "both": ("upper_lip", "lower_lip")}
    if lip not in names:
        raise MimeticError(f"lip must be 'upper', 'lower' or 'both', got {lip!r}")
    out = np.mean([(_landmark(m, k, x) - _landmark(m, k, r)) @ FORWARD for k in names[lip]], axis=0)
    return float(out) if np.ndim(out) == 0 else out


def mouth_width(head: "Head | Mouth", positions: ArrayLike) -> float | np.ndarray:
    """The distance between the lip corners (`lip_corner_L`, `lip_corner_R`), metres. Returns float or (f,)."""
    m = mouth_of(head)
    x = _frames(positions, len(m.head.skin.vertices))
    cr, cl, _, _ = _corners(m, x)
    out = np.linalg.norm(cl - cr, axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def lower_lip_to_upper_teeth(head: "Head | Mouth", positions: ArrayLike) -> float | np.ndarray:
    """The signed distance from the lower lip to the upper central incisors' incisal edges, metres: the least
    distance of the lower lip's central points (Mouth.lower_patch: the mouth opening's lower edge within half the
    mouth's half width of the midline, or on a closed scan the lower lip's front between its most forward point
    and the corners' height) to the edge faces (within INCISAL_BAND of each crown's lowest point), negative when a
    lip point is inside a crown (the teeth are not walls for the skin, core.sim.engine).

    The upper teeth are fixed to the skull, so no jaw pose is needed. Raises MimeticError when the head has no upper
    teeth. Returns float or (f,) for (f, n, 3) positions.
    """
    from ..geometry.proximity import build_bvh, closest_points, winding_numbers

    m = mouth_of(head)
    if m.incisal_vertices is None:
        raise MimeticError(f"head '{m.head.name}': it has no upper teeth to measure the lower lip against")
    # incisal_edges gives the four together: all arrays, or None.
    assert m.incisal_faces is not None and m.crowns_vertices is not None and m.crowns_faces is not None
    x = _frames(positions, len(m.head.skin.vertices))
    p = x[..., m.lower_patch, :]
    flat = p.reshape(-1, 3)
    _, d, _ = closest_points(m.incisal_vertices, m.incisal_faces, flat,
                             bvh=build_bvh(m.incisal_vertices, m.incisal_faces))
    inside = winding_numbers(m.crowns_vertices, m.crowns_faces, flat) > 0.5
    signed = np.where(inside, -d, d).reshape(p.shape[:-1])
    out = signed.min(axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def jaw_opening(head: "Head | Mouth", positions: ArrayLike, rest: ArrayLike | None = None) -> float | np.ndarray:
    """How much farther the chin is from the subnasale than at rest, metres: the skin's measure of the jaw's
    opening (both landmarks on the midline, the subnasale fixed to the cranium, the chin carried by the mandible).
    Raises MimeticError without both landmarks. Returns float or (f,)."""
    m = mouth_of(head)
    for k in ("subnasale", "chin"):
        if k not in m.landmarks:
            raise MimeticError(f"head '{m.head.name}': cannot measure the jaw opening without the skin landmark "
                               f"'{k}'")
    n = len(m.head.skin.vertices)
    x = _frames(positions, n)
    r = m.head.skin.vertices if rest is None else _frames(rest, n)

    def span(p):
        return np.linalg.norm(_landmark(m, "chin", p) - _landmark(m, "subnasale", p), axis=-1)

    out = span(x) - span(r)
    return float(out) if np.ndim(out) == 0 else out


def incisal_opening(head: "Head", jaw_rotation: float, jaw_translation: float = 0.0) -> float:
    """How far the lower central incisors' incisal point drops below its rest height for a jaw pose (core.anatomy.jaw),
    metres along the head's up axis (the upper row is fixed to the skull, so this is the change of the vertical
    interincisal distance; the clinical opening adds the rest overlap, the overbite). Raises MimeticError without
    lower teeth with tooth numbers."""
    from ..anatomy.jaw import jaw_pose

    teeth = head.parts.get("teeth_lower")
    if teeth is None or not teeth.attributes or "tooth" not in teeth.attributes:
        raise MimeticError(f"head '{head.name}': it has no lower teeth with tooth numbers (core.anatomy.teeth)")
    f = teeth.faces[np.isin(teeth.attributes["tooth"], (31, 41))]
    if len(f) == 0:
        raise MimeticError(f"head '{head.name}': its lower teeth lack the central incisors 31 and 41")
    v = teeth.vertices[np.unique(f)]
    # The incisal point: the highest point of the lower central incisors (skull frame +Z up), on their mean x.
    tip = v[np.argmax(v[:, 2])].copy()
    tip[0] = v[:, 0].mean()
    tip = head.to_head(tip[None])[0]
    moved = jaw_pose(head, jaw_rotation, jaw_translation).move_points(tip[None], role="teeth_lower")[0]
    return float((tip - moved) @ UP)
