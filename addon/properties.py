"""What Mimetic stores on Blender data: `Object.mimetic` on every object of a head.

Every object of a head carries its `role`; the skin (the head's root object) also carries the head itself: the
skull-to-head affine, the TMJ axis, the eyes and the landmarks (paper §4.3: the components live in the reference skull
frame and one affine places them). The jaw weights are the skin's vertex group `mimetic_jaw` (JAW_GROUP), where
weight painting can edit them.

Blender stores float properties as float32: the affine, TMJ, eye centres, barycentric weights and bone landmarks
come back from a file to float32 precision (relative 6e-8), which is far below anything the face engine resolves.
"""

import bpy
from bpy.props import (CollectionProperty, EnumProperty, FloatVectorProperty, IntProperty, PointerProperty,
                       StringProperty)

JAW_GROUP = "mimetic_jaw"

# (identifier, label, description); the identifiers are written to files: never rename them.
ROLE_ITEMS = (
    ("NONE", "None", "Not part of a Mimetic head"),
    ("SKIN", "Skin", "The head's skin, root of the head; carries the head data"),
    ("CRANIUM", "Cranium", "The skull without the mandible"),
    ("MANDIBLE", "Mandible", "The lower jaw; rotates about its local X axis (the TMJ axis)"),
    ("EYE_L", "Left Eye", "The subject's left eyeball"),
    ("EYE_R", "Right Eye", "The subject's right eyeball"),
    ("TEETH_UPPER", "Upper Teeth", "Upper teeth, fixed to the cranium"),
    ("TEETH_LOWER", "Lower Teeth", "Lower teeth, carried by the mandible"),
    ("TONGUE", "Tongue", "The tongue, carried by the mandible"),
)
# The roles a head may have besides its skin (ENUM_FLAG items need distinct power-of-two numbers).
PART_ITEMS = tuple((ident, label, desc, 1 << i) for i, (ident, label, desc) in enumerate(ROLE_ITEMS[2:]))

EYE_COLOUR_ITEMS = (
    ("blue", "Blue", "Blue iris"),
    ("green", "Green", "Green iris"),
    ("brown", "Brown", "Brown iris"),
)


class MIMETIC_PG_landmark(bpy.types.PropertyGroup):
    """A point bound to the skin: `name` (the group's own), the skin face and barycentric weights on it."""

    face: IntProperty(name="Face", description="Index of the skin triangle the landmark lies on", min=0)
    bary: FloatVectorProperty(name="Barycentric", description="Weights of the triangle's three corners", size=3)


class MIMETIC_PG_point(bpy.types.PropertyGroup):
    """A named point in the reference skull frame (bone landmarks, eye centres): `name` and `co` (metres)."""

    co: FloatVectorProperty(name="Location", description="Skull frame, metres", size=3, subtype='TRANSLATION',
                            unit='LENGTH')


class MIMETIC_PG_object(bpy.types.PropertyGroup):
    """Mimetic's data on an object. Only `role` matters on parts; the head fields are used on the skin."""

    role: EnumProperty(name="Role", description="What this object is in a Mimetic head", items=ROLE_ITEMS,
                       default="NONE")
    head_name: StringProperty(name="Head", description="Name of the head (the objects are named after it)")
    parts: EnumProperty(name="Parts", description="The parts this head was written with (a missing one is an error)",
                        items=PART_ITEMS, options={'ENUM_FLAG'}, default=set())
    skull_to_head: FloatVectorProperty(name="Skull to Head", size=16,
                                       description="Row-major 4x4 affine from the reference skull frame to the head "
                                                   "frame (the skin's local frame)")
    tmj_origin: FloatVectorProperty(name="TMJ Origin", description="Jaw axis origin, skull frame, metres", size=3,
                                    subtype='TRANSLATION', unit='LENGTH')
    tmj_axis: FloatVectorProperty(name="TMJ Axis", description="Jaw axis direction (unit, toward +X), skull frame",
                                  size=3, subtype='DIRECTION', default=(1.0, 0.0, 0.0))
    eye_colour: EnumProperty(name="Eye Colour", items=EYE_COLOUR_ITEMS, default="brown")
    eye_centers: CollectionProperty(name="Eye Centres", type=MIMETIC_PG_point,
                                    description="Eyeball centres by side (L, R), skull frame")
    landmarks: CollectionProperty(name="Landmarks", type=MIMETIC_PG_landmark)
    bone_landmarks: CollectionProperty(name="Bone Landmarks", type=MIMETIC_PG_point)


# Dependencies first: a PropertyGroup must be registered before a property that points at it.
CLASSES = (MIMETIC_PG_landmark, MIMETIC_PG_point, MIMETIC_PG_object)


def register_properties():
    bpy.types.Object.mimetic = PointerProperty(type=MIMETIC_PG_object, name="Mimetic")


def unregister_properties():
    del bpy.types.Object.mimetic
