"""Make the pictures of docs/raster.md: ``python -m tools.docs_figures.raster [--out DIR]``.

* ``raster_hard_soft.png``: the default scene through ``raster`` and ``soft`` (and ``raytrace``).
* ``raster_sigma.png``: soft silhouettes of a sphere for sigma = 1e-2 .. 1e-5, and the hard mask.
* ``raster_topleft.png``: overdraw of a mesh whose vertices and edges lie on pixel centres: 1
  everywhere inside (top-left rule), next to a rule that counts centres on edges for both sides.
* ``raster_clip.png``: a floor that passes under and behind the camera, clipped at the near plane.
* ``raster_antialias.png``: a flat white box through ``raster``, ``raster`` + ``antialias``, and
  each one's derivative of the image with respect to the box's x position (forward mode).
* ``raster_clipspace.png``: random clip-space triangles (mixed signs of w, crossing the near and
  far planes): what the rasterizer draws, and where a clip-z depth test would differ from it.

``python -m tools.docs_figures.raster --only antialias clipspace`` makes just those two.
"""

from __future__ import annotations

import argparse
import os

import jax.numpy as jnp
import numpy as np


def _save(fig, path):
    fig.savefig(path, dpi=80, bbox_inches="tight")
    print("wrote", path, os.path.getsize(path) // 1024, "KB")


def _srgb(img):
    img = np.clip(np.asarray(img), 0, 1)
    return np.where(img <= 0.0031308, 12.92 * img, 1.055 * img ** (1 / 2.4) - 0.055)


def hard_soft(out):
    import matplotlib.pyplot as plt

    from jaxgfx.render import render
    from jaxgfx.scene import load_scene

    fig, axes = plt.subplots(1, 3, figsize=(9, 3.2))
    for ax, method in zip(axes, ("raster", "soft", "raytrace"), strict=True):
        s = load_scene("default", overrides={"render": {"method": method, "width": 160, "height": 120,
                                                        "sigma": 3e-4, "gamma": 1e-3}})
        ax.imshow(_srgb(render(s)))
        ax.set_title(method, fontsize=9)
        ax.axis("off")
    _save(fig, os.path.join(out, "raster_hard_soft.png"))


def sigma_sweep(out):
    import matplotlib.pyplot as plt

    from jaxgfx.geometry.mesh import icosphere
    from jaxgfx.raster import rasterize
    from jaxgfx.soft import soft_silhouette
    from jaxgfx.transforms import look_at, perspective_fov

    v, f = icosphere(2)
    m = perspective_fov(40.0, 1.0, 0.1, 10.0) @ look_at(jnp.asarray([0.0, 0, 3]), jnp.zeros(3),
                                                         jnp.asarray([0.0, 1, 0]))
    clip = jnp.concatenate([jnp.asarray(v, jnp.float32), jnp.ones((len(v), 1))], 1) @ m.T
    sigmas = (1e-2, 1e-3, 1e-4, 1e-5)
    fig, axes = plt.subplots(1, len(sigmas) + 1, figsize=(10, 2.3))
    for ax, s in zip(axes, sigmas, strict=False):
        ax.imshow(np.asarray(soft_silhouette(clip, f, height=64, width=64, sigma=s)), cmap="gray", vmin=0, vmax=1)
        ax.set_title(f"sigma = {s:g}", fontsize=8)
        ax.axis("off")
    axes[-1].imshow(np.asarray(rasterize(clip, f, height=64, width=64).tri_id >= 0), cmap="gray")
    axes[-1].set_title("hard", fontsize=8)
    axes[-1].axis("off")
    _save(fig, os.path.join(out, "raster_sigma.png"))


def top_left(out):
    import matplotlib.pyplot as plt

    from jaxgfx.raster import overdraw

    h = w = 16
    # A 4x4 grid of 3-pixel cells from the centre (2.5, 2.5), alternating diagonals.
    xs = 2.5 + 3 * np.arange(5)
    verts = np.array([[x, y] for y in xs for x in xs])
    faces = []
    for b in range(4):
        for a in range(4):
            v00 = b * 5 + a
            v10, v01, v11 = v00 + 1, v00 + 5, v00 + 6
            faces += [[v00, v10, v11], [v00, v11, v01]] if (a + b) % 2 else [[v00, v10, v01], [v10, v11, v01]]
    faces = np.array(faces, np.int32)
    ndc = np.stack([2 * verts[:, 0] / w - 1, 1 - 2 * verts[:, 1] / h], 1)
    clip = jnp.asarray(np.concatenate([ndc, np.zeros((len(ndc), 1)), np.ones((len(ndc), 1))], 1), jnp.float32)
    count = np.asarray(overdraw(clip, faces, height=h, width=w))
    # "Inclusive" rule for comparison: a centre on an edge counts for every triangle touching it.
    px, py = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    incl = np.zeros((h, w), int)
    for fa in faces:
        a, b, c = verts[fa]
        e = [(q[0] - p[0]) * (py - p[1]) - (q[1] - p[1]) * (px - p[0]) for p, q in ((a, b), (b, c), (c, a))]
        incl += ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))
    fig, axes = plt.subplots(1, 2, figsize=(6.5, 3.2))
    for ax, img, title in ((axes[0], count, "top-left rule"), (axes[1], incl, "inclusive edges")):
        ax.imshow(img, cmap="viridis", vmin=0, vmax=max(3, img.max()))
        for i in range(h):
            for j in range(w):
                if img[i, j]:
                    ax.text(j, i, str(img[i, j]), ha="center", va="center", fontsize=6, color="w")
        ax.triplot(verts[:, 0] - 0.5, verts[:, 1] - 0.5, faces, color="r", lw=0.6)
        ax.set_title(f"{title}: max {img.max()}", fontsize=9)
        ax.axis("off")
    _save(fig, os.path.join(out, "raster_topleft.png"))


def clipping(out):
    import matplotlib.pyplot as plt

    from jaxgfx.render import render
    from jaxgfx.scene import load_scene

    d = {
        "render": {"method": "raster", "width": 160, "height": 100, "background": [0.2, 0.3, 0.5]},
        "camera": {"position": [0, 0.3, 0], "target": [0, 0.1, -1], "up": [0, 1, 0], "fov_y": 70, "near": 0.1, "far": 50},
        "lights": [{"type": "directional", "direction": [0.3, -1, -0.2], "color": [1, 1, 1]}],
        "materials": {"floor": {"diffuse": [0.7, 0.7, 0.6]}, "red": {"diffuse": [0.8, 0.2, 0.1]}},
        # A big bounded floor whose corners are behind the camera, and a triangle fan above it.
        "objects": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "tangent": [1, 0, 0],
                     "size": 20.0, "material": "floor"},
                    {"type": "sphere", "center": [0.4, 0.3, -2.0], "radius": 0.3, "material": "red"}],
    }
    img = render(load_scene(d))
    fig, ax = plt.subplots(figsize=(4, 2.6))
    ax.imshow(_srgb(img))
    ax.set_title("floor corners behind the camera, near-clipped", fontsize=8)
    ax.axis("off")
    _save(fig, os.path.join(out, "raster_clip.png"))


def antialias(out):
    import jax
    import matplotlib.pyplot as plt

    from jaxgfx.bench.fit import box_scene
    from jaxgfx.raster import antialias as aa
    from jaxgfx.raster import rasterize, vertex_stage, view_projection
    from jaxgfx.scene import load_scene
    from jaxgfx.tessellate import scene_triangles

    d = box_scene(size=40)
    d["render"]["method"] = "raster"
    scene = load_scene(d)
    pos0, _, faces, _ = scene_triangles(scene, with_normals=False)
    rot = jnp.asarray([[0.9, -0.3, 0.3], [0.4, 0.85, -0.3], [-0.15, 0.4, 0.9]], pos0.dtype)
    rot = jnp.linalg.qr(rot)[0] * jnp.sign(jnp.diag(jnp.linalg.qr(rot)[1]))
    m = view_projection(scene)

    def image(dx, smooth):
        clip = vertex_stage(pos0 @ rot.T + jnp.asarray([dx, 0.0, 0.0], pos0.dtype), m)
        fr = rasterize(clip, faces, height=40, width=40)
        col = jnp.where(fr.mask[..., None], 1.0, 0.0).astype(clip.dtype) + 0 * fr.bary[..., :1]
        return aa(col, fr, clip, faces)[..., 0] if smooth else col[..., 0]

    panels = []
    for smooth in (False, True):
        val, tan = jax.jvp(lambda x, s=smooth: image(x, s), (jnp.float32(0.0),), (jnp.float32(1.0),))
        panels += [(val, f"{'antialias' if smooth else 'raster'}", "gray", 0, 1),
                   (tan, "d image / d x" + ("" if smooth else " (all 0)"), "RdBu", -20, 20)]
    fig, axes = plt.subplots(1, 4, figsize=(10, 2.7))
    for ax, (img, title, cmap, lo, hi) in zip(axes, panels, strict=True):
        ax.imshow(np.asarray(img), cmap=cmap, vmin=lo, vmax=hi, interpolation="nearest")
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    _save(fig, os.path.join(out, "raster_antialias.png"))


def clip_space(out):
    import matplotlib.pyplot as plt

    from jaxgfx.raster import rasterize

    rng = np.random.default_rng(11)
    n, h, w_px = 36, 48, 64
    w = rng.uniform(-1.5, 3.0, (n, 3))
    xy = rng.uniform(-1.6, 1.6, (n, 3, 2)) * np.abs(w)[..., None] + rng.normal(0, 0.3, (n, 3, 2))
    z = rng.uniform(-1.6, 1.6, (n, 3)) * np.abs(w) + rng.normal(0, 0.3, (n, 3))
    clip = np.concatenate([xy, z[..., None], w[..., None]], -1).reshape(-1, 4).astype(np.float32)
    faces = np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    ours = rasterize(jnp.asarray(clip), jnp.asarray(faces), height=h, width=w_px)
    # The same coverage with clip-space z compared instead of NDC z/w: right only for geometry
    # from one projection matrix, wrong here where z and w are unrelated.
    zkey = rasterize(jnp.asarray(clip), jnp.asarray(faces), height=h, width=w_px, depth_key="clip_z")
    tid, tz = np.asarray(ours.tri_id), np.asarray(zkey.tri_id)
    cmap = plt.get_cmap("tab20")
    fig, axes = plt.subplots(1, 3, figsize=(10, 2.8))
    for ax, img, title in ((axes[0], tid, "rasterize (OpenGL's rules)"),
                           (axes[1], tz, "clip-z depth test"),
                           (axes[2], (tid != tz).astype(float), f"differ: {int((tid != tz).sum())} px")):
        rgb = cmap((img % 20) / 20.0)[..., :3] * (img >= 0)[..., None] if img.dtype != float else img
        ax.imshow(rgb, interpolation="nearest", cmap=None if img.dtype != float else "gray")
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    _save(fig, os.path.join(out, "raster_clipspace.png"))


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--out", default="docs/img")
    p.add_argument("--only", nargs="+", choices=sorted(_FIGURES), help="make only these figures")
    a = p.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    for name in a.only or list(_FIGURES):
        _FIGURES[name](a.out)


_FIGURES = {"topleft": top_left, "sigma": sigma_sweep, "clip": clipping, "hard_soft": hard_soft,
            "antialias": antialias, "clipspace": clip_space}

if __name__ == "__main__":
    main()
