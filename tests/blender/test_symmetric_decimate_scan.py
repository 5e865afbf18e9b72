"""Decimate Scan with Symmetric on: the cage's triangulation is its own mirror image (the mirrored faces carry the
twins of the left half's vertices), the report says so, and the scan is untouched."""

import json

import numpy as np

from tests.blender.test_scan_operators import _import_ply, _world


def test_decimate_scan_symmetric_mirrors_the_triangulation(addon, shared_data):
    bpy = addon
    lps = _import_ply(bpy, shared_data / "heads" / "leeperrysmith_mm.ply")
    before_v, before_f = _world(lps)
    assert bpy.ops.mimetic.decimate_scan(triangles=2000, max_error_mm=0.0, symmetric=True) == {'FINISHED'}
    cage = bpy.context.active_object
    assert cage is not lps
    after_v, after_f = _world(lps)
    assert np.array_equal(before_v, after_v) and np.array_equal(before_f, after_f)
    step = json.loads(cage.mimetic.scan_report)["steps"]["decimate"]
    cv, cf = _world(cage)
    assert len(cf) % 2 == 0 and abs(len(cf) - 2000) <= 2
    assert step["mirror_pairs"] * 2 + step["seam_vertices"] == len(cv)
    # The first half of the faces uses the seam and left vertices only; the second half are their mirror images,
    # each left vertex replaced by its twin (k_half + its rank) and each seam vertex kept.
    k = len(cv) - step["mirror_pairs"]
    t = len(cf) // 2
    assert cf[:t].max() < k
    seam = np.intersect1d(np.unique(cf[t:]), np.arange(k))
    assert len(seam) == step["seam_vertices"]
    twin = np.arange(len(cv))
    off = np.setdiff1d(np.arange(k), seam)
    twin[off] = k + np.arange(len(off))
    assert np.array_equal(np.sort(twin[cf[:t]], axis=1), np.sort(cf[t:], axis=1))
    # The seam lies on one plane, and the twins of far-off vertices are on the other side of it.
    c = cv[seam].mean(axis=0)
    normal = np.linalg.svd(cv[seam] - c)[2][-1]
    assert np.abs((cv[seam] - c) @ normal).max() < 1e-3 * np.ptp(cv, axis=0).max()
    side = (cv[off] - c) @ normal
    far = np.abs(side) > 0.05 * np.ptp(cv, axis=0).max()
    assert np.all(np.sign(side[far]) != np.sign((cv[k:][far] - c) @ normal))
