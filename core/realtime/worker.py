"""The simulation thread S of the real-time preview (paper §5.3, Figure 1): it drives the face engine with the current
parameters — the live sliders, or a baked line's curves — and writes each simulation step as a key frame into the
ring (core.realtime.ring): the skin's displacements, the components' parameters, and the wall-clock time the step is
due.

Time: key frame k is the skin at simulated time t_k (k·dt, or the sum of `steps`); its stamp is t_start + t_k on the
wall clock (time.perf_counter), so the render side plays it undistorted at the moment it belongs to. S keeps the head
start the paper gives it — about half the ring (`lead`) — and no more: it computes key frame k once the wall clock
reaches its stamp minus `lead` steps, sleeping otherwise (pacing, not a ring wait), so in steady state neither side
waits on the ring. A simulation slower than real time falls behind its stamps and the render side holds the last
key frame; should the render side stall, S waits on the ring's v (counted) rather than overwrite a frame in use.

The thread touches numpy arrays and core objects only, never bpy; it owns the engine while it runs.
"""

import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol, Self

import numpy as np

from ..errors import MimeticError

if TYPE_CHECKING:
    from ..anatomy.eyelids import Eyelids
    from ..sim.engine import Engine
    from ..speech.performance import SpeechCurves
    from .ring import KeyFrameRing

# Component parameters of a key frame, in this order (the ring's params vector).
# The key frames' parameters beside the skin: t_sim is the frame's simulated time (s), so that what is shown without
# simulation (the tongue's shapes along a line's curves, addon.live) is taken at the very time the skin shows.
COMPONENTS = ("jaw_rotation", "jaw_translation", "head_x", "head_y", "head_z", "blink", "t_sim")


class Inputs(Protocol):
    """What the worker drives the engine along: duration (s, the last simulated time; inf: open-ended) and at(t) ->
    (muscles, jaw_rotation, jaw_translation, blink, head (3,) rad) at simulated time t (s)."""

    @property
    def duration(self) -> float: ...

    def at(self, t: float, /) -> tuple[dict[str, Any], float, float, float, Sequence[float] | np.ndarray]: ...


class LiveInputs:
    """Parameters the user changes while the preview runs (the sliders): set from the main thread, read by S at each
    key frame. blink / head_motion: add seeded blinks and head motion (paper §5.4) on top."""

    def __init__(self, muscles: dict[str, float] | None = None, jaw_rotation: float = 0.0,
                 jaw_translation: float = 0.0, blink: bool = False, head_motion: bool = False, seed: int = 0) -> None:
        self._lock = threading.Lock()
        self._state = (dict(muscles or {}), float(jaw_rotation), float(jaw_translation))
        self.blink = bool(blink)
        self.head_motion = bool(head_motion)
        self.seed = int(seed)
        self.duration = math.inf

    def set(self, muscles: dict[str, float] | None = None, jaw_rotation: float = 0.0,
            jaw_translation: float = 0.0) -> None:
        with self._lock:
            self._state = (dict(muscles or {}), float(jaw_rotation), float(jaw_translation))

    def at(self, t: float) -> tuple[dict[str, float], float, float, float, np.ndarray]:
        """(muscles, jaw_rotation, jaw_translation, blink, head (3,) rad) at simulated time t (s)."""
        from ..speech import noise

        with self._lock:
            muscles, jaw, slide = self._state
        blink = float(noise.blink_curve(np.array([t]), self.seed)[0]) if self.blink else 0.0
        head = noise.head_motion(np.array([t]), self.seed)[0] if self.head_motion else np.zeros(3)
        return muscles, jaw, slide, blink, head


class CurveInputs:
    """A baked line's curves (core.speech.SpeechCurves) as the preview's input: values linearly interpolated between
    the curves' samples; the line ends at its last sample."""

    def __init__(self, curves: "SpeechCurves") -> None:
        self.curves = curves
        self.duration = float(curves.times[-1])

    def at(self, t: float) -> tuple[dict[str, float], float, float, float, np.ndarray]:
        from ..speech.coarticulation import engine_params

        c = self.curves
        t = min(max(float(t), 0.0), self.duration)
        values = {k: float(np.interp(t, c.times, v)) for k, v in c.values.items()}
        muscles, jaw = engine_params(values)
        blink = float(np.interp(t, c.times, c.blink))
        head = np.array([np.interp(t, c.times, c.head_rotation[:, i]) for i in range(3)])
        return muscles, jaw, 0.0, blink, head


class SimulationWorker:
    """S: a daemon thread running `engine` along `inputs` into `ring`.

    dt: seconds of simulated time per key frame (or `steps`, a callable k -> dt_k, for uneven steps); eyelids:
    core.anatomy.eyelids.Eyelids or None (blinks drawn onto the skin); slow_s: extra wall seconds per key frame (to
    test a simulation slower than real time). Counters: keyframes, sim_s (wall seconds computing), error (an
    exception that stopped the thread, or None)."""

    def __init__(self, engine: "Engine", ring: "KeyFrameRing", inputs: Inputs, dt: float = 1.0 / 30.0,
                 eyelids: "Eyelids | None" = None, slow_s: float = 0.0, steps: Callable[[int], float] | None = None,
                 lead: int | None = None) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise MimeticError(f"preview: the key-frame step must be a positive number of seconds, got {dt}")
        self.engine = engine
        self.ring = ring
        self.inputs = inputs
        self.dt = float(dt)
        self.steps = steps
        self.eyelids = eyelids
        self.slow_s = float(slow_s)
        self.lead = max(1, ring.size // 2) if lead is None else int(lead)
        self.paced_s = 0.0            # wall seconds S slept to keep its lead (not waits)
        self.rest = engine.network.rest.copy()
        self.keyframes = 0
        self.sim_s = 0.0
        self.error: BaseException | None = None
        self.t_start: float | None = None
        self.first_two_s: float | None = None  # wall seconds S needed for its first two key frames (the render delay)
        self.finished = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mimetic-simulation", daemon=True)

    # Control (main thread) -------------------------------------------------------------------------------------
    def start(self) -> Self:
        self.t_start = self.ring.mark_start()
        self._thread.start()
        return self

    def stop(self, timeout: float | None = 5.0) -> bool:
        """Ask S to end, wake it wherever it waits, and join it. Returns True when the thread has ended."""
        self._stop.set()
        self.ring.close()
        if self._thread.ident is not None:          # a worker never started has nothing to join
            self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    # S -----------------------------------------------------------------------------------------------------------
    def _state(self, t):
        muscles, jaw, slide, blink, head = self.inputs.at(t)
        return muscles, jaw, slide, blink, np.asarray(head, np.float64)

    def _run(self):
        ring, engine = self.ring, self.engine
        try:
            t_sim = 0.0
            k = 0
            engine.reset()
            assert self.t_start is not None  # start() stamps it before it starts the thread
            while not self._stop.is_set() and t_sim <= self.inputs.duration + 1e-9:
                # Keep the head start (about half the ring) and no more: a key frame is computed `lead` steps
                # before it is due (the first ones at once).
                due = self.t_start + t_sim - self.lead * self._dt(k)
                ahead = due - time.perf_counter()
                if ahead > 0:
                    self.paced_s += ahead
                    if self._stop.wait(ahead):
                        break
                c0 = time.perf_counter()
                muscles, jaw, slide, blink, head = self._state(t_sim)
                if k == 0:
                    x = engine.static_solve(muscles, jaw_rotation=jaw, jaw_translation=slide, adopt=True)
                else:
                    engine.set_params(muscles, jaw_rotation=jaw, jaw_translation=slide)
                    x = engine.step(self._dt(k - 1))
                if self.eyelids is not None and blink > 0:
                    x = self.eyelids.displace(x, blink, blink)
                self.sim_s += time.perf_counter() - c0
                j = ring.begin_write()
                if j is None:                      # the ring was closed: the preview is ending
                    break
                ring.displacements[j][:] = x - self.rest
                ring.params[j][:] = (jaw, slide, head[0], head[1], head[2], blink, t_sim)
                ring.times[j] = self.t_start + t_sim
                ring.end_write(j)
                k += 1
                self.keyframes = k
                if k == 2:
                    self.first_two_s = time.perf_counter() - self.t_start
                if self.slow_s:
                    self._stop.wait(self.slow_s)
                t_sim += self._dt(k - 1)
        except BaseException as e:          # noqa: BLE001 — reported to the main thread, which decides
            self.error = e
        finally:
            self.finished.set()

    def _dt(self, k):
        return float(self.steps(k)) if self.steps is not None else self.dt


def direct_run(engine: "Engine", inputs: Inputs, n_keyframes: int, dt: float = 1.0 / 30.0,
               eyelids: "Eyelids | None" = None,
               steps: Callable[[int], float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The same steps as SimulationWorker, without thread or ring: (n_keyframes, n, 3) float64 positions and
    (n_keyframes, len(COMPONENTS)) parameters. The reference the preview must end on."""
    rest = engine.network.rest
    out = np.empty((n_keyframes, len(rest), 3))
    comps = np.empty((n_keyframes, len(COMPONENTS)))
    engine.reset()
    t_sim = 0.0
    for k in range(n_keyframes):
        muscles, jaw, slide, blink, head = inputs.at(t_sim)
        if k == 0:
            x = engine.static_solve(muscles, jaw_rotation=jaw, jaw_translation=slide, adopt=True)
        else:
            engine.set_params(muscles, jaw_rotation=jaw, jaw_translation=slide)
            x = engine.step(float(steps(k - 1)) if steps is not None else dt)
        if eyelids is not None and blink > 0:
            x = eyelids.displace(x, blink, blink)
        out[k] = x
        comps[k] = (jaw, slide, head[0], head[1], head[2], blink, t_sim)
        t_sim += float(steps(k)) if steps is not None else dt
    return out, comps
