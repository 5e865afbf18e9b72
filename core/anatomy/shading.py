"""Shading the parts animate through their materials (paper §4.1): the brightness of the teeth and the tongue scaled by
the mouth opening, and the pupil's size on the procedural iris texture (core.anatomy.eyes.iris_texture).

Both are plain functions of one number per frame, so a material can compute them from a single driven value with
stock shader nodes (addon.eyes builds those nodes; its tests check them against these functions).

Mouth brightness: paper §4.1 "the brightness of both the teeth and the tongue is scaled by the mouth opening value":
inside a nearly closed mouth the lips shadow the teeth. brightness(θ) = DARK + (1 - DARK) · smoothstep(0, OPEN, θ)
of the jaw opening θ (rad about the TMJ axis, core.anatomy.jaw): DARK at and below 0 (closed or clenched), 1 from OPEN
on. The paper gives no figures; DARK = 0.35 and OPEN = 0.20 rad (about the opening of /aa/ in the shipped
coarticulation table, 0.15-0.17 rad, plus a margin) are our choice, tuned by eye in Cycles renders.

Eye brightness: paper §4.1 "the aperture of the eyelids ... is also used to control the brightness of the eyes":
lids nearly closed shadow the eyeball. brightness(a) = EYE_DARK + (1 - EYE_DARK) · smoothstep(0, 1, a) of the lids'
aperture a (1 open, 0 shut: 1 - the blink's closure). EYE_DARK = 0.4 is our choice (the paper gives no figure).

Pupil: the iris texture is drawn once with a pupil of TEXTURE_PUPIL_MM; another pupil diameter p is shown by
re-mapping the texture radially, as the iris stroma stretches: texture radius r_t(r) = r · p0 / p inside the pupil
(r < p / 2), linear from p0 / 2 at the pupil margin to the limbus R (IRIS_DIAMETER / 2) across the iris, and r
unchanged outside the limbus (the sclera does not move). Radii in the eye's front projection (the texture's UV
layout: UV (0.5, 0.5) is the view axis, UV radius 0.5 is EYE_RADIUS).
"""

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from .eyes import IRIS_DIAMETER
from .reference import EYE_RADIUS

MOUTH_DARK = 0.35
MOUTH_OPEN_RAD = 0.20
EYE_DARK = 0.4
TEXTURE_PUPIL_MM = 3.5
# The physiological range of the pupil, 2-8 mm (Watson & Yellott 2012, "A unified formula for light-adapted pupil
# size", J Vision 12(10):12), within what iris_texture can draw (1.5-8 mm).
PUPIL_RANGE_MM = (2.0, 8.0)


def _brightness(values, dark, span, what, unit):
    """dark + (1 - dark) * smoothstep(0, span, values), (T,) float64, after checking the inputs (what names the
    quantity and its unit in messages)."""
    if not (np.isfinite(dark) and 0.0 <= dark <= 1.0):
        raise MimeticError(f"{what} brightness: the darkest brightness must be in [0, 1], got {dark!r}")
    if not (np.isfinite(span) and span > 0.0):
        raise MimeticError(f"{what} brightness: the full-brightness value must be positive {unit}, got {span!r}")
    try:
        t = np.atleast_1d(np.asarray(values, np.float64))
    except (TypeError, ValueError) as exc:
        raise MimeticError(f"{what} brightness: the {what} must be numbers ({unit}) ({exc})") from exc
    if not np.all(np.isfinite(t)):
        raise MimeticError(f"{what} brightness: the {what} is not finite (NaN or infinite)")
    u = np.clip(t / span, 0.0, 1.0)
    return dark + (1.0 - dark) * u * u * (3.0 - 2.0 * u)


def mouth_brightness(jaw_rotation: npt.ArrayLike, dark: float = MOUTH_DARK,
                     open_rad: float = MOUTH_OPEN_RAD) -> np.ndarray:
    """Brightness factor of the teeth and tongue ((T,) float64 in [dark, 1]) at jaw openings ((T,) rad); see the
    module doc. Non-decreasing in the opening, dark at <= 0, 1 at >= open_rad."""
    return _brightness(jaw_rotation, dark, open_rad, "mouth opening", "radians")


def eye_brightness(aperture: npt.ArrayLike, dark: float = EYE_DARK) -> np.ndarray:
    """Brightness factor of the eyes ((T,) float64 in [dark, 1]) at lid apertures ((T,), 1 open, 0 shut); see the
    module doc. Non-decreasing, dark at <= 0, 1 at >= 1."""
    return _brightness(aperture, dark, 1.0, "lid aperture", "0 shut to 1 open")


def pupil_uv_radius(rho: npt.ArrayLike, pupil_mm: float, texture_pupil_mm: float = TEXTURE_PUPIL_MM) -> np.ndarray:
    """Texture UV radius ((k,) float64) to read for UV radii rho ((k,) from the centre (0.5, 0.5)) so that the iris
    texture drawn with texture_pupil_mm shows a pupil of pupil_mm (both diameters, mm); see the module doc."""
    lo, hi = PUPIL_RANGE_MM
    if not (np.isfinite(pupil_mm) and lo <= pupil_mm <= hi):
        raise MimeticError(f"pupil: the diameter must be between {lo:g} and {hi:g} mm, got {pupil_mm!r}")
    r = np.asarray(rho, np.float64)
    mm_per_uv = 2.0 * EYE_RADIUS * 1e3              # UV radius 0.5 is the eye's radius
    p, p0, limbus = pupil_mm / 2 / mm_per_uv, texture_pupil_mm / 2 / mm_per_uv, IRIS_DIAMETER / 2 * 1e3 / mm_per_uv
    # Three clamped linear pieces that add up to the piecewise map (how the shader nodes compute it too).
    inner = np.clip(r / p, 0.0, 1.0) * p0
    iris = np.clip((r - p) / (limbus - p), 0.0, 1.0) * (limbus - p0)
    outer = np.maximum(r - limbus, 0.0)
    return inner + iris + outer
