"""core/ must import and work with bpy unavailable (the design card: core is UI-free)."""

import subprocess
import sys
import pkgutil

from tests.conftest import ROOT


def test_core_imports_with_bpy_blocked():
    import mimetic.core as core
    names = [m.name for m in pkgutil.iter_modules(core.__path__)]
    assert names, "core has no modules"
    code = (
        "import sys; sys.modules['bpy'] = None\n"
        + "".join(f"import mimetic.core.{n}\n" for n in names)
        + "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_no_bpy_import_in_core_sources():
    for path in (ROOT / "core").rglob("*.py"):
        for line in path.read_text().splitlines():
            s = line.strip()
            assert not (s.startswith("import bpy") or s.startswith("from bpy")), f"{path} imports bpy"
