"""The skin: a mass-spring network over the skin mesh, tied to the skull (paper §5.3; the network of its ref. [15],
Kähler et al. 2001, reduced to one layer).

Springs, all stored once as node pairs:
- edge springs along the mesh edges: the membrane. Stiffness van Gelder 1998 (2D membranes): k = E·t · ΣA / L0²,
  ΣA the areas of the triangles on the edge — a mesh-independent membrane for near-equilateral triangles;
- bending/shear springs between the two vertices opposite each interior edge, a fraction of that edge's stiffness;
- weld springs (zero rest length) between coincident vertices that are not joined by an edge (seams of scans).
Per node:
- a tissue spring to its attachment point on the skull: the closest point of cranium ∪ mandible in the head frame,
  rest length the current distance, stiffness κ·A_node (a Winkler foundation, κ in N/m³). Nodes whose closest bone
  is the mandible are carried by the jaw (core.anatomy.jaw); across the border the attachments take a harmonic share
  of the jaw's motion (jaw_carriage). A head without a skull (a scan before fitting) is tied
  instead to an inward-offset copy of its own surface (the vertex moved `free_depth` along the inward normal);
- a shear spring: zero rest length, from the node to its own rest position carried by the same bone, stiffness
  κ_s·A_node. A tissue spring of rest length d resists only motion along itself (its tangential stiffness at rest is
  k (1 - d/d) = 0), so without this the skin would slide over the skull and a pull at the lip corner would drag the
  forehead; the shear spring is the subcutaneous tissue's resistance to sliding (its shear modulus over its depth);
- a lumped mass m = ρ · d · A_node: the column of soft tissue under the node, d the tissue depth (distance to the
  attachment, clamped to `depth_range`), ρ the density of soft tissue — so the surface density ρ·d is in kg/m².
  Selective mass scaling (Olovsson et al. 2005): a node so light for its springs that it alone would hold the
  explicit step below `mass_scaling_step` gets the extra mass that lifts its Gershgorin bound to that step (scans
  carry clusters of sub-millimetre triangles); the extra is capped at `mass_scaling_budget` of the total and
  reported in `notes`. It does not change any equilibrium;
- a half-space that keeps it off the bone and the teeth: (x - p)·n >= gap, p the nearest point of the solid it
  rests against and n the outward normal there (for a closest point seen from outside, n = (x - p)/|x - p|
  exactly). The solid is its bone, or the teeth that bone carries when they are nearer (the lips lie on the teeth,
  not on the maxilla): the upper teeth for nodes on the cranium, the lower teeth for nodes the jaw carries, so a wall
  always moves with the node's own attachment;
Damping is Rayleigh damping, C = α M + β K: mass-proportional α plus stiffness-proportional β, which for one spring is
an axial dashpot of coefficient β·k (Kelvin–Voigt). core.sim.integrators evaluates it as the elastic force at x + β v.
"""

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..errors import MimeticError
from ..geometry.edge_paths import edge_distances
from ..geometry.mesh import edges_with_counts, face_normals, vertex_normals, vertex_rings

if TYPE_CHECKING:
    from ..anatomy.head import Head

# Spring kinds, for reports and tests.
EDGE, BEND, WELD = 0, 1, 2
# What carries a node's attachment. DEEP: nearest to the mandible but deeper than depth_range allows (neck,
# shoulders of a bust): tied where it is, not carried by the jaw.
NO_BONE, CRANIUM, MANDIBLE, OFFSET_SURFACE, DEEP = -1, 0, 1, 2, 3
BONE_NAMES = {NO_BONE: "none", CRANIUM: "cranium", MANDIBLE: "mandible", OFFSET_SURFACE: "offset surface",
              DEEP: "deep tissue"}
# Nodes this close to their bone (m) lie on it where the teeth come out of it: they are never walled by the teeth.
TEETH_MIN_DEPTH = 0.001
# No half-space: a gap so negative that the test (x - p)·n >= gap always holds.
NO_WALL_GAP = -1.0e30


@dataclass(frozen=True)
class Material:
    """Physical constants of the skin network. SI units throughout.

    membrane: E·t of the skin, N/m (Young's modulus ~100 kPa in vivo at small strain × ~2 mm thickness).
    bending: bending/shear springs' stiffness as a fraction of the stiffness of the edge they cross.
    foundation: κ, N/m³, tissue spring stiffness per node area (~ E of subcutaneous tissue, 10 kPa, over 10 mm).
    shear_foundation: κ_s, N/m³, shear spring stiffness per node area. The decay length of a tangential pull over the
        foundation is sqrt(membrane / shear_foundation) ≈ 16 mm: a pull at the lip corner moves the cheek, not the
        forehead.
    density: ρ of soft tissue, kg/m³ (~1.05 g/cm³, Duck 1990).
    depth_range: (min, max) m, tissue depth used for the surface density ρ·d. The floor stands for the layer that moves
        with even the thinnest skin (dermis and superficial fascia, ~6 mm); the ceiling for the neck, far from bone.
    free_depth: m, how far inside the surface the attachment lies on a head without a skull.
    mass_damping: α, 1/s (Rayleigh, mass-proportional): damping ratio ~0.75 on the foundation mode
        sqrt((κ + κ_s)/(ρ d)) ≈ 400 rad/s.
    stiffness_damping: β, s (Rayleigh, stiffness-proportional): each spring's dashpot is β·k; damping ratio β·ω/2 at ω.
    muscle_stiffness: N/m, the zero-length spring from a muscle-linked node to its target, times the link weight.
    gap: m, the least distance a node keeps above its bone's tangent plane (never more than half its rest depth).
    mass_scaling_step: s, the explicit step selective mass scaling aims for (None: no scaling).
    mass_scaling_budget: the most mass scaling may add, as a fraction of the total mass.
    max_edge_factor: cap on ΣA/L0² in the edge stiffness, so slivers do not make one spring arbitrarily stiff.
    jaw_blend_inner, jaw_blend_cranium, jaw_blend_deep: m, the band over which the jaw's carriage of the attachments
        fades (jaw_carriage): the jaw-borne skin within jaw_blend_inner of other skin, the cranium's skin within
        jaw_blend_cranium of the jaw's, the deep tissue (neck) within jaw_blend_deep. All 0: a hard border.
    """

    membrane: float = 200.0
    bending: float = 0.1
    foundation: float = 1.0e6
    shear_foundation: float = 1.0e6
    density: float = 1050.0
    depth_range: tuple = (0.006, 0.025)
    free_depth: float = 0.008
    mass_damping: float = 600.0
    stiffness_damping: float = 2.0e-5
    muscle_stiffness: float = 100.0
    gap: float = 0.0005
    max_edge_factor: float = 2.0
    mass_scaling_step: float | None = 1.0e-3
    mass_scaling_budget: float = 0.02
    jaw_blend_inner: float = 0.020
    jaw_blend_cranium: float = 0.025
    jaw_blend_deep: float = 0.060

    def __post_init__(self):
        for name in ("membrane", "foundation", "density", "free_depth", "muscle_stiffness"):
            if not getattr(self, name) > 0:
                raise MimeticError(f"skin material: {name} must be positive, got {getattr(self, name)}")
        for name in ("bending", "shear_foundation", "mass_damping", "stiffness_damping", "gap", "jaw_blend_inner",
                     "jaw_blend_cranium", "jaw_blend_deep"):
            if not getattr(self, name) >= 0:
                raise MimeticError(f"skin material: {name} must not be negative, got {getattr(self, name)}")
        lo, hi = self.depth_range
        if not 0 < lo <= hi:
            raise MimeticError(f"skin material: depth_range must be 0 < min <= max, got {self.depth_range}")


@dataclass
class SkinNetwork:
    """The mass-spring network of one head's skin. Head frame, metres, SI units.

    rest: (n, 3) float64 rest positions (the skin mesh). faces: (m, 3) int32.
    springs: (s, 2) int64 node pairs, i < j. rest_length: (s,) float64 m. stiffness: (s,) float64 N/m.
    kind: (s,) int8 EDGE, BEND or WELD.
    area: (n,) float64 m², a third of the adjacent triangles. depth: (n,) float64 m, distance to the attachment.
    mass: (n,) float64 kg (added_mass: (n,) float64 kg of it from mass scaling).
    anchor: (n, 3) float64 attachment points at rest. bone: (n,) int8 CRANIUM, MANDIBLE, OFFSET_SURFACE or NO_BONE.
    wall: (n, 3) float64 the half-space points at rest: the anchor, or the nearer point of the teeth on that bone.
    no_teeth: (n,) bool, nodes never walled by the teeth: those the teeth enclose at rest (a scan's mouth bag) and
    those within TEETH_MIN_DEPTH of their bone (the gum line, where teeth and bone overlap: the bone's wall is theirs).
    tissue_stiffness: (n,) float64 N/m. tissue_rest: (n,) float64 m. shear_stiffness: (n,) float64 N/m (its rest
    point is the node's rest position, carried by `bone`).
    normal: (n, 3) float64 outward unit normal of the solid at the wall point (zero where a node has no half-space).
    gap: (n,) float64 m, the half-space offset (NO_WALL_GAP where there is none).
    ring_ptr, ring_nbr: CSR edge adjacency ((n + 1,) int64, (2 * edges,) int64), for growing regions by edge rings.
    simulated: (n,) bool, nodes that take part (a vertex in no face has no mass and stays where it is).
    jaw_carry: (n,) float64 in [0, 1], the share of the jaw's motion each node's attachments take (jaw_carriage; None:
    the mandible's nodes 1, the rest 0).
    alpha, beta: Rayleigh damping (1/s, s). notes: plain-language remarks from the build (e.g. nodes found inside bone).
    """

    rest: np.ndarray
    faces: np.ndarray
    springs: np.ndarray
    rest_length: np.ndarray
    stiffness: np.ndarray
    kind: np.ndarray
    area: np.ndarray
    depth: np.ndarray
    mass: np.ndarray
    added_mass: np.ndarray
    anchor: np.ndarray
    bone: np.ndarray
    wall: np.ndarray
    no_teeth: np.ndarray
    tissue_stiffness: np.ndarray
    tissue_rest: np.ndarray
    shear_stiffness: np.ndarray
    normal: np.ndarray
    gap: np.ndarray
    ring_ptr: np.ndarray
    ring_nbr: np.ndarray
    simulated: np.ndarray
    alpha: float
    beta: float
    material: Material
    notes: list = field(default_factory=list)
    jaw_carry: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.rest)

    def counts(self) -> dict[str, int | float]:
        """Plain figures for reports: nodes, springs by kind, total mass (kg), nodes per bone."""
        out = {"nodes": int(self.n), "springs": int(len(self.springs)), "mass_kg": float(self.mass.sum()),
               "added_mass_kg": float(self.added_mass.sum()), "mass_scaled_nodes": int(np.sum(self.added_mass > 0))}
        for name, code in (("edge", EDGE), ("bend", BEND), ("weld", WELD)):
            out[f"{name}_springs"] = int(np.sum(self.kind == code))
        for code, name in BONE_NAMES.items():
            out[f"on_{name.replace(' ', '_')}"] = int(np.sum(self.bone == code))
        return out

    @property
    def decay_length(self) -> float:
        """m: how far a tangential pull reaches over the foundation, sqrt(membrane / shear_foundation) (the continuum
        membrane on a shear foundation: displacement falls off as K0(r / decay_length))."""
        m = self.material
        return float(np.sqrt(m.membrane / max(m.shear_foundation, 1e-300)))

    def grow(self, seeds: np.ndarray, distance: float) -> np.ndarray:
        """Boolean (n,) mask of the nodes within `distance` (m) of the seeds along mesh edges. seeds: (n,) bool or
        indices."""
        return edge_distances(self.rest, self.ring_ptr, self.ring_nbr, seeds, distance) <= distance

    def rings(self, seeds: np.ndarray, count: int) -> np.ndarray:
        """Boolean (n,) mask of the seed nodes grown by `count` edge rings. seeds: (n,) bool or indices."""
        mask = np.zeros(self.n, bool)
        mask[seeds] = True
        for _ in range(int(count)):
            idx = np.nonzero(mask)[0]
            if len(idx) == 0 or mask.all():
                break
            starts, stops = self.ring_ptr[idx], self.ring_ptr[idx + 1]
            lens = stops - starts
            # Indices of every neighbour of every masked node, gathered in one go.
            flat = np.repeat(starts - np.cumsum(np.concatenate([[0], lens[:-1]])), lens) + np.arange(lens.sum())
            mask[self.ring_nbr[flat]] = True
        return mask


def jaw_carriage(rest: np.ndarray, edges: np.ndarray, ring_ptr: np.ndarray, ring_nbr: np.ndarray,
                 bone: np.ndarray, simulated: np.ndarray, material: "Material") -> np.ndarray:
    """(n,) float64 in [0, 1]: how much of the jaw's motion each node's attachments (tissue anchor and shear rest
    point) take. 1 on the skin the mandible carries, more than `jaw_blend_inner` from any other skin; 0 on the skin
    the cranium holds more than `jaw_blend_cranium` from the mandible's, and on deep tissue (neck) more than
    `jaw_blend_deep` from it; harmonic in between (core.geometry.harmonic: the smoothest field, least distortion
    across the band).

    Why: the nearest bone decides which nodes the jaw carries. Across that border neighbours 10 mm apart would have
    anchors that part by the whole jaw motion (35 mm at the chin for a 20 degree opening): the membrane cannot take
    the step and folds under the chin and behind the jaw angle. The tissue there — the floor of the mouth and the
    submental skin over the hyoid muscles, the parotid behind the ramus, the lip corners — is joined to both and
    follows in part."""
    from ..geometry.harmonic import harmonic_field

    m = material
    carried = (bone == MANDIBLE) & simulated
    if not carried.any():
        return np.zeros(len(rest))
    others = simulated & ~carried
    reach = max(m.jaw_blend_cranium, m.jaw_blend_deep)
    to_jaw = edge_distances(rest, ring_ptr, ring_nbr, carried, reach) if reach > 0 else np.full(len(rest), np.inf)
    to_other = edge_distances(rest, ring_ptr, ring_nbr, others, m.jaw_blend_inner) if m.jaw_blend_inner > 0 \
        else np.full(len(rest), np.inf)
    band = np.where(bone == DEEP, m.jaw_blend_deep, m.jaw_blend_cranium)
    full = carried & (to_other >= m.jaw_blend_inner)
    if not full.any():
        # A jaw-borne region narrower than the band (a small or oddly cut scan): its middle is carried fully, or
        # the field would have nothing to hold it at 1 and the jaw would carry nothing.
        deepest = float(to_other[carried].max())
        full = carried & (to_other >= 0.5 * deepest)
    fixed = ~simulated | full | (~carried & (to_jaw >= band))
    if fixed.all():
        return carried.astype(np.float64)
    w, _ = harmonic_field(rest, edges, fixed, carried.astype(np.float64))
    return np.clip(w, 0.0, 1.0)


def bending_pairs(faces: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """For each interior edge, its two opposite vertices: (b, 2) int64 sorted per row, and the edge (b, 2) int64."""
    f = np.asarray(faces, np.int64)
    # Every corner: the edge (a, b) of a face and the vertex o opposite to it.
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    o = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((hi, lo))
    lo, hi, o = lo[order], hi[order], o[order]
    # Runs of equal edges; an interior edge of a manifold has a run of exactly two (non-manifold edges get none).
    new_run = np.ones(len(lo), bool)
    new_run[1:] = (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])
    starts = np.nonzero(new_run)[0]
    lengths = np.diff(np.append(starts, len(lo)))
    first = starts[lengths == 2]
    pairs = np.sort(np.stack([o[first], o[first + 1]], axis=1), axis=1)
    edges = np.stack([lo[first], hi[first]], axis=1)
    keep = pairs[:, 0] != pairs[:, 1]
    return pairs[keep], edges[keep]


def _node_areas(vertices, faces):
    area = 0.5 * np.linalg.norm(face_normals(vertices, faces, normalize=False), axis=1)
    node = np.zeros(len(vertices))
    for c in range(3):
        np.add.at(node, faces[:, c], area / 3.0)
    return area, node


def _edge_stiffness(vertices, faces, edges, face_area, material):
    """van Gelder 1998: k = E·t · ΣA / L0², ΣA over the triangles on the edge; capped for slivers and null edges."""
    f = np.asarray(faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    n = len(vertices)
    key_all = e[:, 0] * n + e[:, 1]
    key = edges[:, 0] * n + edges[:, 1]
    idx = np.searchsorted(key, key_all)
    area_sum = np.zeros(len(edges))
    np.add.at(area_sum, idx, np.tile(face_area, 3))
    L2 = np.sum((vertices[edges[:, 1]] - vertices[edges[:, 0]]) ** 2, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(L2 > 0, area_sum / np.where(L2 > 0, L2, 1.0), material.max_edge_factor)
    return material.membrane * np.clip(factor, 0.0, material.max_edge_factor)


def _welds(vertices, edges, simulated, tol):
    """Pairs (w, 2) of distinct simulated vertices closer than tol and not already joined by an edge."""
    if len(vertices) < 2:
        return np.zeros((0, 2), np.int64)
    q = np.round(vertices / tol).astype(np.int64)
    order = np.lexsort((q[:, 2], q[:, 1], q[:, 0]))
    qs = q[order]
    same = np.all(qs[1:] == qs[:-1], axis=1)
    pairs = np.sort(np.stack([order[:-1][same], order[1:][same]], axis=1), axis=1)
    pairs = pairs[simulated[pairs[:, 0]] & simulated[pairs[:, 1]]]
    if len(pairs) == 0:
        return pairs.astype(np.int64)
    n = len(vertices)
    known = set((edges[:, 0] * n + edges[:, 1]).tolist())
    keep = np.array([a * n + b not in known for a, b in pairs], bool)
    return np.unique(pairs[keep], axis=0).astype(np.int64)


def _mass_scaling(mass, springs, stiffness, diagonal, simulated, material):
    """(n,) kg to add so that every node's Gershgorin row (2 Σk + diagonal) / m allows the symplectic step
    material.mass_scaling_step (undamped: 2/ω): m >= (2 Σk + diagonal) (step / 2)². If that would add more than the
    budget, the step aimed for is lowered (bisection) until it fits."""
    added = np.zeros_like(mass)
    if material.mass_scaling_step is None or not simulated.any():
        return added
    row = diagonal.astype(float).copy()
    np.add.at(row, springs[:, 0], 2 * stiffness)
    np.add.at(row, springs[:, 1], 2 * stiffness)
    row[~simulated] = 0.0
    budget = material.mass_scaling_budget * float(mass[simulated].sum())

    def extra(step):
        return np.maximum(row * (0.5 * step) ** 2 - mass, 0.0)

    step = float(material.mass_scaling_step)
    if extra(step).sum() > budget:
        lo, hi = 0.0, step
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if extra(mid).sum() <= budget else (lo, mid)
        step = lo
    return extra(step)


def mirror_partners(vertices: ArrayLike, faces: ArrayLike) -> np.ndarray | None:
    """(n,) int64 mirror partner of every vertex across the plane x = 0 when the mesh is exactly mirror-symmetric
    (vertices to 1e-12 of its size and faces onto faces), else None."""
    v = np.asarray(vertices, np.float64)
    if len(v) == 0:
        return None
    scale = float(np.max(np.abs(v))) or 1.0
    key = lambda a: [tuple(r) for r in np.round(a / (1e-9 * scale)).astype(np.int64).tolist()]  # noqa: E731
    lookup = {k: i for i, k in enumerate(key(v))}
    if len(lookup) != len(v):
        return None
    partner = np.array([lookup.get(k, -1) for k in key(v * np.array([-1.0, 1.0, 1.0]))], np.int64)
    if np.any(partner < 0) or np.max(np.abs(v[partner] * [-1.0, 1.0, 1.0] - v)) > 1e-12 * scale:
        return None
    f = np.sort(np.asarray(faces, np.int64), axis=1)
    n = len(v)
    code = lambda t: set((t[:, 0] * n * n + t[:, 1] * n + t[:, 2]).tolist())  # noqa: E731
    if code(np.sort(partner[f], axis=1)) != code(f):
        return None
    return partner


def _symmetrize(partner, points, vectors, scalars):
    """Make the attachments of a mirror-symmetric skin exactly symmetric: of each pair the lower-indexed node's
    attachment is mirrored onto the other (the bones themselves need not be triangulated symmetrically), and nodes on
    the mirror plane get their attachment moved onto it. points, vectors: (n, 3) arrays (mirrored; vectors are unit
    or zero); scalars: (n,) arrays (copied); all changed in place."""
    mirror = np.array([-1.0, 1.0, 1.0])
    idx = np.arange(len(partner))
    take = partner < idx
    src = partner[take]
    for arr in points + vectors:
        arr[take] = arr[src] * mirror
    for arr in scalars:
        arr[take] = arr[src]
    on_plane = partner == idx
    for arr in points:
        arr[on_plane, 0] = 0.0
    for arr in vectors:
        arr[on_plane, 0] = 0.0
        length = np.linalg.norm(arr[on_plane], axis=1, keepdims=True)
        arr[on_plane] = np.where(length > 0, arr[on_plane] / np.where(length > 0, length, 1.0), 0.0)


def _teeth_walls(head, V, bone, carried, wall, normal, distance):
    """Walls on the teeth for nodes nearer to them than to their bone (in place: wall, normal (n, 3), distance (n,),
    distance the bone depth on entry), the upper teeth for nodes on the cranium, the lower for nodes the jaw carries
    (carried (n,) bool). Returns no_teeth (n,) bool: the nodes the teeth must never wall (see SkinNetwork)."""
    from ..geometry.proximity import closest_points, winding_numbers

    no_teeth = distance < TEETH_MIN_DEPTH
    teeth = []
    for role, on in (("teeth_upper", bone == CRANIUM), ("teeth_lower", carried)):
        part = head.parts.get(role)
        if part is not None and len(part.faces):
            tv, tf = head.to_head(part.vertices), part.faces
            no_teeth |= winding_numbers(tv, tf, V) > 0.5      # either set: the engine may ask both when it moves
            teeth.append((tv, tf, on))
    for tv, tf, on in teeth:
        idx = np.nonzero(on & ~no_teeth)[0]
        q, d, _ = closest_points(tv, tf, V[idx])
        nearer = (d < distance[idx]) & (d > 1e-9)
        idx, q, d = idx[nearer], q[nearer], d[nearer]
        wall[idx] = q
        normal[idx] = (V[idx] - q) / d[:, None]
        distance[idx] = d
    return no_teeth


def _skull_in_head_frame(head):
    """(role, vertices (k, 3) head frame, faces) for the bones the skin is tied to, cranium then mandible."""
    out = []
    for role in ("cranium", "mandible"):
        part = head.parts.get(role)
        if part is not None and len(part.faces):
            out.append((role, head.to_head(part.vertices), part.faces))
    return out


def build_network(head: "Head", material: Material | None = None) -> SkinNetwork:
    """The skin network of a core.anatomy.head.Head (see the module docstring). Returns a SkinNetwork.

    Nodes the skull mesh encloses at rest (a poor fit) keep their tissue spring but get no half-space, so the rest
    pose stays an equilibrium; `notes` says how many.
    """
    from ..geometry.proximity import closest_points, winding_numbers

    material = material or Material()
    skin = head.skin
    V = np.asarray(skin.vertices, np.float64)
    F = np.asarray(skin.faces, np.int64)
    n = len(V)
    if n == 0 or len(F) == 0:
        raise MimeticError(f"head '{head.name}': the skin mesh is empty")
    if not np.all(np.isfinite(V)):
        raise MimeticError(f"head '{head.name}': the skin mesh has non-finite vertex coordinates")
    notes = []
    simulated = np.zeros(n, bool)
    simulated[F.ravel()] = True
    if (~simulated).any():
        notes.append(f"{int((~simulated).sum())} skin vertices belong to no face and stay fixed")

    # Springs: edges, bending pairs, welds.
    edges, _ = edges_with_counts(F)
    edges = edges.astype(np.int64)
    face_area, area = _node_areas(V, F)
    k_edge = _edge_stiffness(V, F, edges, face_area, material)
    pairs, pair_edge = bending_pairs(F)
    ekey = edges[:, 0] * n + edges[:, 1]
    k_bend = material.bending * k_edge[np.searchsorted(ekey, pair_edge[:, 0] * n + pair_edge[:, 1])]
    # Bending pairs that coincide with an edge (a vertex of valence 3) would double that edge: drop them.
    bkey = pairs[:, 0] * n + pairs[:, 1]
    not_edge = ~np.isin(bkey, ekey)
    pairs, k_bend = pairs[not_edge], k_bend[not_edge]
    _, first = np.unique(pairs[:, 0] * n + pairs[:, 1], return_index=True)
    pairs, k_bend = pairs[first], k_bend[first]
    scale = float(np.median(np.sqrt(np.sum((V[edges[:, 1]] - V[edges[:, 0]]) ** 2, axis=1))))
    welds = _welds(V, edges, simulated, max(scale, 1e-9) * 1e-6)
    if len(welds):
        notes.append(f"{len(welds)} coincident vertex pairs joined by weld springs")
    springs = np.concatenate([edges, pairs, welds]).astype(np.int64)
    kind = np.concatenate([np.full(len(edges), EDGE), np.full(len(pairs), BEND), np.full(len(welds), WELD)])
    kind = kind.astype(np.int8)
    stiffness = np.concatenate([k_edge, k_bend, np.full(len(welds), material.membrane)])
    rest_length = np.linalg.norm(V[springs[:, 1]] - V[springs[:, 0]], axis=1)

    # Attachments: the closest bone point (or the inward-offset surface).
    bones = _skull_in_head_frame(head)
    anchor = np.empty_like(V)
    normal = np.zeros_like(V)
    bone = np.full(n, NO_BONE, np.int8)
    if bones:
        best = np.full(n, np.inf)
        best_face_normal = np.zeros_like(V)
        inside = np.zeros(n, bool)
        for role, bv, bf in bones:
            code = CRANIUM if role == "cranium" else MANDIBLE
            q, d, fi = closest_points(bv, bf, V)
            closer = d < best
            best[closer] = d[closer]
            anchor[closer] = q[closer]
            bone[closer] = code
            best_face_normal[closer] = face_normals(bv, bf[fi[closer]])
            inside |= winding_numbers(bv, bf, V) > 0.5
        depth = best
        with np.errstate(invalid="ignore", divide="ignore"):
            normal = (V - anchor) / depth[:, None]
        tiny = depth < 1e-9
        normal[tiny] = best_face_normal[tiny]
        wall_point, wall_distance = anchor.copy(), depth.copy()
        lo, hi = material.depth_range
        carried = (bone == MANDIBLE) & (depth <= hi)
        no_teeth = _teeth_walls(head, V, bone, carried, wall_point, normal, wall_distance)
        partner = mirror_partners(V, F)
        if partner is not None:
            _symmetrize(partner, [anchor, wall_point], [normal, best_face_normal], [depth, wall_distance, bone])
            inside |= inside[partner]
            no_teeth |= no_teeth[partner]
            notes.append("the skin is mirror-symmetric: its attachments are kept exactly symmetric")
        if inside.any():
            notes.append(f"{int(inside.sum())} skin nodes lie inside the skull at rest: no half-space for them")
        on_teeth = np.any(wall_point != anchor, axis=1)
        if on_teeth.any():
            notes.append(f"{int(on_teeth.sum())} skin nodes rest against the teeth: their half-space is on the teeth")
        enclosed = no_teeth & (depth >= TEETH_MIN_DEPTH)
        if enclosed.any():
            notes.append(f"{int(enclosed.sum())} skin nodes lie inside the teeth at rest: their half-space stays "
                         "on the bone")
    else:
        vn = vertex_normals(V, F.astype(np.int32))
        anchor = V - material.free_depth * vn
        normal = vn.copy()
        depth = np.full(n, material.free_depth)
        bone[:] = OFFSET_SURFACE
        inside = np.zeros(n, bool)
        wall_point, wall_distance, no_teeth = anchor.copy(), depth.copy(), np.ones(n, bool)
        notes.append(f"no skull: tissue springs tie the skin to its own surface offset "
                     f"{material.free_depth * 1e3:g} mm inward")
    bone[~simulated] = NO_BONE
    lo, hi = material.depth_range
    deep = (bone == MANDIBLE) & (depth > hi)
    if deep.any():
        bone[deep] = DEEP
        notes.append(f"{int(deep.sum())} nodes nearest the mandible lie deeper than {hi * 1e3:g} mm: tied in place, "
                     "not carried by the jaw")
    mass = material.density * np.clip(depth, lo, hi) * area
    if simulated.any():
        # A node whose triangles are all degenerate still needs a mass; give it a small share of a typical one.
        floor = 1e-3 * float(np.median(mass[simulated & (mass > 0)])) if np.any(simulated & (mass > 0)) else 1e-6
        mass = np.where(simulated, np.maximum(mass, floor), mass)
    tissue_stiffness = material.foundation * area
    tissue_stiffness[~simulated] = 0.0
    shear_stiffness = material.shear_foundation * area
    shear_stiffness[~simulated] = 0.0
    gap = np.minimum(material.gap, 0.5 * wall_distance)
    walled = simulated & ~inside & (np.linalg.norm(normal, axis=1) > 0.5)
    gap = np.where(walled, gap, NO_WALL_GAP)
    normal[~walled] = 0.0
    ring_ptr, ring_nbr = vertex_rings(n, edges)
    added = _mass_scaling(mass, springs, stiffness, tissue_stiffness + shear_stiffness + material.muscle_stiffness,
                          simulated, material)
    if added.any():
        notes.append(f"mass scaling added {added.sum() * 1e3:.3g} g ({added.sum() / mass.sum():.2%}) to "
                     f"{int((added > 0).sum())} nodes")
    mass = mass + added
    jaw_carry = jaw_carriage(V, edges, ring_ptr, ring_nbr, bone, simulated, material)
    blended = (jaw_carry > 0) & (jaw_carry < 1)
    if blended.any():
        notes.append(f"{int(blended.sum())} nodes across the jaw's border follow it in part")
    return SkinNetwork(rest=V.copy(), faces=F.astype(np.int32), springs=springs, rest_length=rest_length,
                       stiffness=stiffness, kind=kind, area=area, depth=depth, mass=mass, added_mass=added,
                       anchor=anchor, bone=bone, wall=wall_point, no_teeth=no_teeth,
                       tissue_stiffness=tissue_stiffness, tissue_rest=np.linalg.norm(V - anchor, axis=1),
                       shear_stiffness=shear_stiffness, normal=normal, gap=gap, ring_ptr=ring_ptr, ring_nbr=ring_nbr,
                       simulated=simulated,
                       alpha=float(material.mass_damping), beta=float(material.stiffness_damping),
                       material=material, notes=notes, jaw_carry=jaw_carry)
