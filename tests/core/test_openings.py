"""Mouth and eye openings (core.fitting.openings, paper §3.1 step 4): a closed mouth is cut along the lip crease and
closed from behind by inner lips and a mouth bag, so that the jaw opens without tearing; eyeball surfaces are pushed
behind the synthetic eyes or removed; scans with openings are left alone.

"Opens without tearing" is checked geometrically: the lower side of the cut is rotated about the jaw axis through the
two tragus points by 12° with a smooth falloff toward the mouth corners and down the chin, and then the mesh must
still be a manifold, a ray from the front at the stomion must enter the bag (not the head), and no face near the mouth
may cross another."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.fitting.openings import estimate_eye, prepare_openings
from mimetic.core.geometry.intersection import self_intersections
from mimetic.core.geometry.mesh import boundary_loops, edges_with_counts, manifold_problems
from mimetic.core.geometry.proximity import cap_boundary_loops, ray_hits, winding_numbers

from .conftest import LANDMARKS

JAW_DEGREES = 12.0


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _mouth_axes(lm):
    x = lm["lip_corner_L"] - lm["lip_corner_R"]
    half = np.linalg.norm(x) / 2
    x = x / (2 * half)
    up = lm["upper_lip"] - lm["lower_lip"]
    up -= (up @ x) * x
    up /= np.linalg.norm(up)
    return 0.5 * (lm["lip_corner_L"] + lm["lip_corner_R"]), np.stack([x, up, np.cross(up, x)]), half


def jaw_weights(v, f, rep, lm):
    """(n,) weights in [0, 1]: how far each vertex turns with the jaw. The upper lip edge is held at 0 and the lower
    at 1 - (x / c)^2 (1 in the middle, 0 toward the corners at ±c); far from the mouth a smooth ramp from 1 below the
    lip line to 0 above; everything in between, the bag included, is a discrete harmonic blend (Jacobi iterations),
    so skin and bag deform smoothly. The inner lip surfaces (the bag's first two rings) follow their lip edge; the
    bag's back moves about half-way."""
    m = rep["mouth"]
    upper, lower = np.array(m["upper_chain"]), np.array(m["lower_chain"])
    origin, axes, half = _mouth_axes(lm)
    q = (v - origin) @ axes.T
    c = min(abs(q[upper[0], 0]), abs(q[upper[-1], 0]))
    n_bag = int(np.array(m["bag_rings"])[1:].min())
    w = _smoothstep(0.5 - q[:, 1] / (2.4 * half))
    free = np.linalg.norm(q, axis=1) < 3.0 * half
    free[n_bag:] = True
    free[upper[1:-1]] = False
    free[lower[1:-1]] = False
    w[upper] = 0.0
    w[lower] = np.clip(1.0 - (q[lower, 0] / c) ** 2, 0.0, 1.0)
    # The inner lip surfaces (the bag's first two rings) move with their lip.
    rings, sides = np.array(m["bag_rings"]), np.array(m["bag_sides"])
    lips = sides != 0                  # the corners' columns stay free, like the corners
    for r in (1, 2):
        w[rings[r, lips]] = w[rings[0, lips]]
        free[rings[r, lips]] = False
    e, _ = edges_with_counts(f)
    deg = np.bincount(e.ravel(), minlength=len(v)).astype(float)
    for _ in range(3000):
        total = np.bincount(e[:, 0], w[e[:, 1]], len(v)) + np.bincount(e[:, 1], w[e[:, 0]], len(v))
        w = np.where(free, total / np.maximum(deg, 1), w)
    return w


def open_jaw(v, f, rep, lm, degrees=JAW_DEGREES):
    """The cut mesh with its lower side turned about the tragus axis by degrees times jaw_weights: (n, 3)."""
    w = jaw_weights(v, f, rep, lm)
    p0 = lm["tragus_R"]
    axis = lm["tragus_L"] - p0
    axis /= np.linalg.norm(axis)
    ang = np.radians(degrees) * w
    r = v - p0
    along = (r @ axis)[:, None] * axis
    perp = r - along
    # Rodrigues about +X toward the subject's left: positive angles swing the chin down.
    rot = perp * np.cos(ang)[:, None] + np.cross(axis, perp) * np.sin(ang)[:, None]
    return p0 + along + rot, w


def stomion_ray(v, f, rep, lm):
    """(first face hit, ray origin) of a ray from the front through the middle of the mouth opening."""
    m = rep["mouth"]
    upper, lower = np.array(m["upper_chain"]), np.array(m["lower_chain"])
    origin, axes, _ = _mouth_axes(lm)
    k = int(np.argmin(np.abs((v[upper[1:-1]] - origin) @ axes[0]))) + 1
    mid = 0.5 * (v[upper[k]] + v[lower[k]])
    o = mid - 0.08 * axes[2]
    _, face = ray_hits(v, f, o[None], axes[2][None])
    return int(face[0]), mid


def mouth_pairs(v, f, lm, radius):
    origin = 0.5 * (lm["lip_corner_L"] + lm["lip_corner_R"])
    near = np.nonzero(np.linalg.norm(v[f].mean(axis=1) - origin, axis=1) < radius)[0]
    return self_intersections(v, f[near])


def check_opens(v, f, rep, lm, degrees=JAW_DEGREES):
    """The opening checks of the module docstring; returns the opened vertices and the widest lip gap (m)."""
    m = rep["mouth"]
    v_open, _ = open_jaw(v, f, rep, lm, degrees)
    assert manifold_problems(f.astype(np.int64), len(v_open)) == []
    upper, lower = np.array(m["upper_chain"]), np.array(m["lower_chain"])
    gap = np.linalg.norm(v_open[upper] - v_open[lower], axis=1)
    assert gap[0] == 0 and gap[-1] == 0                     # the corners are shared
    face, _ = stomion_ray(v_open, f, rep, lm)
    lo, hi = m["bag_faces"]
    assert lo <= face < hi, f"the ray at the stomion hits face {face}, not the bag [{lo}, {hi})"
    half = np.linalg.norm(lm["lip_corner_L"] - lm["lip_corner_R"]) / 2
    assert len(mouth_pairs(v_open, f, lm, 2.5 * half)) == 0
    return v_open, float(gap.max())


# --- a synthetic closed mouth: the generic head with its mouth slit welded shut ------------------------------------

@pytest.fixture(scope="module")
def welded(head):
    """The generic skin with the mouth loop's upper and lower edges welded pairwise (lips pressed together) and the
    eye holes closed by fans (eyeball surfaces), and its landmarks."""
    v = head.skin.vertices.copy()
    f = head.skin.faces.astype(np.int64).copy()
    lm = head.landmark_positions()
    loops = boundary_loops(f)
    centre = 0.5 * (lm["lip_corner_L"] + lm["lip_corner_R"])
    mouth = min(loops, key=lambda lp: np.linalg.norm(v[lp].mean(axis=0) - centre))
    k0 = int(np.argmin(np.linalg.norm(v[mouth] - lm["lip_corner_R"], axis=1)))
    k1 = int(np.argmin(np.linalg.norm(v[mouth] - lm["lip_corner_L"], axis=1)))
    order = np.roll(mouth, -k0)
    split = int(np.nonzero(order == mouth[k1])[0][0])
    a, b = order[1:split], order[split + 1:][::-1]
    # Lips pressed together: the gap shrunk to a quarter, then zipped by a strip of triangles from corner to corner
    # (ordered along the mouth), each using the loop's edges against the skin's direction.
    base = 0.5 * (v[order[0]] + v[order[split]])
    for chain in (a, b):
        v[chain, 2] = base[2] + 0.25 * (v[chain, 2] - base[2])
    A = np.concatenate([[order[0]], a, [order[split]]])
    B = np.concatenate([[order[0]], b, [order[split]]])
    tA, tB = v[A, 0], v[B, 0]
    tris = [(A[0], A[1], B[1])]
    i = j = 1
    while not (i == len(A) - 2 and j == len(B) - 2):
        if j == len(B) - 2 or (i < len(A) - 2 and tA[i + 1] < tB[j + 1]):
            tris.append((A[i], A[i + 1], B[j]))
            i += 1
        else:
            tris.append((B[j + 1], B[j], A[i]))
            j += 1
    tris.append((A[i], A[i + 1], B[j]))
    f = np.concatenate([f, np.array(tris)[:, ::-1]])
    # Close the eyes: a fan over each eye hole, its centre pushed forward to bulge like an eyeball.
    eye_loops = [lp for lp in boundary_loops(f) if v[lp].mean(axis=0)[2] > 0]
    assert len(eye_loops) == 2
    n0 = len(v)
    v, f = cap_boundary_loops(v, f)
    for c in range(n0, len(v)):
        if v[c, 2] > 0:
            v[c, 1] -= 0.003
        else:
            # The neck cap is not ours: take it away again.
            f = f[~(f == c).any(axis=1)]
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    idx = np.cumsum(used) - 1
    v, f = v[used], idx[f].astype(np.int32)
    assert manifold_problems(f.astype(np.int64), len(v)) == []
    assert len(boundary_loops(f)) == 1                       # only the neck is open
    return v, f, lm


@pytest.fixture(scope="module")
def welded_cut(welded):
    v, f, lm = welded
    return prepare_openings(v, f, lm, eyes="keep")


def test_welded_mouth_is_cut_and_bagged(welded, welded_cut):
    v0, f0, lm = welded
    v, f, rep = welded_cut
    m = rep["mouth"]
    assert m["found"] == "closed" and m["action"] == "cut"
    assert manifold_problems(f.astype(np.int64), len(v)) == []
    # Still one boundary (the neck): the bag closes the cut.
    assert len(boundary_loops(f)) == 1
    width = np.linalg.norm(lm["lip_corner_L"] - lm["lip_corner_R"])
    assert width <= m["cut_length_mm"] / 1000 <= 1.3 * width
    # The cut follows the weld: every cut vertex was a welded lip vertex or a corner, within a hair.
    upper = np.array(m["upper_chain"])
    z = v[upper, 2]
    assert np.all(np.abs(z - z.mean()) < 0.004)
    assert m["vertices_added"] == len(v) - len(v0)
    assert m["bag_triangles"] == len(f) - len(f0)
    assert m["self_intersections_near_mouth"] == 0
    # At rest the bag lies inside the head (winding number of the capped original), except the lip edge it grows from.
    vc, fc = cap_boundary_loops(v0, f0)
    rings = np.array(m["bag_rings"])
    inside = winding_numbers(vc, fc, v[rings[1:].ravel()]) > 0.5
    assert inside.all(), f"{int((~inside).sum())} bag vertices outside the skin"
    assert rep["vertices_before"] == len(v0) and rep["vertices_after"] == len(v)


def test_welded_mouth_opens_without_tearing(welded, welded_cut):
    _, _, lm = welded
    v, f, rep = welded_cut
    _, gap = check_opens(v, f, rep, lm)
    assert gap > 0.008               # 12 degrees at ~0.1 m from the jaw axis: a finger-wide opening


def test_opened_mouth_is_detected_as_open(welded, welded_cut):
    _, _, lm = welded
    v, f, _ = welded_cut
    v2, f2, rep = prepare_openings(v, f, lm, eyes="keep")
    assert rep["mouth"]["found"] == "cavity behind the lips"
    assert v2.tobytes() == v.tobytes() and f2.tobytes() == f.tobytes()


def test_generic_head_openings_are_found(head):
    v, f, lm = head.skin.vertices, head.skin.faces, head.landmark_positions()
    v2, f2, rep = prepare_openings(v, f, lm)
    assert rep["mouth"]["found"] == "boundary loop"
    assert rep["eye_L"]["found"] == rep["eye_R"]["found"] == "boundary loop"
    assert v2.tobytes() == v.tobytes() and f2.tobytes() == f.tobytes() and f2.dtype == f.dtype


def test_eye_estimate_reproduces_generic_eyes(head):
    lm = head.landmark_positions()
    for side in ("L", "R"):
        c, r, _, _ = estimate_eye(lm[f"eye_inner_{side}"], lm[f"eye_outer_{side}"])
        assert np.linalg.norm(c - head.eye_centers[side]) < 2e-4
        assert abs(r - 0.012) < 2e-4


def test_welded_eyes_flattened_behind_the_eyeball(welded):
    v0, f0, lm = welded
    v, f, rep = prepare_openings(v0, f0, lm, cut_mouth=False, eyes="flatten")
    assert f.tobytes() == f0.tobytes()
    moved = np.linalg.norm(v - v0, axis=1) > 0
    for side in ("L", "R"):
        e = rep[f"eye_{side}"]
        assert e["found"] == "closed" and e["action"] == "flatten" and e["vertices_moved"] > 0
        c, r, axes, _ = estimate_eye(lm[f"eye_inner_{side}"], lm[f"eye_outer_{side}"])
        near = np.linalg.norm(v0 - c, axis=1) < 0.03
        mv = moved & near
        # Moved straight back, and now inside the eyeball (with its corneal bulge): the synthetic eye hides them.
        d = v[mv] - v0[mv]
        assert np.allclose(d - (d @ axes[2])[:, None] * axes[2], 0, atol=1e-12) and np.all(d @ axes[2] > 0)
        assert np.all(np.linalg.norm(v[mv] - c, axis=1) < r + 0.0011)       # hidden by the eye and its cornea
        assert e["max_displacement_mm"] == pytest.approx(np.linalg.norm(d, axis=1).max() * 1000)
    # The lid rims (the old hole loops) and everything else stay.
    assert moved.sum() == rep["eye_L"]["vertices_moved"] + rep["eye_R"]["vertices_moved"]
    assert len(self_intersections(v, f)) == len(self_intersections(v0, f0))


def test_welded_eyes_removed_leave_openings(welded):
    v0, f0, lm = welded
    v, f, rep = prepare_openings(v0, f0, lm, cut_mouth=False, eyes="remove")
    assert manifold_problems(f.astype(np.int64), len(v)) == []
    loops = boundary_loops(f)
    assert len(loops) == 3                      # neck and two eyes
    for side in ("L", "R"):
        c, _, _, width = estimate_eye(lm[f"eye_inner_{side}"], lm[f"eye_outer_{side}"])
        assert any(np.linalg.norm(v[lp].mean(axis=0) - c) < 0.6 * width for lp in loops)
        assert rep[f"eye_{side}"]["vertices_removed"] > 0
    assert len(v) == len(v0) - rep["eye_L"]["vertices_removed"] - rep["eye_R"]["vertices_removed"]


def test_no_bag_leaves_the_cut_as_a_boundary(welded):
    v0, f0, lm = welded
    v, f, rep = prepare_openings(v0, f0, lm, eyes="keep", mouth_bag=False)
    assert manifold_problems(f.astype(np.int64), len(v)) == []
    loops = boundary_loops(f)
    assert len(loops) == 2
    m = rep["mouth"]
    assert sorted(len(lp) for lp in loops)[0] == len(m["upper_chain"]) + len(m["lower_chain"]) - 2


# --- bad input ---------------------------------------------------------------------------------------------------

def test_missing_landmarks_are_named(welded):
    v, f, lm = welded
    part = {k: p for k, p in lm.items() if k not in ("upper_lip", "eye_outer_R")}
    with pytest.raises(MimeticError, match="upper_lip"):
        prepare_openings(v, f, part)
    with pytest.raises(MimeticError, match="eye_outer_R"):
        prepare_openings(v, f, part, cut_mouth=False)


@pytest.mark.parametrize("bad", ["empty", "nan", "index", "eyes", "landmark"])
def test_bad_arrays(welded, bad):
    v, f, lm = welded
    if bad == "landmark":
        lm = {**lm, "lower_lip": np.array([0.0, np.nan, 0.0])}
    if bad == "empty":
        args = (np.zeros((0, 3)), np.zeros((0, 3), int))
    elif bad == "nan":
        v2 = v.copy()
        v2[3] = np.nan
        args = (v2, f)
    else:
        f2 = f.copy()
        f2[0, 0] = len(v)
        args = (v, f2) if bad == "index" else (v, f)
    with pytest.raises(MimeticError, match="lower_lip" if bad == "landmark" else "openings"):
        prepare_openings(*args, lm, eyes="sideways" if bad == "eyes" else "keep")


def test_no_lip_line_across_a_gap():
    from mimetic.core.geometry.geodesic import geodesic_sphere
    v, f = geodesic_sphere(40)
    v = v * 0.1
    # A ball with lips on its front, and a tall strip of missing surface crossing the lip line off the midline
    # (its hole's centre is far above the mouth, so it is not taken for a mouth opening): no path joins the corners.
    lm = {k: p / np.linalg.norm(p) * 0.1 for k, p in {
        "lip_corner_L": np.array([0.02, -0.1, 0.0]), "lip_corner_R": np.array([-0.02, -0.1, 0.0]),
        "upper_lip": np.array([0.0, -0.1, 0.006]), "lower_lip": np.array([0.0, -0.1, -0.006])}.items()}
    c = v[f].mean(axis=1)
    gap = (np.abs(c[:, 0] - 0.01) < 0.002) & (c[:, 2] > -0.015) & (c[:, 1] < 0)
    from mimetic.core.geometry.cleanup import cut_faces
    f = cut_faces(f, gap)
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    v, f = v[used], remap[f]
    with pytest.raises(MimeticError, match="lip contact line cannot be found"):
        prepare_openings(v, f, lm, eyes="keep")


# --- the shared scans ----------------------------------------------------------------------------------------------

def _scan(shared_data, name):
    from mimetic.core.io.scan import load_scan, read_landmarks
    path = shared_data / "heads" / f"{name}.ply"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    skin, rep = load_scan(path)
    lm, _, _ = read_landmarks(LANDMARKS / f"{name}.json", rep)
    return skin, lm


@pytest.fixture(scope="module")
def igea(shared_data):
    skin, lm = _scan(shared_data, "igea_mm")
    v, f, rep = prepare_openings(skin.vertices, skin.faces, lm)
    return skin, lm, v, f, rep


def test_igea_is_cut_open(igea):
    skin, lm, v, f, rep = igea
    m = rep["mouth"]
    assert m["found"] == "closed" and m["action"] == "cut"
    assert manifold_problems(f.astype(np.int64), len(v)) == []
    assert boundary_loops(f) == []
    width = np.linalg.norm(lm["lip_corner_L"] - lm["lip_corner_R"])
    assert width <= m["cut_length_mm"] / 1000 <= 1.4 * width
    # The cut runs between the upper and lower lip landmarks, in the crease.
    origin, axes, _ = _mouth_axes(lm)
    upper = np.array(m["upper_chain"])
    h = (v[upper] - origin) @ axes[1]
    assert h.max() < (lm["upper_lip"] - origin) @ axes[1] and h.min() > (lm["lower_lip"] - origin) @ axes[1]
    assert m["self_intersections_near_mouth"] == 0 and m["bag_vertices_outside_skin"] == 0


def test_igea_opens_without_tearing(igea):
    _, lm, v, f, rep = igea
    _, gap = check_opens(v, f, rep, lm)
    assert gap > 0.008


def test_igea_eyes_flattened(igea):
    skin, lm, v, f, rep = igea
    n = len(skin.vertices)
    moved = np.linalg.norm(v[:n] - skin.vertices, axis=1) > 0
    total = 0
    for side in ("L", "R"):
        e = rep[f"eye_{side}"]
        assert e["found"] == "closed" and e["action"] == "flatten"
        c, r, _, _ = estimate_eye(lm[f"eye_inner_{side}"], lm[f"eye_outer_{side}"])
        mv = moved & (np.linalg.norm(skin.vertices - c, axis=1) < 0.03)
        assert mv.sum() == e["vertices_moved"] > 50
        assert np.all(np.linalg.norm(v[:n][mv] - c, axis=1) < r + 0.0011)
        total += e["vertices_moved"]
    assert moved.sum() == total


def test_igea_lip_line_given_by_the_artist(igea):
    skin, lm, v1, _, rep1 = igea
    found = np.array(rep1["mouth"]["upper_chain"])
    # The artist's line: the found cut, raised 3 mm over its middle third. The new cut leaves the crease there.
    line = v1[found].copy()
    origin, axes, half = _mouth_axes(lm)
    middle = np.abs((line - origin) @ axes[0]) < half / 3
    line[middle] += 0.003 * axes[1]
    v, f, rep = prepare_openings(skin.vertices, skin.faces, lm, eyes="keep", lip_line=line)
    assert rep["mouth"]["action"] == "cut"
    path = v[np.array(rep["mouth"]["upper_chain"])]
    # In the middle (away from the line's steps) the cut rises by most of the 3 mm; the raised line floats off the
    # curved lip a little, so the cut on the surface cannot rise by all of it.
    new_mid = np.abs((path - origin) @ axes[0]) < half / 6
    old_mid = np.abs((v1[found] - origin) @ axes[0]) < half / 6
    rise = ((path[new_mid] - origin) @ axes[1]).mean() - ((v1[found][old_mid] - origin) @ axes[1]).mean()
    assert 0.0015 < rise < 0.0035
    with pytest.raises(MimeticError, match="lip_line"):
        prepare_openings(skin.vertices, skin.faces, lm, eyes="keep", lip_line=np.zeros((1, 3)))


def test_lee_perry_smith_is_left_as_it_is(shared_data):
    skin, lm = _scan(shared_data, "leeperrysmith_mm")
    v, f, rep = prepare_openings(skin.vertices, skin.faces, lm)
    assert rep["mouth"]["found"] == "cavity behind the lips"
    assert rep["eye_L"]["found"] == rep["eye_R"]["found"] == "socket cavity"
    assert v.tobytes() == skin.vertices.tobytes() and f.tobytes() == skin.faces.tobytes()
