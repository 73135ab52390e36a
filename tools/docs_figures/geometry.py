"""Make the pictures of docs/geometry.md: ``python -m tools.docs_figures.geometry [--out DIR]``.

Writes ``geometry_loop_levels.png`` (a cube through Loop levels 0-3 and its limit surface),
``geometry_extraordinary.png`` (the smooth surface around valence-3 and valence-8 vertices, with
the control net), ``geometry_spline_tension.png`` (a tension sweep s = 0, 0.25, 0.5, 1) and
``geometry_arc_length.png`` (uniform-u samples against arc-length samples).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from jaxgfx.geometry.loop import loop_subdivide
from jaxgfx.geometry.mesh import cube, face_normals
from jaxgfx.geometry.spline import (
    arc_length_samples,
    cardinal_spline,
    cardinal_spline_derivative,
    pad_ends,
)

_LIGHT = np.array([0.4, -0.5, 0.75]) / np.linalg.norm([0.4, -0.5, 0.75])


def _shaded(ax, verts, faces, *, color=(0.55, 0.7, 0.9), edges=False, alpha=1.0):
    """Draw a mesh with per-face Lambert shading (matplotlib has no lighting of its own)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    verts = np.asarray(verts, np.float64)
    n = np.asarray(face_normals(verts, faces), np.float64)
    lambert = 0.25 + 0.75 * np.clip(n @ _LIGHT, 0.0, 1.0)
    rgb = np.clip(np.asarray(color)[None] * lambert[:, None], 0, 1)
    poly = Poly3DCollection(
        verts[faces],
        facecolors=np.concatenate([rgb, np.full((len(rgb), 1), alpha)], 1),
        edgecolors=(0.1, 0.1, 0.1, 0.35) if edges else rgb,  # face colour hides AA seams
        linewidths=0.3,
    )
    ax.add_collection3d(poly)


def _wire(ax, verts, faces, color="k", lw=0.8):
    verts = np.asarray(verts)
    seen = set()
    for f in np.asarray(faces).tolist():
        for a, b in zip(f, f[1:] + f[:1], strict=True):
            key = (min(a, b), max(a, b))
            if key not in seen:
                seen.add(key)
                ax.plot(*verts[[a, b]].T, color=color, lw=lw)


def _frame(ax, lim=1.0, elev=22, azim=-55):
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_zlim(-lim, lim)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()


def loop_levels(path: str) -> None:
    import matplotlib.pyplot as plt

    verts, faces = cube()
    fig = plt.figure(figsize=(12.5, 2.9))
    titles = ["control mesh (level 0)", "level 1", "level 2", "level 3", "limit of level 3"]
    for i, title in enumerate(titles):
        ax = fig.add_subplot(1, 5, i + 1, projection="3d")
        level = min(i, 3)
        v, f = loop_subdivide(verts, faces, iterations=level, limit=(i == 4))
        _shaded(ax, np.asarray(v), f, edges=level < 3)
        if i > 0:
            _wire(ax, verts, faces, color=(0.8, 0.2, 0.1), lw=0.6)
        _frame(ax, 1.0)
        ax.set_title(title, fontsize=10)
    fig.suptitle("Loop subdivision of the cube [-1, 1]^3 (red: control mesh)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _bipyramid(n: int, height: float = 1.0):
    ang = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], 1)
    verts = np.concatenate([ring, [[0, 0, height], [0, 0, -height]]])
    faces = [[i, (i + 1) % n, n] for i in range(n)] + [[(i + 1) % n, i, n + 1] for i in range(n)]
    return verts, np.array(faces)


def _zebra(ax, verts, faces, *, stripes=6.0):
    """Reflection-line ("zebra") stripes: a kink in the stripes shows a kink in the normals."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    n = np.asarray(face_normals(verts, faces), np.float64)
    band = np.floor(stripes * (n @ np.array([0.0, 0.6, 0.8]) + 1.0)) % 2
    rgb = np.where(band[:, None] > 0, [[0.12, 0.12, 0.12]], [[0.95, 0.95, 0.92]])
    ax.add_collection3d(
        Poly3DCollection(np.asarray(verts)[faces], facecolors=rgb, edgecolors="none")
    )


def extraordinary(path: str) -> None:
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7.5, 6.0))
    cases = [
        ("tetrahedron, vertex of valence 3", *_tetrahedron(), 0),
        ("octagonal bipyramid, apex of valence 8", *_bipyramid(8, 1.2), 8),
    ]
    for i, (title, verts, faces, vertex) in enumerate(cases):
        v, f = loop_subdivide(verts, faces, iterations=6, limit=True)
        v = np.asarray(v, np.float64)
        centre = v[vertex]  # old vertices keep their index: this is the extraordinary point
        # Keep the faces near that point only, and look at it from along its normal.
        radius = 0.35 * np.max(np.linalg.norm(v - v.mean(0), axis=1))
        near = np.all(np.linalg.norm(v[f] - centre, axis=2) < radius, axis=1)
        f = f[near]
        normal = (centre - v.mean(0)) / np.linalg.norm(centre - v.mean(0))
        elev = np.degrees(np.arcsin(np.clip(normal[2], -1, 1)))
        azim = np.degrees(np.arctan2(normal[1], normal[0]))
        for j, draw in enumerate([_shaded, _zebra]):
            ax = fig.add_subplot(2, 2, 2 * j + i + 1, projection="3d")
            if draw is _shaded:
                draw(ax, v, f, color=(0.9, 0.75, 0.5))
            else:
                draw(ax, v, f)
            ax.scatter(*centre, color="r", s=12, depthshade=False)
            for axis, c in zip("xyz", centre, strict=True):
                getattr(ax, f"set_{axis}lim")(c - 0.8 * radius, c + 0.8 * radius)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=elev - 25, azim=azim + 25)
            ax.set_axis_off()
            ax.set_title(
                title if j == 0 else "reflection lines (zebra stripes)",
                fontsize=9,
            )
    fig.suptitle(
        "Loop limit surface (6 levels, then limit positions) around an extraordinary vertex (red)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _tetrahedron():
    verts = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], np.float64)
    faces = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    return verts, faces


_CONTROL = np.array(
    [[0.0, 0.0], [1.0, 1.6], [2.2, 1.8], [2.6, 0.2], [3.8, -0.4], [4.6, 1.2], [5.8, 1.0]]
)


def spline_tension(path: str) -> None:
    import matplotlib.pyplot as plt

    pts = pad_ends(_CONTROL)
    u = np.linspace(0, len(_CONTROL) - 1, 600)
    fig, ax = plt.subplots(figsize=(8, 3.8))
    ax.plot(*_CONTROL.T, "--", color="0.6", lw=1, label="control polygon")
    for s, c in zip(
        [0.0, 0.25, 0.5, 1.0], ["#1b9e77", "#d95f02", "#7570b3", "#e7298a"], strict=True
    ):
        xy = np.asarray(cardinal_spline(pts, u, s=s))
        label = f"s = {s:g}" + (" (Catmull-Rom)" if s == 0.5 else "")
        ax.plot(*xy.T, color=c, lw=1.8, label=label)
        if s == 0.5:
            knots = np.arange(len(_CONTROL), dtype=np.float64)
            d = np.asarray(cardinal_spline_derivative(pts, knots, s=s))
            ax.quiver(*_CONTROL.T, *(0.35 * d).T, angles="xy", scale_units="xy", scale=1,
                      color=c, width=0.004)  # fmt: skip
    ax.plot(*_CONTROL.T, "ko", ms=5, zorder=5)
    ax.set_aspect("equal")
    ax.set_title(
        "Cardinal splines through the same points (ends padded by reflection); "
        "arrows: tangents s (p[i+1] - p[i-1]) at s = 1/2",
        fontsize=9,
    )
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def arc_length(path: str) -> None:
    import matplotlib.pyplot as plt

    pts = pad_ends(_CONTROL)
    n = 25
    fig, axes = plt.subplots(1, 2, figsize=(10, 2.8), sharey=True)
    dense = np.asarray(cardinal_spline(pts, np.linspace(0, 6, 600)))
    uniform = np.asarray(cardinal_spline(pts, np.linspace(0, 6, n)))
    equal = np.asarray(arc_length_samples(pts, n))
    for ax, samples, title in [
        (axes[0], uniform, f"{n} samples uniform in u"),
        (axes[1], equal, f"{n} samples uniform in arc length"),
    ]:
        ax.plot(*dense.T, color="0.7", lw=1)
        ax.plot(*samples.T, "o", ms=4, color="#7570b3")
        gaps = np.linalg.norm(np.diff(samples, axis=0), axis=1)
        ax.set_title(f"{title}: gap max/min = {gaps.max() / gaps.min():.2f}", fontsize=9)
        ax.set_aspect("equal")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=os.path.join("docs", "img"), help="output folder")
    args = parser.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    os.makedirs(args.out, exist_ok=True)
    for name, fn in [
        ("geometry_loop_levels.png", loop_levels),
        ("geometry_extraordinary.png", extraordinary),
        ("geometry_spline_tension.png", spline_tension),
        ("geometry_arc_length.png", arc_length),
    ]:
        path = os.path.join(args.out, name)
        fn(path)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
