"""core.geometry.mesh_quality.deformation_damage against hand-counted cases, and core.sim.pose.demo_pose_damage on
the generic head."""

import numpy as np

from mimetic.core.geometry.mesh_quality import deformation_damage


def _grid(n=6):
    """A flat n x n grid of unit-ish squares split into triangles (counter-clockwise seen from +z), metres."""
    ij = np.stack(np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij"), -1).reshape(-1, 2)
    v = np.column_stack([ij * 0.01, np.zeros(len(ij))])
    idx = lambda i, j: i * (n + 1) + j  # noqa: E731
    f = []
    for i in range(n):
        for j in range(n):
            f += [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], [idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]]
    return v, np.array(f)


def test_a_vertex_dragged_across_its_neighbours_inverts_its_fan():
    v, f = _grid()
    c = 3 * 7 + 3                                        # an interior vertex, valence 6
    fan = np.nonzero((f == c).any(axis=1))[0]
    posed = v.copy()
    posed[c, 0] += 0.025                                 # 2.5 cells along +x: past its whole fan's far side
    d = deformation_damage(v, posed, f)
    # Brute force: the sign of each face's z normal.
    t = posed[f]
    z = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])[:, 2]
    assert d["inverted"] == int((z < 0).sum())
    assert 0 < d["inverted"] <= len(fan)
    # Nothing happens to a rigidly moved or uniformly scaled mesh.
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    same = deformation_damage(v, 2.0 * v @ R.T + 0.3, f)
    assert same["inverted"] == 0 and same["collapsed"] == 0
    assert abs(same["worst_sound_min_angle_deg"] - 45.0) < 1e-9


def test_a_squashed_column_of_cells_counts_as_collapsed_not_inverted():
    v, f = _grid()
    posed = v.copy()
    # Squash the first column of cells to a sliver along x: its triangles' smallest angle falls to ~1 degree.
    on = np.isclose(v[:, 0], 0.01)
    posed[on, 0] = 0.0002
    d = deformation_damage(v, posed, f)
    first = (v[f][:, :, 0].max(axis=1) <= 0.01 + 1e-12)
    assert d["inverted"] == 0
    assert d["collapsed"] == int(first.sum()) == 12
    assert d["worst_sound_min_angle_deg"] < 2.0


def test_demo_poses_of_the_generic_head_fold_and_collapse_no_triangle(head):
    from mimetic.core.sim.pose import demo_pose_damage
    damage = demo_pose_damage(head)
    assert set(damage) == {"smile", "f", "i", "u", "jaw_open"}
    # Issue 12: no inverted triangle and none of the sound ones collapsed, the open jaw included (it folded 58 under
    # the chin and behind the jaw angle before the jaw's carriage faded across its border: core.sim.skin.jaw_carriage).
    for name, d in damage.items():
        assert d["inverted"] == 0 and d["collapsed"] == 0, (name, d)


def test_a_hard_jaw_border_folds_the_open_jaw(head):
    """The same pose with the carriage band switched off (Material jaw_blend_* = 0) folds the skin: the band is what
    removes the folds, not something else."""
    from mimetic.core.anatomy.expressions import by_name
    from mimetic.core.sim.engine import Engine
    from mimetic.core.sim.muscle_drive import build_drive
    from mimetic.core.sim.pose import JawDrive, solve
    from mimetic.core.sim.skin import MANDIBLE, Material

    hard = Material(jaw_blend_inner=0.0, jaw_blend_cranium=0.0, jaw_blend_deep=0.0)
    engine = Engine(head, JawDrive(build_drive(head)), material=hard)
    net = engine.network
    assert net.jaw_carry is not None
    np.testing.assert_array_equal(net.jaw_carry, (net.bone == MANDIBLE) & net.simulated)
    ex = by_name()["jaw_open"]
    x = solve(engine, head, dict(ex.muscles), ex.jaw_rotation, ex.jaw_translation)
    assert deformation_damage(head.skin.vertices, x, head.skin.faces)["inverted"] > 20
