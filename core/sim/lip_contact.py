"""Lip–lip contact: the upper lip's lower edge and the lower lip's upper edge pressed together when the lips close
(a bilabial /p b m/). The paper's skin (§3.1, §4.2) is one surface cut open at the mouth; its lips meet only along the
cut's two edges, the contact lines, so this is where the contact acts.

Each contact node (an edge vertex other than the corners, which the two edges share) is paired at rest with the
point of the other edge at the same place along the mouth (the same fraction of its length from corner R): a
segment (j0, j1) of the other chain and the weight w of j1. With the seal s in [0, 1] (the `lip_seal` parameter of
core.sim.engine.Engine.set_params, which the bilabials' coarticulation curve drives) every contact node gets a
zero-length spring of stiffness s · STIFFNESS toward the midpoint between itself and its partner point, both taken
where they are at the start of the frame (a penalty that pulls the two lines onto one; the pair's springs pull
equally and oppositely, so the lips meet in between and neither passes through the other). The midpoints move with
the lips frame by frame; in the static solve they are found again each round (core.sim.engine).

Stability: the springs are the engine's ordinary zero-length pulls (core.sim.integrators.System.set_pulls), so the
stability guard (core.sim.stability) sees their stiffness in its step bound like a muscle's; no new kernel.

After the frame a projection closes what the springs leave (the other tissue pulls the edges apart by a fraction of a
millimetre): each pair is moved onto its midpoint by the share `closure(s)` — 0 below SNAP_FROM, 1 from SNAP_FULL —
velocities to their common mean (an inelastic contact). A projection adds no stiffness: it cannot make the explicit
step unstable.

Rounding (/uw ow w/; the `lip_round` parameter r in [0, 1]): the sphincter purses the lips (paper §5.1), their lateral
parts pressed together and the middle left open, so the opening seen from the front is round, not the slit between
the corners. The same pairs carry it: a node's strength is max(s, r · round_weight), round_weight rising (smoothstep)
from 0 at ROUND_OPEN to 1 at ROUND_FULL of the half mouth width from the middle (at rest); springs and projection
take each node's strength where they took the seal.
"""

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..anatomy.lips import opening_edges

if TYPE_CHECKING:
    from ..anatomy.head import Head

# N/m per contact node at seal 1: comparable to a fully linked muscle spring (core.sim.skin.Material.muscle_stiffness,
# 100 N/m), twice that, so the lips' own muscles cannot hold them apart.
STIFFNESS = 200.0
# The projection's share against the seal: none below SNAP_FROM (the lips only approach), all from SNAP_FULL.
SNAP_FROM = 0.5
SNAP_FULL = 0.8
# Rounding: the lips stay apart within ROUND_OPEN of the half mouth width from the middle, are pressed together from
# ROUND_FULL outward (fractions of the half width at rest): the opening of a /uw/ is ~ROUND_OPEN..ROUND_FULL of the
# mouth's width, ~10-15 mm of ~42 (lip apertures of /u/: 10-15 mm wide, 3-6 mm high).
ROUND_OPEN = 0.1
ROUND_FULL = 0.4


@dataclass(frozen=True)
class LipContact:
    """The lip contact of one skin. nodes: (k,) int64 contact vertices (both edges, corners left out); j0, j1: (k,)
    int64 the partner segment's ends on the other edge; w: (k,) float64 the weight of j1 (the partner point is
    (1 - w) x[j0] + w x[j1]); upper: (k,) bool, which nodes are on the upper lip; lateral: (k,) float64 each node's
    distance from the middle of the mouth at rest, in half mouth widths (0 in the middle, 1 at a corner)."""

    nodes: np.ndarray
    j0: np.ndarray
    j1: np.ndarray
    w: np.ndarray
    upper: np.ndarray
    lateral: np.ndarray

    def strength(self, seal: float, rounding: float = 0.0) -> np.ndarray:
        """(k,) float64 in [0, 1]: how hard each node is pressed onto its partner for a seal and a rounding (module
        docstring)."""
        out = np.full(len(self.nodes), float(seal))
        if rounding > 0.0:
            t = np.clip((self.lateral - ROUND_OPEN) / (ROUND_FULL - ROUND_OPEN), 0.0, 1.0)
            out = np.maximum(out, rounding * t * t * (3.0 - 2.0 * t))
        return out

    def partners(self, x: np.ndarray) -> np.ndarray:
        """(k, 3) float64: each contact node's partner point on the other edge, on skin positions x (n, 3)."""
        return (1.0 - self.w)[:, None] * x[self.j0] + self.w[:, None] * x[self.j1]

    def midpoints(self, x: np.ndarray) -> np.ndarray:
        """(k, 3) float64: where each contact node and its partner meet, on skin positions x (n, 3)."""
        return 0.5 * (x[self.nodes] + self.partners(x))

    def project(self, x: np.ndarray, v: np.ndarray, share: "float | np.ndarray", movable: np.ndarray) -> int:
        """Move each contact node `share` (a number, or (k,) one per node) of the way onto its midpoint, in place on
        x, v (n, 3); the velocity of a moved node becomes the mean of its own and its partner's. Only nodes with
        movable (n,) True and a share > 0 move (the engine's simulated ones). Returns how many moved."""
        share = np.broadcast_to(np.asarray(share, np.float64), self.nodes.shape)
        ok = movable[self.nodes] & (share > 0.0)
        if not ok.any():
            return 0
        mid = self.midpoints(x)
        pv = (1.0 - self.w)[:, None] * v[self.j0] + self.w[:, None] * v[self.j1]
        idx = self.nodes[ok]
        sh = share[ok][:, None]
        x[idx] += sh * (mid[ok] - x[idx])
        v[idx] += sh * (0.5 * (v[idx] + pv[ok]) - v[idx])
        return int(ok.sum())


def closure(seal: "float | np.ndarray") -> "float | np.ndarray":
    """The projection's share for a seal (or per-node strengths, an array) in [0, 1]: 0 up to SNAP_FROM, rising
    smoothly (smoothstep) to 1 at SNAP_FULL."""
    t = np.clip((np.asarray(seal, np.float64) - SNAP_FROM) / (SNAP_FULL - SNAP_FROM), 0.0, 1.0)
    out = t * t * (3.0 - 2.0 * t)
    return float(out) if out.ndim == 0 else out


def _fractions(chain, v):
    """(c,) float64: each vertex's arc-length fraction along the chain (c,) on positions v, 0 at its first vertex."""
    seg = np.linalg.norm(np.diff(v[chain], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return s / max(float(s[-1]), 1e-12)


def _pair(chain, other, v):
    """For the interior vertices of `chain` the segment (j0, j1) of the chain `other` and the weight w of j1 at the
    same arc-length fraction at rest (both chains run corner R to corner L)."""
    t = _fractions(chain, v)[1:-1]
    to = _fractions(other, v)
    k = np.clip(np.searchsorted(to, t, side="right") - 1, 0, len(other) - 2)
    span = to[k + 1] - to[k]
    w = np.clip((t - to[k]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    return other[k], other[k + 1], w


def lip_contact_of(head: "Head") -> LipContact | None:
    """The LipContact of a head's skin, or None when the skin has no mouth opening (core.anatomy.lips)."""
    upper, lower = opening_edges(head)
    if upper is None or lower is None or len(upper) < 3 or len(lower) < 3:
        return None
    v = head.skin.vertices
    ui, li = upper[1:-1], lower[1:-1]
    a0, a1, aw = _pair(upper, lower, v)
    b0, b1, bw = _pair(lower, upper, v)
    nodes = np.concatenate([ui, li]).astype(np.int64)
    corner_r, corner_l = v[upper[0]], v[upper[-1]]
    half = 0.5 * float(np.linalg.norm(corner_l - corner_r))
    lateral = np.abs((v[nodes] - 0.5 * (corner_r + corner_l)) @ (corner_l - corner_r)) / max(2.0 * half * half, 1e-24)
    return LipContact(nodes, np.concatenate([a0, b0]).astype(np.int64),
                      np.concatenate([a1, b1]).astype(np.int64), np.concatenate([aw, bw]),
                      np.concatenate([np.ones(len(ui), bool), np.zeros(len(li), bool)]), lateral)
