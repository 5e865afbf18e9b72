"""The headless CLI: one argparse program for `python -m mimetic …` and `blender -b -c mimetic …`.

Failures are one line on stderr, `mimetic: error: …`, never a traceback: exit code 2 for usage errors (unknown
command, bad or unwritable --out), 1 for MimeticError and anything unexpected (set MIMETIC_DEBUG=1 for the
traceback of the latter).
"""

import argparse
import json
import math
import os
import sys
import tempfile
import traceback

from ...core.errors import MimeticError

EYE_COLOURS = ("blue", "green", "brown")
# core.anatomy.expressions' names, without importing numpy here
EXPRESSION_NAMES = ("neutral", "smile", "f", "i", "u", "jaw_open")
JAW_NAMES = ("jaw", "jaw_translation")


class UsageError(Exception):
    """A bad command line: exit code 2."""


class _Parser(argparse.ArgumentParser):
    # argparse prints the whole usage block before its error; ours is one line (subparsers inherit the class).
    def error(self, message):
        raise UsageError(message)


def _number(option, convert, kind, ok, rule):
    """An argparse type: `convert(text)` (a `kind`, e.g. "whole number") for which ok(value) holds, else an error
    naming `option` and the `rule`."""
    def parse(text):
        try:
            x = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} must be a {kind}, got {text!r}") from None
        if not ok(x):
            raise argparse.ArgumentTypeError(f"{option} must be {rule}, got {text}")
        return x
    return parse


def _positive(option):
    """A positive whole number."""
    return _number(option, int, "whole number", lambda n: n > 0, "positive")


def _nonnegative(option):
    """A finite number >= 0."""
    return _number(option, float, "number", lambda x: 0 <= x < math.inf, "a finite number >= 0")


_faces = _positive("--faces")


SCAN_SUFFIXES = (".ply", ".obj", ".stl", ".glb", ".gltf")
AXES = ("auto", "+x", "-x", "+y", "-y", "+z", "-z")


def _scan_options(parser):
    """IN, --out, --json, and how to read the scan (units, axes, landmarks)."""
    parser.add_argument("input", metavar="IN", help="the scan: " + ", ".join(SCAN_SUFFIXES))
    parser.add_argument("--out", required=True, metavar="OUT", help="the result")
    parser.add_argument("--json", metavar="REPORT", help="write what each step did and cost as JSON")
    parser.add_argument("--landmarks", metavar="JSON", help="landmarks on the scan, in its own coordinates")
    parser.add_argument("--units", choices=("auto", "mm", "cm", "m"), default="auto",
                        help="the scan's unit (auto: from the head's size)")
    parser.add_argument("--up", choices=AXES, default="auto", help="the scan's up axis (auto: from the mesh)")
    parser.add_argument("--forward", choices=AXES, default="auto",
                        help="the direction the scan's face looks (auto: from the mesh)")


def _head_option(parser):
    parser.add_argument("--head", metavar="FILE.blend",
                        help="a .blend holding one Mimetic head (default: the generic head)")


def _line_options(parser, required):
    """--text or --phonemes, one of them (required or not)."""
    line = parser.add_mutually_exclusive_group(required=required)
    line.add_argument("--text", metavar="T", help="a line spoken by espeak-ng")
    line.add_argument("--phonemes", metavar="FILE", help="a phone timing file")
    parser.add_argument("--voice", metavar="VOICE", help="the espeak-ng voice of --text: en-us (the default), de, fr, "
                                                         "cmn-latn-pinyin, … (`espeak-ng --voices` lists them)")


def build_parser():
    p = _Parser(prog="mimetic", description="Mimetic headless tools.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    demo = sub.add_parser("demo", help="build the generic head; write demo.blend, preview.png, poses.png and "
                                       "report.json",
                          description="Build the generic head into a fresh scene with a camera and a light, render a "
                                      "front and a three-quarter preview, build its muscles, render six posed "
                                      "expressions from the front and the side, and write DIR/demo.blend, "
                                      "DIR/preview.png, DIR/poses.png and DIR/report.json (timings and counts).")
    demo.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    demo.add_argument("--faces", type=_faces, default=3600, metavar="N", help="target skin triangles (3600)")
    demo.add_argument("--eye-colour", choices=EYE_COLOURS, default="brown", help="iris colour (brown)")
    demo.set_defaults(func=run_demo)
    pose = sub.add_parser("pose", help="pose a head by muscle and jaw parameters; write the posed .blend (and a PNG)",
                          description="Pose a head through the face engine's static solve and write it to OUT.blend: "
                                      "the generic head unless --head names a .blend with a Mimetic head (its muscles "
                                      "are used when it has them, else the default set is fitted). NAME is a muscle "
                                      "parameter ('<muscle>' contraction 0..1, '<sphincter>.protrusion' -1..1), "
                                      "'jaw' (opening, degrees) or 'jaw_translation' (forward, mm).")
    _head_option(pose)
    pose.add_argument("--set", dest="values", action="append", default=[], metavar="NAME=VALUE",
                      help="a pose parameter; repeat for more")
    pose.add_argument("--expression", metavar="NAME",
                      help="start from a named pose (" + ", ".join(EXPRESSION_NAMES) + "); --set overrides it")
    pose.add_argument("--out", required=True, metavar="OUT.blend", help="the posed head's .blend")
    pose.add_argument("--png", metavar="OUT.png", help="also render a front and a three-quarter preview")
    pose.set_defaults(func=run_pose)
    bake = sub.add_parser("bake-speech", help="bake a spoken line onto a head as shape keys (with its audio)",
                          description="Bake a line onto a head: phone timings from --phonemes (TIMIT .phn, Praat "
                                      "TextGrid, MBROLA .pho, HTK .lab, CSV, JSON) with an optional --audio WAV, or "
                                      "--text spoken by espeak-ng (its audio is packed into the file and written "
                                      "beside OUT.blend as OUT.wav). The generic head unless --head names a .blend "
                                      "with one Mimetic head. Modes: exact (a key per frame), compressed (--keys K "
                                      "from an SVD), muscles (a key per articulator parameter).")
    _line_options(bake, required=False)    # or --audio alone: run_bake_speech asks for one of the three
    bake.add_argument("--audio", metavar="WAV", help="the line's audio: with --phonemes, or alone (its phones from "
                                                     "--transcript by forced alignment, else by recognition)")
    bake.add_argument("--transcript", metavar="TEXT_OR_FILE",
                      help="the words spoken in --audio (text, or a text file), aligned to it (PocketSphinx)")
    _head_option(bake)
    bake.add_argument("--mode", choices=("exact", "compressed", "muscles"), default="compressed",
                      help="how the frames become shape keys (compressed)")
    from ...core.bake import MAX_KEYS

    # (Checked here, before the head is built: issue 14 found --keys 100000 refused after the build, unnamed.)
    bake.add_argument("--keys", type=_number("--keys", int, "whole number", lambda n: 1 <= n <= MAX_KEYS,
                                             f"1 to {MAX_KEYS}"), default=16, metavar="K",
                      help=f"shape keys of the compressed mode (16; 1 to {MAX_KEYS})")
    bake.add_argument("--start-frame", type=int, default=1, metavar="F", help="the frame the line starts on (1)")
    bake.add_argument("--fps", type=_positive("--fps"), metavar="N",
                      help="scene frame rate (default: the file's, 24 for the generic head)")
    bake.add_argument("--seed", type=int, default=0, help="seed of the blinks and head motion (0)")
    bake.add_argument("--no-blink", action="store_true", help="no blinking")
    bake.add_argument("--no-head-motion", action="store_true", help="no head motion")
    bake.add_argument("--visemes", action="store_true", help="also add the 15 standard visemes as shape keys")
    bake.add_argument("--keep-frame-range", action="store_true",
                      help="leave the scene's frame range as it is (default: set to the line, rest to rest)")
    bake.add_argument("--no-pack-audio", action="store_true",
                      help="refer to the --audio file instead of packing it into the .blend")
    bake.add_argument("--sample-rate", type=_positive("--sample-rate"), default=16000, metavar="HZ",
                      help="TIMIT .phn sample rate (16000)")
    bake.add_argument("--tier", metavar="NAME", help="the TextGrid tier holding the phones (default: found by name)")
    bake.add_argument("--out", required=True, metavar="OUT.blend", help="the baked head's .blend")
    bake.add_argument("--json", metavar="REPORT", help="write the bake's report (timings, errors) as JSON")
    bake.set_defaults(func=run_bake_speech)
    tex = sub.add_parser("bake-texture", help="texture a head from photos of the person and clicked point pairs",
                         description="Calibrate each photo's camera from its point pairs (--points: landmarks of the "
                                     "head or head-frame points, and their pixels on the photo; at least 6 per photo, "
                                     "a mis-click is rejected), refine the cameras by the photos' agreement, and bake "
                                     "all photos into one atlas on the head's UV layout (its render mesh's when a "
                                     "dense scan is bound to it; a layout is made when it has none). The atlas goes "
                                     "on a new material (the old one is kept in the file) and is saved beside "
                                     "OUT.blend as a PNG unless --pack; the cameras are stored for a re-bake after "
                                     "an edit, and one Blender camera per photo shows it as background.")
    tex.add_argument("--head", required=True, metavar="FILE.blend", help="a .blend holding one Mimetic head")
    tex.add_argument("--photos", required=True, metavar="DIR", help="the folder of photos")
    tex.add_argument("--points", required=True, metavar="POINTS.json", help="the point pairs of each photo")
    tex.add_argument("--resolution", type=_positive("--resolution"), default=2048, metavar="N",
                     help="the atlas's side in texels (2048)")
    tex.add_argument("--pack", action="store_true", help="pack the atlas into OUT.blend instead of a PNG beside it")
    tex.add_argument("--no-refine", dest="refine", action="store_false",
                     help="use the cameras of the clicks alone (no photo-consistency refinement)")
    tex.add_argument("--out", required=True, metavar="OUT.blend", help="the textured head's .blend")
    tex.add_argument("--json", metavar="REPORT", help="write the calibration and bake report as JSON")
    tex.set_defaults(func=run_bake_texture)
    prev = sub.add_parser("preview", help="run the live preview headlessly for N displayed frames; write its figures",
                          description="Run the Live Preview pipeline (simulation thread, key-frame ring, display loop "
                                      "at 60 Hz on the wall clock) on a head for N displayed frames — the generic "
                                      "head unless --head names a .blend with one — driven by its pose sliders, or "
                                      "by a line (--phonemes or --text) played from the start; the head is "
                                      "restored afterwards. Writes the figures (display fps, main-thread ms per "
                                      "frame, simulation key frames/s, ring waits) as JSON.")
    _line_options(prev, required=False)
    _head_option(prev)
    prev.add_argument("--frames", type=_positive("--frames"), default=120, metavar="N",
                      help="displayed frames (120); a line plays out at least to its end")
    prev.add_argument("--ring-size", type=_positive("--ring-size"), default=16, metavar="K",
                      help="key frames in the ring (16; 4 to 64)")
    prev.add_argument("--blink", action="store_true", help="seeded blinks")
    prev.add_argument("--head-motion", action="store_true", help="seeded head motion")
    prev.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    prev.set_defaults(func=run_preview)
    dec = sub.add_parser("decimate", help="decimate a scan by edge collapse with a bounded mm error; write the mesh",
                         description="Decimate a scan (PLY, OBJ, STL, glTF) by edge collapse on quadrics (paper "
                                     "§3.1): at most --triangles N triangles, never farther than --max-error-mm from "
                                     "the scan (checked on dense samples), with a floor on triangle angles and a cap "
                                     "on edge length. With both a count and a bound it stops at whichever comes "
                                     "first. OUT is written in IN's own units and axes.")
    _scan_options(dec)
    dec.add_argument("--triangles", type=_positive("--triangles"), metavar="N", help="target triangle count")
    dec.add_argument("--max-error-mm", type=_nonnegative("--max-error-mm"), metavar="E",
                     help="one-sided distance bound from the scan to the result, mm")
    dec.add_argument("--max-edge-mm", type=_nonnegative("--max-edge-mm"), metavar="L", help="longest edge, mm")
    dec.add_argument("--min-angle", type=_nonnegative("--min-angle"), default=10.0, metavar="DEG",
                     help="no collapse makes a triangle sharper than this, unless one as sharp is there already (10)")
    dec.add_argument("--symmetric", action="store_true",
                     help="a left/right mirror-symmetric triangulation, across the scan's estimated mid plane")
    dec.set_defaults(func=run_scan_step, step="decimate")
    clean = sub.add_parser("clean", help="clean up a scan: duplicates, bad faces, holes, noise",
                           description="Clean up a scan: duplicate vertices merged, degenerate faces removed, the "
                                       "largest part kept (others reported), non-manifold edges repaired, orientation "
                                       "made consistent, holes up to --fill-holes-mm filled and faired, optional "
                                       "Taubin denoising. OUT is written in IN's own units and axes.")
    _scan_options(clean)
    clean.add_argument("--fill-holes-mm", type=_nonnegative("--fill-holes-mm"), default=150.0, metavar="P",
                       help="fill holes whose rim is shorter than P mm (150); 0 fills none")
    clean.add_argument("--denoise-mm", type=_nonnegative("--denoise-mm"), default=0.0, metavar="D",
                       help="Taubin smoothing of about D mm mean displacement (0: none)")
    clean.add_argument("--all-parts", action="store_true", help="keep every connected part, not only the largest")
    clean.set_defaults(func=run_scan_step, step="clean")
    hfs = sub.add_parser("head-from-scan", help="the whole scan chain: a Mimetic head from a scan, in a .blend",
                         description="Make a Mimetic head from a scan: read and normalise it (units, axes), clean "
                                     "it, cut the mouth open and make room for the eyes, decimate it to a "
                                     "simulation cage that drives the full scan, fit the generic skull, jaw, eyes, "
                                     "teeth and tongue by the landmarks (--landmarks, a JSON file in the scan's "
                                     "coordinates), and write OUT.blend.")
    _scan_options(hfs)
    hfs.add_argument("--triangles", type=_positive("--triangles"), default=3500, metavar="N",
                     help="cage triangles (3500)")
    hfs.add_argument("--max-error-mm", type=_nonnegative("--max-error-mm"), default=1.0, metavar="E",
                     help="cage error bound, mm (1.0)")
    hfs.add_argument("--no-clean", action="store_true", help="skip the clean-up")
    hfs.add_argument("--no-openings", action="store_true", help="do not cut the mouth or touch the eyes")
    hfs.add_argument("--eyes", choices=("flatten", "remove", "keep"), default="flatten",
                     help="what happens to the scanned eyeballs (flatten)")
    hfs.add_argument("--no-cage", action="store_true", help="simulate the scan itself, not a decimated cage")
    hfs.add_argument("--generic-mesh", action="store_true",
                     help="the cage is the generic head's mesh registered onto the scan (clean, symmetric, with "
                          "the generic's openings and landmarks), not the decimated scan; the scan is still shown")
    hfs.set_defaults(func=run_scan_step, step="head-from-scan")
    fit = sub.add_parser("fit", help="fit the skull to a scan by its landmarks; write a .blend and a JSON report",
                         description="Fit the generic skull, jaw, eyes, teeth and tongue to a scan by its landmarks "
                                     "(paper §4.3) and write OUT.blend. SCAN is a mesh file (" +
                                     ", ".join(SCAN_SUFFIXES) + ") or a .blend with one scan mesh object (its "
                                     "stored landmarks are used unless --landmarks is given; the head is added to "
                                     "that file's scene). --landmarks FILE.json: the fixture format, positions in "
                                     "the scan's own coordinates (a .blend: the object's local ones); auto: found "
                                     "on the scan. The report lists every landmark used in the scan's own "
                                     "coordinates and units beside its residual (mm), RMS and max.")
    fit.add_argument("input", metavar="SCAN", help="the scan: a .blend or " + ", ".join(SCAN_SUFFIXES))
    fit.add_argument("--landmarks", metavar="auto|FILE.json",
                     help="the landmarks (required for a mesh file; a .blend defaults to the object's own)")
    fit.add_argument("--out", required=True, metavar="OUT.blend", help="the fitted head's .blend")
    fit.add_argument("--json", metavar="REPORT", help="write the landmarks and residuals as JSON")
    fit.add_argument("--units", choices=("auto", "mm", "cm", "m"), default="auto",
                     help="the scan's unit (auto: from the head's size)")
    fit.add_argument("--up", choices=AXES, default="auto",
                     help="a mesh file's up axis (auto: from the mesh and the landmarks)")
    fit.add_argument("--forward", choices=AXES, default="auto",
                     help="the direction a mesh file's face looks (auto: from the mesh and the landmarks)")
    fit.add_argument("--poses", action="store_true",
                     help="a mesh file: also pose the fitted head in the six demo poses and report each one's "
                          "inverted and collapsed triangles (a few seconds per pose)")
    fit.set_defaults(func=run_fit)
    bench = sub.add_parser("bench", help="run a benchmark from a checkout's tests/benchmarks (prints tables)",
                           description="Run tests/benchmarks/NAME.py of a Mimetic checkout: it prints tables, and "
                                       "with --json/--png writes its figures and a plot. The benchmarks live in the "
                                       "repository, not in the installed extension.")
    bench.add_argument("name", metavar="NAME", help="the benchmark, e.g. engine")
    bench.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    bench.add_argument("--png", metavar="FILE", help="write a plot")
    bench.set_defaults(func=run_bench)
    return p


def writable_dir(path):
    """Create `path` if needed and prove it takes files; raises UsageError saying why not."""
    path = os.path.abspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"--out {path} exists and is not a folder")
    try:
        os.makedirs(path, exist_ok=True)
        # A real write, not os.access: root passes access checks on read-only folders, and mounts can be read-only.
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        raise UsageError(f"--out {path} is not a writable folder ({e.strerror or e})") from None
    return path


def run_demo(args):
    out = writable_dir(args.out)
    from .demo import demo

    report = demo(out, faces=args.faces, eye_colour=args.eye_colour)
    with open(os.path.join(out, "report.json"), "w") as f:
        json.dump(report, f, indent=2)
    s = report["stages_s"]
    spoken = report.get("speech", {})
    print(f"mimetic: wrote {out}/demo.blend, preview.png, poses.png, " + ("speech.png, " if spoken.get("baked") else "")
          + f"report.json — build {s['build_head']:.1f} s, scene {s['write_scene']:.2f} s, render {s['render']:.1f} s, "
          f"muscles {s['build_muscles']:.2f} s, save {s['save']:.2f} s, poses {s['pose']:.1f} s + render "
          f"{s['render_poses']:.1f} s" + (f", speech {s['bake_speech']:.1f} s + render {s['render_speech']:.1f} s"
                                         if spoken.get("baked") else ""))
    if not spoken.get("baked") and spoken.get("why"):
        print(f"mimetic: warning: no speech in the demo: {spoken['why']}", file=sys.stderr)
    return 0


def writable_file(path, option, suffix):
    """Absolute `path` after checking its suffix and that its folder takes files; raises UsageError saying why not."""
    path = os.path.abspath(path)
    if not path.lower().endswith(suffix):
        raise UsageError(f"{option} {path} must end in {suffix}")
    if os.path.isdir(path):
        raise UsageError(f"{option} {path} is a folder")
    folder = os.path.dirname(path)
    try:
        writable_dir(folder)
    except UsageError:
        raise UsageError(f"{option} {path}: its folder {folder} is not a writable folder") from None
    return path


def parse_settings(values):
    """`--set NAME=VALUE` strings -> {name: float}; raises UsageError for a malformed or repeated one."""
    out = {}
    for text in values:
        name, eq, value = text.partition("=")
        name = name.strip()
        if not eq or not name:
            raise UsageError(f"--set {text!r} must read NAME=VALUE")
        try:
            number = float(value)
        except ValueError:
            raise UsageError(f"--set {name}={value}: the value must be a number") from None
        if not math.isfinite(number):
            raise UsageError(f"--set {name}={value}: the value must be a finite number")
        if name in out:
            raise UsageError(f"--set {name} is given twice")
        out[name] = number
    return out


def check_settings(settings, parameter_names):
    """Split settings into (muscle parameters, jaw radians, jaw translation metres) after checking every name is known
    and every value in its range; raises UsageError naming the name (and the known ones) or the range."""
    from ...core.sim.engine import CONTACT_KEYS as CONTACTS
    from ..properties import JAW_ROTATION_RANGE, JAW_TRANSLATION_RANGE

    known = list(parameter_names) + list(CONTACTS) + list(JAW_NAMES)
    for name in settings:
        if name not in known:
            raise UsageError(f"unknown pose parameter '{name}' (known: {', '.join(known)})")
    muscles = {}
    for name, v in settings.items():
        if name == "jaw":
            lo, hi = (math.degrees(x) for x in JAW_ROTATION_RANGE)
            if not lo <= v <= hi:
                raise UsageError(f"--set jaw={v:g}: out of range; the jaw opens {lo:.3g} to {hi:.3g} degrees "
                                 f"(negative closes past rest)")
        elif name == "jaw_translation":
            lo, hi = (x * 1000 for x in JAW_TRANSLATION_RANGE)
            if not lo <= v <= hi:
                raise UsageError(f"--set jaw_translation={v:g}: out of range; the jaw slides {lo:g} to {hi:g} mm "
                                 f"(forward positive)")
        elif name in CONTACTS:
            if not 0.0 <= v <= 1.0:
                raise UsageError(f"--set {name}={v:g}: out of range; a lip contact is 0 (off) to 1")
            muscles[name] = v
        elif name.endswith(".protrusion"):
            if not -1.0 <= v <= 1.0:
                raise UsageError(f"--set {name}={v:g}: out of range; a protrusion is -1 (tucked in) to 1")
            muscles[name] = v
        else:
            if not 0.0 <= v <= 1.0:
                raise UsageError(f"--set {name}={v:g}: out of range; a contraction is 0 (relaxed) to 1")
            muscles[name] = v
    return (muscles, math.radians(settings.get("jaw", 0.0)), settings.get("jaw_translation", 0.0) / 1000.0)


def run_pose(args):
    out = writable_file(args.out, "--out", ".blend")
    png = writable_file(args.png, "--png", ".png") if args.png else None
    head_path = None
    if args.head is not None:
        head_path = os.path.abspath(args.head)
        if not os.path.isfile(head_path):
            raise UsageError(f"--head {head_path}: no such file")
    if args.expression is not None and args.expression not in EXPRESSION_NAMES:
        raise UsageError(f"unknown expression '{args.expression}' (known: {', '.join(EXPRESSION_NAMES)})")
    settings = parse_settings(args.values)
    from . import demo

    if args.expression is not None:
        from ...core.anatomy.expressions import by_name

        e = by_name()[args.expression]
        settings = {**e.muscles, "jaw": math.degrees(e.jaw_rotation), "jaw_translation": e.jaw_translation * 1000,
                    **settings}
    with demo.PoseSession(head_path) as session:
        # The names are checked before the slow part (building the generic head, fitting muscles).
        muscles, jaw, translation = check_settings(settings, session.parameter_names())
        report = session.pose(muscles, jaw, translation, out, png)
    s = report["stages_s"]
    made = f"{out}" + (f" and {png}" if png else "")
    print(f"mimetic: wrote {made} — head {s['head']:.1f} s, muscles {s['muscles']:.2f} s, engine "
          f"{s.get('build_engine', 0.0):.2f} s, static solve {s['solve']:.3f} s"
          + (f", render {s['render']:.1f} s" if png else ""))
    return 0


def _check_voice(args):
    """--voice goes with --text and must name an installed espeak-ng voice: refused here, before any head is built."""
    if args.voice is None:
        return
    if args.text is None:
        raise UsageError("--voice goes with --text (a phone file carries its own phones)")
    from ...core.speech import tts

    try:
        tts.check_voice(args.voice)
    except MimeticError as err:
        if not tts.available():
            raise          # espeak-ng itself is missing: the install message, not a usage error
        raise UsageError(f"--voice {args.voice}: {err}") from None


def peak_rss_mb() -> float | None:
    """This process's peak resident memory in MB: VmHWM of /proc/self/status (Linux; it starts again at exec, so a
    process forked from a big parent does not inherit the parent's), else ru_maxrss (KiB on Linux, bytes on macOS);
    None where neither exists (Windows)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    try:
        import resource
    except ImportError:
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2 ** 20 if sys.platform == "darwin" else peak / 1024.0


def run_bake_speech(args):
    out = writable_file(args.out, "--out", ".blend")
    report_path = writable_file(args.json, "--json", ".json") if args.json else None
    if args.text is None and args.phonemes is None and not args.audio:
        raise UsageError("one of --text, --phonemes or --audio is required")
    if args.audio and args.text is not None:
        raise UsageError("--audio goes with --phonemes or alone (espeak-ng makes the audio of --text)")
    if args.transcript is not None and (args.phonemes or not args.audio):
        raise UsageError("--transcript goes with --audio alone (the phones of --phonemes are already timed)")
    for option in ("head", "phonemes", "audio"):
        value = getattr(args, option)
        if value is not None and not os.path.isfile(value):
            raise UsageError(f"--{option} {os.path.abspath(value)}: no such file")
    if args.text is not None and not args.text.strip():
        raise UsageError("--text is empty")
    _check_voice(args)
    import shutil
    import time

    import bpy

    from .. import speech
    from . import demo

    t0 = time.perf_counter()
    # The input first: a bad phone file or a missing espeak-ng fails before the head is built.
    source = speech.load_input(phonemes=args.phonemes, text=args.text, audio=args.audio,
                               sample_rate=args.sample_rate, tier=args.tier, transcript=args.transcript,
                               voice=args.voice or "en-us")
    with source, demo.PoseSession(os.path.abspath(args.head) if args.head else None) as session:
        skin = session.head()
        scene = bpy.context.scene
        if args.fps:
            scene.render.fps, scene.render.fps_base = args.fps, 1.0
        report = speech.bake_speech(skin, source, mode=args.mode, keys=args.keys, start_frame=args.start_frame,
                                    seed=args.seed, blink=not args.no_blink, head_motion=not args.no_head_motion,
                                    visemes=args.visemes, scene=scene, frame_range=not args.keep_frame_range,
                                    pack_audio=not args.no_pack_audio)
        report["stages_s"].update({"head_s": session.stages.get("head", 0.0),
                                   "muscles_s": session.stages.get("muscles", 0.0)})
        t = time.perf_counter()
        bpy.ops.wm.save_as_mainfile(filepath=out, check_existing=False)
        report["stages_s"]["save_s"] = time.perf_counter() - t
        if source.packed:
            wav = os.path.splitext(out)[0] + ".wav"
            shutil.copyfile(source.audio_path, wav)
            report["audio"] = wav
    report["wall_s"] = time.perf_counter() - t0
    report["peak_rss_mb"] = peak_rss_mb()
    report["out"] = out
    if report_path:
        with open(report_path, "w") as f:
            json.dump(report, f, indent=2)
    for w in report["warnings"]:
        print(f"mimetic: warning: {w}", file=sys.stderr)
    err = "" if args.mode == "exact" else f", error {report['rms_mm']:.3f} mm RMS / {report['max_mm']:.3f} mm max"
    print(f"mimetic: wrote {out} — {report['frames']} frames at {report['fps']:g} fps, {report['keys_written']} shape "
          f"keys ({args.mode}{err}), {report['wall_s']:.1f} s")
    return 0


def run_bake_texture(args):
    out = writable_file(args.out, "--out", ".blend")
    report_path = writable_file(args.json, "--json", ".json") if args.json else None
    for option, exists, what in (("head", os.path.isfile, "file"), ("points", os.path.isfile, "file"),
                                 ("photos", os.path.isdir, "folder")):
        value = getattr(args, option)
        if not exists(value):
            raise UsageError(f"--{option} {os.path.abspath(value)}: no such {what}")
    import time

    import bpy

    from .. import texture
    from . import demo

    t0 = time.perf_counter()
    with demo.PoseSession(os.path.abspath(args.head)) as session:
        assert session.skin is not None
        report = texture.bake_photo_texture(session.skin, os.path.abspath(args.photos), os.path.abspath(args.points),
                                            resolution=args.resolution, pack=args.pack,
                                            out_dir=None if args.pack else os.path.dirname(out), refine=args.refine)
        t = time.perf_counter()
        bpy.ops.wm.save_as_mainfile(filepath=out, check_existing=False, relative_remap=True)
        report["stages_s"]["head_s"] = session.stages.get("head", 0.0)
        report["stages_s"]["save_s"] = time.perf_counter() - t
    report["wall_s"] = time.perf_counter() - t0
    report["peak_rss_mb"] = peak_rss_mb()
    report["out"] = out
    if report_path:
        with open(report_path, "w") as f:
            json.dump(report, f, indent=2)
    tex = report["texture"]
    for cal in tex["calibration"]:
        rejected = f", rejected {', '.join(cal['rejected'])}" if cal["rejected"] else ""
        print(f"{cal['photo']}: {cal['inliers']}/{cal['pairs']} pairs, {cal['rms_px']:.2f} px RMS{rejected}")
    bake = tex["bake"]
    print(f"baked {bake['resolution']}x{bake['resolution']} from {bake['photos']} photos: "
          f"{100 * bake['covered_fraction']:.1f}% of the layout seen, {bake['filled_texels']} texels filled; "
          f"{report['wall_s']:.1f} s -> {out}")
    return 0


def run_preview(args):
    report_path = writable_file(args.json, "--json", ".json") if args.json else None
    for option in ("head", "phonemes"):
        value = getattr(args, option)
        if value is not None and not os.path.isfile(value):
            raise UsageError(f"--{option} {os.path.abspath(value)}: no such file")
    if not 4 <= args.ring_size <= 64:
        raise UsageError(f"--ring-size {args.ring_size}: the ring holds 4 to 64 key frames")
    _check_voice(args)
    import bpy

    from ...core.speech import performance as core_speech
    from .. import live, speech
    from . import demo

    curves = None
    if args.text is not None or args.phonemes is not None:
        with speech.load_input(phonemes=args.phonemes, text=args.text, voice=args.voice or "en-us") as source:
            curves = core_speech.speech_curves(source.track, core_speech.SpeechOptions(
                fps=30.0, blink=args.blink, head_motion=args.head_motion))
    with demo.PoseSession(os.path.abspath(args.head) if args.head else None) as session:
        skin = session.head()
        stats, _ = live.run_headless(skin, args.frames, source="line" if curves is not None else "sliders",
                                     ring_size=args.ring_size, blink=args.blink, head_motion=args.head_motion,
                                     scene=bpy.context.scene, curves=curves)
    if report_path:
        with open(report_path, "w") as f:
            json.dump(stats, f, indent=2)
    print(f"mimetic: preview {stats['displayed']} frames at {stats['display_fps']:.0f} fps, "
          f"{stats['main_ms_per_frame']:.2f} ms per frame on the main thread, {stats['sim_keyframes_per_s']:.0f} "
          f"simulation key frames/s, waits S {stats['waits_sim']} R {stats['waits_render']}")
    return 0


def run_scan_step(args):
    """decimate, clean and head-from-scan: check the paths, then run the step (addon.cli.scan)."""
    if not os.path.isfile(args.input):
        raise UsageError(f"{os.path.abspath(args.input)}: no such scan file")
    if args.landmarks is not None and not os.path.isfile(args.landmarks):
        raise UsageError(f"--landmarks {os.path.abspath(args.landmarks)}: no such file")
    if args.step == "head-from-scan":
        out = writable_file(args.out, "--out", ".blend")
    else:
        suffix = os.path.splitext(args.out)[1].lower()
        if suffix not in SCAN_SUFFIXES:
            raise UsageError(f"--out {args.out} must end in one of {', '.join(SCAN_SUFFIXES)}")
        out = writable_file(args.out, "--out", suffix)
    if args.step == "decimate" and args.triangles is None and args.max_error_mm is None:
        raise UsageError("decimate needs --triangles N, --max-error-mm E or both")
    report_path = writable_file(args.json, "--json", ".json") if args.json else None
    from ...core.io.json_values import jsonable
    from . import scan

    report = scan.run(args, out)
    if report_path:
        with open(report_path, "w", encoding="utf-8") as fh:
            json.dump(report, fh, indent=1, default=jsonable)
    return 0


def run_fit(args):
    """fit: check the paths and options, then fit (addon.cli.fit)."""
    if not os.path.isfile(args.input):
        raise UsageError(f"{os.path.abspath(args.input)}: no such scan file")
    suffix = os.path.splitext(args.input)[1].lower()
    if suffix != ".blend" and suffix not in SCAN_SUFFIXES:
        raise UsageError(f"{args.input}: the scan must be a .blend or one of {', '.join(SCAN_SUFFIXES)}")
    if args.landmarks is None and suffix != ".blend":
        raise UsageError("fit needs --landmarks FILE.json or --landmarks auto for a mesh file")
    if args.landmarks not in (None, "auto") and not os.path.isfile(args.landmarks):
        raise UsageError(f"--landmarks {os.path.abspath(args.landmarks)}: no such file")
    if (args.up == "auto") != (args.forward == "auto"):
        raise UsageError("give both --up and --forward, or neither")
    out = writable_file(args.out, "--out", ".blend")
    report_path = writable_file(args.json, "--json", ".json") if args.json else None
    from . import fit

    report = fit.run(args, out)
    if report_path:
        from ...core.io.json_values import jsonable

        with open(report_path, "w", encoding="utf-8") as fh:
            json.dump(report, fh, indent=1, default=jsonable)
    return 0


def run_bench(args):
    """Dispatch to tests/benchmarks/NAME.py's main(args), found next to this package in a checkout."""
    import importlib
    import re
    from pathlib import Path

    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", args.name):
        raise UsageError(f"benchmark name {args.name!r} is not a module name")
    root = Path(__file__).resolve().parents[2]           # addon/cli/main.py: the repository root (the package)
    script = root / "tests" / "benchmarks" / f"{args.name}.py"
    if not (root / "tests" / "__init__.py").is_file():
        raise MimeticError(f"benchmarks need a checkout: {root} has no tests package (the installed extension "
                           f"does not ship them)")
    if not script.is_file():
        known = sorted(p.stem for p in script.parent.glob("*.py") if not p.stem.startswith("_"))
        raise UsageError(f"no benchmark '{args.name}' in {script.parent} (known: {', '.join(known) or 'none'})")
    for option in ("json", "png"):
        if getattr(args, option):
            setattr(args, option, writable_file(getattr(args, option), f"--{option}", f".{option}"))
    # `tests` is imported as a top-level package of the checkout, as pytest does.
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    try:
        module = importlib.import_module(f"tests.benchmarks.{args.name}")
    except ImportError as e:
        raise MimeticError(f"cannot import the benchmark {script}: {e}") from None
    return int(module.main(args) or 0)


def _say(message):
    print("mimetic: error: " + " ".join(str(message).split()), file=sys.stderr)


def main(argv=None):
    parser = build_parser()
    try:
        try:
            args, extra = parser.parse_known_args(argv)
            if extra and getattr(args, "func", None) is not run_bench:
                parser.error(f"unrecognized arguments: {' '.join(extra)}")
            args.options = extra            # a benchmark's own options (`bench decimate --sizes 3500`)
        except SystemExit as e:  # --help (0); argparse's own exits
            return int(e.code or 0)
        return args.func(args)
    except UsageError as e:
        _say(f"{e} (see: mimetic --help)")
        return 2
    except MimeticError as e:
        _say(e)
        return 1
    except KeyboardInterrupt:
        _say("interrupted")
        return 130
    except Exception as e:
        if os.environ.get("MIMETIC_DEBUG"):
            traceback.print_exc()
        _say(f"internal error: {type(e).__name__}: {e} (MIMETIC_DEBUG=1 shows the traceback)")
        return 1


def blender_command(argv):
    """Entry for `blender -b -c mimetic …` (bpy.utils.register_cli_command)."""
    return main(list(argv))
