"""Decimation benchmark: `python -m mimetic bench decimate [--json FILE] [--png FILE]` (from a checkout).

Both shared scans (../shared/data/heads: Igea 268k triangles, closed; Lee Perry-Smith 17.7k, with mouth and eye
openings), read with core.io.scan.load_scan into the head frame in metres, decimated to 1k, 2k, 3.5k and 8k
triangles side by side in the same run by
- Mimetic: core.geometry.decimation.decimate with its defaults ("mimetic"), and with the eye/mouth weight field of
  core.geometry.decimation.feature_weights ("mimetic+features"), and without its steering bound, the quadrics'
  order alone ("mimetic-qem", steer=False); a run bounded only by --max-error-mm 0.9
  ("mimetic bound"); and a sweep of its angle floor (min_angle_deg) at 3.5k on Igea;
- Blender's Decimate modifier (collapse, ratio = target / input triangles) through the bpy wheel: seconds of the
  modifier's evaluation alone, and of the whole round trip (mesh built with foreach_set, modifier added, depsgraph
  evaluated, triangles read back, mesh removed) as blender_round_trip_s;
- fast-simplification (the Fast-Quadric-Mesh-Simplification wrapper, a test-only dependency).
The anchors get the scan in millimetres (its file's units, in the head frame): fast-simplification's collapse
threshold is absolute (1e-9 (iteration + 3)^agg, for meshes of unit size), and fed metres it collapses far too eagerly
(2.6 mm instead of 0.95 mm at 3.5k on Igea); Blender's result is the same in either unit.

Every result is measured the same way: max / RMS one-sided error in mm from dense area-uniform samples of the
original (core.geometry.surface_error: 4 per mm^2 plus the vertices, the same points for every tool) to the result;
the 5th-percentile minimum angle, longest edge / mean edge and the eye/mouth triangle density over the rest's
(core.geometry.mesh_quality.quality_report, the feature points the eye corners and lip corners of
tests/fixtures/landmarks, mapped into the head frame by core.io.scan.read_landmarks); triangles reached.
Seconds are medians over interleaved repeats (each repeat runs every tool once at one size); ratio_to_fast is the
median of each repeat's own ratio to fast-simplification's time in that repeat, so a slow spell of the machine slows
both. Mimetic's first call (JIT compile, or loading the numba cache) is timed apart and left out of the medians.

Targets (issue 11) at 3.5k on Igea: max <= 0.90 mm and <= fast-simplification's in this run, 5th-percentile minimum
angle >= 20 deg, longest edge <= 3x the mean, time <= 2x fast-simplification's; on the error-against-minimum-angle
plot no anchor point both more accurate and better shaped than a point of Mimetic's angle-floor sweep. On Lee
Perry-Smith (3.5k, with the feature weights) max <= 1.0 mm with eye/mouth density >= 2x the rest. A run with
--max-error-mm E never exceeds E on the verification samples.

A short run chooses less: `--sizes 3500 --scans igea --repeats 3 [--tools mimetic,fast] [--no-sweep] [--no-bound]`,
given to the file run directly (`python -m tests.benchmarks.decimate ...`), or to `python -m mimetic bench decimate`
where the CLI hands a benchmark the words it does not know itself as args.options.
"""

import argparse
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from tests.benchmarks.output import finish, machine, table

ROOT = Path(__file__).resolve().parents[2]
SCANS = ROOT.parent / "shared" / "data" / "heads"
FIXTURES = ROOT / "tests" / "fixtures" / "landmarks"
SCAN_FILES = {"igea": "igea_mm", "leeperrysmith": "leeperrysmith_mm"}
SIZES = (1000, 2000, 3500, 8000)
TARGET_SIZE = 3500
SWEEP_ANGLES = (0.0, 10.0, 15.0, 20.0, 25.0, 30.0)
REPEATS = 3
TOOLS = ("mimetic", "mimetic+features", "mimetic-qem", "blender", "fast")
# Eye and lip corners: the points the eye/mouth density is measured around (and Mimetic's weight field centred on).
FEATURES = ("eye_inner_L", "eye_inner_R", "eye_outer_L", "eye_outer_R", "lip_corner_L", "lip_corner_R")
FEATURE_RADIUS_M = 0.02         # quality_report's own default radius, so the weights cover what is measured
FEATURE_GAIN = 4.0              # Mimetic's collapse cost multiplied by this at a feature point, by 1 beyond the radius
# "The rest of the face" (issue 11): triangles within this distance of the feature points' centroid (between the
# eyes and the mouth, on the nose), so the back of the head and the neck do not count as the rest.
FACE_RADIUS_M = 0.09
BOUND_MM = 0.9                  # the --max-error-mm run: Igea's target error
# A result "reaches" its target count within this fraction (fast-simplification stops a couple of triangles short);
# a sweep setting that stops far from it (its angle floor refuses the collapses) is not a 3.5k result.
REACHED = 0.01
ANCHOR_SCALE = 1000.0           # metres -> millimetres for the anchors (see the module docstring)


class Scan(NamedTuple):
    """A scan as every tool gets it: vertices (n, 3) float64 metres (head frame), faces (m, 3) int64, the feature
    points (k, 3) metres, and the error samples (q, 3) metres of its surface (one set for every tool)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    features: np.ndarray
    samples: np.ndarray


class Result(NamedTuple):
    """One tool's output: vertices (p, 3) float64 metres, faces (t, 3) int64, seconds timed, extra figures."""

    vertices: np.ndarray
    faces: np.ndarray
    seconds: float
    extra: dict


def options(argv=None):
    """--json, --png (as every benchmark) and the choices that make a run short."""
    p = argparse.ArgumentParser(prog="mimetic bench decimate")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    p.add_argument("--png", metavar="FILE", help="write the plots")
    p.add_argument("--sizes", default=",".join(map(str, SIZES)), help="target triangle counts (1000,2000,3500,8000)")
    p.add_argument("--scans", default=",".join(SCAN_FILES), help="igea,leeperrysmith")
    p.add_argument("--tools", default=",".join(TOOLS), help=",".join(TOOLS))
    p.add_argument("--repeats", type=int, default=REPEATS, help=f"timed repeats per result ({REPEATS})")
    p.add_argument("--no-sweep", dest="sweep", action="store_false", help="skip the angle-floor sweep")
    p.add_argument("--no-bound", dest="bound", action="store_false", help="skip the --max-error-mm run")
    return p.parse_args(argv)


def settings(args):
    """The run's choices: those of `args` where it has them (a direct run, or the CLI's args.options: the words
    after `bench decimate` it did not know), else the full benchmark."""
    if getattr(args, "options", None):
        args = options(list(args.options))
    def listed(value, kind, known=None):
        out = [kind(s.strip()) for s in str(value).split(",") if s.strip()]
        bad = [s for s in out if known is not None and s not in known]
        if bad:
            raise SystemExit(f"mimetic bench decimate: unknown {', '.join(map(str, bad))} (known: {', '.join(known)})")
        return out

    return {"sizes": listed(getattr(args, "sizes", None) or ",".join(map(str, SIZES)), int),
            "scans": listed(getattr(args, "scans", None) or ",".join(SCAN_FILES), str, SCAN_FILES),
            "tools": listed(getattr(args, "tools", None) or ",".join(TOOLS), str, TOOLS),
            "repeats": max(1, int(getattr(args, "repeats", None) or REPEATS)),
            "sweep": bool(getattr(args, "sweep", True)), "bound": bool(getattr(args, "bound", True))}


# --- the scans ------------------------------------------------------------------------------------------------------

def load(key):
    """The Scan for SCAN_FILES[key], or None (with the reason printed) when the shared data is absent."""
    from mimetic.core.geometry.surface_error import sample_surface
    from mimetic.core.io.scan import load_scan, read_landmarks

    name = SCAN_FILES[key]
    path = SCANS / f"{name}.ply"
    if not path.is_file():
        print(f"  (skipping {key}: {path} not found — the shared scans live in ../shared/data/heads beside the "
              f"checkout)", flush=True)
        return None
    mesh, report = load_scan(path, units="mm", up="+y", forward="+z")
    landmarks, _, _ = read_landmarks(FIXTURES / f"{name}.json", report)
    features = np.stack([landmarks[k] for k in FEATURES])
    samples, _ = sample_surface(mesh.vertices, mesh.faces)
    return Scan(key, np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), features, samples)


# --- the tools --------------------------------------------------------------------------------------------------------

def mimetic_decimate(scan, triangles=None, features=False, **options):
    """Mimetic's decimation of `scan` (features: with the eye/mouth weight field). Timed: decimate() alone."""
    from mimetic.core.geometry import decimation

    weights = None
    if features:
        weights = decimation.feature_weights(scan.vertices, scan.features, FEATURE_RADIUS_M, FEATURE_GAIN)
    t = time.perf_counter()
    out = decimation.decimate(scan.vertices, scan.faces, triangles=triangles, weights=weights, **options)
    seconds = time.perf_counter() - t
    report = {k: v for k, v in dict(out.report).items() if isinstance(v, (bool, int, float, str))}
    return Result(np.asarray(out.vertices, np.float64), np.asarray(out.faces, np.int64), seconds,
                  {"mimetic_report": report})


def fast_decimate(scan, triangles):
    """fast-simplification at its defaults (agg 7), fed millimetres. Timed: simplify() alone."""
    import fast_simplification

    points = scan.vertices * ANCHOR_SCALE
    t = time.perf_counter()
    v, f = fast_simplification.simplify(points, scan.faces.astype(np.int32), 1.0 - triangles / len(scan.faces))
    seconds = time.perf_counter() - t
    return Result(np.asarray(v, np.float64) / ANCHOR_SCALE, np.asarray(f, np.int64), seconds, {})


def blender_decimate(scan, triangles):
    """Blender's Decimate modifier (collapse) on a mesh made for the call, fed millimetres. Timed: the depsgraph
    evaluation with the modifier (seconds), and build + evaluate + read back + remove (blender_round_trip_s)."""
    import bpy

    v, f = scan.vertices * ANCHOR_SCALE, scan.faces
    t0 = time.perf_counter()
    mesh = bpy.data.meshes.new(f"bench_{scan.name}")
    mesh.vertices.add(len(v))
    mesh.vertices.foreach_set("co", v.astype(np.float32).ravel())
    mesh.loops.add(3 * len(f))
    mesh.loops.foreach_set("vertex_index", f.astype(np.int32).ravel())
    mesh.polygons.add(len(f))
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(f), 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    obj = bpy.data.objects.new(mesh.name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    try:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()                       # the plain mesh evaluated first, so the timing below is the modifier's
        mod = obj.modifiers.new("Decimate", "DECIMATE")
        mod.decimate_type = "COLLAPSE"
        mod.ratio = min(1.0, triangles / len(f))
        t = time.perf_counter()
        obj.update_tag()
        depsgraph.update()
        evaluated = obj.evaluated_get(depsgraph)
        out = evaluated.to_mesh()
        seconds = time.perf_counter() - t
        out.calc_loop_triangles()
        co = np.empty(3 * len(out.vertices), np.float32)
        out.vertices.foreach_get("co", co)
        tri = np.empty(3 * len(out.loop_triangles), np.int32)
        out.loop_triangles.foreach_get("vertices", tri)
        evaluated.to_mesh_clear()
    finally:
        bpy.data.objects.remove(obj)
        bpy.data.meshes.remove(mesh)
    round_trip = time.perf_counter() - t0
    return Result(co.reshape(-1, 3).astype(np.float64) / ANCHOR_SCALE, tri.reshape(-1, 3).astype(np.int64), seconds,
                  {"blender_round_trip_s": round_trip})


def run_tool(tool, scan, triangles):
    """One timed call of `tool` at `triangles`."""
    if tool == "fast":
        return fast_decimate(scan, triangles)
    if tool == "blender":
        return blender_decimate(scan, triangles)
    if tool == "mimetic-qem":
        return mimetic_decimate(scan, triangles, steer=False)
    return mimetic_decimate(scan, triangles, features=tool == "mimetic+features")


def available(tools):
    """The tools that can run here, and why each other cannot."""
    import importlib

    ok, missing = [], {}
    modules = {"mimetic": "mimetic.core.geometry.decimation", "mimetic+features": "mimetic.core.geometry.decimation",
               "mimetic-qem": "mimetic.core.geometry.decimation", "blender": "bpy", "fast": "fast_simplification"}
    for tool in tools:
        try:
            importlib.import_module(modules[tool])
            ok.append(tool)
        except ImportError as e:
            missing[tool] = f"{modules[tool]} cannot be imported ({e})"
    return ok, missing


# --- the measures -----------------------------------------------------------------------------------------------------

def measure(scan, result):
    """The figures every tool is judged by: error on the scan's samples, triangle quality, density at the features
    over the rest of the head (feature_density_ratio) and over the rest of the face (face_feature_density_ratio)."""
    from mimetic.core.geometry.mesh_quality import quality_report, region_density
    from mimetic.core.geometry.surface_error import distance_to_surface

    err = distance_to_surface(scan.samples, result.vertices, result.faces)
    q = quality_report(result.vertices, result.faces, feature_points=list(scan.features),
                       feature_radius=FEATURE_RADIUS_M)
    centre = scan.features.mean(axis=0)
    face = np.linalg.norm(result.vertices[result.faces].mean(axis=1) - centre, axis=1) <= FACE_RADIUS_M
    return {"triangles": q["triangles"], "vertices": q["vertices"], "max_error_mm": err.max_mm,
            "rms_error_mm": err.rms_mm, "mean_error_mm": err.mean_mm, "p99_error_mm": err.p99_mm,
            "min_angle_deg": q["min_angle_deg"], "min_angle_p5_deg": q["min_angle_p5_deg"],
            "longest_edge_mm": q["longest_edge_mm"], "mean_edge_mm": q["mean_edge_mm"],
            "longest_over_mean_edge": q["longest_over_mean_edge"],
            "feature_density_ratio": q.get("feature_density_ratio", float("nan")),
            "face_feature_density_ratio": region_density(result.vertices, result.faces[face], scan.features,
                                                         FEATURE_RADIUS_M)}


def reached(row):
    """Whether `row` ended within REACHED of its target triangle count (True for a run without a count)."""
    target = row.get("target_triangles")
    return not target or abs(row["triangles"] - target) <= REACHED * target


def dominated(points, anchors):
    """Pairs (anchor, point) where the anchor is both more accurate (smaller max_error_mm) and better shaped (larger
    min_angle_p5_deg) than the point. points, anchors: rows with those keys (and a label under "label")."""
    return [(a["label"], p["label"]) for a in anchors for p in points
            if a["max_error_mm"] < p["max_error_mm"] and a["min_angle_p5_deg"] > p["min_angle_p5_deg"]]


def timed_sizes(scan, sizes, tools, repeats):
    """Rows per (tool, size): the interleaved repeats' median seconds, their ratio to fast-simplification's, and the
    figures of the last result (every tool here is deterministic: the triangle count is checked across repeats).
    A tool that fails (a MimeticError) at a size is reported with its message instead of figures."""
    from mimetic.core.errors import MimeticError

    rows = []
    for size in sizes:
        times = {tool: [] for tool in tools}
        last, counts, extra, failed = {}, {tool: set() for tool in tools}, {tool: [] for tool in tools}, {}
        for _ in range(repeats):
            for tool in tools:
                if tool in failed:
                    continue
                try:
                    r = run_tool(tool, scan, size)
                except MimeticError as e:
                    failed[tool] = str(e)
                    print(f"  {scan.name:13s} {size:5d} {tool:17s} failed: {e}", flush=True)
                    continue
                times[tool].append(r.seconds)
                counts[tool].add(len(r.faces))
                extra[tool].append(r.extra)
                last[tool] = r
        fast = np.array(times["fast"]) if "fast" in times and "fast" not in failed else None
        for tool in tools:
            if tool in failed:
                rows.append({"scan": scan.name, "tool": tool, "target_triangles": size,
                             "input_triangles": len(scan.faces), "failed": failed[tool]})
                continue
            t = np.array(times[tool])
            row = {"scan": scan.name, "tool": tool, "target_triangles": size, "input_triangles": len(scan.faces),
                   "seconds": float(np.median(t)), "seconds_repeats": t.tolist(),
                   "deterministic": len(counts[tool]) == 1, **measure(scan, last[tool])}
            if fast is not None:
                row["ratio_to_fast"] = float(np.median(t / fast))
            if tool == "blender":
                row["blender_round_trip_s"] = float(np.median([e["blender_round_trip_s"] for e in extra[tool]]))
            if tool.startswith("mimetic"):
                row["mimetic_report"] = last[tool].extra["mimetic_report"]
                # decimate()'s own split: the collapses and flips, and the verification on dense samples.
                own = np.array([e["mimetic_report"].get("seconds", np.nan) for e in extra[tool]])
                row["mimetic_collapse_s"] = float(np.median(own))
                row["mimetic_verify_s"] = float(np.median([e["mimetic_report"].get("verify_seconds", np.nan)
                                                           for e in extra[tool]]))
                if fast is not None:
                    row["collapse_ratio_to_fast"] = float(np.median(own / fast))
            rows.append(row)
            print(f"  {scan.name:13s} {size:5d} {tool:17s} {row['seconds']:7.3f} s  max {row['max_error_mm']:.3f} mm"
                  f"  p5 angle {row['min_angle_p5_deg']:5.1f}  {row['triangles']} tris", flush=True)
    return rows


def sweep(scan, size):
    """Mimetic's angle floor against error and shape at `size` (one timed run per setting)."""
    from mimetic.core.errors import MimeticError

    rows = []
    for angle in SWEEP_ANGLES:
        try:
            r = mimetic_decimate(scan, size, min_angle_deg=angle)
        except MimeticError as e:
            print(f"  sweep min_angle_deg={angle:4.1f} failed: {e}", flush=True)
            continue
        row = {"scan": scan.name, "tool": "mimetic", "min_angle_floor_deg": angle, "target_triangles": size,
               "seconds": r.seconds, **measure(scan, r), "label": f"{angle:g}"}
        rows.append(row)
        print(f"  sweep min_angle_deg={angle:4.1f}: max {row['max_error_mm']:.3f} mm, p5 angle "
              f"{row['min_angle_p5_deg']:.1f}", flush=True)
    return rows


def bounded(scan, bound_mm):
    """Mimetic stopped at the bound alone (no triangle count); checked on the verification samples and on a second,
    independent set."""
    from mimetic.core.errors import MimeticError
    from mimetic.core.geometry.surface_error import distance_to_surface, sample_surface

    try:
        r = mimetic_decimate(scan, None, max_error_mm=bound_mm)
    except MimeticError as e:
        print(f"  {scan.name} --max-error-mm {bound_mm} failed: {e}", flush=True)
        return {"scan": scan.name, "tool": "mimetic bound", "max_error_bound_mm": bound_mm,
                "input_triangles": len(scan.faces), "failed": str(e)}
    row = {"scan": scan.name, "tool": "mimetic bound", "max_error_bound_mm": bound_mm, "target_triangles": None,
           "input_triangles": len(scan.faces), "seconds": r.seconds, **measure(scan, r),
           "mimetic_report": r.extra["mimetic_report"]}
    other, _ = sample_surface(scan.vertices, scan.faces, seed=1)
    row["max_error_other_samples_mm"] = distance_to_surface(other, r.vertices, r.faces).max_mm
    print(f"  {scan.name} --max-error-mm {bound_mm}: {row['triangles']} tris, max {row['max_error_mm']:.3f} mm "
          f"(other samples {row['max_error_other_samples_mm']:.3f})", flush=True)
    return row


# --- the targets ------------------------------------------------------------------------------------------------------

def pick(rows, scan, tool, size):
    """The measured row of `tool` on `scan` at `size` triangles, or None."""
    return next((r for r in rows if r["scan"] == scan and r["tool"] == tool and r["target_triangles"] == size
                 and "failed" not in r), None)


def targets(rows, sweep_rows, bound_rows, originals=()):
    """{name: {"pass", "value", "limit", "note"}}: issue 11's targets with the numbers they were judged on; a target
    that this run could not measure (a tool or scan left out) fails with the reason as its note."""
    out = {}

    def judge(name, value, limit, ok, note=""):
        out[name] = {"pass": bool(ok) if value is not None else False, "value": value, "limit": limit,
                     "note": note if value is not None else note or "not measured in this run"}

    m, fast = pick(rows, "igea", "mimetic", TARGET_SIZE), pick(rows, "igea", "fast", TARGET_SIZE)
    blender = pick(rows, "igea", "blender", TARGET_SIZE)
    get = lambda r, k: None if r is None else r[k]                                                      # noqa: E731
    judge("igea 3.5k: max error <= 0.90 mm", get(m, "max_error_mm"), 0.90,
          m is not None and m["max_error_mm"] <= 0.90)
    limit = get(fast, "max_error_mm")
    judge("igea 3.5k: max error <= fast-simplification's (this run)", get(m, "max_error_mm"), limit,
          m is not None and limit is not None and m["max_error_mm"] <= limit,
          "" if limit is not None else "fast-simplification not measured")
    judge("igea 3.5k: 5th-percentile minimum angle >= 20 deg", get(m, "min_angle_p5_deg"), 20.0,
          m is not None and m["min_angle_p5_deg"] >= 20.0)
    judge("igea 3.5k: longest edge <= 3x mean edge", get(m, "longest_over_mean_edge"), 3.0,
          m is not None and m["longest_over_mean_edge"] <= 3.0)
    ratio = get(m, "ratio_to_fast") if fast is not None else None
    judge("igea 3.5k: time <= 2x fast-simplification's (median of per-repeat ratios)", ratio, 2.0,
          ratio is not None and ratio <= 2.0,
          "" if ratio is None else f"{m['seconds']:.3f} s against {fast['seconds']:.3f} s; without decimate()'s "
                                   f"verification x{m.get('collapse_ratio_to_fast', float('nan')):.2f}")
    judge("igea 3.5k: reaches 3500 triangles (within 1%)", get(m, "triangles"), TARGET_SIZE,
          m is not None and reached(m))
    anchors = [dict(r, label=r["tool"]) for r in (fast, blender) if r is not None]
    at_size = [r for r in sweep_rows if reached(r)]
    if at_size and anchors:
        beaten = dominated(at_size, anchors)
        short = [f"min_angle_deg={r['label']} stopped at {r['triangles']} triangles (left out)"
                 for r in sweep_rows if not reached(r)]
        judge("igea 3.5k: no anchor both more accurate and better shaped than a Mimetic sweep point", len(beaten), 0,
              not beaten, "; ".join([f"{a} beats min_angle_deg={p}" for a, p in beaten] + short))
    else:
        judge("igea 3.5k: no anchor both more accurate and better shaped than a Mimetic sweep point", None, 0, False,
              "needs the sweep and an anchor at 3.5k on Igea")
    lps = pick(rows, "leeperrysmith", "mimetic+features", TARGET_SIZE)
    judge("leeperrysmith 3.5k (features): max error <= 1.0 mm", get(lps, "max_error_mm"), 1.0,
          lps is not None and lps["max_error_mm"] <= 1.0)
    others = [(t, pick(rows, "leeperrysmith", t, TARGET_SIZE)) for t in ("mimetic", "blender", "fast")]
    judge("leeperrysmith 3.5k (features): eye/mouth density >= 2x the rest of the face",
          get(lps, "face_feature_density_ratio"), 2.0, lps is not None and lps["face_feature_density_ratio"] >= 2.0,
          "; ".join([f"{t} {r['face_feature_density_ratio']:.2f}" for t, r in others if r is not None]
                    + [f"the scan itself {r['face_feature_density_ratio']:.2f}" for r in originals
                       if r["scan"] == "leeperrysmith"]))
    done = [r for r in bound_rows if "failed" not in r]
    if bound_rows:
        worst = max((r["max_error_mm"] for r in done), default=None)
        judge(f"--max-error-mm {BOUND_MM}: never exceeded on the verification samples", worst, BOUND_MM,
              len(done) == len(bound_rows) and all(r["max_error_mm"] <= r["max_error_bound_mm"] for r in done),
              "; ".join(f"{r['scan']} failed: {r['failed']}" if "failed" in r else
                        f"{r['scan']} {r['max_error_mm']:.3f} mm at {r['triangles']} tris (other samples "
                        f"{r['max_error_other_samples_mm']:.3f} mm)" for r in bound_rows))
    else:
        judge(f"--max-error-mm {BOUND_MM}: never exceeded on the verification samples", None, BOUND_MM, False)
    return out


# --- the plot ---------------------------------------------------------------------------------------------------------

COLOURS = {"mimetic": (200, 80, 30), "mimetic+features": (200, 40, 160), "mimetic bound": (120, 60, 20),
           "blender": (40, 130, 230), "fast": (40, 150, 40)}


def plot(path, rows, sweep_rows):
    """Left: max error (mm, log) against seconds (log) for every tool, scan and size. Right: max error against the
    5th-percentile minimum angle at 3.5k on Igea: Mimetic's angle-floor sweep as a curve, the others as points."""
    import cv2

    W, H = 1320, 540
    img = np.full((H, W, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX

    def frame(x0, y0, pw, ph, xs, ys, xlog, title, xlabel):
        xs, ys = np.asarray(xs, float), np.asarray(ys, float)
        fx = np.log10 if xlog else (lambda a: a)
        lx, hx = (np.floor(fx(xs).min()), np.ceil(fx(xs).max() + 1e-9)) if xlog else (
            5 * np.floor(xs.min() / 5) - 5, 5 * np.ceil(xs.max() / 5) + 5)
        ly, hy = np.floor(np.log10(ys.min()) * 4) / 4, np.ceil(np.log10(ys.max()) * 4 + 1e-9) / 4
        X = lambda v: int(x0 + (fx(v) - lx) / max(hx - lx, 1e-9) * pw)                          # noqa: E731
        Y = lambda v: int(y0 + ph - (np.log10(v) - ly) / max(hy - ly, 1e-9) * ph)               # noqa: E731
        cv2.rectangle(img, (x0, y0), (x0 + pw, y0 + ph), (0, 0, 0), 1)
        ticks = [10.0 ** e for e in range(int(lx), int(hx) + 1)] if xlog else list(np.arange(lx, hx + 1e-9, 5))
        for v in ticks:
            cv2.line(img, (X(v), y0 + ph), (X(v), y0 + ph + 5), (0, 0, 0), 1)
            cv2.putText(img, f"{v:g}", (X(v) - 12, y0 + ph + 20), font, 0.4, (0, 0, 0), 1)
        for v in (0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 1.0, 1.5, 2, 3, 5, 10, 20, 50, 100):
            if ly <= np.log10(v) <= hy:
                cv2.line(img, (x0 - 5, Y(v)), (x0, Y(v)), (0, 0, 0), 1)
                cv2.putText(img, f"{v:g}", (x0 - 35, Y(v) + 4), font, 0.4, (0, 0, 0), 1)
        cv2.putText(img, title, (x0, y0 - 12), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, xlabel, (x0 + pw // 2 - 60, y0 + ph + 40), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        return X, Y

    def marker(p, tool, scan):
        c = COLOURS.get(tool, (100, 100, 100))
        if scan == "igea":
            cv2.circle(img, p, 5, c, -1, cv2.LINE_AA)
        else:
            cv2.rectangle(img, (p[0] - 4, p[1] - 4), (p[0] + 4, p[1] + 4), c, 2)

    rows = [r for r in rows if "failed" not in r]
    pts = [r for r in rows if r["seconds"] > 0 and r["max_error_mm"] > 0]
    if pts:
        X, Y = frame(80, 40, 520, 420, [r["seconds"] for r in pts], [r["max_error_mm"] for r in pts], True,
                     "max error (mm) vs seconds (disc Igea, square Lee Perry-Smith)", "seconds")
        for r in pts:
            p = (X(r["seconds"]), Y(r["max_error_mm"]))
            marker(p, r["tool"], r["scan"])
            label = f"{r['target_triangles'] / 1000:g}k" if r.get("target_triangles") else f"{r['triangles']}"
            cv2.putText(img, label, (p[0] + 6, p[1] - 4), font, 0.33, COLOURS.get(r["tool"], (100, 100, 100)), 1)
        for k, (name, c) in enumerate(COLOURS.items()):
            cv2.putText(img, name, (90, 60 + 16 * k), font, 0.45, c, 1, cv2.LINE_AA)
    anchors = [r for r in rows if r["scan"] == "igea" and r["target_triangles"] == TARGET_SIZE]
    right = sweep_rows + anchors
    if right:
        X, Y = frame(720, 40, 540, 420, [r["min_angle_p5_deg"] for r in right] + [20.0],
                     [r["max_error_mm"] for r in right] + [0.9], False,
                     "Igea 3.5k: max error (mm) vs p5 min angle; curve: Mimetic's floors",
                     "5th-percentile min angle (deg)")
        cv2.line(img, (X(20.0), 40), (X(20.0), 460), (170, 170, 170), 1)
        cv2.line(img, (720, Y(0.9)), (1260, Y(0.9)), (170, 170, 170), 1)
        cv2.putText(img, "target: right of 20 deg, below 0.9 mm", (730, 476 - 30), font, 0.4, (120, 120, 120), 1)
        # The sweep's curve joins the settings that reached the count; the others are hollow, with their count.
        curve = [(X(r["min_angle_p5_deg"]), Y(r["max_error_mm"])) for r in sweep_rows if reached(r)]
        for a, b in zip(curve, curve[1:]):
            cv2.line(img, a, b, COLOURS["mimetic"], 2, cv2.LINE_AA)
        for r in sweep_rows:
            p = (X(r["min_angle_p5_deg"]), Y(r["max_error_mm"]))
            label = f"floor {r['min_angle_floor_deg']:g}"
            if reached(r):
                marker(p, "mimetic", "igea")
            else:
                cv2.circle(img, p, 5, COLOURS["mimetic"], 1, cv2.LINE_AA)
                label += f" ({r['triangles']} tris)"
            cv2.putText(img, label, (p[0] + 6, p[1] - 6), font, 0.35, COLOURS["mimetic"], 1)
        for r in anchors:
            p = (X(r["min_angle_p5_deg"]), Y(r["max_error_mm"]))
            marker(p, r["tool"], "igea")
            cv2.putText(img, r["tool"], (p[0] + 6, p[1] + 14), font, 0.4, COLOURS.get(r["tool"], (0, 0, 0)), 1)
    cv2.imwrite(str(path), img)


# --- the run ----------------------------------------------------------------------------------------------------------

def main(args):
    from mimetic.core.errors import MimeticError

    t_start = time.perf_counter()
    s = settings(args)
    report = {"machine": machine(), "settings": s}
    print(f"mimetic bench decimate — scans {', '.join(s['scans'])}, sizes {', '.join(map(str, s['sizes']))}, "
          f"{s['repeats']} repeats", flush=True)
    tools, missing = available(s["tools"])
    for tool, why in missing.items():
        print(f"  (skipping {tool}: {why})", flush=True)
    report["skipped_tools"] = missing
    if "blender" in tools:
        import bpy

        bpy.ops.wm.read_homefile(use_empty=True)     # an empty scene: the depsgraph evaluates only the scan
    rows, sweep_rows, bound_rows, originals = [], [], [], []
    for key in s["scans"]:
        t = time.perf_counter()
        scan = load(key)
        if scan is None:
            report.setdefault("skipped_scans", []).append(key)
            continue
        print(f"  {key}: {len(scan.faces)} triangles, {len(scan.samples)} error samples "
              f"({time.perf_counter() - t:.1f} s to load and sample)", flush=True)
        originals.append({"scan": key, "tool": "original", "input_triangles": len(scan.faces),
                          **{k: v for k, v in measure(scan, Result(scan.vertices, scan.faces, 0.0, {})).items()
                             if "error" not in k}})
        if "mimetic" in tools or "mimetic+features" in tools:
            if "first_call" not in report:
                # The first call compiles the kernels (or loads them from numba's cache): timed apart, not a repeat.
                t = time.perf_counter()
                try:
                    mimetic_decimate(scan, s["sizes"][0])
                except MimeticError as e:
                    print(f"  Mimetic's first call failed: {e}", flush=True)
                report["first_call"] = {"scan": key, "target_triangles": s["sizes"][0],
                                        "seconds": time.perf_counter() - t}
                print(f"  Mimetic's first call (JIT compile or cache load) {report['first_call']['seconds']:.2f} s",
                      flush=True)
        rows += timed_sizes(scan, s["sizes"], tools, s["repeats"])
        if "mimetic" in tools and s["sweep"] and key == "igea":
            sweep_rows = sweep(scan, TARGET_SIZE)
        if "mimetic" in tools and s["bound"]:
            bound_rows.append(bounded(scan, BOUND_MM))
    report.update(originals=originals, rows=rows, sweep=sweep_rows, bound=bound_rows)

    cols = [("scan", 13, None), ("tool", 17, None), ("target_triangles", 6, "{:d}"), ("triangles", 6, "{:d}"),
            ("seconds", 8, "{:.3f}"), ("ratio_to_fast", 7, "{:.2f}"), ("blender_round_trip_s", 8, "{:.2f}"),
            ("max_error_mm", 8, "{:.3f}"), ("rms_error_mm", 8, "{:.4f}"), ("min_angle_p5_deg", 8, "{:.1f}"),
            ("longest_over_mean_edge", 8, "{:.2f}"), ("feature_density_ratio", 8, "{:.2f}"),
            ("face_feature_density_ratio", 8, "{:.2f}"), ("mimetic_collapse_s", 8, "{:.3f}"),
            ("mimetic_verify_s", 8, "{:.3f}")]
    print("\n" + table(originals + rows + bound_rows, cols,
                       f"decimation, seconds the median of {s['repeats']} interleaved repeats; max/RMS one-sided "
                       f"error on the original's samples (tool = target_triangles blank for the bound run)"))
    if "first_call" in report:
        print(f"    Mimetic's first call, left out above: {report['first_call']['seconds']:.2f} s")
    if sweep_rows:
        cols = [("min_angle_floor_deg", 9, "{:.0f}"), ("triangles", 6, "{:d}"), ("seconds", 8, "{:.3f}"),
                ("max_error_mm", 8, "{:.3f}"), ("rms_error_mm", 8, "{:.4f}"), ("min_angle_p5_deg", 8, "{:.1f}"),
                ("min_angle_deg", 8, "{:.1f}"), ("longest_over_mean_edge", 8, "{:.2f}")]
        print("\n" + table(sweep_rows, cols, "Mimetic's angle floor (min_angle_deg) at 3.5k on Igea, one run each"))
    detail = targets(rows, sweep_rows, bound_rows, originals)
    report["target_values"] = detail
    report["targets"] = {k: v["pass"] for k, v in detail.items()}
    print("\n" + table([{"target": k, "value": v["value"], "limit": v["limit"], "note": v["note"]}
                        for k, v in detail.items()],
                       [("target", 84, None), ("value", 8, "{:.3f}"), ("limit", 6, "{:.2f}"), ("note", 0, None)],
                       "the targets' numbers"))
    finish(report, args, t_start, lambda path: plot(path, rows + bound_rows, sweep_rows))
    return 0


if __name__ == "__main__":
    sys.exit(main(options()))
