"""The scan programs behind `mimetic decimate`, `mimetic clean` and `mimetic head-from-scan` (paper §3.1).

decimate and clean need no Blender: the scan is read into the head frame (core.io.scan.load_scan), the step runs
(core.io.scan_preparation), and the result is written back in the file's own units and axes. head-from-scan runs the
whole chain and writes a .blend with the head, its cage simulated and the dense scan driven by it.
Each prints one line per step and returns a report whose top level holds `triangles`, `max_error_mm`,
`rms_error_mm` and `seconds` (the whole call: reading, the steps, writing).
"""

import os
import time


def _settings(args):
    from ...core.io.scan_preparation import ScanSettings

    if args.step == "decimate":
        return ScanSettings(clean=False, openings=False, decimate=True, triangles=args.triangles,
                            max_error_mm=args.max_error_mm, max_edge_mm=args.max_edge_mm,
                            min_angle_deg=args.min_angle, symmetric=args.symmetric)
    if args.step == "clean":
        return ScanSettings(clean=True, largest_component=not args.all_parts, fill_holes_max_mm=args.fill_holes_mm,
                            denoise_mm=args.denoise_mm, openings=False, decimate=False)
    return ScanSettings(clean=not args.no_clean, openings=not args.no_openings, eyes=args.eyes,
                        decimate=not args.no_cage, triangles=args.triangles, max_error_mm=args.max_error_mm or None,
                        generic_cage=args.generic_mesh)


def run(args, out):
    """Run args.step on args.input, write `out` (checked writable by the caller). Returns the report (JSON-able
    with jsonable). Raises MimeticError for a scan or landmark file that cannot be used."""
    from ...core.io.scan import load_scan, read_landmarks, write_scan
    from ...core.io.scan_preparation import prepare_scan, summary

    t0 = time.perf_counter()
    mesh, scan_report = load_scan(args.input, units=args.units, up=args.up, forward=args.forward)
    marks = {}
    if args.landmarks:
        marks, _, _ = read_landmarks(args.landmarks, scan_report)
    read_s = time.perf_counter() - t0
    for doubt in scan_report.get("doubts", []):
        print(f"mimetic: warning: {args.input}: {doubt}")
    prepared = prepare_scan(mesh, marks, _settings(args))
    t = time.perf_counter()
    if args.step == "head-from-scan":
        fit = _write_blend(prepared, marks, out, os.path.splitext(os.path.basename(args.input))[0])
    else:
        write_scan(out, prepared.cage if args.step == "decimate" else prepared.dense, scan_report)
        fit = None
    write_s = time.perf_counter() - t
    report = {**prepared.report, "input_file": os.path.abspath(args.input), "output_file": out,
              "scan": scan_report, "read_seconds": read_s, "write_seconds": write_s,
              "steps_seconds": prepared.report["seconds"], "seconds": time.perf_counter() - t0}
    if fit is not None:
        report["fit"] = fit
    print(f"mimetic: {args.step} {args.input} -> {out}: {summary(prepared.report)}; "
          f"{report['triangles']} triangles, {report['seconds']:.2f} s in all")
    return report


def _write_blend(prepared, picked, out, name):
    import bpy

    from ..scan import write_scan_head
    from .demo import _ensure_registered

    registered_here = _ensure_registered()
    try:
        bpy.ops.wm.read_homefile(use_empty=True)
        skin, fit = write_scan_head(bpy.context, prepared, picked, name)
        affine = fit["fit"]["affine"]
        bpy.ops.wm.save_as_mainfile(filepath=out, check_existing=False)
        return {"landmarks": fit["fit"]["names"], "rms_mm": affine["rms_mm"], "max_mm": affine["max_mm"],
                "anisotropy": fit["fit"]["anisotropy"], "skin": skin.name}
    finally:
        if registered_here:
            from ..registration import unregister

            unregister()
