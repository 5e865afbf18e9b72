"""The Add Head operator, the operator base's clean cancel, the Add-menu entry and the sidebar panel."""

from types import SimpleNamespace

import pytest

import bpy

from mimetic.core.anatomy import generic_head
from mimetic.core.errors import MimeticError
from tests.blender.conftest import make_head

EXPECTED = {"skin": (None, "SKIN"), "cranium": ("skin", "CRANIUM"), "mandible": ("cranium", "MANDIBLE"),
            "teeth_upper": ("cranium", "TEETH_UPPER"), "teeth_lower": ("mandible", "TEETH_LOWER"),
            "tongue": ("mandible", "TONGUE"), "eye_L": ("cranium", "EYE_L"), "eye_R": ("cranium", "EYE_R")}


def counts():
    return {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "collections", "materials", "images")}


def test_add_head_builds_the_whole_head():
    bpy.context.scene.cursor.location = (0.5, 0.0, 1.2)
    assert bpy.ops.mimetic.add_head(resolution=1000, eye_colour="green") == {'FINISHED'}
    skin = bpy.context.view_layer.objects.active
    assert skin is not None and skin.mimetic.role == "SKIN" and skin.select_get()
    assert [o for o in bpy.context.view_layer.objects if o.select_get()] == [skin]
    name = skin.mimetic.head_name
    coll = bpy.data.collections[name]
    have = {o.name: (o.parent.name if o.parent else None, o.mimetic.role) for o in coll.objects}
    assert have == {f"{name}_{k}": (p and f"{name}_{p}", r) for k, (p, r) in EXPECTED.items()}
    assert skin.mimetic.eye_colour == "green"
    assert 800 <= len(skin.data.polygons) <= 1200, len(skin.data.polygons)
    assert tuple(skin.location) == pytest.approx((0.5, 0.0, 1.2))
    assert skin.vertex_groups.get("mimetic_jaw") is not None
    # Every part is a non-empty triangle mesh with a material.
    for obj in coll.objects:
        assert len(obj.data.polygons) > 0 and obj.data.materials[0] is not None, obj.name
        assert all(len(p.vertices) == 3 for p in obj.data.polygons), obj.name


def test_add_head_is_undoable_and_named_by_the_rules():
    cls = bpy.types.MIMETIC_OT_add_head
    assert cls.bl_idname == "mimetic.add_head" and cls.bl_label == "Add Mimetic Head"
    assert {'REGISTER', 'UNDO'} <= set(cls.bl_options)
    props = bpy.ops.mimetic.add_head.get_rna_type().properties
    assert props["resolution"].default == 3600
    assert set(props["eye_colour"].enum_items.keys()) == {"blue", "green", "brown"}


def test_builder_failure_cancels_with_a_report_and_leaves_the_scene_untouched(monkeypatch, capfd):
    def fails(**kwargs):
        raise MimeticError("generic head: target_faces must be between 500 and 200000, got 10")

    monkeypatch.setattr(generic_head, "build_generic_head", fails, raising=False)
    before = counts()
    # Operators called from Python raise RuntimeError after an ERROR report; the return value is CANCELLED.
    with pytest.raises(RuntimeError, match="target_faces must be between"):
        bpy.ops.mimetic.add_head(resolution=600)
    assert counts() == before
    # bpy.ops turns the ERROR report into that RuntimeError; the operator itself returned CANCELLED.
    cls, reports = bpy.types.MIMETIC_OT_add_head, []
    op = SimpleNamespace(resolution=600, eye_colour="brown", report=lambda kind, text: reports.append(kind))
    op.run = lambda context: cls.run(op, context)
    assert cls.execute(op, bpy.context) == {'CANCELLED'} and reports == [{'ERROR'}]
    assert counts() == before


def test_failure_while_writing_leaves_the_scene_untouched(monkeypatch):
    from mimetic.addon import scene as bscene

    head = make_head()
    monkeypatch.setattr(generic_head, "build_generic_head", lambda **kw: head, raising=False)

    def broken(*args, **kwargs):
        raise MimeticError("iris image could not be made")

    monkeypatch.setattr(bscene, "_new_image", broken)
    bpy.ops.mesh.primitive_cube_add()
    before = counts()
    with pytest.raises(RuntimeError, match="iris image"):
        bpy.ops.mimetic.add_head()
    assert counts() == before
    assert bpy.context.view_layer.objects.active.name == "Cube"


def test_the_base_returns_cancelled_on_mimetic_error():
    from mimetic.operators.base import MimeticOperator

    reports = []
    op = SimpleNamespace(run=lambda context: (_ for _ in ()).throw(MimeticError("object 'X' is not a head")),
                         report=lambda kind, text: reports.append((kind, text)))
    assert MimeticOperator.execute(op, bpy.context) == {'CANCELLED'}
    assert reports == [({'ERROR'}, "object 'X' is not a head")]
    op.run = lambda context: None
    assert MimeticOperator.execute(op, bpy.context) == {'FINISHED'}
    op.run = lambda context: (_ for _ in ()).throw(ValueError("a bug"))
    with pytest.raises(ValueError):         # bugs are not swallowed
        MimeticOperator.execute(op, bpy.context)


def test_add_mesh_menu_has_the_entry():
    from mimetic.ui.menus import draw_add_mesh

    assert draw_add_mesh in bpy.types.VIEW3D_MT_mesh_add._dyn_ui_initialize()
    layout = Recorder()
    draw_add_mesh(SimpleNamespace(layout=layout), bpy.context)
    assert layout.calls == [("operator", "mimetic.add_head")]


class Recorder:
    """Stands in for a UILayout (background mode has no UI to draw into): records what a draw function asks for."""

    def __init__(self):
        self.calls = []

    def label(self, text="", icon='NONE'):
        self.calls.append(("label", text))

    def operator(self, idname, text="", icon='NONE'):
        self.calls.append(("operator", idname))

    def column(self, align=False):
        return self

    def row(self, align=False):
        return self

    def box(self):
        return self


def draw_panel(active):
    layout = Recorder()
    bpy.types.MIMETIC_PT_head.draw(SimpleNamespace(layout=layout), SimpleNamespace(active_object=active))
    return layout.calls


def test_panel_offers_add_without_a_head_and_shows_the_active_head():
    assert ("operator", "mimetic.add_head") in draw_panel(None)
    from mimetic.addon.scene import write_head

    write_head(make_head(name="ada", eye_colour="brown"))
    tongue = bpy.data.objects["ada_tongue"]
    calls = draw_panel(tongue)                  # any part of a head makes it the active head
    text = [t for kind, t in calls if kind == "label"]
    assert ("operator", "mimetic.add_head") not in calls
    assert text[0] == "ada"
    skin = bpy.data.objects["ada_skin"]
    assert f"Skin: {len(skin.data.vertices)} vertices, {len(skin.data.polygons)} triangles" in text
    assert "Parts: 7 of 7" in text and "Eye colour: Brown" in text
    assert "Landmarks: 4 skin, " in " ".join(text)
    assert "Render meshes: none (the skin is shown)" in text and ("operator", "mimetic.bind_render_mesh") in calls
    bpy.data.objects.remove(bpy.data.objects["ada_eye_L"])
    text = [t for kind, t in draw_panel(skin) if kind == "label"]
    assert "Parts: 6 of 7" in text and "Missing: Left Eye" in text


def test_scan_panel_offers_the_scan_steps_on_a_plain_mesh():
    me = bpy.data.meshes.new("scan")
    me.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    obj = bpy.data.objects.new("scan", me)
    bpy.context.scene.collection.objects.link(obj)
    panel = bpy.types.MIMETIC_PT_scan
    assert panel.poll(SimpleNamespace(active_object=obj))
    layout = Recorder()
    panel.draw(SimpleNamespace(layout=layout), SimpleNamespace(active_object=obj))
    ops = [t for kind, t in layout.calls if kind == "operator"]
    assert ops == ["mimetic.clean_scan", "mimetic.decimate_scan", "mimetic.make_head_from_scan"]
    obj.mimetic.scan_report = ('{"steps": {"decimate": {"before": {"triangles": 9}, "after": {"triangles": 4}, '
                               '"seconds": 0.5, "max_error_mm": 0.8, "rms_error_mm": 0.2}}}')
    layout = Recorder()
    panel.draw(SimpleNamespace(layout=layout), SimpleNamespace(active_object=obj))
    labels = [t for kind, t in layout.calls if kind == "label"]
    assert "Decimate: 9 → 4 triangles, 0.50 s" in labels and any("0.80 mm max" in t for t in labels)
