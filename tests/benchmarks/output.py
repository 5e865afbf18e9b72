"""What every benchmark prints and writes: tables a person reads, the targets met or not, and the JSON a script checks
(the PNG is each benchmark's own plot)."""

import json
import time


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
