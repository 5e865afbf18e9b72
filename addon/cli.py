"""The headless CLI: one argparse program for `python -m mimetic …` and `blender -b -c mimetic …`.

Failures are one line on stderr, `mimetic: error: …`, never a traceback: exit code 2 for usage errors (unknown
command, bad or unwritable --out), 1 for MimeticError and anything unexpected (set MIMETIC_DEBUG=1 for the
traceback of the latter).
"""

import argparse
import json
import os
import sys
import tempfile
import traceback

from ..core.errors import MimeticError

EYE_COLOURS = ("blue", "green", "brown")


class UsageError(Exception):
    """A bad command line: exit code 2."""


class _Parser(argparse.ArgumentParser):
    # argparse prints the whole usage block before its error; ours is one line (subparsers inherit the class).
    def error(self, message):
        raise UsageError(message)


def _faces(text):
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--faces must be a whole number, got {text!r}") from None
    if n <= 0:
        raise argparse.ArgumentTypeError(f"--faces must be positive, got {n}")
    return n


def build_parser():
    p = _Parser(prog="mimetic", description="Mimetic headless tools.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    demo = sub.add_parser("demo", help="build the generic head; write demo.blend, preview.png and report.json",
                          description="Build the generic head into a fresh scene with a camera and a light, render a "
                                      "front and a three-quarter preview, and write DIR/demo.blend, "
                                      "DIR/preview.png and DIR/report.json (timings and counts).")
    demo.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    demo.add_argument("--faces", type=_faces, default=3600, metavar="N", help="target skin triangles (3600)")
    demo.add_argument("--eye-colour", choices=EYE_COLOURS, default="brown", help="iris colour (brown)")
    demo.set_defaults(func=run_demo)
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
    print(f"mimetic: wrote {out}/demo.blend, preview.png, report.json — build {s['build_head']:.1f} s, "
          f"scene {s['write_scene']:.2f} s, render {s['render']:.1f} s, save {s['save']:.2f} s")
    return 0


def _say(message):
    print("mimetic: error: " + " ".join(str(message).split()), file=sys.stderr)


def main(argv=None):
    parser = build_parser()
    try:
        try:
            args = parser.parse_args(argv)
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
