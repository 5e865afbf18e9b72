"""Where the tongue reaches on a speaking head: the blade to the palate at /t d n l/ (the alveolar ridge) and the dorsum
to the palate at /k g ng/ (issue 14 item 2), taken as tests/core/test_tongue_shapes.py takes them for held phones.

The tongue is kinematic (core.anatomy.tongue_shapes: the rest plus each curve's field times its value, in the skull
frame), carried by the jaw (a rotation about the TMJ axis, core.anatomy.jaw); the palate is the cranium part's surface.
Both are put in the head frame (the skull affine) before the distance is taken, in metres.
"""

from typing import TYPE_CHECKING, Mapping

import numpy as np

from ..errors import MimeticError

if TYPE_CHECKING:
    from ..anatomy.head import Head

# The blade: the tongue's rest vertices within this distance behind the tip (m); the dorsum: those farther back.
BLADE = 0.008
DORSUM_FROM = 0.015


class TongueReach:
    """The measures for one head (built once: the rig, the palate's BVH in the head frame). Raises MimeticError when
    the head has no tongue or no cranium."""

    def __init__(self, head: "Head") -> None:
        from ..anatomy.tongue_shapes import TongueRig
        from ..geometry.proximity import build_bvh

        tongue, cranium = head.parts.get("tongue"), head.parts.get("cranium")
        if tongue is None or cranium is None:
            raise MimeticError(f"head '{head.name}': no {'tongue' if tongue is None else 'cranium'} to measure the "
                               f"tongue's reach against")
        self.head = head
        self.rig = TongueRig(tongue.vertices, head.tmj_origin, head.tmj_axis)
        y = self.rig.rest[:, 1]
        self.blade = y < self.rig.tip_y + BLADE
        self.dorsum = y > self.rig.tip_y + DORSUM_FROM
        self.palate_v = np.asarray(head.to_head(cranium.vertices), np.float64)
        self.palate_f = np.asarray(cranium.faces, np.int64)
        self.bvh = build_bvh(self.palate_v, self.palate_f)

    def tongue(self, values: Mapping[str, float], jaw_rotation: float) -> np.ndarray:
        """(n, 3) float64 metres, head frame: the tongue shaped by values (core.anatomy.tongue_shapes.SHAPES name ->
        value, the jaw compensations included) on the jaw opened by jaw_rotation (rad)."""
        from ..anatomy.jaw import rotation_matrix

        head = self.head
        R = rotation_matrix(head.tmj_axis, float(jaw_rotation))
        o = np.asarray(head.tmj_origin, np.float64)
        return np.asarray(head.to_head((self.rig.shape(values) - o) @ R.T + o), np.float64)

    def _to_palate(self, values, jaw_rotation, part):
        from ..geometry.proximity import closest_points

        _, d, _ = closest_points(self.palate_v, self.palate_f, self.tongue(values, jaw_rotation)[part], bvh=self.bvh)
        return float(d.min())

    def blade_to_palate(self, values: Mapping[str, float], jaw_rotation: float) -> float:
        """The least distance from the blade (the front BLADE of the tongue) to the palate, metres."""
        return self._to_palate(values, jaw_rotation, self.blade)

    def dorsum_to_palate(self, values: Mapping[str, float], jaw_rotation: float) -> float:
        """The least distance from the dorsum (the tongue from DORSUM_FROM behind the tip back) to the palate,
        metres."""
        return self._to_palate(values, jaw_rotation, self.dorsum)
