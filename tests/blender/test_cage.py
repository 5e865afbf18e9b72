"""Render meshes in Blender (addon.cage): a dense mesh bound to the head's skin reproduces its rest, a pose and the
Live Preview move it where core.geometry.cage predicts from the skin, Reset Pose and stopping the preview restore it
bit for bit, the binding survives save and load, and a speech bake gives it its own shape keys."""

import time

import numpy as np
import pytest

import bpy

from mimetic.addon import cage, live, pose
from mimetic.addon.names import REST_ATTRIBUTE
from mimetic.core.errors import MimeticError
from mimetic.core.geometry import cage as core_cage

SMILE = {"zygomaticus_major_L": 1.0, "zygomaticus_major_R": 0.6}
# The dense mesh's object sits here; its vertices are shifted back, so that it covers the skin in the world.
DENSE_AT = np.array([0.02, -0.01, 0.03])


def points(obj):
    co = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.attributes["position"].data.foreach_get("vector", co)
    return co.reshape(-1, 3)


def subdivided(v, f, relief=3e-4):
    """The mesh split 1 -> 4 at edge midpoints, the new vertices lifted by a relief along the face normals, so that
    the dense mesh is not the skin itself."""
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(edges, axis=0, return_inverse=True)
    inv = inv.ravel()
    mid = 0.5 * (v[uniq[:, 0]] + v[uniq[:, 1]])
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    lift = np.zeros((len(uniq), 3))
    np.add.at(lift, inv, np.tile(fn, (3, 1)))
    lift /= np.maximum(np.linalg.norm(lift, axis=1, keepdims=True), 1e-12)
    rng = np.random.default_rng(0)
    mid += relief * rng.uniform(-1, 1, (len(uniq), 1)) * lift
    m = len(f)
    ab, bc, ca = (len(v) + inv[k * m:(k + 1) * m] for k in range(3))
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    faces = np.concatenate([np.column_stack(t) for t in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))])
    return np.vstack([v, mid]), faces


@pytest.fixture
def dense(skin):
    """A mesh object twice as fine as the skin (4x the triangles), away from the origin, not yet bound."""
    v = points(skin).astype(np.float64)
    f = cage._cage_faces(skin)
    dv, df = subdivided(v, f)
    me = bpy.data.meshes.new("scan")
    me.from_pydata((dv - DENSE_AT).tolist(), [], df.tolist())
    obj = bpy.data.objects.new("scan", me)
    obj.location = DENSE_AT
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.update()
    return obj


def predicted(skin_rest, faces, dense_rest_world, cage_positions):
    """Where core predicts the dense vertices (dense frame) for skin positions (skin frame = world here)."""
    b = core_cage.bind_to_cage(dense_rest_world, np.asarray(skin_rest, float), faces)
    return core_cage.deform(b, np.asarray(cage_positions, float), faces) - DENSE_AT


def test_binding_reproduces_the_rest_and_a_pose_moves_the_dense_mesh_as_core_predicts(skin, dense):
    rest, skin_rest, faces = points(dense).copy(), points(skin).copy(), cage._cage_faces(skin)
    report = cage.bind_render_mesh(skin, dense)
    assert report["rest_max_mm"] < 0.01 and report["vertices"] == len(rest)
    assert cage.render_meshes(skin) == [dense] and dense.parent == skin
    np.testing.assert_allclose(np.array(dense.matrix_world.translation), DENSE_AT, atol=1e-7)
    assert skin.display_type == 'WIRE' and skin.hide_render
    pose.set_pose(skin, SMILE, jaw_rotation=0.15)
    pose.apply_pose(skin)
    posed_skin = points(skin)
    moved = points(dense)
    expect = predicted(skin_rest, faces, rest.astype(float) + DENSE_AT, posed_skin)
    assert np.abs(moved - expect).max() < 2e-6                          # float32 positions
    assert np.linalg.norm(moved - rest, axis=1).max() > 1e-3            # the smile and the jaw moved it
    pose.reset_pose(skin)
    assert np.array_equal(points(dense), rest) and dense.data.attributes.get(REST_ATTRIBUTE) is None


def test_the_binding_survives_save_and_load(skin, dense, tmp_path):
    cage.bind_render_mesh(skin, dense)
    rest, skin_rest, faces = points(dense).copy(), points(skin).copy(), cage._cage_faces(skin)
    b = cage.read_binding(dense)
    path = tmp_path / "bound.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    skin2 = next(o for o in bpy.data.objects if o.mimetic.role == "SKIN")
    dense2 = bpy.data.objects["scan"]
    assert dense2.get(cage.CAGE_PROPERTY) == skin2 and cage.render_meshes(skin2) == [dense2]
    b2 = cage.read_binding(dense2)
    assert np.array_equal(b.face, b2.face) and np.array_equal(b.barycentric, b2.barycentric)
    pose.set_pose(skin2, SMILE)
    pose.apply_pose(skin2)
    expect = predicted(skin_rest, faces, rest.astype(float) + DENSE_AT, points(skin2))
    assert np.abs(points(dense2) - expect).max() < 2e-6
    pose.reset_pose(skin2)
    assert np.array_equal(points(dense2), rest)


def test_live_preview_drives_the_dense_mesh_and_restores_it(skin, dense):
    cage.bind_render_mesh(skin, dense)
    rest, skin_rest, faces = points(dense).copy(), points(skin).copy(), cage._cage_faces(skin)
    skin.mimetic.auto_pose = False
    skin.mimetic.jaw_rotation = 0.2
    session = live.PreviewSession(skin, source="sliders", ring_size=8).start()
    try:
        for _ in range(20):
            session.tick()
            time.sleep(1 / 60)
        shown_skin = points(skin)
        expect = predicted(skin_rest, faces, rest.astype(float) + DENSE_AT, shown_skin)
        assert np.abs(points(dense) - expect).max() < 2e-6
        assert np.linalg.norm(points(dense) - rest, axis=1).max() > 1e-3
    finally:
        session.stop()
    assert np.array_equal(points(dense), rest)


def test_bad_bindings_are_refused_with_the_objects_named(skin, dense):
    from mimetic.addon.scene import head_objects

    with pytest.raises(MimeticError, match="part of a Mimetic head"):
        cage.bind_render_mesh(skin, head_objects(skin)["CRANIUM"])
    with pytest.raises(MimeticError, match="not the skin"):
        cage.bind_render_mesh(dense, skin)
    pose.set_pose(skin, SMILE)
    pose.apply_pose(skin)
    with pytest.raises(MimeticError, match="is posed"):
        cage.bind_render_mesh(skin, dense)
    pose.reset_pose(skin)
    cage.bind_render_mesh(skin, dense)
    cage.unbind_render_mesh(dense)
    assert cage.render_meshes(skin) == [] and skin.display_type == 'TEXTURED'
    with pytest.raises(MimeticError, match="binding"):
        cage.read_binding(dense, skin)
