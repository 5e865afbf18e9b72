"""Eyelid closure: the lids as a kinematic layer on top of the simulated skin (paper §4.1 "the aperture of the
eyelids", §5.4 blinking).

Each eye's lids are the skin vertices around its palpebral fissure. At closure c the upper lid turns down over the
eyeball about the eye's horizontal axis (the head frame's x axis through the eye centre) and the lower lid turns up
about the same axis, so lid skin keeps its distance from the eye centre: it slides over the eyeball instead of
cutting into it. At c = 1 the margins meet on a line LOWER_SHARE of the way up from the lower margin (the lower lid
travels ~20 % of the fissure, the upper lid the rest). Where the turned lid would come nearer the eye's surface (the
cornea bulges ~1.1 mm beyond the sclera sphere) than `clearance`, it is pushed out radially.

Weights: 1 on the lid margin, falling smoothly (smoothstep of the distance to the margin) to 0 at `upper_reach`
toward the brow and `lower_reach` toward the cheek; each vertex turns by its weight times its column's travel, the
angle that takes the margin above or below it to the meeting line. Travel is 0 at the eye corners.

Finding the fissure:
- "opening": the skin's boundary loop around the eye (the generic head cuts one, core.anatomy.generic_head): the loop is
  the margin, split into upper and lower lid at its two corners (the loop's extreme points along x).
- "eye surface": a closed scan with no opening. The skin lying on the placed eyeball (within `eye_tolerance` of its
  surface) is the visible eye; the lid vertices bordering it are the margin. A scan whose skin passes through the
  placed eyeball (its eyes are closed, or the eye does not fit the socket) has no fissure to close: that eye is
  skipped with the reason.

Gaze (paper §4.1, lids following the eyes): looking down lowers the lids and looking up raises them. The upper lid
follows the eye's vertical rotation nearly one to one (Becker & Fuchs 1988, "Lid-eye coordination during vertical gaze
changes in man and monkey", J Neurophysiol 60(4):1227-1252: upper-lid and eye rotation matched within ~10 % over
+-30°); the lower lid moves far less, mostly in downgaze (gain `lower_gaze_gain`, 0.3 by default: a modelling
choice, not a fitted figure). Each lid vertex turns by its weight times gain times the eye's pitch, about the same
axis as the blink; toward the other lid the turn saturates smoothly (cap · tanh(turn / cap)) at `gaze_cap` of the
lid's own closure travel, so the fissure never shuts by gaze alone. With a blink on top the two blend: closure c
turns a vertex by c · blink angle + (1 - c) · gaze angle, so a full blink closes the lids wherever the eyes look.

Frames: head frame, metres. Eyes take only the skull's uniform scale and their placed centre (paper §4.3 footnote),
so the eye looks along the head frame's -Y and turns about its +X, like core.anatomy.eyes.place_eye. Lengths in
EyelidParams are at the reference skull's size and scale with the head's uniform scale.
"""

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..geometry.mesh import boundary_loops, edges_with_counts
from .head import EYE_SIDES, Head
from .reference import EYE_RADIUS

SOURCES = ("opening", "eye surface")


@dataclass(frozen=True)
class EyelidParams:
    """How the lids move. Metres at the reference skull's size (scaled by the head's uniform scale).

    upper_reach, lower_reach: distance from the margin at which the lid's weight reaches 0 (the upper lid is the
    taller: margin to brow ~10-15 mm, to the cheek ~6-8 mm). lower_share: fraction of the fissure the lower lid
    closes (the upper lid closes the rest). clearance: the least gap kept between a moving lid vertex and the eye's
    surface. eye_tolerance: on a scan without an eye opening, skin within this distance of the eye's surface is
    taken as the eye itself. upper_gaze_gain, lower_gaze_gain: lid rotation per unit of the eye's pitch (see the
    module doc). gaze_cap: the largest share of its closure travel a lid covers by gaze.
    """

    upper_reach: float = 0.012
    lower_reach: float = 0.007
    lower_share: float = 0.2
    clearance: float = 0.0003
    eye_tolerance: float = 0.00005
    upper_gaze_gain: float = 1.0
    lower_gaze_gain: float = 0.3
    gaze_cap: float = 0.6

    def __post_init__(self):
        for name in ("upper_reach", "lower_reach", "lower_share", "clearance", "eye_tolerance", "upper_gaze_gain",
                     "lower_gaze_gain", "gaze_cap"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise MimeticError(f"eyelid parameters: {name} must be a finite number, got {v!r}")
        for name in ("upper_reach", "lower_reach"):
            if not getattr(self, name) > 0:
                raise MimeticError(f"eyelid parameters: {name} must be positive (metres), got {getattr(self, name)}")
        if not 0 <= self.lower_share <= 1:
            raise MimeticError(f"eyelid parameters: lower_share must be in [0, 1], got {self.lower_share}")
        if not 0 <= self.gaze_cap < 1:
            raise MimeticError(f"eyelid parameters: gaze_cap must be in [0, 1), got {self.gaze_cap}")
        for name in ("clearance", "eye_tolerance", "upper_gaze_gain", "lower_gaze_gain"):
            if getattr(self, name) < 0:
                raise MimeticError(f"eyelid parameters: {name} must not be negative, got {getattr(self, name)}")


@dataclass
class Lid:
    """The lids of one eye. Head frame, metres.

    side: "L" or "R". source: how the fissure was found (SOURCES). centre: (3,) eye centre. radius: eyeball (sclera
    sphere) radius. vertices: (k,) int64 skin vertices that move. angles: (k,) float64 radians each turns at closure 1,
    positive = down (upper lid), negative = up (lower lid). weights: (k,) float64 in (0, 1]. upper_margin,
    lower_margin: int64 skin vertices of each margin from one corner to the other, sorted along x, corners included.
    """

    side: str
    source: str
    centre: np.ndarray
    radius: float
    vertices: np.ndarray
    angles: np.ndarray
    weights: np.ndarray
    upper_margin: np.ndarray
    lower_margin: np.ndarray


@dataclass
class Eyelids:
    """Eyelid closure for one head's skin (n_skin vertices). lids: side -> Lid (a side may be missing; skipped says
    why). profile_alpha, profile_radius: the eye's surface as radius (m) against the angle (rad) from its view axis,
    increasing angles, for the clearance test. clearance: metres. upper_gaze_gain, lower_gaze_gain, gaze_cap: how the
    lids follow the gaze (EyelidParams)."""

    n_skin: int
    lids: dict
    profile_alpha: np.ndarray
    profile_radius: np.ndarray
    clearance: float
    skipped: dict = field(default_factory=dict)
    upper_gaze_gain: float = 1.0
    lower_gaze_gain: float = 0.3
    gaze_cap: float = 0.6

    def surface_radius(self, alpha: np.ndarray) -> np.ndarray:
        """Distance (m) from the eye centre to the eye's surface at angles alpha (rad) from the view axis."""
        return np.interp(alpha, self.profile_alpha, self.profile_radius)

    def displace(self, positions: npt.ArrayLike, closure_L: float = 0.0, closure_R: float = 0.0,
                 pitch_L: float = 0.0, pitch_R: float = 0.0) -> np.ndarray:
        """The skin with the lids closed by closure_L / closure_R in [0, 1] (0 open as modelled, 1 shut) and
        following the eyes' pitch_L / pitch_R (rad, positive up; core.anatomy.gaze) — see the module doc.

        positions: (n_skin, 3) float64 metres, head frame — the skin as simulated. Returns a new (n_skin, 3) float64
        array; vertices outside the lids are copied bit for bit, and closure 0 with pitch 0 returns the positions
        exactly.
        """
        try:
            p = np.asarray(positions, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise MimeticError(f"eyelids: positions must be an (n, 3) array of metres ({exc})") from exc
        if p.shape != (self.n_skin, 3):
            raise MimeticError(f"eyelids: positions must be ({self.n_skin}, 3), one row per skin vertex; "
                               f"got {p.shape}")
        out = p.copy()
        for side, closure, pitch in (("L", closure_L, pitch_L), ("R", closure_R, pitch_R)):
            c = _check_closure(closure, side)
            e = _check_pitch(pitch, side)
            lid = self.lids.get(side)
            if lid is None or (c == 0.0 and e == 0.0):
                continue
            theta = c * lid.angles
            if e != 0.0 and c < 1.0:
                theta = theta + (1.0 - c) * self.gaze_angles(lid, e)
            out[lid.vertices] = self._turn(p[lid.vertices], lid, theta)
        return out

    def gaze_angles(self, lid: Lid, pitch: float) -> np.ndarray:
        """(k,) float64 radians each of lid.vertices turns (positive down) when the eye's pitch is `pitch` (rad,
        positive up), with the lids open: weight x gain x -pitch, saturating (cap · tanh(move / cap)) at gaze_cap
        of the lid's closure travel toward the other lid."""
        down = -float(pitch)
        upper = lid.angles > 0
        # A vertex's closure travel is its angle over its weight: the margin's travel in that column.
        travel = np.abs(lid.angles) / np.maximum(lid.weights, 1e-300)
        move = np.where(upper, self.upper_gaze_gain * down, self.lower_gaze_gain * down)
        cap = np.maximum(self.gaze_cap * travel, 1e-12)
        # Toward the other lid the travel saturates smoothly at the cap (tanh: slope 1 at 0, no kink, so the lid
        # keys of a bake blend it well); away from it the lid follows the gain.
        toward = np.where(upper, move > 0, move < 0)
        return lid.weights * np.where(toward, cap * np.tanh(move / cap), move)

    def _turn(self, points, lid, theta):
        """(k, 3) lid points turned by theta ((k,) rad, positive down) about the eye's x axis, kept clear of the
        eye."""
        q = points - lid.centre
        cos, sin = np.cos(theta), np.sin(theta)
        b, h = -q[:, 1], q[:, 2]                     # forward and up components
        # Lower the elevation atan2(h, b) by theta: a rotation about x, so x and the distance to the centre stay.
        b1 = b * cos + h * sin
        h1 = h * cos - b * sin
        r = np.linalg.norm(q, axis=1)
        safe = np.maximum(r, 1e-300)
        floor0 = self.surface_radius(np.arccos(np.clip(b / safe, -1.0, 1.0))) + self.clearance
        floor1 = self.surface_radius(np.arccos(np.clip(b1 / safe, -1.0, 1.0))) + self.clearance
        # Push out only by how much the eye's surface rises under the turned vertex beyond where it already was, so a
        # lid modelled closer than the clearance does not jump at small closures.
        push = np.maximum(floor1 - np.maximum(r, floor0), 0.0)
        scale = (r + push) / safe
        moved = np.stack([q[:, 0] * scale, -b1 * scale, h1 * scale], axis=1)
        return lid.centre + moved


def build_eyelids(head: Head, params: EyelidParams | None = None,
                  report: dict[str, Any] | None = None) -> Eyelids | None:
    """Eyelid closure for a Head (core.anatomy.head), or None when no eye has lids to close.

    params: EyelidParams (defaults when None). report: optional dict, filled with "reason" (why the result is None,
    or why a side was skipped; "" when both eyes work) and per side ("L", "R") a dict: source, moving vertices, upper
    and lower margin vertex counts, rest gap at the centre line (mm) and the travel there (degrees, upper and lower).
    """
    params = EyelidParams() if params is None else params
    if not isinstance(params, EyelidParams):
        raise MimeticError(f"eyelids: params must be EyelidParams, got {type(params).__name__}")
    info = {} if report is None else report
    info["reason"] = ""
    sides = [s for s in EYE_SIDES if s in head.eye_centers]
    if not sides:
        info["reason"] = f"head '{head.name}' has no eyes (no eye centres), so it has no eyelids to close"
        return None
    scale = head.uniform_scale()
    alpha, radius = _eye_profile(head.eye_mesh, scale)
    sclera = float(radius.min())
    skin = head.skin
    v = skin.vertices
    try:
        loops = [np.asarray(l, np.int64) for l in boundary_loops(skin.faces)]
    except MimeticError:
        loops = []          # a scan with a pinched boundary: treat it as closed and look at the eye's surface
    neighbours = None
    lids, skipped = {}, {}
    for side in sides:
        centre = head.to_head(np.asarray(head.eye_centers[side], float)[None])[0]
        loop = _eye_loop(v, loops, centre, sclera)
        if loop is not None:
            source, margin, on_eye = "opening", loop, np.zeros(0, np.int64)
        else:
            if neighbours is None:
                neighbours, _ = edges_with_counts(skin.faces)
            source = "eye surface"
            margin, on_eye, why = _surface_fissure(v, neighbours, centre, alpha, radius,
                                                   params.eye_tolerance * scale, sclera)
            if margin is None:
                skipped[side] = f"{side} eye of head '{head.name}': {why}"
                continue
        lid, why, stats = _lid_from_margin(v, side, source, centre, sclera, margin, on_eye, params, scale)
        if lid is None:
            skipped[side] = f"{side} eye of head '{head.name}': {why}"
            continue
        lids[side] = lid
        info[side] = stats
    for side in EYE_SIDES:
        if side not in head.eye_centers:
            skipped[side] = f"{side} eye of head '{head.name}': the head has no {side} eye centre"
    info["reason"] = "; ".join(skipped[s] for s in EYE_SIDES if s in skipped)
    if not lids:
        return None
    return Eyelids(len(v), lids, alpha, radius, params.clearance * scale, skipped, params.upper_gaze_gain,
                   params.lower_gaze_gain, params.gaze_cap)


# --- geometry ---------------------------------------------------------------------------------------------------

def _eye_profile(eye_mesh, scale):
    """The eye's surface as (alpha (r,) rad increasing from 0 to pi, radius (r,) m): per latitude ring of the eyeball
    mesh (core.anatomy.eyes.build_eyeball, looking along -Y), the largest vertex distance; a sphere of EYE_RADIUS
    without one.

    Linear interpolation between rings lies outside the mesh's flat facets, so it bounds the rendered eye from
    outside."""
    if eye_mesh is None or len(eye_mesh.vertices) == 0:
        return np.array([0.0, np.pi]), np.full(2, EYE_RADIUS * scale)
    p = np.asarray(eye_mesh.vertices, float)
    r = np.linalg.norm(p, axis=1)
    keep = r > 0
    p, r = p[keep], r[keep]
    a = np.arccos(np.clip(-p[:, 1] / r, -1.0, 1.0))
    key = np.round(a, 9)
    rings, inv = np.unique(key, return_inverse=True)
    rad = np.zeros(len(rings))
    np.maximum.at(rad, inv.ravel(), r)
    if rings[0] > 0:
        rings, rad = np.concatenate([[0.0], rings]), np.concatenate([[rad[0]], rad])
    if rings[-1] < np.pi:
        rings, rad = np.concatenate([rings, [np.pi]]), np.concatenate([rad, [rad[-1]]])
    return rings, rad * scale


def _eye_coordinates(points, centre):
    """(a, b, h) of (k, 3) head-frame points about an eye centre: x (subject's left), forward (-Y), up (+Z)."""
    d = np.asarray(points, float) - centre
    return d[:, 0], -d[:, 1], d[:, 2]


def _eye_loop(v, loops, centre, sclera):
    """The boundary loop that rings this eye's view axis in front of it (the eye opening), or None."""
    best, best_d = None, np.inf
    for loop in loops:
        a, b, h = _eye_coordinates(v[loop], centre)
        dist = np.linalg.norm(v[loop].mean(axis=0) - centre)
        if dist > 2.0 * sclera or b.mean() <= 0:
            continue
        # Winding number of the loop, seen from the front, around the view axis: a fissure surrounds it.
        ang = np.arctan2(h, a)
        turns = np.sum(np.angle(np.exp(1j * (np.roll(ang, -1) - ang)))) / (2 * np.pi)
        if abs(turns) > 0.5 and dist < best_d:
            best, best_d = loop, dist
    return best


def _surface_fissure(v, edges, centre, alpha, radius, tolerance, sclera):
    """On a closed skin: (margin (m,) int64, on_eye (e,) int64, reason) — the lid vertices bordering the skin that
    lies on the eye's surface. margin is None (and reason says why) when there is none, or when the skin passes
    through the eyeball."""
    a, b, h = _eye_coordinates(v, centre)
    r = np.sqrt(a * a + b * b + h * h)
    ang = np.arccos(np.clip(b / np.maximum(r, 1e-300), -1.0, 1.0))
    near = np.nonzero((r < 2.0 * sclera) & (ang < np.deg2rad(80.0)))[0]
    if len(near) == 0:
        return None, None, "no skin lies in front of the eye (the eye is not under this skin)"
    surface = np.interp(ang[near], alpha, radius)
    depth = surface - r[near]
    inside = depth > tolerance
    if inside.any():
        return None, None, (f"the skin passes through the eyeball ({int(inside.sum())} skin vertices up to "
                            f"{depth.max() * 1e3:.1f} mm inside its surface): the scan's eyes are closed or the "
                            f"placed eye does not fit the eye socket, so there is no open fissure to close")
    on = near[np.abs(depth) <= tolerance]
    if len(on) == 0:
        return None, None, (f"no eye opening in the skin and no skin on the eyeball's surface (nearest "
                            f"{(-depth).min() * 1e3:.2f} mm outside it): the eye is covered, there is no fissure")
    is_on = np.zeros(len(v), bool)
    is_on[on] = True
    touch = is_on[edges[:, 0]] != is_on[edges[:, 1]]
    border = np.unique(edges[touch].ravel())
    margin = border[~is_on[border]]
    return margin, on, ""


def _segment_distances(points, chain):
    """(k,) distance (m) from (k, 3) points to the polyline (m, 3)."""
    p0, p1 = chain[:-1], chain[1:]
    d = p1 - p0
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    t = np.clip(np.einsum("kij,ij->ki", points[:, None, :] - p0[None], d) / dd, 0.0, 1.0)
    foot = p0[None] + t[..., None] * d[None]
    return np.linalg.norm(points[:, None, :] - foot, axis=2).min(axis=1)


def _smoothstep_down(d, reach):
    """1 at d = 0, 0 from d = reach on, C1 (a smoothstep)."""
    s = np.clip(d / reach, 0.0, 1.0)
    return 1.0 - s * s * (3.0 - 2.0 * s)


def _lid_from_margin(v, side, source, centre, sclera, margin, on_eye, params, scale):
    """(Lid, "", stats) for an eye whose fissure is bordered by the margin vertices, or (None, reason, None)."""
    margin = np.unique(np.asarray(margin, np.int64))
    a, b, h = _eye_coordinates(v[margin], centre)
    phi = np.arctan2(h, b)
    k0, k1 = int(np.argmin(a)), int(np.argmax(a))
    if k0 == k1 or a[k1] - a[k0] < 0.25 * sclera:
        return None, "the eye opening is too narrow to tell its corners apart", None
    # Upper and lower margin: above or below the chord between the corners (in elevation against x).
    chord = phi[k0] + (phi[k1] - phi[k0]) * (a - a[k0]) / (a[k1] - a[k0])
    rest = np.ones(len(margin), bool)
    rest[[k0, k1]] = False
    up = rest & (phi > chord)
    low = rest & ~(phi > chord)
    if not up.any() or not low.any():
        return None, "the eye opening has no upper or no lower margin between its corners", None
    chains = {}
    for name, sel in (("upper", up), ("lower", low)):
        idx = np.concatenate([[k0], np.nonzero(sel)[0], [k1]])
        idx = idx[np.argsort(a[idx], kind="stable")]
        chains[name] = idx

    def elevation(name, x):
        idx = chains[name]
        return np.interp(x, a[idx], phi[idx])

    def gap(x):
        return np.maximum(elevation("upper", x) - elevation("lower", x), 0.0)

    # Candidates: every skin vertex near enough to a margin, in front of the eye, and not the eye itself.
    reach_up, reach_low = params.upper_reach * scale, params.lower_reach * scale
    ca, cb, ch = _eye_coordinates(v, centre)
    cr = np.sqrt(ca * ca + cb * cb + ch * ch)
    span = np.linalg.norm(v[margin] - centre, axis=1).max() + max(reach_up, reach_low)
    cand = np.nonzero((cr < span) & (cb > 0))[0]
    cand = cand[~np.isin(cand, on_eye)]
    x = ca[cand]
    e = np.arctan2(ch[cand], cb[cand])
    above = e >= 0.5 * (elevation("upper", x) + elevation("lower", x))
    travel = gap(x)
    angles = np.zeros(len(cand))
    weights = np.zeros(len(cand))
    for name, sel, reach, share in (("upper", above, reach_up, 1.0 - params.lower_share),
                                    ("lower", ~above, reach_low, -params.lower_share)):
        if not sel.any():
            continue
        d = _segment_distances(v[cand[sel]], v[margin[chains[name]]])
        w = _smoothstep_down(d, reach)
        weights[sel] = w
        angles[sel] = share * w * travel[sel]
    moving = angles != 0.0
    if not moving.any():
        return None, "the eye opening is already closed (its upper and lower margins meet)", None
    lid = Lid(side=side, source=source, centre=centre, radius=sclera, vertices=cand[moving],
              angles=angles[moving], weights=weights[moving], upper_margin=margin[chains["upper"]],
              lower_margin=margin[chains["lower"]])
    stats = {"source": source, "moving_vertices": int(moving.sum()), "upper_margin": int(len(chains["upper"])),
             "lower_margin": int(len(chains["lower"])),
             "rest_gap_deg": float(np.rad2deg(gap(0.0))),
             "rest_gap_mm": float(gap(0.0) * np.linalg.norm(v[margin] - centre, axis=1).mean() * 1e3),
             "travel_upper_deg": float(np.rad2deg((1.0 - params.lower_share) * gap(0.0))),
             "travel_lower_deg": float(np.rad2deg(params.lower_share * gap(0.0)))}
    return lid, "", stats


def _check_closure(value, side):
    try:
        c = float(value)
    except (TypeError, ValueError) as exc:
        raise MimeticError(f"eyelids: closure_{side} must be a number in [0, 1], got {value!r}") from exc
    if not (np.isfinite(c) and 0.0 <= c <= 1.0):
        raise MimeticError(f"eyelids: closure_{side} must be in [0, 1] (0 open, 1 shut), got {value!r}")
    return c


def _check_pitch(value, side):
    try:
        e = float(value)
    except (TypeError, ValueError) as exc:
        raise MimeticError(f"eyelids: pitch_{side} must be a number of radians, got {value!r}") from exc
    if not (np.isfinite(e) and abs(e) <= np.pi / 2):
        raise MimeticError(f"eyelids: pitch_{side} must be within +-pi/2 radians (the eye's elevation), got {value!r}")
    return e
