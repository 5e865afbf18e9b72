"""The extension zips: built by `.ci/build_extension.py`, valid for Blender's builder, one per platform with the right
wheels, installable headless, and registering and unregistering cleanly.

Blender is driven in subprocesses (with `BLENDER_USER_RESOURCES` in a temporary folder) so installing, enabling and
disabling never touch the state of this test process. The zips are built once per session; the wheels come from the
persistent cache of the build script (a first run downloads ~230 MB; no network then means a clear failure, not a
skip).
"""

import importlib.util
import json
import os
import re
import subprocess
import sys
import time
import tomllib
import zipfile
from pathlib import Path

import pytest

from tests.conftest import ROOT

BUILD_SCRIPT = ROOT / ".ci" / "build_extension.py"
MANIFEST = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
PLATFORMS = MANIFEST["platforms"]
MODULE = "bl_ext.user_default.mimetic"
HEAVY = ("numba", "llvmlite", "cv2", "trimesh", "pxr")
# Paths that are development files and must stay out of the zips.
DEV_PATH = re.compile(r"^(tests|\.ci|\.venv|\.git[^/]*|\.pytest_cache|dist|out|build)(/|$)|(^|/)__pycache__/|\.pyc$"
                      r"|\.egg-info/|^pyproject\.toml$")
# A wheel's platform tag -> the Blender platform its zip is for (pure-Python `none-any` wheels go to every zip).
WHEEL_PLATFORM = {"linux-x64": re.compile(r"-(many|musl)?linux[^-]*_x86_64\.whl$"),
                  "windows-x64": re.compile(r"-win_amd64\.whl$"),
                  "macos-arm64": re.compile(r"-macosx_[^-]*(arm64|universal2)\.whl$")}


def run_python(code, *args, env=None, timeout=300):
    """Runs `code` in a fresh interpreter of this venv; returns the JSON its `RESULT ` line carries."""
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT.parent,
                         env={**os.environ, **(env or {})}, timeout=timeout)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
    assert out.returncode == 0 and lines, (
        f"subprocess failed (exit code {out.returncode})\n--- stdout\n{out.stdout}\n--- stderr\n{out.stderr}")
    return json.loads(lines[-1][len("RESULT "):])


def blender_ext():
    """Blender's extension command-line tool inside the bpy wheel (plain Python)."""
    spec = importlib.util.find_spec("bpy")
    assert spec is not None and spec.submodule_search_locations, "the bpy wheel is not installed (bash .ci/setup)"
    found = sorted(p for loc in spec.submodule_search_locations
                   for p in Path(loc).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    assert found, "blender_ext.py not found in the bpy wheel"
    return found[-1]


@pytest.fixture(scope="session")
def zips(tmp_path_factory):
    """{platform: zip path}, built once by the build script exactly as `bash .ci/build` does."""
    out = tmp_path_factory.mktemp("dist")
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, str(BUILD_SCRIPT), "--out", str(out)], capture_output=True, text=True,
                         cwd=ROOT, timeout=1800)
    if run.returncode != 0:
        last = (run.stderr.strip().splitlines() or run.stdout.strip().splitlines() or ["no output"])[-1]
        pytest.fail(f"building the extension zips failed: {last}\n--- stdout\n{run.stdout}\n--- stderr\n{run.stderr}",
                    pytrace=False)
    print(f"\n{run.stdout.rstrip()}\n(build: {time.perf_counter() - t0:.1f} s)")
    return {p: out / f"{MANIFEST['id']}-{MANIFEST['version']}-{p.replace('-', '_')}.zip" for p in PLATFORMS}


# --- (a) the zips -----------------------------------------------------------------------------------------------------

def test_one_zip_per_platform_and_each_validates(zips):
    assert set(PLATFORMS) == {"linux-x64", "windows-x64", "macos-arm64"}
    tool = blender_ext()
    tags = tool.parents[3] / "modules" / "_bpy_internal" / "extensions" / "tags.py"  # Blender's list of valid tags
    assert tags.is_file(), tags
    for platform, path in zips.items():
        assert path.is_file(), f"no zip for {platform}: {path}"
        run = subprocess.run([sys.executable, str(tool), "validate", "--valid-tags", str(tags), str(path)],
                             capture_output=True, text=True)
        assert run.returncode == 0, f"{path.name} does not validate:\n{run.stdout}{run.stderr}"


@pytest.mark.parametrize("platform", PLATFORMS)
def test_zip_holds_its_wheels_and_no_development_files(zips, platform):
    with zipfile.ZipFile(zips[platform]) as zf:
        names = zf.namelist()
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    listed = [w.removeprefix("./") for w in MANIFEST["wheels"]]
    want = {w for w in listed if w.endswith("-none-any.whl") or WHEEL_PLATFORM[platform].search(w)}
    # numba, llvmlite and opencv once per platform, trimesh once for all.
    assert len(want) == 4, f"manifest wheels for {platform}: {sorted(want)}"
    have = {n for n in names if n.startswith("wheels/")}
    assert have == want, f"{platform}: extra {sorted(have - want)}, missing {sorted(want - have)}"
    assert manifest["build"]["generated"]["platforms"] == [platform]
    assert sorted(manifest["build"]["generated"]["wheels"]) == sorted("./" + w for w in want)
    assert not any(n.startswith(("wheels/numpy", "wheels/usd_core")) for n in names), "numpy/usd-core are bundled"
    dev = [n for n in names if DEV_PATH.search(n)]
    assert not dev, f"{platform}: development files in the zip: {dev[:10]}"
    # The add-on itself is there: the manifest, and every package pyproject.toml declares.
    packages = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    for package in packages:
        init = "/".join(package.split(".")[1:] + ["__init__.py"])
        assert init in names, f"{platform}: {init} is missing"


def test_dev_path_pattern_catches_what_it_must():
    for bad in ("tests/blender/test_extension.py", ".ci/build", ".venv/bin/python", ".gitignore", ".git/HEAD",
                "core/__pycache__/mesh.cpython-311.pyc", "mimetic.egg-info/PKG-INFO", "pyproject.toml", "dist/x.zip"):
        assert DEV_PATH.search(bad), bad
    for good in ("__init__.py", "core/mesh.py", "wheels/trimesh-4.8.3-py3-none-any.whl", "addon/build_rig.py"):
        assert not DEV_PATH.search(good), good


# --- (b) install, enable, disable, enable in a headless Blender -----------------------------------------------------

INSTALL = r"""
import json, os, sys, time
MODULE, HEAVY = sys.argv[2], sys.argv[3].split(",")
t0 = time.perf_counter()
import bpy
import addon_utils
r = {"import_bpy_s": time.perf_counter() - t0}

cli_calls = []
_register_cli, _unregister_cli = bpy.utils.register_cli_command, bpy.utils.unregister_cli_command
def register_cli_command(name, fn):
    cli_calls.append(["register", name])
    return _register_cli(name, fn)
def unregister_cli_command(handle):
    cli_calls.append(["unregister"])
    return _unregister_cli(handle)
bpy.utils.register_cli_command, bpy.utils.unregister_cli_command = register_cli_command, unregister_cli_command

KINDS = [("operator", bpy.types.Operator), ("operator", bpy.types.Macro), ("panel", bpy.types.Panel),
         ("menu", bpy.types.Menu), ("ui_list", bpy.types.UIList), ("header", bpy.types.Header)]
def walk():
    # Every registered Python class of the extension, found through the bpy_struct class tree (not through CLASSES).
    seen, stack = set(), [bpy.types.bpy_struct]
    while stack:
        for sub in stack.pop().__subclasses__():
            if sub not in seen:
                seen.add(sub)
                stack.append(sub)
    found = []
    for cls in seen:
        if cls.__module__.startswith(MODULE) and cls.is_registered:
            kind = next((k for k, base in KINDS if issubclass(cls, base)), "other")
            attr = lambda n: v if isinstance(v := getattr(cls, n, None), str) else None
            found.append({"name": cls.__name__, "module": cls.__module__, "kind": kind, "bl_idname": attr("bl_idname"),
                          "bl_category": attr("bl_category"), "bl_region_type": attr("bl_region_type"),
                          "bl_parent_id": attr("bl_parent_id")})
    return sorted(found, key=lambda d: d["name"])

def state():
    reg = sys.modules.get(MODULE + ".addon.registration")
    classes = list(reg.CLASSES) if reg else []
    return {"check": list(addon_utils.check(MODULE)),
            "in_preferences": MODULE in bpy.context.preferences.addons,
            "classes": [c.__name__ for c in classes],
            "registered": [c.__name__ for c in classes if c.is_registered],
            "walked": walk(),
            "cli_handle_set": getattr(reg, "_cli_handle", None) is not None,
            "attrs": [f"{t.__name__}.{a}" for t in (bpy.types.Object, bpy.types.Scene) for a in dir(t)
                      if "mimetic" in a.lower()],
            "heavy_loaded": [m for m in HEAVY if m in sys.modules]}

# The walker itself must see a registered class of the extension's module (else the naming test proves nothing).
class Probe(bpy.types.Operator):
    bl_idname, bl_label = "probe.walker", "Probe"
    def execute(self, context):
        return {"FINISHED"}
Probe.__module__ = MODULE + ".probe"
bpy.utils.register_class(Probe)
r["walker_probe"] = [d["name"] for d in walk()]
bpy.utils.unregister_class(Probe)

def raise_(ex):
    raise ex

t = time.perf_counter()
r["install_result"] = sorted(bpy.ops.extensions.package_install_files(
    filepath=sys.argv[1], repo="user_default", enable_on_install=True))
r["install_s"] = time.perf_counter() - t
r["after_install"] = state()
r["module_file"] = sys.modules[MODULE].__file__
site = os.path.join(os.environ["BLENDER_USER_RESOURCES"], "extensions", ".local", "lib",
                    "python%d.%d" % sys.version_info[:2], "site-packages")
r["wheels_installed"] = sorted(n for n in ("numba", "llvmlite", "cv2", "trimesh")
                               if os.path.isfile(os.path.join(site, n, "__init__.py")))
r["cli_calls_install"] = list(cli_calls)

t = time.perf_counter()
addon_utils.disable(MODULE, default_set=True, handle_error=raise_)
r["disable_s"] = time.perf_counter() - t
r["after_disable"] = state()
r["cli_calls_disable"] = cli_calls[len(r["cli_calls_install"]):]

mod = sys.modules[MODULE]
register, times = mod.register, []
def timed_register():
    t = time.perf_counter()
    register()
    times.append(time.perf_counter() - t)
mod.register = timed_register
t = time.perf_counter()
addon_utils.enable(MODULE, default_set=True, handle_error=raise_)
r["enable_s"] = time.perf_counter() - t
r["register_s"] = times
r["after_enable"] = state()
addon_utils.disable(MODULE, default_set=True, handle_error=raise_)
print("RESULT " + json.dumps(r))
"""


@pytest.fixture(scope="session")
def installed(zips, tmp_path_factory):
    user = tmp_path_factory.mktemp("blender_user")
    r = run_python(INSTALL, str(zips["linux-x64"]), MODULE, ",".join(HEAVY), env={"BLENDER_USER_RESOURCES": str(user)})
    print(f"\ninstall + enable {r['install_s']:.2f} s, disable {r['disable_s']:.3f} s, enable again "
          f"{r['enable_s']:.2f} s (Blender re-syncs the wheels), register() {1e3 * sum(r['register_s']):.2f} ms")
    assert r["module_file"].startswith(str(user)), r["module_file"]
    return r


def test_install_enables_the_extension(installed):
    assert installed["install_result"] == ["FINISHED"]
    after = installed["after_install"]
    assert after["check"] == [True, True], f"addon_utils.check({MODULE!r}) = {after['check']}"
    assert after["in_preferences"]
    assert after["registered"] == after["classes"], "classes not registered after install"
    assert installed["wheels_installed"] == ["cv2", "llvmlite", "numba", "trimesh"], "bundled wheels not installed"


def test_cli_command_registered_and_unregistered(installed):
    assert installed["cli_calls_install"] == [["register", "mimetic"]]
    assert installed["after_install"]["cli_handle_set"]
    assert installed["cli_calls_disable"] == [["unregister"]]
    assert not installed["after_disable"]["cli_handle_set"]


def test_disable_leaves_nothing_behind(installed):
    after = installed["after_disable"]
    assert after["check"] == [False, False]
    assert not after["in_preferences"]
    assert after["registered"] == [], f"still registered after disable: {after['registered']}"
    assert after["walked"] == [], f"extension classes still registered after disable: {after['walked']}"
    assert after["attrs"] == [], f"properties left on Blender types: {after['attrs']}"


def test_enable_again_registers_again(installed):
    after = installed["after_enable"]
    assert after["check"] == [True, True]
    assert after["registered"] == after["classes"]
    assert after["cli_handle_set"]
    assert len(installed["register_s"]) == 1, "addon_utils.enable did not call register() exactly once"
    assert installed["register_s"][0] < 1.0, f"register() took {installed['register_s'][0]:.2f} s"


def test_enabled_extension_loads_no_heavy_module(installed):
    for key in ("after_install", "after_enable"):
        assert installed[key]["heavy_loaded"] == [], f"{key}: {installed[key]['heavy_loaded']} imported"


# --- (c) naming of the registered classes ---------------------------------------------------------------------------

NAME_RULES = {"operator": r"MIMETIC_OT_[a-z0-9_]+", "panel": r"MIMETIC_PT_[a-z0-9_]+", "menu": r"MIMETIC_MT_[a-z0-9_]+",
              "ui_list": r"MIMETIC_UL_[a-z0-9_]+", "header": r"MIMETIC_HT_[a-z0-9_]+"}


def naming_problems(classes):
    """One line per class that breaks the naming rules. `classes`: dicts with name, kind (operator, panel, menu,
    ui_list, header, other), bl_idname, bl_category, bl_region_type, bl_parent_id (as the install subprocess walks
    them). Sidebar panels (region UI, not sub-panels) must sit in the "Mimetic" tab."""
    problems = []
    for c in classes:
        rule = NAME_RULES.get(c["kind"])
        if rule and not re.fullmatch(rule, c["name"]):
            problems.append(f"{c['name']}: a {c['kind']} must be named {rule}")
        if c["kind"] == "operator" and not re.fullmatch(r"mimetic\.[a-z0-9_]+", c.get("bl_idname") or ""):
            problems.append(f"{c['name']}: bl_idname {c.get('bl_idname')!r} must start with 'mimetic.'")
        if (c["kind"] == "panel" and c.get("bl_region_type") == "UI" and not c.get("bl_parent_id")
                and c.get("bl_category") != "Mimetic"):
            problems.append(f"{c['name']}: bl_category {c.get('bl_category')!r} must be 'Mimetic'")
    return problems


def test_registered_classes_follow_the_naming_rules(installed):
    assert installed["walker_probe"] == ["Probe"], "the class walker does not see registered classes"
    walked = installed["after_install"]["walked"]
    missing = set(installed["after_install"]["classes"]) - {c["name"] for c in walked}
    assert not missing, f"CLASSES the walk did not find registered: {sorted(missing)}"
    assert naming_problems(walked) == []


def test_naming_check_reports_wrong_names():
    good = [{"name": "MIMETIC_OT_bake", "kind": "operator", "bl_idname": "mimetic.bake"},
            {"name": "MIMETIC_PT_speech", "kind": "panel", "bl_region_type": "UI", "bl_category": "Mimetic"},
            {"name": "MIMETIC_PT_speech_timing", "kind": "panel", "bl_region_type": "UI",
             "bl_parent_id": "MIMETIC_PT_speech"},
            {"name": "MIMETIC_PT_object", "kind": "panel", "bl_region_type": "WINDOW"},
            {"name": "MimeticSettings", "kind": "other"}]
    assert naming_problems(good) == []
    bad = [{"name": "BakeOperator", "kind": "operator", "bl_idname": "mimetic.bake"},
           {"name": "MIMETIC_OT_export", "kind": "operator", "bl_idname": "object.mimetic_export"},
           {"name": "MIMETIC_PT_muscles", "kind": "panel", "bl_region_type": "UI", "bl_category": "Tool"},
           {"name": "VIEW3D_PT_mimetic", "kind": "panel", "bl_region_type": "UI", "bl_category": "Mimetic"},
           {"name": "MIMETIC_MT_Add", "kind": "menu"}]
    problems = naming_problems(bad)
    assert len(problems) == len(bad), problems
    for c, line in zip(bad, problems):
        assert line.startswith(c["name"] + ":"), (c, line)


# --- (d) register() stays light -------------------------------------------------------------------------------------

LIGHT = r"""
import json, sys
HEAVY = sys.argv[1].split(",")
import bpy
before = [m for m in HEAVY if m in sys.modules]
import mimetic
mimetic.register()
after = [m for m in HEAVY if m in sys.modules]
mimetic.unregister()
print("RESULT " + json.dumps({"before": before, "after": after, "file": mimetic.__file__}))
"""


def test_register_imports_no_heavy_module():
    r = run_python(LIGHT, ",".join(HEAVY))
    assert r["file"].startswith(str(ROOT)), f"imported {r['file']}, not this checkout"
    assert r["before"] == [], f"bpy alone imported {r['before']}"
    assert r["after"] == [], f"mimetic.register() imported {r['after']}"
