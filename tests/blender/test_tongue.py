"""The tongue in a speech bake (addon.tongue, issue 14 item 2): the bake keys one shape key per tongue parameter on
the tongue object, which rides on the keyed jaw; on Blender's evaluated meshes the tip touches the alveolar ridge at
/t/ and the dorsum the palate at /k/ (brute-force distances to the cranium's mesh); re-baking and removing the bake
replace and remove exactly those keys; a head without a tongue bakes without them."""

import numpy as np
import pytest

import bpy

from mimetic.addon import speech as asp
from mimetic.addon.scene import head_objects
from mimetic.core.anatomy.tongue_shapes import SHAPES
from tests.blender.test_speech import centre_frames, track_of
from tests.brute_force import point_triangle_distances

MM = 1e-3


def in_head_frame(obj, skin):
    """(n, 3) float64 of obj's evaluated mesh in the head frame (the skin object's local frame)."""
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    me = ev.data
    co = np.empty(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", co)
    M = np.array(skin.matrix_world.inverted() @ ev.matrix_world, float)
    return co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]


def test_a_bake_keys_the_tongue_and_its_tip_meets_the_ridge_at_t(skin, generic):
    objs = head_objects(skin)
    tongue, cranium = objs["TONGUE"], objs["CRANIUM"]
    plan = asp.plan_bake(skin, asp.SpeechInput(track_of("t aa k", step=0.15)), mode="compressed", keys=4,
                         blink=False, head_motion=False)
    report = asp.apply_bake(skin, plan)
    # One key per tongue parameter and per jaw compensation (core.anatomy.tongue_shapes.SHAPES).
    names = {f"{asp.KEY_PREFIX}tongue {p[len('tongue_'):]}" for p in SHAPES}
    assert {k.name for k in tongue.data.shape_keys.key_blocks} == names | {"Basis"}
    assert [t.name for t in tongue.data.shape_keys.animation_data.nla_tracks] == [asp.TRACK]
    assert not [w for w in report["warnings"] if "tongue" in w]
    rest = generic.parts["tongue"].vertices
    front = rest[:, 1] < rest[:, 1].min() + 8 * MM
    back = rest[:, 1] > rest[:, 1].min() + 15 * MM
    scene = bpy.context.scene

    def gap(frame, which):
        scene.frame_set(int(plan.start_frame + frame))
        v = in_head_frame(tongue, skin)[which]
        c = in_head_frame(cranium, skin)
        return point_triangle_distances(v, c, generic.parts["cranium"].faces).min()

    (t,), (k,) = centre_frames(plan, "t"), centre_frames(plan, "k")
    assert gap(t, front) <= 1.0 * MM                  # the tip on the ridge at the /t/ centre
    assert gap(k, back) <= 1.5 * MM                   # the dorsum at the palate at the /k/ centre
    assert gap(0, front) > 10 * MM and gap(0, back) > 6 * MM          # at rest, far from both
    # The report's tongue figures (core.speech.tongue_reach) are what Blender's evaluated keys show.
    tongue_report = report["mouth"]["tongue"]
    assert tongue_report["blade_to_palate_mm"][0]["value"] == pytest.approx(1e3 * gap(t, front), abs=0.02)
    assert tongue_report["dorsum_to_palate_mm"][0]["value"] == pytest.approx(1e3 * gap(k, back), abs=0.02)
    # The tongue also follows the keyed jaw: at the /aa/ centre it is lower than at rest.
    (a,) = centre_frames(plan, "aa")
    scene.frame_set(int(plan.start_frame + a))
    low = in_head_frame(tongue, skin)[:, 2].mean()
    scene.frame_set(int(plan.start_frame))
    assert low < in_head_frame(tongue, skin)[:, 2].mean() - 3 * MM
    # Re-baking replaces the keys; removing the bake removes them and the Basis it made.
    asp.bake_speech(skin, asp.SpeechInput(track_of("th iy")), mode="compressed", keys=4, blink=False,
                    head_motion=False)
    assert {kb.name for kb in tongue.data.shape_keys.key_blocks} == names | {"Basis"}
    assert asp.remove_bake(skin)
    assert tongue.data.shape_keys is None
    assert not [a for a in bpy.data.actions if "Tongue" in a.name]


def test_a_head_without_a_tongue_bakes_without_tongue_keys(generic, addon):
    from dataclasses import replace

    from mimetic.addon.scene import head_root_of, write_head

    parts = {k: v for k, v in generic.parts.items() if k != "tongue"}
    skin = head_root_of(write_head(replace(generic, parts=parts)))
    addon.context.view_layer.objects.active = skin
    skin.select_set(True)
    assert addon.ops.mimetic.build_muscles() == {'FINISHED'}
    assert "TONGUE" not in head_objects(skin)
    report = asp.bake_speech(skin, asp.SpeechInput(track_of("t aa")), mode="compressed", keys=4, blink=False,
                             head_motion=False)
    assert report["keys_written"] == 4 and not [w for w in report["warnings"] if "tongue" in w]
    assert not [a for a in bpy.data.actions if "Tongue" in a.name]
    assert asp.remove_bake(skin)


def front_view_hits(skin, frame, down_deg=0.0):
    """Role -> how many of a 1 mm grid of rays from the front (toward +Y, the face looks to -Y) over the mouth
    (x within 15 mm of the midline, z from 65 to 35 mm below the ear line) first hit an object of that role."""
    from mathutils import Vector

    parts = set(head_objects(skin).values())
    for obj in skin.children_recursive:
        # What a render shows: the head's parts, not the muscle displays (hidden in renders).
        obj.hide_viewport = obj not in parts
    bpy.context.scene.frame_set(frame)
    dg = bpy.context.evaluated_depsgraph_get()
    roles = {o.name: r for r, o in head_objects(skin).items()}
    counts = {}
    M = skin.matrix_world
    for x in np.arange(-0.015, 0.0151, 0.001):
        for z in np.arange(-0.065, -0.0349, 0.001):
            a = np.radians(down_deg)
            # Rays through the mouth's plane (y = -0.1 m) at (x, z), looking down by down_deg.
            direction = Vector((0.0, float(np.cos(a)), float(-np.sin(a))))
            origin = M @ (Vector((x, -0.1, z)) - 0.2 * direction)
            hit, *_, obj, _ = bpy.context.scene.ray_cast(dg, origin, M.to_3x3() @ direction)
            if hit:
                role = roles.get(obj.original.name if obj.original else obj.name, "OTHER")
                counts[role] = counts.get(role, 0) + 1
    return counts


def test_the_tongue_shows_through_the_open_mouth(skin):
    # Seen by someone facing the speaker at eye height 50 cm away: ~10 degrees above the mouth. Each ray stands for
    # 1 mm² of the mouth's plane.
    plan = asp.plan_bake(skin, asp.SpeechInput(track_of("th aa", step=0.2)), mode="compressed", keys=8,
                         blink=False, head_motion=False)
    asp.apply_bake(skin, plan)
    at = {p: front_view_hits(skin, int(plan.start_frame + centre_frames(plan, p)[0]), 10.0) for p in ("th", "aa")}
    rest = front_view_hits(skin, int(plan.start_frame), 10.0)
    # Measured: 34 mm² of tongue at /th/ (the tip between the teeth), 137 mm² at /aa/, 2 mm² at rest (the generic
    # lips are parted at rest, issue 14 item 1); straight from the front (0 degrees) 1, 0 and 0 mm².
    assert rest.get("TONGUE", 0) <= 5
    assert at["th"].get("TONGUE", 0) >= 20 and at["aa"].get("TONGUE", 0) >= 100
