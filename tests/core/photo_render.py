"""Photos of a textured mesh from known cameras, for the texture tests and `bench texture`: an independent renderer
(screen-space rasterisation with a face-id z-buffer and perspective-correct UV interpolation, the texture read per
pixel) - the opposite direction to the bake, which goes from each texel to the photos.

Conventions as core.texture.atlas: textures (res, res, 3) sRGB with row 0 at v = 0; photos (h, w, 3) sRGB, row 0 at
the top, pixel (i, j) covering [i, i + 1] x [j, j + 1] of the camera's pixel coordinates.
"""

import math

import numba
import numpy as np

from mimetic.core.texture.atlas import linear_to_srgb, srgb_to_linear
from mimetic.core.texture.calibration import PhotoCamera


def look_at(eye, target, focal, size, name="photo"):
    """A camera at `eye` looking at `target` (head frame, m), upright: image x right, y down (toward the head's -z),
    the principal point at the image centre; size (width, height) px, focal in px."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    K = np.array([[focal, 0, size[0] / 2], [0, focal, size[1] / 2], [0, 0, 1.0]])
    return PhotoCamera(name, (int(size[0]), int(size[1])), K, R, -R @ eye)


@numba.njit(cache=True)
def _raster(uvs, z, faces, width, height):
    """Face id (h, w) and perspective-correct barycentrics (h, w, 3) of the nearest face at each pixel centre."""
    depth = np.full((height, width), np.inf)
    fid = np.full((height, width), -1, np.int64)
    bary = np.zeros((height, width, 3))
    for k in range(faces.shape[0]):
        a, b, c = faces[k, 0], faces[k, 1], faces[k, 2]
        if z[a] <= 0 or z[b] <= 0 or z[c] <= 0:
            continue
        x0, y0, x1, y1, x2, y2 = uvs[a, 0], uvs[a, 1], uvs[b, 0], uvs[b, 1], uvs[c, 0], uvs[c, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0:
            continue
        for j in range(max(int(math.floor(min(y0, y1, y2))), 0), min(int(math.ceil(max(y0, y1, y2))), height)):
            py = j + 0.5
            for i in range(max(int(math.floor(min(x0, x1, x2))), 0), min(int(math.ceil(max(x0, x1, x2))), width)):
                px = i + 0.5
                w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
                w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
                w2 = 1.0 - w0 - w1
                if w0 < 0 or w1 < 0 or w2 < 0:
                    continue
                q0, q1, q2 = w0 / z[a], w1 / z[b], w2 / z[c]
                s = q0 + q1 + q2
                d = 1.0 / s
                if d < depth[j, i]:
                    depth[j, i] = d
                    fid[j, i] = k
                    bary[j, i, 0], bary[j, i, 1], bary[j, i, 2] = q0 / s, q1 / s, q2 / s
    return fid, bary


def _bilinear(tex, u, v):
    """Texture (res, res, c) at UV (k,) (v up, texel centres at (i + 0.5) / res), clamped at the border."""
    res = tex.shape[0]
    x = np.clip(u * res - 0.5, 0, res - 1)
    y = np.clip(v * res - 0.5, 0, res - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), res - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), res - 2)
    ax, ay = (x - x0)[:, None], (y - y0)[:, None]
    return ((1 - ay) * ((1 - ax) * tex[y0, x0] + ax * tex[y0, x0 + 1])
            + ay * ((1 - ax) * tex[y0 + 1, x0] + ax * tex[y0 + 1, x0 + 1]))


def render(vertices, faces, uv, texture, camera, supersample=2, background=(0.05, 0.05, 0.05), exposure=1.0,
           tint=(1.0, 1.0, 1.0), extra=()):
    """The photo `camera` takes of the mesh (vertices (n, 3) m, faces (m, 3), uv (m, 3, 2)) wearing `texture`
    (sRGB, row 0 at v = 0), unlit (the texture's colour as is), averaged over supersample^2 samples per pixel in
    linear light, times exposure and tint (per channel). extra: further (vertices, faces, rgb) opaque occluders in a
    flat sRGB colour. Returns (h, w, 3) float sRGB, row 0 at the top."""
    w, h = camera.image_size
    s = int(supersample)
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    UVc = np.asarray(uv, float)
    parts = [(V, F, None)] + [(np.asarray(v, float), np.asarray(f, np.int64), rgb) for v, f, rgb in extra]
    allv = np.concatenate([p[0] for p in parts])
    offsets = np.cumsum([0] + [len(p[0]) for p in parts])
    allf = np.concatenate([p[1] + o for p, o in zip(parts, offsets[:-1])])
    owner = np.concatenate([np.full(len(p[1]), i) for i, p in enumerate(parts)])
    pix, z = camera.project(allv)
    fid, bary = _raster(np.ascontiguousarray(pix * s), z, allf, w * s, h * s)
    tex_lin = srgb_to_linear(texture)
    out = np.tile(srgb_to_linear(np.asarray(background, np.float32)), (h * s, w * s, 1)).astype(np.float64)
    hit = fid >= 0
    fh = fid[hit]
    own = owner[fh]
    mesh = own == 0
    b = bary[hit][mesh]
    uvf = UVc[fh[mesh]]
    u = (b[:, :, None] * uvf).sum(axis=1)
    col = np.empty((len(fh), 3))
    col[mesh] = _bilinear(tex_lin, u[:, 0], u[:, 1])
    for i, (_, _, rgb) in enumerate(parts[1:], start=1):
        col[own == i] = srgb_to_linear(np.asarray(rgb, np.float32))
    out[hit] = col
    out = out.reshape(h, s, w, s, 3).mean(axis=(1, 3)) * exposure * np.asarray(tint)
    return linear_to_srgb(out)


def synthetic_texture(res, seed=0):
    """A known texture (res, res, 3) sRGB with detail at several scales: smooth colour fields, a 32-texel checker
    of moderate contrast and a few sharp-edged spots."""
    rng = np.random.default_rng(seed)
    y, x = (np.mgrid[0:res, 0:res] + 0.5) / res
    img = np.empty((res, res, 3))
    for ch in range(3):
        f = rng.uniform(1.5, 4.0, 2)
        ph = rng.uniform(0, 2 * np.pi, 2)
        img[:, :, ch] = 0.45 + 0.2 * np.sin(2 * np.pi * f[0] * x + ph[0]) * np.cos(2 * np.pi * f[1] * y + ph[1])
    checker = ((np.floor(x * res / 32) + np.floor(y * res / 32)) % 2) * 2 - 1
    img += 0.08 * checker[:, :, None]
    for _ in range(40):
        cx, cy, r = rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0.005, 0.03)
        spot = (x - cx) ** 2 + (y - cy) ** 2 < r * r
        img[spot] = rng.uniform(0.1, 0.9, 3)
    return np.clip(img, 0, 1).astype(np.float32)


def psnr(a, b, mask):
    """PSNR (dB) between two sRGB images (h, w, 3) in [0, 1] over mask (h, w)."""
    d = (np.asarray(a, float) - np.asarray(b, float))[mask]
    return float(10 * np.log10(1.0 / max(np.mean(d * d), 1e-12)))


def lps_uv_head(shared_data):
    """The shared Lee Perry-Smith mesh with its production UV layout (heads/leeperrysmith_uv.glb) in the head frame:
    vertices (n, 3) m (401.97 mm wide, as the mm scan), faces (m, 3), uv (m, 3, 2). The file's vertices are split at
    the UV seams, as glTF stores them."""
    import trimesh

    m = trimesh.load(str(shared_data / "heads" / "leeperrysmith_uv.glb"), force="mesh", process=False)
    v = np.asarray(m.vertices, float)
    v *= 0.40197 / float(np.ptp(v[:, 0]))
    # glTF: +Y up, the face toward +Z; the head frame: +Z up, the face toward -Y.
    V = np.column_stack([v[:, 0], -v[:, 2], v[:, 1]])
    F = np.asarray(m.faces, np.int64)
    return V, F, np.asarray(m.visual.uv, float)[F]


def ring_of_cameras(centre, names=("front", "left", "right", "back"), distance=0.7, focal=1600.0, size=(600, 800)):
    """Cameras around a head at `centre` (m): front, the two sides a little forward, and the back, all slightly
    above the centre, looking at it."""
    eyes = {"front": (0, -1, 0.07), "left": (0.86, -0.5, 0.07), "right": (-0.86, -0.5, 0.07), "back": (0, 1, 0.14),
            "above": (0, -0.5, 0.86), "below": (0, -0.7, -0.7), "front_left": (0.6, -0.8, 0.1),
            "front_right": (-0.6, -0.8, 0.1), "profile_left": (1, 0.05, 0.07), "profile_right": (-1, 0.05, 0.07)}
    return [look_at(centre + distance * np.asarray(eyes[n]) / np.linalg.norm(eyes[n]), centre, focal, size, n)
            for n in names]


def clicks(V, F, cam, rng, n=20, noise=1.0, misclick=60.0, named=None):
    """Simulated clicks on a photo: n surface points the camera sees (the `named` ones, name -> (3,) m, first when
    given and seen, then vertices spread at random), their pixels with Gaussian noise of `noise` px, and pair 4 off
    by `misclick` px (a PhotoPoints)."""
    from mimetic.core.geometry.mesh import vertex_normals
    from mimetic.core.texture.calibration import PhotoPoints
    from mimetic.core.texture.visibility import visible_vertices

    N = vertex_normals(V, F)
    seen_v = visible_vertices(V, F, N, cam)
    labels, X = [], []
    if named:
        # A named point counts as seen when its nearest vertex is.
        for k, x in named.items():
            near = int(np.argmin(np.linalg.norm(V - x, axis=1)))
            if seen_v[near] and len(X) < n:
                labels.append(k)
                X.append(np.asarray(x, float))
    pool = np.flatnonzero(seen_v)
    for i in rng.choice(pool, n - len(X), replace=False):
        labels.append(f"v{i}")
        X.append(V[i])
    X = np.array(X)
    x, _ = cam.project(X)
    x = x + rng.normal(0, noise, x.shape)
    x[3] += misclick * np.array([0.6, 0.8])
    w, h = cam.image_size
    return PhotoPoints(cam.name, None, labels, X, np.clip(x, 0, [w, h]))
