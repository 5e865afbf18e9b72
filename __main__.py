"""`python -m mimetic …` — the headless CLI (the same program as `blender -b -c mimetic …`)."""

import sys

from mimetic.addon.cli import main

sys.exit(main(sys.argv[1:]))
