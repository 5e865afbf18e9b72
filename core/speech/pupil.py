"""Pupillary unrest: the pupil is never still in steady light; it fluctuates irregularly by a few tenths of a
millimetre, mostly below ~0.5 Hz (Stark, Campbell & Atwood 1958, "Pupil unrest: an example of noise in a biological
servomechanism", Nature 182:857-858). A speech bake keys it about the artist's pupil size so the eyes do not look
painted (paper §5.4's idea of randomised parameters, applied to the pupil of §4.1).

A sum of sines with seeded periods (jittered about PERIODS_S), phases and amplitudes whose sum never exceeds
`amplitude_mm`, like the head motion of core.speech.noise: a function of time, the same value on any grid, bit-identical
for one seed. Amplitude and periods are our choice inside the published ranges, not fitted.
"""

import numpy as np
from numpy.typing import ArrayLike

from ..errors import MimeticError

_PUPIL_STREAM = 0x70_75_70_6C        # "pupl"
PERIODS_S = (11.0, 5.3, 2.9)
AMPLITUDE_MM = 0.15


def pupil_unrest(times: ArrayLike, seed: int, base_mm: float, amplitude_mm: float = AMPLITUDE_MM,
                 lo_mm: float = 2.0, hi_mm: float = 8.0) -> np.ndarray:
    """(T,) float64 pupil diameter (mm) at times ((T,) s): base_mm plus unrest of at most amplitude_mm, kept in
    [lo_mm, hi_mm] (the physiological range, core.anatomy.shading.PUPIL_RANGE_MM)."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MimeticError(f"pupil: seed must be a non-negative integer, got {seed!r}")
    for name, v in (("base_mm", base_mm), ("amplitude_mm", amplitude_mm)):
        if not np.isfinite(v) or v < 0:
            raise MimeticError(f"pupil: {name} must be a non-negative number of millimetres, got {v!r}")
    t = np.asarray(times, np.float64)
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise MimeticError("pupil: times must be a 1-D array of finite seconds")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _PUPIL_STREAM]))
    nominal = np.asarray(PERIODS_S)
    period = nominal * rng.uniform(0.8, 1.2, len(nominal))
    phase = rng.uniform(0.0, 2 * np.pi, len(nominal))
    share = rng.uniform(0.5, 1.0, len(nominal)) * nominal / nominal.sum()
    out = np.full(len(t), float(base_mm))
    for a, p, f in zip(amplitude_mm * share, period, phase):
        out += a * np.sin(2 * np.pi * t / p + f)
    return np.clip(out, lo_mm, hi_mm)
