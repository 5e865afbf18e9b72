"""Mouth measures (core.speech.mouth) on synthetic geometry whose answers are known by hand, and on the generic head at
rest and posed by the engine with the real muscle drive."""

import math

import numpy as np
import pytest

from mimetic.core.anatomy.head import Head, Landmark
from mimetic.core.errors import MimeticError
from mimetic.core.geometry.mesh import TriMesh
from mimetic.core.speech import mouth

MM = 1e-3


# --- synthetic faces ----------------------------------------------------------------------------------------------

def _grid(hole):
    """A flat face in the plane y = 0 facing -Y: a 5 mm grid over x, z in [-40, 40] × [-30, 30] mm. hole: cut a mouth
    opening — the vertices of the row z = 0 with |x| < 20 mm removed with their faces — so that the opening's upper
    edge is the row z = +5 mm, its lower edge the row z = -5 mm, and its corners the vertices (±20, 0)."""
    xs, zs = np.arange(-40, 41, 5.0), np.arange(-30, 31, 5.0)
    index = {}
    verts = []
    for z in zs:
        for x in xs:
            if hole and z == 0 and abs(x) < 20:
                continue
            index[(x, z)] = len(verts)
            verts.append((x * MM, 0.0, z * MM))
    faces = []
    for z0, z1 in zip(zs[:-1], zs[1:]):
        for x0, x1 in zip(xs[:-1], xs[1:]):
            q = [(x0, z0), (x1, z0), (x1, z1), (x0, z1)]
            if any(c not in index for c in q):
                continue
            a, b, c, d = (index[k] for k in q)
            # Split through the corner nearest the origin: the grid stays mirror-symmetric in x and z.
            near = int(np.argmin([abs(k[0]) + abs(k[1]) for k in q]))
            if near in (0, 2):
                faces += [(a, c, b), (a, d, c)]
            else:
                faces += [(a, d, b), (b, d, c)]
    # Wound so that the normals face -Y (the front).
    return np.array(verts), np.array(faces), index


def _landmark_at(faces, vertex):
    f = int(np.nonzero((faces == vertex).any(axis=1))[0][0])
    bary = (faces[f] == vertex).astype(float)
    return Landmark(f, bary)


def _box(lo, hi):
    """A closed box, faces counter-clockwise seen from outside."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    tri = v[f]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    return v, (f if volume > 0 else f[:, ::-1])


def _synthetic_head(hole=True):
    v, f, index = _grid(hole)
    points = {"lip_corner_R": (-20, 0), "lip_corner_L": (20, 0), "upper_lip": (0, 10), "lower_lip": (0, -10),
              "subnasale": (0, 25), "chin": (0, -25)}
    landmarks = {k: _landmark_at(f, index[p]) for k, p in points.items()}
    # Upper central incisors 11 (x < 0) and 21 (x > 0): boxes 3-10 mm behind the skin, incisal edges at z = -2 mm.
    bv, bf = [], []
    for lo, hi in (((-8, 3, -2), (0, 10, 10)), ((0, 3, -2), (8, 10, 10))):
        cv, cf = _box(np.array(lo) * MM, np.array(hi) * MM)
        bf.append(cf + len(bv) * 8)
        bv.append(cv)
    teeth = TriMesh(np.concatenate(bv), np.concatenate(bf), "teeth_upper",
                    attributes={"tooth": np.repeat(np.array([11, 21], np.int32), 12)})
    head = Head("synthetic", TriMesh(v, f, "skin"), np.eye(4), parts={"teeth_upper": teeth}, landmarks=landmarks)
    return head, index


def test_synthetic_opening_is_found_and_split_at_the_corners():
    head, index = _synthetic_head()
    m = mouth.mouth_of(head)
    assert m.has_opening
    v = head.skin.vertices / MM
    assert np.allclose(v[m.upper_edge[1:-1], 2], 5.0) and np.allclose(v[m.lower_edge[1:-1], 2], -5.0)
    for edge in (m.upper_edge, m.lower_edge):
        assert edge[0] == index[(-20, 0)] and edge[-1] == index[(20, 0)]      # corner R to corner L
    # The lower lip's central part: the lower edge within 10 mm (half of the 20 mm half width) of the midline.
    assert sorted(v[m.lower_patch, 0].round(6).tolist()) == [-10, -5, 0, 5, 10]
    assert mouth.mouth_of(m) is m


def test_synthetic_lip_gap_width_protrusion_and_jaw_by_hand():
    head, index = _synthetic_head()
    rest = head.skin.vertices
    assert mouth.lip_gap(head, rest) == pytest.approx(10 * MM, abs=1e-12)
    assert mouth.mouth_width(head, rest) == pytest.approx(40 * MM, abs=1e-12)
    assert mouth.lip_protrusion(head, rest) == 0.0
    assert mouth.jaw_opening(head, rest) == 0.0

    x = rest.copy()
    upper = [index[(xx, 5)] for xx in range(-15, 16, 5)]
    x[upper, 2] -= 4 * MM                                 # the upper lip's edge comes down 4 mm
    assert mouth.lip_gap(head, x) == pytest.approx(6 * MM, abs=1e-12)
    x[upper, 2] = -6 * MM                                 # pressed 1 mm past the lower edge
    assert mouth.lip_gap(head, x) == pytest.approx(-1 * MM, abs=1e-12)

    y = rest.copy()
    y[:, 1] -= 2.5 * MM                                    # the whole face 2.5 mm forward (-Y)
    assert mouth.lip_protrusion(head, y) == pytest.approx(2.5 * MM, abs=1e-12)
    y[index[(0, -10)], 1] += 1.0 * MM                     # the lower lip's landmark 1 mm back of that
    assert mouth.lip_protrusion(head, y, lip="upper") == pytest.approx(2.5 * MM, abs=1e-12)
    assert mouth.lip_protrusion(head, y, lip="lower") == pytest.approx(1.5 * MM, abs=1e-12)
    assert mouth.lip_protrusion(head, y) == pytest.approx(2.0 * MM, abs=1e-12)

    w = rest.copy()
    w[:, 0] *= 1.1
    assert mouth.mouth_width(head, w) == pytest.approx(44 * MM, abs=1e-12)

    j = rest.copy()
    j[index[(0, -25)], 2] -= 3 * MM                        # the chin 3 mm lower, straight below the subnasale
    assert mouth.jaw_opening(head, j) == pytest.approx(3 * MM, abs=1e-12)

    frames = np.stack([rest, x, j])                        # several frames at once
    assert np.allclose(mouth.lip_gap(head, frames), [10 * MM, -1 * MM, 10 * MM], atol=1e-12)


def test_synthetic_lip_contact_gap_is_the_3d_distance_between_the_edges():
    head, index = _synthetic_head()
    rest = head.skin.vertices
    # Edges at z = +5 and -5 mm; over the middle 60 % of the 40 mm width (|x| <= 12 mm) every point is 10 mm away.
    assert mouth.lip_contact_gap(head, rest) == pytest.approx((10 * MM, 10 * MM), abs=1e-12)
    lower = [index[(xx, -5)] for xx in range(-20, 21, 5)]
    x = rest.copy()
    x[lower, 2] = 1 * MM                                   # the lower edge up to z = 1 mm (vertical gap 4 mm) ...
    x[lower, 1] = 4 * MM                                   # ... and 4 mm behind the upper one
    assert mouth.lip_gap(head, x) == pytest.approx(4 * MM, abs=1e-12)
    assert mouth.lip_contact_gap(head, x) == pytest.approx((math.hypot(4, 4) * MM,) * 2, abs=1e-12)
    x[lower, 2] = 5 * MM                                   # level with the upper edge: the vertical gap reads 0 ...
    assert mouth.lip_gap(head, x) == pytest.approx(0.0, abs=1e-12)
    assert mouth.lip_contact_gap(head, x) == pytest.approx((4 * MM, 4 * MM), abs=1e-12)   # ... but they are 4 mm apart
    x[lower, 1] = 0.0                                      # sealed
    assert mouth.lip_contact_gap(head, x) == pytest.approx((0.0, 0.0), abs=1e-12)
    # One point of the lower edge 2 mm short at the midline: the max sees it, the median (of 10 points) does not.
    x[index[(0, -5)], 2] = 3 * MM
    gmax, gmed = mouth.lip_contact_gap(head, x)
    assert gmax == pytest.approx(2 * MM, abs=1e-12) and gmed == pytest.approx(0.0, abs=1e-12)
    frames = mouth.lip_contact_gap(head, np.stack([rest, x]))
    assert np.allclose(frames[0], [10 * MM, 2 * MM], atol=1e-12)


@pytest.mark.parametrize("measure", ["lip_contact_gap", "mouth_open_area", "mouth_opening"])
def test_the_measures_of_the_opening_refuse_a_closed_skin(measure):
    closed, _ = _synthetic_head(hole=False)
    with pytest.raises(MimeticError, match="no mouth opening"):
        getattr(mouth, measure)(closed, closed.skin.vertices)


def test_synthetic_open_area_counts_what_the_lips_leave_uncovered():
    head, index = _synthetic_head()
    rest = head.skin.vertices
    # The hole by hand: the faces of the removed row's vertices leave the 40 x 10 mm rectangle x in [-20, 20],
    # z in [-5, 5] open: 400 mm^2. The raster (0.1 mm pixels) is exact to rounding on these grid lines.
    assert mouth.mouth_open_area(head, rest) == pytest.approx(400 * MM ** 2, rel=0.005)
    lower = [index[(xx, -5)] for xx in range(-20, 21, 5)]
    x = rest.copy()
    x[lower, 2] = 0.0                                      # the lower edge up to the corners' line: half the hole
    assert mouth.mouth_open_area(head, x) == pytest.approx(200 * MM ** 2, rel=0.005)
    x[lower, 2] = 7 * MM                                   # up past the upper edge, in front of it: all covered,
    x[lower, 1] = -1 * MM                                  # though the projected loop overlaps itself
    assert mouth.mouth_open_area(head, x) < 0.5 * MM ** 2
    loop = np.concatenate([mouth.mouth_of(head).upper_edge, mouth.mouth_of(head).lower_edge[::-1][1:-1]])
    p = x[loop][:, [0, 2]]
    shoelace = 0.5 * abs(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    assert shoelace > 50 * MM ** 2                         # the polygon area would call it open
    # Skin far behind the mouth (a back of the head 0.2 m back, over the whole box) does not close it.
    back_v = np.array([[-0.05, 0.2, -0.05], [0.05, 0.2, -0.05], [0.0, 0.2, 0.05]])
    v2 = np.concatenate([rest, back_v])
    f2 = np.concatenate([head.skin.faces, len(rest) + np.array([[0, 1, 2]])])
    assert mouth.open_area(v2, f2, loop) == pytest.approx(400 * MM ** 2, rel=0.005)
    assert mouth.open_area(v2, f2, loop, depth=0.3) == 0.0
    frames = mouth.mouth_open_area(head, np.stack([rest, x]))
    assert frames.shape == (2,) and frames[0] == pytest.approx(400 * MM ** 2, rel=0.005)


def test_synthetic_opening_shape_is_its_largest_open_part():
    head, index = _synthetic_head()
    rest = head.skin.vertices
    # The whole 40 x 10 mm rectangle open (0.1 mm pixels: exact to a pixel or two on these grid lines).
    area, width, height = mouth.mouth_opening(head, rest)
    assert area == pytest.approx(400 * MM ** 2, rel=0.005)
    assert width == pytest.approx(40 * MM, abs=0.25 * MM) and height == pytest.approx(10 * MM, abs=0.25 * MM)
    # Close the lateral parts (|x| = 10, 15 mm: both edges onto z = 0): the middle stays open, the 10 x 10 mm square
    # plus a triangle 5 mm wide, 10 mm high each side (wide 20 mm, high 10); the corners' ends (25 mm^2 each) are
    # open apart from it.
    x = rest.copy()
    for xx in (-15, -10, 10, 15):
        x[[index[(xx, 5)], index[(xx, -5)]], 2] = 0.0
    area, width, height = mouth.mouth_opening(head, x)
    assert area == pytest.approx((100 + 4 * 12.5) * MM ** 2, rel=0.01)
    assert width == pytest.approx(20 * MM, abs=0.25 * MM) and height == pytest.approx(10 * MM, abs=0.25 * MM)
    # Three open parts: the largest is measured. Open x = +-15 mm again: beside each corner the hole's end (the
    # 5 x 10 mm cell from the corner column, whose edge vertices (+-20, +-5) stay) and a triangle to x = +-10 mm,
    # 75 mm^2 each, open apart from the middle as before.
    for xx in (-15, 15):
        x[[index[(xx, 5)], index[(xx, -5)]], 2] = rest[[index[(xx, 5)], index[(xx, -5)]], 2]
    assert mouth.mouth_open_area(head, x) == pytest.approx(300 * MM ** 2, rel=0.01)
    area, width, height = mouth.mouth_opening(head, x)
    assert area == pytest.approx(150 * MM ** 2, rel=0.01)
    assert width == pytest.approx(20 * MM, abs=0.25 * MM) and height == pytest.approx(10 * MM, abs=0.25 * MM)
    # All closed: nothing open.
    x[:, 2] = np.where(np.isin(np.arange(len(x)), mouth.mouth_of(head).lower_edge), 0.0, x[:, 2])
    x[mouth.mouth_of(head).upper_edge, 2] = 0.0
    assert mouth.mouth_opening(head, x) == (0.0, 0.0, 0.0)


def test_synthetic_lower_lip_to_upper_teeth_is_signed():
    head, index = _synthetic_head()
    rest = head.skin.vertices
    # The lower edge (y = 0, z = -5 mm) to the incisal edges (z = -2 mm, y from 3 mm back): 3 mm down, 3 mm back.
    assert mouth.lower_lip_to_upper_teeth(head, rest) == pytest.approx(math.hypot(3, 3) * MM, abs=1e-9)
    x = rest.copy()
    x[index[(0, -5)]] = np.array([0.0, 5.0, -2.5]) * MM    # 0.5 mm under the edge
    assert mouth.lower_lip_to_upper_teeth(head, x) == pytest.approx(0.5 * MM, abs=1e-9)
    x[index[(0, -5)]] = np.array([-4.0, 5.0, 0.0]) * MM    # into the crown of 11: 2 mm above its incisal edge
    assert mouth.lower_lip_to_upper_teeth(head, x) == pytest.approx(-2.0 * MM, abs=1e-9)
    bare = Head("bare", head.skin, np.eye(4), landmarks=head.landmarks)
    with pytest.raises(MimeticError, match="no upper teeth"):
        mouth.lower_lip_to_upper_teeth(bare, rest)


def test_closed_skin_falls_back_on_the_lip_landmarks():
    head, index = _synthetic_head(hole=False)
    m = mouth.mouth_of(head)
    assert not m.has_opening                      # the grid's outer border is not the mouth
    rest = head.skin.vertices
    assert mouth.lip_gap(head, rest) == 0.0       # a closed scan's lips are taken as closed at rest
    x = rest.copy()
    x[index[(0, 10)], 2] += 2 * MM
    assert mouth.lip_gap(head, x) == pytest.approx(2 * MM, abs=1e-12)
    # The lower lip patch: the lower lip's front between its landmark and the corners' height, near the midline.
    got = sorted(map(tuple, (rest[m.lower_patch][:, [0, 2]] / MM).round(6).tolist()))
    assert got == sorted((x, z) for x in (-10, -5, 0, 5, 10) for z in (-10, -5, 0))


def test_bad_input_is_reported():
    head, _ = _synthetic_head()
    with pytest.raises(MimeticError, match=r"\(n, 3\)"):
        mouth.lip_gap(head, np.zeros((5, 3)))
    del head.landmarks["lip_corner_L"]
    with pytest.raises(MimeticError, match="lip_corner_L"):
        mouth.mouth_of(head)


# --- the generic head -----------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def head():
    from mimetic.core.io.head_cache import shared_generic_head as generic_head
    return generic_head()


@pytest.fixture(scope="module")
def engine(head):
    from mimetic.core.sim.engine import Engine
    from mimetic.core.sim.muscle_drive import build_drive
    return Engine(head, build_drive(head))


def test_generic_head_at_rest(head):
    from mimetic.core.anatomy.generic_head import MOUTH_GAP, MOUTH_HALF_WIDTH

    m = mouth.mouth_of(head)
    rest = head.skin.vertices
    assert m.has_opening
    # The builder cuts the mouth MOUTH_GAP above and below the stomion line at the centre, corners pinned exactly.
    assert mouth.lip_gap(m, rest) == pytest.approx(2 * MOUTH_GAP, abs=0.05 * MM)
    assert mouth.mouth_width(m, rest) == pytest.approx(2 * MOUTH_HALF_WIDTH, abs=1e-9)
    # The lower lip's edge lies ~6 mm in front of and ~2 mm above the upper incisors' edge.
    assert 5 * MM < mouth.lower_lip_to_upper_teeth(m, rest) < 8 * MM
    assert mouth.lip_protrusion(m, rest) == 0.0 and mouth.jaw_opening(m, rest) == 0.0
    # The open area in the front view is the slit the builder cut (core.anatomy.generic_head.Slit): by quadrature,
    # 2 MOUTH_GAP sin(pi t)^0.85 over the width.
    t = (np.arange(200000) + 0.5) / 200000
    slit = 2 * MOUTH_HALF_WIDTH * np.mean(2 * MOUTH_GAP * np.sin(np.pi * t) ** 0.85)
    assert mouth.mouth_open_area(m, rest) == pytest.approx(slit, rel=0.05)
    # At rest the lower lip's edge lies behind and below the upper one: 4-5 mm apart in 3-D.
    gmax, gmed = mouth.lip_contact_gap(m, rest)
    assert 3.5 * MM < gmed <= gmax < 5.5 * MM


def test_generic_head_posed(head, engine):
    m = mouth.mouth_of(head)
    rest = head.skin.vertices
    gap0 = mouth.lip_gap(m, rest)
    opened = engine.static_solve({}, jaw_rotation=0.2)
    # The chin rides on the mandible: its distance to the subnasale grows by about the chin's own drop.
    assert mouth.jaw_opening(m, opened) > 10 * MM
    assert mouth.lip_gap(m, opened) > gap0 + 8 * MM
    rounded = engine.static_solve({"orbicularis_oris_upper.protrusion": 1.0, "orbicularis_oris_lower.protrusion": 1.0})
    assert mouth.lip_protrusion(m, rounded) > 1.5 * MM
    spread = engine.static_solve({"buccinator_L": 1.0, "buccinator_R": 1.0})
    assert mouth.mouth_width(m, spread) > mouth.mouth_width(m, rest) + 1.5 * MM
    tucked = engine.static_solve({"orbicularis_oris_lower.protrusion": -1.0})
    assert mouth.lower_lip_to_upper_teeth(m, tucked) < mouth.lower_lip_to_upper_teeth(m, rest) - 3 * MM


def test_incisal_opening_follows_the_rotation_about_the_tmj_axis(head):
    assert mouth.incisal_opening(head, 0.0) == 0.0
    # By hand: the incisal point turns about the TMJ axis (along +X) by the angle; its drop is the change of height
    # of a point at (dy, dz) from the axis rotated by θ, chin going down and back.
    teeth = head.parts["teeth_lower"]
    f = teeth.faces[np.isin(teeth.attributes["tooth"], (31, 41))]
    v = teeth.vertices[np.unique(f)]
    tip = v[np.argmax(v[:, 2])]
    dy, dz = tip[1] - head.tmj_origin[1], tip[2] - head.tmj_origin[2]
    for theta in (0.05, 0.15, 0.3):
        # Positive rotation opens: the incisors (in front, -Y) swing down.
        z_new = dz * math.cos(theta) + dy * math.sin(theta)
        assert mouth.incisal_opening(head, theta) == pytest.approx(dz - z_new, abs=1e-9)
