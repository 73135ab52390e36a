"""Float64 numpy references for the exercises the library has no function for (yet).

Each is written independently of the solutions (loops and plain numpy, no JAX), so a solution is
still checked against a second implementation. When the library grows the function (a
``jaxgfx.raster`` rasterizer, ``jaxgfx.shadows``, ``jaxgfx.montecarlo``), the suite builder
switches to it; these stay as the fallback.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "edge", "barycentric", "covers", "rasterize", "ray_sphere", "in_frustum", "depth_map",
    "shadow_test", "pcf", "half_angle", "furnace_radiance", "linear_sky_irradiance",
    "uniform_hemisphere_moments",
    "linear_sky_uniform_std",
]


def edge(a, b, p) -> float:
    """E(a, b, p) = (b - a) x (p - a), the 2D cross product (positive: p left of a -> b)."""
    return float((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]))


def barycentric(tri, p) -> np.ndarray:
    v0, v1, v2 = (np.asarray(v, np.float64) for v in tri)
    area = edge(v0, v1, v2)
    if area == 0.0:
        return np.zeros(3)
    return np.array([edge(v1, v2, p), edge(v2, v0, p), edge(v0, v1, p)]) / area


def covers(tri, p) -> bool:
    """Pixel-centre coverage with the top-left rule (NDC, y up; see exercise 04)."""
    v = [np.asarray(x, np.float64) for x in tri]
    area = edge(v[0], v[1], v[2])
    if area == 0.0:
        return False
    if area < 0:
        v = [v[0], v[2], v[1]]
    for k in range(3):
        a, b = v[k], v[(k + 1) % 3]
        e = edge(a, b, p)
        if e > 0:
            continue
        if e == 0 and ((a[1] == b[1] and b[0] < a[0]) or b[1] < a[1]):
            continue
        return False
    return True


def rasterize(tris, colors, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Lecture notes Algorithm 1 with 'nearer' = smaller NDC z: pixel by pixel, triangle by
    triangle, strict comparison (ties keep the lower index)."""
    tris = np.asarray(tris, np.float64)
    colors = np.asarray(colors, np.float64)
    image = np.zeros((height, width, 3))
    depth = np.full((height, width), np.inf)
    for i in range(height):
        y = 1 - 2 * (i + 0.5) / height
        for j in range(width):
            x = 2 * (j + 0.5) / width - 1
            for t in range(len(tris)):
                tri2 = tris[t, :, :2]
                if not covers(tri2, (x, y)):
                    continue
                lam = barycentric(tri2, (x, y))
                zs = tris[t, :, 2]
                z = float(zs[0] + lam[1] * (zs[1] - zs[0]) + lam[2] * (zs[2] - zs[0]))
                if z < depth[i, j]:
                    depth[i, j] = z
                    image[i, j] = colors[t]
    return image, depth


def ray_sphere(o, d, c, r) -> float:
    """First t >= 0 with |o + t d - c| = r for a unit d; inf on a miss. Uses the stable form
    q = -(b + sign(b) sqrt(disc)), t = q and c'/q (no cancellation)."""
    o, d, c = (np.asarray(v, np.float64) for v in (o, d, c))
    oc = o - c
    b = float(d @ oc)
    cc = float(oc @ oc) - float(r) ** 2
    disc = b * b - cc
    if disc < 0:
        return math.inf
    q = -(b + math.copysign(math.sqrt(disc), b))
    roots = sorted([q, cc / q] if q != 0 else [0.0, 0.0])
    for t in roots:
        if t >= 0:
            return t
    return math.inf


def in_frustum(p) -> np.ndarray:
    p = np.asarray(p, np.float64)
    w = p[:, 3]
    return np.array([bool(wk > 0 and all(-wk <= p[k, a] <= wk for a in range(3))) for k, wk in enumerate(w)])


def _texel(size: int, uv) -> tuple[int, int]:
    return int(math.floor(float(uv[1]) * size)), int(math.floor(float(uv[0]) * size))


def depth_map(uv, depth, size: int) -> np.ndarray:
    m = np.full((size, size), np.inf)
    for (u, v), z in zip(np.asarray(uv, np.float64), np.asarray(depth, np.float64), strict=True):
        row, col = _texel(size, (u, v))
        if 0 <= row < size and 0 <= col < size:
            m[row, col] = min(m[row, col], z)
    return m


def shadow_test(m, uv, depth: float, bias: float) -> float:
    m = np.asarray(m, np.float64)
    size = m.shape[0]
    row, col = _texel(size, uv)
    if not (0 <= row < size and 0 <= col < size):
        return 1.0
    return 1.0 if depth <= m[row, col] + bias else 0.0


def pcf(m, uv, depth: float, bias: float, kernel: int) -> float:
    m = np.asarray(m, np.float64)
    size = m.shape[0]
    row, col = _texel(size, uv)
    if not (0 <= row < size and 0 <= col < size):
        return 1.0
    r = kernel // 2
    hits = []
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            rr = min(max(row + di, 0), size - 1)
            cc = min(max(col + dj, 0), size - 1)
            hits.append(1.0 if depth <= m[rr, cc] + bias else 0.0)
    return float(np.mean(hits))


def half_angle(f) -> np.ndarray:
    """acos(2^(-1/f)): where cos^f, the Phong lobe, is half its peak."""
    return np.arccos(np.power(2.0, -1.0 / np.asarray(f, np.float64)))


def furnace_radiance(albedo: float, emission: float, max_depth: int) -> float:
    """Le (1 + rho + ... + rho^(D-1)): each bounce inside the furnace sees the same emitting
    wall and loses a factor rho (the integral of (rho / pi) cos over the hemisphere)."""
    return float(emission) * sum(float(albedo) ** k for k in range(int(max_depth)))


def linear_sky_irradiance(normal, base: float, gradient) -> float:
    """E = integral over the hemisphere of (base + g . w) cos(theta) dw = pi base + (2 pi / 3) g . n.

    The hemisphere integrals: of cos(theta), pi; of (w . u) cos(theta), zero for u tangent (odd
    in the tangent coordinate) and 2 pi / 3 for u = n (the integral of cos^2 = 2 pi / 3).
    """
    n = np.asarray(normal, np.float64)
    return math.pi * float(base) + 2 * math.pi / 3 * float(np.asarray(gradient, np.float64) @ n)


def linear_sky_uniform_std(normal, base: float, gradient) -> float:
    """Standard deviation of one uniform-hemisphere sample ``Y = 2 pi L(w) cos(theta)`` of the
    irradiance under ``L(w) = base + g . w`` (:func:`linear_sky_irradiance` is its mean).

    ``E[Y^2] = 2 pi * integral of L^2 cos^2 dw``; with ``g = g_n n + g_t``: the integrals of
    cos^2, cos^3 and cos^4 over the hemisphere are 2 pi / 3, pi / 2 and 2 pi / 5, and that of
    ``(g_t . w)^2 cos^2`` is ``|g_t|^2 pi (1/3 - 1/5)`` (the odd terms vanish).
    """
    n = np.asarray(normal, np.float64)
    g = np.asarray(gradient, np.float64)
    b = float(base)
    g_n = float(g @ n)
    g_t2 = float(g @ g) - g_n * g_n
    second = 2 * math.pi * (b * b * 2 * math.pi / 3 + 2 * b * g_n * math.pi / 2
                            + g_n * g_n * 2 * math.pi / 5 + g_t2 * math.pi * 2 / 15)
    mean = linear_sky_irradiance(n, b, g)
    return math.sqrt(max(second - mean * mean, 0.0))


def uniform_hemisphere_moments() -> tuple[float, float]:
    """E[cos] and E[cos^2] for uniform directions (pdf 1 / (2 pi)): pi / (2 pi), (2 pi / 3) / (2 pi)."""
    return 0.5, 1.0 / 3.0
