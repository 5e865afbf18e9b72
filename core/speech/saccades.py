"""Saccades: the small fast jumps of fixation that keep a looking eye alive, as a seeded function of time (offsets of
the line of sight about the gaze target; core.anatomy.gaze adds them before clamping).

Events (a renewal process, like the blinks of core.speech.noise): fixations last ``min_interval`` plus a gamma
variate, mean ``mean_interval``. Fixation durations in free viewing are 200-400 ms (Rayner 1998, "Eye movements in
reading and information processing: 20 years of research", Psychol Bull 124(3):372-422: ~225 ms reading, ~330 ms
scene perception); a face in conversation holds a point a little longer, hence the default mean 0.45 s.

Each saccade jumps to a new fixation point drawn about the target: an isotropic Gaussian of ``spread_deg`` per axis,
kept within ``max_offset_deg`` (a listener's eyes move between the partner's eyes and mouth, a few degrees apart).
Its amplitude A (deg) is the distance between the old and new fixation points, and its duration follows the main
sequence D = slope · A + intercept with slope 2.2 ms/deg, intercept 21 ms (Carpenter 1988, "Movements of the Eyes",
2nd ed., Pion, London, ch. 4; the same line as Baloh et al. 1975, Neurology 25(11):1065-1070). The path is a
minimum-jerk profile, 10u³ - 15u⁴ + 6u⁵ (Flash & Hogan 1985) — a symmetric, bell-shaped velocity with peak
1.875 A / D; real large saccades are a little skewed, which is not modelled.

Every random number is drawn per event from a generator seeded by (seed, stream, block), so the offset at time t is
the same whatever grid it is sampled on, and one seed gives bit-identical arrays. Angles are (yaw, pitch): yaw positive
toward the subject's left, pitch positive up (core.anatomy.gaze).
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..errors import MimeticError

_SACCADE_STREAM = 0x73_61_63_63       # "sacc": independent of the blink and head streams for one seed
_BLOCK = 64
MAX_TIME_S = 1.0e6


@dataclass(frozen=True)
class SaccadeParams:
    """Parameters of the saccades. Seconds, degrees, milliseconds.

    mean_interval, min_interval: mean and least time between saccade onsets, s. interval_shape: gamma shape of the
    interval above the minimum. spread_deg: standard deviation per axis of the fixation points about the target, deg.
    max_offset_deg: the fixation points stay within this distance of the target, deg. slope_ms_per_deg,
    intercept_ms: the main sequence, duration = slope · amplitude + intercept (ms).
    """

    mean_interval: float = 0.45
    min_interval: float = 0.15
    interval_shape: float = 2.0
    spread_deg: float = 2.0
    max_offset_deg: float = 6.0
    slope_ms_per_deg: float = 2.2
    intercept_ms: float = 21.0

    def __post_init__(self):
        names = ("mean_interval", "min_interval", "interval_shape", "spread_deg", "max_offset_deg",
                 "slope_ms_per_deg", "intercept_ms")
        for name in names:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise MimeticError(f"saccade parameters: {name} must be a finite number, got {v!r}")
            if v < 0:
                raise MimeticError(f"saccade parameters: {name} must not be negative, got {v!r}")
        if not self.interval_shape > 0:
            raise MimeticError(f"saccade parameters: interval_shape must be positive, got {self.interval_shape!r}")
        if not self.min_interval < self.mean_interval:
            raise MimeticError(f"saccade parameters: min_interval ({self.min_interval} s) must be less than "
                               f"mean_interval ({self.mean_interval} s)")
        longest = self.duration(2 * self.max_offset_deg)
        if self.min_interval < longest:
            raise MimeticError(f"saccade parameters: min_interval ({self.min_interval} s) must cover the longest "
                               f"saccade ({longest:.3f} s for {2 * self.max_offset_deg:g}°), so saccades never overlap")

    def duration(self, amplitude_deg: ArrayLike) -> np.ndarray:
        """Main-sequence duration, s, of saccades of amplitude_deg ((k,) degrees): (k,) float64."""
        return (self.slope_ms_per_deg * np.asarray(amplitude_deg, np.float64) + self.intercept_ms) * 1e-3

    def events(self, duration: float, seed: int) -> "Saccades":
        """The saccades starting in [0, duration) s. See Saccades."""
        d = _check_duration(duration)
        on, points = _events_until(self, _check_seed(seed), d)
        keep = int(np.searchsorted(on, d, side="left"))
        return self._saccades(on[:keep], points[:keep + 1])

    def offsets(self, times: ArrayLike, seed: int) -> np.ndarray:
        """(T, 2) float64 offsets (yaw, pitch), radians, of the line of sight from the target at `times` ((T,) s).
        Before t = 0 the eye fixates the first point (the target itself)."""
        t = _check_times(times)
        out = np.zeros((len(t), 2))
        if t.size == 0:
            return out
        on, points = _events_until(self, _check_seed(seed), float(max(t.max(), 0.0)))
        return self.evaluate(self._saccades(on, points), t)

    def evaluate(self, s: "Saccades", times: ArrayLike) -> np.ndarray:
        """(T, 2) float64 offsets (rad) of the saccades `s` (from events) at `times` ((T,) s); after the last
        event's saccade the eye stays on its point (draw the events far enough ahead)."""
        t = _check_times(times)
        out = np.zeros((len(t), 2))
        if t.size == 0:
            return out
        if len(s.onsets) == 0:
            out[:] = np.deg2rad(s.points[0])
            return out
        k = np.searchsorted(s.onsets, t, side="right") - 1          # the last saccade begun at or before t
        before = k < 0
        kk = np.maximum(k, 0)
        u = np.clip((t - s.onsets[kk]) / s.durations[kk], 0.0, 1.0)
        shape = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)          # minimum jerk: zero speed and acceleration at ends
        start, end = s.points[kk], s.points[kk + 1]
        deg = start + shape[:, None] * (end - start)
        deg[before] = s.points[0]
        return np.deg2rad(deg)

    def _saccades(self, onsets, points):
        amp = np.linalg.norm(np.diff(points, axis=0), axis=1)
        return Saccades(onsets, points, amp, self.duration(amp))


@dataclass
class Saccades:
    """k saccades: onsets (k,) float64 s ascending; points (k + 1, 2) float64 fixation offsets (yaw, pitch) in degrees,
    points[0] before the first saccade, points[i + 1] after saccade i; amplitudes (k,) deg; durations (k,) s."""

    onsets: np.ndarray
    points: np.ndarray
    amplitudes: np.ndarray
    durations: np.ndarray


def saccade_offsets(times: ArrayLike, seed: int, params: SaccadeParams | None = None) -> np.ndarray:
    """(T, 2) float64 saccadic offsets (yaw, pitch), radians, at `times` ((T,) s) for a seed (SaccadeParams.offsets)."""
    return (params or SaccadeParams()).offsets(times, seed)


def _events_until(params, seed, t_max):
    """(onsets (k,) s, fixation points (k + 1, 2) deg) from 0 up to the first onset beyond t_max."""
    scale = (params.mean_interval - params.min_interval) / params.interval_shape
    onsets, points, start, block = [], [np.zeros((1, 2))], 0.0, 0
    while True:
        rng = np.random.default_rng(np.random.SeedSequence([seed, _SACCADE_STREAM, block]))
        intervals = params.min_interval + rng.gamma(params.interval_shape, scale, _BLOCK)
        p = rng.normal(0.0, params.spread_deg, (_BLOCK, 2))
        r = np.linalg.norm(p, axis=1)
        # Points beyond the field are pulled onto its edge (radially): the eye never wanders off the target.
        p *= np.minimum(1.0, params.max_offset_deg / np.maximum(r, 1e-300))[:, None]
        if block == 0:
            # The first fixation has already lasted a random part of its interval when we start to look.
            intervals[0] *= rng.random()
        o = start + np.cumsum(intervals)
        onsets.append(o)
        points.append(p)
        start = float(o[-1])
        block += 1
        if start > t_max:
            return np.concatenate(onsets), np.concatenate(points)


def _check_seed(seed):
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MimeticError(f"saccades: seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def _check_times(times):
    try:
        t = np.asarray(times, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MimeticError(f"saccades: times must be numbers (seconds), got {type(times).__name__}") from exc
    if t.ndim != 1:
        raise MimeticError(f"saccades: times must be a 1-D array of seconds, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise MimeticError("saccades: times must be finite seconds (got NaN or infinity)")
    if t.size and np.abs(t).max() > MAX_TIME_S:
        raise MimeticError(f"saccades: times beyond the supported +-{MAX_TIME_S:.0f} s")
    return t


def _check_duration(duration):
    try:
        d = float(duration)
    except (TypeError, ValueError) as exc:
        raise MimeticError(f"saccades: duration must be a number of seconds, got {duration!r}") from exc
    if not (np.isfinite(d) and 0 <= d <= MAX_TIME_S):
        raise MimeticError(f"saccades: duration must be between 0 and {MAX_TIME_S:.0f} seconds, got {duration!r}")
    return d
