"""The articulated tongue (paper §4.1, after JALI's tongue: Edwards et al. 2016): a few speech parameters, each a
smooth displacement field on the tongue mesh, blended linearly (as Blender blends shape keys) and carried by the
mandible's transform like the rigid tongue of the paper.

Everything is in the tongue's own rest frame, the reference skull frame with the jaw closed (metres, +Z up, -Y
forward, +X the subject's left; core.anatomy.reference); the mandible's rotation (core.anatomy.jaw) is applied after.

The parameters, each in [0, 1] (full value = the shape key at 1):

    tongue_tip_raise     the blade curls up and forward: at 1, with the jaw at an alveolar stop's 0.04 rad, the tip
                         touches the alveolar ridge behind the upper incisors (/t d n l/)
    tongue_tip_forward   the blade slides forward between the incisors and thins: at 1, with the jaw at 0.05 rad, the
                         tip lies between the upper and lower incisal edges (/th dh/)
    tongue_dorsum_raise  the back of the body rises toward the palate and narrows (/k g ng/)
    tongue_body_lower    the body drops onto the floor of the mouth, the blade most (open vowels)

and two jaw compensations (JAW_COMPENSATION; values in radians, 0 up to the jaw's range): the raise fields are shaped
for the jaw of their own phone (/t/ 0.04 rad, /k/ 0.06), so between open vowels, with the jaw opened farther, the
raised tip or dorsum rode down with it and stopped short of the palate (1-3 mm in running speech). A compensation
counter-rotates what its raise lifts about the TMJ axis: per radian −a × (x − o) for the raised shape x, weighted by
how far the raise moves each vertex (1 where it moves half its most or more, smoothly to 0 where it does not); its
value, the raise times the jaw's opening past the phone's (core.speech.performance.tongue_jaw_compensation), brings
the part back to where the raise put it. Linearised: at 0.1 rad the rotation's error is ~r·θ²/2 ≈ 0.3 mm. The rig
needs the TMJ for them (TongueRig's tmj_origin, tmj_axis).

The fields (why they keep the volume and do not fold):

* tip_raise and tip_forward are a beam map. The tongue's midline c0(y) = (y, z_c(y)) (its mid height along its
  length, from the mesh) is re-integrated from a fixed anchor behind the blade toward the tip with its tangent turned
  by Δφ(y) and stretched by λ(y); every vertex keeps its lateral offset x and its height d above the midline, turned
  with the midline and scaled by 1/λ (tip_forward: λ^-0.85 in height and λ^-0.15 across). Length times section area is
  kept, so the map's Jacobian determinant is 1 up to
  the bending term d·Δφ'(y) (|d·Δφ'| < 0.3 here: the blade's radius of curvature stays above three times its
  half-thickness, so the map does not fold), which cancels to first order about the midline.
* dorsum_raise stretches each cross-section upward from its underside z_b(y) by 1 + k·g(y) and narrows it by the same
  factor: the Jacobian is triangular with diagonal (1/(1+kg), 1, 1+kg), determinant exactly 1.
* body_lower is a vertical shear z -> z - h(y): determinant exactly 1.

A phone's tongue targets and the coarticulated curves between them are convex combinations (core.speech.coarticulation
takes dominance-weighted means), so the blends that occur in speech lie between the phones' targets; the tests check
the targets and the half-way blends of every pair of them.

Profiles (z_c, z_b, the tip's y) are measured from the mesh itself (1 mm bins along y, smoothed), so the fields work on
any tongue built along y (core.anatomy.tongue.build_tongue, or a copy of it placed by a head's affine in the skull
frame). The constants below were tuned on the generic head's teeth and palate (tests/core/test_tongue_shapes.py
measures the results: tip to ridge, tip between the incisal edges, dorsum to palate, no tooth penetrated).
"""

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError

PARAMETERS = ("tongue_tip_raise", "tongue_tip_forward", "tongue_dorsum_raise", "tongue_body_lower")
# The jaw compensations (module docstring): name -> the raise whose lifted part it counter-rotates.
JAW_COMPENSATION = {"tongue_tip_jaw": "tongue_tip_raise", "tongue_dorsum_jaw": "tongue_dorsum_raise"}
# Every shape the rig makes (one shape key each in a bake).
SHAPES = PARAMETERS + tuple(JAW_COMPENSATION)
# A compensation's value is radians of counter-rotation, at most the jaw's opening range (core.anatomy.jaw).
COMPENSATION_MAX = 0.6

# tip_raise: the blade in front of ANCHOR (m behind the tip) bends; the turn grows smoothly from 0 at the anchor to
# TIP_RAISE_TURN (rad) at TIP_RAISE_SPAN in front of it and stays there to the tip; the same zone stretches by up to
# TIP_RAISE_STRETCH (the genioglossus' anterior fibres push the blade forward as it rises).
ANCHOR = 0.036
TIP_RAISE_TURN = 0.55
TIP_RAISE_SPAN = 0.018
TIP_RAISE_STRETCH = 0.30
# tip_forward: the blade stretches by up to TIP_FORWARD_STRETCH (thinning by as much) and turns up TIP_FORWARD_TURN.
TIP_FORWARD_STRETCH = 0.60
TIP_FORWARD_TURN = 0.44
TIP_FORWARD_NARROW = 0.15   # share of the thinning taken across (the protruded blade narrows and points)
# dorsum_raise: a Gaussian bump along y centred DORSUM_AT (m behind the tip), DORSUM_WIDTH wide (sigma), stretching
# the sections by up to 1 + DORSUM_STRETCH.
DORSUM_AT = 0.027
DORSUM_WIDTH = 0.010
DORSUM_STRETCH = 0.75
# body_lower: the body drops by up to BODY_DROP (m), a Gaussian along y centred BODY_AT behind the tip, BODY_WIDTH
# (sigma) wide: the dorsum flattens onto the floor of the mouth while the tip stays behind the lower incisors.
BODY_DROP = 0.004
BODY_AT = 0.026
BODY_WIDTH = 0.010


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class TongueRig:
    """The tongue's shape fields for one tongue mesh.

    rest: (n, 3) float64, metres, the tongue at rest in the skull frame. tmj_origin, tmj_axis: (3,) skull frame, the
    jaw's hinge (core.anatomy.head.Head): needed for the jaw compensations only. Raises MimeticError for a mesh too
    small to carry a rig (fewer than 8 vertices or less than 2 cm long)."""

    def __init__(self, rest: npt.ArrayLike, tmj_origin: npt.ArrayLike | None = None,
                 tmj_axis: npt.ArrayLike | None = None) -> None:
        v = np.asarray(rest, np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 8 or not np.all(np.isfinite(v)):
            raise MimeticError(f"tongue: need (n >= 8, 3) finite vertices, got shape {v.shape}")
        self.rest = v
        y = v[:, 1]
        self.tip_y, self.back_y = float(y.min()), float(y.max())
        if self.back_y - self.tip_y < 0.02:
            raise MimeticError(f"tongue: {1e3 * (self.back_y - self.tip_y):.1f} mm long, too short for the "
                               f"speech shapes (they need 20 mm or more along y)")
        # Profiles on a 1 mm grid: mid height and underside of each section, smoothed (sigma 2 mm).
        step = 0.001
        grid = np.arange(self.tip_y, self.back_y + step, step)
        k = np.clip(np.round((y - self.tip_y) / step).astype(int), 0, len(grid) - 1)
        top = np.full(len(grid), -np.inf)
        bottom = np.full(len(grid), np.inf)
        np.maximum.at(top, k, v[:, 2])
        np.minimum.at(bottom, k, v[:, 2])
        have = np.isfinite(top)
        top = np.interp(grid, grid[have], top[have])
        bottom = np.interp(grid, grid[have], bottom[have])
        g = np.exp(-0.5 * (np.arange(-6, 7) / 2.0) ** 2)
        g /= g.sum()
        self.grid = grid
        self.mid = np.convolve(np.pad(0.5 * (top + bottom), 6, mode="edge"), g, mode="valid")
        self.bottom = np.convolve(np.pad(bottom, 6, mode="edge"), g, mode="valid")
        self._fields = {name: self._field(name) for name in PARAMETERS}
        if tmj_origin is not None and tmj_axis is not None:
            axis = np.asarray(tmj_axis, np.float64)
            axis = axis / np.linalg.norm(axis)
            origin = np.asarray(tmj_origin, np.float64)
            for name, raise_ in JAW_COMPENSATION.items():
                d = self._fields[raise_]
                # Full where the raise moves a vertex at least half its most, fading to 0 where it does not move.
                lifted = np.linalg.norm(d, axis=1)
                w = _smoothstep(np.minimum(lifted / max(0.5 * float(lifted.max()), 1e-12), 1.0))
                self._fields[name] = -np.cross(axis, v + d - origin) * w[:, None]

    # --- the fields -----------------------------------------------------------------------------------------------

    def _beam(self, turn, stretch, narrow=0.0):
        """(n, 3) positions of the beam map with turn Δφ(y) (rad) and stretch λ(y) - 1 (callables of y, m); the
        sections shrink by λ^-narrow across and λ^-(1 - narrow) in height, so their area times λ is kept."""
        v = self.rest
        anchor_y = self.tip_y + ANCHOR
        # The midline re-integrated on a fine grid from the anchor forward (toward -y); behind it nothing moves.
        ys = np.linspace(anchor_y, self.tip_y - 0.002, 801)
        zc = np.interp(ys, self.grid, self.mid)
        dz = np.gradient(zc, ys)
        phi, lam = turn(ys), 1.0 + stretch(ys)
        # Rest tangent toward the tip: (-1, -dz/dy) per unit of -y; turned by phi (up is +z, forward is -y).
        ty, tz = -np.ones_like(ys), -dz
        ry = ty * np.cos(phi) + tz * np.sin(phi)
        rz = -ty * np.sin(phi) + tz * np.cos(phi)
        du = np.abs(np.diff(ys))
        w_y = 0.5 * (lam[1:] * ry[1:] + lam[:-1] * ry[:-1]) * du
        w_z = 0.5 * (lam[1:] * rz[1:] + lam[:-1] * rz[:-1]) * du
        cy = anchor_y + np.concatenate([[0.0], np.cumsum(w_y)])
        cz = zc[0] + np.concatenate([[0.0], np.cumsum(w_z)])
        front = v[:, 1] < anchor_y
        out = v.copy()
        yv = v[front, 1]
        # ys decreases: interpolate on the reversed grid.
        at = lambda a: np.interp(yv, ys[::-1], a[::-1])           # noqa: E731
        d = v[front, 2] - np.interp(yv, self.grid, self.mid)
        p, la = turn(yv), 1.0 + stretch(yv)
        # The vertical offset turned with the midline (up (0, 1) in (y, z) leans back, toward +y, by phi) and thinned.
        thin = la ** -(1.0 - narrow)
        out[front, 0] = v[front, 0] * la ** -narrow
        out[front, 1] = at(cy) + np.sin(p) * d * thin
        out[front, 2] = at(cz) + np.cos(p) * d * thin
        return out

    def _field(self, name):
        """(n, 3) float64 metres: the displacement of parameter `name` at full value."""
        v = self.rest
        ahead = lambda y: (self.tip_y + ANCHOR - y)                 # noqa: E731  m in front of the anchor
        if name == "tongue_tip_raise":
            ramp = lambda y: _smoothstep(ahead(y) / TIP_RAISE_SPAN)  # noqa: E731
            out = self._beam(lambda y: TIP_RAISE_TURN * ramp(y), lambda y: TIP_RAISE_STRETCH * ramp(y))
        elif name == "tongue_tip_forward":
            ramp = lambda y: _smoothstep(ahead(y) / ANCHOR)          # noqa: E731
            out = self._beam(lambda y: TIP_FORWARD_TURN * ramp(y), lambda y: TIP_FORWARD_STRETCH * ramp(y),
                             TIP_FORWARD_NARROW)
        elif name == "tongue_dorsum_raise":
            g = DORSUM_STRETCH * np.exp(-0.5 * ((v[:, 1] - self.tip_y - DORSUM_AT) / DORSUM_WIDTH) ** 2)
            zb = np.interp(v[:, 1], self.grid, self.bottom)
            out = v.copy()
            out[:, 2] = zb + (v[:, 2] - zb) * (1.0 + g)
            out[:, 0] = v[:, 0] / (1.0 + g)
        elif name == "tongue_body_lower":
            out = v.copy()
            out[:, 2] -= BODY_DROP * np.exp(-0.5 * ((v[:, 1] - self.tip_y - BODY_AT) / BODY_WIDTH) ** 2)
        else:
            raise MimeticError(f"unknown tongue parameter '{name}' (known: {', '.join(PARAMETERS)})")
        return out - v

    # --- use ------------------------------------------------------------------------------------------------------

    def displacement(self, name: str) -> np.ndarray:
        """(n, 3) float64 metres, skull frame: parameter `name` at full value (its shape key minus the rest); for a
        jaw compensation, per radian."""
        return self._field_of(name).copy()

    def _field_of(self, name):
        if name not in self._fields:
            if name in JAW_COMPENSATION:
                raise MimeticError(f"tongue: '{name}' needs the rig built with the jaw's hinge (tmj_origin, tmj_axis)")
            raise MimeticError(f"unknown tongue parameter '{name}' (known: {', '.join(SHAPES)})")
        return self._fields[name]

    def shape(self, values: Mapping[str, float]) -> np.ndarray:
        """(n, 3) float64 metres, skull frame: the rest plus each parameter's displacement times its value (the linear
        blend Blender's shape keys give). values: name -> value in [0, 1] (a jaw compensation: radians in [0,
        COMPENSATION_MAX]); missing names are 0."""
        out = self.rest.copy()
        for name, value in values.items():
            field = self._field_of(name)
            value = float(value)
            top = COMPENSATION_MAX if name in JAW_COMPENSATION else 1.0
            if not (np.isfinite(value) and -1e-9 <= value <= top + 1e-9):
                raise MimeticError(f"tongue parameter '{name}' = {value:g} is outside [0, {top:g}]")
            out += min(max(value, 0.0), top) * field
        return out

    def tip_index(self) -> int:
        """The rest vertex foremost along -y (the apex)."""
        return int(np.argmin(self.rest[:, 1]))
