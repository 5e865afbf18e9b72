"""The import graph of the whole extension, read from the sources (module-level and function-level imports alike):
no circle anywhere, imports only down the layer order, and nothing of Blender's (bpy, mathutils, aud, gpu, bmesh,
bpy_extras) under core/. The layer order is the README's Layout table."""

import ast
import pkgutil
import subprocess
import sys

import pytest

from tests.conftest import ROOT

# Layers, lowest first; a module may import its own layer and those below it. Longest prefix wins.
LAYERS = (
    ("mimetic.core", 0), ("mimetic.core.errors", 0), ("mimetic.core.jit", 0),
    ("mimetic.core.geometry", 1),
    ("mimetic.core.anatomy", 2),
    ("mimetic.core.fitting", 3),
    ("mimetic.core.sim", 4), ("mimetic.core.texture", 4),
    ("mimetic.core.speech", 5),
    ("mimetic.core.realtime", 6),
    ("mimetic.core.io", 7), ("mimetic.core.bake", 7),
    ("mimetic.addon", 10),
    ("mimetic.operators", 12),
    ("mimetic.ui", 13),
    ("mimetic.addon.registration", 14),
    ("mimetic.addon.cli", 15),
    ("mimetic", 16), ("mimetic.__main__", 16),
)
BLENDER_MODULES = {"bpy", "mathutils", "aud", "gpu", "bmesh", "bpy_extras", "blf", "gpu_extras", "bl_math"}
SOURCE_DIRS = ("core", "addon", "operators", "ui")


def module_name(root, path):
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(["mimetic", *parts])


def sources(root):
    """Module name -> path for every .py of the extension under root (the repository root is the package)."""
    paths = [root / "__init__.py", root / "__main__.py"]
    for d in SOURCE_DIRS:
        paths += sorted((root / d).rglob("*.py"))
    return {module_name(root, p): p for p in paths if p.is_file()}


def imports(name, path, modules):
    """(target module, line, is Blender's) for every import statement in the file, wherever it stands."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                top = alias.name.split(".")[0]
                if top in BLENDER_MODULES:
                    found.append((alias.name, node.lineno, True))
                elif top == "mimetic":
                    found.append((alias.name, node.lineno, False))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            elif node.module and node.module.split(".")[0] == "mimetic":
                target = node.module
            else:
                if node.module and node.module.split(".")[0] in BLENDER_MODULES:
                    found.append((node.module, node.lineno, True))
                continue
            for alias in node.names:
                # `from pkg import mod` depends on the module pkg.mod when there is one, else on pkg.
                sub = f"{target}.{alias.name}"
                found.append((sub if sub in modules else target, node.lineno, False))
    return found


def layer_of(name):
    best = max((p for p, _ in LAYERS if name == p or name.startswith(p + ".")), key=len)
    return dict(LAYERS)[best]


def graph(root):
    mods = sources(root)
    edges = {}
    blender = []
    for name, path in mods.items():
        for target, line, is_blender in imports(name, path, mods):
            if is_blender:
                if name.startswith("mimetic.core"):
                    blender.append(f"{path.relative_to(root)}:{line} imports {target}")
                continue
            if target in mods and target != name:
                edges.setdefault(name, {}).setdefault(target, line)
    return mods, edges, blender


def cycles(edges):
    """Strongly connected components with more than one module (Tarjan), each as a sorted list."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(10000, sys.getrecursionlimit()))
    for v in list(edges):
        if v not in index:
            visit(v)
    return out


def upward(mods, edges):
    return [f"{mods[a].name if False else a} (layer {layer_of(a)}) imports {b} (layer {layer_of(b)}) at line {line}"
            for a, targets in edges.items() for b, line in targets.items() if layer_of(b) > layer_of(a)]


def test_the_extension_has_no_import_circle():
    _, edges, _ = graph(ROOT)
    assert sum(len(t) for t in edges.values()) > 100, "the graph is suspiciously small: is the parser reading imports?"
    assert cycles(edges) == []


def test_imports_run_only_down_the_layers():
    mods, edges, _ = graph(ROOT)
    assert upward(mods, edges) == []


def test_core_imports_nothing_of_blender():
    _, _, blender = graph(ROOT)
    assert blender == []


def test_the_checks_catch_a_circle_an_upward_import_and_bpy(tmp_path):
    """The same checks on a small tree built to break every rule: each is caught (the tests above can fail)."""
    files = {
        "__init__.py": "",
        "core/__init__.py": "",
        "core/geometry/__init__.py": "",
        "core/geometry/mesh.py": "def f():\n    from ..sim import engine\n",        # up, inside a function
        "core/sim/__init__.py": "",
        "core/sim/engine.py": "from ..geometry import mesh\nimport mathutils\n",   # closes the circle; Blender's
        "core/anatomy/__init__.py": "",
        "core/anatomy/jaw.py": "from bpy.props import FloatProperty\n",
        "addon/__init__.py": "",
        "addon/a.py": "from . import b\n",
        "addon/b.py": "def g():\n    from .a import x\n",
        "operators/__init__.py": "",
        "ui/__init__.py": "",
    }
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    mods, edges, blender = graph(tmp_path)
    assert sorted(map(tuple, cycles(edges))) == [("mimetic.addon.a", "mimetic.addon.b"),
                                                 ("mimetic.core.geometry.mesh", "mimetic.core.sim.engine")]
    ups = upward(mods, edges)
    assert len(ups) == 1 and ups[0].startswith("mimetic.core.geometry.mesh (layer 1) imports mimetic.core.sim.engine")
    assert sorted(b.split(" imports ")[1] for b in blender) == ["bpy.props", "mathutils"]


def test_core_imports_with_blender_blocked():
    """Every module under core/, sub-packages included, imports with bpy, mathutils, aud and gpu unavailable."""
    import mimetic.core as core

    names = [m.name for m in pkgutil.walk_packages(core.__path__, "mimetic.core.")]
    assert {"mimetic.core.sim.engine", "mimetic.core.geometry.mesh", "mimetic.core.speech.tts"} <= set(names)
    code = ("import sys\n" + "".join(f"sys.modules[{m!r}] = None\n" for m in sorted(BLENDER_MODULES))
            + "".join(f"import {n}\n" for n in names) + "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


@pytest.mark.parametrize("name", ["mimetic.core.sim.engine", "mimetic.core.io.scan"])
def test_layer_table_places_modules(name):
    assert layer_of(name) == {"mimetic.core.sim.engine": 4, "mimetic.core.io.scan": 7}[name]
