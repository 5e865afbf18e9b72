"""The lip–teeth contact (core.sim.lip_teeth and its use in core.sim.engine): targets and projection checked by hand on
one triangle; on the generic head the contact nodes are the lower lip's edge in front of the central incisors, a
labiodental brings that edge GAP from the incisal edges (checked against a brute-force distance to densely sampled
edge triangles) and never into a crown, a 70 ms /f/ in running speech gets there (without the contact it stays
1-1.5 mm short). Stiff, large-step and full-contraction runs with every contact on, and each integrator, are in
tests/core/test_lip_contact.py."""

import numpy as np
import pytest

from mimetic.core.anatomy.teeth import incisal_edges
from mimetic.core.errors import MimeticError
from mimetic.core.geometry.proximity import build_bvh, winding_numbers
from mimetic.core.sim import lip_teeth
from mimetic.core.sim.engine import LIP_TEETH, Engine
from mimetic.core.speech import mouth
from tests.core.test_lip_contact import phone_pose
from tests.core.test_mouth import MM, _synthetic_head


def test_targets_and_projection_on_one_triangle_by_hand():
    # One edge triangle in z = 0 wound so that its normal is -Z (the edge faces down, as an upper incisor's does).
    ev = np.array([[-0.01, 0.0, 0.0], [0.01, 0.01, 0.0], [0.01, -0.01, 0.0]])
    ef = np.array([[0, 1, 2]])
    n = lip_teeth._outward_normals(ev, ef, mirrored=False)
    assert np.allclose(n, [[0.0, 0.0, -1.0]])
    assert np.allclose(lip_teeth._outward_normals(ev, ef, mirrored=True), -n)
    contact = lip_teeth.LipTeeth(np.array([0, 1]), np.array([1.0, 0.5]), ev, ef, n, build_bvh(ev, ef))
    x = np.array([[0.0, 0.0, -0.004], [0.03, 0.0, -0.002]])      # under the middle; off to the side
    t = contact.targets(x)
    assert np.allclose(t[0], [0.0, 0.0, -lip_teeth.GAP], atol=1e-15)
    assert np.allclose(t[1], [0.01, 0.0, -lip_teeth.GAP], atol=1e-15)   # the nearest edge point, GAP under it
    v = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    y, w = x.copy(), v.copy()
    assert contact.project(y, w, 1.0, np.ones(2, bool)) == 2
    assert np.allclose(y[0], t[0]) and np.allclose(y[1], x[1] + 0.5 * (t[1] - x[1]))     # by its weight
    assert np.allclose(w[:, 2], [0.0, 0.5])
    z = x.copy()
    assert contact.project(z, v.copy(), 1.0, np.array([False, True])) == 1 and np.array_equal(z[0], x[0])
    assert contact.project(z, v.copy(), 0.0, np.ones(2, bool)) == 0


def test_nodes_weights_and_targets_on_a_flat_mouth_by_hand():
    # The flat face of tests/core/test_mouth.py: lower edge at z = -5 mm, x = -15 .. 15 mm (corners at +-20); the
    # incisor boxes span x = -8 .. 8 mm, 3-10 mm behind the skin, their incisal edges (bottom faces) at z = -2 mm.
    head, index = _synthetic_head()
    c = lip_teeth.lip_teeth_of(head)
    assert c is not None
    x_mm = np.round(head.skin.vertices[c.nodes, 0] / MM, 9)
    order = np.argsort(x_mm)
    # Within 1.5 half spans (12 mm) of the middle; weight 1 over the span, smoothstep(0.5) = 0.5 at 10 mm.
    assert x_mm[order].tolist() == [-10, -5, 0, 5, 10]
    assert np.allclose(c.weight[order], [0.5, 1, 1, 1, 0.5])
    assert np.allclose(c.edge_normals, [0.0, 0.0, -1.0])
    t = c.targets(head.skin.vertices)[order] / MM
    gap = lip_teeth.GAP / MM
    assert np.allclose(t, [[-8, 3, -2 - gap], [-5, 3, -2 - gap], [0, 3, -2 - gap], [5, 3, -2 - gap],
                           [8, 3, -2 - gap]], atol=1e-9)


def test_closed_skin_has_no_lip_teeth_contact():
    closed, _ = _synthetic_head(hole=False)
    assert lip_teeth.lip_teeth_of(closed) is None


# --- the generic head ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def engine(head, drive, net):
    return Engine(head, drive, network=net)


def labiodental(touch=1.0):
    """The /f/ target as the engine takes it, with the lip–teeth contact at `touch`."""
    muscles, jaw = phone_pose("f")
    return {**muscles, LIP_TEETH: touch}, jaw


def _edge_samples(head, per_side=24):
    """(s, 3) points spread over the incisal edge triangles (barycentric grid): the brute-force reference."""
    ev, ef, _, _ = incisal_edges(head)
    i, j = np.meshgrid(np.arange(per_side + 1), np.arange(per_side + 1))
    keep = i + j <= per_side
    a, b = i[keep] / per_side, j[keep] / per_side
    bary = np.c_[1.0 - a - b, a, b]
    return np.einsum("kj,fjd->fkd", bary, ev[ef]).reshape(-1, 3)


def test_contact_nodes_are_the_lower_edge_in_front_of_the_central_incisors(engine, head):
    c = engine.teeth_contact
    assert c is not None and len(c.nodes) >= 3
    m = mouth.mouth_of(head)
    assert set(c.nodes) <= set(m.lower_edge[1:-1].tolist())
    ev = c.edge_vertices
    x = head.skin.vertices[c.nodes, 0]
    span = 0.5 * (ev[:, 0].max() - ev[:, 0].min())
    centre = 0.5 * (ev[:, 0].max() + ev[:, 0].min())
    assert np.all(np.abs(x - centre) <= lip_teeth.FALLOFF * span + 1e-9)
    assert np.all((c.weight > 0) & (c.weight <= 1)) and np.all(c.weight[np.abs(x - centre) <= span] == 1.0)


def test_the_labiodental_pose_puts_the_lower_lip_on_the_incisal_edges(engine, head):
    m = mouth.mouth_of(head)
    muscles, jaw = labiodental()
    x = engine.static_solve(muscles, jaw_rotation=jaw)
    assert engine.stats.static["converged"]
    c = engine.teeth_contact
    # Brute force: the nodes of full weight against points spread densely over the edge triangles. They rest GAP
    # from the edges (the one on the midline over the notch between the two crowns, up to 0.3 mm more: its nearest
    # edge point flips from one crown to the other as it moves).
    samples = _edge_samples(head)
    full = c.nodes[c.weight == 1.0]
    d = np.linalg.norm(x[full][:, None] - samples[None], axis=2).min(axis=1)
    assert d.min() == pytest.approx(lip_teeth.GAP, abs=0.02 * MM) and d.max() <= lip_teeth.GAP + 0.3 * MM
    # The report's measure agrees with the brute force (target of issue 14: within 1 mm), and no lower-lip vertex
    # is in a crown.
    measured = mouth.lower_lip_to_upper_teeth(m, x)
    brute = np.linalg.norm(x[m.lower_patch][:, None] - samples[None], axis=2).min()
    assert measured == pytest.approx(brute, abs=0.02 * MM) and 0.0 < measured <= lip_teeth.GAP + 0.05 * MM
    _, _, cv, cf = incisal_edges(head)
    lower_lip = np.nonzero(np.linalg.norm(x - head.skin.vertices, axis=1) > 0.5 * MM)[0]
    assert (winding_numbers(cv, cf, x[lower_lip]) < 0.5).all()
    # Without the contact the same muscles leave it farther off.
    muscles[LIP_TEETH] = 0.0
    y = engine.static_solve(muscles, jaw_rotation=jaw)
    assert mouth.lower_lip_to_upper_teeth(m, y) > lip_teeth.GAP + 0.15 * MM


def test_a_short_labiodental_in_running_speech_reaches_the_teeth(engine, head):
    """/aa f r eh sh/ with a 70 ms /f/ ("fresh" at speed): the lower lip within 1 mm of the incisal edges at the /f/
    centre with the contact, not without it (the same curves, lip_teeth zeroed)."""
    from mimetic.core.speech.performance import SpeechOptions, perform, speech_curves
    from mimetic.core.speech.phones import PhoneTrack, Segment

    segs, t = [], 0.0
    for p, d in (("sil", 0.3), ("aa", 0.12), ("f", 0.07), ("r", 0.06), ("eh", 0.1), ("sh", 0.1), ("sil", 0.3)):
        segs.append(Segment(t, t + d, p))
        t += d
    curves = speech_curves(PhoneTrack(segs, "<test>", "csv", t), SpeechOptions(blink=False, head_motion=False))
    f = int(round(segs[2].centre * curves.fps))
    assert curves.values[LIP_TEETH][f] > 0.9
    m = mouth.mouth_of(head)
    perf = perform(engine, curves)
    with_contact = mouth.lower_lip_to_upper_teeth(m, perf.frames[f])
    perf.close()
    curves.values[LIP_TEETH][:] = 0.0
    perf = perform(engine, curves)
    without = mouth.lower_lip_to_upper_teeth(m, perf.frames[f])
    perf.close()
    assert 0.0 < with_contact <= 1.0 * MM < without


def test_a_bad_lip_teeth_value_is_refused(engine):
    for bad in (1.5, -0.2, float("nan"), "close"):
        with pytest.raises(MimeticError, match="'lip_teeth' must be"):
            engine.set_params({LIP_TEETH: bad})
    engine.set_params({})


def test_a_head_without_teeth_ignores_the_contact(head, drive, net):
    from dataclasses import replace

    bare = replace(head, parts={k: v for k, v in head.parts.items() if k != "teeth_upper"})
    e = Engine(bare, drive, network=net)
    assert e.teeth_contact is None
    e.set_params(labiodental()[0])
    e.advance(0.1)
    assert np.isfinite(e.positions).all()
