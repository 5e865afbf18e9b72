"""core.geometry.cleanup: each repair step on small meshes whose right answer is known by construction, the chain's
report, and bad input."""

import numpy as np
import pytest
import trimesh

from mimetic.core.errors import MimeticError
from mimetic.core.geometry import cleanup
from mimetic.core.geometry.cleanup import clean_mesh, orient_faces, split_nonmanifold_vertices
from mimetic.core.geometry.geodesic import geodesic_sphere
from mimetic.core.geometry.mesh import edges_with_counts, manifold_problems


def _box(extents=(0.15, 0.23, 0.19)):
    b = trimesh.creation.box(extents=extents)
    return np.array(b.vertices, float), np.array(b.faces, np.int64)


def _volume(v, f):
    t = v[f]
    return float(np.einsum("ij,ij->", t[:, 0], np.cross(t[:, 1], t[:, 2])) / 6.0)


def _same_faces(a, b):
    """Faces equal up to a cyclic shift of each row (orientation kept), as sets."""
    def canon(f):
        r = np.argmin(f, axis=1)
        return {tuple(np.roll(row, -k)) for row, k in zip(f, r)}
    return canon(a) == canon(b)


def test_cube_with_a_duplicated_vertex_and_a_zero_area_face():
    v, f = _box()
    v = np.vstack([v, v[0], 0.5 * (v[0] + v[1])])          # 8: a copy of vertex 0; 9: on the edge 0-1
    f = f.copy()
    first = np.flatnonzero((f == 0).any(axis=1))[0]
    f[first][f[first] == 0] = 8                              # one face uses the copy
    f = np.vstack([f, [0, 1, 9]])                           # collinear: zero area, distinct indices
    v2, f2, r = clean_mesh(v, f)
    assert r["merged_vertices"] == 1 and r["degenerate_faces"] == 1 and r["unreferenced_vertices"] == 1
    assert (len(v2), len(f2)) == (8, 12) and manifold_problems(f2, len(v2)) == []
    assert _volume(v2, f2) == pytest.approx(0.15 * 0.23 * 0.19, rel=1e-12)
    assert [s["step"] for s in r["steps"]][:2] == ["merge duplicate vertices", "remove degenerate faces"]
    assert all(s["seconds"] >= 0 and "faces_before" in s and "vertices_after" in s for s in r["steps"])


def test_flipped_faces_are_turned_back_and_an_inside_out_mesh_outward():
    v, f = geodesic_sphere(6)
    f = f.astype(np.int64)
    rng = np.random.default_rng(1)
    bad = rng.choice(len(f), 25, replace=False)
    g = f.copy()
    g[bad] = g[bad, ::-1]
    fixed, info = orient_faces(v, g)
    assert info["flipped_faces"] == 25 and _same_faces(fixed, f)
    inside_out, info = orient_faces(v, f[:, ::-1])
    assert info["inverted_components"] == 1 and info["flipped_faces"] == len(f) and _same_faces(inside_out, f)
    _, _, r = clean_mesh(v * 0.1, g)
    assert r["flipped_faces"] == 25


def test_two_parts_keep_the_largest_and_report_the_other():
    v, f = _box()
    s, sf = _box((0.01, 0.01, 0.01))
    v2 = np.vstack([v, s + [0.3, 0, 0]])
    f2 = np.vstack([f, sf + 8])
    out_v, out_f, r = clean_mesh(v2, f2)
    assert r["components"] == 2 and r["removed_component_faces"] == [12]
    assert len(out_f) == 12 and np.ptp(out_v, axis=0) == pytest.approx([0.15, 0.23, 0.19])
    _, kept_f, r = clean_mesh(v2, f2, largest_component=False)
    assert len(kept_f) == 24 and r["components"] is None


def test_a_fin_on_an_edge_is_removed():
    v, f = _box()
    e = f[0, :2]
    fin_tip = v[e].mean(axis=0) + [0.0, 0.0, 0.3]
    v2 = np.vstack([v, fin_tip])
    f2 = np.vstack([f, [e[0], e[1], 8]])                    # a third face on the edge e
    assert edges_with_counts(f2)[1].max() == 3
    out_v, out_f, r = clean_mesh(v2, f2)
    assert r["nonmanifold_faces_removed"] == 1 and _same_faces(out_f, f)
    assert manifold_problems(out_f, len(out_v)) == []


def test_a_bow_tie_vertex_is_split():
    t = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    tf = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    v = np.vstack([t, -t[1:]])                               # a second tetrahedron through vertex 0, mirrored
    f = np.vstack([tf, np.where(tf == 0, 0, tf + 3)[:, ::-1]])
    assert any("bow-tie" in p for p in manifold_problems(f, len(v)))
    v2, f2, k = split_nonmanifold_vertices(v, f)
    assert k == 1 and len(v2) == 8 and manifold_problems(f2, len(v2)) == []
    assert np.array_equal(v2[7], v2[0])
    _, _, r = clean_mesh(v * 0.1, f, largest_component=False)
    assert r["split_vertices"] == 1


def test_bad_input_gives_one_clear_message(monkeypatch):
    v, f = _box()
    with pytest.raises(MimeticError, match="scan: the mesh has no vertices"):
        clean_mesh(np.zeros((0, 3)), np.zeros((0, 3), int), name="scan")
    with pytest.raises(MimeticError, match="the mesh has no triangles"):
        clean_mesh(v, np.zeros((0, 3), int))
    bad = v.copy()
    bad[3, 1] = np.nan
    with pytest.raises(MimeticError, match="1 vertices are not finite.*vertex 3"):
        clean_mesh(bad, f)
    with pytest.raises(MimeticError, match="refers to a vertex that does not exist"):
        clean_mesh(v, f + 1)
    with pytest.raises(MimeticError, match="every face is degenerate"):
        clean_mesh(v, np.array([[0, 0, 1], [2, 2, 2]]))
    monkeypatch.setattr(cleanup, "MAX_FACES", 10)
    with pytest.raises(MimeticError, match="12 triangles is more than clean-up handles"):
        clean_mesh(v, f)


def test_a_clean_scan_comes_through_unchanged(shared_data):
    from mimetic.core.io.scan import load_scan
    path = shared_data / "heads" / "leeperrysmith_mm.ply"
    if not path.is_file():
        pytest.skip(f"scan {path} is absent")
    mesh, _ = load_scan(path)
    v, f, r = clean_mesh(mesh.vertices, mesh.faces)
    assert r["flipped_faces"] == 0 and r["nonmanifold_faces_removed"] == 0 and r["split_vertices"] == 0
    assert r["holes_filled"] == 0 and np.array_equal(v, mesh.vertices) and np.array_equal(f, mesh.faces)
