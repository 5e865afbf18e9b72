"""The muscle model (paper §5.1) against closed-form geometry, the data file's validation, and the default set on
the generic head."""

import numpy as np
import pytest

from mimetic.core.anatomy.muscles import (
    TUCK_SHARE,
    Connection,
    Muscle,
    arc_lengths,
    connection_diameter,
    contract_linear,
    contract_sphincter,
    load_muscle_set,
    pose_muscles,
    relax_connections,
    segment_ellipsoids,
    straighten,
)
from mimetic.core.errors import MimeticError

MIRROR = np.array([-1.0, 1.0, 1.0])


def test_straight_linear_fibre_shortens_by_the_expected_length():
    poly = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.025, 0, 0], [0.04, 0, 0]])
    for c in (0.0, 0.3, 0.5, 1.0):
        q = contract_linear(poly, c, max_contraction=0.4)
        assert np.allclose(q[0], poly[0])                        # the origin stays on the bone
        assert arc_lengths(q)[-1] == pytest.approx(0.04 * (1 - 0.4 * c), abs=1e-15)
        # Every control point keeps its share of the length.
        assert np.allclose(q[:, 0], poly[:, 0] * (1 - 0.4 * c), atol=1e-15)


def test_curved_fibre_straightens_past_the_threshold():
    th = np.linspace(0, np.pi / 2, 6)
    arc = 0.02 * np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1)
    L = arc_lengths(arc)[-1]
    d0 = np.linalg.norm(arc[-1] - arc[0])
    a = arc[0]
    u = (arc[-1] - arc[0]) / d0

    def bow(poly):  # largest distance of the polygon from its chord
        ab = poly[-1] - poly[0]
        ab /= np.linalg.norm(ab)
        rel = poly - poly[0]
        return np.max(np.linalg.norm(rel - np.outer(rel @ ab, ab), axis=1))

    relaxed = straighten(arc, a, a + d0 * u)
    assert np.allclose(relaxed, arc, atol=1e-15)
    taut = straighten(arc, a, a + 1.01 * L * u)
    assert bow(taut) < 1e-15                                      # completely stretched out
    half = straighten(arc, a, a + 0.5 * (d0 + L) * u)
    assert 0.4 * bow(arc) < bow(half) < 0.6 * bow(arc)            # linear interpolation in between
    shorter = straighten(arc, a, a + 0.5 * d0 * u)                # carried rigidly and scaled
    assert bow(shorter) == pytest.approx(0.5 * bow(arc), rel=1e-12)


def _sphincter(fibres):
    return Muscle("ring", "sphincter", fibres, 0.003, 0.002, 0.003, 0.4, axis_origin=np.zeros(3),
                  axis_direction=np.array([0.0, -1.0, 0.0]), max_protrusion=0.008, protrusion_gradient=(1.0, 0.2))


def test_sphincter_keeps_its_axis_and_protrudes_with_the_gradient():
    th = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = lambda r: np.stack([r * np.cos(th), np.full_like(th, -0.002), r * np.sin(th)], axis=1)
    m = _sphincter([ring(0.02), ring(0.025), ring(0.03)])
    shares = m.protrusion_factors()
    assert np.allclose(shares, [1.0, 0.6, 0.2])
    for f, share in zip(m.fibres, shares):
        q = contract_sphincter(f, 0.5, 1.0, m, share)
        radial_before = np.linalg.norm(f[:, [0, 2]], axis=1)
        radial_after = np.linalg.norm(q[:, [0, 2]], axis=1)
        assert np.allclose(radial_after, (1 - 0.4 * 0.5) * radial_before, rtol=1e-12)  # shrinks toward the axis
        assert np.allclose(np.arctan2(q[:, 2], q[:, 0]), np.arctan2(f[:, 2], f[:, 0]))  # stays in its plane
        assert np.allclose(q[:, 1] - f[:, 1], -0.008 * share)                            # protrudes along -Y
    tucked = contract_sphincter(m.fibres[0], 0.0, -0.5, m, 1.0)
    # Lips tucked in: back by TUCK_SHARE (1/2) of the forward travel, 0.5 * 0.5 * 8 mm.
    assert TUCK_SHARE == 0.5 and np.allclose(tucked[:, 1] - m.fibres[0][:, 1], +0.002)


def test_bulging_keeps_each_ellipsoid_volume():
    poly = np.array([[0.0, 0, 0], [0.01, 0.002, 0], [0.02, 0.0, 0.001]])
    q = contract_linear(poly, 1.0, 0.45)
    _, r0 = segment_ellipsoids(poly, poly, 0.004, 0.002)
    _, r1 = segment_ellipsoids(poly, q, 0.004, 0.002)
    assert np.all(r1[:, 1] > r0[:, 1])                                   # thicker when contracted
    assert np.allclose(np.prod(r1, axis=1), np.prod(r0, axis=1), rtol=1e-12)


def test_connection_springs_converge():
    # A chain pinned at one end, its far end pulled away: relaxation shares the stretch along the chain.
    keys = [("m", 0, i) for i in range(5)]
    conns = [Connection(keys[i], keys[i + 1]) for i in range(4)]
    rest = {i: 0.01 for i in range(4)}
    pts = {k: np.array([0.01 * i, 0.0, 0.0]) for i, k in enumerate(keys)}
    pts[keys[-1]] = np.array([0.06, 0.0, 0.0])
    assert connection_diameter(conns) == 4
    errors = []
    for it in (1, 2, 4, 8, 64, 512):
        p = relax_connections(pts, conns, rest, {keys[0]}, it)
        errors.append(sum(abs(np.linalg.norm(p[c.b] - p[c.a]) - 0.01) for c in conns))
    assert all(b <= a + 1e-15 for a, b in zip(errors, errors[1:]))
    assert errors[-1] < 1e-3 * errors[0]


def test_default_set_is_twelve_mirrored_muscles():
    s = load_muscle_set()
    names = [m.name for m in s.muscles]
    assert len(names) == 12
    by = s.by_name()
    for n in names:
        if n.endswith("_L"):
            twin = by[n[:-2] + "_R"]
            for a, b in zip(by[n].fibres, twin.fibres):
                assert np.array_equal(a * MIRROR, b)
    for n in ("orbicularis_oris_upper", "orbicularis_oris_lower"):
        for f in by[n].fibres:
            assert np.allclose(f[::-1] * MIRROR, f)
    assert 3 <= connection_diameter(s.connections) <= 4              # paper §5.1: three or four iterations
    assert "orbicularis_oris_upper.protrusion" in s.parameter_names()


def test_upper_lip_protrudes_more_than_the_lower_for_f():
    s = load_muscle_set()
    posed = pose_muscles(s, {"orbicularis_oris_upper.protrusion": 0.8, "orbicularis_oris_lower.protrusion": 0.2})
    rest = pose_muscles(s, {})
    # At the lip midpoints (the corners are merged and share the motion).
    up = (rest.fibres["orbicularis_oris_upper"][0] - posed.fibres["orbicularis_oris_upper"][0])[3, 1]
    low = (rest.fibres["orbicularis_oris_lower"][0] - posed.fibres["orbicularis_oris_lower"][0])[3, 1]
    full_u = s.by_name()["orbicularis_oris_upper"].max_protrusion
    full_l = s.by_name()["orbicularis_oris_lower"].max_protrusion
    assert up == pytest.approx(0.8 * full_u, rel=0.05) and low == pytest.approx(0.2 * full_l, rel=0.2)


@pytest.mark.parametrize("text, message", [
    ('[[muscle]]\nname = "x_L"\nkind = "spiral"\n', "field 'kind'"),
    ('[[muscle]]\nname = "x_L"\nkind = "linear"\nfibres = [[[0,0,0]]]\n', "fibre 0"),
    ('[[muscle]]\nname = "x_L"\nkind = "linear"\norigin_bone = "cranium"\nwidth_mm = -1\nthickness_mm = 1\n'
     'depth_mm = 1\nmax_contraction = 0.3\nfibres = [[[0,0,0],[0,10,0]]]\n', "'width_mm' must be positive"),
    ('[[muscle]]\nname = "x_L"\nkind = "linear"\norigin_bone = "skull"\nwidth_mm = 1\nthickness_mm = 1\n'
     'depth_mm = 1\nmax_contraction = 0.3\nfibres = [[[0,0,0],[0,10,0]]]\n', "'origin_bone'"),
    ('[[muscle]]\nname = "x_L"\nkind = "linear"\norigin_bone = "cranium"\nwidth_mm = 1\nthickness_mm = 1\n'
     'depth_mm = 1\nmax_contraction = 0.3\nfibres = [[[0,0,0],[0,10,0]]]\n[[connection]]\na = "y:0:0"\n'
     'b = "x_L:0:1"\n', "unknown muscle 'y'"),
    ('not toml at all [', "not a valid TOML"),
])
def test_bad_muscle_files_name_the_muscle_and_field(tmp_path, text, message):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(MimeticError, match="bad.toml") as e:
        load_muscle_set(p)
    assert message in str(e.value)


# --- on the generic head ------------------------------------------------------------------------------------------

def test_fitted_fibres_lie_at_depth_under_the_skin_with_origins_on_bone(head, drive):
    from mimetic.core.geometry.proximity import cap_boundary_loops, closest_points, winding_numbers
    skin = head.skin
    cv, cf = cap_boundary_loops(skin.vertices, skin.faces)
    for m in drive.fitted.muscles:
        for f in m.fibres:
            inner = f[1:] if m.kind == "linear" else f
            _, d, _ = closest_points(skin.vertices, skin.faces, inner)
            assert np.all(np.abs(d - m.depth) < 0.0015), (m.name, (d * 1000).round(2))
            assert np.all(winding_numbers(cv, cf, inner) > 0.5), m.name
            if m.kind == "linear":
                bone = head.parts[m.origin_bone]
                _, db, _ = closest_points(bone.vertices, bone.faces, f[:1])
                assert db[0] < 1e-9, m.name


def test_every_muscle_pulls_some_skin(drive):
    for name, links in drive.links.items():
        assert len(links.nodes()) >= 10, name


def test_drive_is_mirror_symmetric(head, drive):
    v = head.skin.vertices
    partner = np.argmin(np.linalg.norm(v[:, None] - (v * MIRROR)[None], axis=2), axis=1)
    tl, wl = drive.targets({"zygomaticus_major_L": 0.7, "buccinator_L": 0.3})
    tr, wr = drive.targets({"zygomaticus_major_R": 0.7, "buccinator_R": 0.3})
    disp_l = np.zeros_like(v)
    disp_r = np.zeros_like(v)
    disp_l[drive.node_index] = (tl - v[drive.node_index]) * wl[:, None]
    disp_r[drive.node_index] = (tr - v[drive.node_index]) * wr[:, None]
    scale = np.abs(disp_l).max()
    assert scale > 0.002
    assert np.abs(disp_l[partner] * MIRROR - disp_r).max() < 1e-6 * scale + 1e-15


def test_drive_moves_the_skin_the_anatomical_way(head, drive):
    v = head.skin.vertices[drive.node_index]
    rest_t, rest_w = drive.targets({})
    assert np.all(rest_w == 0) and np.array_equal(rest_t, v)
    corner = head.landmarks["lip_corner_L"].position(head.skin)
    near = np.linalg.norm(v - corner, axis=1) < 0.008
    t, w = drive.targets({"zygomaticus_major_L": 1.0})
    d = (t - v)[near & (w > 0.2)].mean(axis=0)
    assert d[2] > 0.002 and d[0] > 0.001                 # smile: the corner goes up and out
    t, w = drive.targets({"orbicularis_oris_upper.protrusion": 1.0})
    upper = w > 0.5
    assert np.average((t - v)[upper, 1], weights=w[upper]) < -0.002   # the upper lip pushed forward (-Y)
    assert (t - v)[upper, 1].min() < -0.004
    with pytest.raises(MimeticError, match="unknown muscle parameter 'smile'"):
        drive.targets({"smile": 1.0})
