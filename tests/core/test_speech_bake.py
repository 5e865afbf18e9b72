"""The speech bake plan without Blender (core.bake.plan_speech, the numeric half of Bake Speech) on the generic head:
each mode's keys reproduce the frames within the error the plan reports, computed here independently; the compressed
table matches its own SVD; the static pose (core.sim.pose) at rest is the rest."""

import numpy as np
import pytest

from mimetic.core import bake
from mimetic.core.errors import MimeticError
from mimetic.core.sim.engine import Engine
from mimetic.core.sim.pose import JawDrive, mandible_transform, solve
from mimetic.core.speech.phones import PhoneTrack, Segment


def track():
    phones = [("sil", 0.15), ("m", 0.08), ("aa", 0.14), ("p", 0.07), ("uw", 0.14), ("sil", 0.12)]
    t, segs = 0.0, []
    for p, d in phones:
        segs.append(Segment(t, t + d, p))
        t += d
    return PhoneTrack(segs, source="<test>", format="csv", duration=t)


@pytest.fixture(scope="module")
def engine(head, drive, net):
    return Engine(head, JawDrive(drive), network=net)


def mm_error(approx, exact):
    d = np.linalg.norm(approx - exact, axis=-1) * 1000.0
    return float(np.sqrt(np.mean(d ** 2))), float(d.max())


@pytest.mark.parametrize("mode", ["exact", "compressed", "muscles"])
def test_each_mode_reproduces_the_frames_within_its_reported_error(engine, head, mode):
    report = {}
    b = bake.plan_speech(engine, head, track(), mode, keys=8, fps=24.0, seed=1, blink=False, head_motion=False,
                         report=report)
    D = b.perf.displacements
    assert report["frames"] == len(D) == b.curves.frames >= 15
    assert np.isfinite(D).all() and np.abs(D).max() > 1e-4         # the lips moved (m, p close them)
    if mode == "exact":
        assert b.basis is None and len(b.names) == len(D)
        assert report["rms_mm"] == 0.0
        return
    approx = np.einsum("fk,knd->fnd", b.weights, b.basis)
    rms, mx = mm_error(approx, D)
    assert rms == pytest.approx(report["rms_mm"], rel=1e-9, abs=1e-12)
    assert mx == pytest.approx(report["max_mm"], rel=1e-9, abs=1e-12)
    assert len(b.names) == report["keys"] == b.basis.shape[0]
    if mode == "compressed":
        # Eckart–Young: 8 keys are at least as good as any other rank-8 blend, e.g. the table's own K = 4 entry.
        table = {row["keys_asked"]: row for row in report["compressed_table"]}
        assert rms <= table[4]["rms_mm"] + 1e-12
        assert np.abs(b.weights).max() <= 1.0 + 1e-12


def test_unknown_mode_is_refused(engine, head):
    with pytest.raises(MimeticError, match="unknown bake mode 'fast'"):
        bake.plan_speech(engine, head, track(), "fast")


def test_static_pose_at_rest_is_the_rest(engine, head):
    assert mandible_transform(head, 0.0, 0.0) is None
    x = solve(engine, head, {}, 0.0, 0.0)
    assert np.abs(x - engine.network.rest).max() < 1e-6
    opened = solve(engine, head, {}, 0.2, 0.0)
    assert np.abs(opened - x).max() > 1e-3
    # The pose's mandible is the drive's only during its solve: later solves at rest are at rest again.
    assert engine.drive.mandible is None
    assert np.abs(engine.static_solve({"orbicularis_oris_lower": 1.0}) - solve(
        engine, head, {"orbicularis_oris_lower": 1.0}, 0.0, 0.0)).max() < 1e-9


def test_the_report_measures_the_lip_seal_at_every_bilabial(engine, head):
    """report["mouth"]["lip_contact"] per /p b m/ centre (core.speech.mouth: the 3-D gap between the lip contact
    lines over the middle 60 % of the mouth width, the open area in the front view) against lip_contact_rest, and
    the lip_gap_mm list outside checks read kept alongside. Targets of issue 14: <= 0.3 mm and <= 2 mm^2."""
    from mimetic.core.speech import mouth

    report = {}
    b = bake.plan_speech(engine, head, track(), "exact", fps=24.0, blink=False, head_motion=False, report=report)
    checks = report["mouth"]
    assert [c["phone"] for c in checks["lip_contact"]] == [c["phone"] for c in checks["lip_gap_mm"]] == ["m", "p"]
    rest = checks["lip_contact_rest"]
    assert rest["max"] > 4.0 and rest["open_area_mm2"] > 50.0          # measured 4.56 mm, 79.6 mm^2
    for c in checks["lip_contact"]:
        assert c["max"] <= 0.3 and c["median"] <= c["max"] and c["open_area_mm2"] <= 2.0, c
        # The report's figures are the measures on the frame at the phone's centre (independently recomputed).
        f = int(round(c["t"] * 24.0))
        gmax, _ = mouth.lip_contact_gap(head, b.perf.positions[f])
        assert c["max"] == pytest.approx(1e3 * gmax, abs=1e-9)


def test_the_muscles_modes_contact_keys_are_what_each_contact_adds_to_its_phone(engine, head):
    """A contact alone at rest shows nothing a line has (lips pressed from rest): its key is its phone's pose with it
    minus without (core.speech.performance.CONTACT_KEY_PHONES), which fits the frames better than the contact alone."""
    from mimetic.core.speech import coarticulation as co
    from mimetic.core.speech import performance as sp

    phones = [("sil", 0.2), ("m", 0.08), ("aa", 0.14), ("f", 0.08), ("uw", 0.14), ("p", 0.07), ("aa", 0.14),
              ("sil", 0.2)]
    t, segs = 0.0, []
    for p, d in phones:
        segs.append(Segment(t, t + d, p))
        t += d
    b = bake.plan_speech(engine, head, PhoneTrack(segs, "<test>", "csv", t), "muscles", fps=24.0, seed=1,
                         blink=False, head_motion=False)
    D = b.perf.displacements
    keys, full = sp.full_value_poses(engine)
    art = co.default_articulation()
    for name, phone in sp.CONTACT_KEY_PHONES.items():
        m, j = co.engine_params(art.target(phone))
        want = engine.static_solve({**m, name: 1.0}, jaw_rotation=j) - engine.static_solve({**m, name: 0.0},
                                                                                          jaw_rotation=j)
        assert np.allclose(keys[name], want, atol=1e-12) and full[name] == 1.0
    alone = dict(keys)
    for name in sp.CONTACT_KEY_PHONES:
        m, j = co.engine_params({name: 1.0})
        alone[name] = engine.static_solve(m, jaw_rotation=j) - engine.network.rest
    W = bake.linear_weights(b.curves.values, full)
    errors = {}
    for label, basis in (("corrective", keys), ("alone", alone)):
        approx = np.einsum("fk,knd->fnd", W, np.stack([basis[k] for k in full]))
        errors[label] = mm_error(approx, D)
    assert errors["corrective"][0] < errors["alone"][0] and errors["corrective"][1] < errors["alone"][1], errors
