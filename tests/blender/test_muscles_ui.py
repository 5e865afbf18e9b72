"""Muscles in Blender: Build Muscles, the muscle curves read back, the editor (control points, mirror, add and delete
fibres), the Muscles panel's pose sliders through the engine's static solve, and Reset Pose restoring the scan."""

import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

import bpy

from mimetic.addon import muscles as am
from mimetic.addon import pose, suspend
from mimetic.addon.scene import head_objects, read_head
from mimetic.core.anatomy.muscles import load_muscle_set
from mimetic.core.fitting.muscles import fit_to_head
from mimetic.core.geometry.ellipsoids import unit_sphere

F32 = 1e-6


def muscle(skin, name):
    return next(o for o in am.muscle_objects(skin) if o.mimetic.muscle.name == name)


def positions(obj):
    co = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.attributes["position"].data.foreach_get("vector", co)
    return co.reshape(-1, 3)


def landmark(skin, name):
    item = skin.mimetic.landmarks[name]
    return np.asarray(item.bary) @ positions(skin)[list(skin.data.polygons[item.face].vertices)].astype(float)


def activate(obj):
    bpy.context.view_layer.objects.active = obj


def snapshot(skin):
    """Every muscle's fibres and the connections, to show that a refused edit changed nothing."""
    return ({o.name: [f.copy() for f in am.fibres_of(o)] for o in am.muscle_objects(skin)},
            [(c.a, c.b, c.merge) for c in skin.mimetic.muscle_connections])


def same(a, b):
    return a[1] == b[1] and a[0].keys() == b[0].keys() and all(
        len(a[0][k]) == len(b[0][k]) and all(np.array_equal(x, y) for x, y in zip(a[0][k], b[0][k])) for k in a[0])


# --- Build Muscles ------------------------------------------------------------------------------------------------

def test_build_muscles_makes_one_curve_per_muscle_and_reads_back_the_fitted_set(skin, generic):
    data = load_muscle_set()
    objs = am.muscle_objects(skin)
    assert len(objs) == 12 and skin.mimetic.pose_error == ""
    assert [o.mimetic.muscle.name for o in objs] == [m.name for m in data.muscles]
    coll = skin.mimetic.muscles_collection
    assert coll is not None and coll.name.startswith("Muscles")
    assert coll.name in skin.users_collection[0].children
    for o, m in zip(objs, data.muscles):
        assert o.type == 'CURVE' and o.parent == skin and o.name in coll.objects, o.name
        assert len(o.data.splines) == len(m.fibres), m.name               # fibre counts of the data file
        assert [len(s.points) for s in o.data.splines] == [len(f) for f in m.fibres], m.name
        assert all(s.type == 'POLY' for s in o.data.splines)
        assert o.hide_render
    # The ellipsoids are there to see: one display mesh per muscle, a closed ellipsoid per fibre segment.
    displays = [o for o in skin.children if o.type == 'MESH' and o.mimetic.muscle.name]
    assert sorted(d.mimetic.muscle.name for d in displays) == sorted(m.name for m in data.muscles)
    segments = {m.name: sum(len(f) - 1 for f in m.fibres) for m in data.muscles}
    per = len(unit_sphere()[0])
    for d in displays:
        assert len(d.data.vertices) == segments[d.mimetic.muscle.name] * per

    fitted = fit_to_head(data, generic)
    back = am.read_muscles(skin)
    err = 0.0
    for m, b in zip(fitted.muscles, back.muscles):
        assert (b.name, b.kind, b.origin_bone, b.follows) == (m.name, m.kind, m.origin_bone, m.follows)
        for x, y in zip(m.fibres, b.fibres):
            err = max(err, np.abs(x - y).max())
        for field in ("width", "thickness", "depth", "max_contraction", "max_protrusion"):
            assert getattr(b, field) == pytest.approx(getattr(m, field), rel=F32), (m.name, field)
        if m.kind == "sphincter":
            assert np.abs(b.axis_origin - m.axis_origin).max() < F32
            assert np.abs(b.axis_direction - m.axis_direction).max() < F32
            assert b.protrusion_gradient == pytest.approx(m.protrusion_gradient, rel=F32)
    print(f"\nread-back max position error: {err:.1e} m")
    assert err < 1e-6
    assert back.connections == fitted.connections
    assert back.parameter_names() == fitted.parameter_names()


def test_rebuilding_replaces_only_the_muscles(skin):
    coll = skin.mimetic.muscles_collection
    mine = bpy.data.objects.new("my_note", None)
    coll.objects.link(mine)
    mine.parent = skin
    curves_before = len(bpy.data.curves)
    zyg = muscle(skin, "zygomaticus_major_L")
    zyg.data.splines[0].points[1].co = (0.0, 0.0, 0.0, 1.0)      # an edit the rebuild throws away
    activate(skin.children[0])                                     # any object of the head will do
    assert bpy.ops.mimetic.build_muscles() == {'FINISHED'}
    assert len(am.muscle_objects(skin)) == 12 and len(bpy.data.curves) == curves_before
    assert "my_note" in coll.objects and mine.parent == skin
    assert np.linalg.norm(am.fibres_of(muscle(skin, "zygomaticus_major_L"))[0][1]) > 0.05


def test_build_muscles_from_a_bad_file_reports_and_keeps_the_muscles(skin, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[muscle]]\nname = "x"\nkind = "ring"\n')
    before = snapshot(skin)
    with pytest.raises(RuntimeError, match="bad.toml: muscle 'x': field 'kind'"):
        bpy.ops.mimetic.build_muscles(filepath=str(bad))
    assert same(snapshot(skin), before)


def test_build_muscles_needs_a_head():
    bpy.ops.mesh.primitive_cube_add()
    with pytest.raises(RuntimeError, match="'Cube' is not part of a Mimetic head"):
        bpy.ops.mimetic.build_muscles()


# --- the editor ---------------------------------------------------------------------------------------------------

def test_moving_a_control_point_changes_the_read_back_set(skin):
    obj = muscle(skin, "levator_labii_superioris_R")
    before = am.read_muscles(skin)
    p = obj.data.splines[1].points[2]
    p.co = (p.co[0] + 0.002, p.co[1] - 0.001, p.co[2], 1.0)
    after = am.read_muscles(skin)
    k = [m.name for m in after.muscles].index("levator_labii_superioris_R")
    delta = after.muscles[k].fibres[1] - before.muscles[k].fibres[1]
    assert delta[2] == pytest.approx([0.002, -0.001, 0.0], abs=1e-7)
    delta[2] = 0
    assert np.abs(delta).max() == 0.0
    others = [(a, b) for a, b in zip(before.muscles, after.muscles) if a.name != "levator_labii_superioris_R"]
    assert all(np.array_equal(x, y) for a, b in others for x, y in zip(a.fibres, b.fibres))
    # The object's own transform counts too: moving the whole curve moves its fibres.
    obj.location.x += 0.001
    moved = am.read_muscles(skin).muscles[k].fibres[0]
    assert moved - after.muscles[k].fibres[0] == pytest.approx(np.tile([0.001, 0, 0], (len(moved), 1)), abs=1e-9)


def test_type_and_parameters_are_edited_on_the_property_group(skin):
    obj = muscle(skin, "buccinator_L")
    pg = obj.mimetic.muscle
    pg.width = 0.006
    pg.max_contraction = 0.4
    m = am.read_muscles(skin).by_name()["buccinator_L"]
    assert (m.width, m.max_contraction) == pytest.approx((0.006, 0.4), rel=F32)
    pg.kind = "sphincter"           # a sphincter needs an axis: it starts at the fibres' centre
    m = am.read_muscles(skin).by_name()["buccinator_L"]
    centre = np.mean([f.mean(axis=0) for f in m.fibres], axis=0)
    assert m.kind == "sphincter" and np.abs(m.axis_origin - centre).max() < F32
    assert "buccinator_L.protrusion" in am.read_muscles(skin).parameter_names()


def mirrored(skin, fibres):
    M = am.mirror_matrix(skin)
    return [f @ M[:3, :3].T + M[:3, 3] for f in fibres]


def test_mirror_makes_the_twin_the_exact_mirror(skin):
    left, right = muscle(skin, "zygomaticus_major_L"), muscle(skin, "zygomaticus_major_R")
    p = left.data.splines[0].points[1]
    p.co = (p.co[0] + 0.003, p.co[1], p.co[2] - 0.002, 1.0)
    left.mimetic.muscle.width = 0.0062
    activate(left)
    assert bpy.ops.mimetic.mirror_muscle() == {'FINISHED'}
    L, R = am.fibres_of(left), am.fibres_of(right)
    assert len(L) == len(R)
    err = max(np.abs(a - b).max() for a, b in zip(mirrored(skin, L), R))
    assert err < 1e-7, err                                           # float32 storage of the points
    assert right.mimetic.muscle.width == pytest.approx(0.0062)
    # And back the other way: an edit on the right reaches the left.
    q = right.data.splines[1].points[0]
    q.co = (q.co[0], q.co[1] + 0.001, q.co[2], 1.0)
    activate(right)
    assert bpy.ops.mimetic.mirror_muscle() == {'FINISHED'}
    err = max(np.abs(a - b).max() for a, b in zip(mirrored(skin, am.fibres_of(right)), am.fibres_of(left)))
    assert err < 1e-7, err
    # Connections follow: the twin's lip-corner link is the mirror of the source's (other corner of the lip).
    conns = {(c.a, c.b) for c in skin.mimetic.muscle_connections}
    assert ("zygomaticus_major_L:0:3", "orbicularis_oris_upper:0:6") in conns
    assert ("zygomaticus_major_R:0:3", "orbicularis_oris_upper:0:0") in conns
    am.read_muscles(skin)                                            # still a valid set


def test_mirror_refuses_an_unpaired_muscle(skin):
    activate(muscle(skin, "orbicularis_oris_upper"))
    with pytest.raises(RuntimeError, match="'orbicularis_oris_upper' has no left/right twin"):
        bpy.ops.mimetic.mirror_muscle()


def test_add_fibre_copies_the_nearest_fibre_beside_it_and_renumbers_connections(skin):
    obj = muscle(skin, "orbicularis_oris_upper")
    fibres = am.fibres_of(obj)
    bpy.context.scene.cursor.location = fibres[0][3]                 # the head is at the origin: world = head frame
    activate(obj)
    assert bpy.ops.mimetic.add_fibre(offset=0.0015) == {'FINISHED'}
    after = am.fibres_of(obj)
    assert len(after) == 4
    new = after[1]                                                   # inserted after the fibre it copies
    assert np.allclose(np.linalg.norm(new - fibres[0], axis=1), 0.0015, atol=1e-6)
    assert all(np.array_equal(a, b) for a, b in zip([after[0]] + after[2:], fibres))
    conns = {(c.a, c.b) for c in skin.mimetic.muscle_connections}
    # levator_labii_superioris_L was tied to fibre 1 of the upper lip, which is fibre 2 now.
    assert ("levator_labii_superioris_L:0:3", "orbicularis_oris_upper:2:4") in conns
    assert obj.data.splines.active == obj.data.splines[1]
    am.read_muscles(skin)


def test_delete_fibre_removes_the_active_spline_and_its_connections(skin):
    obj = muscle(skin, "orbicularis_oris_lower")
    fibres = am.fibres_of(obj)
    obj.data.splines.active = obj.data.splines[1]
    activate(obj)
    assert bpy.ops.mimetic.delete_fibre() == {'FINISHED'}
    after = am.fibres_of(obj)
    assert len(after) == 2 and np.array_equal(after[0], fibres[0]) and np.array_equal(after[1], fibres[2])
    ends = [e for c in skin.mimetic.muscle_connections for e in (c.a, c.b) if e.startswith("orbicularis_oris_lower")]
    assert ends and not any(e.split(":")[1] == "1" for e in ends)      # the depressor labii links went with it
    am.read_muscles(skin)


def test_deleting_the_last_fibre_is_refused_and_changes_nothing(skin):
    obj = muscle(skin, "buccinator_R")
    activate(obj)
    assert bpy.ops.mimetic.delete_fibre(fibre=0) == {'FINISHED'}
    before = snapshot(skin)
    with pytest.raises(RuntimeError, match="'buccinator_R' has only this fibre; a muscle keeps at least one"):
        bpy.ops.mimetic.delete_fibre()
    assert same(snapshot(skin), before)


def test_a_bad_edit_is_reported_naming_the_muscle(skin):
    obj = muscle(skin, "depressor_anguli_oris_L")
    pts = obj.data.splines[0].points
    pts[2].co = pts[1].co                                            # two coincident control points
    with pytest.raises(Exception, match="muscle 'depressor_anguli_oris_L'.*fibre 0 has two coincident control "
                                        "points \\(1 and 2\\)"):
        am.read_muscles(skin)
    activate(obj)
    with pytest.raises(RuntimeError, match="depressor_anguli_oris_L"):
        bpy.ops.mimetic.add_fibre()
    activate(skin)
    with pytest.raises(RuntimeError, match="depressor_anguli_oris_L.*coincident"):
        bpy.ops.mimetic.pose_head()
    # A live slider cannot report: the panel shows the error instead, and the scan is untouched.
    rest = positions(skin).copy()
    muscle(skin, "zygomaticus_major_L").mimetic.muscle.contraction = 0.5
    assert "depressor_anguli_oris_L" in skin.mimetic.pose_error
    assert np.array_equal(positions(skin), rest)


def test_operators_are_undoable_and_named_by_the_rules():
    for idname in ("build_muscles", "pose_head", "reset_pose", "mirror_muscle", "add_fibre", "delete_fibre"):
        cls = getattr(bpy.types, f"MIMETIC_OT_{idname}")
        assert cls.bl_idname == f"mimetic.{idname}"
        assert {'REGISTER', 'UNDO'} <= set(cls.bl_options), idname


# --- posing -------------------------------------------------------------------------------------------------------

def test_smile_on_the_panel_sliders_raises_the_lip_corners_and_reset_restores_the_scan(skin):
    rest = positions(skin).copy()
    before = {s: landmark(skin, f"lip_corner_{s}") for s in "LR"}
    t = time.perf_counter()
    muscle(skin, "zygomaticus_major_L").mimetic.muscle.contraction = 0.8    # Build Muscles built the engine
    first = time.perf_counter() - t
    t = time.perf_counter()
    muscle(skin, "zygomaticus_major_R").mimetic.muscle.contraction = 0.8
    update = time.perf_counter() - t
    print(f"\nslider updates (static solve and write): {first * 1000:.0f} ms, {update * 1000:.0f} ms")
    assert skin.mimetic.pose_error == ""
    assert pose.is_posed(skin)
    after = {s: landmark(skin, f"lip_corner_{s}") for s in "LR"}
    for s in "LR":
        rise = (after[s] - before[s])[2]
        print(f"lip corner {s}: up {rise * 1000:.2f} mm, out {abs(after[s][0]) * 1000 - abs(before[s][0]) * 1000:.2f} "
              f"mm")
        assert rise > 0.0005, (s, rise)
    # Only positions changed; the rest is kept bit for bit and read_head still gives the head at rest.
    assert np.array_equal(read_head(skin).skin.vertices.astype(np.float32), rest)
    activate(skin)
    assert bpy.ops.mimetic.reset_pose() == {'FINISHED'}
    assert np.array_equal(positions(skin), rest)
    assert not pose.is_posed(skin) and "mimetic_rest" not in skin.data.attributes
    assert all(o.mimetic.muscle.contraction == 0.0 for o in am.muscle_objects(skin))


def test_jaw_slider_opens_the_jaw_and_carries_teeth_and_tongue(skin):
    parts = head_objects(skin)
    rest = positions(skin).copy()
    chin = landmark(skin, "menton")
    skin.mimetic.jaw_rotation = math.radians(15)
    assert skin.mimetic.pose_error == ""
    jaw = parts["MANDIBLE"]
    assert jaw.rotation_euler.x == pytest.approx(math.radians(15))
    bpy.context.view_layer.update()
    for role in ("TEETH_LOWER", "TONGUE"):
        assert parts[role].parent == jaw or parts[role].parent.parent == jaw
    drop = chin[2] - landmark(skin, "menton")[2]
    print(f"\njaw 15 deg: menton down {drop * 1000:.1f} mm")
    assert drop > 0.005
    # The slide is along the skull's forward axis (-Y; the generic head's affine is the identity), as
    # core.anatomy.jaw's.
    before = np.array(jaw.matrix_world)
    opened = landmark(skin, "menton")
    skin.mimetic.jaw_translation = 0.003
    bpy.context.view_layer.update()
    assert np.array(jaw.matrix_world)[:3, 3] - before[:3, 3] == pytest.approx([0.0, -0.003, 0.0], abs=1e-7)
    forward = opened[1] - landmark(skin, "menton")[1]
    print(f"jaw 3 mm forward: menton forward {forward * 1000:.1f} mm")
    assert forward > 0.002                                           # the chin went forward with it
    with suspend.batch():
        skin.mimetic.jaw_translation = 0.0
    skin.mimetic.jaw_rotation = 0.0                                  # back to all zero: the rest, exactly
    assert np.array_equal(positions(skin), rest) and jaw.rotation_euler.x == 0.0
    assert tuple(jaw.location) == (0.0, 0.0, 0.0)


def test_the_lip_sliders_pose_the_contacts_and_reset_clears_them(skin):
    """The contacts are posed like muscles: the /u/ muscles alone leave a wide slit (the mouth's largest open part
    in the front view, core.speech.mouth), with Rounding on a round opening in the middle; On Teeth puts the lower
    lip on the incisal edges; Reset Pose sets them back to zero with the rest."""
    from mimetic.core.anatomy.expressions import by_name
    from mimetic.core.speech import mouth

    head = read_head(skin)
    u = {k: v for k, v in by_name()["u"].muscles.items() if k != "lip_round"}
    skin.mimetic.auto_pose = False
    pose.set_pose(skin, u, by_name()["u"].jaw_rotation)
    pose.apply_pose(skin)
    _, slit, _ = mouth.mouth_opening(head, positions(skin).reshape(-1, 3).astype(np.float64))
    assert pose.pose_of(skin)[0] == pytest.approx(u)                # float32 properties
    skin.mimetic.lip_round = 1.0
    assert pose.pose_of(skin)[0] == pytest.approx({**u, "lip_round": 1.0})
    pose.apply_pose(skin)
    _, rounded, height = mouth.mouth_opening(head, positions(skin).reshape(-1, 3).astype(np.float64))
    assert slit > 35e-3 and rounded < 20e-3 and height > 0.3 * rounded
    pose.set_pose(skin, {"lip_teeth": 1.0})
    assert skin.mimetic.lip_teeth == 1.0 and skin.mimetic.lip_round == 0.0
    pose.apply_pose(skin)
    assert mouth.lower_lip_to_upper_teeth(head, positions(skin).reshape(-1, 3).astype(np.float64)) < 1e-3
    activate(skin)
    assert bpy.ops.mimetic.reset_pose() == {'FINISHED'}
    assert (skin.mimetic.lip_seal, skin.mimetic.lip_round, skin.mimetic.lip_teeth) == (0.0, 0.0, 0.0)


def test_pose_button_with_auto_pose_off(skin):
    skin.mimetic.auto_pose = False
    obj = muscle(skin, "orbicularis_oris_upper")
    rest = positions(skin).copy()
    obj.mimetic.muscle.protrusion = 1.0
    assert np.array_equal(positions(skin), rest)                     # nothing until Pose
    activate(skin)
    assert bpy.ops.mimetic.pose_head() == {'FINISHED'}
    lip = skin.mimetic.landmarks["upper_lip"]
    moved = positions(skin) - rest
    assert np.abs(moved).max() > 0.001
    activate(obj)                                                    # any object of the head: reset finds the head
    assert bpy.ops.mimetic.reset_pose() == {'FINISHED'}
    assert np.array_equal(positions(skin), rest) and lip is not None


# --- the panels ---------------------------------------------------------------------------------------------------

ICONS = set(bpy.types.UILayout.bl_rna.functions["label"].parameters["icon"].enum_items.keys())


class Layout:
    """Stands in for a UILayout (background mode draws nothing): records props and operators."""

    def __init__(self, calls=None):
        self.calls = [] if calls is None else calls

    def label(self, text="", icon='NONE'):
        assert icon in ICONS, icon
        self.calls.append(("label", text))

    def operator(self, idname, text="", icon='NONE'):
        module, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, module), name), idname
        assert icon in ICONS, icon
        self.calls.append(("operator", idname))
        return SimpleNamespace()

    def prop(self, data, name, text="", slider=False, icon='NONE'):
        assert name in data.bl_rna.properties, f"{data} has no property '{name}'"    # a typo would break the UI
        self.calls.append(("prop", name, getattr(data, "name", "")))

    def column(self, align=False):
        return Layout(self.calls)

    row = column


def test_muscles_panel_has_a_slider_per_parameter(skin):
    calls = Layout()
    ctx = SimpleNamespace(active_object=muscle(skin, "buccinator_L"))
    assert bpy.types.MIMETIC_PT_muscles.poll(ctx)
    bpy.types.MIMETIC_PT_muscles.draw(SimpleNamespace(layout=calls), ctx)
    props = [c for c in calls.calls if c[0] == "prop"]
    contractions = {c[2] for c in props if c[1] == "contraction"}
    protrusions = {c[2] for c in props if c[1] == "protrusion"}
    assert contractions == {m.name for m in load_muscle_set().muscles}
    assert protrusions == {"orbicularis_oris_upper", "orbicularis_oris_lower"}
    assert {"jaw_rotation", "jaw_translation", "auto_pose", "lip_seal", "lip_round", "lip_teeth"} <= {
        c[1] for c in props}
    assert {("operator", "mimetic.pose_head"), ("operator", "mimetic.reset_pose")} <= set(calls.calls)

    editor = Layout()
    assert bpy.types.MIMETIC_PT_muscle_editor.poll(ctx)
    assert not bpy.types.MIMETIC_PT_muscle_editor.poll(SimpleNamespace(active_object=skin))
    bpy.types.MIMETIC_PT_muscle_editor.draw(SimpleNamespace(layout=editor), ctx)
    names = {c[1] for c in editor.calls if c[0] == "prop"}
    assert {"kind", "width", "thickness", "depth", "max_contraction", "origin_bone", "follows"} <= names
    assert {("operator", "mimetic.mirror_muscle"), ("operator", "mimetic.add_fibre"),
            ("operator", "mimetic.delete_fibre")} <= set(editor.calls)


def test_an_edit_in_edit_mode_is_what_posing_and_the_editor_use(skin):
    obj = muscle(skin, "zygomaticus_major_L")
    before = am.fibres_of(obj)
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    obj.select_set(True)
    activate(obj)
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        bpy.ops.curve.select_all(action='SELECT')
        bpy.ops.transform.translate(value=(0.0, 0.0, 0.002))         # the whole muscle 2 mm up, in the viewport way
        moved = am.fibres_of(obj)
        assert all(np.allclose(b - a, [0, 0, 0.002], atol=1e-7) for a, b in zip(before, moved))
        obj.data.splines.active = obj.data.splines[0]
        bpy.context.scene.cursor.location = moved[1][2]
        assert bpy.ops.mimetic.add_fibre() == {'FINISHED'}             # leaves edit mode, edits, enters it again
        assert obj.mode == 'EDIT' and len(am.fibres_of(obj)) == 3
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
    assert len(obj.data.splines) == 3 and np.allclose(am.fibres_of(obj)[0], moved[0])


def test_a_skin_with_shape_keys_is_not_posed_behind_them(skin):
    skin.shape_key_add(name="Basis")
    rest = positions(skin).copy()
    activate(skin)
    muscle(skin, "buccinator_L").mimetic.muscle.contraction = 0.5
    with pytest.raises(RuntimeError, match="shape keys"):
        bpy.ops.mimetic.pose_head()
    assert np.array_equal(positions(skin), rest) and not pose.is_posed(skin)
