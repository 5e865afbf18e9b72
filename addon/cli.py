"""The headless CLI: one argparse program for `python -m mimetic …` and `blender -b -c mimetic …`."""

import argparse
import sys


def build_parser():
    p = argparse.ArgumentParser(prog="mimetic", description="Mimetic headless tools.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    return p


def main(argv=None):
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: usage errors exit 2, --help exits 0
        return int(e.code or 0)
    return args.func(args)


def blender_command(argv):
    """Entry for `blender -b -c mimetic …` (bpy.utils.register_cli_command)."""
    return main(list(argv))
