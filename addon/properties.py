"""What Mimetic stores on Blender data: `Object.mimetic` on every object of a head.

Every object of a head carries its `role`; the skin (the head's root object) also carries the head itself: the
skull-to-head affine, the TMJ axis, the eyes and the landmarks (paper §4.3: the components live in the reference skull
frame and one affine places them). The jaw weights are the skin's vertex group `mimetic_jaw` (JAW_GROUP), where
weight painting can edit them.

Muscles (paper §4.2, §5.1) are curve objects under the skin, one per muscle, its fibres the splines; the muscle's
parameters and its pose (contraction, protrusion) are `Object.mimetic.muscle` on that curve. The head's pose of the
jaw and the muscle connections are on the skin. Changing a pose property poses the head (addon.pose) unless the
skin's `auto_pose` is off.

Blender stores float properties as float32: the affine, TMJ, eye centres, barycentric weights and bone landmarks
come back from a file to float32 precision (relative 6e-8), which is far below anything the face engine resolves.
"""

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..core.anatomy import jaw
from . import updates
from .names import EYE_COLOUR_ITEMS, JAW_GROUP, REST_ATTRIBUTE  # noqa: F401 (re-exported for the panels)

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



class MIMETIC_PG_landmark(bpy.types.PropertyGroup):
    """A point bound to the skin: `name` (the group's own), the skin face and barycentric weights on it."""

    face: IntProperty(name="Face", description="Index of the skin triangle the landmark lies on", min=0)
    bary: FloatVectorProperty(name="Barycentric", description="Weights of the triangle's three corners", size=3)


class MIMETIC_PG_point(bpy.types.PropertyGroup):
    """A named point in the reference skull frame (bone landmarks, eye centres): `name` and `co` (metres)."""

    co: FloatVectorProperty(name="Location", description="Skull frame, metres", size=3, subtype='TRANSLATION',
                            unit='LENGTH')


# Identifiers are core's own strings (core.anatomy.muscles.KINDS, BONES) and are written to files: never rename them.
MUSCLE_KIND_ITEMS = (
    ("linear", "Linear", "Contracts toward its origin on the bone (its first control point)"),
    ("sphincter", "Sphincter", "Contracts toward a central axis and protrudes along it (the lips)"),
)
BONE_ITEMS = (
    ("cranium", "Cranium", "The skull without the mandible"),
    ("mandible", "Mandible", "The lower jaw"),
)
FOLLOWS_ITEMS = (
    ("none", "Skull", "The muscle stays with the skull"),
    ("mandible", "Mandible", "The muscle rides on the jaw (the lower lip, muscles from the mandible)"),
)
# Jaw limits of the pose sliders: the engine's (core.anatomy.jaw), radians of opening and metres forward.
JAW_ROTATION_RANGE = jaw.ROTATION_RANGE
JAW_TRANSLATION_RANGE = jaw.TRANSLATION_RANGE


class MIMETIC_PG_muscle(bpy.types.PropertyGroup):
    """A muscle on its curve object (`name` is the muscle's name in the set; object names may carry .001). The
    fibres are the curve's splines, control points in the head frame (the skin's local frame), metres. Changing a
    parameter refreshes the muscle's ellipsoids and, on a posed head, poses it again."""

    order: IntProperty(name="Order", description="Position of the muscle in its set (panels list muscles by it)",
                       min=0)
    kind: EnumProperty(name="Type", items=MUSCLE_KIND_ITEMS, default="linear", update=updates.kind_changed)
    width: FloatProperty(name="Width", description="Semi-axis of the fibre ellipsoids across the fibre, in the "
                                                   "skin's plane", default=0.005, min=1e-4, soft_max=0.02,
                         subtype='DISTANCE', unit='LENGTH', precision=4, update=updates.muscle_changed)
    thickness: FloatProperty(name="Thickness", description="Semi-axis of the fibre ellipsoids along the skin normal",
                             default=0.002, min=1e-4, soft_max=0.01, subtype='DISTANCE', unit='LENGTH', precision=4,
                             update=updates.muscle_changed)
    depth: FloatProperty(name="Depth", description="How far beneath the skin the fibres lie (Build Muscles puts "
                                                   "them there)", default=0.004, min=1e-4, soft_max=0.02,
                         subtype='DISTANCE', unit='LENGTH', precision=4, update=updates.muscle_changed)
    max_contraction: FloatProperty(name="Max Contraction",
                                   description="Share of its length a linear fibre loses at full contraction; share "
                                               "of the distance to the axis a sphincter loses",
                                   default=0.3, min=0.01, max=0.95, subtype='FACTOR', update=updates.muscle_changed)
    origin_bone: EnumProperty(name="Origin Bone", description="Bone a linear muscle's first control point sits on",
                              items=BONE_ITEMS, default="cranium", update=updates.muscle_changed)
    follows: EnumProperty(name="Follows", items=FOLLOWS_ITEMS, default="none", update=updates.muscle_changed)
    axis_origin: FloatVectorProperty(name="Axis Origin", description="A point of the sphincter's central axis, head "
                                                                     "frame", size=3, subtype='TRANSLATION',
                                     unit='LENGTH', update=updates.muscle_changed)
    axis_direction: FloatVectorProperty(name="Axis Direction", description="Direction of the central axis, toward the "
                                                                           "front (protrusion moves along it)",
                                        size=3, subtype='DIRECTION', default=(0.0, -1.0, 0.0),
                                        update=updates.muscle_changed)
    max_protrusion: FloatProperty(name="Max Protrusion", description="Travel along the axis at protrusion 1 (inner "
                                                                     "fibre)", default=0.009, min=1e-4, soft_max=0.03,
                                  subtype='DISTANCE', unit='LENGTH', precision=4, update=updates.muscle_changed)
    protrusion_gradient: FloatVectorProperty(name="Protrusion Gradient", size=2, default=(1.0, 0.15), min=0.0,
                                             max=1.0, update=updates.muscle_changed,
                                             description="Share of the protrusion the inner and the outer fibre "
                                                         "take (linear between; paper §5.1)")
    contraction: FloatProperty(name="Contraction", description="Pose: 0 relaxed, 1 fully contracted", default=0.0,
                               min=0.0, max=1.0, subtype='FACTOR', update=updates.pose_changed)
    protrusion: FloatProperty(name="Protrusion", description="Pose (sphincters): 1 pushes the lip forward along the "
                                                             "axis, -1 tucks it in", default=0.0, min=-1.0, max=1.0,
                              update=updates.pose_changed)


class MIMETIC_PG_connection(bpy.types.PropertyGroup):
    """Two joined control points, each written muscle:fibre:point (paper §5.1, constraint resolution)."""

    a: StringProperty(name="A", description="muscle:fibre:point")
    b: StringProperty(name="B", description="muscle:fibre:point")
    merge: BoolProperty(name="Merge", description="The two points take the weighted average of their positions")
    stiffness: FloatProperty(name="Stiffness", default=1.0, min=1e-6)


SPEECH_MODE_ITEMS = (
    ("exact", "Exact", "One shape key per frame: every frame reproduced"),
    ("compressed", "Compressed", "K shape keys from an SVD of the frames, and their weights"),
    ("muscles", "Muscles", "One shape key per articulator parameter at full value, weights from the curves"),
)
SPEECH_SOURCE_ITEMS = (
    ("FILE", "Phone File", "Timed phones from a file (TIMIT .phn, TextGrid, MBROLA .pho, HTK .lab, CSV, JSON)"),
    ("TEXT", "Text", "Text spoken by espeak-ng (which also makes the audio)"),
    ("AUDIO", "Audio", "A recording (WAV): its transcript aligned to it, or without one its phones recognised "
                       "(PocketSphinx, US English)"),
)


class MIMETIC_PG_speech(bpy.types.PropertyGroup):
    """The Bake Speech settings of a head (on its skin) and the last bake's report."""

    source: EnumProperty(name="Source", items=SPEECH_SOURCE_ITEMS, default="FILE")
    phonemes: StringProperty(name="Phones", subtype='FILE_PATH',
                             description="Phone timings: .phn, .TextGrid, .pho, .lab, .csv or .json")
    audio: StringProperty(name="Audio", subtype='FILE_PATH', description="The line's audio (WAV), placed as a sound "
                                                                         "strip at the start frame (optional)")
    text: StringProperty(name="Text", description="What the head says (spoken by espeak-ng)")
    transcript: StringProperty(name="Transcript", description="The words of the recording, or a text file of them "
                                                              "(optional: without it the phones are recognised)")
    voice: StringProperty(name="Voice", default="en-us",
                          description="The espeak-ng voice that speaks the text: en-us, de, fr, es, it, "
                                      "cmn-latn-pinyin, … (`espeak-ng --voices` lists the installed ones)")
    sample_rate: IntProperty(name="Sample Rate", default=16000, min=1, description="TIMIT .phn sample rate (Hz)")
    mode: EnumProperty(name="Mode", items=SPEECH_MODE_ITEMS, default="compressed")
    keys: IntProperty(name="Keys", default=16, min=1, max=256, description="Shape keys of the compressed mode")
    start_frame: IntProperty(name="Start Frame", default=1, description="The frame the line starts on")
    seed: IntProperty(name="Seed", default=0, min=0, description="Seed of the blinks and the head motion")
    blink: BoolProperty(name="Blink", default=True, description="Blink at randomised intervals (paper §5.4)")
    head_motion: BoolProperty(name="Head Motion", default=True,
                              description="Small random head rotations about x, y and z (paper §5.4)")
    visemes: BoolProperty(name="Visemes", default=False,
                          description="Also add the 15 standard visemes as shape keys posed by the muscles")
    frame_range: BoolProperty(name="Set Frame Range", default=True,
                              description="Set the scene's frame range to the line, from rest to rest")
    pack_audio: BoolProperty(name="Pack Audio", default=True,
                             description="Pack the line's audio into the .blend (else the sound strip refers to the "
                                         "file; a text's audio is always packed)")
    report: StringProperty(name="Report", description="The last bake's figures (JSON)")


def _is_empty(_pg, obj):
    return obj.type == 'EMPTY'


def _pupil_changed(pg, context):
    from . import eyes
    eyes.pupil_changed(pg, context)


def _target_changed(pg, context):
    from . import eyes
    eyes.target_changed(pg, context)


class MIMETIC_PG_eyes(bpy.types.PropertyGroup):
    """The eyes of a head (on its skin; addon.eyes): what they look at, their saccades, the lids following them and
    the pupil. The gaze itself is the eye objects' rotation channels."""

    gaze_target: PointerProperty(type=bpy.types.Object, name="Gaze Target", poll=_is_empty, update=_target_changed,
                                 description="The Empty the eyes look at (none: the eyes keep their own rotation)")
    saccades: BoolProperty(name="Saccades", default=True,
                           description="Small fast jumps of fixation about the target (main sequence, seeded)")
    saccade_seed: IntProperty(name="Saccade Seed", default=0, min=0, description="Seed of the saccades")
    lids_follow: BoolProperty(name="Lids Follow Gaze", default=True,
                              description="The upper lid lowers when the eyes look down and rises when they look up")
    pupil_mm: FloatProperty(name="Pupil", description="Pupil diameter (the eye material reads it through a driver)",
                            default=3.5, min=2.0, max=8.0, precision=2, update=_pupil_changed)
    aperture: FloatProperty(name="Lid Aperture", default=1.0, min=0.0, max=1.0, update=_pupil_changed,
                            description="How open the lids are (1 open, 0 shut in a blink); the eyes darken as they "
                                        "close (paper §4.1; the eye material reads it through a driver)")
    note: StringProperty(name="Note", description="What the last aim of the eyes said (target out of range, behind "
                                                  "the head, ...)")


class MIMETIC_PG_photo_pair(bpy.types.PropertyGroup):
    """A pair clicked on a photo: `name` (the head's landmark) and px, its pixel (x right, y down from the image's
    top-left corner, as core.io.photos counts them)."""

    px: FloatVectorProperty(name="Pixel", description="x right, y down from the top-left corner of the image", size=2)


class MIMETIC_PG_photo(bpy.types.PropertyGroup):
    """A photo of the head (issue 13) and the pairs clicked on it."""

    image: PointerProperty(type=bpy.types.Image, name="Photo")
    pairs: CollectionProperty(type=MIMETIC_PG_photo_pair, name="Pairs")
    asked: StringProperty(name="Next Pair", description="The landmark the next click on this photo sets")
    focal_35mm: FloatProperty(name="Focal Length (35 mm)", default=0.0, min=0.0, soft_max=600.0,
                              description="The lens's 35 mm equivalent focal length; 0: from EXIF, else searched")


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
    # Muscles (on the skin: the head's; on a muscle curve: `muscle`).
    muscle: PointerProperty(type=MIMETIC_PG_muscle, name="Muscle")
    muscles_collection: PointerProperty(type=bpy.types.Collection, name="Muscles",
                                        description="The collection holding this head's muscle objects")
    muscles_source: StringProperty(name="Muscle File", description="The muscle data file the muscles were built from",
                                   subtype='FILE_PATH')
    muscle_connections: CollectionProperty(name="Muscle Connections", type=MIMETIC_PG_connection)
    scan_report: StringProperty(name="Scan Report", description="What the scan step that made this object did and "
                                                                 "what it cost (JSON)")
    jaw_rotation: FloatProperty(name="Jaw Rotation", description="Pose: opening of the jaw about the TMJ axis",
                                default=0.0, min=JAW_ROTATION_RANGE[0], max=JAW_ROTATION_RANGE[1], subtype='ANGLE',
                                update=updates.pose_changed)
    jaw_translation: FloatProperty(name="Jaw Translation", description="Pose: horizontal slide of the jaw, forward "
                                                                       "positive", default=0.0,
                                   min=JAW_TRANSLATION_RANGE[0], max=JAW_TRANSLATION_RANGE[1], subtype='DISTANCE',
                                   unit='LENGTH', precision=4, update=updates.pose_changed)
    # The engine's contacts (core.sim.engine CONTACT_KEYS), posed like the muscles.
    lip_seal: FloatProperty(name="Lip Seal", description="Pose: the lips pressed together (the engine's lip contact, "
                                                          "as at /p b m/)", default=0.0, min=0.0, max=1.0,
                            subtype='FACTOR', update=updates.pose_changed)
    lip_round: FloatProperty(name="Lip Rounding", description="Pose: the lips' sides pressed together, the middle "
                                                               "left open (a round mouth, as at /uw/)",
                             default=0.0, min=0.0, max=1.0, subtype='FACTOR', update=updates.pose_changed)
    lip_teeth: FloatProperty(name="Lip on Teeth", description="Pose: the lower lip's edge on the upper incisors' "
                                                               "edges (as at /f v/)", default=0.0, min=0.0, max=1.0,
                             subtype='FACTOR', update=updates.pose_changed)
    auto_pose: BoolProperty(name="Auto Pose", default=True,
                            description="Pose the head as soon as a contraction, protrusion or the jaw changes (off: "
                                        "use the Pose button)")
    pose_error: StringProperty(name="Pose Error", description="Why the last automatic pose failed (empty: it did "
                                                              "not)")
    speech: PointerProperty(type=MIMETIC_PG_speech, name="Speech")
    eyes: PointerProperty(type=MIMETIC_PG_eyes, name="Eyes")
    photos: CollectionProperty(type=MIMETIC_PG_photo, name="Photos",
                               description="Photos of the head with their clicked pairs (Photo Texture)")


# Dependencies first: a PropertyGroup must be registered before a property that points at it.
CLASSES = (MIMETIC_PG_landmark, MIMETIC_PG_point, MIMETIC_PG_muscle, MIMETIC_PG_connection, MIMETIC_PG_speech,
           MIMETIC_PG_eyes, MIMETIC_PG_photo_pair, MIMETIC_PG_photo, MIMETIC_PG_object)


def register_properties():
    bpy.types.Object.mimetic = PointerProperty(type=MIMETIC_PG_object, name="Mimetic")


def unregister_properties():
    del bpy.types.Object.mimetic
