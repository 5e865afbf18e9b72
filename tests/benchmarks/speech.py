"""Speech benchmark: `python -m mimetic bench speech [--json FILE] [--png FILE]` (from a checkout).

For the shared sentences (../shared/data/speech: MBROLA .pho with its WAV, HTK .lab, MFA TextGrid) and a ~10 s text
spoken by espeak-ng, on the generic head in Blender (the bpy wheel):
(a) wall time per stage — TTS or parsing, coarticulation, simulation (the engine driven at 24 fps), bake (one
    SVD, the K = 4..32 error table the report carries, the K = 16 shape keys written into Blender) — and the real-time
    factor end to end after a warm-up (audio seconds / wall seconds; target >= 5 on one core). The JIT's cold
    compile is measured apart, in a fresh interpreter with an empty numba cache.
(b) the compressed mode's error against time: K = 4, 8, 16, 32 shape keys, RMS and max vertex error (mm) against
    the exact frames, next to the SVD's wall time; and the muscles mode (one key per parameter) for comparison.
(c) the lip seal at every /p b m/ centre (the bake report's mouth.lip_contact, core.speech.mouth): the 3-D gap
    between the lip contact lines over the middle 60 % of the mouth width (max, median) and the open area in the
    front view, with the issue 14 targets (<= 0.3 mm, <= 2 mm^2) as yes/no lines.
(d) what the user waits for: the whole `python -m mimetic bake-speech` call per line (interpreter start, head from the
    user cache, bake, save), its peak memory, and what the report measured at the mouth (lip gap at each /p b m/,
    lower lip to upper incisors at /f v/, protrusion at /uw ow w/; medians and worst); the shared phone file with its
    WAV, two short texts, and the two recordings of a person aligned to their transcripts.
(e) long input: texts of LONG_CHARS characters through the same command; wall seconds per audio second and peak
    memory against length (the frames stream: memory must not grow with the frames, time linear).
(f) alignment of recorded voice (PocketSphinx) against references independent of it: greasy_us1.wav against its
    MBROLA score, espeak-ng speech against its own phone events (phone boundaries: median and 90th percentile), and
    the two recordings of a person (no timings exist): how far the aligned words run outside the voiced region.
(g) the mouth at the labiodentals and the rounded vowels of held-out lines (MOUTH_TEXTS, espeak-ng; the bake
    report's mouth figures, core.speech.mouth): lower lip to the upper incisal edges at every /f v/; at every /uw ow w/
    both lips' protrusion against rest, how much narrower the mouth is, and its largest open part in the front view
    (width x height); the tongue's blade (/t d n l/) and dorsum (/k g ng/) to the palate (figures only); the issue 14
    targets (>= 90 % of /f v/ within 1 mm; at /uw ow/ both lips >= 3 mm forward, >= 15 % narrower, a round opening: <=
    20 mm wide and at least 0.3 times as high) as yes/no lines.
"""

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tests.benchmarks.output import finish, machine, options, table

ROOT = Path(__file__).resolve().parents[2]
SPEECH = ROOT.parent / "shared" / "data" / "speech"
TEN_SECONDS = ("The quick brown fox jumps over the lazy dog, while five wizards box quickly. "
               "Peter Piper picked a peck of pickled peppers; how many pickled peppers did Peter Piper pick? "
               "She sells sea shells by the sea shore, and the shells she sells are surely sea shells.")
REPEATS = 3
CLI_REPEATS = 3
SHORT_TEXTS = ("Please bring me my umbrella, Bobby.", "Peter Piper picked a peck of pickled peppers.")
RECORDINGS = (("arctic_a0001.wav", "Author of the danger trail, Philip Steels, etc."),
              ("arctic_a0002.wav", "Not at this particular case, Tom, apologized Whittemore."))
LONG_CHARS = (1500, 3000)     # ~1.5 and ~3 min of speech: both past the memory budget and the exact-SVD limit
GREASY = "She had your dark suit in greasy wash water all year."
# Held-out lines for (g): labiodentals in clusters and between vowels, rounded vowels short and long.
MOUTH_TEXTS = ("Five fine vans of very fresh fish.", "Who knew you would go home so soon?",
               "We were away with William in Sweden.", "A few of the old boats go over to Vivian's cove.")


def inputs():
    """(name, loader) pairs: each loader returns a SpeechInput (parse or TTS timed inside)."""
    from mimetic.addon import speech

    out = []
    files = [("greasy_us1.pho", "greasy_us1.wav"), ("quickfox_us1.pho", None), ("hello_us1.pho", None),
             ("arctic_a0001_slt_monophone.lab", None), ("mfa_michael.TextGrid", None)]
    for name, wav in files:
        if (SPEECH / name).is_file():
            out.append((name, lambda n=name, w=wav: speech.load_input(
                phonemes=str(SPEECH / n), audio=str(SPEECH / w) if w else None)))
        else:
            print(f"  (skipping {name}: {SPEECH / name} not found)")
    from mimetic.core.speech import tts
    if tts.available():
        out.append(("text ~10 s (espeak-ng)", lambda: speech.load_input(text=TEN_SECONDS)))
    else:
        print("  (skipping the 10 s text: espeak-ng is not installed)")
    return out


def cold_compile():
    """Seconds of the engine kernels' cold compile (fresh interpreter, empty numba cache)."""
    from tests.benchmarks.engine import cold_compile as engine_cold
    return engine_cold()


def run_one(skin, loader, mode="compressed", keys=16):
    """One bake end to end; returns stage seconds, audio seconds, the report."""
    from mimetic.addon import speech

    t0 = time.perf_counter()
    source = loader()
    front = time.perf_counter() - t0
    plan = speech.plan_bake(skin, source, mode=mode, keys=keys, blink=True, head_motion=True)
    t = time.perf_counter()
    report = speech.apply_bake(skin, plan)
    write = time.perf_counter() - t
    total = time.perf_counter() - t0
    s = report["stages_s"]
    stages = {"front_s": front, "coarticulation_s": s["coarticulation_s"], "simulate_s": s["simulate_s"],
              "bake_s": s["keys_s"] + s["compression_table_s"] + write}
    duration = float(plan.curves.times[-1])
    return stages, duration, total, report, plan


def main(args):
    import bpy

    import mimetic
    from mimetic.addon import speech
    from mimetic.addon.muscle_fit import build_muscles
    from mimetic.addon.scene import head_root_of, write_head
    from mimetic.core.io.head_cache import shared_generic_head as generic_head

    t_start = time.perf_counter()
    report = {"machine": machine()}
    print("mimetic bench speech — cold JIT compile ...", flush=True)
    report["compile"] = cold_compile()
    print(f"  engine kernels from an empty cache: {report['compile']['float64']['compile_s']:.1f} s "
          f"(from the cache: {report['compile']['cached_load_s']:.2f} s)")
    mimetic.register()
    try:
        bpy.ops.wm.read_homefile(use_empty=True)
        t = time.perf_counter()
        skin = head_root_of(write_head(generic_head()))
        build_muscles(skin)
        report["setup_s"] = time.perf_counter() - t
        todo = inputs()
        # Warm-up: the first bake builds the engine and loads the kernels.
        t = time.perf_counter()
        run_one(skin, todo[0][1])
        report["warm_up_s"] = time.perf_counter() - t
        rows, errors, seals = [], [], []
        for name, loader in todo:
            samples = []
            for _ in range(REPEATS):
                samples.append(run_one(skin, loader))
            walls = [s[2] for s in samples]
            k = int(np.argsort(walls)[len(walls) // 2])
            stages, duration, wall, rep, plan = samples[k]
            row = {"input": name, "phones": rep["phones"], "audio_s": duration, "frames": rep["frames"],
                   **{f"wall_s_{key[:-2]}": v for key, v in stages.items()}, "wall_s": wall,
                   "real_time_factor": duration / wall, "rms_mm": rep["rms_mm"], "max_mm": rep["max_mm"]}
            rows.append(row)
            for r in rep["compressed_table"]:
                errors.append({"input": name, "mode": "compressed", **r})
            for c in rep["mouth"].get("lip_contact", []):
                seals.append({"input": name, "phone": c["phone"], "t_s": c["t"], "gap_max_mm": c["max"],
                              "gap_median_mm": c["median"], "open_mm2": c["open_area_mm2"]})
            # The muscles mode on the same line: one key per parameter at full value, a linear blend.
            muscles = speech.plan_bake(skin, plan.source, mode="muscles", blink=True, head_motion=True)
            errors.append({"input": name, "mode": "muscles", "keys": len(muscles.names),
                           "rms_mm": muscles.report["rms_mm"], "max_mm": muscles.report["max_mm"],
                           "wall_s": muscles.report["stages_s"]["keys_s"]})
            for sample in samples:
                sample[4].source.close()       # a text's temporary WAV
            print(f"  {name}: {duration:.2f} s of speech in {wall:.2f} s (x{duration / wall:.1f})", flush=True)
    finally:
        bpy.ops.wm.read_homefile(use_empty=True)
        mimetic.unregister()
    report["stages"] = rows
    report["errors"] = errors
    report["lip_seal"] = seals
    cols = [("input", 30, None), ("phones", 6, "{:d}"), ("audio_s", 7, "{:.2f}"), ("wall_s_front", 9, "{:.3f}"),
            ("wall_s_coarticulation", 9, "{:.3f}"), ("wall_s_simulate", 9, "{:.3f}"), ("wall_s_bake", 9, "{:.3f}"),
            ("wall_s", 7, "{:.2f}"), ("real_time_factor", 8, "{:.1f}")]
    print("\n" + table(rows, cols, "(a) wall seconds per stage (median of %d), compressed K=16, after warm-up"
                       % REPEATS))
    cols = [("input", 30, None), ("mode", 10, None), ("keys", 5, "{:d}"), ("rms_mm", 8, "{:.4f}"),
            ("max_mm", 8, "{:.4f}"), ("wall_s", 8, "{:.4f}")]
    print("\n" + table(errors, cols, "(b) error against the exact frames, and the time it took"))
    cols = [("input", 30, None), ("phone", 5, None), ("t_s", 6, "{:.3f}"), ("gap_max_mm", 10, "{:.2f}"),
            ("gap_median_mm", 13, "{:.2f}"), ("open_mm2", 8, "{:.2f}")]
    print("\n" + table(seals, cols, "(c) lip seal at every /p b m/ centre (3-D gap between the contact lines, "
                                     "open area in the front view)"))
    rtf = [r["real_time_factor"] for r in rows]
    report["targets"] = {"real_time_factor >= 5 end to end after warm-up (every input)": bool(rtf) and min(rtf) >= 5,
                         "lip contact gap <= 0.3 mm at every bilabial": bool(seals) and
                         max(r["gap_max_mm"] for r in seals) <= 0.3,
                         "open mouth area <= 2 mm^2 at every bilabial": bool(seals) and
                         max(r["open_mm2"] for r in seals) <= 2.0}
    print("\nmimetic bench speech — whole command-line calls ...", flush=True)
    report["targets"].update(cli_section(report))
    report["targets"].update(alignment_section(report))
    report["targets"].update(mouth_section(report))
    finish(report, args, t_start, lambda path: plot(path, errors))
    return 0

def long_text(chars):
    """A text of about `chars` characters: TEN_SECONDS repeated, cut at a word."""
    text = (TEN_SECONDS + " ") * (chars // len(TEN_SECONDS) + 1)
    return text[:text.rfind(" ", 0, chars)] + "."


def cli_call(args, folder):
    """One `python -m mimetic bake-speech ARGS` in a fresh interpreter: (wall s, peak RSS MB, its JSON report)."""
    out = os.path.join(folder, "line.blend")
    report = os.path.join(folder, "line.json")
    cmd = [sys.executable, "-m", "mimetic", "bake-speech", *args, "--out", out, "--json", report]
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT.parent, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    text = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
    if status != 0:
        raise RuntimeError(f"bake-speech {' '.join(args)[:80]} failed:\n{text}")
    with open(report) as f:
        rep = json.load(f)
    # The command's own peak (VmHWM, reset at exec); ru_maxrss of a forked child can carry this process's size
    peak = rep.get("peak_rss_mb") or usage.ru_maxrss / 1024.0
    return wall, peak, rep


def mouth_figures(rep):
    """Medians and worst of the report's mouth lists (mm)."""
    out = {}
    mouth = rep.get("mouth", {})
    for key, name in (("lip_gap_mm", "lip_gap"), ("lower_lip_to_upper_teeth_mm", "lip_teeth"),
                      ("protrusion_mm", "protrusion")):
        values = [c["value"] for c in mouth.get(key, [])]
        if values:
            out[f"{name}_median_mm"] = float(np.median(values))
            out[f"{name}_worst_mm"] = float(min(values) if name == "protrusion" else max(values))
    contact = mouth.get("lip_contact", [])
    if contact:
        out["contact_worst_mm"] = float(max(c["max"] for c in contact))
        out["open_worst_mm2"] = float(max(c["open_area_mm2"] for c in contact))
    lt = [c["value"] for c in mouth.get("lower_lip_to_upper_teeth_mm", [])]
    if lt:
        out["fv_within_1mm"] = f"{sum(v <= 1.0 for v in lt)}/{len(lt)}"
    uo = [c for c in mouth.get("protrusion_mm", []) if c["phone"] in ("uw", "ow")]
    if uo:
        out["uw_ow_rounded"] = f"{sum(rounded(c) for c in uo)}/{len(uo)}"
    return out


def rounded(c):
    """Whether a /uw ow/ centre of the report's protrusion_mm meets issue 14's rounding: both lips >= 3 mm forward,
    the mouth >= 15 % narrower, and (with a mouth opening) a round opening: <= 20 mm wide, >= 0.3 as high."""
    ok = c["upper"] >= 3.0 and c["lower"] >= 3.0 and c["narrower_pct"] >= 15.0
    if "opening_width_mm" in c:
        ok = ok and c["opening_width_mm"] <= 20.0 and c["opening_height_mm"] >= 0.3 * c["opening_width_mm"]
    return ok


def cli_lines():
    """(name, args) of the lines timed through the command line."""
    from mimetic.core.speech import alignment, tts

    lines = []
    if (SPEECH / "greasy_us1.pho").is_file():
        lines.append(("greasy_us1.pho + wav", ["--phonemes", str(SPEECH / "greasy_us1.pho"),
                                               "--audio", str(SPEECH / "greasy_us1.wav")]))
    if tts.available():
        lines += [(f"text: {t[:24]}", ["--text", t]) for t in SHORT_TEXTS]
    try:
        alignment.model_files()
        have_sphinx = True
    except Exception:
        have_sphinx = False
    for wav, words in RECORDINGS:
        if have_sphinx and (SPEECH / wav).is_file():
            lines.append((f"{wav} aligned", ["--audio", str(SPEECH / wav), "--transcript", words]))
    return lines


def cli_section(report):
    """(d) and (e): whole CLI calls."""
    from mimetic.core.speech import tts

    rows = []
    with tempfile.TemporaryDirectory(prefix="mimetic-bench-") as folder:
        lines = cli_lines()
        if lines:
            # the first call as the user finds things (the head in the user cache, or built into it)
            wall, rss, rep = cli_call(lines[0][1], folder)
            report["cli_first_call"] = {"wall_s": wall, "peak_mb": rss, "head_s": rep["stages_s"].get("head_s")}
            print(f"  first call: {wall:.1f} s (head {rep['stages_s'].get('head_s', 0):.1f} s)", flush=True)
        for name, args in lines:
            samples = [cli_call(args, folder) for _ in range(CLI_REPEATS)]
            k = int(np.argsort([w for w, _, _ in samples])[len(samples) // 2])
            wall, rss, rep = samples[k]
            rows.append({"input": name, "audio_s": rep["duration_s"], "frames": rep["frames"], "cli_wall_s": wall,
                         "head_s": rep["stages_s"].get("head_s"), "simulate_s": rep["stages_s"].get("simulate_s"),
                         "peak_mb": max(r for _, r, _ in samples),
                         "x_real_time": rep["duration_s"] / wall, **mouth_figures(rep)})
            print(f"  {name}: {wall:.2f} s for {rep['duration_s']:.2f} s of speech", flush=True)
        long_rows = []
        if tts.available():
            for chars in LONG_CHARS:
                wall, rss, rep = cli_call(["--text", long_text(chars)], folder)
                long_rows.append({"chars": chars, "audio_s": rep["duration_s"], "frames": rep["frames"],
                                  "cli_wall_s": wall, "s_per_audio_s": wall / rep["duration_s"], "peak_mb": rss,
                                  "simulate_s": rep["stages_s"]["simulate_s"],
                                  "svd_s": rep["stages_s"]["compression_table_s"], "svd": rep["svd"]["method"],
                                  "on_disk": rep["frames_on_disk"], "rms_mm": rep["rms_mm"]})
                print(f"  {chars} characters: {wall:.0f} s, {rss:.0f} MB", flush=True)
    report["cli"], report["long"] = rows, long_rows
    cols = [("input", 26, None), ("audio_s", 7, "{:.2f}"), ("cli_wall_s", 10, "{:.2f}"), ("head_s", 6, "{:.2f}"),
            ("simulate_s", 10, "{:.2f}"), ("x_real_time", 11, "{:.2f}"), ("peak_mb", 7, "{:.0f}"),
            ("contact_worst_mm", 16, "{:.2f}"), ("open_worst_mm2", 14, "{:.2f}"), ("fv_within_1mm", 13, None),
            ("protrusion_median_mm", 20, "{:.2f}"), ("uw_ow_rounded", 13, None)]
    print("\n" + table(rows, cols, f"(d) the whole bake-speech call (median of {CLI_REPEATS}), and the mouth"))
    cols = [("chars", 6, "{:d}"), ("audio_s", 8, "{:.1f}"), ("frames", 7, "{:d}"), ("cli_wall_s", 10, "{:.1f}"),
            ("s_per_audio_s", 13, "{:.3f}"), ("simulate_s", 10, "{:.1f}"), ("svd_s", 7, "{:.1f}"), ("svd", 10, None),
            ("peak_mb", 7, "{:.0f}"), ("rms_mm", 7, "{:.4f}")]
    print("\n" + table(long_rows, cols, "(e) long texts: time and memory against length"))
    targets = {}
    short = [r for r in rows if 2.0 <= r["audio_s"] <= 4.5]
    if short:
        targets["a 3 s line from the command line in <= 5 s wall, interpreter start included (every such line)"] = \
            max(r["cli_wall_s"] for r in short) <= 5.0
    if len(long_rows) == 2:
        a, b = long_rows
        grow = b["audio_s"] / a["audio_s"]
        targets[f"memory does not grow with the frames (x{b['peak_mb'] / a['peak_mb']:.2f} for x{grow:.1f} "
                f"the speech; <= x1.25)"] = b["peak_mb"] <= 1.25 * a["peak_mb"]
        targets[f"time linear in length (x{b['cli_wall_s'] / a['cli_wall_s']:.2f} for x{grow:.1f}; "
                f"within 25 %)"] = b["cli_wall_s"] / a["cli_wall_s"] <= 1.25 * grow
    lt = [r for r in rows if "fv_within_1mm" in r]
    sealed = [r for r in rows if "contact_worst_mm" in r]
    if sealed:
        targets["from the command line, every /p b m/ centre: lip contact lines within 0.3 mm, <= 2 mm^2 open"] = all(
            r["contact_worst_mm"] <= 0.3 and r["open_worst_mm2"] <= 2.0 for r in sealed)
    if lt:
        n = sum(int(r["fv_within_1mm"].split("/")[0]) for r in lt)
        d = sum(int(r["fv_within_1mm"].split("/")[1]) for r in lt)
        targets[f">= 90 % of /f v/ with the lower lip within 1 mm of the upper incisors ({n}/{d})"] = n >= 0.9 * d
    ro = [r for r in rows if "uw_ow_rounded" in r]
    if ro:
        n = sum(int(r["uw_ow_rounded"].split("/")[0]) for r in ro)
        d = sum(int(r["uw_ow_rounded"].split("/")[1]) for r in ro)
        targets[f"from the command line, every /uw ow/ rounded: both lips >= 3 mm forward, >= 15 % narrower, a "
                f"round opening ({n}/{d})"] = n == d
    return targets

def mouth_section(report):
    """(g): /f v/ and /uw ow w/ on held-out lines, baked in this process; returns its targets."""
    import bpy

    import mimetic
    from mimetic.addon import speech
    from mimetic.addon.muscle_fit import build_muscles
    from mimetic.addon.scene import head_root_of, write_head
    from mimetic.core.io.head_cache import shared_generic_head as generic_head
    from mimetic.core.speech import tts

    if not tts.available():
        print("  (skipping (g): espeak-ng is not installed)")
        return {}
    print("\nmimetic bench speech — the mouth at /f v/ and /uw ow w/ ...", flush=True)
    labio, rows_round, tongue = [], [], []
    mimetic.register()
    try:
        bpy.ops.wm.read_homefile(use_empty=True)
        skin = head_root_of(write_head(generic_head()))
        build_muscles(skin)
        for text in MOUTH_TEXTS:
            _, _, _, rep, plan = run_one(skin, lambda t=text: speech.load_input(text=t))
            plan.source.close()
            m = rep["mouth"]
            for key, part in (("blade_to_palate_mm", "blade"), ("dorsum_to_palate_mm", "dorsum")):
                for c in m.get("tongue", {}).get(key, []):
                    tongue.append({"input": text[:26], "phone": c["phone"], "t_s": c["t"], "part": part,
                                   "to_palate_mm": c["value"]})
            for c in m.get("lower_lip_to_upper_teeth_mm", []):
                labio.append({"input": text[:26], "phone": c["phone"], "t_s": c["t"], "teeth_mm": c["value"]})
            for c in m.get("protrusion_mm", []):
                rows_round.append({"input": text[:26], "phone": c["phone"], "t_s": c["t"], "upper_mm": c["upper"],
                                "lower_mm": c["lower"], "narrower_pct": c["narrower_pct"],
                                "opening": f"{c.get('opening_width_mm', 0):.1f} x {c.get('opening_height_mm', 0):.1f}",
                                "opening_width_mm": c.get("opening_width_mm", float("nan")),
                                "opening_height_mm": c.get("opening_height_mm", float("nan")),
                                "opening_mm2": c.get("opening_mm2", float("nan"))})
    finally:
        bpy.ops.wm.read_homefile(use_empty=True)
        mimetic.unregister()
    report["mouth_labiodentals"], report["mouth_rounded"], report["tongue"] = labio, rows_round, tongue
    cols = [("input", 26, None), ("phone", 5, None), ("t_s", 6, "{:.3f}"), ("teeth_mm", 8, "{:.2f}")]
    print("\n" + table(labio, cols, "(g) lower lip to the upper incisal edges at every /f v/ centre (mm)"))
    cols = [("input", 26, None), ("phone", 5, None), ("t_s", 6, "{:.3f}"), ("upper_mm", 8, "{:.2f}"),
            ("lower_mm", 8, "{:.2f}"), ("narrower_pct", 12, "{:.1f}"), ("opening", 12, None),
            ("opening_mm2", 11, "{:.0f}")]
    print("\n" + table(rows_round, cols, "(g) at every /uw ow w/ centre: protrusion against rest, narrowing, the open "
                                       "part in the front view (mm)"))
    cols = [("input", 26, None), ("phone", 5, None), ("t_s", 6, "{:.3f}"), ("part", 6, None),
            ("to_palate_mm", 12, "{:.2f}")]
    print("\n" + table(tongue, cols, "(g) the tongue at every /t d n l/ (blade) and /k g ng/ (dorsum) centre: least "
                                    "distance to the palate (mm; at rest 16 and 8)"))
    targets = {}
    if labio:
        n = sum(r["teeth_mm"] <= 1.0 for r in labio)
        targets[f"held-out lines: >= 90 % of /f v/ with the lower lip within 1 mm of the upper incisors "
                f"({n}/{len(labio)})"] = n >= 0.9 * len(labio)
    uo = [r for r in rows_round if r["phone"] in ("uw", "ow")]
    if uo:
        ok = [r for r in uo if r["upper_mm"] >= 3.0 and r["lower_mm"] >= 3.0 and r["narrower_pct"] >= 15.0]
        targets[f"held-out lines: every /uw ow/ with both lips >= 3 mm forward and the mouth >= 15 % narrower "
                f"({len(ok)}/{len(uo)})"] = len(ok) == len(uo)
        ok = [r for r in uo if r["opening_width_mm"] <= 20.0 and r["opening_height_mm"] >= 0.3 * r["opening_width_mm"]]
        targets[f"held-out lines: every /uw ow/ opening round from the front, <= 20 mm wide and >= 0.3 as high "
                f"({len(ok)}/{len(uo)})"] = len(ok) == len(uo)
    return targets


def alignment_section(report):
    """(f): alignment error against references; returns its targets."""
    from mimetic.core.speech import alignment, phone_files, tts
    from tests.speech_reference import boundary_errors, voiced_region

    try:
        alignment.model_files()
    except Exception as e:
        print(f"  (skipping alignment: {e})")
        return {}
    rows = []
    cases = []
    if (SPEECH / "greasy_us1.wav").is_file():
        samples, rate = tts.read_wav(SPEECH / "greasy_us1.wav")
        cases.append(("greasy_us1.wav vs .pho", samples, rate, GREASY,
                      phone_files.read_phones(SPEECH / "greasy_us1.pho")))
    if tts.available():
        for text in SHORT_TEXTS:
            speech = tts.synthesize(text, route="events")
            cases.append((f"espeak: {text[:22]}", speech.samples, speech.sample_rate, text, speech.track))
    for name, samples, rate, text, reference in cases:
        t = time.perf_counter()
        result = alignment.align_speech(samples, rate, text)
        wall = time.perf_counter() - t
        errors, matched = boundary_errors(reference, result.track)
        rows.append({"input": name, "boundaries": len(errors), "median_ms": 1e3 * float(np.median(errors)),
                     "p90_ms": 1e3 * float(np.percentile(errors, 90)), "matched": matched, "wall_s": wall,
                     "audio_s": len(samples) / rate})
    for wav, words in RECORDINGS:
        if (SPEECH / wav).is_file():
            samples, rate = tts.read_wav(SPEECH / wav)
            t = time.perf_counter()
            result = alignment.align_speech(samples, rate, words)
            wall = time.perf_counter() - t
            first, last = voiced_region(samples, rate)
            outside = max(0.0, first - result.words[0].start, result.words[-1].end - last)
            rows.append({"input": f"{wav} (a person)", "words": f"{len(result.words)}/"
                         f"{len(alignment.transcript_words(words))}", "outside_voiced_ms": 1e3 * outside,
                         "wall_s": wall, "audio_s": len(samples) / rate})
    report["alignment"] = rows
    cols = [("input", 28, None), ("audio_s", 7, "{:.2f}"), ("boundaries", 10, "{:d}"), ("median_ms", 9, "{:.1f}"),
            ("p90_ms", 7, "{:.1f}"), ("matched", 7, "{:.2f}"), ("words", 6, None), ("outside_voiced_ms", 17, "{:.1f}"),
            ("wall_s", 7, "{:.2f}")]
    print("\n" + table(rows, cols, "(f) recorded voice: alignment against independent references"))
    timed = [r for r in rows if "median_ms" in r]
    people = [r for r in rows if "words" in r]
    targets = {}
    if timed:
        targets["phone boundaries within a 30 ms median (every reference)"] = max(r["median_ms"] for r in timed) < 30
    if people:
        targets["a person's recordings: every word aligned, within 30 ms of the voiced region"] = all(
            r["outside_voiced_ms"] <= 30 + 1e-6 and len(set(r["words"].split("/"))) == 1 for r in people)
    return targets


def plot(path, errors):
    """Error (RMS mm, log) against K for each input: the compressed mode's error-against-keys curves."""
    import cv2

    w, h, m = 720, 420, 60
    img = np.full((h, w, 3), 255, np.uint8)
    comp = [e for e in errors if e["mode"] == "compressed"]
    if not comp:
        cv2.imwrite(path, img)
        return
    ks = sorted({e["keys"] for e in comp})
    vals = np.array([max(e["rms_mm"], 1e-6) for e in comp])
    lo, hi = np.log10(vals.min()) - 0.2, np.log10(vals.max()) + 0.2
    X = lambda k: int(m + (ks.index(k) / max(len(ks) - 1, 1)) * (w - 2 * m))          # noqa: E731
    Y = lambda v: int(h - m - (np.log10(max(v, 1e-6)) - lo) / (hi - lo) * (h - 2 * m))  # noqa: E731
    colours = [(200, 60, 60), (60, 140, 60), (60, 60, 200), (180, 120, 20), (120, 40, 160), (20, 150, 170)]
    names = list(dict.fromkeys(e["input"] for e in comp))
    for i, name in enumerate(names):
        pts = [(X(e["keys"]), Y(e["rms_mm"])) for e in comp if e["input"] == name]
        for a, b in zip(pts, pts[1:]):
            cv2.line(img, a, b, colours[i % 6], 2, cv2.LINE_AA)
        cv2.putText(img, name, (m + 10, m + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colours[i % 6], 1, cv2.LINE_AA)
    for k in ks:
        cv2.putText(img, f"K={k}", (X(k) - 15, h - m + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "RMS error (mm, log) vs shape keys", (m, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1,
                cv2.LINE_AA)
    cv2.imwrite(path, img)


if __name__ == "__main__":
    sys.exit(main(options("speech")))
