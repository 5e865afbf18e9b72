"""Mimetic's domain core: plain arrays and dataclasses, no Blender.

Nothing here imports ``bpy``. Heavy packages (numba, cv2, trimesh, pxr) are imported lazily inside the functions that
need them, so importing ``mimetic.core`` costs only numpy.
"""
