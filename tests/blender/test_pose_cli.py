"""`python -m mimetic pose` end to end (the generic head, and a .blend's head) and its failure contract, and the demo's
poses.png: six labelled cells, front and side, each pose different from the others."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tests.blender.test_demo import load_png, mimetic, one_error_line
from tests.conftest import ROOT

CELLS = ("neutral", "smile", "f", "i", "u", "jaw_open")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo_poses")
    run = mimetic("demo", "--out", str(out))
    assert run.returncode == 0, f"demo failed ({run.returncode})\n--- stdout\n{run.stdout[-3000:]}\n" \
                                f"--- stderr\n{run.stderr[-3000:]}"
    report = json.loads((out / "report.json").read_text())
    print("\n" + json.dumps({k: report[k] for k in ("stages_s", "total_s")}, indent=1))
    print("poses: " + ", ".join(f"{k} solve {v['solve_s'] * 1000:.0f} ms, render {v['render_s']:.1f} s"
                                for k, v in report["poses"].items()))
    return out, report


def read_blend(path, code):
    """Run `code` (which sets `result`) in a fresh Blender on the saved file; returns result."""
    script = ("import json, sys, bpy, mimetic\n"
              "mimetic.register()\n"
              "bpy.ops.wm.open_mainfile(filepath=sys.argv[1])\n"
              "skin = next(o for o in bpy.data.objects if o.mimetic.role == 'SKIN')\n"
              + code + "\nprint('RESULT ' + json.dumps(result))\n")
    run = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True, text=True, cwd=ROOT.parent,
                         timeout=120)
    line = [ln for ln in run.stdout.splitlines() if ln.startswith("RESULT ")]
    assert run.returncode == 0 and line, run.stderr[-2000:]
    return json.loads(line[-1][7:])


POSED = """
import numpy as np
from mimetic.addon.scene import head_objects, read_head
from mimetic.addon.muscles import muscle_objects
me = skin.data
co = np.empty(3 * len(me.vertices), np.float32)
me.attributes["position"].data.foreach_get("vector", co)
rest = read_head(skin).skin.vertices
moved = np.linalg.norm(co.reshape(-1, 3) - rest, axis=1)
m = {o.mimetic.muscle.name: (o.mimetic.muscle.contraction, o.mimetic.muscle.protrusion) for o in muscle_objects(skin)}
result = {"moved_mm": float(moved.max() * 1000), "posed": "mimetic_rest" in me.attributes,
          "muscles": len(m), "zyg": m["zygomaticus_major_L"][0], "oo": m["orbicularis_oris_upper"][1],
          "jaw": skin.mimetic.jaw_rotation, "mandible_x": head_objects(skin)["MANDIBLE"].rotation_euler.x}
"""


def test_pose_the_generic_head_end_to_end(tmp_path):
    out = tmp_path / "smile.blend"
    run = mimetic("pose", "--set", "zygomaticus_major_L=0.8", "--set", "zygomaticus_major_R=0.8",
                  "--set", "orbicularis_oris_upper.protrusion=-0.5", "--set", "jaw=6", "--out", str(out))
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stderr == "" and "static solve" in run.stdout
    print("\n" + run.stdout.strip())
    r = read_blend(out, POSED)
    assert r["posed"] and r["muscles"] == 12 and r["moved_mm"] > 1.0
    assert r["zyg"] == pytest.approx(0.8) and r["oo"] == pytest.approx(-0.5)
    assert r["jaw"] == pytest.approx(np.radians(6)) and r["mandible_x"] == pytest.approx(np.radians(6))


def test_pose_a_blend_head_with_a_png(demo, tmp_path):
    out_dir, _ = demo
    out, png = tmp_path / "u.blend", tmp_path / "u.png"
    run = mimetic("pose", "--head", str(out_dir / "demo.blend"), "--expression", "u", "--set", "jaw=2",
                  "--out", str(out), "--png", str(png))
    assert run.returncode == 0, run.stderr[-3000:]
    print("\n" + run.stdout.strip())
    img = load_png(png)
    assert img.shape == (480, 1280, 3) and img.std() > 0.05
    r = read_blend(out, POSED)
    assert r["posed"] and r["moved_mm"] > 1.0 and r["jaw"] == pytest.approx(np.radians(2))


def test_unknown_name_is_a_usage_error_naming_it_and_the_known_ones(tmp_path):
    line = one_error_line(mimetic("pose", "--set", "risorius_L=0.5", "--out", str(tmp_path / "x.blend")), 2)
    assert "'risorius_L'" in line
    for known in ("zygomaticus_major_L", "orbicularis_oris_upper.protrusion", "jaw", "jaw_translation"):
        assert known in line
    assert not (tmp_path / "x.blend").exists()


@pytest.mark.parametrize("setting, words", [("buccinator_L=1.5", "contraction is 0 (relaxed) to 1"),
                                            ("orbicularis_oris_lower.protrusion=-2", "protrusion is -1"),
                                            ("lip_round=1.5", "a lip contact is 0 (off) to 1"),
                                            ("jaw=80", "the jaw opens"), ("jaw_translation=25", "the jaw slides"),
                                            ("jaw=wide", "must be a number"), ("jaw", "NAME=VALUE")])
def test_bad_values_are_usage_errors(tmp_path, setting, words):
    line = one_error_line(mimetic("pose", "--set", setting, "--out", str(tmp_path / "x.blend")), 2)
    assert words in line


def test_bad_files_are_clear_errors(tmp_path):
    assert "no such file" in one_error_line(mimetic("pose", "--head", str(tmp_path / "none.blend"),
                                                    "--out", str(tmp_path / "x.blend")), 2)
    assert "must end in .blend" in one_error_line(mimetic("pose", "--out", str(tmp_path / "x.txt")), 2)
    not_blend = tmp_path / "text.blend"
    not_blend.write_text("hello")
    line = one_error_line(mimetic("pose", "--head", str(not_blend), "--out", str(tmp_path / "x.blend")), 1)
    assert "text.blend" in line


# --- demo: poses.png ----------------------------------------------------------------------------------------------

def test_demo_writes_a_pose_sheet_of_six_different_labelled_cells(demo):
    out, report = demo
    assert report["poses_png"] == str(out / "poses.png")
    assert list(report["poses"]) == list(CELLS)
    for stage in ("build_muscles", "pose", "render_poses", "write_poses"):
        assert report["stages_s"][stage] > 0, stage
    for name, p in report["poses"].items():
        if name != "neutral":
            assert p["solve_s"] > 0, (name, p)     # a real solve happened (its speed is the benchmark's)
    img = load_png(out / "poses.png")[::-1]                          # rows top to bottom
    h, w = img.shape[:2]
    assert w == 3 * 640 and h % 2 == 0
    cell_h = h // 2
    cells, titles = [], []
    for k in range(6):
        r, c = divmod(k, 3)
        cell = img[r * cell_h:(r + 1) * cell_h, c * 640:(c + 1) * 640]
        band, picture = cell[:56], cell[56:]
        titles.append(band)
        cells.append(picture)
        assert (np.abs(band - band[0, -1]).max(axis=2) > 0.3).mean() > 0.005, f"cell {k} has no label"
        for half in (picture[:, :320], picture[:, 320:]):          # front and side: a head, shaded, not blank
            assert half.std() > 0.05, k
    for i in range(6):
        for j in range(i + 1, 6):
            diff = np.abs(cells[i] - cells[j]).max(axis=2) > 8 / 255
            assert diff.mean() > 0.002, (CELLS[i], CELLS[j], diff.mean())
            assert np.abs(titles[i] - titles[j]).max() > 0.3, "labels repeat"
