"""Automatic landmarks (core.fitting.auto_landmarks): the profile's turning points on an analytic profile, the generic
head's own landmarks found back on its skin, and the hand-picked fixtures of both shared scans."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.fitting.auto_landmarks import _turning_points, find_landmarks, landmark_errors
from mimetic.core.geometry.mesh import TriMesh

from .conftest import LANDMARKS

CENTRAL = ("nose_tip", "subnasale", "upper_lip", "lower_lip", "chin", "eye_inner_L", "eye_inner_R", "eye_outer_L",
           "eye_outer_R", "lip_corner_L", "lip_corner_R")
LATERAL = ("gonion_L", "gonion_R", "tragus_L", "tragus_R")


def test_turning_points_of_a_wave():
    # y = -cos(z): a minimum at 0, then maxima at pi, 3 pi and minima at 2 pi, 4 pi; a ripple below the
    # hysteresis is ignored.
    z = np.linspace(0, 4.5 * np.pi, 2000)
    y = -np.cos(z) + 0.01 * np.sin(40 * z)
    turns = _turning_points(y, 0.1)
    assert len(turns) == 4
    np.testing.assert_allclose(z[turns], [np.pi, 2 * np.pi, 3 * np.pi, 4 * np.pi], atol=0.05)


@pytest.fixture(scope="module")
def on_generic(head):
    return find_landmarks(head.skin, head.skin, head.landmark_positions())


def test_generic_finds_its_own_landmarks(on_generic, head):
    found, report = on_generic
    err = landmark_errors(found, head.landmark_positions())
    print({k: round(v, 2) for k, v in err.items()})
    assert set(CENTRAL + LATERAL) <= set(err)
    # The similarity comes back to the identity, the registration stays put: the carried landmarks within 1 mm.
    assert report["icp_rms_mm"] < 0.5
    assert np.median(list(err.values())) < 0.5
    # The profile's definitions reproduce the generic's within 3 mm (its subnasale is the deepest point between the
    # lip and the tip, not the deepest behind their chord: 2.6 mm apart).
    assert max(err[k] for k in CENTRAL) < 3.0
    assert max(err[k] for k in LATERAL) < 1.0


def test_bad_input(head):
    with pytest.raises(MimeticError, match="empty"):
        find_landmarks(TriMesh(np.zeros((0, 3)), np.zeros((0, 3), int), "nothing"), head.skin,
                       head.landmark_positions())
    bad = head.skin.vertices.copy()
    bad[0] = np.inf
    with pytest.raises(MimeticError, match="non-finite"):
        find_landmarks(TriMesh(bad, head.skin.faces, "inf"), head.skin, head.landmark_positions())
    # Upside down: the frame search sees a head, but not the one the import axes promised.
    flipped = TriMesh(head.skin.vertices * [1.0, -1.0, -1.0], head.skin.faces, "flipped")
    with pytest.raises(MimeticError, match="upright|look like a head"):
        find_landmarks(flipped, head.skin, head.landmark_positions())
    # A sphere is no head.
    from mimetic.core.geometry.geodesic import geodesic_sphere
    v, f = geodesic_sphere(8)
    with pytest.raises(MimeticError, match="head"):
        find_landmarks(TriMesh(np.asarray(v) * 0.09, f, "ball"), head.skin, head.landmark_positions())


@pytest.fixture(scope="module", params=["igea_mm", "leeperrysmith_mm"])
def on_scan(request, shared_data, head):
    from mimetic.core.io.scan import load_scan, read_landmarks
    scan, rep = load_scan(shared_data / "heads" / f"{request.param}.ply", units="mm", up="+y", forward="+z")
    lm, _, doc = read_landmarks(LANDMARKS / f"{request.param}.json", rep)
    found, report = find_landmarks(scan, head.skin, head.landmark_positions())
    return request.param, scan, lm, doc.get("estimated", {}), found, report


def test_scan_landmarks_against_the_fixtures(on_scan):
    name, scan, lm, estimated, found, report = on_scan
    err = landmark_errors(found, lm)
    print(name, {k: round(v, 1) for k, v in err.items()}, f"{report['seconds']:.1f} s")
    central = [err[k] for k in CENTRAL]
    # Issue 12's target is a median <= 4 mm and <= 10 mm for every landmark; over the central landmarks measured
    # 4.0 / 5.5 mm (Lee Perry-Smith) and 3.4 / 6.1 mm (Igea); the bounds leave a little room.
    assert np.median(central) <= 4.5
    assert max(central) <= 7.0
    # The midline from the profile and the inner eye corners from the relief, independently of the registration.
    for k in ("nose_tip", "subnasale", "upper_lip", "lower_lip", "chin"):
        assert err[k] <= 5.0, k
    for k in ("eye_inner_L", "eye_inner_R"):
        assert err[k] <= 6.0, k
    lateral = {k: err[k] for k in LATERAL}
    if name == "igea_mm":
        # Igea's gonion and tragus are estimates themselves (+-10 mm, the fixture's "estimated").
        assert set(LATERAL) <= set(estimated)
        assert max(lateral.values()) <= 13.0
    else:
        # Lee Perry-Smith's fixture places gonion 49 mm below the tragus, the generic head 73 mm (scaled: ~60): the
        # definitions differ, and the carried points land ~30 mm from the fixture's. Recorded, not a target.
        assert max(lateral.values()) <= 35.0
    # Every landmark lies on the skin.
    from mimetic.core.geometry.proximity import closest_points
    _, d, _ = closest_points(scan.vertices, scan.faces, np.array(list(found.values())))
    assert d.max() < 1e-6
