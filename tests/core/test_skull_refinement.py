"""The skull fit's refinement (core.fitting.skull_refinement): ICP with tissue-depth offsets against known placements,
the containment warp on a skin pushed through by the bone, the eyes seated behind the lids; and the checks of issue 12
on both shared scans (no bone outside the skin, no skin inside the eyeballs)."""

import dataclasses

import numpy as np
import pytest

from mimetic.core.anatomy.head import Head
from mimetic.core.fitting.affine import place_reference_skull
from mimetic.core.fitting.head_on_scan import fit_head_to_scan
from mimetic.core.fitting.skull_refinement import CLEARANCE, contain_parts, refine_affine, seat_eyes, skull_depths
from mimetic.core.geometry.enclosure import inside_skin
from mimetic.core.geometry.mesh import TriMesh, vertex_normals
from mimetic.core.geometry.proximity import cap_boundary_loops, closest_points, winding_numbers
from tests.core.conftest import LANDMARKS


def _copy(head: Head, skin: TriMesh | None = None) -> Head:
    return dataclasses.replace(head, skin=skin or head.skin.copy(), parts={k: m.copy() for k, m in head.parts.items()},
                               eye_centers={k: np.array(c, float) for k, c in head.eye_centers.items()},
                               bone_landmarks={k: np.array(p, float) for k, p in head.bone_landmarks.items()},
                               tmj_origin=np.array(head.tmj_origin, float))


def _rotation(axis, degrees):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(degrees)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def _facial_skull(head):
    depths = skull_depths(head)
    skull = np.concatenate([head.parts[r].vertices for r in ("cranium", "mandible")])
    return skull[depths.used]


def _outside_by_winding(skin, points):
    """Independent of inside_skin's rays: the winding number of the skin with its holes capped (the generic head's
    openings are slits and a neck cut, so capping them gives the closed solid)."""
    cv, cf = cap_boundary_loops(skin.vertices, skin.faces)
    return winding_numbers(cv, cf, points) <= 0.5


def test_icp_recovers_a_known_rigid_placement_better_than_noisy_landmarks(head):
    # The "scan": the generic skin moved rigidly, so the true skull_to_head is that motion, and the generic skull's
    # depths hold exactly on it. Picked landmarks get 3 mm of noise per axis (a careless pick).
    R = _rotation([0.3, 1.0, 0.2], 7.0)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.004, -0.012, 0.02]
    skin = TriMesh(head.skin.vertices @ R.T + T[:3, 3], head.skin.faces.copy(), "moved")
    ref = head.landmark_positions()
    rng = np.random.default_rng(7)
    picked = {k: p @ R.T + T[:3, 3] + rng.normal(0, 0.003, 3) for k, p in ref.items()}
    A, fit = place_reference_skull(skin, picked, ref)
    names = fit["names"]
    M, rep = refine_affine(skin, A, head, skull_depths(head), np.array([ref[k] for k in names]),
                           np.array([picked[k] for k in names]))
    x = _facial_skull(head)

    def err(B):
        return float(np.sqrt(np.mean(np.sum((x @ B[:3, :3].T + B[:3, 3] - (x @ R.T + T[:3, 3])) ** 2, axis=1))))

    e0, e1 = err(A), err(M)
    assert e0 > 0.002                                     # the noise matters: 2 mm or more on the facial skull
    # The landmarks alone decide along the surface, so the noise is only partly undone.
    assert e1 < 0.85 * e0, (e0 * 1000, e1 * 1000)
    assert rep["depth_residual_after_mm"]["rms"] < 0.6 * rep["depth_residual_before_mm"]["rms"]
    # With exact landmarks the true placement is the fixed point: the refinement stays on it.
    exact = np.array([ref[k] @ R.T + T[:3, 3] for k in names])
    M2, _ = refine_affine(skin, T, head, skull_depths(head), np.array([ref[k] for k in names]), exact)
    assert err(M2) < 0.0003, err(M2) * 1000


def test_refinement_leaves_the_generic_head_on_itself_where_it_is(head):
    fitted, rep = fit_head_to_scan(head.skin, head.landmark_positions(), head, name="self")
    x = _facial_skull(head)
    moved = np.linalg.norm(fitted.to_head(x) - head.to_head(x), axis=1)
    assert moved.max() < 0.0015, moved.max() * 1000
    cont = rep["refinement"]["containment"]
    assert cont["cranium"]["outside_after"] == 0 and cont["mandible"]["outside_after"] == 0
    for side in "LR":
        assert rep["refinement"]["eyes"][side]["inside_after"] == 0
        assert np.linalg.norm(fitted.eye_centers[side] - head.eye_centers[side]) < 0.0006


def test_containment_pushes_bone_back_under_a_skin_pressed_onto_the_chin(head):
    # Press the skin in around the chin, by 16 mm at its nearest vertex (a thinner chin than the skull expects): the
    # mandible now pokes through it.
    v = head.skin.vertices.copy()
    chin = head.landmark_positions()["chin"]
    d = np.linalg.norm(v - chin, axis=1)
    push = 0.02 * np.clip(1 - d / 0.035, 0, 1) ** 2
    v -= vertex_normals(v, head.skin.faces) * push[:, None]
    pressed = _copy(head, TriMesh(v, head.skin.faces.copy(), "pressed"))
    mand0 = pressed.to_head(pressed.parts["mandible"].vertices)
    assert _outside_by_winding(pressed.skin, mand0).sum() >= 10
    cran0 = pressed.to_head(pressed.parts["cranium"].vertices)
    teeth0 = pressed.to_head(pressed.parts["teeth_lower"].vertices)
    rep = contain_parts(pressed.skin, pressed)
    mand = pressed.to_head(pressed.parts["mandible"].vertices)
    assert rep["mandible"]["outside_before"] >= 10
    assert rep["mandible"]["outside_after"] == 0 and rep["mandible"]["near_after"] == 0
    assert not _outside_by_winding(pressed.skin, mand).any()
    # Its inside tests, reused by the fit's report, are those of the final positions.
    from mimetic.core.geometry.enclosure import inside_skin
    for role, pts in (("mandible", mand), ("cranium", pressed.to_head(pressed.parts["cranium"].vertices))):
        solid, enclosed = inside_skin(pressed.skin, pts)
        assert np.array_equal(rep["inside"][role][0], solid) and np.array_equal(rep["inside"][role][1], enclosed)
    # Under the skin by the clearance at least, measured independently.
    outer = np.linalg.norm(mand - chin, axis=1) < 0.03
    assert closest_points(v, head.skin.faces, mand[outer])[1].min() >= CLEARANCE["mandible"] * 0.99
    # Local: the top of the cranium does not move; the warp is smooth, so the lower teeth follow the bone.
    cran = pressed.to_head(pressed.parts["cranium"].vertices)
    top = cran0[:, 2] > chin[2] + 0.12
    assert np.abs(cran[top] - cran0[top]).max() < 1e-9
    bone_move = np.linalg.norm(mand - mand0, axis=1)
    teeth_move = np.linalg.norm(pressed.to_head(pressed.parts["teeth_lower"].vertices) - teeth0, axis=1)
    assert 0 < teeth_move.max() <= bone_move.max() + 1e-9
    # The bone landmarks move with the bone.
    assert np.linalg.norm(pressed.bone_landmarks["pogonion"] - head.bone_landmarks["pogonion"]) > 0.001


def test_seat_eyes_moves_an_eye_set_too_far_forward_back_behind_the_lids(head):
    moved = _copy(head)
    moved.eye_centers["L"] = moved.eye_centers["L"] + np.array([0.0, -0.003, 0.0])    # 3 mm forward
    ev, ef = moved.eye_mesh.vertices, moved.eye_mesh.faces

    def inside(h, side):
        c = h.to_head(h.eye_centers[side][None])[0]
        return int((winding_numbers(ev * h.uniform_scale() + c, ef, h.skin.vertices) > 0.5).sum())

    assert inside(moved, "L") > 0 and inside(moved, "R") == 0
    rep = seat_eyes(moved.skin, moved)
    assert inside(moved, "L") == 0 and inside(moved, "R") == 0
    # Back by about what it came forward (the search steps by 0.5 mm and leaves 0.2 mm of clearance).
    assert rep["L"]["seated"] and 2.5 <= rep["L"]["moved_back_mm"] <= 3.0 + 0.5 + 0.25
    assert rep["L"]["moved_across_mm"] <= 1.0
    assert rep["R"]["moved_back_mm"] <= 0.5 + 1e-9          # one search step at most (the lids rest on it)


def test_bad_input_gives_a_clear_message(head):
    from mimetic.core.errors import MimeticError
    bare = dataclasses.replace(head, parts={})
    with pytest.raises(MimeticError, match="no skull"):
        skull_depths(bare)


@pytest.mark.parametrize("scan", ["leeperrysmith_mm", "igea_mm"])
def test_on_both_shared_scans_no_bone_outside_and_no_skin_inside_the_eyes(shared_data, scan):
    from mimetic.core.io.scan import head_from_scan
    rep: dict = {}
    h = head_from_scan(shared_data / "heads" / f"{scan}.ply", LANDMARKS / f"{scan}.json", report=rep)
    for role in ("cranium", "mandible"):
        _, enclosed = inside_skin(h.skin, h.to_head(h.parts[role].vertices))
        assert enclosed.all(), f"{scan}: {int((~enclosed).sum())} {role} vertices outside the skin"
        assert rep["refinement"]["containment"][role]["near_after"] == 0
    ev, ef = h.eye_mesh.vertices * h.uniform_scale(), h.eye_mesh.faces
    for side in "LR":
        c = h.to_head(h.eye_centers[side][None])[0]
        inside = winding_numbers(ev + c, ef, h.skin.vertices) > 0.5
        assert not inside.any(), f"{scan}: {int(inside.sum())} skin vertices inside the {side} eyeball"
    icp = rep["refinement"]["icp"]
    assert icp["depth_residual_after_mm"]["rms"] < icp["depth_residual_before_mm"]["rms"]


def test_a_held_out_mesh_with_automatic_landmarks_has_no_bone_outside_and_no_skin_in_the_eyes(shared_data, head):
    # Held out from every tuning above: the production-UV version of the Lee Perry-Smith head (another mesh, another
    # file format, file units of 47 mm as the mm version's extent shows), with no picked landmark at all.
    import trimesh

    from mimetic.core.fitting.auto_landmarks import find_landmarks
    from mimetic.core.io.scan import normalise_scan

    m = trimesh.load(str(shared_data / "heads" / "leeperrysmith_uv.glb"), force="mesh", process=False)
    v = np.asarray(m.vertices, float)
    v *= 0.40197 / float(np.ptp(v[:, 0]))                # the mm version is 401.97 mm wide
    skin, _ = normalise_scan(v, np.asarray(m.faces), name="leeperrysmith_uv", units="m", up="auto", forward="auto")
    found, _ = find_landmarks(skin, head.skin, head.landmark_positions())
    h, rep = fit_head_to_scan(skin, found, head)
    for role in ("cranium", "mandible"):
        _, enclosed = inside_skin(skin, h.to_head(h.parts[role].vertices))
        assert enclosed.all(), f"{int((~enclosed).sum())} {role} vertices outside the skin"
    ev, ef = h.eye_mesh.vertices * h.uniform_scale(), h.eye_mesh.faces
    for side in "LR":
        c = h.to_head(h.eye_centers[side][None])[0]
        assert not (winding_numbers(ev + c, ef, skin.vertices) > 0.5).any(), side
        assert rep["refinement"]["eyes"][side]["seated"]
