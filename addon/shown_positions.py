"""The positions Blender shows for a mesh, written directly for a while and then put back (Live Preview, addon.live).

Without shape keys that is the position attribute; with shape keys Blender shows the keys, so the frame goes into the
reference key while the other keys are muted, and both are put back bit for bit by restore()."""

import numpy as np


class ShownPositions:
    """A mesh's shown positions taken over: saved on creation, write() puts (3n,) float32 metres local, restore()
    writes the saved ones back and unmutes what was unmuted."""

    def __init__(self, mesh):
        self.mesh = mesh
        n = len(mesh.vertices)
        key = mesh.shape_keys
        self.key_block = key.reference_key if key is not None else None
        self.saved = np.empty(3 * n, np.float32)
        if self.key_block is not None:
            self.key_block.points.foreach_get("co", self.saved)
            self.muted = [(kb.name, kb.mute) for kb in key.key_blocks if kb != self.key_block]
            for kb in key.key_blocks:
                if kb != self.key_block:
                    kb.mute = True
        else:
            mesh.attributes["position"].data.foreach_get("vector", self.saved)
            self.muted = []

    def write(self, flat):
        """flat: (3n,) float32, the positions to show."""
        if self.key_block is not None:
            self.key_block.points.foreach_set("co", flat)
        else:
            self.mesh.attributes["position"].data.foreach_set("vector", flat)
        self.mesh.update()

    def restore(self):
        self.write(self.saved)
        key = self.mesh.shape_keys
        for name, mute in self.muted:
            kb = key.key_blocks.get(name) if key is not None else None
            if kb is not None:
                kb.mute = mute
