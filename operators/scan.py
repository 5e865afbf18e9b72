"""The scan steps on the active mesh object (paper §3.1): Clean Up Scan, Decimate Scan, Make Head from Scan. Each
works on a copy — the original object is never changed (Make Head hides it, which undo or the eye icon reverts) —
and reports what it did and what it cost; the figures stay on the new object (Object.mimetic.scan_report, JSON)."""

import json

from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..core.io.json_values import jsonable
from .base import MimeticOperator

UNIT_ITEMS = (("auto", "Auto", "From the head's size (a head is about 230 mm chin to crown)"),
              ("mm", "Millimetres", ""), ("cm", "Centimetres", ""), ("m", "Metres", ""))
AXIS_ITEMS = (("auto", "Auto", "From the mesh: principal axes, the mirror plane and the nose"),
              ("+x", "+X", ""), ("-x", "-X", ""), ("+y", "+Y", ""), ("-y", "-Y", ""), ("+z", "+Z", ""),
              ("-z", "-Z", ""))
EYE_ITEMS = (("flatten", "Flatten", "Push the scanned eyeball surface back behind the lids, lid thickness kept"),
             ("remove", "Remove", "Cut the scanned eyeball surface out, leaving an eye opening"),
             ("keep", "Keep", "Leave the eyes as scanned"))


class _ScanOperator(MimeticOperator):
    """Shared by the scan operators: where the scan's units, axes and landmarks come from."""

    units: EnumProperty(name="Units", items=UNIT_ITEMS, default="auto",
                        description="The scan's length unit (Blender units as imported)")
    landmarks_path: StringProperty(name="Landmarks", subtype='FILE_PATH',
                                   description="Landmark JSON (positions in the object's local coordinates); empty: "
                                               "the empties parented to the scan, named after landmarks")

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == 'MESH'

    def _scan(self, context, up="none", forward="none"):
        """The active object in the head frame (addon.scan.scan_in_head_frame). Clean-up and decimation keep the
        scan's axes ("none"): they need its units, not its orientation."""
        from ..addon.scan import scan_in_head_frame

        obj = context.active_object
        return (obj, *scan_in_head_frame(obj, context, self.units, up, forward, self.landmarks_path))

    def _finish(self, context, obj, new, report):
        from ..core.io.scan_preparation import summary

        new.mimetic.scan_report = json.dumps(report, default=jsonable)
        for o in list(context.view_layer.objects.selected):
            o.select_set(False)
        new.select_set(True)
        context.view_layer.objects.active = new
        self.report({'INFO'}, f"'{obj.name}' -> '{new.name}': {summary(report)}")


class MIMETIC_OT_clean_scan(_ScanOperator):
    """Clean up the active scan into a new object: duplicate vertices merged, degenerate and non-manifold faces
    repaired, small holes filled and faired, optional denoising; only the largest part kept"""

    bl_idname = "mimetic.clean_scan"
    bl_label = "Clean Up Scan"
    bl_options = {'REGISTER', 'UNDO'}

    largest_component: BoolProperty(name="Largest Part Only", default=True,
                                    description="Keep only the largest connected part (drops scanner debris)")
    fill_holes_max_mm: FloatProperty(name="Fill Holes Up To", default=150.0, min=0.0, soft_max=600.0,
                                     description="Fill holes whose rim is shorter than this (mm); longer openings "
                                                 "such as the neck cut stay open")
    denoise_mm: FloatProperty(name="Denoise", default=0.0, min=0.0, soft_max=1.0,
                              description="Taubin smoothing, about this mean displacement (mm); volume is kept")

    def run(self, context):
        from ..addon.scan import write_result_object
        from ..core.io.scan_preparation import ScanSettings, prepare_scan

        obj, mesh, marks, T, normalised = self._scan(context)
        settings = ScanSettings(clean=True, largest_component=self.largest_component,
                                fill_holes_max_mm=self.fill_holes_max_mm, denoise_mm=self.denoise_mm,
                                openings=False, decimate=False)
        prepared = prepare_scan(mesh, marks, settings)
        new = write_result_object(obj, prepared.dense, T, "clean")
        self._finish(context, obj, new, {"normalise": normalised, **prepared.report})


class MIMETIC_OT_decimate_scan(_ScanOperator):
    """Decimate the active scan into a new object by edge collapse (paper §3.1): a bounded distance error, even
    triangles, more resolution at the eyes and mouth (from landmarks, when given), boundaries kept"""

    bl_idname = "mimetic.decimate_scan"
    bl_label = "Decimate Scan"
    bl_options = {'REGISTER', 'UNDO'}

    triangles: IntProperty(name="Triangles", default=3500, min=4, soft_max=40000,
                           description="Target triangle count (0: stop only at the error bound)")
    max_error_mm: FloatProperty(name="Max Error", default=1.0, min=0.0, soft_max=5.0,
                                description="One-sided distance bound from the scan to the result (mm; 0: none)")
    max_edge_mm: FloatProperty(name="Max Edge", default=0.0, min=0.0, soft_max=50.0,
                               description="Longest edge allowed (mm; 0: no cap)")
    min_angle_deg: FloatProperty(name="Min Angle", default=10.0, min=0.0, max=50.0,
                                 description="No collapse makes a triangle sharper than this (degrees), unless the "
                                             "scan has one as sharp there already; edge flips then lift the angles")
    symmetric: BoolProperty(name="Symmetric", default=False,
                            description="Mirror-symmetric triangles left and right, across the scan's mid plane")

    def run(self, context):
        from ..addon.scan import write_result_object
        from ..core.io.scan_preparation import ScanSettings, prepare_scan

        obj, mesh, marks, T, normalised = self._scan(context)
        settings = ScanSettings(clean=False, openings=False, decimate=True, triangles=self.triangles or None,
                                max_error_mm=self.max_error_mm or None, max_edge_mm=self.max_edge_mm or None,
                                min_angle_deg=self.min_angle_deg, symmetric=self.symmetric)
        if settings.triangles is None and settings.max_error_mm is None:
            self.report({'ERROR'}, "give a triangle count, an error bound or both")
            return {'CANCELLED'}
        prepared = prepare_scan(mesh, marks, settings)
        new = write_result_object(obj, prepared.cage, T, "cage")
        self._finish(context, obj, new, {"normalise": normalised, **prepared.report})


class MIMETIC_OT_make_head_from_scan(_ScanOperator):
    """Make a Mimetic head from the active scan: normalised, cleaned, mouth cut open, eyes made room for,
    decimated to a simulation cage that drives the full scan; the generic skull, jaw, eyes, teeth and tongue fitted
    by the landmarks. The scan object itself is kept (hidden)"""

    bl_idname = "mimetic.make_head_from_scan"
    bl_label = "Make Head from Scan"
    bl_options = {'REGISTER', 'UNDO'}

    up: EnumProperty(name="Up", items=AXIS_ITEMS, default="auto", description="The scan's up axis")
    forward: EnumProperty(name="Forward", items=AXIS_ITEMS, default="auto",
                          description="The direction the scan's face looks")

    clean: BoolProperty(name="Clean Up", default=True)
    denoise_mm: FloatProperty(name="Denoise", default=0.0, min=0.0, soft_max=1.0,
                              description="Taubin smoothing, about this mean displacement (mm)")
    openings: BoolProperty(name="Cut Mouth and Eyes", default=True,
                           description="Cut a closed mouth open and make room for the eyes (left alone when the "
                                       "scan already has openings)")
    eyes: EnumProperty(name="Eyes", items=EYE_ITEMS, default="flatten")
    decimate: BoolProperty(name="Decimate to Cage", default=True,
                           description="Simulate a decimated cage that drives the full scan")
    triangles: IntProperty(name="Cage Triangles", default=3500, min=500, soft_max=20000)
    max_error_mm: FloatProperty(name="Cage Max Error", default=1.0, min=0.0, soft_max=5.0,
                                description="One-sided distance bound from the scan to the cage (mm; 0: none)")
    generic_cage: BoolProperty(name="Generic Mesh as Cage", default=False,
                               description="Simulate the generic head's mesh registered onto the scan (clean, "
                                           "symmetric, with its openings and landmarks) instead of the decimated "
                                           "scan; the scan is still what you see")
    hide_original: BoolProperty(name="Hide Scan", default=True, description="Hide the original scan object")

    def run(self, context):
        from ..addon.scan import place_like, write_scan_head
        from ..core.errors import MimeticError
        from ..core.io.scan_preparation import ScanSettings, prepare_scan

        if (self.up == "auto") != (self.forward == "auto"):
            raise MimeticError("set both Up and Forward, or leave both on Auto")
        obj, mesh, marks, T, normalised = self._scan(context, self.up, self.forward)
        if normalised["axes_doubts"]:
            # A guess the code is unsure of is not taken silently: the artist says which way the head looks.
            raise MimeticError(f"'{obj.name}': cannot tell which way the head faces ("
                               + "; ".join(normalised["axes_doubts"]) + ") — set Up and Forward")
        settings = ScanSettings(clean=self.clean, denoise_mm=self.denoise_mm, openings=self.openings,
                                eyes=self.eyes, decimate=self.decimate, triangles=self.triangles,
                                max_error_mm=self.max_error_mm or None, lip_line=normalised.pop("lip_line"),
                                generic_cage=self.generic_cage)
        prepared = prepare_scan(mesh, marks, settings)
        skin, fit = write_scan_head(context, prepared, marks, obj.name)
        place_like(skin, obj, context, prepared)
        if self.hide_original:
            obj.hide_set(True)
        affine = fit["fit"]["affine"]
        report = {"normalise": normalised, **prepared.report,
                  "fit": {"landmarks": fit["fit"]["names"], "rms_mm": affine["rms_mm"], "max_mm": affine["max_mm"],
                          "anisotropy": fit["fit"]["anisotropy"], "parts_inside": fit["parts_inside"]}}
        self._finish(context, obj, skin, report)
