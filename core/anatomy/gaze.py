"""Gaze: the rotation that turns an eye toward a target point, clamped to the range of human eye movement (paper §4.1
"the viewing direction can be specified").

Frames: head frame, metres. An eye at rest looks along the head frame's -Y (core.anatomy.eyes.build_eyeball; eyes
are placed without rotation, core.anatomy.frames.eye_frame); +X is the subject's left, +Z up. A gaze direction is
two angles: yaw (rad, positive toward the subject's left, about +Z) and pitch (rad, positive up). The eye turns in a
Fick gimbal, first pitch about its own X, then yaw about the head's Z, which is the XYZ Euler
(-pitch, 0, yaw): no torsion about the line of sight. Listing's law would add a small false torsion at oblique
directions (under ~3° inside the clamped range); it is not modelled.

Limits (each eye about its own centre; defaults of GazeLimits):
- horizontal +-45°: the full oculomotor range is ~+-50-55° (Guitton & Volle 1987, "Gaze control in humans:
  eye-head coordination during orienting movements to targets within and beyond the oculomotor range",
  J Neurophysiol 58(3):427-459), but eccentric fixation beyond ~45° is held only briefly before the head turns;
- up 30°, down 45°: upgaze shrinks with age, from ~40° in children to ~16-30° past 65 (Chamberlain 1971,
  "Restriction in upward gaze with advancing age", Am J Ophthalmol 71(1):341-346); downgaze reaches ~45-50°.
Natural saccades are mostly under 15° (Bahill, Adler & Stark 1975, Invest Ophthalmol 14(6):468-469), so a target far
off axis is the head's job; clamping is what the eyes alone can do.

A target behind the eye (nothing of it in front of the eye's coronal plane) is reported and the eye holds the limit
on the target's side (straight ahead horizontally for a target exactly behind); a target within MIN_DISTANCE of the eye
centre has no direction: the eye looks straight ahead and the note says so.
"""

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError

# Closer than this (m) to the eye centre the direction to a target is meaningless (it would be inside the eyeball).
MIN_DISTANCE = 0.015


@dataclass(frozen=True)
class GazeLimits:
    """How far an eye turns from straight ahead, degrees (see the module doc for the sources)."""

    horizontal_deg: float = 45.0
    up_deg: float = 30.0
    down_deg: float = 45.0

    def __post_init__(self):
        for name in ("horizontal_deg", "up_deg", "down_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise MimeticError(f"gaze limits: {name} must be a finite number of degrees, got {v!r}")
            if not 0 <= v <= 89:
                raise MimeticError(f"gaze limits: {name} must be between 0 and 89 degrees, got {v}")


@dataclass
class Gaze:
    """Gaze angles of one eye over T samples: yaw, pitch (T,) float64 rad (clamped); clamped, behind, degenerate
    (T,) bool (the target was outside the limits / behind the eye / at the eye centre); note: "" or what happened."""

    yaw: np.ndarray
    pitch: np.ndarray
    clamped: np.ndarray
    behind: np.ndarray
    degenerate: np.ndarray
    note: str = ""

    def euler(self) -> np.ndarray:
        """(T, 3) float64 XYZ Euler angles (rad) of the eye's rotation: (-pitch, 0, yaw)."""
        return np.stack([-self.pitch, np.zeros_like(self.yaw), self.yaw], axis=1)

    def forward(self) -> np.ndarray:
        """(T, 3) float64 unit line of sight in the head frame."""
        return forward(self.yaw, self.pitch)


def forward(yaw: npt.ArrayLike, pitch: npt.ArrayLike) -> np.ndarray:
    """(T, 3) float64 unit line of sight for yaw, pitch ((T,) rad): the eye's -Y turned by Euler (-pitch, 0, yaw)."""
    y = np.atleast_1d(np.asarray(yaw, np.float64))
    p = np.atleast_1d(np.asarray(pitch, np.float64))
    return np.stack([np.cos(p) * np.sin(y), -np.cos(p) * np.cos(y), np.sin(p)], axis=1)


def euler_matrix(euler: npt.ArrayLike) -> np.ndarray:
    """(3, 3) float64 rotation of XYZ Euler angles (3,) rad, as Blender composes them: Rz @ Ry @ Rx."""
    x, y, z = (float(a) for a in np.asarray(euler, np.float64).reshape(3))
    cx, sx, cy, sy, cz, sz = np.cos(x), np.sin(x), np.cos(y), np.sin(y), np.cos(z), np.sin(z)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def gaze_at(centre: npt.ArrayLike, targets: npt.ArrayLike, limits: GazeLimits | None = None,
            offsets: npt.ArrayLike | None = None, name: str = "eye") -> Gaze:
    """The gaze of an eye at `centre` ((3,) m, head frame) toward `targets` ((3,) or (T, 3) m, head frame).

    offsets: optional (T, 2) float64 rad (yaw, pitch) added before clamping (saccades about the fixation point,
    core.speech.saccades). limits: GazeLimits (defaults when None). name: the eye, for the note.
    Returns a Gaze; never NaN: a target at the centre gives straight ahead (degenerate), one behind the eye the limit
    toward its side (behind), and the note says which samples and why.
    """
    limits = limits or GazeLimits()
    c = _finite(centre, "eye centre", name).reshape(-1)
    if c.shape != (3,):
        raise MimeticError(f"gaze: the centre of {name} must be a 3-vector, got shape {np.shape(centre)}")
    t = _finite(targets, "target", name)
    if t.ndim == 1:
        t = t[None]
    if t.ndim != 2 or t.shape[1] != 3:
        raise MimeticError(f"gaze: targets for {name} must be (3,) or (T, 3) metres, got shape {np.shape(targets)}")
    d = t - c
    dist = np.linalg.norm(d, axis=1)
    degenerate = dist < MIN_DISTANCE
    ahead = -d[:, 1]
    yaw = np.arctan2(d[:, 0], ahead)
    pitch = np.arctan2(d[:, 2], np.hypot(d[:, 0], ahead))
    behind = (ahead <= 0) & ~degenerate
    # Behind: turn as far as allowed toward the target's side, never through the back of the head.
    yaw[behind] = np.sign(d[behind, 0]) * (np.pi / 2)
    yaw[degenerate] = 0.0
    pitch[degenerate] = 0.0
    if offsets is not None:
        o = _finite(offsets, "saccade offsets", name)
        if o.shape != (len(t), 2):
            raise MimeticError(f"gaze: offsets for {name} must be ({len(t)}, 2) radians, got shape {o.shape}")
        yaw = yaw + o[:, 0]
        pitch = pitch + o[:, 1]
    h = np.deg2rad(limits.horizontal_deg)
    lo, hi = -np.deg2rad(limits.down_deg), np.deg2rad(limits.up_deg)
    cy, cp = np.clip(yaw, -h, h), np.clip(pitch, lo, hi)
    clamped = (cy != yaw) | (cp != pitch)
    notes = []
    if behind.any():
        k = int(np.argmax(behind))
        notes.append(f"the gaze target is behind {name} in {int(behind.sum())} of {len(t)} samples (first: "
                     f"{_mm(t[k])} mm, head frame): the eye holds its limit toward the target's side")
    if degenerate.any():
        notes.append(f"the gaze target is within {MIN_DISTANCE * 1e3:.0f} mm of the centre of {name} in "
                     f"{int(degenerate.sum())} of {len(t)} samples (is it inside the head?): the eye looks straight "
                     f"ahead there")
    elif (clamped & ~behind).any():
        notes.append(f"the gaze target is beyond the eye's range (+-{limits.horizontal_deg:g}° horizontal, "
                     f"+{limits.up_deg:g}°/-{limits.down_deg:g}° vertical) in {int((clamped & ~behind).sum())} of "
                     f"{len(t)} samples: {name} stops at the limit")
    return Gaze(cy, cp, clamped, behind, degenerate, "; ".join(notes))


def _finite(value, what, name):
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MimeticError(f"gaze: the {what} of {name} must be numbers ({exc})") from exc
    if not np.all(np.isfinite(a)):
        raise MimeticError(f"gaze: the {what} of {name} is not finite (NaN or infinite)")
    return a


def _mm(p):
    return "(" + ", ".join(f"{1e3 * float(x):.0f}" for x in p) + ")"
