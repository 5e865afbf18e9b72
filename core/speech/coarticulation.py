"""Coarticulation: timed phones in, articulator parameter curves out (paper §5.2, after Cohen & Massaro 1993).

Every segment s (a timed phone, core.speech.phones.Segment) has for each articulator parameter p a target T[s, p] — the
value p takes when the phone is held in isolation — and a dominance function over time

    D[s, p](τ) = α · exp(-θ · |τ|^c),   τ = t - (centre of s),   θ = θ_before for τ < 0 (anticipatory: the gesture
                                                                  starts before the segment), θ_after for τ > 0
                                                                  (carry-over)

(Cohen & Massaro 1993, dominance function). Each parameter's curve is the dominance-weighted mean of the targets,

    curve_p(t) = Σ_s D[s, p](t) · T[s, p] / Σ_s D[s, p](t),

so targets are hardly ever fully reached and neighbouring gestures overlap: a phone with low dominance over a
parameter lets its neighbours' values show through (the /k/ of "coin" is rounded by the /ɔɪ/, the /k/ of "cow" is not),
and in fast speech — shorter segments, centres closer together — the dominances overlap more, so the targets are
reached less, with no special case.

The parameters (the paper's "contraction and protrusion parameters for five decisive muscles around the mouth plus
the jaw rotation angle"), on the default muscle set (core/data/muscles.toml):

    orbicularis_oris_upper              contraction of the upper lip's sphincter, [0, 1] (rounds, narrows)
    orbicularis_oris_upper.protrusion   its protrusion, [-1, 1] (forward; negative tucks the lip in)
    orbicularis_oris_lower              contraction of the lower lip's sphincter, [0, 1]
    orbicularis_oris_lower.protrusion   its protrusion, [-1, 1]
    buccinator                          buccinator_L and _R together, [0, 1]: spreads the lips
    levator_labii_superioris            levator_labii_superioris_L and _R together, [0, 1]: raises the upper lip
    depressor_labii_inferioris          depressor_labii_inferioris_L and _R together, [0, 1]: lowers the lower lip
    lip_seal                            the lips pressed together, [0, 1]: the engine's lip contact
                                        (core.sim.lip_contact) pulls their contact lines onto one (bilabial closure)
    lip_teeth                           the lower lip against the upper incisors, [0, 1]: the engine's lip–teeth
                                        contact (core.sim.lip_teeth) puts its edge on their incisal edges (/f v/)
    lip_round                           the lips rounded, [0, 1]: the lip contact presses their lateral parts
                                        together and leaves the middle open (a round opening, /uw ow w/)
    jaw_rotation                        radians of opening about the TMJ axis, [0, core.anatomy.jaw.ROTATION_RANGE max]

and the tongue's (core.anatomy.tongue_shapes, JALI-style; not engine parameters: they shape the tongue mesh, in the
tongue's frame carried by the jaw):

    tongue_tip_raise                    [0, 1]: the tip up to the alveolar ridge (/t d n l/)
    tongue_tip_forward                  [0, 1]: the tip forward between the incisors (/th dh/)
    tongue_dorsum_raise                 [0, 1]: the back of the tongue up to the palate (/k g ng/)
    tongue_body_lower                   [0, 1]: the body low in the mouth (open vowels)

Targets and dominances live in core/data/coarticulation.toml (users can edit it; see its header). `curves` evaluates
the curves vectorised, in chunks of times with only the segments whose dominance matters there (module constant
TRUNCATION: the bound is stated at `curves`).
"""

import math
import os
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ..anatomy.jaw import ROTATION_RANGE
from ..anatomy.tongue_shapes import PARAMETERS as TONGUE_PARAMETERS
from ..errors import MimeticError
from . import phones
from .phones import Segment

DEFAULT_ARTICULATION = Path(__file__).parents[1] / "data" / "coarticulation.toml"

BILATERAL = ("buccinator", "levator_labii_superioris", "depressor_labii_inferioris")
# The lip contact's seal and the lip–teeth contact (core.sim.engine.LIP_SEAL, LIP_TEETH): go to the engine with the
# muscles.
LIP_SEAL = "lip_seal"
LIP_TEETH = "lip_teeth"
LIP_ROUND = "lip_round"
# What the face engine takes (engine_params); the tongue's parameters follow them.
ENGINE_PARAMETERS = ("orbicularis_oris_upper", "orbicularis_oris_upper.protrusion", "orbicularis_oris_lower",
                     "orbicularis_oris_lower.protrusion", *BILATERAL, LIP_SEAL, LIP_TEETH, LIP_ROUND, "jaw_rotation")
PARAMETERS = ENGINE_PARAMETERS + TONGUE_PARAMETERS
# Allowed target range of each parameter.
RANGES = {p: ((-1.0, 1.0) if p.endswith(".protrusion") else (0.0, 1.0)) for p in PARAMETERS}
RANGES["jaw_rotation"] = (0.0, float(ROTATION_RANGE[1]))
DOMINANCE_FIELDS = ("alpha", "theta_before", "theta_after", "c")

# A segment is left out of a chunk of times where its dominance is below TRUNCATION times the largest one there.
TRUNCATION = 1e-12
# Times evaluated together: the (parameters, segments in reach, CHUNK) arrays stay small.
CHUNK = 1024


@dataclass(frozen=True)
class Articulation:
    """Targets and dominance functions of every canonical phone.

    phones: tuple of phone names (core.speech.phones.INVENTORY order). targets, alpha, theta_before, theta_after, c:
    (n_phones, len(PARAMETERS)) float64 each — targets in the parameters' units (RANGES), α > 0 dimensionless,
    θ ≥ 0 in 1/s^c (τ in seconds), c > 0. source: the file they were read from.
    """

    phones: tuple[str, ...]
    targets: np.ndarray
    alpha: np.ndarray
    theta_before: np.ndarray
    theta_after: np.ndarray
    c: np.ndarray
    source: str = ""

    def row(self, phone: str) -> int:
        """The row of a phone in the arrays; MimeticError for a phone the articulation does not have."""
        try:
            return self.phones.index(phone)
        except ValueError:
            raise MimeticError(f"{self.source or 'articulation'}: no phone '{phone}'") from None

    def target(self, phone: str) -> dict[str, float]:
        """name -> value: the parameters of `phone` held in isolation."""
        return dict(zip(PARAMETERS, self.targets[self.row(phone)].tolist()))


# --- the data file ------------------------------------------------------------------------------------------------

def _line_of(lines, phone, *keys):
    """1-based line of a phone's table, or of the key path `keys` inside it (each key searched from the line of the
    one before: "dominance", "jaw_rotation", "alpha"); the last line found when a key is not; 0 without the table."""
    header = re.compile(r'^\s*\[\s*phone\s*\.\s*"?' + re.escape(phone) + r'"?\s*[\].]')
    start = next((i for i, s in enumerate(lines) if header.match(s)), None)
    if start is None:
        return 0
    end = next((i for i in range(start + 1, len(lines))
                if lines[i].lstrip().startswith("[") and not header.match(lines[i])), len(lines))
    found = start
    for key in keys:
        k = re.escape(key)
        # The key exactly, quoted or bare, as a key: `key =`, `key.sub`, `[... .key]`, `{ key = ...`.
        token = re.compile(r'(?:^|[\s{,.\[])(?:"' + k + r'"|(?<![\w"])' + k + r'(?![\w"]))\s*(?:=|\]|\.)')
        hit = next((i for i in range(found, end) if token.search(lines[i].split("#", 1)[0])), None)
        if hit is None:
            break
        found = hit
    return found + 1


def _number(value, what):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MimeticError(f"{what}: must be a number, got {value!r}")
    return float(value)


def load_articulation(path: str | os.PathLike[str] | None = None) -> Articulation:
    """Read and validate a coarticulation file (TOML; default core/data/coarticulation.toml).

    Every phone of core.speech.phones.INVENTORY needs a [phone.<name>] table with alpha, theta_before, theta_after and
    c, an optional `targets` table (parameter -> value; parameters left out are 0, relaxed) and optional
    `dominance.<parameter>` tables overriding any of the four for one parameter. Errors name the file, the line,
    the phone and the field. Returns an Articulation.
    """
    path = Path(path) if path is not None else DEFAULT_ARTICULATION
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MimeticError(f"{path}: coarticulation file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MimeticError(f"{path}: cannot read the coarticulation file ({e})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise MimeticError(f"{path}: not a valid TOML coarticulation file ({e})") from None
    lines = text.splitlines()
    table = data.get("phone")
    if not isinstance(table, dict) or not table:
        raise MimeticError(f"{path}: no [phone.<name>] tables")

    def at(phone, *keys):
        """'FILE:LINE: phone 'x', field 'a.b'' for the key path keys."""
        line = _line_of(lines, phone, *keys)
        field = f", field '{'.'.join(keys)}'" if keys else ""
        return (f"{path}:{line}" if line else f"{path}") + f": phone '{phone}'" + field

    def dominance(entry, phone, base, *prefix):
        out = []
        for i, name in enumerate(DOMINANCE_FIELDS):
            if name not in entry:
                if base is None:
                    raise MimeticError(f"{at(phone)}: missing field '{name}'")
                out.append(base[i])
                continue
            v = _number(entry[name], at(phone, *prefix, name))
            if name in ("alpha", "c") and not v > 0:
                raise MimeticError(f"{at(phone, *prefix, name)}: must be greater than 0, got {v:g}")
            if name.startswith("theta") and v < 0:
                raise MimeticError(f"{at(phone, *prefix, name)}: must not be negative, got {v:g}")
            out.append(v)
        return out

    for phone in table:
        if phone not in phones.INVENTORY:
            raise MimeticError(f"{at(phone)}: unknown phone (the canonical phones, core.speech.phones.INVENTORY, are "
                               f"{', '.join(phones.INVENTORY)})")
    missing = [p for p in phones.INVENTORY if p not in table]
    if missing:
        raise MimeticError(f"{path}: missing phone{'s' if len(missing) > 1 else ''} {', '.join(missing)} (every "
                           f"phone of core.speech.phones.INVENTORY needs a [phone.<name>] table)")
    known = DOMINANCE_FIELDS + ("targets", "dominance", "note")
    n, k = len(phones.INVENTORY), len(PARAMETERS)
    targets = np.zeros((n, k))
    dom = np.zeros((len(DOMINANCE_FIELDS), n, k))
    for i, phone in enumerate(phones.INVENTORY):
        entry = table[phone]
        if not isinstance(entry, dict):
            raise MimeticError(f"{at(phone)}: must be a table ([phone.{phone}])")
        for key in entry:
            if key not in known:
                raise MimeticError(f"{at(phone, key)}: unknown field (known: {', '.join(known)})")
        base = dominance(entry, phone, None)
        dom[:, i, :] = np.array(base)[:, None]
        tgt = entry.get("targets", {})
        if not isinstance(tgt, dict):
            raise MimeticError(f"{at(phone, 'targets')}: must be a table of parameter = value")
        for p, v in tgt.items():
            if p not in PARAMETERS:
                raise MimeticError(f"{at(phone, 'targets', p)}: unknown parameter (known: {', '.join(PARAMETERS)})")
            v = _number(v, at(phone, "targets", p))
            lo, hi = RANGES[p]
            if not lo <= v <= hi:
                unit = " rad" if p == "jaw_rotation" else ""
                raise MimeticError(f"{at(phone, 'targets', p)}: target {v:g}{unit} is outside [{lo:g}, {hi:.4g}]{unit}")
            targets[i, PARAMETERS.index(p)] = v
        over = entry.get("dominance", {})
        if not isinstance(over, dict):
            raise MimeticError(f"{at(phone, 'dominance')}: must hold one table per parameter")
        for p, sub in over.items():
            if p not in PARAMETERS:
                raise MimeticError(f"{at(phone, 'dominance', p)}: unknown parameter (known: "
                                   f"{', '.join(PARAMETERS)})")
            if not isinstance(sub, dict):
                raise MimeticError(f"{at(phone, 'dominance', p)}: must be a table of {', '.join(DOMINANCE_FIELDS)}")
            for key in sub:
                if key not in DOMINANCE_FIELDS:
                    raise MimeticError(f"{at(phone, 'dominance', p, key)}: unknown field (known: "
                                       f"{', '.join(DOMINANCE_FIELDS)})")
            dom[:, i, PARAMETERS.index(p)] = dominance(sub, phone, base, "dominance", p)
    return Articulation(phones.INVENTORY, targets, *dom, source=str(path))


@lru_cache(maxsize=4)
def _cached(path, mtime_ns, size):
    return load_articulation(path)


def default_articulation() -> Articulation:
    """The shipped articulation, read again only when the file changed."""
    st = DEFAULT_ARTICULATION.stat()
    return _cached(DEFAULT_ARTICULATION, st.st_mtime_ns, st.st_size)


# --- curves -------------------------------------------------------------------------------------------------------

def _segment_arrays(segments, art):
    rows, centres = [], []
    for i, s in enumerate(segments):
        at = f"line {s.line}" if getattr(s, "line", 0) else f"segment {i + 1}"
        if not (math.isfinite(s.start) and math.isfinite(s.end)) or not s.end > s.start:
            raise MimeticError(f"{at} ('{s.label or s.phone}'): a segment must end after it starts, got "
                               f"{s.start:g}-{s.end:g} s")
        if s.phone not in art.phones:
            if s.phone in phones.INVENTORY:
                raise MimeticError(f"{at} ('{s.label or s.phone}'): {art.source or 'the articulation'} has no "
                                   f"phone '{s.phone}'")
            raise MimeticError(f"{at} ('{s.label or s.phone}'): '{s.phone}' is not a canonical phone "
                               f"(core.speech.phones.INVENTORY)")
        rows.append(art.phones.index(s.phone))
        centres.append(0.5 * (s.start + s.end))
    return np.array(rows, np.int64), np.array(centres)


def _log_dominance(log_alpha, theta_before, theta_after, c, tau):
    """log D for parameters × segments (p, k) arrays and offsets tau (k, m) seconds -> (p, k, m)."""
    theta = np.where(tau[None] < 0, theta_before[..., None], theta_after[..., None])
    return log_alpha[..., None] - theta * np.abs(tau)[None] ** c[..., None]


def curves(segments: Iterable[Segment], times: ArrayLike,
           articulation: Articulation | None = None) -> dict[str, np.ndarray]:
    """The parameter curves of a phone sequence: name (PARAMETERS) -> (T,) float64 in the parameter's units.

    segments: core.speech.phones.Segment (seconds; canonical phones); times: (T,) seconds, any order. articulation: an
    Articulation (default: core/data/coarticulation.toml).

    Evaluated in chunks of CHUNK times, each with only the segments in reach. At every time t the largest dominance
    is at least that of the segment whose centre is nearest on either side (the chunk's floor); a segment is left out
    where its largest dominance over the chunk is below TRUNCATION × the floor, so each left-out term is below
    TRUNCATION × the largest kept one. The error is then at most N_out · TRUNCATION · (max T - min T) for N_out
    segments left out (1e-8 of the target range even for 10^4 of them); the weights are normalised by the largest
    dominance at each time, so long pauses cannot underflow to 0/0.
    """
    art = articulation or default_articulation()
    t = np.asarray(times, float)
    if t.ndim != 1:
        raise MimeticError(f"times must be a 1-D array of seconds, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise MimeticError("times must be finite seconds")
    segments = list(segments)
    if not segments:
        raise MimeticError("no segments: coarticulation needs at least one timed phone")
    rows, centre = _segment_arrays(segments, art)
    order = np.argsort(centre, kind="stable")
    rows, centre = rows[order], centre[order]
    # (p, s) per-segment parameters.
    T = art.targets[rows].T
    la = np.log(art.alpha[rows]).T
    tb, ta, c = art.theta_before[rows].T, art.theta_after[rows].T, art.c[rows].T
    cut = -math.log(TRUNCATION)
    out = np.empty((len(PARAMETERS), len(t)))
    by_time = np.argsort(t, kind="stable")
    ts = t[by_time]
    for lo in range(0, len(ts), CHUNK):
        tc = ts[lo:lo + CHUNK]
        # Floor: the log dominance of the nearest-centred segments on either side, the least over the chunk.
        k = np.searchsorted(centre, tc)
        near = np.stack([np.clip(k - 1, 0, len(centre) - 1), np.clip(k, 0, len(centre) - 1)])     # (2, m)
        tau_near = tc[None] - centre[near]
        theta = np.where(tau_near[None] < 0, tb[:, near], ta[:, near])
        floor = np.max(la[:, near] - theta * np.abs(tau_near)[None] ** c[:, near], axis=1).min(axis=1)   # (p,)
        # Each segment's largest dominance over [tc[0], tc[-1]].
        before = np.maximum(centre - tc[-1], 0.0)       # the chunk lies before the centre: anticipatory side
        after = np.maximum(tc[0] - centre, 0.0)
        peak = la - tb * before[None] ** c - ta * after[None] ** c
        keep = np.nonzero(np.any(peak >= floor[:, None] - cut, axis=0))[0]
        logd = _log_dominance(la[:, keep], tb[:, keep], ta[:, keep], c[:, keep], tc[None] - centre[keep, None])
        w = np.exp(logd - logd.max(axis=1, keepdims=True))
        out[:, by_time[lo:lo + CHUNK]] = np.einsum("pkm,pk->pm", w, T[:, keep]) / w.sum(axis=1)
    return {name: out[i] for i, name in enumerate(PARAMETERS)}


def engine_params(values: Mapping[str, float]) -> tuple[dict[str, float], float]:
    """Parameter values (name -> number, names from PARAMETERS; missing ones are 0) as the engine takes them:
    (muscles: dict for core.sim.engine.Engine.set_params, bilateral ones expanded to their _L and _R muscles,
    jaw_rotation: float radians); the tongue's parameters are checked and left out (they shape the tongue mesh, not
    the skin). Raises MimeticError for an unknown name or a value outside its range."""
    muscles, jaw = {}, 0.0
    for name, v in values.items():
        if name not in PARAMETERS:
            raise MimeticError(f"unknown coarticulation parameter '{name}' (known: {', '.join(PARAMETERS)})")
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise MimeticError(f"parameter '{name}' must be a number, got {v!r}") from None
        lo, hi = RANGES[name]
        # Weighted means of in-range targets stay in range up to rounding.
        eps = 1e-12 * max(1.0, hi - lo)
        if not (math.isfinite(v) and lo - eps <= v <= hi + eps):
            raise MimeticError(f"parameter '{name}' = {v:g} is outside [{lo:g}, {hi:.4g}]")
        v = min(max(v, lo), hi)
        if name in TONGUE_PARAMETERS:
            continue
        if name == "jaw_rotation":
            jaw = v
        elif name in BILATERAL:
            muscles[f"{name}_L"] = v
            muscles[f"{name}_R"] = v
        else:
            muscles[name] = v
    return muscles, jaw
