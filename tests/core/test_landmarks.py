"""The named landmark set and its checks (core.fitting.landmarks), and landmark files read and written
(core.io.scan): every bad set a user can make gives a message naming the file and the landmark, the fixtures pass,
and a file written and read back gives the same numbers."""

import json

import numpy as np
import pytest

from mimetic.core.anatomy.tissue_depth import TABLE
from mimetic.core.errors import MimeticError
from mimetic.core.fitting import landmarks as lm
from mimetic.core.geometry.mesh import TriMesh
from mimetic.core.io.scan import (
    axes_rotation,
    landmarks_in_file,
    read_landmark_points,
    read_landmarks,
    write_landmark_points,
    write_landmarks,
)

from .conftest import LANDMARKS


def report_for(units="mm", up="+y", forward="+z"):
    """A scan report as load_scan gives it, for a file in `units` with the given axes."""
    factor = {"mm": 0.001, "cm": 0.01, "m": 1.0}[units]
    T = np.eye(4)
    T[:3, :3] = factor * axes_rotation(up, forward)
    return {"units": units, "unit_factor": factor, "file_to_head": T}


@pytest.fixture
def lps():
    """The Lee Perry-Smith fixture landmarks in the head frame (metres), read as the fixture says (+y up, +z
    forward, mm)."""
    points, _, _ = read_landmarks(LANDMARKS / "leeperrysmith_mm.json", report_for())
    return points


def patches(points, size=0.004):
    """A mesh of one small triangle around each point (the point is its centroid), normals toward -Y."""
    v, f = [], []
    for p in points.values():
        k = len(v)
        v += [p + [-size, 0, -size], p + [size, 0, -size], p + [0, 0, 2 * size]]
        f.append([k, k + 1, k + 2])
    return TriMesh(np.array(v), np.array(f), "patches")


def test_names_cover_the_fixtures_and_the_generic_head():
    for name in ("igea_mm", "leeperrysmith_mm"):
        names = json.loads((LANDMARKS / f"{name}.json").read_text())["landmarks"]
        assert set(names) == set(lm.PICK_ORDER)
    assert {t.skin_landmark for t in TABLE} <= set(lm.DEFINITIONS)
    assert {"nose_tip", "subnasale", "upper_lip", "lower_lip", "tragus_L", "tragus_R", "lip_corner_L",
            "eye_outer_R"} <= set(lm.DEFINITIONS)
    for name, d in lm.DEFINITIONS.items():
        assert d.definition
        if d.mirror:
            assert lm.mirror_name(d.mirror) == name and name[:-2] == d.mirror[:-2]
    assert lm.mirror_name("tragus_L") == "tragus_R" and lm.mirror_name("chin") is None
    assert lm.mirror_name("nonsense") is None


def test_the_fixture_passes_with_its_measures(lps):
    mesh = patches(lps)
    r = lm.check_landmarks(lps, "lps.json", mesh)
    assert r["names"] == sorted(lm.PICK_ORDER) and r["pairs_checked"] == 5 and r["skipped"] == {}
    # Eye centres: midpoints of the corners, in file mm straight from the fixture.
    L = (np.array([10.10, 79.80, 86.78]) + [37.80, 77.10, 78.94]) / 2
    R = (np.array([-19.60, 80.30, 86.66]) + [-47.70, 77.20, 79.34]) / 2
    assert r["eye_distance_mm"] == pytest.approx(np.linalg.norm(L - R), abs=1e-9)
    assert max(r["off_surface_mm"].values()) < 1e-9
    assert r["up_angle_deg"] < 25 and r["forward_angle_deg"] < 25


@pytest.mark.parametrize("n", [0, 1, 3])
def test_fewer_than_four(lps, n):
    few = {k: lps[k] for k in lm.PICK_ORDER[:n]}
    with pytest.raises(MimeticError, match=f"lps.json: {n} landmark.*at least 4"):
        lm.check_landmarks(few, "lps.json")


def test_duplicate_landmarks_are_named(lps):
    lps["chin"] = lps["lower_lip"] + [0.0003, 0.0, 0.0]
    with pytest.raises(MimeticError, match=r"same spot: 'chin' and 'lower_lip' \(0\.30 mm\)"):
        lm.check_landmarks(lps, "lps.json")


def test_collinear_and_coplanar():
    line = {k: np.array([0.01 * i, 0.02 * i, 0.0]) for i, k in enumerate(("chin", "nose_tip", "tragus_L",
                                                                          "tragus_R", "upper_lip"))}
    with pytest.raises(MimeticError, match="one line"):
        lm.check_landmarks(line, "line.json")
    plane = {k: np.array([0.03 * np.cos(i), 0.03 * np.sin(i), 0.0]) for i, k in enumerate(lm.PICK_ORDER[:6])}
    with pytest.raises(MimeticError, match="one plane"):
        lm.check_landmarks(plane, "plane.json")


def test_a_landmark_off_the_mesh(lps):
    mesh = patches(lps)
    lps["chin"] = lps["chin"] + [0.0, -0.008, 0.0]           # 8 mm in front of its patch, along its normal
    with pytest.raises(MimeticError, match=r"off the mesh 'patches': 'chin' \(8\.0 mm\)"):
        lm.check_landmarks(lps, "lps.json", mesh)
    # Within the tolerance when it is given larger.
    r = lm.check_landmarks(lps, "lps.json", mesh, max_off_surface_mm=9.0)
    assert r["off_surface_mm"]["chin"] == pytest.approx(8.0, abs=1e-9)


def test_a_mirrored_set(lps):
    swapped = {k if lm.mirror_name(k) is None else lm.mirror_name(k): p for k, p in lps.items()}
    with pytest.raises(MimeticError, match="lps.json: the landmark set is mirrored: eye_inner_L/eye_inner_R"):
        lm.check_landmarks(swapped, "lps.json")
    # A mirrored scan (x negated) with its landmarks as named: the same.
    flipped = {k: p * [-1, 1, 1] for k, p in lps.items()}
    with pytest.raises(MimeticError, match="mirrored"):
        lm.check_landmarks(flipped, "lps.json")
    one = dict(lps)
    one["tragus_L"], one["tragus_R"] = lps["tragus_R"], lps["tragus_L"]
    with pytest.raises(MimeticError, match="tragus_L/tragus_R lie on the wrong sides.*swap them"):
        lm.check_landmarks(one, "lps.json")


def test_unknown_names(lps):
    lps["nosetip"] = lps.pop("nose_tip")
    with pytest.raises(MimeticError, match=r"lps.json: unknown landmark name 'nosetip' \(did you mean 'nose_tip'\?\)"):
        lm.check_landmarks(lps, "lps.json")


@pytest.mark.parametrize("bad", [[1, "a", 2], [True, 1.0, 2.0], [1.0, 2.0], "1 2 3", None, [1.0, float("nan"), 2.0]])
def test_wrong_types_in_a_file(tmp_path, bad):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"landmarks": {"chin": [1.0, 2.0, 3.0], "nose_tip": bad}}))
    with pytest.raises(MimeticError, match=r"bad.json: landmark 'nose_tip' must be three finite numbers"):
        read_landmark_points(path)


def test_malformed_files(tmp_path):
    path = tmp_path / "x.json"
    path.write_text("{\"landmarks\": {\"chin\": [1, 2, 3]")
    with pytest.raises(MimeticError, match="x.json: not a JSON landmark file"):
        read_landmark_points(path)
    path.write_text(json.dumps({"landmarks": [[1, 2, 3]]}))
    with pytest.raises(MimeticError, match="non-empty \"landmarks\" object"):
        read_landmark_points(path)
    path.write_text(json.dumps({"units": "inch", "landmarks": {"chin": [1, 2, 3]}}))
    with pytest.raises(MimeticError, match="x.json: unknown units 'inch'"):
        read_landmark_points(path)
    with pytest.raises(MimeticError, match="no such landmark file"):
        read_landmark_points(tmp_path / "absent.json")


def test_axes_that_contradict_the_landmarks():
    # The fixture is +y up, +z forward; read as +z up, +y forward the face lies on its back.
    report = report_for(up="+z", forward="+y")
    points, _, _ = read_landmarks(LANDMARKS / "leeperrysmith_mm.json", report)
    with pytest.raises(MimeticError, match=r"axes contradict the landmarks.*the landmarks say up is \+y and "
                                           r"forward \+z"):
        lm.check_landmarks(points, "lps.json", file_to_head=report["file_to_head"])
    # Face down: rotated a half turn about X, the landmarks' up is the mesh's down.
    upright, _, _ = read_landmarks(LANDMARKS / "leeperrysmith_mm.json", report_for())
    down = {k: p * [1, -1, -1] for k, p in upright.items()}
    with pytest.raises(MimeticError, match=r"up \(mouth to eyes\) is 1[67]\d deg from the mesh's up"):
        lm.check_landmarks(down, "lps.json")


def test_units_that_contradict_the_landmarks(tmp_path):
    doc = json.loads((LANDMARKS / "leeperrysmith_mm.json").read_text())
    del doc["units"]
    path = tmp_path / "no_units.json"
    path.write_text(json.dumps(doc))
    points, _, _ = read_landmarks(path, report_for("m"))          # mm numbers read as metres
    with pytest.raises(MimeticError, match=r"eyes are 5\.76e\+04 mm apart.*off by 1000x \(mm read as m"):
        lm.check_landmarks(points, "no_units.json")


def test_json_round_trip_is_exact(tmp_path):
    points, units, doc = read_landmark_points(LANDMARKS / "igea_mm.json")
    out = tmp_path / "igea.json"
    write_landmark_points(out, points, units, extra={"scan": doc["scan"]})
    again, units2, doc2 = read_landmark_points(out)
    assert units2 == "mm" and doc2["scan"] == doc["scan"] and list(again) == list(points)
    for k in points:
        assert np.array_equal(again[k], points[k])
    # Through the head frame: head points written in the file's coordinates come back to the fixture's numbers.
    report = report_for()
    head, _, _ = read_landmarks(LANDMARKS / "igea_mm.json", report)
    write_landmarks(out, head, report)
    back, _, _ = read_landmark_points(out)
    assert max(np.abs(back[k] - points[k]).max() for k in points) < 1e-9
    assert landmarks_in_file(head, report, "m")["chin"] == pytest.approx(points["chin"] / 1000, abs=1e-15)
    with pytest.raises(MimeticError, match="unknown units 'ft'"):
        write_landmark_points(out, points, "ft")


def test_midline_and_reflection(lps):
    c, n = lm.midline_plane(lps)
    # The fixture's mirror plane is x = -4.85 mm (its "how" text): the head frame's X is the file's x.
    assert c[0] * 1000 == pytest.approx(-4.85, abs=1.5)
    assert n[0] > 0.99
    plane = (np.array([0.002, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    p = np.array([[0.030, -0.05, 0.02], [0.002, 0.1, 0.3]])
    assert np.allclose(lm.reflect(p, plane), [[-0.026, -0.05, 0.02], [0.002, 0.1, 0.3]], atol=1e-15)
    assert np.allclose(lm.reflect(lm.reflect(p, (c, n)), (c, n)), p, atol=1e-15)
    # No pair: the default normal, through the midline points.
    c1, n1 = lm.midline_plane({"chin": [0.01, 0, 0], "nose_tip": [0.03, 0, 0]})
    assert np.allclose(c1, [0.02, 0, 0]) and np.allclose(n1, [1, 0, 0])
