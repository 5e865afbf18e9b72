"""The head unwrap (core.geometry.uv_layout): LSCM against analytic cases, and whole layouts on the generic head and a
real scan checked by an independent brute-force raster (no texel covered twice), seam placement against the face
landmarks, texel density and distortion."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.geometry import uv_layout as unwrap_module
from mimetic.core.geometry.geodesic import geodesic_sphere
from mimetic.core.geometry.uv_layout import unwrap

LPS = "leeperrysmith_mm"


def grid(nx, ny, jitter=0.0, seed=0):
    """A (nx+1) x (ny+1) vertex grid on the unit square, triangulated counter-clockwise; (n, 2), (m, 3)."""
    x, y = np.meshgrid(np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1), indexing="ij")
    P = np.stack([x.ravel(), y.ravel()], axis=1)
    if jitter:
        inner = (P > 0).all(axis=1) & (P < 1).all(axis=1)
        P[inner] += np.random.default_rng(seed).uniform(-jitter, jitter, (int(inner.sum()), 2)) / max(nx, ny)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return P, F


def corner_angles(T):
    """(k, 3) corner angles, radians, of triangles (k, 3, d): an independent law-of-cosines computation."""
    la = np.linalg.norm(T[:, 1] - T[:, 2], axis=1)
    lb = np.linalg.norm(T[:, 2] - T[:, 0], axis=1)
    lc = np.linalg.norm(T[:, 0] - T[:, 1], axis=1)
    A = np.arccos(np.clip((lb**2 + lc**2 - la**2) / (2 * lb * lc), -1, 1))
    B = np.arccos(np.clip((la**2 + lc**2 - lb**2) / (2 * la * lc), -1, 1))
    return np.stack([A, B, np.pi - A - B], axis=1)


def signed_areas(uv):
    return 0.5 * ((uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1])
                  - (uv[:, 2, 0] - uv[:, 0, 0]) * (uv[:, 1, 1] - uv[:, 0, 1]))


def rasterise(uv, resolution, chart=None):
    """Brute force: every UV triangle rasterised (texel centres strictly inside) into resolution² images: how many
    triangles cover each texel, and the chart of the last one (-1 where none)."""
    count = np.zeros((resolution, resolution), np.int32)
    label = np.full((resolution, resolution), -1, np.int64)
    chart = np.zeros(len(uv), np.int64) if chart is None else chart
    for tri, c in zip(uv * resolution, chart):
        lo = np.maximum(np.floor(tri.min(axis=0) - 0.5).astype(int), 0)
        hi = np.minimum(np.ceil(tri.max(axis=0) - 0.5).astype(int), resolution - 1)
        if (hi < lo).any():
            continue
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1) + 0.5, np.arange(lo[1], hi[1] + 1) + 0.5, indexing="ij")
        s = np.sign((tri[1, 0] - tri[0, 0]) * (tri[2, 1] - tri[0, 1])
                    - (tri[2, 0] - tri[0, 0]) * (tri[1, 1] - tri[0, 1]))
        inside = np.ones(xs.shape, bool)
        for k in range(3):
            a, b = tri[k], tri[(k + 1) % 3]
            inside &= s * ((b[0] - a[0]) * (ys - a[1]) - (b[1] - a[1]) * (xs - a[0])) > 0
        count[ys[inside].astype(int), xs[inside].astype(int)] += 1
        label[ys[inside].astype(int), xs[inside].astype(int)] = c
    return count, label


def texels_covered_twice(uv, resolution):
    return int((rasterise(uv, resolution)[0] > 1).sum())


def charts_closer_than(uv, chart, resolution, texels):
    """Texel pairs within `texels` (Chebyshev) of each other that belong to two different charts."""
    _, label = rasterise(uv, resolution, chart)
    padded = np.pad(label, texels, constant_values=-1)
    bad = 0
    for dx in range(-texels, texels + 1):
        for dy in range(-texels, texels + 1):
            other = padded[texels + dy:texels + dy + resolution, texels + dx:texels + dx + resolution]
            bad += int(((label >= 0) & (other >= 0) & (label != other)).sum())
    return bad


def seam_edges(faces, chart):
    """(k, 2) vertex pairs of the edges whose two faces lie in different charts."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    c = np.tile(chart, 3)
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, c = key[order], c[order]
    same_edge = (key[1:] == key[:-1]).all(axis=1)
    differ = same_edge & (c[1:] != c[:-1])
    return key[1:][differ]


def check_layout(V, F, layout, resolution):
    """What every layout must satisfy, measured independently of the module."""
    uv = layout.uv
    assert uv.shape == (len(F), 3, 2) and layout.chart.shape == (len(F),)
    assert np.isfinite(uv).all()
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    area3 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    real = area3 > 1e-8 * np.median(area3)
    assert (signed_areas(uv)[real] > 0).all(), "a triangle is flipped in UV"
    assert texels_covered_twice(uv, resolution) == 0
    assert layout.report["flipped_faces"] == 0 and layout.report["overlapping_texels"] == 0


# ----------------------------------------------------------------------------------------------- LSCM itself

def lscm_one_chart(V, F):
    F = np.asarray(F, np.int64)
    return unwrap_module._lscm(V, F, np.zeros(len(F), np.int64), np.arange(len(F)))


def similarity_residual(uv, P):
    """Relative residual of the best complex similarity z -> a z + b from P (n, 2) to uv (n, 2)."""
    z = P[:, 0] + 1j * P[:, 1]
    w = uv[:, 0] + 1j * uv[:, 1]
    A = np.stack([z, np.ones_like(z)], axis=1)
    coef = np.linalg.lstsq(A, w, rcond=None)[0]
    return float(np.linalg.norm(A @ coef - w) / np.linalg.norm(w - w.mean()))


def test_lscm_reproduces_a_planar_mesh_up_to_a_similarity():
    P, F = grid(12, 9, jitter=0.3, seed=3)
    assert (signed_areas(P[F]) > 0).all()
    # The plane tilted and moved in 3-D.
    R = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    V = np.c_[P * [0.2, 0.1], np.zeros(len(P))] @ R.T + [0.3, -0.2, 0.5]
    uv = lscm_one_chart(V, F)
    assert np.abs(corner_angles(uv) - corner_angles(V[F])).max() < 1e-6
    assert similarity_residual(uv.reshape(-1, 2), (P * [0.2, 0.1])[F].reshape(-1, 2)) < 1e-6
    assert (signed_areas(uv) > 0).all()


def test_lscm_unrolls_a_developable_cylinder_patch():
    # Vertices on a cylinder along rulings: every quad of the strip is a planar rectangle, so the mesh unrolls
    # isometrically and LSCM's optimum keeps every angle.
    theta = np.linspace(-1.1, 1.1, 23)
    z = np.linspace(0, 0.15, 11)
    t, zz = np.meshgrid(theta, z, indexing="ij")
    r = 0.08
    V = np.stack([r * np.sin(t.ravel()), -r * np.cos(t.ravel()), zz.ravel()], axis=1)
    _, F = grid(len(theta) - 1, len(z) - 1)
    uv = lscm_one_chart(V, F)
    # Seen from outside (-Y side) the grid's u runs along +X, v along +Z: counter-clockwise as built.
    assert (signed_areas(uv) > 0).all()
    assert np.abs(corner_angles(uv) - corner_angles(V[F])).max() < 1e-6
    # An isometry up to scale: every edge keeps its length ratio.
    e = np.concatenate([[0, 1], [1, 2], [2, 0]])
    ratio = (np.linalg.norm(uv[:, e[1::2]] - uv[:, e[0::2]], axis=2)
             / np.linalg.norm(V[F][:, e[1::2]] - V[F][:, e[0::2]], axis=2))
    assert ratio.std() / ratio.mean() < 1e-6


def hemisphere(frequency=8):
    V, F = geodesic_sphere(frequency)
    keep = V[F].mean(axis=1)[:, 1] < 0.05       # the half toward the front, slightly past the equator
    F = F[keep]
    used = np.unique(F)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    return V[used] * 0.1, remap[F]


def test_lscm_flattens_a_hemisphere_with_small_angle_distortion_and_no_flip():
    V, F = hemisphere()
    uv = lscm_one_chart(V, F)
    assert (signed_areas(uv) > 0).all()
    err = np.degrees(np.abs(corner_angles(uv) - corner_angles(V[F])))
    assert np.median(err) < 3.0
    assert np.percentile(err, 95) < 10.0


# --------------------------------------------------------------------------------------------- whole layouts

def test_a_tilted_plane_is_one_chart_that_keeps_its_shape():
    P, F = grid(10, 10, jitter=0.3)
    V = np.c_[P * 0.1, np.zeros(len(P))]
    layout = unwrap(V, F, resolution=256)
    check_layout(V, F, layout, 256)
    assert layout.report["charts"] == 1
    assert np.abs(corner_angles(layout.uv) - corner_angles(V[F])).max() < 1e-6
    # Packing fills one side of the square: the square plate reaches (near) the full width.
    assert np.ptp(layout.uv[..., 0]) > 0.9 or np.ptp(layout.uv[..., 1]) > 0.9


def test_a_hemisphere_layout_is_valid():
    V, F = hemisphere()
    layout = unwrap(V, F, resolution=512)
    check_layout(V, F, layout, 512)
    assert layout.report["angle_distortion"]["median_deg"] < 3.0


@pytest.mark.parametrize("shape", ["cube", "sphere"])
def test_closed_non_head_shapes_get_valid_layouts(shape):
    if shape == "sphere":
        V, F = geodesic_sphere(6)
        V = V * 0.1
    else:
        P, G = grid(4, 4)
        faces, verts = [], []
        # Six 4x4-gridded sides of a 0.1 m cube, each outward and counter-clockwise, then merged.
        for axis in range(3):
            for sign in (-1, 1):
                Q = np.zeros((len(P), 3))
                a1, a2 = (axis + 1) % 3, (axis + 2) % 3
                Q[:, axis] = sign * 0.5
                Q[:, a1] = P[:, 0] - 0.5
                Q[:, a2] = P[:, 1] - 0.5
                g = G if sign > 0 else G[:, ::-1]
                faces.append(g + len(np.concatenate(verts)) if verts else g)
                verts.append(Q * 0.1)
        V = np.concatenate(verts)
        F = np.concatenate(faces)
        key = np.round(V * 1e6).astype(np.int64)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        V, F = V[first], inverse.ravel()[F]
    layout = unwrap(V, F, resolution=512)
    check_layout(V, F, layout, 512)
    assert 2 <= layout.report["charts"] <= 12
    if shape == "cube":
        # Each side is flat and its own chart: angles exact.
        assert layout.report["angle_distortion"]["p95_deg"] < 1e-6


def tube(segments=24, rings=6, radius=0.05, length=0.1):
    """An open cylinder along Z (two boundary loops), faces counter-clockwise from outside."""
    t = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    z = np.linspace(0, length, rings + 1)
    V = np.array([[radius * np.cos(a), radius * np.sin(a), h] for h in z for a in t])
    F = []
    for r in range(rings):
        for k in range(segments):
            a, b = r * segments + k, r * segments + (k + 1) % segments
            F += [[a, b, b + segments], [a, b + segments, a + segments]]
    return V, np.array(F)


def test_only_disks_are_flattened_and_the_rest_is_cut():
    P, F = grid(6, 6)
    V = np.c_[P * 0.1, np.zeros(len(P))]
    assert unwrap_module._is_disk(V, F)
    # A disk with one small hole (the centre quad's two triangles removed) is fine; a tube or a sphere is not.
    centre = np.flatnonzero(np.all(np.abs(V[F].mean(axis=1)[:, :2] - 0.05) < 0.012, axis=1))
    assert len(centre) >= 2 and unwrap_module._is_disk(V, np.delete(F, centre, axis=0))
    Vt, Ft = tube()
    assert not unwrap_module._is_disk(Vt, Ft)
    Vs, Fs = geodesic_sphere(3)
    assert not unwrap_module._is_disk(Vs, Fs)
    # Forced into one chart, the tube and the sphere are cut until every piece is a disk, then laid out cleanly.
    for Vx, Fx in ((Vt, Ft), (Vs * 0.1, Fs)):
        Fx = np.asarray(Fx, np.int64)
        area = 0.5 * np.linalg.norm(np.cross(Vx[Fx[:, 1]] - Vx[Fx[:, 0]], Vx[Fx[:, 2]] - Vx[Fx[:, 0]]), axis=1)
        adj = unwrap_module._adjacency(Fx)
        uv, chart, _, overlap = unwrap_module._flatten_and_pack(
            Vx, Fx, adj, area, np.zeros(len(Fx), np.int64), np.zeros(len(Fx), bool), 512, 4.0, 1.0,
            np.array([0.0, 0.0, 1.0]))
        assert chart.max() >= 1 and overlap == 0
        assert (signed_areas(uv) > 0).all() and texels_covered_twice(uv, 512) == 0
        for c in range(chart.max() + 1):
            assert unwrap_module._is_disk(Vx, Fx[chart == c])


def test_separate_components_and_flipped_faces():
    V1, F1 = geodesic_sphere(4)
    V2, F2 = tube()
    V = np.vstack([V1 * 0.05, V2 + [0.3, 0, 0]])
    F = np.vstack([F1, F2 + len(V1)])
    F[5] = F[5, ::-1]           # one face wound the wrong way: its edges are seams, its UV its own
    layout = unwrap(V, F, resolution=1024)
    check_layout(V, F, layout, 1024)
    assert len(set(layout.chart[:len(F1)]) & set(layout.chart[len(F1):])) == 0
    assert np.sum(layout.chart == layout.chart[5]) == 1


def test_degenerate_inputs_get_a_layout_or_a_clear_error():
    empty = unwrap(np.zeros((0, 3)), np.zeros((0, 3), int))
    assert empty.uv.shape == (0, 3, 2) and empty.report["charts"] == 0
    V1, F1 = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0, 0.01]], float), np.array([[0, 1, 2]])
    one = unwrap(V1, F1, resolution=64)
    check_layout(V1, F1, one, 64)
    assert one.report["charts"] == 1
    # Zero-area faces (a repeated vertex, three collinear points) among good ones: tiny valid UVs, never NaN.
    P, F = grid(4, 4)
    V = np.c_[P * 0.1, np.zeros(len(P))]
    V = np.vstack([V, [[0.2, 0, 0], [0.3, 0, 0], [0.4, 0, 0]]])
    F = np.vstack([F, [[0, 0, 1], [len(V) - 3, len(V) - 2, len(V) - 1]]])
    layout = unwrap(V, F, resolution=256)
    assert np.isfinite(layout.uv).all() and layout.report["degenerate_faces"] == 2
    assert (signed_areas(layout.uv[-2:]) > 0).all()
    assert layout.uv.min() >= 0 and layout.uv.max() <= 1
    with pytest.raises(MimeticError, match="NaN"):
        unwrap(np.array([[0, 0, 0], [np.nan, 0, 0], [0, 0, 1.0]]), np.array([[0, 1, 2]]))
    with pytest.raises(MimeticError, match="does not exist"):
        unwrap(np.zeros((3, 3)), np.array([[0, 1, 5]]))
    with pytest.raises(MimeticError, match="resolution"):
        unwrap(V, F, resolution=4)
    # Many separate triangles cannot be 4 texels apart in a 16² texture.
    many = np.arange(300 * 3).reshape(300, 3)
    pts = np.random.default_rng(0).normal(size=(900, 3))
    with pytest.raises(MimeticError, match="texels apart"):
        unwrap(pts, many, resolution=16, margin_px=4.0)


# ------------------------------------------------------------------------------------------------ real heads

FACE_FEATURES = ("eye_inner_L", "eye_inner_R", "eye_outer_L", "eye_outer_R", "nose_tip", "subnasale", "upper_lip",
                 "lower_lip", "lip_corner_L", "lip_corner_R")
FEATURE_RADIUS_M = 0.015


def check_head(V, F, landmarks, resolution=2048):
    layout = unwrap(V, F, resolution=resolution, face_boost=2.0)
    check_layout(V, F, layout, resolution)
    seams = seam_edges(F, layout.chart)
    mid = 0.5 * (V[seams[:, 0]] + V[seams[:, 1]])
    pts = np.array([landmarks[k] for k in FACE_FEATURES if k in landmarks])
    # Eyes, nose and mouth: the landmarks and the segments between each eye's corners and between the lip corners.
    segs = [("eye_inner_L", "eye_outer_L"), ("eye_inner_R", "eye_outer_R"), ("lip_corner_L", "lip_corner_R"),
            ("nose_tip", "subnasale")]
    samples = [pts] + [np.linspace(landmarks[a], landmarks[b], 9) for a, b in segs if a in landmarks and b in landmarks]
    region = np.concatenate(samples)
    d = np.linalg.norm(mid[:, None] - region[None], axis=2).min(axis=1) if len(mid) else np.zeros(0)
    assert (d > FEATURE_RADIUS_M).all(), f"{int((d <= FEATURE_RADIUS_M).sum())} seam edges on the eyes/nose/mouth"
    # Charts 4 texels apart: no two texels of different charts within 2 texels of each other (a texel centre
    # strictly inside a triangle is within half a texel's diagonal of its chart).
    assert charts_closer_than(layout.uv, layout.chart, resolution, 2) == 0
    rep = layout.report
    assert rep["face_texel_density_ratio"] >= 1.5
    assert rep["angle_distortion"]["median_deg"] < 3.0
    assert rep["charts"] <= 30
    # The face's features are all in one chart.
    from mimetic.core.geometry.proximity import closest_points
    face_of = closest_points(V, F, region)[2]
    assert len(np.unique(layout.chart[face_of])) == 1
    # The face stands upright in the texture: the eyes above the mouth in v, and left/right not mirrored (the
    # subject's left eye, +X, to the right in u as seen from the front).
    v_of = {k: layout.uv[closest_points(V, F, landmarks[k][None])[2][0]].mean(axis=0) for k in FACE_FEATURES
            if k in landmarks}
    assert v_of["eye_inner_L"][1] > v_of["upper_lip"][1] and v_of["eye_inner_R"][1] > v_of["lower_lip"][1]
    assert v_of["eye_outer_L"][0] > v_of["eye_outer_R"][0]
    return layout


def test_the_generic_head_gets_a_clean_layout(head):
    skin = head.skin
    layout = check_head(skin.vertices, skin.faces.astype(np.int64), head.landmark_positions())
    print("generic head", {k: v for k, v in layout.report.items()})


@pytest.fixture(scope="module")
def lps(shared_data):
    from mimetic.core.io.scan import load_scan, read_landmarks
    from tests.core.conftest import LANDMARKS
    path = shared_data / "heads" / f"{LPS}.ply"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    mesh, report = load_scan(path, units="mm", up="+y", forward="+z")
    landmarks, _, _ = read_landmarks(LANDMARKS / f"{LPS}.json", report)
    return mesh, landmarks


def test_the_lee_perry_smith_scan_gets_a_clean_layout(lps):
    mesh, landmarks = lps
    layout = check_head(mesh.vertices, mesh.faces.astype(np.int64), landmarks)
    print("LPS", {k: v for k, v in layout.report.items()})
