"""The generic eyeball (paper §4.1): a sclera sphere with a corneal cap, its iris texture, and its placement (§4.3).

The eyeball is built at the origin looking along -Y (the reference frame's forward); the caller places it at
``reference.EYE_CENTER_L`` / ``EYE_CENTER_R`` with the location and uniform scale from :func:`place_eye`.

Dimensions (adult averages):
- eyeball radius ``reference.EYE_RADIUS`` = 12 mm (axial length ~24 mm; Bekerman, Gottlieb & Vaiman 2014,
  "Variations in eyeball diameters of the healthy adults", J. Ophthalmol. 2014:503645);
- anterior corneal radius of curvature 7.8 mm (Le Grand full theoretical eye; Gullstrand's exact eye uses 7.7 mm);
- horizontal visible iris diameter ("white to white") 11.7 mm (Rüfer, Schröder & Erb 2005, Cornea 24(3):259-261,
  11.71 +- 0.42 mm);
- photopic pupil diameter 3-4 mm (a texture parameter; the paper animates the pupil size).

The cornea sphere is placed so that it meets the sclera sphere exactly on the limbus (the iris circle), which puts the
corneal apex ~1.1 mm in front of the sclera sphere — the "~1 mm proud" bulge.

UV layout (shared by :func:`build_eyeball` and :func:`iris_texture`): orthographic projection of the front (-Y)
hemisphere along the view axis onto the unit square, u = 0.5 + 0.5 x / R, v = 0.5 + 0.5 z / R. The cornea apex is at
(0.5, 0.5), the iris is the disc of radius 0.5 * 5.85 / 12 around it, and +u is the subject's left (+X), +v is up.
The back hemisphere maps onto the rim circle (plain sclera in the texture). The mapping is continuous: no UV seam
anywhere on the front.
"""

from typing import Any, cast

import numpy as np
import numpy.typing as npt

from ..errors import MimeticError
from ..geometry.mesh import TriMesh
from .reference import EYE_RADIUS

CORNEA_RADIUS = 0.0078       # m, anterior corneal curvature (Le Grand)
IRIS_DIAMETER = 0.0117       # m, visible iris / limbus diameter (Rüfer et al. 2005)
LIMBUS_BLEND = 0.0006        # m, width of the smooth blend between cornea and sclera (the limbal sulcus is soft)

IRIS_COLOURS = ("blue", "green", "brown")

# The cornea centre lies on the view axis at distance _CORNEA_OFFSET in front of the eye centre, chosen so that the
# cornea sphere cuts the sclera sphere on the limbus circle (radius IRIS_DIAMETER / 2).
_LIMBUS_AXIAL = np.sqrt(EYE_RADIUS ** 2 - (IRIS_DIAMETER / 2) ** 2)
_CORNEA_OFFSET = _LIMBUS_AXIAL - np.sqrt(CORNEA_RADIUS ** 2 - (IRIS_DIAMETER / 2) ** 2)
CORNEA_PROTRUSION = _CORNEA_OFFSET + CORNEA_RADIUS - EYE_RADIUS   # m, ~1.1 mm beyond the sclera sphere


def surface_radius(alpha: npt.ArrayLike) -> np.ndarray:
    """Distance (metres, unit scale) from the eye centre to the surface along directions at polar angle alpha
    (radians, any shape) from -Y, the eye's forward axis; same shape as alpha.

    The sclera sphere and the cornea sphere combined by a smooth maximum, so the limbus has no crease.
    """
    alpha = np.asarray(alpha, dtype=np.float64)
    s = _CORNEA_OFFSET * np.sin(alpha)
    disc = CORNEA_RADIUS ** 2 - s ** 2
    # Ray from the eye centre hits the cornea sphere at t = c cos(a) + sqrt(Rc^2 - c^2 sin^2(a)) (front root only).
    cornea = np.where(disc > 0, _CORNEA_OFFSET * np.cos(alpha) + np.sqrt(np.maximum(disc, 0.0)), 0.0)
    k = LIMBUS_BLEND
    diff = np.abs(cornea - EYE_RADIUS)
    # Polynomial smooth max: exact outside the blend band, C1 inside it.
    return np.maximum(cornea, EYE_RADIUS) + np.maximum(k - diff, 0.0) ** 2 / (4 * k)


def _polar_rings(n_rings):
    """(n_rings,) polar angles (rad) of the latitude rings, strictly between 0 and pi, denser over the cornea."""
    limbus = np.arcsin(IRIS_DIAMETER / 2 / EYE_RADIUS)
    n_front = max(3, int(round(n_rings * 0.45)))
    # Over the cornea: evenly in angle up to just beyond the limbus so the bulge and the blend are resolved.
    front = np.linspace(0, limbus * 1.25, n_front + 1)[1:]
    back = np.linspace(limbus * 1.25, np.pi, n_rings - n_front + 2)[1:-1]
    return np.concatenate([front, back])


def _eye_uv(vertices):
    """(n, 2) float64 UV of eyeball vertices (m), the orthographic front projection described in the module doc.

    Back-hemisphere vertices are pushed onto the rim circle; the back pole itself is handled per corner by the caller.
    """
    xz = vertices[:, [0, 2]]
    rho = np.linalg.norm(xz, axis=1)
    front = vertices[:, 1] <= 0
    scale = np.where(front, 1.0 / EYE_RADIUS, 1.0 / np.maximum(rho, 1e-300))
    # The blended limbus can poke a hair outside R in projection; keep UVs inside the rim circle.
    scale = np.minimum(scale, 1.0 / np.maximum(rho, 1e-300))
    return 0.5 + 0.5 * xz * scale[:, None]


def build_eyeball(resolution: int = 32) -> TriMesh:
    """The eyeball at the origin looking along -Y: closed, outward CCW, per-corner UVs for :func:`iris_texture`.

    resolution: segments around the view axis (>= 8); the number of latitude rings follows (~0.6 x).
    Returns a TriMesh: vertices (n, 3) float64 metres, faces (m, 3), uv (m, 3, 2) float32. attributes["apex"] is the
    index of the corneal apex vertex, attributes["limbus_radius"] the iris radius (m).
    Default resolution gives 1216 triangles (16 -> 320, 24 -> 672).
    """
    n_seg = int(resolution)
    if n_seg < 8:
        raise MimeticError(f"eyeball resolution must be at least 8 segments, got {resolution}")
    n_rings = max(5, int(round(n_seg * 0.6)))
    alphas = _polar_rings(n_rings)
    phis = np.linspace(0, 2 * np.pi, n_seg, endpoint=False)
    a, p = np.meshgrid(alphas, phis, indexing="ij")                 # (rings, segs)
    r = surface_radius(a)
    # Polar axis is -Y; azimuth measured in the XZ plane from +X toward +Z.
    ring = np.stack([r * np.sin(a) * np.cos(p), -r * np.cos(a), r * np.sin(a) * np.sin(p)], axis=-1)
    apex = np.array([[0.0, -surface_radius(0.0), 0.0]])
    back = np.array([[0.0, EYE_RADIUS, 0.0]])
    vertices = np.concatenate([apex, ring.reshape(-1, 3), back])
    n_r = len(alphas)
    idx = 1 + np.arange(n_r * n_seg).reshape(n_r, n_seg)
    nxt = np.roll(idx, -1, axis=1)
    faces = []
    # Winding: with polar axis -Y and azimuth from +X to +Z, (pole, next, this) faces outward at the front cap.
    faces.append(np.stack([np.zeros(n_seg, int), nxt[0], idx[0]], axis=1))
    for i in range(n_r - 1):
        faces.append(np.stack([idx[i], nxt[i], nxt[i + 1]], axis=1))
        faces.append(np.stack([idx[i], nxt[i + 1], idx[i + 1]], axis=1))
    back_i = len(vertices) - 1
    faces.append(np.stack([idx[-1], nxt[-1], np.full(n_seg, back_i)], axis=1))
    faces = np.concatenate(faces).astype(np.int32)
    _orient_outward(vertices, faces)

    uv_v = _eye_uv(vertices)
    uv = uv_v[faces]                                              # (m, 3, 2)
    # At the back pole the projection is undefined; give that corner the rim point at the face's own azimuth.
    at_back = faces == back_i
    rows = np.nonzero(at_back.any(axis=1))[0]
    for f in rows:
        others = vertices[faces[f][~at_back[f]]][:, [0, 2]].mean(axis=0)
        uv[f][at_back[f]] = 0.5 + 0.5 * others / np.linalg.norm(others)
    return TriMesh(vertices, faces, "eyeball", uv.astype(np.float32),
                   {"apex": 0, "limbus_radius": IRIS_DIAMETER / 2})


def _orient_outward(vertices, faces):
    """Flip all faces in place if the closed mesh's signed volume is negative (the winding above is by construction,
    this guards a sign slip in the azimuth convention)."""
    v = vertices[faces]
    vol = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6
    if vol < 0:
        faces[:] = faces[:, ::-1]


# Colour families as linear-ish RGB in [0, 1]: (stroma base, light fibres, dark outer ring, pupillary zone).
# Blue irides are a scattering effect over a thin, pigment-poor stroma (grey-blue fibres); green ones have a little
# lipochrome, usually showing as an amber collarette; brown ones are melanin-dense with fine darker fibres.
_PALETTES = {
    "blue": ((0.27, 0.42, 0.62), (0.58, 0.70, 0.84), (0.10, 0.16, 0.28), (0.42, 0.50, 0.56)),
    "green": ((0.30, 0.45, 0.26), (0.55, 0.66, 0.40), (0.10, 0.18, 0.10), (0.55, 0.45, 0.20)),
    "brown": ((0.33, 0.18, 0.08), (0.52, 0.32, 0.15), (0.12, 0.06, 0.03), (0.24, 0.12, 0.05)),
}


def _periodic_noise(rng, shape, sigma):
    """(shape) float64 smooth noise in [0, 1], periodic in both axes: white noise low-passed with an anisotropic
    Gaussian in the Fourier domain (sigma in cells per axis). Periodicity keeps the iris free of an angular seam."""
    white = rng.standard_normal(shape)
    f0 = np.fft.fftfreq(shape[0])[:, None]
    f1 = np.fft.fftfreq(shape[1])[None, :]
    kernel = np.exp(-2 * np.pi ** 2 * ((f0 * sigma[0]) ** 2 + (f1 * sigma[1]) ** 2))
    n = np.real(np.fft.ifft2(np.fft.fft2(white) * kernel))
    n -= n.min()
    return n / max(n.max(), 1e-12)


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def iris_texture(colour: str = "blue", size: int = 512, pupil_mm: float = 3.5, seed: int = 0) -> np.ndarray:
    """The eye's colour texture for the UV layout of :func:`build_eyeball`: (size, size, 4) float32 RGBA in [0, 1].

    Rows run bottom to top (row 0 is v = 0, Blender's pixel order), columns left to right (u). Layers, inside out:
    black pupil (diameter pupil_mm), a dark pupillary ruff, the pupillary zone and collarette, the ciliary zone with
    radial fibres and darker crypts in the chosen colour family, a dark limbal ring, then off-white sclera with faint
    red vessels that thicken toward the rim (the periphery of the visible eye, as in a real eye).
    colour: one of IRIS_COLOURS. pupil_mm: 1.5-8 mm.
    """
    if colour not in _PALETTES:
        raise MimeticError(f"unknown iris colour {colour!r}; choose one of {', '.join(IRIS_COLOURS)}")
    size = int(size)
    if size < 32:
        raise MimeticError(f"iris texture size must be at least 32 pixels, got {size}")
    if not 1.5 <= pupil_mm <= 8.0:
        raise MimeticError(f"pupil diameter must be between 1.5 and 8 mm, got {pupil_mm}")
    import cv2

    rng = np.random.default_rng(seed)
    base, light, dark, inner = (np.array(c) for c in _PALETTES[colour])
    c = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(c, c)                                   # rows = v, columns = u
    du, dv = u - 0.5, v - 0.5
    rho = np.hypot(du, dv) / 0.5 * EYE_RADIUS * 1e3            # mm from the view axis, in the front projection
    theta = np.arctan2(dv, du)
    r_pupil = pupil_mm / 2
    r_iris = IRIS_DIAMETER / 2 * 1e3

    # Polar-space noise fields (radius bins x angle bins), sampled by (rho, theta): periodic in angle.
    n_t = 720
    t_idx = ((theta + np.pi) / (2 * np.pi) * n_t) % n_t
    r_rel = np.clip((rho - r_pupil) / (r_iris - r_pupil), 0, 1)   # 0 at pupil margin, 1 at limbus
    r_idx = r_rel * 126

    def sample(field):
        return cv2.remap(field.astype(np.float32), t_idx.astype(np.float32), r_idx.astype(np.float32),
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)

    fibres = sample(_periodic_noise(rng, (128, n_t), (6.0, 0.9)))      # long radially, thin across: stroma fibres
    fibres2 = sample(_periodic_noise(rng, (128, n_t), (14.0, 2.5)))
    crypts = sample(_periodic_noise(rng, (128, n_t), (7.0, 4.0)))
    wobble = sample(_periodic_noise(rng, (128, n_t), (40.0, 8.0)))

    # Collarette: the wavy boundary between pupillary and ciliary zones, about a third of the way out.
    collarette = 0.33 + 0.10 * (wobble - 0.5)
    pupillary = 1.0 - _smoothstep(collarette - 0.06, collarette + 0.06, r_rel)
    f = 0.6 * fibres + 0.4 * fibres2
    iris = base[None, None] * (0.6 + 0.8 * f[..., None])
    iris = iris + (light - base)[None, None] * np.clip(f - 0.55, 0, 1)[..., None] * 1.6
    iris = iris * (1 - pupillary[..., None]) + (inner[None, None] * (0.65 + 0.7 * f[..., None])) * pupillary[..., None]
    # Crypts: darker lens-shaped pits, mostly in the ciliary zone just outside the collarette.
    pits = _smoothstep(0.68, 0.85, crypts) * _smoothstep(collarette, collarette + 0.1, r_rel) * (1 - r_rel ** 4)
    iris = iris * (1 - 0.35 * pits[..., None])
    # Outer ciliary zone darkens into the limbal ring.
    ring = _smoothstep(0.72, 1.0, r_rel)
    iris = iris * (1 - ring[..., None]) + dark[None, None] * ring[..., None]
    # Pupillary ruff: a thin dark brown rim at the pupil margin.
    ruff = np.exp(-((rho - r_pupil - 0.12) / 0.12) ** 2)
    iris = iris * (1 - 0.6 * ruff[..., None]) + np.array([0.10, 0.06, 0.04]) * 0.6 * ruff[..., None]

    # Sclera: off-white, slightly warmer toward the rim, with faint red vessels growing toward the periphery.
    sclera = np.empty((size, size, 3))
    warm = _smoothstep(r_iris + 1.0, EYE_RADIUS * 1e3, rho)
    sclera[:] = np.array([0.93, 0.92, 0.89])
    sclera = sclera * (1 - 0.25 * warm[..., None]) + np.array([0.90, 0.78, 0.74]) * 0.25 * warm[..., None]
    veins = np.zeros((size, size), np.float32)
    px_per_mm = size / 2 / (EYE_RADIUS * 1e3)
    for _ in range(26):
        # Each vessel starts at the rim and wanders inward with smoothly varying curvature, thinning as it goes;
        # some fork once part-way.
        ang = rng.uniform(0, 2 * np.pi)
        paths = [(ang, EYE_RADIUS * 1e3 * 0.99, rng.uniform(0.8, 1.5), r_iris + rng.uniform(1.0, 4.0))]
        while paths:
            ang, rad, width, stop = paths.pop()
            pts, turn = [], rng.normal(0, 0.01)
            while rad > stop:
                pts.append((0.5 * size + np.cos(ang) * rad * px_per_mm, 0.5 * size + np.sin(ang) * rad * px_per_mm))
                turn = 0.9 * turn + rng.normal(0, 0.012)
                ang += turn
                rad -= 0.3
                if width > 0.9 and rng.random() < 0.02:
                    paths.append((ang, rad, width * 0.6, stop + rng.uniform(0.5, 2.0)))
            for k in range(len(pts) - 1):
                w = width * (1 - 0.6 * k / len(pts)) * size / 512
                # A one-channel image takes its colour as a plain number (OpenCV makes it a Scalar); the stubs
                # only know the Sequence form, hence the cast.
                cv2.line(veins, tuple(np.round(np.array(pts[k]) * 16).astype(int)),
                         tuple(np.round(np.array(pts[k + 1]) * 16).astype(int)),
                         cast(Any, float(1 - 0.8 * k / len(pts))), max(1, int(round(w))), cv2.LINE_AA, shift=4)
    veins = cv2.GaussianBlur(veins, (0, 0), max(0.6, size / 700))
    # Vessels fade out before the very rim: the rim colour is what the back hemisphere shows, it must be plain.
    vein_w = 0.40 * veins * _smoothstep(r_iris + 0.5, r_iris + 3.0, rho) * (1 - _smoothstep(11.2, 11.8, rho))
    sclera = sclera * (1 - vein_w[..., None]) + np.array([0.72, 0.16, 0.14]) * vein_w[..., None]

    # Compose: sclera outside the limbus (soft 0.35 mm transition), iris inside, pupil in the middle.
    limbus = _smoothstep(r_iris - 0.35, r_iris + 0.15, rho)
    rgb = iris * (1 - limbus[..., None]) + sclera * limbus[..., None]
    pupil = 1 - _smoothstep(r_pupil - 0.08, r_pupil + 0.08, rho)
    rgb = rgb * (1 - pupil[..., None]) + np.array([0.012, 0.010, 0.012]) * pupil[..., None]
    out = np.ones((size, size, 4), np.float32)
    out[..., :3] = np.clip(rgb, 0, 1)
    return out


def place_eye(center: npt.ArrayLike, skull_affine: npt.ArrayLike) -> tuple[np.ndarray, float]:
    """An eye's placement under the reference-skull affine (paper §4.3: eyes are only uniformly scaled).

    center: (3,) eye centre in the reference frame (m). skull_affine: (4, 4) affine taking the reference frame to the
    head. Returns (location (3,) float64 m, uniform_scale float): the affine applied to the centre, and the cube root
    of |det| of its 3x3 part (the scale that preserves the eye's volume).
    """
    a = np.asarray(skull_affine, dtype=np.float64)
    if a.shape != (4, 4):
        raise MimeticError(f"skull affine must be a 4x4 matrix, got shape {a.shape}")
    c = np.asarray(center, dtype=np.float64).reshape(-1)
    if c.shape != (3,):
        raise MimeticError(f"eye centre must be a 3-vector, got shape {np.shape(center)}")
    det = np.linalg.det(a[:3, :3])
    if not np.isfinite(det) or abs(det) < 1e-12:
        raise MimeticError("skull affine is singular (its 3x3 part has zero determinant); cannot scale the eyes")
    location = a[:3, :3] @ c + a[:3, 3]
    return location, float(np.cbrt(abs(det)))
