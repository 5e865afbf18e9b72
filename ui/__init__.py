"""Panels and menus (3D View sidebar tab "Mimetic", Add > Mesh)."""

CLASSES = ()


def register_menus():
    pass


def unregister_menus():
    pass
