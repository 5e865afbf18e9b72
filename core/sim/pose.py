"""A head posed by the engine's static solve (paper §5.3: the skin's equilibrium for fixed parameters), with the
muscle drive following the jaw. Used by Blender's pose sliders (addon.pose) and by anything that poses a head
without Blender."""

from typing import TYPE_CHECKING, cast

import numpy as np

from ..anatomy.jaw import jaw_pose
from ..errors import MimeticError

if TYPE_CHECKING:
    from ..anatomy.head import Head
    from .engine import Engine
    from .muscle_drive import MuscleDrive


class JawDrive:
    """The muscle drive as the engine calls it, following the jaw.

    The engine asks its drive for `targets(muscles)`; core.sim.muscle_drive's drive also takes the mandible's
    transform, so that the muscles on the mandible (and the jaw-weighted skin they pull) are posed where the open jaw
    put them rather than where the closed one had them. The pose sets `mandible` before each solve; a mandible the
    caller passes itself wins."""

    def __init__(self, drive: "MuscleDrive") -> None:
        self.drive = drive
        self.node_index = drive.node_index
        self.mandible: np.ndarray | None = None

    def targets(self, muscles: dict[str, float],
                mandible: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        return self.drive.targets(muscles, mandible=self.mandible if mandible is None else mandible)


def solve(engine: "Engine", head: "Head", params: dict[str, float], jaw_rotation: float,
          jaw_translation: float) -> np.ndarray:
    """(n, 3) float64 posed skin positions, head frame: the engine's static solve (paper §5.3, the equilibrium)."""
    # The engine of a pose runs on a JawDrive (addon.pose builds it so). The mandible is the pose's only for this
    # solve: the same engine bakes speech afterwards, whose rest frames ask the drive without one (a stale open jaw
    # left there moved the mandible's muscles in every later rest frame and muscles-mode key).
    drive = cast("JawDrive", engine.drive)
    drive.mandible = mandible_transform(head, jaw_rotation, jaw_translation)
    try:
        x = engine.static_solve(params, jaw_rotation=jaw_rotation, jaw_translation=jaw_translation)
    finally:
        drive.mandible = None
    if not np.isfinite(x).all():
        raise MimeticError("the static solve returned non-finite positions")
    return x


def mandible_transform(head: "Head", rotation: float, translation: float) -> np.ndarray | None:
    """(4, 4) head-frame transform of the mandible at this pose (core.anatomy.jaw), None at rest."""
    if rotation == 0.0 and translation == 0.0:
        return None
    return jaw_pose(head, rotation, translation).head["mandible"]



def demo_pose_damage(head: "Head", engine: "Engine | None" = None) -> dict[str, dict[str, int | float]]:
    """How the six demo poses (core.anatomy.expressions, the neutral rest left out) treat the skin's triangles:
    per pose, core.geometry.mesh_quality.deformation_damage (inverted and collapsed triangles against rest) plus
    seconds. The check of a fitted head (issue 12: no inverted triangle, none of the sound ones collapsed).
    engine: optional, built on a JawDrive of the head's muscle drive when absent."""
    import time

    from ..anatomy.expressions import EXPRESSIONS
    from ..geometry.mesh_quality import deformation_damage
    from .engine import Engine
    from .muscle_drive import build_drive

    if engine is None:
        engine = Engine(head, JawDrive(build_drive(head)))
    out: dict[str, dict[str, int | float]] = {}
    for ex in EXPRESSIONS:
        if not ex.muscles and ex.jaw_rotation == 0.0 and ex.jaw_translation == 0.0:
            continue
        t = time.perf_counter()
        x = solve(engine, head, dict(ex.muscles), ex.jaw_rotation, ex.jaw_translation)
        out[ex.name] = {**deformation_damage(head.skin.vertices, x, head.skin.faces),
                        "seconds": time.perf_counter() - t}
    return out
