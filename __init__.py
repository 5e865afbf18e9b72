"""Mimetic — anatomical, physics-driven faces for Blender.

Only register()/unregister() live here; they import nothing heavy (no numba, cv2, trimesh or pxr).
"""


def register():
    from .addon import registration
    registration.register()


def unregister():
    from .addon import registration
    registration.unregister()
