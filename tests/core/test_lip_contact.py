"""The lip–lip contact (core.sim.lip_contact and its use in core.sim.engine): pairing, projection and the rounding's
lateral strengths checked by hand on a flat face with a cut mouth; on the generic head the bilabial pose seals (3-D gap
between the contact lines and open area in the front view, core.speech.mouth), the lips never cross, a rounded vowel's
opening is narrow and round (issue 14: both lips >= 3 mm forward, the mouth >= 15 % narrower), and stiff, large-step
and full-contraction runs stay finite."""

import numpy as np
import pytest

from mimetic.core.anatomy.jaw import ROTATION_RANGE, TRANSLATION_RANGE
from mimetic.core.errors import MimeticError
from mimetic.core.sim import lip_contact
from mimetic.core.sim.engine import LIP_ROUND, LIP_SEAL, LIP_TEETH, Engine
from mimetic.core.sim.skin import Material
from mimetic.core.speech import coarticulation as co
from mimetic.core.speech import mouth
from tests.core.test_mouth import MM, _synthetic_head


def test_pairs_and_projection_on_a_flat_mouth_by_hand():
    head, index = _synthetic_head()
    c = lip_contact.lip_contact_of(head)
    assert c is not None
    v = head.skin.vertices
    # The edges (corners left out): upper z = +5 mm, lower z = -5 mm, x = -20 .. 20 mm in 5 mm steps, 9 each.
    assert c.upper.sum() == 9 and (~c.upper).sum() == 9
    assert np.allclose(v[c.nodes[c.upper], 2], 5 * MM) and np.allclose(v[c.nodes[~c.upper], 2], -5 * MM)
    # Each node's partner is the vertex straight across (same x): every midpoint is on z = 0 at the node's x.
    assert np.allclose(c.partners(v)[:, [0, 2]], np.c_[v[c.nodes, 0], -v[c.nodes, 2]], atol=1e-12)
    mid = c.midpoints(v)
    assert np.allclose(mid[:, 2], 0.0, atol=1e-12) and np.allclose(mid[:, 0], v[c.nodes, 0])
    x, vel = v.copy(), np.zeros_like(v)
    vel[index[(0, 5)]] = (0.0, 0.0, -2.0)          # the upper lip's middle moving down at 2 m/s
    moved = c.project(x, vel, 1.0, np.ones(len(v), bool))
    assert moved == 18
    assert mouth.lip_contact_gap(head, x) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert mouth.mouth_open_area(head, x) < 0.5 * MM ** 2
    # An inelastic contact: the pair ends with the mean velocity of the two (the lower one at rest).
    assert np.allclose(vel[index[(0, 5)]], (0.0, 0.0, -1.0)) and np.allclose(vel[index[(0, -5)]], (0.0, 0.0, -1.0))
    # Half the share: half way; nodes that may not move stay.
    y = v.copy()
    c.project(y, np.zeros_like(v), 0.5, np.ones(len(v), bool))
    assert mouth.lip_contact_gap(head, y) == pytest.approx((5 * MM, 5 * MM), abs=1e-12)
    z = v.copy()
    assert c.project(z, np.zeros_like(v), 1.0, np.zeros(len(v), bool)) == 0 and np.array_equal(z, v)
    closed, _ = _synthetic_head(hole=False)
    assert lip_contact.lip_contact_of(closed) is None


def test_rounding_strength_across_the_mouth_by_hand():
    head, _ = _synthetic_head()
    c = lip_contact.lip_contact_of(head)
    assert c is not None
    # Corners at x = +-20 mm: each node's distance from the middle in half widths is |x| / 20 mm.
    assert np.allclose(c.lateral, np.abs(head.skin.vertices[c.nodes, 0]) / (20 * MM))
    s = c.strength(0.0, 1.0)
    by_x = dict(zip(np.round(np.abs(head.skin.vertices[c.nodes, 0]) / MM).astype(int).tolist(), s.tolist()))
    # smoothstep((l - 0.1) / 0.3): 0 in the middle, 1/2 at 5 mm (l = 0.25, t = 1/2), 1 from 10 mm (l = 0.5) out.
    assert lip_contact.ROUND_OPEN == 0.1 and lip_contact.ROUND_FULL == 0.4
    assert by_x[0] == 0.0 and by_x[5] == pytest.approx(0.5) and by_x[10] == by_x[15] == 1.0
    assert np.allclose(c.strength(0.3, 1.0), np.maximum(0.3, s)) and np.allclose(c.strength(0.7), 0.7)
    assert np.allclose(c.strength(0.0, 0.5), 0.5 * s)
    # Per-node shares in the projection: only the lateral nodes close (the edges run out to (+-20, +-5) mm).
    x = head.skin.vertices.copy()
    c.project(x, np.zeros_like(x), lip_contact.closure(s), np.ones(len(x), bool))
    moved = np.linalg.norm(x - head.skin.vertices, axis=1) > 0
    assert set(np.round(np.abs(head.skin.vertices[moved, 0]) / MM).astype(int).tolist()) == {10, 15, 20}
    assert np.allclose(lip_contact.closure(np.array([0.0, 0.65, 1.0])), [0.0, 0.5, 1.0])


def test_closure_share_rises_between_its_bounds():
    assert lip_contact.closure(0.0) == lip_contact.closure(lip_contact.SNAP_FROM) == 0.0
    assert lip_contact.closure(lip_contact.SNAP_FULL) == lip_contact.closure(1.0) == 1.0
    mid = 0.5 * (lip_contact.SNAP_FROM + lip_contact.SNAP_FULL)
    assert lip_contact.closure(mid) == pytest.approx(0.5)


# --- the generic head ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def engine(head, drive, net):
    return Engine(head, drive, network=net)


def bilabial(seal=1.0):
    muscles, jaw = co.engine_params(co.default_articulation().target("p"))
    muscles[LIP_SEAL] = seal
    return muscles, jaw


def test_the_bilabial_pose_seals(engine, head):
    m = mouth.mouth_of(head)
    muscles, jaw = bilabial()
    x = engine.static_solve(muscles, jaw_rotation=jaw)
    assert engine.stats.static["converged"]
    gmax, _ = mouth.lip_contact_gap(m, x)
    # Targets of issue 14: <= 0.3 mm over the middle 60 % of the mouth, <= 2 mm^2 open (measured 0.18 mm, 0.1 mm^2;
    # rest 4.6 mm, 80 mm^2).
    assert gmax <= 0.3 * MM
    assert mouth.mouth_open_area(m, x) <= 2 * MM ** 2
    # Without the contact the same muscles leave the lips 2-3 mm apart and ~30 mm^2 open.
    muscles[LIP_SEAL] = 0.0
    y = engine.static_solve(muscles, jaw_rotation=jaw)
    assert mouth.lip_contact_gap(m, y)[0] > 1.5 * MM and mouth.mouth_open_area(m, y) > 10 * MM ** 2


def test_a_rounded_vowel_protrudes_narrows_and_opens_round(engine, head):
    m = mouth.mouth_of(head)
    rest = head.skin.vertices
    muscles, jaw = co.engine_params(co.default_articulation().target("uw"))
    assert muscles[LIP_ROUND] == 1.0
    x = engine.static_solve(muscles, jaw_rotation=jaw)
    # Issue 14: both lips >= 3 mm forward of rest, the mouth >= 15 % narrower (measured 4.3, 3.9 mm; 20 %).
    assert mouth.lip_protrusion(m, x, rest, "upper") >= 3 * MM and mouth.lip_protrusion(m, x, rest, "lower") >= 3 * MM
    assert mouth.mouth_width(m, x) <= 0.85 * mouth.mouth_width(m, rest)
    # From the front a round opening in the middle (measured 15.4 x 6.0 mm, 67 mm^2), not the slit between the
    # corners.
    area, width, height = mouth.mouth_opening(m, x)
    assert width <= 20 * MM and height >= 0.3 * width and area >= 30 * MM ** 2
    muscles[LIP_ROUND] = 0.0
    y = engine.static_solve(muscles, jaw_rotation=jaw)
    area, width, height = mouth.mouth_opening(m, y)
    assert width >= 35 * MM and height < 0.2 * width          # without the rounding contact: a wide oval slit


def test_the_lips_meet_and_never_cross_in_motion(engine, head):
    """/aa p aa/ driven frame by frame: at the closure the lines meet; at no frame is the lower lip's edge above the
    upper one's at the midline (lip_gap < 0), nor in front of it where they overlap."""
    from mimetic.core.speech.performance import SpeechOptions, perform, speech_curves
    from mimetic.core.speech.phones import PhoneTrack, Segment

    segs, t = [], 0.0
    for p, d in (("sil", 0.3), ("aa", 0.15), ("p", 0.08), ("aa", 0.15), ("sil", 0.3)):
        segs.append(Segment(t, t + d, p))
        t += d
    curves = speech_curves(PhoneTrack(segs, "<test>", "csv", t), SpeechOptions(blink=False, head_motion=False))
    perf = perform(engine, curves)
    m = mouth.mouth_of(head)
    gap = mouth.lip_gap(m, perf.positions)
    assert gap.min() > -0.05 * MM
    # Across the width: no upper-lip contact node has its partner on the lower lip above it (within 0.05 mm over
    # the middle 60 %; 0.1 mm next to the corners, where both edges run into the shared corner vertex).
    c = engine.lips
    up = c.nodes[c.upper]
    rest = engine.network.rest
    middle = np.abs(rest[up, 0]) <= 0.6 * 0.5 * mouth.mouth_width(m, rest)
    for x in perf.positions:
        rise = c.partners(x)[c.upper][:, 2] - x[up, 2]
        assert rise[middle].max() < 0.05 * MM and rise.max() < 0.1 * MM
    f = int(round(segs[2].centre * curves.fps))
    assert mouth.lip_contact_gap(m, perf.positions[f])[0] <= 0.3 * MM
    # The vowels open again: the contact lets go.
    after = int(round(segs[3].centre * curves.fps))
    assert gap[after] > 2 * MM


def phone_pose(phone):
    return co.engine_params(co.default_articulation().target(phone))


def reached(head, phone, x):
    """Whether the phone's contact is made on skin x: the lips sealed at /p/, the lower lip on the incisors at /f/
    (issue 14's targets)."""
    m = mouth.mouth_of(head)
    if phone == "p":
        return mouth.lip_contact_gap(m, x)[0] <= 0.3 * MM
    return 0.0 < mouth.lower_lip_to_upper_teeth(m, x) <= 1.0 * MM


@pytest.mark.parametrize("phone", ["p", "f"])
def test_extremes_stay_finite(head, drive, net, phone):
    """Stiff skin and contacts at a bilabial and a labiodental, one huge step, every lip muscle at full pull with
    every contact on (the seal, the rounding, the lip on the teeth) and the jaw fully open (the contacts pull against
    the jaw): finite, and the guard copes."""
    m = Material()
    stiff = Material(membrane=m.membrane * 100, foundation=m.foundation * 100,
                     shear_foundation=m.shear_foundation * 100, muscle_stiffness=m.muscle_stiffness * 100)
    e = Engine(head, drive, material=stiff)
    e.set_params(phone_pose(phone)[0])
    e.advance(0.05)
    assert np.isfinite(e.positions).all() and e.stats.fallbacks == 0
    if phone == "f":
        return
    e = Engine(head, drive, network=net)
    full = dict.fromkeys(bilabial()[0], 1.0)       # every engine parameter, the contacts included
    assert full[LIP_SEAL] == full[LIP_ROUND] == full[LIP_TEETH] == 1.0
    full.update({f"{b}_{s}": 1.0 for b in co.BILATERAL for s in "LR"})
    e.set_params(full, jaw_rotation=ROTATION_RANGE[1], jaw_translation=TRANSLATION_RANGE[1])
    e.step(0.5)                                     # one frame of half a second
    e.advance(0.2)
    x = e.positions
    assert np.isfinite(x).all() and np.linalg.norm(x - net.rest, axis=1).max() < 0.1
    y = e.static_solve()
    assert np.isfinite(y).all()


@pytest.mark.parametrize("phone", ["p", "f"])
@pytest.mark.parametrize("integrator", ["forward", "symplectic", "implicit"])
def test_every_integrator_makes_the_contact_without_fallback(head, drive, net, integrator, phone):
    e = Engine(head, drive, network=net, integrator=integrator)
    muscles, jaw = phone_pose(phone)
    e.set_params(muscles, jaw_rotation=jaw)
    e.advance(0.25)
    assert np.isfinite(e.positions).all() and e.stats.fallbacks == 0
    assert reached(head, phone, e.positions)


def test_a_contact_below_the_floor_is_off(engine):
    """Coarticulated curves never reach exactly 0: a contact under CONTACT_FLOOR costs nothing and changes nothing."""
    from mimetic.core.sim.engine import CONTACT_FLOOR

    muscles, jaw = bilabial(seal=0.0)
    off = engine.static_solve(muscles, jaw_rotation=jaw)
    for key in (LIP_SEAL, LIP_ROUND, LIP_TEETH):
        faint = engine.static_solve({**muscles, key: 0.9 * CONTACT_FLOOR}, jaw_rotation=jaw)
        assert np.array_equal(faint, off)
        on = engine.static_solve({**muscles, key: 2 * CONTACT_FLOOR}, jaw_rotation=jaw)
        assert np.abs(on - off).max() > 1e-9


def test_a_bad_seal_or_rounding_is_refused(engine):
    for key in (LIP_SEAL, LIP_ROUND):
        for bad in (1.5, -0.2, float("nan"), "tight"):
            with pytest.raises(MimeticError, match=f"'{key}' must be"):
                engine.set_params({key: bad})
    engine.set_params({})
