"""The articulated tongue (core.anatomy.tongue_shapes, paper §4.1, issue 14 item 2) on the generic head, measured
brute force against its own teeth and palate: at each phone's target, with the jaw at that phone's opening, the tip
touches the alveolar ridge (/t/), lies between the incisal edges (/th/), the dorsum meets the palate (/k/); no tongue
vertex inside a tooth or the bone at the targets and half-way between any two of them; the volume kept; and the
coarticulated curves reach the targets at isolated phones."""

import numpy as np
import pytest

from mimetic.core.anatomy import tongue_shapes as ts
from mimetic.core.anatomy.jaw import rotation_matrix
from mimetic.core.errors import MimeticError
from mimetic.core.geometry.intersection import self_intersections
from mimetic.core.speech import coarticulation as co
from mimetic.core.speech.phones import Segment
from tests.brute_force import point_triangle_distances

MM = 1e-3


def winding(points, vertices, faces):
    """(q,) generalised winding numbers of points in a closed mesh (van Oosterom–Strackee solid angles): ~1 inside."""
    a, b, c = (vertices[faces[:, k]][None] - points[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
    det = np.einsum("ijk,ijk->ij", a, np.cross(b, c))
    dot = lambda x, y: np.einsum("ijk,ijk->ij", x, y)          # noqa: E731
    den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb
    return (2 * np.arctan2(det, den)).sum(axis=1) / (4 * np.pi)


def inside_count(points, mesh):
    lo, hi = mesh.vertices.min(0) - MM, mesh.vertices.max(0) + MM
    near = np.all((points > lo) & (points < hi), axis=1)
    return int((winding(points[near], mesh.vertices, mesh.faces) > 0.5).sum()) if near.any() else 0


class Jawed:
    """A part carried by the mandible at `rotation` rad (vertices about the head's TMJ axis)."""

    def __init__(self, mesh, head, rotation):
        R = rotation_matrix(head.tmj_axis, rotation)
        o = np.asarray(head.tmj_origin)
        self.vertices = (mesh.vertices - o) @ R.T + o
        self.faces = mesh.faces


@pytest.fixture(scope="module")
def parts():
    from mimetic.core.io.head_cache import shared_generic_head

    head = shared_generic_head()
    assert np.allclose(head.skull_to_head, np.eye(4))       # the skull frame is the head frame here
    return head, head.parts, ts.TongueRig(head.parts["tongue"].vertices)


def posed(head, rig, values, rotation):
    R = rotation_matrix(head.tmj_axis, rotation)
    o = np.asarray(head.tmj_origin)
    return (rig.shape(values) - o) @ R.T + o


def incisors(parts, jaw, fdi):
    m = parts[f"teeth_{jaw}"]
    return np.unique(m.faces[np.isin(m.attributes["tooth"], fdi)])


def jaw_of(phone):
    return co.default_articulation().target(phone)["jaw_rotation"]


def tongue_of(phone):
    return {k: v for k, v in co.default_articulation().target(phone).items() if k in ts.PARAMETERS}


def test_t_puts_the_tip_on_the_alveolar_ridge(parts):
    head, p, rig = parts
    v = posed(head, rig, tongue_of("t"), jaw_of("t"))
    front = rig.rest[:, 1] < rig.tip_y + 8 * MM                 # the blade's front 8 mm
    d = point_triangle_distances(v[front], p["cranium"].vertices, p["cranium"].faces)
    k = int(np.argmin(d))
    # The ridge: the palate's bone within 10 mm behind the most lingual point of the upper central incisors.
    lingual = p["teeth_upper"].vertices[incisors(p, "upper", (11, 21)), 1].max()
    assert d[k] <= 1.0 * MM                                      # 0.23 mm measured
    assert lingual < v[front][k, 1] < lingual + 10 * MM and abs(v[front][k, 0]) < 2 * MM
    # At rest the same blade is 16 mm below the palate.
    rest = point_triangle_distances(posed(head, rig, {}, 0.0)[front], p["cranium"].vertices, p["cranium"].faces)
    assert rest.min() > 10 * MM


def test_th_puts_the_tip_between_the_incisal_edges(parts):
    head, p, rig = parts
    rot = jaw_of("th")
    tip = posed(head, rig, tongue_of("th"), rot)[rig.tip_index()]
    upper = p["teeth_upper"].vertices[incisors(p, "upper", (11, 21))]
    lower = Jawed(p["teeth_lower"], head, rot).vertices[incisors(p, "lower", (31, 41))]
    upper_edge, lower_edge = upper[np.argmin(upper[:, 2])], lower[np.argmax(lower[:, 2])]
    # Height between the edges (upper -48.0, tip -48.1, lower -50.0 mm), and in front of the lower edge, behind
    # the upper one (-92.5, -94.4, -97.1 mm).
    assert lower_edge[2] < tip[2] < upper_edge[2]
    assert upper_edge[1] < tip[1] < lower_edge[1]


def test_k_raises_the_dorsum_to_the_palate(parts):
    head, p, rig = parts
    back = rig.rest[:, 1] > rig.tip_y + 15 * MM
    gap = {}
    for name, values, rot in (("rest", {}, 0.0), ("k", tongue_of("k"), jaw_of("k"))):
        v = posed(head, rig, values, rot)
        gap[name] = point_triangle_distances(v[back], p["cranium"].vertices, p["cranium"].faces).min()
    assert gap["k"] < 1.0 * MM < 6 * MM < gap["rest"]            # 0.54 vs 8.0 mm measured


def test_open_vowels_lower_the_body(parts):
    head, p, rig = parts
    d = rig.displacement("tongue_body_lower")
    assert tongue_of("aa")["tongue_body_lower"] == 1.0
    assert d[:, 2].min() == pytest.approx(-ts.BODY_DROP, rel=0.02) and np.all(d[:, 2] <= 0)
    assert np.abs(d[:, :2]).max() == 0.0


def _volume(v, f):
    t = v[f]
    return np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6


def test_no_tooth_or_bone_is_entered_and_the_volume_is_kept(parts):
    head, p, rig = parts
    faces = p["tongue"].faces
    v0 = _volume(rig.rest, faces)
    phones = ("t", "th", "k", "aa", "s", "sh", "iy", "uw", "r")
    poses = [(tongue_of(a), jaw_of(a)) for a in phones]
    # Half-way between the four contact targets, at the opening of either: the curves pass there.
    for a, b in (("t", "th"), ("t", "k"), ("th", "k"), ("aa", "t"), ("aa", "th"), ("aa", "k")):
        mix = {k: 0.5 * tongue_of(a).get(k, 0.0) + 0.5 * tongue_of(b).get(k, 0.0) for k in ts.PARAMETERS}
        poses += [(mix, jaw_of(a)), (mix, jaw_of(b))]
    for values, rot in poses:
        v = posed(head, rig, values, rot)
        entered = [inside_count(v, m) for m in (p["teeth_upper"], Jawed(p["teeth_lower"], head, rot), p["cranium"])]
        assert entered == [0, 0, 0], (values, rot)
        assert len(self_intersections(rig.shape(values), faces)) == 0
        # Shape keys blend linearly, which keeps volume only roughly between rest and full: at most +4.8 % measured
        # (half the dorsum raise: half its stretch with half its narrowing), -2.4 % (half the tip raise).
        assert abs(_volume(rig.shape(values), faces) / v0 - 1) < 0.06
    for name in ts.PARAMETERS:
        assert abs(_volume(rig.shape({name: 1.0}), faces) / v0 - 1) < 0.002   # full values: within 0.1 %


def test_the_shapes_are_checked():
    rig = ts.TongueRig(np.random.default_rng(0).normal(size=(40, 3)) * [0.01, 0.02, 0.005])
    with pytest.raises(MimeticError, match="outside"):
        rig.shape({"tongue_tip_raise": 1.5})
    with pytest.raises(MimeticError, match="unknown tongue parameter"):
        rig.shape({"tongue_curl": 1.0})
    with pytest.raises(MimeticError, match="too short"):
        ts.TongueRig(np.random.default_rng(0).normal(size=(40, 3)) * 0.001)


def test_coarticulated_tongue_curves_reach_the_targets_at_isolated_phones():
    segs = [Segment(0.0, 0.3, "sil"), Segment(0.3, 0.42, "t"), Segment(0.42, 0.7, "sil"), Segment(0.7, 0.82, "k"),
            Segment(0.82, 1.1, "sil"), Segment(1.1, 1.3, "aa"), Segment(1.3, 1.6, "sil"), Segment(1.6, 1.72, "th"),
            Segment(1.72, 2.0, "sil")]
    c = co.curves(segs, np.array([0.36, 0.76, 1.2, 1.66, 0.0]))
    assert c["tongue_tip_raise"][0] > 0.95 and c["tongue_dorsum_raise"][1] > 0.95
    assert c["tongue_body_lower"][2] > 0.95 and c["tongue_tip_forward"][3] > 0.95
    # /t/ between open vowels: its tip still reaches 0.9 of the ridge (alpha 5 over the vowels' 1).
    segs = [Segment(0.0, 0.15, "aa"), Segment(0.15, 0.23, "t"), Segment(0.23, 0.38, "aa")]
    c = co.curves(segs, np.array([0.19]))
    assert c["tongue_tip_raise"][0] > 0.9
    # The engine takes none of them.
    muscles, jaw = co.engine_params({"tongue_tip_raise": 1.0, "jaw_rotation": 0.04})
    assert muscles == {} and jaw == 0.04


def test_the_reports_tongue_reach_agrees_with_brute_force(parts, drive):
    """core.speech.tongue_reach (the bake report's tongue figures) against the brute-force distances above, held
    phones; then in a performance of /aa t aa k aa/ the report gives each /t/ and /k/ centre."""
    from mimetic.core.sim.engine import Engine
    from mimetic.core.speech.performance import SpeechOptions, mouth_checks, perform, speech_curves
    from mimetic.core.speech.phones import PhoneTrack
    from mimetic.core.speech.tongue_reach import TongueReach

    head, p, rig = parts
    reach = TongueReach(head)
    pal = p["cranium"]
    for phone, part, measure in (("t", reach.blade, reach.blade_to_palate), ("k", reach.dorsum,
                                                                             reach.dorsum_to_palate)):
        for values, rot in ((tongue_of(phone), jaw_of(phone)), ({}, 0.0)):
            brute = point_triangle_distances(posed(head, rig, values, rot)[part], pal.vertices, pal.faces).min()
            assert measure(values, rot) == pytest.approx(brute, abs=1e-9)
    assert reach.blade_to_palate(tongue_of("t"), jaw_of("t")) < 1.0 * MM < 10 * MM < reach.blade_to_palate({}, 0.0)
    segs, t = [], 0.0
    for ph, d in (("sil", 0.3), ("aa", 0.15), ("t", 0.08), ("aa", 0.15), ("k", 0.08), ("aa", 0.15), ("sil", 0.3)):
        segs.append(Segment(t, t + d, ph))
        t += d
    curves = speech_curves(PhoneTrack(segs, "<test>", "csv", t), SpeechOptions(blink=False, head_motion=False))
    perf = perform(Engine(head, drive), curves)
    try:
        tongue = mouth_checks(head, perf)["tongue"]
    finally:
        perf.close()
    (blade,), (dorsum,) = tongue["blade_to_palate_mm"], tongue["dorsum_to_palate_mm"]
    assert (blade["phone"], dorsum["phone"]) == ("t", "k")
    # Between open vowels the jaw is partly open at the consonants: closer than at rest, not on the palate.
    assert 0.0 < blade["value"] < 1e3 * reach.blade_to_palate({}, 0.0)
    assert 0.0 < dorsum["value"] < 1e3 * reach.dorsum_to_palate({}, 0.0)


def test_the_jaw_compensation_reaches_the_palate_in_running_speech_without_entering_it(parts):
    """Between open vowels the jaw is opened past a stop's own: the compensations (derived from the curves) bring the
    blade and the dorsum back toward the palate (the report's measure, core.speech.tongue_reach), and at no frame of
    the line does the tongue enter a tooth or the bone."""
    from mimetic.core.speech.performance import SpeechOptions, speech_curves
    from mimetic.core.speech.phones import PhoneTrack
    from mimetic.core.speech.tongue_reach import TongueReach

    head, p, _ = parts
    reach = TongueReach(head)
    segs, t = [], 0.0
    for ph, d in (("sil", 0.3), ("aa", 0.14), ("t", 0.06), ("ae", 0.14), ("k", 0.06), ("aa", 0.14), ("n", 0.06),
                  ("aa", 0.14), ("sil", 0.3)):
        segs.append(Segment(t, t + d, ph))
        t += d
    curves = speech_curves(PhoneTrack(segs, "<test>", "csv", t), SpeechOptions(blink=False, head_motion=False))
    assert set(curves.tongue) == set(ts.SHAPES)
    jaw = curves.values["jaw_rotation"]
    for seg, part in ((segs[2], "blade"), (segs[4], "dorsum"), (segs[6], "blade")):
        f = int(round(seg.centre * curves.fps))
        values = {k: float(v[f]) for k, v in curves.tongue.items()}
        plain = {k: v for k, v in values.items() if k in ts.PARAMETERS}
        measure = reach.blade_to_palate if part == "blade" else reach.dorsum_to_palate
        # Opened past the stops' own (/t n/ 0.04, /k/ 0.06 rad): measured 0.059, 0.082, 0.057 rad; the part then
        # 0.64, 0.81, 0.50 mm from the palate with the compensation, 1.79, 1.74, 1.51 mm without.
        assert jaw[f] > 0.055
        assert measure(values, jaw[f]) < 1.0 * MM < measure(plain, jaw[f])
    # Every frame (core's BVH winding numbers, checked against brute force in tests/core/test_proximity.py).
    from mimetic.core.geometry.proximity import winding_numbers

    for f in range(curves.frames):
        rot = float(jaw[f])
        v = reach.tongue({k: float(x[f]) for k, x in curves.tongue.items()}, rot)
        for m in (p["teeth_upper"], Jawed(p["teeth_lower"], head, rot), p["cranium"]):
            assert not (winding_numbers(m.vertices, m.faces, v) > 0.5).any(), f
    with pytest.raises(MimeticError, match="hinge"):
        ts.TongueRig(p["tongue"].vertices).shape({"tongue_tip_jaw": 0.1})
