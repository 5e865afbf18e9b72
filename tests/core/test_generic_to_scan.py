"""The generic head's skin registered onto a scan (core.fitting.generic_to_scan): a known smooth warp recovered, the
two shared scans fitted over the face within the issue's targets, openings kept, triangles not turned over."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.fitting.generic_to_scan import face_region, initial_map, register_generic
from mimetic.core.geometry.mesh import TriMesh, boundary_loops
from mimetic.core.geometry.proximity import closest_points

from .conftest import LANDMARKS


def _warp(p):
    """A known smooth map (metres): a rotation of 6 degrees about z, anisotropic scale, translation and a 4 mm
    Gaussian bulge of the left cheek, 25 mm wide."""
    c, s = np.cos(np.radians(6)), np.sin(np.radians(6))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    q = (np.asarray(p) * [1.07, 0.95, 1.04]) @ R.T + [0.01, -0.02, 0.005]
    cheek = np.array([0.045, -0.075, -0.02])
    bump = 0.004 * np.exp(-np.sum((np.asarray(p) - cheek) ** 2, axis=-1) / (2 * 0.025 ** 2))
    return q + bump[..., None] * np.array([0.6, -0.8, 0.0])


@pytest.fixture(scope="module")
def warped(head):
    skin = head.skin
    target = TriMesh(_warp(skin.vertices), skin.faces, "warped")
    gl = head.landmark_positions()
    tl = {k: _warp(p) for k, p in gl.items()}
    return skin, gl, target, tl, register_generic(skin, target, gl, tl)


def test_known_warp_is_recovered(warped):
    skin, gl, target, tl, reg = warped
    truth = target.vertices
    err = np.linalg.norm(reg.mesh.vertices - truth, axis=1) * 1000
    face = face_region(truth, tl)
    # On the surface: the face within 0.3 mm RMS, 1.5 mm at worst.
    assert reg.report["face_rms_mm"] < 0.3, reg.report["face_rms_mm"]
    assert reg.report["face_max_mm"] < 1.5, reg.report["face_max_mm"]
    # Along the surface (the correspondence itself; closest-point ICP may slide a little): each face vertex within
    # 3 mm of where the warp put it, 1 mm in the median.
    assert np.median(err[face]) < 1.0, np.median(err[face])
    assert err[face].max() < 3.0, err[face].max()
    assert reg.report["inverted_triangles"] == 0
    for k in ("nose_tip", "chin", "eye_outer_L", "lip_corner_R"):
        assert np.linalg.norm(reg.landmarks[k] - tl[k]) * 1000 < 2.0, k


def test_openings_stay_open_on_the_warp(warped):
    skin, _, _, _, reg = warped
    for loop in boundary_loops(np.asarray(skin.faces)):
        before = np.linalg.norm(_warp(skin.vertices[loop]) - _warp(skin.vertices[np.roll(loop, -1)]), axis=1).sum()
        after = np.linalg.norm(reg.mesh.vertices[loop] - reg.mesh.vertices[np.roll(loop, -1)], axis=1).sum()
        assert 0.85 < after / before < 1.15, (len(loop), after / before)


def test_face_region_box():
    lm = {"eye_outer_L": [0.045, -0.08, 0.03], "eye_outer_R": [-0.045, -0.08, 0.03], "chin": [0.0, -0.08, -0.08],
          "nose_tip": [0.0, -0.11, -0.01]}
    pts = np.array([[0.0, -0.1, 0.0],       # the nose: in
                    [0.054, -0.08, 0.0],    # 9 mm beyond the eye corner: in
                    [0.057, -0.08, 0.0],    # 12 mm beyond: out
                    [0.0, -0.09, 0.061],    # 31 mm above the eyes: out
                    [0.0, -0.09, -0.089],   # 9 mm below the chin: in
                    [0.0, -0.09, -0.092],   # 12 mm below: out
                    [0.0, -0.06, 0.0],      # 20 mm behind the eye corners: out
                    ])
    assert face_region(pts, lm).tolist() == [True, True, False, False, True, False, False]
    with pytest.raises(MimeticError, match="chin"):
        face_region(pts, {k: v for k, v in lm.items() if k != "chin"})


def test_bad_input(head):
    skin = head.skin
    gl = head.landmark_positions()
    with pytest.raises(MimeticError, match="empty"):
        register_generic(skin, TriMesh(np.zeros((0, 3)), np.zeros((0, 3), int), "nothing"), gl, gl)
    bad = skin.vertices.copy()
    bad[3] = np.nan
    with pytest.raises(MimeticError, match="non-finite"):
        register_generic(skin, TriMesh(bad, skin.faces, "nan"), gl, gl)
    with pytest.raises(MimeticError, match="at least 3"):
        initial_map(gl, {"chin": gl["chin"], "nose_tip": gl["nose_tip"]})
    with pytest.raises(MimeticError, match="landmarks or an initial map"):
        register_generic(skin, skin, gl, None)
    with pytest.raises(MimeticError, match="mirror"):
        register_generic(skin, skin, gl, None, initial=np.diag([-1.0, 1, 1, 1]))


# --- the shared scans -----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module", params=["igea_mm", "leeperrysmith_mm"])
def fitted(request, shared_data, head):
    from mimetic.core.io.scan import load_scan, read_landmarks
    scan, rep = load_scan(shared_data / "heads" / f"{request.param}.ply", units="mm", up="+y", forward="+z")
    lm, _, doc = read_landmarks(LANDMARKS / f"{request.param}.json", rep)
    weights = {k: LATERAL_WEIGHT if k.startswith(("gonion", "tragus")) else 1.0 for k in lm}
    reg = register_generic(head.skin, scan, head.landmark_positions(), lm, landmark_weights=weights)
    return request.param, scan, lm, doc, reg


# Gonion and tragus are lateral points whose definitions on the generic and the fixtures differ by up to ~20 mm on
# Lee Perry-Smith (and are estimates on Igea): they steer the map weakly.
LATERAL_WEIGHT = 0.1


def test_scan_fit_over_the_face(fitted):
    name, scan, lm, _, reg = fitted
    r = reg.report
    print(name, {k: r[k] for k in ("face_rms_mm", "face_max_mm", "face_p99_mm", "inverted_triangles",
                                   "min_angle_p5_deg", "generic_min_angle_p5_deg", "seconds")})
    assert r["face_rms_mm"] <= 1.5
    # Lee Perry-Smith's mouth corners (a crease running into its mouth bag) leave one patch at ~6.3 mm.
    assert r["face_max_mm"] <= (5.0 if name == "igea_mm" else 7.0)
    assert r["inverted_triangles"] == 0
    # Triangle shapes: the 5th-percentile minimum angle within 3 degrees of the generic mesh's, none below 5 degrees.
    assert r["min_angle_p5_deg"] >= r["generic_min_angle_p5_deg"] - 3.0
    assert r["min_angle_deg"] >= 5.0
    # Independent check of the reported distance: the registered face vertices lie on the scan.
    v = reg.mesh.vertices
    on = face_region(v, lm)
    _, d, _ = closest_points(scan.vertices, scan.faces, v[on])
    assert np.sqrt(np.mean(d ** 2)) * 1000 <= 1.5


def test_scan_openings_kept(fitted, head):
    _, _, _, _, reg = fitted
    skin = head.skin
    A = reg.initial
    for loop in boundary_loops(np.asarray(skin.faces)):
        mapped = skin.vertices[loop] @ A[:3, :3].T + A[:3, 3]
        before = np.linalg.norm(mapped - np.roll(mapped, -1, axis=0), axis=1).sum()
        after = np.linalg.norm(reg.mesh.vertices[loop] - reg.mesh.vertices[np.roll(loop, -1)], axis=1).sum()
        # The rims follow the skin around them: each opening keeps its length within 35 % (the eye and mouth
        # openings are not sealed by a closed scan surface nor torn wide).
        assert 0.65 < after / before < 1.35, (len(loop), after / before)


def test_scan_landmarks_carried(fitted):
    name, _, lm, doc, reg = fitted
    err = reg.report["landmark_error_mm"]
    central = [k for k in err if not k.startswith(("gonion", "tragus"))]
    print(name, {k: round(err[k], 1) for k in sorted(err)})
    assert np.median([err[k] for k in central]) <= 3.0
    assert max(err[k] for k in central) <= 8.0
