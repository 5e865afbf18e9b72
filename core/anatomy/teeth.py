"""Generic teeth (paper §4.1): one row of 16 crowns per jaw, each a closed mesh shaped like its tooth type.

The upper row is fixed to the skull; the lower row moves with the mandible about the TMJ axis (``reference.tmj_axis``).
Both are built in the reference skull frame (metres, +Z up, -Y forward, +X the subject's left).

Sizes: Wheeler's Dental Anatomy, Physiology and Occlusion (Ash & Nelson, 8th ed. 2003; Nelson 9th ed. 2010), Table 1-1
"Measurements of the teeth: specifications for drawing and carving teeth of average size" (after G. V. Black) — crown
length (cervico-incisal/occlusal), mesio-distal crown diameter at the contact areas and at the cervix,
labio/bucco-lingual crown diameter at the height of contour and at the cervix. See ``CROWN_TABLE``.

Placement: every tooth is laid along its jaw's dental arch, a parabola in the occlusal plane. The upper arch is
``reference``'s: the incisal point (the contact of the central incisors) at y = ARCH_FRONT_Y, and the second molars'
central fossae at (+-ARCH_HALF_WIDTH, ARCH_BACK_Y). The curve is the line of incisal edges and central fossae. The lower
arch is the parabola's offset curve ``LOWER_ARCH_INSET`` inside it, the same at the front and at the sides, which gives
the normal overjet (2-3 mm) and puts the lower buccal cusps under the upper central fossae. Teeth follow the arch by arc
length in table order from the midline, separated by equal interproximal gaps chosen so that the second molars' centres
land on the arch's back point (never smaller than ``MIN_GAP``); each crown is bent along the arch like a real dental
arch, so neighbouring crowns cannot cross. (The gap is ~0.2-0.4 mm when the arch's length suits the table's widths; a
longer arch spaces the teeth out rather than moving the molars off the reference point.)

Vertically the upper crowns point down (-Z) with their lowest points on the occlusal plane (incisors reach
``OVERBITE`` / 2 below it, canines ``CANINE_OVERLAP`` / 2), the lower crowns point up to just under it (incisors
``OVERBITE`` / 2 above, canines ``CANINE_OVERLAP`` / 2). The occlusal
plane runs from OCCLUSAL_Z_FRONT at the incisal point to OCCLUSAL_Z_BACK at the second molars.

FDI numbering: quadrant 1 upper right (-X), 2 upper left (+X), 3 lower left (+X), 4 lower right (-X); tooth 1 central
incisor ... 8 third molar.
"""

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..geometry.mesh import TriMesh
from ..geometry.tube import pole_ring_faces
from .reference import ARCH_BACK_Y, ARCH_FRONT_Y, ARCH_HALF_WIDTH, OCCLUSAL_Z_BACK, OCCLUSAL_Z_FRONT

if TYPE_CHECKING:
    from .head import Head

# Wheeler Table 1-1, mm: (crown length, MD crown, MD at cervix, LL crown, LL at cervix) for teeth 1..8.
CROWN_TABLE = {
    "upper": {
        1: (10.5, 8.5, 7.0, 7.0, 6.0),    # central incisor
        2: (9.0, 6.5, 5.0, 6.0, 5.0),     # lateral incisor
        3: (10.0, 7.5, 5.5, 8.0, 7.0),    # canine
        4: (8.5, 7.0, 5.0, 9.0, 8.0),     # first premolar
        5: (8.5, 6.5, 5.0, 9.0, 8.0),     # second premolar
        6: (7.5, 10.0, 8.0, 11.0, 10.0),  # first molar
        7: (7.0, 9.0, 7.0, 11.0, 10.0),   # second molar
        8: (6.5, 8.5, 6.5, 10.0, 9.5),    # third molar
    },
    "lower": {
        1: (9.0, 5.0, 3.5, 6.0, 5.3),
        2: (9.5, 5.5, 4.0, 6.5, 5.8),
        3: (11.0, 7.0, 5.5, 7.5, 7.0),
        4: (8.5, 7.0, 5.0, 7.5, 6.5),
        5: (8.0, 7.0, 5.0, 8.0, 7.0),
        6: (7.5, 11.0, 9.0, 10.5, 9.0),
        7: (7.0, 10.5, 8.0, 10.0, 9.0),
        8: (7.0, 10.0, 7.5, 9.5, 9.0),
    },
}
KINDS = {1: "incisor", 2: "incisor", 3: "canine", 4: "premolar", 5: "premolar", 6: "molar", 7: "molar", 8: "molar"}

LOWER_ARCH_INSET = 0.0029   # m, lower arch inside the upper: overjet ~2.7 mm (normal 2-3 mm; Proffit, Fields & Sarver,
#                             Contemporary Orthodontics), and the lower buccal cusps under the upper central fossae.
OVERBITE = 0.0020           # m, vertical overlap of the incisors (normal ~2 mm, ibid.)
CANINE_OVERLAP = 0.0010     # m, the canines overlap half as much
POSTERIOR_CLEARANCE = 0.0002  # m, lower cusp tips stop this far under the plane, so the rows never touch at rest
MIN_GAP = 0.0002            # m, smallest interproximal gap along the arch
ROOT_SHOWN = 0.0030         # m, root beyond the cemento-enamel junction (the rest is hidden in bone)

# Long-axis inclination to the occlusal-plane normal, degrees, crown tipped labially/buccally. Incisors are proclined
# (cephalometric norm: upper incisor ~110 deg to the Frankfort plane, i.e. ~20 deg); the values here are gentler, so
# that on this arch the incisors clear each other at the overbite while the upper labial faces stay near vertical.
_TILT_DEG = {"upper": {1: 12, 2: 10, 3: 8, 4: 4, 5: 4, 6: 0, 7: 0, 8: 0},
             "lower": {1: 10, 2: 10, 3: 6, 4: 0, 5: 0, 6: 0, 7: 0, 8: 0}}

# Occlusal cusp elevations, mm above the crown's rim, at normalised positions (u mesio(-)/distal(+), v lingual(-)/
# buccal(+)), with normalised spreads. Premolars: a buccal and a lingual cusp (the lower first premolar's lingual cusp
# is small); molars: mesio-buccal, disto-buccal, mesio-lingual, disto-lingual (Wheeler chs. 8-11).
_CUSPS = {
    ("upper", 4): [(0.0, 0.42, 1.9, 0.50, 0.40), (0.0, -0.42, 1.5, 0.45, 0.38)],
    ("upper", 5): [(0.0, 0.42, 1.7, 0.50, 0.40), (0.0, -0.42, 1.6, 0.45, 0.38)],
    ("lower", 4): [(0.0, 0.35, 2.0, 0.50, 0.42), (0.0, -0.50, 0.7, 0.35, 0.30)],
    ("lower", 5): [(0.0, 0.40, 1.7, 0.50, 0.40), (0.0, -0.42, 1.4, 0.45, 0.38)],
}
for _jaw, _heights in (("upper", (1.6, 1.4, 1.7, 1.1)), ("lower", (1.5, 1.4, 1.7, 1.6))):
    for _t, _scale in ((6, 1.0), (7, 0.95), (8, 0.85)):
        _CUSPS[(_jaw, _t)] = [(cu, cv, h * _scale, 0.40, 0.40) for (cu, cv), h in
                              zip(((-0.45, 0.45), (0.45, 0.45), (-0.45, -0.45), (0.45, -0.45)), _heights)]
_DOME = 0.6   # mm, the convexity of a posterior occlusal table under its cusps


def interpolate_occlusal_z(y: npt.ArrayLike) -> np.ndarray:
    """Height (m) of the occlusal plane at y (m): linear from the incisal point to the second molars, extended."""
    t = (np.asarray(y, dtype=np.float64) - ARCH_FRONT_Y) / (ARCH_BACK_Y - ARCH_FRONT_Y)
    return OCCLUSAL_Z_FRONT + (OCCLUSAL_Z_BACK - OCCLUSAL_Z_FRONT) * t


def _reference_parabola(n, reach):
    """Dense samples of the reference arch parabola on the left half: points (n, 2) m, arc length (n,) m.

    y = ARCH_FRONT_Y + (ARCH_BACK_Y - ARCH_FRONT_Y) (x / ARCH_HALF_WIDTH)^2 for x in [0, reach * ARCH_HALF_WIDTH].
    """
    x = np.linspace(0.0, reach * ARCH_HALF_WIDTH, n)
    y = ARCH_FRONT_Y + (ARCH_BACK_Y - ARCH_FRONT_Y) * (x / ARCH_HALF_WIDTH) ** 2
    xy = np.stack([x, y], axis=1)
    return xy, _arc_length(xy)


def _arc_length(xy):
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


def _outward_normals(xy):
    """(n, 2) outward unit normals of a left-half arch polyline (the tangent turned clockwise)."""
    t = np.gradient(xy, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.stack([t[:, 1], -t[:, 0]], axis=1)


def sample_arch(jaw: str = "upper", n: int = 4001,
                reach: float = 1.6) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A jaw's arch line — the crowns' centre line through the incisal edges and central fossae — on the left half.

    The upper arch line is the reference parabola itself; the lower one runs LOWER_ARCH_INSET inside it (an offset
    curve, so the inset is the same at the incisors and at the molars).
    Returns (points (n, 2) m, outward unit normals (n, 2), arc length from the midline (n,) m, index k of the second
    molars' centre: the point under the parabola's (ARCH_HALF_WIDTH, ARCH_BACK_Y)).
    """
    if jaw not in ("upper", "lower"):
        raise MimeticError(f"unknown jaw {jaw!r}; choose 'upper' or 'lower'")
    line, _ = _reference_parabola(n, reach)
    k = int(np.argmin(np.abs(line[:, 0] - ARCH_HALF_WIDTH)))
    normal = _outward_normals(line)
    if jaw == "lower":
        line = line - LOWER_ARCH_INSET * normal
        normal = _outward_normals(line)
    return line, normal, _arc_length(line), k


def _arch_frame(line, normal, s, at):
    """Points (k, 2) and outward unit normals (k, 2) on an arch line at signed arc lengths at (k,), m.

    Negative arc lengths are on the right half (the mirror image of the left)."""
    sign = np.where(at < 0, -1.0, 1.0)
    a = np.abs(at)
    pts = np.stack([np.interp(a, s, line[:, 0]), np.interp(a, s, line[:, 1])], axis=1)
    nrm = np.stack([np.interp(a, s, normal[:, 0]), np.interp(a, s, normal[:, 1])], axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    pts[:, 0] *= sign
    nrm[:, 0] *= sign
    return pts, nrm


def _smooth_profile(knots):
    """A smooth function of normalised depth s from (s, value) knots: linear interpolation softened by a Gaussian."""
    ks, kv = np.array(knots, dtype=np.float64).T
    grid = np.linspace(ks[0] - 0.2, ks[-1] + 0.2, 600)
    lin = np.interp(grid, ks, kv)
    step = grid[1] - grid[0]
    sig = 0.05 / step
    g = np.exp(-0.5 * (np.arange(-int(4 * sig), int(4 * sig) + 1) / sig) ** 2)
    g /= g.sum()
    pad = len(g) // 2
    sm = np.convolve(np.pad(lin, pad, mode="edge"), g, mode="valid")
    return lambda s: np.interp(s, grid, sm)


def _tooth_shape(jaw, t):
    """The shape recipe of tooth t (1..8) of a jaw, all lengths in mm.

    Returns a dict: H, W (crown length, MD width), width(s) and thick(s) profiles over normalised depth s (0 at the
    occlusal tip, 1 at the cervix), buccal share of the thickness, lingual taper, superellipse exponent, the occlusal
    depth field depth(u, v) (mm below the tip, normalised coordinates), and the mesh resolution.
    """
    H, W, Wc, T, Tc = CROWN_TABLE[jaw][t]
    kind = KINDS[t]
    s_end = 1.0 + ROOT_SHOWN * 1e3 / H
    if kind == "incisor":
        # Chisel: widest at the incisal third, a thin incisal edge thickening to the cingulum at the cervical third.
        width = _smooth_profile([(0, 0.92), (0.12, 1.0), (0.3, 1.0), (0.6, 0.93), (1.0, Wc / W),
                                 (s_end, 0.72 * Wc / W)])
        thick = _smooth_profile([(0, 1.0), (0.15, 1.6), (0.3, 2.8), (0.5, 0.85 * T), (0.78, T), (1.0, Tc),
                                 (s_end, 0.8 * Tc)])
        corner_m, corner_d = (0.5, 0.9) if t == 1 else (0.9, 1.6)   # laterals: rounder incisal angles, distal most

        def depth(u, v):
            return 0.40 * v ** 2 + np.where(u < 0, corner_m, corner_d) * np.abs(u) ** 6

        return dict(H=H, W=W, width=width, thick=thick, share=0.40, taper=0.15, p=2.2, depth=depth, n=20, cap=3)
    if kind == "canine":
        # One pointed cusp: the mesial cusp ridge is shorter than the distal one (Wheeler ch. 7).
        width = _smooth_profile([(0, 0.85), (0.25, 1.0), (0.42, 1.0), (1.0, Wc / W), (s_end, 0.72 * Wc / W)])
        thick = _smooth_profile([(0, 2.0), (0.2, 3.8), (0.5, 0.9 * T), (0.75, T), (1.0, Tc), (s_end, 0.8 * Tc)])

        def depth(u, v):
            return 2.4 * np.abs(u + 0.1) ** 1.2 + 0.8 * v ** 2

        return dict(H=H, W=W, width=width, thick=thick, share=0.45, taper=0.10, p=2.0, depth=depth, n=20, cap=4)
    cusps = _CUSPS[(jaw, t)]

    def depth(u, v):
        # A low dome carries the cusps, so the occlusal third stays convex out to the crown's outline.
        h = _DOME * (1 - np.clip(u ** 2 + v ** 2, 0, 1))
        for cu, cv, a, su, sv in cusps:
            h = h + a * np.exp(-((u - cu) / su) ** 2 - ((v - cv) / sv) ** 2)
        # Marginal ridges close the occlusal table mesially and distally.
        h = h + 0.6 * np.exp(-((np.abs(u) - 0.70) / 0.18) ** 2) * np.clip(1 - v ** 2, 0, 1)
        return -h     # shifted to zero at the highest cusp by the caller

    if kind == "premolar":
        # Occlusal third converging on the cusps; contacts at the occlusal/middle third junction (Wheeler ch. 8-9).
        width = _smooth_profile([(0, 0.78), (0.3, 1.0), (0.45, 1.0), (1.0, Wc / W), (s_end, 0.75 * Wc / W)])
        thick = _smooth_profile([(0, 0.6 * T), (0.22, 0.82 * T), (0.5, T), (0.7, 0.97 * T), (1.0, Tc),
                                 (s_end, 0.8 * Tc)])
        return dict(H=H, W=W, width=width, thick=thick, share=0.5, taper=0.0, p=2.3, depth=depth, n=22, cap=6)
    width = _smooth_profile([(0, 0.8), (0.3, 1.0), (0.5, 1.0), (1.0, Wc / W), (s_end, 0.85 * Wc / W)])
    thick = _smooth_profile([(0, 0.62 * T), (0.22, 0.84 * T), (0.5, T), (0.7, 0.98 * T), (1.0, Tc), (s_end, 0.85 * Tc)])
    return dict(H=H, W=W, width=width, thick=thick, share=0.5, taper=0.0, p=2.8, depth=depth, n=26, cap=7)


def _build_local_tooth(shape):
    """One tooth in its own frame: vertices (n, 3) mm as (m mesio-distal, b bucco-lingual, d depth toward the root),
    faces (k, 3) of a closed sphere-like grid: occlusal pole, occlusal cap rings, wall rings, root cap rings, apex pole.

    The occlusal tip (smallest d) is at d = 0. Face winding is fixed later from the signed volume.
    """
    n, n_cap = shape["n"], shape["cap"]
    H, W, p = shape["H"], shape["W"], shape["p"]
    theta = 2 * np.pi * np.arange(n) / n
    c, s_ = np.cos(theta), np.sin(theta)
    cx = np.sign(c) * np.abs(c) ** (2 / p)
    cy = np.sign(s_) * np.abs(s_) ** (2 / p)

    def section(d, r=1.0):
        """Cross-section points (m, b) at depths d (n,) mm, scaled by r about the axis."""
        sn = d / H
        a = 0.5 * W * shape["width"](sn)
        tk = shape["thick"](sn)
        m = r * a * cx * (1 - shape["taper"] * np.clip(-cy, 0, 1))
        b = r * cy * np.where(cy >= 0, shape["share"] * tk, (1 - shape["share"]) * tk)
        return m, b

    # Occlusal cap: a height field over the crown outline; its boundary sets the top of the wall for each angle.
    radii = np.arange(1, n_cap + 1) / n_cap
    cap_u = radii[:, None] * cx[None, :]
    cap_v = radii[:, None] * cy[None, :]
    cap_depth = shape["depth"](cap_u, cap_v)
    pole_depth = float(shape["depth"](np.zeros(1), np.zeros(1))[0])
    top = min(cap_depth.min(), pole_depth)
    cap_depth -= top
    pole_depth -= top
    rim = cap_depth[-1]                                         # (n,) depth of the wall's top ring
    rings = []
    for k, r in enumerate(radii):
        m, b = section(rim, r)
        rings.append(np.stack([m, b, cap_depth[k]], axis=1))
    # Wall: from the rim down through the cervix to the end of the shown root, denser near the occlusal end.
    d_end = H + ROOT_SHOWN * 1e3
    for w in (0.05, 0.12, 0.21, 0.32, 0.45, 0.6, 0.78, 1.0):
        d = rim + (d_end - rim) * w
        m, b = section(d)
        rings.append(np.stack([m, b, d], axis=1))
    # Root end: a rounded cap.
    m_end, b_end = section(np.full(n, d_end))
    r_cap = 0.5 * min(np.abs(m_end).max(), np.abs(b_end).max())
    for phi in (np.pi / 6, np.pi / 3):
        shrink = np.cos(phi)
        rings.append(np.stack([m_end * shrink, b_end * shrink, np.full(n, d_end + r_cap * np.sin(phi))], axis=1))
    verts = np.concatenate([[[0.0, 0.0, pole_depth]], np.concatenate(rings), [[0.0, 0.0, d_end + r_cap]]])
    return verts, pole_ring_faces(len(rings), n)


def _signed_volume(vertices, faces):
    v = vertices[faces]
    return np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6


def _place_teeth(jaw, s, k_back):
    """Arc-length centres (8,) m of teeth 1..8 on the left half of a jaw's arch line, and the interproximal gap (m)."""
    widths = np.array([CROWN_TABLE[jaw][t][1] for t in range(1, 9)]) * 1e-3
    s_back = s[k_back]                                           # arc length to the second molars' centre
    # centre of tooth i = (i + 1/2) gaps + widths before it + half its own width; solve for the gap at tooth 7.
    gap = (s_back - widths[:6].sum() - widths[6] / 2) / 6.5
    gap = max(gap, MIN_GAP)
    centres = gap * (np.arange(8) + 0.5) + np.concatenate([[0.0], np.cumsum(widths)[:-1]]) + widths / 2
    return centres, gap


def build_teeth(jaw: str = "upper") -> TriMesh:
    """The 16 teeth of one jaw as one TriMesh of disjoint closed components, in the reference skull frame (m).

    jaw: "upper" (fixed to the skull, crowns pointing down) or "lower" (moves with the mandible, crowns pointing up).
    attributes["tooth"]: (m,) int32 FDI number of each face. attributes["gap"]: interproximal gap along the arch (m).
    attributes["arch_centres"]: {FDI: signed arc length (m) of the tooth's centre on the jaw's arch (see sample_arch)}.
    """
    if jaw not in ("upper", "lower"):
        raise MimeticError(f"unknown jaw {jaw!r}; choose 'upper' or 'lower'")
    line, normals, s, k_back = sample_arch(jaw)
    centres, gap = _place_teeth(jaw, s, k_back)
    up = jaw == "upper"
    root_dir = 1.0 if up else -1.0                              # +Z: upper roots go up into the maxilla
    quadrant_left, quadrant_right = (2, 1) if up else (3, 4)
    all_v, all_f, ids, offset = [], [], [], 0
    arch_centres = {}
    left = []
    for t in range(1, 9):
        shape = _tooth_shape(jaw, t)
        lv, lf = _build_local_tooth(shape)
        lv = lv * 1e-3
        tau = np.radians(_TILT_DEG[jaw][t])
        # Incline the crown: moving rootward, the axis leans lingually (crown tipped labially/buccally).
        b_tilt = lv[:, 1] * np.cos(tau) - lv[:, 2] * np.sin(tau)
        d_tilt = lv[:, 1] * np.sin(tau) + lv[:, 2] * np.cos(tau)
        # Bend along the arch: m becomes arc length, b the offset along the arch's outward normal.
        pts, normal = _arch_frame(line, normals, s, centres[t - 1] + lv[:, 0])
        horiz = pts + b_tilt[:, None] * normal
        y_c = float(np.interp(centres[t - 1], s, line[:, 1]))
        z_occ = float(interpolate_occlusal_z(y_c))
        if KINDS[t] == "incisor":
            # Both rows' central incisors refer to the plane at the incisal point, so the overbite is exact there.
            plane = OCCLUSAL_Z_FRONT if t == 1 else z_occ
            tip = plane + (-0.5 if up else 0.5) * OVERBITE
        elif KINDS[t] == "canine":
            tip = z_occ + (-0.5 if up else 0.5) * CANINE_OVERLAP
        else:
            tip = z_occ - (0.0 if up else POSTERIOR_CLEARANCE)
        z = root_dir * d_tilt
        # Put the crown's extreme exactly at its target height (the incline moves it a little off d = 0).
        z = z + (tip - z.min() if up else tip - z.max())
        v = np.column_stack([horiz, z])
        f = lf.copy()
        if _signed_volume(v, f) < 0:
            f = f[:, ::-1]
        left.append((t, v, f))
    for quadrant, mirror in ((quadrant_right, True), (quadrant_left, False)):
        for t, v, f in (reversed(left) if mirror else left):
            if mirror:
                # Mirror exactly (x -> -x) and reverse the winding so the normals still face outward.
                v = v * np.array([-1.0, 1.0, 1.0])
                f = f[:, ::-1]
            fdi = 10 * quadrant + t
            arch_centres[fdi] = (-1.0 if mirror else 1.0) * centres[t - 1]
            all_v.append(v)
            all_f.append(f + offset)
            ids.append(np.full(len(f), fdi, np.int32))
            offset += len(v)
    return TriMesh(np.concatenate(all_v), np.concatenate(all_f), f"teeth_{jaw}",
                   attributes={"tooth": np.concatenate(ids), "gap": gap, "arch_centres": arch_centres})


# FDI numbers of the upper central incisors, whose incisal edges the lower lip meets in /f v/.
UPPER_CENTRAL_INCISORS = (11, 21)
# A crown's incisal edge: its faces whose vertices all lie within this height of the crown's lowest point (m).
INCISAL_BAND = 0.0015


def incisal_edges(head: "Head") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The upper central incisors' incisal edges of a head, or None when it has no upper teeth: (edge vertices
    (a, 3) float64 metres head frame, edge faces (b, 3) int64, crown vertices (c, 3), crown faces (d, 3)) — the
    edges are each crown's faces within INCISAL_BAND of its lowest point, the crowns whole (for inside tests).
    Raises MimeticError when the teeth lack per-face tooth numbers or a central incisor."""
    teeth = head.parts.get("teeth_upper")
    if teeth is None:
        return None
    tooth = teeth.attributes.get("tooth") if teeth.attributes else None
    if tooth is None:
        raise MimeticError(f"head '{head.name}': its upper teeth carry no per-face tooth numbers "
                           f"(core.anatomy.teeth.build_teeth writes them)")
    edge_f, crown_f = [], []
    z = teeth.vertices[:, 2]                     # skull frame: +Z up, crowns point down
    for fdi in UPPER_CENTRAL_INCISORS:
        f = teeth.faces[tooth == fdi]
        if len(f) == 0:
            raise MimeticError(f"head '{head.name}': its upper teeth lack tooth {fdi}")
        low = z[f].min()
        edge_f.append(f[np.all(z[f] <= low + INCISAL_BAND, axis=1)])
        crown_f.append(f)
    out = []
    for f in (np.concatenate(edge_f), np.concatenate(crown_f)):
        used = np.unique(f)
        remap = np.full(len(teeth.vertices), -1, np.int64)
        remap[used] = np.arange(len(used))
        out += [np.asarray(head.to_head(teeth.vertices[used]), np.float64), remap[f]]
    return out[0], out[1], out[2], out[3]
