"""Speech as a performance: timed phones → coarticulated parameter curves (paper §5.2) → the engine driven along them
at the frame rate, with optional blinking and head motion (paper §5.4) → skin positions per frame.

Frames: frame i shows time t_i = i / fps (seconds from the start of the utterance), i = 0 .. frames - 1, frames =
floor(duration · fps) + 1, so the last frame is at or just before the end. The engine starts from the equilibrium of
the first frame's parameters and steps 1/fps between frames (sub-stepped by its stability guard), so frame i is
the skin's dynamic response to the curves up to t_i — not a static pose.

Blinks close the eyelids kinematically over the simulated skin (core.anatomy.eyelids); head motion is a rotation of the
whole head about the pivot below (a transform, not skin deformation).
"""

import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import frame_store
from ..errors import MimeticError
from ..frame_store import FrameStore

if TYPE_CHECKING:
    from ..anatomy.eyelids import Eyelids
    from ..anatomy.head import Head
    from ..sim.engine import Engine
    from .coarticulation import Articulation
    from .mouth import Mouth
    from .phones import PhoneTrack

# The head rotates about the midpoint of the jaw joints, a stand-in for the atlanto-occipital joint 2–3 cm behind and
# below it that keeps the pivot on data every head has.
HEAD_PIVOT = "tmj"


@dataclass
class SpeechOptions:
    """fps: frames per second of the bake; seed: the blinks' and head motion's random seed; blink, head_motion:
    whether to add them (paper §5.4); articulation: a coarticulation table path (None: the shipped one);
    integrator: the engine's method."""

    fps: float = 24.0
    seed: int = 0
    blink: bool = True
    head_motion: bool = True
    articulation: str | os.PathLike[str] | None = None
    integrator: str = "symplectic"
    rest_ends: bool = True

    def __post_init__(self):
        if not (self.fps > 0 and np.isfinite(self.fps)):
            raise MimeticError(f"speech: the frame rate must be positive, got {self.fps}")


@dataclass
class SpeechCurves:
    """times: (frames,) float64 s. values: parameter name (core.speech.coarticulation.PARAMETERS) -> (frames,) float64.
    blink: (frames,) float64 eyelid closure in [0, 1]; head_rotation: (frames, 3) float64 radians about x, y, z;
    track: the PhoneTrack they came from; fps. tongue_jaw: the tongue's jaw compensations
    (core.anatomy.tongue_shapes.JAW_COMPENSATION name -> (frames,) radians, tongue_jaw_compensation), derived from the
    values; empty when made without them."""

    times: np.ndarray
    values: dict[str, np.ndarray]
    blink: np.ndarray
    head_rotation: np.ndarray
    track: "PhoneTrack"
    fps: float
    tongue_jaw: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def frames(self) -> int:
        return len(self.times)

    @property
    def tongue(self) -> dict[str, np.ndarray]:
        """The tongue's curves: its parameters (core.anatomy.tongue_shapes.PARAMETERS, each (frames,) in [0, 1]) among
        the values, and its jaw compensations (tongue_jaw, radians); empty for curves made without them."""
        from ..anatomy.tongue_shapes import PARAMETERS as TONGUE
        return {k: self.values[k] for k in TONGUE if k in self.values} | self.tongue_jaw

    def frame_params(self, i: int) -> tuple[dict[str, float], float]:
        """(muscles dict, jaw_rotation) for the engine at frame i."""
        from .coarticulation import engine_params
        return engine_params({k: float(v[i]) for k, v in self.values.items()})


@dataclass
class Performance:
    """frames: the skin's positions per frame, a core.frame_store.FrameStore of (n, 3) float64 metres head frame
    (eyelids included; in memory for short lines, on disk for long ones); rest: (n, 3) float64 metres;
    jaw_rotation: (frames,) rad; curves: the SpeechCurves; timings: seconds per stage; stats: engine figures."""

    frames: "FrameStore"
    rest: np.ndarray
    jaw_rotation: np.ndarray
    curves: SpeechCurves
    timings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)

    @property
    def positions(self) -> np.ndarray:
        """(frames, n, 3) float64 metres, every frame in memory (a key per frame needs them; so do tests). Streaming
        code reads perf.frames instead."""
        return self.frames.array()

    @property
    def displacements(self) -> np.ndarray:
        """(frames, n, 3) float64 metres from rest, every frame in memory (see positions)."""
        return self.positions - self.rest[None]

    def close(self) -> None:
        """Drop the frames (a long line's temporary file)."""
        self.frames.close()


def frame_times(duration: float, fps: float) -> np.ndarray:
    """(frames,) float64 seconds: i / fps for i = 0 .. floor(duration · fps)."""
    if not (duration >= 0 and np.isfinite(duration)):
        raise MimeticError(f"speech: bad duration {duration} s")
    return np.arange(int(np.floor(duration * fps + 1e-9)) + 1) / float(fps)


# A line is entered from rest and left to rest: at least this much silence before the first phone and after the last
# (issue 14: lines started on the first phone's pose, the jaw already open). Cohen & Massaro's dominances reach far:
# 0.3 s before an /aa/ its curves still hold 0.8 % of their peak, before a /uw/ 23 % (protrusion is anticipated
# early), so the silence is also eased to rest (rest_window).
REST_LEAD_S = 0.3
REST_TAIL_S = 0.3


def _spoken_span(track: "PhoneTrack") -> tuple[float, float]:
    """(start of the first phone that is not silence, end of the last), seconds; (0, 0) for an all-silent track."""
    spoken = [s for s in track.segments if s.phone != "sil"]
    if not spoken:
        return 0.0, 0.0
    return float(spoken[0].start), float(spoken[-1].end)


def rest_padded(track: "PhoneTrack", fps: float, lead_s: float = REST_LEAD_S,
                tail_s: float = REST_TAIL_S) -> tuple["PhoneTrack", float]:
    """The track with at least lead_s of silence before its first phone and tail_s after its last: the phones move
    later by a whole number of frames at fps (so the audio, moved as much, stays on the frames), the silence at
    either end is grown or added. Returns (the padded PhoneTrack, the shift in seconds)."""
    from dataclasses import replace

    from .phones import PhoneTrack, Segment

    first, last = _spoken_span(track)
    duration = max(float(track.duration), float(track.segments[-1].end) if track.segments else 0.0)
    shift = math.ceil(max(0.0, lead_s - first) * fps - 1e-9) / fps
    tail = max(0.0, tail_s - (duration - last))
    segs = [replace(s, start=s.start + shift, end=s.end + shift) for s in track.segments]
    if segs and shift > 0:
        if segs[0].phone == "sil":
            segs[0] = replace(segs[0], start=0.0)
        else:
            segs.insert(0, Segment(0.0, segs[0].start, "sil", "sil", 0))
    end = duration + shift + tail
    if segs and tail > 0:
        if segs[-1].phone == "sil":
            segs[-1] = replace(segs[-1], end=end)
        else:
            segs.append(Segment(segs[-1].end, end, "sil", "sil", 0))
    warnings = list(track.warnings)
    return PhoneTrack(segs, track.source, track.format, end, warnings), shift


def rest_window(track: "PhoneTrack", times: np.ndarray) -> np.ndarray:
    """(frames,) float64 in [0, 1]: 0 at the track's start and end, rising to 1 (smoothstep) over its leading
    silence and falling over its trailing one, 1 between its first and last phones."""
    first, last = _spoken_span(track)
    duration = float(times[-1]) if len(times) else 0.0

    def ease(x):
        x = np.clip(x, 0.0, 1.0)
        return x * x * (3.0 - 2.0 * x)

    w = np.ones(len(times))
    if first > 0:
        w *= ease(times / first)
    if duration - last > 0 and last > 0:
        w *= ease((duration - times) / (duration - last))
    return w


def speech_curves(track: "PhoneTrack", options: SpeechOptions | None = None) -> SpeechCurves:
    """SpeechCurves for a PhoneTrack at options.fps (coarticulation, blinks, head motion)."""
    from . import coarticulation, noise

    options = options or SpeechOptions()
    if not track.segments:
        raise MimeticError(f"{track.source or 'speech'}: no phones to speak")
    duration = max(float(track.duration), float(track.segments[-1].end))
    times = frame_times(duration, options.fps)
    # The shipped table is parsed once (and again only when the file changes); a user's table on each call.
    table = (coarticulation.default_articulation() if options.articulation is None
             else coarticulation.load_articulation(options.articulation))
    values = coarticulation.curves(track.segments, times, table)
    blink = noise.blink_curve(times, options.seed) if options.blink else np.zeros(len(times))
    head = noise.head_motion(times, options.seed) if options.head_motion else np.zeros((len(times), 3))
    if options.rest_ends:
        w = rest_window(track, times)
        values = {k: v * w for k, v in values.items()}
        blink = blink * w
        head = head * w[:, None]
    return SpeechCurves(times, values, np.asarray(blink, np.float64), np.asarray(head, np.float64), track,
                        float(options.fps), tongue_jaw_compensation(values, table))


# The phones whose jaw each tongue raise is shaped for (core.anatomy.tongue_shapes: the tip reaches the ridge with the
# jaw at /t/'s opening, the dorsum the palate at /k/'s).
COMPENSATED_AT = {"tongue_tip_jaw": "t", "tongue_dorsum_jaw": "k"}


def tongue_jaw_compensation(values: dict[str, np.ndarray], table: "Articulation") -> dict[str, np.ndarray]:
    """name (core.anatomy.tongue_shapes.JAW_COMPENSATION) -> (frames,) radians: the raise's curve times the jaw's
    opening past the opening of the phone the raise is shaped for (COMPENSATED_AT; the articulation's target), so a
    /t/ between open vowels still reaches the ridge. values: the coarticulated curves (name -> (frames,)); {} without
    the jaw or the raises."""
    from ..anatomy.tongue_shapes import JAW_COMPENSATION

    jaw = values.get("jaw_rotation")
    if jaw is None:
        return {}
    out = {}
    for name, raise_ in JAW_COMPENSATION.items():
        if raise_ in values:
            ref = float(table.target(COMPENSATED_AT[name])["jaw_rotation"])
            out[name] = np.asarray(values[raise_], np.float64) * np.maximum(np.asarray(jaw, np.float64) - ref, 0.0)
    return out


def perform(engine: "Engine", curves: SpeechCurves, eyelids: "Eyelids | None" = None,
            progress: Callable[[int, int], object] | None = None, memory_budget: int | None = None) -> Performance:
    """Drive `engine` (core.sim.engine.Engine, with the head's muscle drive) along `curves`; returns a Performance.

    eyelids: core.anatomy.eyelids.Eyelids or None (no blinks drawn). progress: callable(done_frames, total) or None; it
    may raise to cancel. memory_budget: bytes of frames kept in memory before they go to a temporary file
    (core.frame_store; None: its MEMORY_BUDGET). The engine is reset first and left at the last frame; close() the
    Performance when done."""
    t0 = time.perf_counter()
    n_frames = curves.frames
    engine.reset()
    muscles, jaw = curves.frame_params(0)
    if jaw != 0.0 or any(v != 0.0 for v in muscles.values()):
        # Lines usually start in silence, which is the rest the reset left; otherwise start at equilibrium.
        engine.static_solve(muscles, jaw_rotation=jaw, adopt=True)
    rest = engine.network.rest.copy()
    out = FrameStore(len(rest), frame_store.MEMORY_BUDGET if memory_budget is None else memory_budget)
    jaws = np.empty(n_frames)
    blinking = eyelids is not None and bool(np.any(curves.blink > 0))
    lids_s = 0.0

    def keep(i, x):
        nonlocal lids_s
        if not np.isfinite(x).all():
            raise MimeticError(f"speech: the engine returned non-finite positions at frame {i} "
                               f"(t = {i / curves.fps:.3f} s)")
        if eyelids is not None and blinking and curves.blink[i] > 0:
            t = time.perf_counter()
            x = eyelids.displace(x, curves.blink[i], curves.blink[i])
            lids_s += time.perf_counter() - t
        out.append(x)

    try:
        keep(0, engine.positions)
        jaws[0] = jaw
        dt = 1.0 / curves.fps
        drive_s = 0.0
        step_s = 0.0
        for i in range(1, n_frames):
            muscles, jaw = curves.frame_params(i)
            t = time.perf_counter()
            engine.set_params(muscles, jaw_rotation=jaw)
            drive_s += time.perf_counter() - t
            t = time.perf_counter()
            x = engine.step(dt)
            step_s += time.perf_counter() - t
            keep(i, x)
            jaws[i] = jaw
            if progress is not None:
                progress(i, n_frames)
    except BaseException:
        out.close()
        raise
    timings = {"set_params_s": drive_s, "simulate_s": step_s, "eyelids_s": lids_s,
               "perform_s": time.perf_counter() - t0}
    stats = engine.stats.as_dict() if hasattr(engine.stats, "as_dict") else {}
    stats["frames_on_disk"] = out.on_disk
    return Performance(out, rest, jaws, curves, timings, stats)


def head_pivot(head: "Head") -> np.ndarray:
    """(3,) float64 metres head frame: the point head motion rotates about (HEAD_PIVOT)."""
    return np.asarray(head.to_head(np.asarray(head.tmj_origin, float)[None])[0], np.float64)


# The contacts' keys in the muscles mode are corrective: a contact alone at rest is nothing a line shows (the lips
# pressed together from rest, the lower lip hauled 6 mm up to the teeth), so its key is what it adds to the phone that
# uses it — that phone's static pose with the contact minus without. On a 10 s text: 0.567 mm RMS, 8.03 mm max from the
# exact frames; keys of the contacts alone gave 0.581 and 12.1 mm, no contact keys 0.581 and 8.04 mm.
CONTACT_KEY_PHONES = {"lip_seal": "p", "lip_teeth": "f", "lip_round": "uw"}


def full_value_poses(engine: "Engine", parameters: Iterable[str] | None = None,
                     articulation: "Articulation | None" = None) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """The muscles mode's keys: for each articulator parameter its static equilibrium alone at full value; for a
    contact (CONTACT_KEY_PHONES) what it adds to its phone's pose (the phone's targets from `articulation`, default the
    shipped table). Returns (name -> (n, 3) float64 metre displacement, name -> full value)."""
    from ..anatomy.jaw import ROTATION_RANGE
    from . import coarticulation

    parameters = parameters or coarticulation.ENGINE_PARAMETERS
    table = articulation or coarticulation.default_articulation()
    rest = engine.network.rest
    keys, full = {}, {}
    for name in parameters:
        if name in CONTACT_KEY_PHONES:
            muscles, jaw = coarticulation.engine_params(table.target(CONTACT_KEY_PHONES[name]))
            on = engine.static_solve({**muscles, name: 1.0}, jaw_rotation=jaw, jaw_translation=0.0)
            off = engine.static_solve({**muscles, name: 0.0}, jaw_rotation=jaw, jaw_translation=0.0)
            keys[name] = on - off
            full[name] = 1.0
            continue
        value = float(ROTATION_RANGE[1]) if name == "jaw_rotation" else 1.0
        muscles, jaw = coarticulation.engine_params({name: value})
        x = engine.static_solve(muscles, jaw_rotation=jaw, jaw_translation=0.0)
        keys[name] = x - rest
        full[name] = value
    return keys, full


BILABIALS = ("p", "b", "m")
LABIODENTALS = ("f", "v")
ROUNDED = ("uw", "ow", "w")
SPREAD = ("iy",)
OPEN_VOWELS = ("aa", "ae", "ao", "aw", "ay")
ALVEOLARS = ("t", "d", "n", "l")
VELARS = ("k", "g", "ng")


def mouth_checks(head: "Head | Mouth", perf: Performance) -> dict[str, Any]:
    """What the phones ask of the mouth, measured on the performance at each phone's centre frame (mm; radians for
    the jaw): lip gap at /p b m/ (and, on a skin with a mouth opening, `lip_contact`: the 3-D gap between the lip
    contact lines, max and median mm, and the open area in the front view, mm², with `lip_contact_rest` the same at
    rest), lower lip to upper incisors at /f v/, protrusion at /uw ow w/ (`value` the lips' mean, `upper`, `lower`,
    `narrower_pct` how much narrower the mouth is, %, and with a mouth opening its largest open part in the front
    view, `opening_mm2`, `opening_width_mm`, `opening_height_mm`) and mouth width at /iy/ against the first frame
    (the rest the line starts from), the jaw's opening per vowel, and the tongue's reach (core.speech.tongue_reach:
    `tongue.blade_to_palate_mm` at /t d n l/, `tongue.dorsum_to_palate_mm` at /k g ng/, with the jaw and the tongue
    curves of that frame). Phones the line lacks are left out; a head
    without lip landmarks (or upper teeth, for /f v/) gives what it can."""
    from . import mouth
    from .phones import VOWELS

    fps = perf.curves.fps
    frames = perf.frames      # indexed per centre frame: a long line stays on disk
    last = len(frames) - 1

    def centres(phones):
        return [(s.phone, min(last, int(round(s.centre * fps))), s.centre) for s in perf.curves.track.segments
                if s.phone in phones]

    out = {}
    try:
        head = mouth.mouth_of(head)      # the lips found once; every measure takes the Mouth
        neutral = frames[0]
        out["lip_gap_mm"] = [{"phone": p, "t": t, "value": 1e3 * float(mouth.lip_gap(head, frames[f]))}
                             for p, f, t in centres(BILABIALS)]
        if head.has_opening:
            # What a person sees of a seal (issue 14): the 3-D gap between the lip contact lines over the middle
            # 60 % of the mouth width and the mouth's open area in the front view, with the same at rest.
            seal = []
            for p, f, t in centres(BILABIALS):
                gmax, gmed = mouth.lip_contact_gap(head, frames[f])
                seal.append({"phone": p, "t": t, "max": 1e3 * float(gmax), "median": 1e3 * float(gmed),
                             "open_area_mm2": 1e6 * float(mouth.mouth_open_area(head, frames[f]))})
            out["lip_contact"] = seal
            rmax, rmed = mouth.lip_contact_gap(head, perf.rest)
            out["lip_contact_rest"] = {"max": 1e3 * float(rmax), "median": 1e3 * float(rmed),
                                    "open_area_mm2": 1e6 * float(mouth.mouth_open_area(head, perf.rest))}
        base = {lip: float(mouth.lip_protrusion(head, neutral, perf.rest, lip)) for lip in ("both", "upper", "lower")}
        base_w = float(mouth.mouth_width(head, neutral))
        rounded = []
        for p, f, t in centres(ROUNDED):
            x = frames[f]
            moved = {lip: 1e3 * (float(mouth.lip_protrusion(head, x, perf.rest, lip)) - base[lip]) for lip in base}
            row = {"phone": p, "t": t, "value": moved["both"], "upper": moved["upper"], "lower": moved["lower"],
                   "narrower_pct": 100.0 * (1.0 - float(mouth.mouth_width(head, x)) / base_w)}
            if head.has_opening:
                area, width, height = mouth.mouth_opening(head, x)
                row.update(opening_mm2=1e6 * area, opening_width_mm=1e3 * width, opening_height_mm=1e3 * height)
            rounded.append(row)
        out["protrusion_mm"] = rounded
        out["spread_mm"] = [{"phone": p, "t": t, "value": 1e3 * (float(mouth.mouth_width(head, frames[f])) - base_w)}
                            for p, f, t in centres(SPREAD)]
    except MimeticError as e:
        out["lips_unmeasured"] = str(e)
    try:
        out["lower_lip_to_upper_teeth_mm"] = [
            {"phone": p, "t": t, "value": 1e3 * float(mouth.lower_lip_to_upper_teeth(head, frames[f]))}
            for p, f, t in centres(LABIODENTALS)]
    except MimeticError as e:
        out["teeth_unmeasured"] = str(e)
    out["jaw_rad"] = [{"phone": p, "t": t, "value": float(perf.jaw_rotation[f])} for p, f, t in centres(VOWELS)]
    tongue_phones = centres(ALVEOLARS + VELARS)
    if tongue_phones:
        from .tongue_reach import TongueReach

        try:
            reach = TongueReach(head.head if isinstance(head, mouth.Mouth) else head)
        except MimeticError as e:
            out["tongue_unmeasured"] = str(e)
        else:
            rows = {"blade_to_palate_mm": [], "dorsum_to_palate_mm": []}
            for p, f, t in tongue_phones:
                values = {k: float(v[f]) for k, v in perf.curves.tongue.items()}
                jaw = float(perf.jaw_rotation[f])
                if p in ALVEOLARS:
                    rows["blade_to_palate_mm"].append({"phone": p, "t": t,
                                                       "value": 1e3 * reach.blade_to_palate(values, jaw)})
                else:
                    rows["dorsum_to_palate_mm"].append({"phone": p, "t": t,
                                                        "value": 1e3 * reach.dorsum_to_palate(values, jaw)})
            out["tongue"] = rows
    return out
