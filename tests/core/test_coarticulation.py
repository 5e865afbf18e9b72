"""Coarticulation (core.speech.coarticulation, paper §5.2, Cohen & Massaro 1993): the dominance-weighted curves against
hand computations, the paper's "coin"/"cow" example, fast vs slow speech, the data file and its validation, the visemes,
and the shipped targets posed on the generic head with the real muscle drive and measured with core.speech.mouth."""

import math
import re
import time
import tracemalloc

import numpy as np
import pytest

from mimetic.core.errors import MimeticError
from mimetic.core.speech import coarticulation as co
from mimetic.core.speech import mouth, phones, visemes
from mimetic.core.speech.phones import Segment

MM = 1e-3
P = len(co.PARAMETERS)
PROT_U = "orbicularis_oris_upper.protrusion"
PROT_L = "orbicularis_oris_lower.protrusion"


def _sequence(names, durations, start=0.0):
    out, t = [], start
    for i, (p, d) in enumerate(zip(names, durations)):
        out.append(Segment(t, t + d, p, p, i + 1))
        t += d
    return out


def _articulation(rows):
    """An Articulation over the given phones: phone -> (targets (P,), alpha, theta_before, theta_after, c)."""
    names = tuple(rows)
    T = np.array([rows[n][0] for n in names], float)
    dom = [np.array([[rows[n][k]] * P for n in names], float) for k in range(1, 5)]
    return co.Articulation(names, T, *dom, source="<test>")


def _brute_force(segments, times, art):
    """Σ D T / Σ D over every segment at every time, straight from the formula (no windowing, no normalisation)."""
    rows = np.array([art.phones.index(s.phone) for s in segments])
    centre = np.array([s.centre for s in segments])
    tau = np.asarray(times)[None, :] - centre[:, None]                       # (s, t)
    out = {}
    for p, name in enumerate(co.PARAMETERS):
        theta = np.where(tau < 0, art.theta_before[rows, p][:, None], art.theta_after[rows, p][:, None])
        D = art.alpha[rows, p][:, None] * np.exp(-theta * np.abs(tau) ** art.c[rows, p][:, None])
        out[name] = (D * art.targets[rows, p][:, None]).sum(0) / D.sum(0)
    return out


# --- the model ----------------------------------------------------------------------------------------------------

def test_a_single_segment_gives_its_target_everywhere():
    art = co.default_articulation()
    t = np.linspace(-2.0, 3.0, 5001)
    for phone in ("uw", "m", "aa", "sil"):
        c = co.curves([Segment(0.3, 0.42, phone)], t)
        for name, value in art.target(phone).items():
            assert np.array_equal(c[name], np.full(len(t), value)), (phone, name)


def test_two_segments_by_hand():
    # /a/ (centre 0.1 s) and /b/ (centre 0.3 s): at a's centre D_a = α_a = 1 and D_b = α_b e^(-θ_before,b · 0.2);
    # at b's centre D_b = α_b = 2 and D_a = e^(-θ_after,a · 0.2^c).
    ta, tb = np.linspace(0.0, 0.7, P), np.linspace(1.0, 0.3, P)
    art = _articulation({"aa": (ta, 1.0, 4.0, 6.0, 1.0), "b": (tb, 2.0, 5.0, 3.0, 1.0)})
    segs = [Segment(0.0, 0.2, "aa"), Segment(0.2, 0.4, "b")]
    c = co.curves(segs, np.array([0.1, 0.3]), art)
    w_b = 2.0 * math.exp(-5.0 * 0.2)
    w_a = 1.0 * math.exp(-6.0 * 0.2)
    for p, name in enumerate(co.PARAMETERS):
        assert c[name][0] == pytest.approx((ta[p] + w_b * tb[p]) / (1.0 + w_b), rel=1e-13)
        assert c[name][1] == pytest.approx((w_a * ta[p] + 2.0 * tb[p]) / (w_a + 2.0), rel=1e-13)
    # The exponent c: |τ|^c with c = 2.
    art2 = _articulation({"aa": (ta, 1.0, 4.0, 6.0, 2.0), "b": (tb, 2.0, 5.0, 3.0, 2.0)})
    c2 = co.curves(segs, np.array([0.1]), art2)
    w_b2 = 2.0 * math.exp(-5.0 * 0.2 ** 2)
    j = co.PARAMETERS.index("jaw_rotation")
    assert c2["jaw_rotation"][0] == pytest.approx((ta[j] + w_b2 * tb[j]) / (1 + w_b2), rel=1e-13)


def test_curves_are_continuous_bounded_and_match_the_formula():
    art = co.default_articulation()
    rng = np.random.default_rng(7)
    names = ["sil"] + list(rng.choice(phones.INVENTORY[1:], size=60)) + ["sil"]
    segs = _sequence(names, rng.uniform(0.04, 0.2, size=len(names)))
    T = segs[-1].end
    t = np.arange(-0.5, T + 0.5, 1e-4)
    c = co.curves(segs, t, art)
    ref = _brute_force(segs, t, art)
    rows = [art.phones.index(s.phone) for s in segs]
    for p, name in enumerate(co.PARAMETERS):
        lo, hi = art.targets[rows, p].min(), art.targets[rows, p].max()
        assert np.all(c[name] >= lo - 1e-12) and np.all(c[name] <= hi + 1e-12), name
        assert np.abs(c[name] - ref[name]).max() <= 1e-9 * max(hi - lo, 1.0), name
        # Continuity: steps of 0.1 ms change a curve by little, and halving the step halves the largest change
        # (a jump would not shrink).
        d1 = np.abs(np.diff(c[name])).max()
        d2 = np.abs(np.diff(c[name][::2])).max()
        assert d1 <= 0.01 * max(hi - lo, 1e-9), name
        assert d1 <= 0.55 * d2 + 1e-15, name
    # Times in any order give the same values.
    perm = rng.permutation(len(t))
    shuffled = co.curves(segs, t[perm], art)
    assert np.array_equal(shuffled["jaw_rotation"], c["jaw_rotation"][perm])


def test_long_pauses_do_not_underflow():
    segs = _sequence(["aa", "sil", "uw"], [0.1, 30.0, 0.1])
    t = np.array([0.05, 15.1, 30.1 + 0.05])
    c = co.curves(segs, t)
    assert np.all(np.isfinite(c["jaw_rotation"]))
    assert c["jaw_rotation"][1] == pytest.approx(0.0, abs=1e-12)     # deep in the pause: the rest
    assert c["jaw_rotation"][0] == pytest.approx(0.17, abs=1e-6)


def test_ten_seconds_at_1khz_is_fast_and_small():
    rng = np.random.default_rng(3)
    names = list(rng.choice(phones.INVENTORY, size=130))
    segs = _sequence(names, rng.uniform(0.05, 0.12, size=len(names)))
    t = np.arange(0.0, segs[-1].end, 1e-3)
    assert len(t) > 10_000
    co.curves(segs, t[:10])
    tracemalloc.start()
    t0 = time.perf_counter()
    c = co.curves(segs, t)
    elapsed = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert elapsed < 1.0                               # ~0.07 s measured
    # Bytes; the full segments × times matrix alone would take 12 MB per parameter (the chunked arrays scale with the
    # parameters too: 20 MB for the 8 of the face, 25.7 MB measured with the tongue's 4 more).
    assert peak < 2.5e6 * P
    assert all(v.shape == t.shape and v.dtype == np.float64 for v in c.values())


def test_coin_is_rounded_during_its_k_and_cow_is_not():
    # Paper §5.2: "In 'coin', the lip rounding for the /ɔɪ/ does not begin with the 'o' but already with the 'c',
    # whereas the /aʊ/ in 'cow' does not affect the shape of the lips for the 'c'." Equal timings.
    coin = _sequence(["sil", "k", "oy", "n", "sil"], [0.2, 0.08, 0.2, 0.08, 0.2])
    cow = _sequence(["sil", "k", "aw", "sil"], [0.2, 0.08, 0.2, 0.28])
    at_k = np.array([coin[1].centre])
    a, b = co.curves(coin, at_k), co.curves(cow, at_k)
    oy = co.default_articulation().target("oy")
    for name in (PROT_U, PROT_L):
        # Measured: 52 % of the /oy/'s protrusion target in "coin", 1.4 % in "cow" (ratio ~38).
        assert a[name][0] > 0.375 * oy[name]
        assert a[name][0] > 10 * b[name][0]
    assert a["orbicularis_oris_upper"][0] > 0.25 and b["orbicularis_oris_upper"][0] < 0.02


def test_fast_speech_reaches_targets_less():
    # The same phones at half the durations: the consonant's (or middle vowel's) excursion from its neighbours'
    # target is smaller. A strongly dominant consonant (/m/ on the jaw, alpha 20) holds its target nearly as well
    # (measured 0.169 -> 0.165 rad); comparable dominances lose much more (/uh/ between /iy/s: 0.255 -> 0.172 of its
    # 0.3; /uw/, dominant for rounding at alpha 3, 0.94 -> 0.80 of its 1.0).
    art = co.default_articulation()
    cases = ((["sil", "aa", "m", "aa", "sil"], "jaw_rotation", 0.01),
             (["sil", "aa", "k", "aa", "sil"], "jaw_rotation", 0.1),
             (["sil", "iy", "w", "iy", "sil"], PROT_U, 0.05),
             (["sil", "uw", "s", "uw", "sil"], PROT_L, 0.15),
             (["sil", "iy", "uh", "iy", "sil"], PROT_U, 0.25),
             (["sil", "iy", "uw", "iy", "sil"], PROT_U, 0.1))
    for names, name, loss in cases:
        vowel = art.target(names[1])[name]
        durations = np.array([0.25, 0.16, 0.09, 0.16, 0.25])
        peaks = []
        for scale in (1.0, 0.5):
            segs = _sequence(names, durations * scale)
            t = np.linspace(segs[2].start, segs[2].end, 201)
            peaks.append(np.abs(co.curves(segs, t, art)[name] - vowel).max())
        middle = abs(art.target(names[2])[name] - vowel)
        assert peaks[0] <= middle and peaks[1] < (1 - loss) * peaks[0], (names, peaks)


def test_engine_params_expand_the_bilateral_muscles():
    muscles, jaw = co.engine_params({"buccinator": 0.4, PROT_U: -0.5, "jaw_rotation": 0.1})
    assert muscles == {"buccinator_L": 0.4, "buccinator_R": 0.4, PROT_U: -0.5}
    assert jaw == 0.1
    from mimetic.core.anatomy.muscles import load_muscle_set
    from mimetic.core.sim.engine import LIP_ROUND, LIP_SEAL, LIP_TEETH
    # The muscles and the contacts (the lips' seal and rounding, the lip on the teeth), which the engine takes from
    # the same dict.
    assert (co.LIP_SEAL, co.LIP_TEETH, co.LIP_ROUND) == (LIP_SEAL, LIP_TEETH, LIP_ROUND)
    known = set(load_muscle_set().parameter_names()) | {LIP_SEAL, LIP_TEETH, LIP_ROUND}
    full, _ = co.engine_params(co.default_articulation().target("uw"))
    assert set(full) <= known and len(full) == 4 + 2 * 3 + 3
    with pytest.raises(MimeticError, match="unknown coarticulation parameter 'smile'"):
        co.engine_params({"smile": 1.0})
    with pytest.raises(MimeticError, match=r"'buccinator' = 1.5 is outside \[0, 1\]"):
        co.engine_params({"buccinator": 1.5})


def test_segments_are_checked():
    with pytest.raises(MimeticError, match=r"line 3 \('q'\): 'q' is not a canonical phone"):
        co.curves([Segment(0, 0.1, "q", "q", 3)], np.zeros(2))
    with pytest.raises(MimeticError, match="must end after it starts"):
        co.curves([Segment(0.2, 0.1, "aa")], np.zeros(2))
    with pytest.raises(MimeticError, match="no segments"):
        co.curves([], np.zeros(2))


# --- the data file ------------------------------------------------------------------------------------------------

def test_the_shipped_file_covers_every_phone_in_range():
    art = co.load_articulation()
    assert art.phones == phones.INVENTORY and art.targets.shape == (len(phones.INVENTORY), P)
    for p, name in enumerate(co.PARAMETERS):
        lo, hi = co.RANGES[name]
        assert np.all((art.targets[:, p] >= lo) & (art.targets[:, p] <= hi)), name
    assert np.all(art.alpha > 0) and np.all(art.theta_before >= 0) and np.all(art.c > 0)
    assert np.all(art.targets[art.row("sil")] == 0.0)
    # Overrides: /m/ dominates the lips and the jaw, /k/ leaves the lips to its neighbours.
    m, k = art.row("m"), art.row("k")
    assert art.alpha[m, co.PARAMETERS.index("orbicularis_oris_upper")] == 20.0
    assert art.alpha[k, co.PARAMETERS.index(PROT_U)] == 0.1 and art.alpha[k, co.PARAMETERS.index("jaw_rotation")] == 1.0


SHIPPED = co.DEFAULT_ARTICULATION.read_text(encoding="utf-8")


def _edit(phone, old, new):
    """The shipped text with `old` replaced by `new` inside [phone.<phone>]; returns (text, 1-based line of new)."""
    start = SHIPPED.index(f"[phone.{phone}]\n")
    i = SHIPPED.index(old, start)
    text = SHIPPED[:i] + new + SHIPPED[i + len(old):]
    return text, text[:i].count("\n") + 1


@pytest.mark.parametrize("phone, old, new, field, message", [
    ("aa", "alpha = 1.0", "alpha = 0.0", "alpha", "must be greater than 0"),
    ("aa", "alpha = 1.0", "alpha = \"big\"", "alpha", "must be a number"),
    ("k", "theta_before = 25.0", "theta_before = -1.0", "theta_before", "must not be negative"),
    ("iy", "c = 1.0", "c = 0", "c", "must be greater than 0"),
    ("uw", "orbicularis_oris_upper = 0.9", "orbicularis_oris_upper = 1.2", "targets.orbicularis_oris_upper",
     r"target 1.2 is outside \[0, 1\]"),
    ("uw", '"orbicularis_oris_lower.protrusion" = 1.0', '"orbicularis_oris_lower.protrusion" = -1.5',
     "targets.orbicularis_oris_lower.protrusion", r"target -1.5 is outside \[-1, 1\]"),
    ("aa", "jaw_rotation = 0.17", "jaw_rotation = 0.9", "targets.jaw_rotation",
     r"target 0.9 rad is outside \[0, 0.5585\]"),
    ("aa", "jaw_rotation = 0.17", "jaw_rotation = -0.01", "targets.jaw_rotation", "is outside"),
    ("aa", "jaw_rotation = 0.17", "jaw = 0.17", "targets.jaw", "unknown parameter"),
    ("m", "dominance.jaw_rotation = { alpha = 20.0 }", "dominance.jaw_rotation = { alpha = -2.0 }",
     "dominance.jaw_rotation.alpha", "must be greater than 0"),
    ("m", "dominance.jaw_rotation = { alpha = 20.0 }", "dominance.jaw_rotation = { beta = 2.0 }",
     "dominance.jaw_rotation.beta", "unknown field"),
    ("f", "c = 1.0", "", None, "missing field 'c'"),
])
def test_bad_files_name_the_file_line_phone_and_field(tmp_path, phone, old, new, field, message):
    text, line = _edit(phone, old, new)
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(MimeticError) as e:
        co.load_articulation(path)
    msg = str(e.value)
    assert str(path) in msg and f"phone '{phone}'" in msg and re.search(message, msg), msg
    if field is not None:
        assert f"field '{field}'" in msg and f"{path}:{line}:" in msg, msg


def test_unknown_and_missing_phones(tmp_path):
    path = tmp_path / "extra.toml"
    path.write_text(SHIPPED + "\n[phone.q]\nalpha = 1.0\ntheta_before = 1.0\ntheta_after = 1.0\nc = 1.0\n",
                    encoding="utf-8")
    line = path.read_text().splitlines().index("[phone.q]") + 1
    with pytest.raises(MimeticError, match=re.escape(f"{path}:{line}: phone 'q': unknown phone")):
        co.load_articulation(path)
    start = SHIPPED.index("[phone.zh]\n")
    end = SHIPPED.index("[phone.", start + 5)
    path.write_text(SHIPPED[:start] + SHIPPED[end:], encoding="utf-8")
    with pytest.raises(MimeticError, match=re.escape(f"{path}: missing phone zh")):
        co.load_articulation(path)
    path.write_text("[phone.aa\n", encoding="utf-8")
    with pytest.raises(MimeticError, match="not a valid TOML"):
        co.load_articulation(path)
    with pytest.raises(MimeticError, match="not found"):
        co.load_articulation(tmp_path / "absent.toml")


# --- visemes ------------------------------------------------------------------------------------------------------

def test_visemes_cover_every_phone_once():
    assert visemes.NAMES == ("sil", "PP", "FF", "TH", "DD", "kk", "CH", "SS", "nn", "RR", "aa", "E", "ih", "oh", "ou")
    covered = [p for v in visemes.VISEMES for p in v.phones]
    assert sorted(covered) == sorted(phones.INVENTORY) and len(covered) == len(set(covered))
    assert visemes.viseme_of("b").name == "PP" and visemes.viseme_of("ng").name == "nn"
    art = co.default_articulation()
    for v in visemes.VISEMES:
        assert visemes.viseme_params(v.name) == co.engine_params(art.target(v.representative))
    muscles, jaw = visemes.viseme_params("aa")
    assert jaw == art.target("aa")["jaw_rotation"] > 0.1
    with pytest.raises(MimeticError, match="unknown viseme 'AA'"):
        visemes.viseme_params("AA")
    with pytest.raises(MimeticError, match="not a canonical phone"):
        visemes.viseme_of("q")


# --- the targets on the generic head ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def posed():
    """phone -> (skin positions (n, 3) m, jaw rotation rad) of every phone held alone, and the Mouth."""
    from mimetic.core.io.head_cache import shared_generic_head as generic_head
    from mimetic.core.sim.engine import Engine
    from mimetic.core.sim.muscle_drive import build_drive

    head = generic_head()
    engine = Engine(head, build_drive(head))
    art = co.default_articulation()
    out = {}
    for phone in phones.INVENTORY:
        muscles, jaw = co.engine_params(art.target(phone))
        out[phone] = (engine.static_solve(muscles, jaw_rotation=jaw), jaw)
        assert engine.stats.static["converged"], phone
    return out, mouth.mouth_of(head)


def test_bilabials_close_the_lips(posed):
    poses, m = posed
    # Measured 0.00 mm for /p b m/ with the lip contact (rest 2.39 mm), see the TOML; speech stays under 1 mm.
    for phone in ("p", "b", "m"):
        assert mouth.lip_gap(m, poses[phone][0]) <= 0.7 * MM, phone
    assert mouth.lip_gap(m, poses["sil"][0]) > 2.0 * MM


def test_labiodentals_bring_the_lower_lip_to_the_upper_teeth(posed):
    poses, m = posed
    rest = mouth.lower_lip_to_upper_teeth(m, poses["sil"][0])
    for phone in ("f", "v"):
        # Threshold 1.5 mm from the incisal edges (measured 0.83 mm; 6.64 mm at rest).
        d = mouth.lower_lip_to_upper_teeth(m, poses[phone][0])
        assert 0.0 <= d <= 1.5 * MM and d < rest - 4 * MM, phone


def test_rounded_phones_protrude_and_iy_spreads(posed):
    poses, m = posed
    neutral = poses["sil"][0]
    for phone in ("uw", "ow", "w"):
        # Measured 2.0, 1.6 and 2.1 mm forward.
        assert mouth.lip_protrusion(m, poses[phone][0], neutral) > 1.2 * MM, phone
        assert mouth.mouth_width(m, poses[phone][0]) < mouth.mouth_width(m, neutral) - 4 * MM, phone
    # Measured 51.7 mm vs 50.0 mm at rest.
    assert mouth.mouth_width(m, poses["iy"][0]) > mouth.mouth_width(m, neutral) + 1.0 * MM


def test_open_vowels_open_the_jaw_most(posed):
    poses, m = posed
    open_vowels = ("aa", "ae", "ao", "aw", "ay")
    others = ("iy", "uw") + phones.CONSONANTS
    least_open = min(poses[p][1] for p in open_vowels)
    assert least_open > max(poses[p][1] for p in others)
    skin = {p: mouth.jaw_opening(m, poses[p][0]) for p in open_vowels + others}
    assert min(skin[p] for p in open_vowels) > max(skin[p] for p in others)
    assert skin["aa"] > skin["iy"] + 10 * MM          # measured 15.7 vs 3.1 mm
