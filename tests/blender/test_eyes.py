"""Eyes and mouth parts animated in Blender (addon.eyes): the eyes aim at an Empty within 0.5° (the eye object's
forward axis in the world against the direction to the Empty), bad targets and heads without eyes are refused with a
message, the teeth brightness follows the jaw through the material driver, the pupil through its own, the speech bake
keys the eyes and the lids following them, the Live Preview drives them and puts them back."""

import numpy as np
import pytest

import bpy

from mimetic.addon import eyes
from mimetic.addon.scene import head_objects, head_root_of, write_head
from mimetic.core.anatomy.shading import EYE_DARK, MOUTH_DARK, MOUTH_OPEN_RAD, eye_brightness, mouth_brightness
from mimetic.core.errors import MimeticError
from tests.blender.conftest import make_head


def _small(name="eyes", eyes_too=True):
    skin = head_root_of(write_head(make_head(name, eyes=eyes_too)))
    bpy.context.view_layer.objects.active = skin
    skin.select_set(True)
    return skin


def _empty(location, name="target"):
    e = bpy.data.objects.new(name, None)
    e.location = location
    bpy.context.scene.collection.objects.link(e)
    bpy.context.view_layer.update()
    return e


def _sight_error_deg(eye, target):
    """Angle between the eye's forward axis (its local -Y) in the world and the direction from its centre to the
    target, degrees."""
    bpy.context.view_layer.update()
    M = np.array(eye.matrix_world)
    forward = M[:3, :3] @ np.array([0.0, -1.0, 0.0])
    to = np.array(target.matrix_world.translation) - M[:3, 3]
    c = forward @ to / np.linalg.norm(forward) / np.linalg.norm(to)
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def test_aim_eyes_points_each_eye_at_the_empty(addon):
    skin = _small()
    # The head itself moved and turned: the target is read in the head's frame.
    skin.location = (0.3, -0.1, 0.2)
    skin.rotation_euler = (0.1, -0.05, 0.4)
    bpy.context.view_layer.update()
    objs = head_objects(skin)
    centre = np.mean([np.array(objs[r].matrix_world.translation) for r in ("EYE_L", "EYE_R")], axis=0)
    M = np.array(skin.matrix_world)[:3, :3]
    rng = np.random.default_rng(5)
    for _ in range(6):
        # Inside the range: within 30° sideways and 20° up/down of the head's forward (-Y), 0.3-1.5 m away.
        yaw, pitch = np.radians(rng.uniform(-30, 30)), np.radians(rng.uniform(-20, 20))
        d = np.array([np.cos(pitch) * np.sin(yaw), -np.cos(pitch) * np.cos(yaw), np.sin(pitch)])
        target = _empty(centre + M @ d * rng.uniform(0.3, 1.5))
        skin.mimetic.eyes.gaze_target = target                 # the update aims the eyes
        assert skin.mimetic.eyes.note == ""
        for r in ("EYE_L", "EYE_R"):
            assert _sight_error_deg(objs[r], target) < 0.5
        target.location = target.location + bpy.context.scene.cursor.location + type(target.location)((0.05, 0, 0))
        assert bpy.ops.mimetic.aim_eyes() == {'FINISHED'}
        for r in ("EYE_L", "EYE_R"):
            assert _sight_error_deg(objs[r], target) < 0.5


def test_a_target_behind_the_head_is_clamped_and_said(addon):
    skin = _small()
    objs = head_objects(skin)
    target = _empty((-0.2, 0.8, 0.0))                        # behind (+Y) and to the subject's right (-X)
    skin.mimetic.eyes.gaze_target = target
    assert "behind" in skin.mimetic.eyes.note
    for r in ("EYE_L", "EYE_R"):
        e = objs[r].rotation_euler
        assert np.degrees(e.z) == pytest.approx(-45.0, abs=1e-4) and np.isfinite(e.x)


def test_bad_targets_and_heads_without_eyes_are_refused(addon):
    skin = _small()
    part = head_objects(skin)["TEETH_UPPER"]
    # An Empty parented under the head is part of it: the eyes cannot look at their own head.
    inside = _empty((0, 0, 0), "inside")
    inside.parent = part
    before = [tuple(head_objects(skin)[r].rotation_euler) for r in ("EYE_L", "EYE_R")]
    skin.mimetic.eyes.gaze_target = inside
    assert "is part of head" in skin.mimetic.eyes.note
    with pytest.raises(MimeticError, match="is part of head"):
        eyes.gaze_target(skin)
    with pytest.raises(RuntimeError, match="is part of head"):       # the operator's error report, headless
        bpy.ops.mimetic.aim_eyes()
    assert [tuple(head_objects(skin)[r].rotation_euler) for r in ("EYE_L", "EYE_R")] == before
    # The head itself (Python bypasses the Empty-only poll of the panel's picker).
    skin.mimetic.eyes.gaze_target = skin
    assert skin.mimetic.eyes.note == (f"gaze target '{skin.name}' is part of head '{skin.name}': choose an Empty "
                                      f"outside the head")
    blind = _small("blind", eyes_too=False)
    blind.mimetic.eyes.gaze_target = _empty((0, -1, 0), "t2")
    assert "has no eyes" in blind.mimetic.eyes.note
    bpy.context.view_layer.objects.active = blind
    with pytest.raises(RuntimeError, match="has no eyes"):
        bpy.ops.mimetic.aim_eyes()
    with pytest.raises(RuntimeError, match="has no eyes"):
        bpy.ops.mimetic.add_gaze_target()


def test_add_gaze_target_puts_it_straight_ahead(addon):
    skin = _small()
    assert bpy.ops.mimetic.add_gaze_target() == {'FINISHED'}
    target = skin.mimetic.eyes.gaze_target
    assert target is not None and target.type == 'EMPTY'
    objs = head_objects(skin)
    # A target 1 m ahead of the eyes' midpoint: each eye converges on it by ~1.8° (half the 63 mm spacing).
    for r in ("EYE_L", "EYE_R"):
        assert _sight_error_deg(objs[r], target) < 0.5
        assert 1.0 < abs(np.degrees(objs[r].rotation_euler.z)) < 2.5


def _evaluated_value(mat, node):
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    return mat.evaluated_get(dg).node_tree.nodes[node].outputs[0].default_value


def test_teeth_and_tongue_brightness_follows_the_jaw(addon):
    skin = _small()
    done = eyes.ensure_shading(skin)
    assert {m.name.split("_")[-1] for m in done} == {"teeth", "tongue", "eye"}
    assert eyes.ensure_shading(skin) and len(done[0].node_tree.nodes) == len(eyes.ensure_shading(skin)[0]
                                                                             .node_tree.nodes)   # idempotent
    objs = head_objects(skin)
    jaw = objs["MANDIBLE"]
    for role in ("TEETH_LOWER", "TONGUE"):
        mat = objs[role].data.materials[0]
        ramp = mat.node_tree.nodes[eyes.BRIGHTNESS_NODE]
        assert ramp.inputs["To Min"].default_value == pytest.approx(MOUTH_DARK)
        assert ramp.inputs["From Max"].default_value == pytest.approx(MOUTH_OPEN_RAD)
        assert ramp.interpolation_type == 'SMOOTHSTEP'
        values = []
        for theta in (0.0, 0.05, 0.1, 0.3):
            jaw.rotation_euler.x = theta
            opening = _evaluated_value(mat, eyes.MOUTH_NODE)
            assert opening == pytest.approx(theta, abs=1e-6)
            values.append(float(mouth_brightness(opening)[0]))
        assert values[0] == pytest.approx(MOUTH_DARK) and values[-1] == 1.0 and np.all(np.diff(values) > 0)


def test_the_brightness_shows_in_a_render(addon, tmp_path):
    """Cycles, one emission-lit teeth material: the rendered teeth are darker with the mouth closed, by the factor."""
    skin = _small()
    eyes.ensure_shading(skin)
    objs = head_objects(skin)
    scene = bpy.context.scene
    for o in list(scene.objects):
        o.hide_render = o != objs["TEETH_LOWER"]
    mat = objs["TEETH_LOWER"].data.materials[0]
    bsdf = next(n for n in mat.node_tree.nodes if n.type == 'BSDF_PRINCIPLED')
    # Light the teeth by themselves: their base colour as emission, so the pixel is the colour times the factor.
    mat.node_tree.links.new(bsdf.inputs["Base Color"].links[0].from_socket, bsdf.inputs["Emission Color"])
    bsdf.inputs["Emission Strength"].default_value = 1.0
    bsdf.inputs["Base Color"].links[0].from_node.mute = False
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    bpy.context.view_layer.update()
    t = objs["TEETH_LOWER"]
    co = np.empty(3 * len(t.data.vertices), np.float32)
    t.data.vertices.foreach_get("co", co)
    M = np.array(t.matrix_world)
    teeth = M[:3, :3] @ co.reshape(-1, 3).mean(axis=0) + M[:3, 3]
    cam.location = teeth + np.array([0.0, -0.3, 0.0])
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
    cam.data.lens = 200
    scene.camera = cam
    scene.render.engine = 'CYCLES'
    scene.cycles.samples = 4
    scene.cycles.device = 'CPU'
    scene.render.resolution_x = scene.render.resolution_y = 32
    scene.render.image_settings.file_format = 'OPEN_EXR'
    scene.render.film_transparent = True
    scene.view_settings.view_transform = 'Standard'
    world = scene.world or bpy.data.worlds.new("w")
    scene.world = world

    def mean_red(theta):
        objs["MANDIBLE"].rotation_euler.x = theta
        path = str(tmp_path / f"teeth_{theta}.exr")
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(path)
        px = np.array(img.pixels[:]).reshape(-1, 4)
        bpy.data.images.remove(img)
        lit = px[px[:, 3] > 0.99]
        assert len(lit) > 20
        return float(np.median(lit[:, 0]))

    closed, wide = mean_red(0.0), mean_red(0.4)
    assert closed / wide == pytest.approx(MOUTH_DARK, rel=0.05)


def test_the_pupil_property_drives_the_eye_material(addon):
    skin = _small()
    skin.mimetic.eyes.pupil_mm = 6.0                          # the first change builds the nodes
    mat = head_objects(skin)["EYE_L"].data.materials[0]
    assert eyes.PUPIL_NODE in mat.node_tree.nodes
    assert _evaluated_value(mat, eyes.PUPIL_NODE) == pytest.approx(6.0)
    skin.mimetic.eyes.pupil_mm = 2.5
    assert _evaluated_value(mat, eyes.PUPIL_NODE) == pytest.approx(2.5)
    # It is an animatable channel of the head.
    assert skin.keyframe_insert("mimetic.eyes.pupil_mm", frame=1)


def test_the_lid_aperture_darkens_the_eyes(addon):
    # Paper §4.1: the lids' aperture also sets the eyes' brightness.
    skin = _small()
    skin.mimetic.eyes.aperture = 0.5                          # the first change builds the nodes
    for side in ("EYE_L", "EYE_R"):
        mat = head_objects(skin)[side].data.materials[0]
        ramp = mat.node_tree.nodes[eyes.EYE_BRIGHTNESS_NODE]
        assert ramp.interpolation_type == 'SMOOTHSTEP' and ramp.clamp
        assert ramp.inputs["To Min"].default_value == pytest.approx(EYE_DARK)
        assert ramp.inputs["From Max"].default_value == pytest.approx(1.0)
        assert _evaluated_value(mat, eyes.APERTURE_NODE) == pytest.approx(0.5)
        # The darkening multiplies what fed the Base Color before (the pupil-mapped iris image).
        base = next(n for n in mat.node_tree.nodes if n.type == 'BSDF_PRINCIPLED').inputs["Base Color"]
        assert base.links[0].from_node.operation == 'SCALE'
        assert eyes.PUPIL_NODE in mat.node_tree.nodes
    skin.mimetic.eyes.aperture = 0.0
    assert _evaluated_value(mat, eyes.APERTURE_NODE) == pytest.approx(0.0)
    # Smoothstep from EYE_DARK (shut) to 1 (open), 0.7 half open.
    assert eye_brightness([0.0, 0.5, 1.0]) == pytest.approx([EYE_DARK, EYE_DARK + (1 - EYE_DARK) * 0.5, 1.0])
    n = len(mat.node_tree.nodes)
    eyes.ensure_shading(skin)
    assert len(mat.node_tree.nodes) == n                      # idempotent
    assert skin.keyframe_insert("mimetic.eyes.aperture", frame=1)


# --- the speech bake and the Live Preview (the generic head, muscles built) ------------------------------------

def _track():
    from mimetic.core.speech.phones import PhoneTrack, Segment

    segs, t = [Segment(0.0, 0.2, "sil", "sil", 1)], 0.2
    for i, p in enumerate("hh ah l ow".split()):
        segs.append(Segment(t, t + 0.12, p, p, i + 2))
        t += 0.12
    segs.append(Segment(t, t + 0.2, "sil", "sil", 9))
    return PhoneTrack(segs, "<test>", "csv", t + 0.2)


def _evaluated_skin(skin):
    dg = bpy.context.evaluated_depsgraph_get()
    me = skin.evaluated_get(dg).data
    co = np.empty(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def test_the_bake_keys_the_eyes_and_the_lids_following_them(skin):
    from mimetic.addon import speech as asp
    from mimetic.core.anatomy.eyelids import build_eyelids

    scene = bpy.context.scene
    objs = head_objects(skin)
    centre = np.mean([np.array(objs[r].matrix_world.translation) for r in ("EYE_L", "EYE_R")], axis=0)
    # A target moving from 30° down to straight ahead over the line: the lids must follow it up.
    target = _empty(centre + np.array([0.05, -0.6, -0.35]))
    skin.mimetic.eyes.gaze_target = target
    skin.mimetic.eyes.saccades = False
    target.keyframe_insert("location", frame=1)
    target.location = centre + np.array([0.0, -0.6, 0.0])
    target.keyframe_insert("location", frame=20)
    plan = asp.plan_bake(skin, asp.SpeechInput(_track()), mode="exact", start_frame=1, seed=3, blink=False,
                         head_motion=True)
    assert plan.gaze is not None and plan.report["gaze"]["lid_keys"] == len(eyes.LID_KNOTS_DEG)
    assert plan.report["gaze"]["lid_blend_max_mm"] < 0.1
    asp.apply_bake(skin, plan)
    lids = build_eyelids(plan.head)
    worst_sight, worst_lid = 0.0, 0.0
    for i in range(0, plan.curves.frames, 3):
        scene.frame_set(1 + i)
        for r in ("EYE_L", "EYE_R"):
            worst_sight = max(worst_sight, _sight_error_deg(objs[r], target))
        pitch = [float(plan.gaze.eulers[s][i, 0]) * -1.0 for s in ("L", "R")]
        exact = lids.displace(plan.perf.positions[i], 0.0, 0.0, *pitch)
        worst_lid = max(worst_lid, float(np.abs(_evaluated_skin(skin) - exact).max()))
    assert worst_sight < 0.5                       # the eyes compensate the head motion and follow the moving target
    scene.frame_set(1 + 7)
    assert skin.mimetic.eyes.pupil_mm == pytest.approx(plan.gaze.pupil[7], abs=1e-5)
    assert abs(plan.gaze.pupil[7] - 3.5) < 0.2
    assert worst_lid < 2e-4                        # the lid keys play back the lids turned exactly, within 0.2 mm
    scene.frame_set(1)
    first = _evaluated_skin(skin)
    scene.frame_set(1 + plan.curves.frames - 1)
    last = _evaluated_skin(skin)
    top = lids.lids["L"].upper_margin[len(lids.lids["L"].upper_margin) // 2]
    # Looking down at first (lid lower), ahead at the end: the upper lid's middle rose by millimetres.
    assert (last[top, 2] - first[top, 2]) * 1e3 > 1.0
    # Re-baking replaces the eye tracks; removing the bake removes them.
    asp.remove_bake(skin)
    for r in ("EYE_L", "EYE_R"):
        ad = objs[r].animation_data
        assert ad is None or not [t for t in ad.nla_tracks if t.name == asp.TRACK]
    key = skin.data.shape_keys
    assert not [k for k in key.key_blocks if k.name.startswith(eyes.LID_KEY_PREFIX)]


def test_the_bake_keys_the_lid_aperture_of_its_blinks(skin):
    from mimetic.addon import speech as asp

    scene = bpy.context.scene
    # Seed 33 blinks at 0.23 s into this 1.08 s line (core.speech.noise.blink_times).
    plan = asp.plan_bake(skin, asp.SpeechInput(_track()), mode="compressed", keys=4, seed=33, blink=True,
                         head_motion=False)
    blink = plan.curves.blink
    assert blink.max() > 0.9
    asp.apply_bake(skin, plan)
    mat = head_objects(skin)["EYE_L"].data.materials[0]
    assert eyes.APERTURE_NODE in mat.node_tree.nodes
    for i in range(0, plan.curves.frames, 2):
        scene.frame_set(1 + i)
        assert skin.mimetic.eyes.aperture == pytest.approx(1.0 - blink[i], abs=1e-5)
    shut = int(np.argmax(blink))
    scene.frame_set(1 + shut)
    assert _evaluated_value(mat, eyes.APERTURE_NODE) == pytest.approx(1.0 - blink[shut], abs=1e-5)
    asp.remove_bake(skin)


def test_a_bake_without_gaze_target_computes_no_gaze(skin):
    from mimetic.addon import speech as asp

    plan = asp.plan_bake(skin, asp.SpeechInput(_track()), mode="compressed", keys=4, blink=False, head_motion=False)
    assert plan.gaze is None and "gaze" not in plan.report
    asp.apply_bake(skin, plan)
    objs = head_objects(skin)
    assert all(objs[r].animation_data is None for r in ("EYE_L", "EYE_R"))
    assert not [k for k in skin.data.shape_keys.key_blocks if k.name.startswith(eyes.LID_KEY_PREFIX)]


def test_the_live_preview_drives_the_eyes_and_puts_them_back(skin):
    from mimetic.addon import live

    objs = head_objects(skin)
    # Lazy: without a gaze target the preview builds no gaze rig (and no eyelids without blinks).
    idle = live.PreviewSession(skin).start()
    try:
        assert idle.applier.gaze is None and idle.worker.eyelids is None
    finally:
        idle.stop()
    centre = np.mean([np.array(objs[r].matrix_world.translation) for r in ("EYE_L", "EYE_R")], axis=0)
    target = _empty(centre + np.array([-0.2, -0.8, -0.3]))
    skin.mimetic.eyes.gaze_target = target
    skin.mimetic.eyes.saccades = False
    for r in ("EYE_L", "EYE_R"):
        objs[r].rotation_euler = (0.0, 0.0, 0.0)
    positions = None
    co = np.empty(3 * len(skin.data.vertices), np.float32)
    skin.data.attributes["position"].data.foreach_get("vector", co)
    before = co.copy()
    session = live.PreviewSession(skin, head_motion=True, seed=2).start()
    try:
        for _ in range(5):
            session.tick()
        # The artist moves the target while the preview runs: the eyes follow on the next frame.
        target.location = centre + np.array([0.25, -0.8, 0.1])
        bpy.context.view_layer.update()
        session.tick()
        for r in ("EYE_L", "EYE_R"):
            assert _sight_error_deg(objs[r], target) < 0.5
        positions = session.applier.buffer.copy()
    finally:
        session.stop()
    assert positions is not None
    for r in ("EYE_L", "EYE_R"):
        assert tuple(objs[r].rotation_euler) == (0.0, 0.0, 0.0)
    assert skin.mimetic.eyes.pupil_mm == pytest.approx(3.5)
    skin.data.attributes["position"].data.foreach_get("vector", co)
    assert np.array_equal(co, before)


def test_the_pupil_shows_its_size_in_a_render(addon, tmp_path):
    """Cycles, the eye seen from the front (orthographic), its texture as emission: the dark disc's diameter is the
    pupil's, within a pixel or two, whatever the size the texture was drawn with."""
    skin = _small()
    objs = head_objects(skin)
    eye = objs["EYE_L"]
    scene = bpy.context.scene
    for o in list(scene.objects):
        o.hide_render = o != eye
    skin.mimetic.eyes.pupil_mm = 3.5
    mat = eye.data.materials[0]
    tree = mat.node_tree
    bsdf = next(n for n in tree.nodes if n.type == 'BSDF_PRINCIPLED')
    image = next(n for n in tree.nodes if n.type == 'TEX_IMAGE')
    tree.links.new(image.outputs["Color"], bsdf.inputs["Emission Color"])
    bsdf.inputs["Emission Strength"].default_value = 1.0
    bsdf.inputs["Base Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    if bsdf.inputs["Base Color"].is_linked:
        tree.links.remove(bsdf.inputs["Base Color"].links[0])
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    bpy.context.view_layer.update()
    centre = np.array(eye.matrix_world.translation)
    cam.location = centre + np.array([0.0, -0.2, 0.0])
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
    cam.data.type = 'ORTHO'
    width_mm = 16.0
    cam.data.ortho_scale = width_mm / 1e3
    scene.camera = cam
    scene.render.engine = 'CYCLES'
    scene.cycles.samples = 4
    scene.render.resolution_x = scene.render.resolution_y = 160
    scene.render.image_settings.file_format = 'OPEN_EXR'
    scene.render.film_transparent = True
    scene.view_settings.view_transform = 'Standard'

    def pupil_diameter_mm(mm):
        skin.mimetic.eyes.pupil_mm = mm
        path = str(tmp_path / f"eye_{mm}.exr")
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(path)
        px = np.array(img.pixels[:]).reshape(160, 160, 4)
        bpy.data.images.remove(img)
        dark = (px[..., :3].mean(axis=2) < 0.03) & (px[..., 3] > 0.99)
        # The disc's area as an equivalent diameter, in mm of the image (16 mm across 160 px).
        return 2.0 * np.sqrt(dark.sum() / np.pi) * width_mm / 160

    sizes = {mm: pupil_diameter_mm(mm) for mm in (2.5, 3.5, 6.0)}
    scale = eye.matrix_world.to_scale()[0]
    print("pupil seen (mm):", sizes, "eye scale", scale)
    for mm, seen in sizes.items():
        assert seen == pytest.approx(mm * scale, abs=0.35), sizes


def test_the_eyes_panel_draws_its_properties_and_operators(addon):
    from types import SimpleNamespace

    from tests.blender.test_muscles_ui import Layout

    class Recorder(Layout):
        def prop(self, data, name, text="", slider=False, icon='NONE', toggle=False):
            super().prop(data, name, text, slider, icon)

        def column(self, align=False):
            return Recorder(self.calls)

        row = column

    skin = _small()
    skin.mimetic.eyes.note = "a note"
    calls = Recorder()
    ctx = SimpleNamespace(active_object=skin)
    assert bpy.types.MIMETIC_PT_eyes.poll(ctx)
    bpy.types.MIMETIC_PT_eyes.draw(SimpleNamespace(layout=calls), ctx)
    assert {"gaze_target", "saccades", "lids_follow", "saccade_seed", "pupil_mm"} <= {c[1] for c in calls.calls
                                                                                      if c[0] == "prop"}
    assert {("operator", "mimetic.aim_eyes"), ("operator", "mimetic.add_gaze_target"),
            ("label", "a note")} <= set(calls.calls)


def test_a_bake_for_a_head_without_eyes_says_so(addon):
    from mimetic.addon import speech as asp
    from mimetic.addon.scene import read_head
    from mimetic.core.speech import performance

    blind = _small("blind", eyes_too=False)
    blind.mimetic.eyes.gaze_target = _empty((0, -1, 0))
    curves = performance.speech_curves(_track(), performance.SpeechOptions(blink=False, head_motion=False))
    with pytest.raises(MimeticError, match="has no eyes"):
        asp.plan_gaze(blind, read_head(blind), curves, 1)
    blind.mimetic.eyes.gaze_target = None
    assert asp.plan_gaze(blind, read_head(blind), curves, 1) is None
