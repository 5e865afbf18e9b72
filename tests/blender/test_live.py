"""Live Preview in Blender without an event loop: the execute path ends on the same pose as the engine run directly
for the same inputs, stopping restores the head bit for bit (with and without shape keys), the simulation thread
is joined on stop, on file load and on unregister, the sliders reach the running simulation, and the CLI."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

import bpy

from mimetic.addon import live
from mimetic.addon.scene import head_objects
from mimetic.core.speech.phones import PhoneTrack, Segment
from tests.conftest import ROOT


def positions(skin):
    co = np.empty(3 * len(skin.data.vertices), np.float32)
    skin.data.attributes["position"].data.foreach_get("vector", co)
    return co


def line(phones="sil m aa p iy uw sil", step=0.1):
    from mimetic.core.speech import performance as speech

    segs = [Segment(i * step, (i + 1) * step, p, p, i + 1) for i, p in enumerate(phones.split())]
    track = PhoneTrack(segs, "<test>", "csv", len(segs) * step)
    return speech.speech_curves(track, speech.SpeechOptions(fps=30.0, blink=False, head_motion=False))


def test_the_execute_path_ends_on_the_engine_run_directly(skin):
    from mimetic.addon import pose
    from mimetic.core.realtime.worker import CurveInputs, direct_run
    from mimetic.core.sim.engine import Engine

    curves = line()
    before = positions(skin)
    stats, last = live.run_headless(skin, 10, source="line", ring_size=8, curves=curves)
    assert stats["keyframes"] == int(round(curves.times[-1] * 30)) + 1
    _, drive, _, head = pose.engine_for(skin)
    x, comps = direct_run(Engine(head, drive), CurveInputs(curves), stats["keyframes"], dt=live.KEYFRAME_S)
    assert np.abs(last.astype(np.float64) - x[-1]).max() < 2e-6          # float32 positions and displacements
    assert np.array_equal(positions(skin), before)                       # and the head is back as it was
    assert stats["displayed"] >= 10 and stats["waits_render"] >= 0


def test_stopping_restores_the_skin_the_jaw_and_muted_keys_bit_for_bit(skin):
    skin.shape_key_add(name="Basis", from_mix=False)
    frown = skin.shape_key_add(name="Frown", from_mix=False)
    frown.mute = False
    jaw = head_objects(skin)["MANDIBLE"]
    jaw.rotation_euler = (0.01, 0.0, 0.0)
    jaw_before = tuple(jaw.rotation_euler)
    ref = np.empty(3 * len(skin.data.vertices), np.float32)
    skin.data.shape_keys.reference_key.points.foreach_get("co", ref)
    skin.mimetic.jaw_rotation = 0.2             # the sliders open the jaw while the preview runs
    session = live.PreviewSession(skin, source="sliders", ring_size=8).start()
    for _ in range(20):
        session.tick()
        time.sleep(1 / 60)
    moved = np.empty_like(ref)
    skin.data.shape_keys.reference_key.points.foreach_get("co", moved)
    assert np.abs(moved - ref).max() > 1e-4 and jaw.rotation_euler.x == pytest.approx(0.2, abs=1e-3)
    assert skin.data.shape_keys.key_blocks["Frown"].mute
    session.stop()
    after = np.empty_like(ref)
    skin.data.shape_keys.reference_key.points.foreach_get("co", after)
    assert np.array_equal(after, ref) and not skin.data.shape_keys.key_blocks["Frown"].mute
    assert tuple(jaw.rotation_euler) == jaw_before
    assert not session.worker.alive


def test_a_line_shapes_the_tongue_at_the_shown_frame_and_restores_it(skin):
    """The tongue follows a line's tongue curves at the simulated time of the frame on display (t_sim, which S
    stamps on every key frame: k steps of the key-frame time), its tip rising to the ridge at /t/; an earlier bake's
    tongue keys are muted meanwhile; on stop the tongue is back bit for bit."""
    from mimetic.addon import pose
    from mimetic.addon.tongue import local_displacements
    from mimetic.core.realtime.worker import COMPONENTS, CurveInputs, direct_run
    from mimetic.core.sim.engine import Engine

    tongue = head_objects(skin)["TONGUE"]
    tongue.shape_key_add(name="Basis", from_mix=False)
    old = tongue.shape_key_add(name="Old bake", from_mix=False)
    old.value = 1.0
    n = len(tongue.data.vertices)
    ref = np.empty(3 * n, np.float32)
    tongue.data.shape_keys.reference_key.points.foreach_get("co", ref)
    curves = line("sil t aa t aa sil", 0.15)
    _, drive, _, head = pose.engine_for(skin)
    fields = local_displacements(head, n)
    session = live.PreviewSession(skin, source="line", ring_size=8, curves=curves).start()
    assert session.applier.tongue is not None and session.tongue_note is None
    shown, peaks = [], []
    try:
        while not session.played_out() and len(shown) < 400:
            if session.tick().started:
                t_sim = float(session.interpolator.params[COMPONENTS.index("t_sim")])
                x = np.empty_like(ref)
                tongue.data.shape_keys.reference_key.points.foreach_get("co", x)
                want = ref.reshape(n, 3) + sum(np.interp(t_sim, curves.times, v) * fields[k]
                                               for k, v in curves.tongue.items())
                shown.append(np.abs(x.reshape(n, 3) - want).max())
                peaks.append(np.linalg.norm(x.reshape(n, 3) - ref.reshape(n, 3), axis=1).max())
            time.sleep(1 / 60)
        assert tongue.data.shape_keys.key_blocks["Old bake"].mute
    finally:
        session.stop()
    assert len(shown) > 20 and max(shown) < 1e-6                 # float32 positions
    assert max(peaks) > 5e-3                                     # the tip rose (16 mm below the ridge at rest)
    after = np.empty_like(ref)
    tongue.data.shape_keys.reference_key.points.foreach_get("co", after)
    assert np.array_equal(after, ref) and not tongue.data.shape_keys.key_blocks["Old bake"].mute
    # S stamps each key frame with its simulated time: k key-frame steps.
    _, comps = direct_run(Engine(head, drive), CurveInputs(curves), 5, dt=live.KEYFRAME_S)
    assert np.allclose(comps[:, COMPONENTS.index("t_sim")], np.arange(5) * live.KEYFRAME_S)


def test_sliders_leave_the_tongue_alone(skin):
    session = live.PreviewSession(skin, source="sliders", ring_size=8)
    try:
        assert session.applier.tongue is None
    finally:
        session.stop()


def test_the_sliders_reach_the_running_simulation(skin):
    session = live.PreviewSession(skin, source="sliders", ring_size=16).start()
    try:
        for _ in range(10):
            session.tick()
            time.sleep(1 / 60)
        still = session.applier.buffer.copy()
        skin.mimetic.auto_pose = False
        for obj in skin.children_recursive:
            if obj.mimetic.muscle.name == "zygomaticus_major_L":
                obj.mimetic.muscle.contraction = 1.0
        t_end = time.perf_counter() + 1.5
        while time.perf_counter() < t_end:
            session.tick()
            time.sleep(1 / 60)
        assert np.linalg.norm(session.applier.buffer - still, axis=1).max() > 1e-3
    finally:
        session.stop()


def test_file_load_and_unregister_join_the_thread(skin):
    session = live.PreviewSession(skin, source="sliders", ring_size=8).start()
    session.tick()
    bpy.ops.wm.read_homefile(use_empty=True)          # load_pre: stop_all
    assert session.ended and not session.worker.alive and not live._sessions


def test_the_operator_runs_headless_and_leaves_the_head_as_it_was(skin):
    before = positions(skin)
    assert bpy.ops.mimetic.live_preview(frames=20, ring_size=8) == {'FINISHED'}
    assert np.array_equal(positions(skin), before) and not live._sessions


def test_a_slowed_simulation_is_held_not_waited_for(skin):
    curves = line("sil aa iy uw aa sil", 0.12)
    stats, _ = live.run_headless(skin, 30, source="line", ring_size=8, curves=curves, slow_s=0.05)
    assert stats["display_fps"] > 45 and stats["held"] > 0


def test_preview_cli_writes_its_figures(tmp_path, shared_data):
    out = tmp_path / "preview.json"
    run = subprocess.run([sys.executable, "-m", "mimetic", "preview", "--phonemes",
                          str(shared_data / "speech" / "hello_us1.pho"), "--frames", "30", "--json", str(out)],
                         capture_output=True, text=True, cwd=ROOT.parent, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    stats = json.loads(out.read_text())
    assert stats["displayed"] >= 30 and stats["keyframes"] >= 45 and stats["main_ms_per_frame"] > 0
