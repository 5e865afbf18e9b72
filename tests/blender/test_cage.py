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


@pytest.mark.parametrize("render_threads", [None, True])
def test_live_preview_drives_the_dense_mesh_and_restores_it(skin, dense, render_threads):
    cage.bind_render_mesh(skin, dense)
    rest, skin_rest, faces = points(dense).copy(), points(skin).copy(), cage._cage_faces(skin)
    skin.mimetic.auto_pose = False
    skin.mimetic.jaw_rotation = 0.2
    session = live.PreviewSession(skin, source="sliders", ring_size=8, render_threads=render_threads).start()
    try:
        for _ in range(20):
            session.tick()
            time.sleep(1 / 60)
        # On its thread the dense mesh shows the frame before the current one: flush shows the last one posted.
        assert session.applier.render.flush()
        shown_skin = points(skin)
        expect = predicted(skin_rest, faces, rest.astype(float) + DENSE_AT, shown_skin)
        assert np.abs(points(dense) - expect).max() < 2e-6
        assert np.linalg.norm(points(dense) - rest, axis=1).max() > 1e-3
        s = session.stats()
        # The test mesh is below the size that gets a thread by default.
        assert len(rest) < cage.THREADED_VERTICES
        assert s["render_meshes"] == 1 and s["dense_threaded"] == (1 if render_threads else 0)
        assert 1 <= s["dense_shown"] <= session.displayed and "dense mesh" in session.hud()
        threads = [t for t in session.applier.render.threads if t is not None]
    finally:
        session.stop()
    assert np.array_equal(points(dense), rest)
    assert all(not t._thread.is_alive() for t in threads)


def test_the_deform_thread_shows_what_the_main_thread_computes_and_skips_unchanged_frames(skin, dense):
    cage.bind_render_mesh(skin, dense)
    rest, skin_rest = points(dense).copy(), points(skin).copy()
    rng = np.random.default_rng(3)
    frames = [(skin_rest + rng.normal(0, 1e-3, skin_rest.shape)).astype(np.float32) for _ in range(6)]
    sync = cage.PreviewWriters(skin, threaded=False)
    expect = []
    for c in frames:
        sync.write(c)
        expect.append(points(dense).copy())
    sync.write(frames[-1].copy())                       # the same positions again: not deformed, not written
    assert sync.stats()["dense_shown"] == len(frames) and sync.stats()["dense_threaded"] == 0
    sync.restore()
    assert np.array_equal(points(dense), rest)

    threaded = cage.PreviewWriters(skin, threaded=True)
    try:
        assert threaded.write(frames[0]) is None            # nothing shown yet
        threaded.flush()
        for k, c in enumerate(frames):
            threaded.write(c)
            # Whatever it shows is one of the frames posted so far, bit for bit the synchronous result.
            shown = points(dense)
            assert np.array_equal(shown, rest) or any(np.array_equal(shown, e) for e in expect[:k + 1])
            assert threaded.flush()
        threaded.flush()
        assert np.array_equal(points(dense), expect[-1])
        # How many writes ago the shown frame was posted (the preview shows the jaw with it): in step once flushed
        # and still; right after a new frame is posted (the take precedes the post), the shown one is from two
        # writes ago (the still one between).
        assert threaded.write(frames[-1]) == 0
        assert threaded.write(frames[0]) == 2
        assert threaded.flush() and threaded.write(frames[0]) == 0
        s = threaded.stats()
        assert s["dense_threaded"] == 1 and s["dense_shown"] == len(frames) + 1 and s["dense_dropped"] == 0
        assert s["dense_deform_ms"] > 0
    finally:
        threaded.restore()
    assert np.array_equal(points(dense), rest) and not threaded.threads[0]._thread.is_alive()


def test_a_failing_deform_thread_is_reported_naming_the_mesh_and_the_mesh_restored(skin, dense):
    cage.bind_render_mesh(skin, dense)
    rest, skin_rest = points(dense).copy(), points(skin).copy()
    writers = cage.PreviewWriters(skin, threaded=True)
    try:
        def broken(*_args, **_kwargs):
            raise ValueError("no memory")

        writers.writers[0].positions = broken
        with pytest.raises(MimeticError, match="render mesh 'scan' failed: no memory"):
            writers.write(skin_rest + np.float32(1e-3))
            writers.flush()             # the error is raised by the first call on the main thread after it
    finally:
        writers.restore()
    assert np.array_equal(points(dense), rest)


@pytest.mark.parametrize("threaded", [False, True])
def test_a_render_mesh_deleted_during_the_preview_is_left_out_and_the_rest_restored(skin, dense, threaded):
    cage.bind_render_mesh(skin, dense)
    skin_rest = points(skin).copy()
    writers = cage.PreviewWriters(skin, threaded=threaded)
    writers.write(skin_rest + np.float32(1e-3))
    assert writers.flush()
    bpy.data.objects.remove(dense)
    writers.write(skin_rest + np.float32(2e-3))          # the mesh is gone: nothing to write, no error
    writers.flush()
    writers.write(skin_rest)
    assert writers.deleted == [True]
    assert writers.threads[0] is None if not threaded else not writers.threads[0]._thread.is_alive()
    writers.restore()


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


def evaluated(obj):
    me = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    co = np.empty(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def _track(phones="m aa p iy", step=0.12):
    from mimetic.core.speech.phones import PhoneTrack, Segment

    segs, t = [Segment(0.0, 0.2, "sil", "sil", 1)], 0.2
    for i, p in enumerate(phones.split()):
        segs.append(Segment(t, t + step, p, p, i + 2))
        t += step
    return PhoneTrack(segs + [Segment(t, t + 0.2, "sil", "sil", len(segs) + 1)], "<test>", "csv", t + 0.2)


@pytest.mark.parametrize("mode", ["exact", "compressed"])
def test_a_speech_bake_gives_the_dense_mesh_its_own_keys_that_follow_the_skin(skin, dense, mode):
    from mimetic.addon import speech

    rest, skin_rest, faces = points(dense).copy(), points(skin).copy(), cage._cage_faces(skin)
    dense.shape_key_add(name="Basis", from_mix=False)
    mine = dense.shape_key_add(name="Wrinkle", from_mix=False)
    mine.value = 0.0
    cage.bind_render_mesh(skin, dense)
    speech.bake_speech(skin, speech.SpeechInput(_track()), mode=mode, keys=6, blink=False, head_motion=False)
    skin_keys = [k.name for k in skin.data.shape_keys.key_blocks if k.name.startswith(speech.KEY_PREFIX)]
    dense_keys = [k.name for k in dense.data.shape_keys.key_blocks]
    assert dense_keys == ["Basis", "Wrinkle"] + skin_keys
    scene = bpy.context.scene
    worst, moved = 0.0, 0.0
    for frame in range(1, 1 + len(skin_keys) if mode == "exact" else 20, 3):
        scene.frame_set(frame)
        expect = predicted(skin_rest, faces, rest.astype(float) + DENSE_AT, evaluated(skin))
        got = evaluated(dense)
        worst = max(worst, float(np.abs(got - expect).max()))
        moved = max(moved, float(np.linalg.norm(got - rest, axis=1).max()))
    # Exact: every frame is one key at full value, the deformed cage itself (float32). Compressed: keys blend
    # linearly and the deform is linear but for its normals, which the offsets (<= 0.3 mm here) ride on: a
    # second-order error, far below the compressed mode's own (reported in max_mm, ~1 mm).
    assert worst < (2e-6 if mode == "exact" else 1e-4) and moved > 5e-4
    assert speech.remove_bake(skin)
    assert [k.name for k in dense.data.shape_keys.key_blocks] == ["Basis", "Wrinkle"]
    assert not [a for a in bpy.data.actions if a.name.startswith(("Mimetic Speech", "Mimetic~"))]
    assert not [t for t in dense.data.shape_keys.animation_data.nla_tracks if t.name == speech.TRACK]


def test_a_failed_bake_leaves_the_dense_mesh_as_it_was(skin, dense, monkeypatch):
    from mimetic.addon import speech

    cage.bind_render_mesh(skin, dense)
    plan = speech.plan_bake(skin, speech.SpeechInput(_track("iy uw")), mode="exact", blink=False,
                            head_motion=False)
    real, calls = speech._push_to_track, []

    def failing(*args):
        calls.append(1)
        if len(calls) == 2:                  # the skin's track exists, the dense mesh's keys and action too
            raise RuntimeError("disk full")
        return real(*args)

    monkeypatch.setattr(speech, "_push_to_track", failing)
    with pytest.raises(RuntimeError):
        speech.apply_bake(skin, plan)
    assert dense.data.shape_keys is None and not [a for a in bpy.data.actions if a.name.startswith("Mimetic")]
