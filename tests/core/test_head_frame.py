"""core.fitting.head_frame: the head's axes found from the mesh on the two real scans turned every which way, on the
generic head (already in the head frame), from landmarks, and low confidence on shapes that are not heads."""

import numpy as np
import pytest
import trimesh

from mimetic.core.errors import MimeticError
from mimetic.core.fitting.head_frame import detect_head_frame
from mimetic.core.geometry.geodesic import geodesic_sphere
from mimetic.core.io.scan import axes_rotation, load_scan, read_landmarks
from tests.core.conftest import LANDMARKS

# Igea's own file frame is turned (yaw 4.7 deg, roll -2.5 deg from its mirror plane, see its landmark file), so
# its frame from the mesh differs from the file's by that much plus the pitch of the nose's normal cone.
TOLERANCE_DEG = {"leeperrysmith_mm": 3.0, "igea_mm": 7.0}
TURNS = {"leeperrysmith_mm": 5, "igea_mm": 3}


def _angle_deg(A, B):
    return float(np.degrees(np.arccos(np.clip((np.trace(A @ B.T) - 1) / 2, -1, 1))))


def _random_rotation(rng):
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.fixture(scope="module", params=list(TURNS))
def scan(request, shared_data):
    path = shared_data / "heads" / f"{request.param}.ply"
    if not path.is_file():
        pytest.skip(f"scan {path} is absent")
    mesh, report = load_scan(path)
    return request.param, mesh, report


def test_real_scans_turned_at_random_recover_the_head_frame(scan):
    name, mesh, _ = scan
    rng = np.random.default_rng(7)
    for _ in range(TURNS[name]):
        Q = _random_rotation(rng)                              # head frame -> this file's axes
        guess = detect_head_frame(mesh.vertices @ Q.T, mesh.faces)
        err = _angle_deg(guess.rotation, Q.T)
        print(f"\n{name}: {err:.2f} deg off, confidence {guess.confidence:.2f}, {guess.reason}")
        assert err < TOLERANCE_DEG[name], guess.reason
        assert np.linalg.det(guess.rotation) == pytest.approx(1.0) and guess.doubts == [] and guess.confidence > 0.5
        # The guess's frame maps the file's nose (its most anterior vertex in the head frame) to the front.
        head = (mesh.vertices @ Q.T) @ guess.rotation.T
        assert np.argmin(head[:, 1]) == np.argmin(mesh.vertices[:, 1]) or name == "igea_mm"


def test_landmarks_give_the_frame(scan):
    name, mesh, report = scan
    picked, _, doc = read_landmarks(LANDMARKS / f"{name}.json", report)
    file_points = {k: np.asarray(p, float) for k, p in doc["landmarks"].items()}     # +y up, +z forward, mm
    truth = axes_rotation("+y", "+z")
    guess = detect_head_frame(mesh.vertices, mesh.faces, landmarks=file_points)
    err = _angle_deg(guess.rotation, truth)
    print(f"\n{name}: landmark frame {err:.2f} deg off the file's")
    assert err < TOLERANCE_DEG[name] + 3.0 and guess.confidence == 1.0 and guess.doubts == []
    swapped = {k.replace("_L", "_X").replace("_R", "_L").replace("_X", "_R"): p for k, p in file_points.items()}
    assert detect_head_frame(mesh.vertices, mesh.faces, landmarks=swapped).doubts


def test_the_generic_head_is_already_in_the_head_frame(head):
    guess = detect_head_frame(head.skin.vertices, head.skin.faces)
    assert _angle_deg(guess.rotation, np.eye(3)) < 3.0 and guess.confidence > 0.5 and guess.doubts == []


def test_shapes_that_are_not_heads_say_so():
    sphere_v, sphere_f = geodesic_sphere(10)
    box = trimesh.creation.box(extents=[0.2, 0.25, 0.3])
    plane = trimesh.creation.box(extents=[0.2, 0.25, 0.0])
    for what, (v, f) in {"sphere": (sphere_v * 0.1, sphere_f), "box": (box.vertices, box.faces),
                         "plane": (plane.vertices, plane.faces)}.items():
        guess = detect_head_frame(np.asarray(v, float), np.asarray(f))
        assert guess.confidence < 0.3 and guess.doubts, what
        assert np.allclose(guess.rotation @ guess.rotation.T, np.eye(3)), what
    with pytest.raises(MimeticError, match="the mesh is empty"):
        detect_head_frame(np.zeros((0, 3)), np.zeros((0, 3), int))
    with pytest.raises(MimeticError, match="not finite"):
        detect_head_frame(np.full((3, 3), np.nan), np.array([[0, 1, 2]]))
