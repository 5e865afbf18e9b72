"""Panels and menus (3D View sidebar tab "Mimetic", Add > Mesh)."""

from . import menus, panels

CLASSES = panels.CLASSES


def register_menus():
    menus.register_menus()


def unregister_menus():
    menus.unregister_menus()
