"""core.texture.calibration.blender_camera against Blender's own projection (bpy_extras.object_utils
.world_to_camera_view): a Blender camera made from a photo's camera sees each point at the pixel the photo has it."""

import numpy as np


def test_blender_sees_the_points_where_the_photo_camera_puts_them(addon):
    import bpy
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Matrix, Vector

    from mimetic.core.texture.calibration import PhotoCamera, blender_camera

    W, H = 4000, 3000
    eye, target = np.array([0.1, -0.6, 0.05]), np.array([0.0, -0.05, -0.01])
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, -1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    for (cx, cy), (w, h) in (((W / 2 + 150, H / 2 - 80), (W, H)), ((H / 2 - 60, W / 2 + 40), (H, W))):
        K = np.array([[3400.0, 0, cx], [0, 3400.0, cy], [0, 0, 1.0]])
        cam = PhotoCamera("photo", (w, h), K, R, -R @ eye)
        b = blender_camera(cam)
        scene = bpy.context.scene
        scene.render.resolution_x, scene.render.resolution_y = b["resolution"]
        scene.render.resolution_percentage = 100
        scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
        data = bpy.data.cameras.new("photo")
        data.lens, data.sensor_width, data.sensor_fit = b["lens_mm"], b["sensor_mm"], 'AUTO'
        data.shift_x, data.shift_y = b["shift_x"], b["shift_y"]
        obj = bpy.data.objects.new("photo", data)
        scene.collection.objects.link(obj)
        obj.matrix_world = Matrix(b["matrix_world"].tolist())
        bpy.context.view_layer.update()
        pts = np.random.default_rng(4).uniform([-0.08, -0.12, -0.1], [0.08, 0.0, 0.08], (30, 3))
        uv, _ = cam.project(pts)
        for p, want in zip(pts, uv):
            got = world_to_camera_view(scene, obj, Vector(p.tolist()))
            assert abs(got.x * w - want[0]) < 1e-3 * w / 1000 + 1e-3 and abs((1 - got.y) * h - want[1]) < 2e-3
