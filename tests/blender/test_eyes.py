"""Eyes and mouth parts animated in Blender (addon.eyes): the eyes aim at an Empty within 0.5° (the eye object's
forward axis in the world against the direction to the Empty), bad targets and heads without eyes are refused with a
message, the teeth brightness follows the jaw through the material driver, the pupil through its own, the speech bake
keys the eyes and the lids following them, the Live Preview drives them and puts them back."""

import numpy as np
import pytest

import bpy

from mimetic.addon import eyes
from mimetic.addon.scene import head_objects, head_root_of, write_head
from mimetic.core.anatomy.shading import MOUTH_DARK, MOUTH_OPEN_RAD, mouth_brightness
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
