"""core.geometry.harmonic.harmonic_field against analytic harmonic functions, and core.sim.skin.jaw_carriage on the
generic head (where the jaw's carriage of the attachments fades, and where it must not reach)."""

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.geometry.harmonic import harmonic_field
from mimetic.core.geometry.mesh import edges_with_counts


def _strip(nx=21, ny=7, h=0.005, jitter=0.0, seed=0):
    """A triangulated strip of nx by ny vertices, h metres apart (both diagonal directions, alternating)."""
    ij = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"), -1).reshape(-1, 2)
    v = np.column_stack([ij * h, np.zeros(len(ij))])
    idx = lambda i, j: i * ny + j  # noqa: E731
    f = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            if (i + j) % 2:
                f += [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], [idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]]
            else:
                f += [[idx(i, j), idx(i + 1, j), idx(i, j + 1)], [idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)]]
    if jitter:
        v[:, 1] += np.random.default_rng(seed).normal(0, jitter, len(v))
    e, _ = edges_with_counts(np.array(f))
    return v, np.asarray(e, np.int64)


def test_a_field_fixed_at_both_ends_of_a_strip_is_linear_between():
    # On this symmetric grid the linear function is exactly discrete-harmonic (every neighbour has its mirror).
    v, e = _strip()
    x = v[:, 0]
    fixed = (x < 1e-9) | (x > x.max() - 1e-9)
    u, info = harmonic_field(v, e, fixed, (x > x.max() / 2).astype(float))
    assert info["residual"] < 1e-8
    np.testing.assert_allclose(u, x / x.max(), atol=1e-6)


def test_the_field_keeps_the_maximum_principle_on_an_irregular_strip():
    v, e = _strip(jitter=0.0012, seed=3)
    x = v[:, 0]
    fixed = (x < 1e-9) | (x > x.max() - 1e-9)
    u, _ = harmonic_field(v, e, fixed, np.where(x > 0.05, 1.0, 0.0))
    assert u.min() >= -1e-9 and u.max() <= 1 + 1e-9
    # Monotone along the strip, on average over each column.
    cols = np.round(x / 0.005).astype(int)
    means = np.array([u[cols == c].mean() for c in range(cols.max() + 1)])
    assert np.all(np.diff(means) > 0)
    # Brute force: the free values are the weighted means of their neighbours (1 / length weights).
    w = 1 / np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    s = np.bincount(e[:, 0], w * u[e[:, 1]], len(v)) + np.bincount(e[:, 1], w * u[e[:, 0]], len(v))
    d = np.bincount(e[:, 0], w, len(v)) + np.bincount(e[:, 1], w, len(v))
    np.testing.assert_allclose(u[~fixed], (s / d)[~fixed], atol=1e-6)


def test_a_component_with_nothing_fixed_gets_zero_and_bad_input_is_refused():
    v, e = _strip(nx=5, ny=3)
    other = e + len(v)
    V = np.concatenate([v, v + [0, 1, 0]])
    fixed = np.zeros(len(V), bool)
    fixed[:3] = True
    u, _ = harmonic_field(V, np.concatenate([e, other]), fixed, np.ones(len(V)))
    np.testing.assert_allclose(u[:len(v)], 1.0, atol=1e-6)
    np.testing.assert_allclose(u[len(v):], 0.0, atol=1e-6)
    with pytest.raises(MimeticError, match="shape"):
        harmonic_field(v, e, fixed, np.ones(len(V)))
    bad = np.zeros(len(v))
    bad[0] = np.nan
    with pytest.raises(MimeticError, match="non-finite"):
        harmonic_field(v, e, np.eye(1, len(v), 0, dtype=bool)[0], bad)


def test_the_jaw_carries_the_chin_fully_and_not_the_upper_face(head):
    from mimetic.core.sim.skin import MANDIBLE, build_network

    net = build_network(head)
    c = net.jaw_carry
    assert c is not None and c.min() >= 0 and c.max() <= 1

    def at(name):
        p = head.landmarks[name].position(head.skin)
        return float(c[np.argmin(np.linalg.norm(net.rest - p, axis=1))])

    for name in ("chin", "menton", "mentolabial", "gonion_L", "gonion_R"):
        assert at(name) == pytest.approx(1.0, abs=1e-6), name
    assert at("lower_lip") > 0.9
    # Nothing above the mouth follows the jaw: the upper lip, nose, cheekbones and ears stay with the cranium.
    for name in ("upper_lip", "subnasale", "nose_tip", "zygion_L", "tragus_L", "infraorbital_L", "forehead"):
        assert at(name) == 0.0, name
    # The lip corners, joined to both lips, follow in part.
    assert 0.3 < at("lip_corner_L") < 0.8
    assert at("lip_corner_L") == pytest.approx(at("lip_corner_R"), abs=1e-6)
    # The band is a band: mandible-borne nodes far inside it are fully carried.
    assert np.mean(c[net.bone == MANDIBLE] == 1.0) > 0.5


def test_a_band_wider_than_the_jaw_region_still_carries_its_middle(head):
    """jaw_blend_inner wider than any jaw-borne node is from other skin: the deepest half of the region is carried
    fully rather than the field collapsing to 0 (which would leave the jaw carrying nothing)."""
    from mimetic.core.sim.skin import MANDIBLE, Material, build_network

    net = build_network(head, Material(jaw_blend_inner=1.0))
    c = net.jaw_carry
    assert c is not None
    on = net.bone == MANDIBLE
    chin = np.argmin(np.linalg.norm(net.rest - head.landmarks["chin"].position(head.skin), axis=1))
    assert c[chin] == pytest.approx(1.0) and np.mean(c[on] > 0.5) > 0.6
