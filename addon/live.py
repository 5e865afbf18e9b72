"""Live Preview in Blender (paper §5.3): the simulation thread S (core.realtime.worker) fills the key-frame ring
(core.realtime.ring); the main thread R — a window-manager timer in the UI, a plain loop headless — samples the
interpolator (core.realtime.interpolation) at display rate and applies the frame to the skin and the jaw (and, for a
line, the tongue's shapes at the frame's simulated time: addon.tongue.PreviewTongue).

Everything lives in plain classes (PreviewSession, Applier) that the modal operator's `modal()` and the headless
`execute` path both call, so that tests drive them without an event loop. A session always ends by joining S and
restoring the skin's positions (bit for bit) and the transforms it moved — on Esc, on an error, and when Blender
loads a file, undoes, or disables the extension (stop_all, from the handlers registered here).
"""

import collections
import time

import numpy as np

import bpy

from ..core.errors import MimeticError

DISPLAY_HZ = 60.0
KEYFRAME_S = 1.0 / 30.0
_sessions = []          # running PreviewSessions (stop_all ends them)


class Applier:
    """Writes interpolated frames onto the head: skin positions (rest + displacement) through the fast paths, the
    render meshes bound to the skin (addon.cage: deformed from those positions), the mandible's channels (jaw
    rotation and slide) and the skin object's rotation (head motion) about the pivot.

    The skin's own positions are saved on creation and written back by restore(). With shape keys the frame goes into
    the reference key while the other keys are muted (Blender shows keys, not vertex positions), and both are put
    back on restore."""

    def __init__(self, skin, rest, head, render_threads=None):
        from ..core.speech.performance import head_pivot
        from .cage import PreviewWriters
        from .scene import head_objects
        from .shown_positions import ShownPositions

        self.skin = skin
        self.mesh = skin.data
        n = len(self.mesh.vertices)
        self.rest = np.ascontiguousarray(rest, np.float32).reshape(n, 3)
        self.buffer = np.empty((n, 3), np.float32)
        self.shown = ShownPositions(self.mesh)
        # Render meshes bound to the skin (addon.cage) follow it: written here, a large one deformed on a thread
        # of its own (numpy only) so that the main thread only copies it into Blender.
        self.render = PreviewWriters(skin, threaded=render_threads)
        # The last frames' (jaw rotation, simulated time): the jaw and the tongue are shown with the frame the threaded
        # render meshes show.
        self.recent = collections.deque(maxlen=8)
        self.jaw = head_objects(skin).get("MANDIBLE")
        self.saved_jaw = (tuple(self.jaw.rotation_euler), tuple(self.jaw.location), self.jaw.rotation_mode) \
            if self.jaw is not None else None
        self.saved_skin = (tuple(skin.location), tuple(skin.rotation_euler), skin.rotation_mode,
                           skin.matrix_basis.copy())
        self.pivot = head_pivot(head)
        self.head_motion = False
        if self.jaw is not None:
            self.jaw.rotation_mode = 'XYZ'
        # Gaze (addon.eyes): set by the session when the head has a gaze target; the eyes' channels are put back.
        self.gaze = None
        self.saved_eyes = []
        # The lids' aperture (1 - the blink) lights the eyes (addon.eyes); touched only once a blink happens.
        self.saved_aperture = float(skin.mimetic.eyes.aperture)
        self.blink = 0.0
        # A line's tongue (addon.tongue.PreviewTongue), set by the session; None: the tongue only rides on the jaw.
        self.tongue = None

    def follow(self, rig):
        """Turn the eyes toward rig's target on every frame (and the lids with them when rig has eyelids); the
        pupil shows its unrest (core.speech.pupil) about the head's pupil size."""
        self.gaze = rig
        self.saved_eyes = [(eye, tuple(eye.rotation_euler), eye.rotation_mode) for eye in rig.eyes.values()]
        self.saved_pupil = float(self.skin.mimetic.eyes.pupil_mm)

    def _look(self, t, blink):
        """Aim the eyes at the target (read now: the artist may be moving it) at preview time t (s); the lids follow
        into the buffer."""
        from .eyes import parent_world

        rig = self.gaze
        world = parent_world(self.skin) @ np.array(self.skin.matrix_basis, float)
        gazes = rig.at(np.array([t]), rig.to_head(rig.target_world(), world))
        rig.apply(gazes)
        from ..core.speech.pupil import pupil_unrest

        self.skin.mimetic.eyes.pupil_mm = float(pupil_unrest(np.array([t]), rig.seed, self.saved_pupil)[0])
        if rig.eyelids is not None:
            pitch = {s: float(g.pitch[0]) * (1.0 - blink) for s, g in gazes.items()}
            x = rig.eyelids.displace(self.buffer, 0.0, 0.0, pitch.get("L", 0.0), pitch.get("R", 0.0))
            self.buffer[:] = x

    def apply(self, displacement, params, t=0.0):
        """displacement: (n, 3) float32 metres; params: core.realtime.worker.COMPONENTS values; t: preview time (s),
        the saccades' clock."""
        np.add(self.rest, displacement, out=self.buffer)
        if params[2] or params[3] or params[4] or self.head_motion:
            self.head_motion = True
            self._head(params[2:5])
        if self.gaze is not None:
            self._look(t, float(params[5]))
        if float(params[5]) != self.blink:
            self.blink = float(params[5])
            self.skin.mimetic.eyes.aperture = 1.0 - self.blink
        self.shown.write(self.buffer.ravel())
        self.recent.append((float(params[0]), float(params[6])))
        behind = self.render.write(self.buffer)
        # The teeth move with the lips: the jaw (and the tongue) take the frame the dense mesh shows (a frame late on
        # its thread).
        jaw, t_sim = self.recent[-1 - min(behind, len(self.recent) - 1)] if behind else self.recent[-1]
        if self.jaw is not None:
            self.jaw.rotation_euler[0] = jaw
        if self.tongue is not None:
            self.tongue.apply(t_sim)

    def _head(self, rotation):
        from mathutils import Euler, Matrix, Vector

        p = Vector(self.pivot)
        R = Euler((float(rotation[0]), float(rotation[1]), float(rotation[2])), 'XYZ').to_matrix().to_4x4()
        self.skin.matrix_basis = self.saved_skin[3] @ Matrix.Translation(p) @ R @ Matrix.Translation(-p)

    def restore(self):
        self.shown.restore()
        self.render.restore()
        if self.tongue is not None:
            self.tongue.restore()
        if self.jaw is not None:
            rot, loc, mode = self.saved_jaw
            self.jaw.rotation_mode = mode
            self.jaw.rotation_euler = rot
            self.jaw.location = loc
        for eye, rot, mode in self.saved_eyes:
            eye.rotation_mode = mode
            eye.rotation_euler = rot
        if self.gaze is not None:
            self.skin.mimetic.eyes.pupil_mm = self.saved_pupil
        if self.blink != 0.0 or self.skin.mimetic.eyes.aperture != self.saved_aperture:
            self.skin.mimetic.eyes.aperture = self.saved_aperture
        loc, rot, mode, _ = self.saved_skin
        self.skin.rotation_mode = mode
        self.skin.location = loc
        self.skin.rotation_euler = rot


class PreviewSession:
    """One running preview of one head. source: "sliders" (the head's pose properties, read at every tick) or
    "line" (the Speech panel's line: its curves). ring_size: key frames in the ring (4..64, default 16);
    keyframe_s: simulated seconds per key frame; slow_s: extra wall seconds per key frame on S (tests, benchmark);
    render_threads: render meshes deformed on threads of their own — None: the large ones (addon.cage
    THREADED_VERTICES), True: all, False: none (all on the main thread, in step with the skin)."""

    def __init__(self, skin, source="sliders", ring_size=16, keyframe_s=KEYFRAME_S, blink=False, head_motion=False,
                 seed=0, slow_s=0.0, scene=None, curves=None, render_threads=None):
        from ..core.anatomy.eyelids import build_eyelids
        from ..core.realtime.interpolation import Interpolator
        from ..core.realtime.ring import KeyFrameRing
        from ..core.realtime.worker import COMPONENTS, CurveInputs, LiveInputs, SimulationWorker
        from ..core.sim.engine import Engine
        from . import pose
        from .muscles import muscle_objects

        if not muscle_objects(skin):
            raise MimeticError(f"head '{skin.name}' has no muscles: run Build Muscles first")
        if any(s.skin == skin for s in _sessions):
            raise MimeticError(f"head '{skin.name}' is already being previewed")
        _, drive, _, head = pose.engine_for(skin)
        # The preview's own engine: the cached one serves posing in the main thread.
        self.engine = Engine(head, drive)
        self.skin = skin
        self.source = source
        if source == "line":
            if curves is None:
                raise MimeticError("preview: a line needs its curves (bake or load one first)")
            self.inputs = CurveInputs(curves)
        elif source == "sliders":
            muscles, jaw, slide = pose.pose_of(skin)
            self.inputs = LiveInputs(muscles, jaw, slide, blink=blink, head_motion=head_motion, seed=seed)
        else:
            raise MimeticError(f"preview: unknown source '{source}' (known: sliders, line)")
        from .eyes import GazeRig, gaze_target

        # Lazy: a head without a gaze target builds no rig and computes no gaze.
        target = gaze_target(skin)
        follow = target is not None and skin.mimetic.eyes.lids_follow
        eyelids = build_eyelids(head) if (blink or source == "line" or follow) else None
        rest = self.engine.network.rest
        self.ring = KeyFrameRing(ring_size, len(rest), len(COMPONENTS))
        self.worker = SimulationWorker(self.engine, self.ring, self.inputs, dt=keyframe_s,
                                       eyelids=eyelids if (blink or source == "line") else None, slow_s=slow_s)
        self.interpolator = Interpolator(self.ring)
        self.applier = Applier(skin, rest, head, render_threads)
        # The tongue's shapes along a line (kinematic: set from the curves, nothing simulated); why not, if not.
        self.tongue_note = None
        if source == "line":
            from .tongue import preview_tongue

            self.applier.tongue, self.tongue_note = preview_tongue(skin, head, curves)
        if target is not None:
            self.applier.follow(GazeRig(skin, eyelids=eyelids if follow else None))
        self.displayed = 0
        self.main_s = 0.0
        self.last = None
        self.started = None
        self.delay = None
        self.ended = False
        _sessions.append(self)

    # Lifecycle ---------------------------------------------------------------------------------------------------
    def start(self, head_start_timeout=10.0):
        """Start S and wait for its head start (about half the ring, paper §5.3; the whole line when shorter)."""
        self.worker.start()
        want = max(2, self.worker.lead)
        deadline = time.perf_counter() + head_start_timeout
        while not self.ring.wait_for_fill(want, timeout=0.02):
            if self.worker.finished.is_set() or time.perf_counter() > deadline:
                break
        if self.worker.error is not None:
            self.stop()
            raise MimeticError(f"preview: the simulation failed: {self.worker.error}")
        # Render time = wall clock shifted by what S needed for its first two key frames (paper §5.3).
        self.delay = self.worker.first_two_s or (time.perf_counter() - self.worker.t_start)
        self.interpolator.delay = self.delay
        self.started = time.perf_counter()
        return self

    def tick(self, now=None):
        """One displayed frame: read the sliders (live source), sample the ring at render time, apply. Returns the
        interpolator's result. Costs the main thread `main_s`."""
        t0 = time.perf_counter()
        if self.worker.error is not None:
            raise MimeticError(f"preview: the simulation failed: {self.worker.error}")
        if self.source == "sliders":
            from . import pose
            self.inputs.set(*pose.pose_of(self.skin))
        now = t0 if now is None else now
        result = self.interpolator.sample(now)
        self.last = result
        if result.started:
            self.applier.apply(self.interpolator.displacements, self.interpolator.params,
                               now - (self.started or now))
        self.displayed += 1
        self.main_s += time.perf_counter() - t0
        return result

    def stop(self):
        """Join S and restore the head exactly. Safe to call twice."""
        if self.ended:
            return
        self.ended = True
        joined = self.worker.stop()
        joined = self.applier.render.stop() and joined     # before anything touches bpy: the head may be gone
        try:
            self.applier.restore()
        except ReferenceError:
            pass            # the head was deleted (file load): nothing to restore
        if self in _sessions:
            _sessions.remove(self)
        if not joined:
            raise MimeticError("preview: the simulation thread or a render mesh's deform thread did not end")

    # Figures -----------------------------------------------------------------------------------------------------
    def stats(self):
        """The running figures; with render meshes also addon.cage.PreviewWriters.stats and dense_fps (frames of
        the render meshes shown per second, each mesh counted)."""
        wall = max(time.perf_counter() - (self.started or time.perf_counter()), 1e-9)
        r = self.ring
        dense = self.applier.render.stats() if self.applier.render.writers else {}
        if dense:
            dense["dense_fps"] = dense["dense_shown"] / wall / dense["render_meshes"]
        return dense | {"keyframes": self.worker.keyframes, "sim_keyframes_per_s": self.worker.keyframes / max(
            time.perf_counter() - self.worker.t_start, 1e-9) if self.worker.t_start else 0.0,
                "displayed": self.displayed, "display_fps": self.displayed / wall,
                "main_ms_per_frame": 1e3 * self.main_s / max(self.displayed, 1), "ring_size": r.size,
                "ring_fill": r.fill, "waits_sim": r.writer_waits, "waits_render": r.reader_waits,
                "held": self.interpolator.starvations, "delay_s": self.delay,
                "paced_s": self.worker.paced_s}

    def played_out(self):
        """A line has played to its end: S finished, nothing queued, and the last key frame is on display."""
        return (self.worker.finished.is_set() and self.ring.fill == 0 and self.last is not None
                and self.last.held)

    def hud(self):
        s = self.stats()
        dense = f"dense mesh {s['dense_fps']:.0f} fps · " if "dense_fps" in s else ""
        return (f"Mimetic Live: sim {s['sim_keyframes_per_s']:.0f} key/s · display {s['display_fps']:.0f} fps · {dense}"
                f"ring {s['ring_fill']}/{s['ring_size']} · waits S {s['waits_sim']} R {s['waits_render']} · "
                f"Esc to stop")


def run_headless(skin, frames, display_hz=DISPLAY_HZ, **options):
    """The execute path: a session shown for `frames` displayed frames at display_hz on the wall clock (a line: at
    least until it has played out), then stopped. Returns (stats, the last frame's positions (n, 3) float32)."""
    session = PreviewSession(skin, **options).start()
    try:
        period = 1.0 / display_hz
        next_t = time.perf_counter()
        line_end = getattr(session.inputs, "duration", float("inf"))
        shown = 0
        while shown < frames or (line_end != float("inf") and not session.played_out()):
            session.tick()
            shown += 1
            next_t += period
            pause = next_t - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
        stats = session.stats()
        last = session.applier.buffer.copy()
    finally:
        session.stop()
    return stats, last


@bpy.app.handlers.persistent
def stop_all(*_args):
    """End every running preview (handlers: file load, undo; unregister). Persistent: a file load must not drop it."""
    for s in list(_sessions):
        try:
            s.stop()
        except Exception:          # noqa: BLE001 — one broken session must not keep the others running
            if s in _sessions:
                _sessions.remove(s)


def register_handlers():
    for handlers in (bpy.app.handlers.load_pre, bpy.app.handlers.undo_pre, bpy.app.handlers.redo_pre):
        if stop_all not in handlers:
            handlers.append(stop_all)


def unregister_handlers():
    stop_all()
    for handlers in (bpy.app.handlers.load_pre, bpy.app.handlers.undo_pre, bpy.app.handlers.redo_pre):
        while stop_all in handlers:
            handlers.remove(stop_all)
