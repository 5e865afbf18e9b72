"""The scan steps as an artist meets them (issue 11): a scan imported through Blender's own importer, then Clean Up
Scan, Decimate Scan and Make Head from Scan on it — each on a copy, the original untouched, the figures checked
against brute force; bad input gives one clear error and leaves the scene as it was."""

import json

import numpy as np
import pytest

from tests.blender.conftest import icosphere
from tests.brute_force import point_triangle_distances
from tests.conftest import ROOT

LANDMARKS = ROOT / "tests" / "fixtures" / "landmarks"


def _world(obj):
    """(vertices (n, 3) world, faces (m, 3)) of a triangle mesh object."""
    me = obj.data
    co = np.empty(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", co)
    me.calc_loop_triangles()
    tri = np.empty(3 * len(me.loop_triangles), np.int32)
    me.loop_triangles.foreach_get("vertices", tri)
    W = np.array(obj.matrix_world)
    return co.reshape(-1, 3).astype(float) @ W[:3, :3].T + W[:3, 3], tri.reshape(-1, 3)


def _import_ply(bpy, path):
    bpy.ops.wm.ply_import(filepath=str(path))
    obj = bpy.context.active_object
    assert obj is not None and obj.type == 'MESH'
    return obj


@pytest.fixture
def lps(addon, shared_data):
    return _import_ply(addon, shared_data / "heads" / "leeperrysmith_mm.ply")


def test_decimate_scan_keeps_the_bound_and_the_original(addon, lps):
    bpy = addon
    before_v, before_f = _world(lps)
    names = {o.name for o in bpy.data.objects}
    assert bpy.ops.mimetic.decimate_scan(triangles=3000, max_error_mm=1.0) == {'FINISHED'}
    cage = bpy.context.active_object
    assert cage is not lps and cage.name not in names and cage.name.endswith("_cage")
    after_v, after_f = _world(lps)
    assert np.array_equal(before_v, after_v) and np.array_equal(before_f, after_f)     # the scan is untouched
    cv, cf = _world(cage)
    report = json.loads(cage.mimetic.scan_report)
    step = report["steps"]["decimate"]
    # Whichever comes first: the count, or the bound (then the count is not reached).
    assert len(cf) <= 3000 or step["stopped_by"] == "max_error"
    # The PLY is in mm and imported as Blender units: the cage sits on the scan in the same units.
    rng = np.random.default_rng(7)
    t = before_v[before_f[rng.choice(len(before_f), 3000, replace=False)]]
    r = rng.dirichlet(np.ones(3), len(t))
    samples = np.concatenate([np.einsum("ki,kij->kj", r, t), before_v[rng.choice(len(before_v), 1000)]])
    d = point_triangle_distances(samples, cv, cf)
    assert d.max() <= 1.0 + 1e-3, f"brute-force max error {d.max():.3f} mm over the 1.0 mm bound"
    assert step["max_error_mm"] <= 1.0 and step["triangles"] == len(cf)
    assert d.max() <= step["max_error_mm"] + 0.05          # the report's dense-sample figure bounds what we find
    assert report["normalise"]["units"] == "mm"


def test_clean_scan_fills_a_hole_and_merges_duplicates(addon):
    bpy = addon
    v, f = icosphere(4, radius=0.11)
    v = v * np.array([0.75, 0.9, 1.0])            # head-sized (0.22 m tall), metres
    keep = np.ones(len(f), bool)
    keep[np.argsort(-v[f].mean(axis=1)[:, 0])[:6]] = False      # a small hole at +X
    f = f[keep]
    extra = len(v)
    v = np.concatenate([v, v[f[:10, 0]]])                        # duplicates of ten corners, used by ten faces
    f = f.copy()
    f[:10, 0] = extra + np.arange(10)
    me = bpy.data.meshes.new("blob")
    me.from_pydata(v.tolist(), [], f.tolist())
    obj = bpy.data.objects.new("blob", me)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.mimetic.clean_scan(units="m") == {'FINISHED'}
    clean = bpy.context.active_object
    assert clean.name == "blob_clean" and len(obj.data.vertices) == len(v)
    cv, cf = _world(clean)
    from mimetic.core.geometry.mesh import edges_with_counts

    _, counts = edges_with_counts(cf)
    assert (counts == 2).all(), "the hole is filled and every edge has two faces"
    report = json.loads(clean.mimetic.scan_report)["steps"]["clean"]
    assert report["after"]["vertices"] < report["before"]["vertices"] + 10


def test_make_head_from_scan_on_an_imported_scan(addon, lps):
    bpy = addon
    before_v, _ = _world(lps)
    assert bpy.ops.mimetic.make_head_from_scan(landmarks_path=str(LANDMARKS / "leeperrysmith_mm.json"),
                                               triangles=3500) == {'FINISHED'}
    skin = bpy.context.active_object
    report = json.loads(skin.mimetic.scan_report)
    assert skin.mimetic.role == "SKIN"
    assert len(skin.data.polygons) <= 3500 or report["steps"]["decimate"]["stopped_by"] == "max_error"
    from mimetic.addon.scene import head_objects, read_head

    objects = head_objects(skin)
    assert {"CRANIUM", "MANDIBLE", "EYE_L", "EYE_R"} <= set(objects)
    head = read_head(skin)
    assert head.skin.vertices.shape[0] == len(skin.data.vertices)
    render = [o for o in skin.children if o.type == 'MESH' and o.mimetic.role == "NONE"
              and len(o.data.vertices) > len(skin.data.vertices)]
    assert render, "the dense scan is the head's render mesh"
    after_v, _ = _world(lps)
    assert np.array_equal(before_v, after_v) and lps.hide_get()
    assert report["fit"]["rms_mm"] < 10.0 and report["steps"]["decimate"]["max_error_mm"] <= 1.0


@pytest.mark.parametrize("what", ["cube", "plane", "empty mesh"])
def test_bad_scans_give_one_clear_error_and_change_nothing(addon, what):
    bpy = addon
    if what == "cube":
        bpy.ops.mesh.primitive_cube_add(size=0.2)
    elif what == "plane":
        bpy.ops.mesh.primitive_plane_add(size=0.3)
    else:
        me = bpy.data.meshes.new("nothing")
        obj = bpy.data.objects.new("nothing", me)
        bpy.context.scene.collection.objects.link(obj)
        bpy.context.view_layer.objects.active = obj
    obj = bpy.context.active_object
    objects = {o.name for o in bpy.data.objects}
    meshes = len(bpy.data.meshes)
    # No head can be made of these: one message naming the object, and nothing written.
    with pytest.raises(RuntimeError) as e:
        bpy.ops.mimetic.make_head_from_scan()
    assert obj.name in str(e.value) and "Traceback" not in str(e.value), str(e.value)
    assert {o.name for o in bpy.data.objects} == objects and len(bpy.data.meshes) == meshes
    # Decimating needs no head: a cube or a plane already below the count comes back whole; nothing comes of nothing.
    if what == "empty mesh":
        with pytest.raises(RuntimeError) as e:
            bpy.ops.mimetic.decimate_scan(triangles=100)
        assert obj.name in str(e.value) and "Traceback" not in str(e.value)
    else:
        assert bpy.ops.mimetic.decimate_scan(triangles=100, units="m") == {'FINISHED'}
        out = bpy.context.active_object
        assert out is not obj and len(out.data.polygons) == len(obj.data.polygons) * (2 if what == "cube" else 2)


def test_scan_operators_need_a_mesh(addon):
    bpy = addon
    bpy.ops.object.empty_add()
    assert not bpy.ops.mimetic.decimate_scan.poll()
    assert not bpy.ops.mimetic.make_head_from_scan.poll()


def test_bind_and_unbind_render_mesh_operators(addon):
    bpy = addon
    from mimetic.addon.cage import CAGE_PROPERTY, render_meshes
    from mimetic.addon.scene import head_root_of, write_head
    from tests.blender.conftest import make_head

    skin = head_root_of(write_head(make_head()))
    v, f = icosphere(4, radius=1.0)
    sv = np.array([tuple(x.co) for x in skin.data.vertices])
    centre, radii = sv.mean(axis=0), 0.5 * np.ptp(sv, axis=0)
    me = bpy.data.meshes.new("sculpt")
    me.from_pydata((v * radii * 1.001 + centre).tolist(), [], f.tolist())
    dense = bpy.data.objects.new("sculpt", me)
    bpy.context.scene.collection.objects.link(dense)
    before = np.array([tuple(x.co) for x in me.vertices])
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    skin.select_set(True)
    dense.select_set(True)
    bpy.context.view_layer.objects.active = dense
    assert bpy.ops.mimetic.bind_render_mesh() == {'FINISHED'}
    assert dense.get(CAGE_PROPERTY) == skin and render_meshes(skin) == [dense]
    assert bpy.ops.mimetic.unbind_render_mesh() == {'FINISHED'}
    assert dense.get(CAGE_PROPERTY) is None and not render_meshes(skin)
    after = np.array([tuple(x.co) for x in me.vertices])
    assert np.allclose(before, after, atol=1e-7)
    # Only the active mesh selected: no head to bind to, a clear error.
    skin.select_set(False)
    dense.select_set(True)
    other = bpy.data.objects.new("other", bpy.data.meshes.new("other"))
    bpy.context.scene.collection.objects.link(other)
    other.select_set(True)
    with pytest.raises(RuntimeError, match="select exactly one Mimetic head"):
        bpy.ops.mimetic.bind_render_mesh()


def test_the_artists_lip_line_curve_is_read_in_world_space(addon):
    bpy = addon
    from mimetic.addon.scan import lip_line_curve

    scan = bpy.data.objects.new("scan", bpy.data.meshes.new("scan"))
    bpy.context.scene.collection.objects.link(scan)
    assert lip_line_curve(scan) is None
    cu = bpy.data.curves.new("lip_line", 'CURVE')
    spline = cu.splines.new('POLY')
    spline.points.add(2)
    pts = np.array([[-0.02, -0.09, 0.0], [0.0, -0.095, 0.001], [0.02, -0.09, 0.0]])
    for p, q in zip(spline.points, pts):
        p.co = (*q, 1.0)
    line = bpy.data.objects.new("lip_line.001", cu)
    bpy.context.scene.collection.objects.link(line)
    line.parent = scan
    line.location = (0.0, 0.0, 0.5)
    bpy.context.view_layer.update()
    assert np.allclose(lip_line_curve(scan), pts + [0.0, 0.0, 0.5], atol=1e-7)
