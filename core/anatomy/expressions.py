"""Named poses of the lower face: muscle parameters and jaw for an expression or a phoneme held in isolation (the
paper's "target" of each muscle for a phoneme, §5.2), for the demo's pose sheet and as starting targets for speech.

Parameter names are those of the default muscle set (core/data/muscles.toml, MuscleSet.parameter_names): '<muscle>'
is a contraction in [0, 1], '<sphincter>.protrusion' in [-1, 1] (negative tucks the lip in); the engine's lip contacts
(core.sim.engine.CONTACT_KEYS: lip_seal, lip_round, lip_teeth) in [0, 1] go with them. Jaw rotation is radians of
opening about the TMJ axis, translation metres forward.
"""

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Expression:
    """name: identifier (CLI, files); label: what a person reads; muscles: parameter name -> value."""

    name: str
    label: str
    muscles: dict = field(default_factory=dict)
    jaw_rotation: float = 0.0
    jaw_translation: float = 0.0
    note: str = ""


def _both(name, value):
    return {f"{name}_L": value, f"{name}_R": value}


EXPRESSIONS = (
    Expression("neutral", "neutral", note="every muscle relaxed, jaw closed: the rest"),
    Expression("smile", "smile", {**_both("zygomaticus_major", 0.9), **_both("levator_labii_superioris", 0.25),
                                  **_both("buccinator", 0.2)},
               jaw_rotation=math.radians(2.0),
               note="zygomatici pull the lip corners up and back; a little levator and buccinator"),
    # Paper §5.1: "during the articulation of an /f/, the upper lip is protruded much more than the lower lip"; the
    # lower lip rises to the upper teeth (contraction draws it in toward the axis).
    # (Protrusions are shares of the sphincters' max_protrusion, 18 mm forward since issue 14; these were 0.85 and 0.1
    # of 9.)
    Expression("f", "/f/", {"orbicularis_oris_upper.protrusion": 0.425, "orbicularis_oris_lower.protrusion": 0.05,
                            "lip_teeth": 1.0,
                            "orbicularis_oris_lower": 0.35, **_both("levator_labii_superioris", 0.3)},
               jaw_rotation=math.radians(4.0),
               note="upper lip protruded much more than the lower (paper §5.1), lower lip drawn up onto the upper "
                    "incisors, slight jaw"),
    Expression("i", "/i/", {**_both("buccinator", 0.8), **_both("zygomaticus_major", 0.45)},
               jaw_rotation=math.radians(5.0),
               note="lips spread: buccinators and zygomatici, slight jaw"),
    Expression("u", "/u/", {"orbicularis_oris_upper": 0.8, "orbicularis_oris_lower": 0.8,
                            "orbicularis_oris_upper.protrusion": 0.9, "orbicularis_oris_lower.protrusion": 0.9,
                            "lip_round": 1.0},
               jaw_rotation=math.radians(4.0),
               note="lips rounded (both orbicularis contracted, the sides pressed together) and protruded"),
    Expression("jaw_open", "jaw open", {**_both("depressor_labii_inferioris", 0.3)},
               jaw_rotation=math.radians(20.0),
               note="jaw opened 20 degrees, the lower lip drawn down a little"),
)


def by_name() -> dict[str, Expression]:
    return {e.name: e for e in EXPRESSIONS}
