"""What every benchmark prints and writes: tables a person reads, the targets met or not, and the JSON a script checks
(the PNG is each benchmark's own plot)."""

import argparse
import json
import os
import platform
import time

import numpy as np


def machine():
    """What the figures were measured on, for the JSON: Python, numpy, processor, CPUs and the load at the start."""
    return {"python": platform.python_version(), "numpy": np.__version__,
            "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "load_avg": list(os.getloadavg())}


def options(name, argv=None):
    """The options `python -m mimetic bench NAME` passes (--json, --png), for running a benchmark file directly."""
    parser = argparse.ArgumentParser(prog=f"mimetic bench {name}")
    parser.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    parser.add_argument("--png", metavar="FILE", help="write a plot")
    return parser.parse_args(argv)


def table(rows, columns, title):
    """A text table: columns are (key, width, format or None); missing values are blank."""
    lines = [title, "  ".join(f"{c:>{w}}" for c, w, _ in columns)]
    for r in rows:
        cells = []
        for c, w, fmt in columns:
            v = r.get(c)
            text = "" if v is None else (fmt.format(v) if fmt and not isinstance(v, bool) else str(v))
            cells.append(f"{text:>{w}}")
        lines.append("  ".join(cells))
    return "\n".join(lines)


def finish(report, args, t_start, plot=None):
    """Print the targets and the wall time, write --json (and --png through plot(path))."""
    report["wall_s"] = time.perf_counter() - t_start
    print("\ntargets:")
    for k, v in report.get("targets", {}).items():
        print(f"  {'yes' if v else 'NO '}  {k}")
    print(f"\nbench wall time {report['wall_s']:.0f} s")
    if getattr(args, "json", None):
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2, default=float)
        print(f"wrote {args.json}")
    if getattr(args, "png", None) and plot is not None:
        plot(args.png)
        print(f"wrote {args.png}")
