"""Textures: bilinear and trilinear lookup, mipmaps, and the texture coordinates of every object.

Conventions (docs/textures.md):

- A texture is an ``(H, W, C)`` array of linear values, row 0 at the top of the image. Texture
  coordinates ``(u, v)`` run from 0 to 1 across it with ``u`` to the right and ``v`` up: row 0 is
  at ``v = 1`` (the OBJ and OpenGL convention). Texel ``(i, j)`` has its centre at
  ``u = (j + 0.5) / W``, ``v = 1 - (i + 0.5) / H``.
- Wrap: ``"repeat"`` (the texture tiles the plane; the scene default) or ``"clamp"`` (outside
  ``[0, 1]`` the edge texels continue).
- :func:`bilinear` blends the four texels whose centres surround ``(u, v)``.
- :func:`mipmaps` builds the pyramid by a box filter; :func:`trilinear` blends the two levels
  around the level of detail of a footprint (the OpenGL rule ``lambda = log2 rho``, with ``rho``
  the footprint's length in texels).

All lookups are differentiable in the texture (the gradient of a gather is a scatter-add) and in
``(u, v)`` (through the bilinear weights, piecewise linear; the texel choice is discrete).

Texture coordinates of the scene's objects (:func:`sphere_uv`, :func:`plane_uv`,
:func:`hit_uv`, :func:`scene_face_uvs`): a mesh's own ``uvs`` interpolated with the
barycentrics; a sphere's longitude and latitude; a bounded plane's square spans ``[0, 1]^2`` in
its tangent frame; an unbounded plane's ``(u, v)`` are its tangent-frame coordinates in world
units (so a repeat-wrapped texture tiles it once per unit).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .world import has_textures, textured_materials

__all__ = [
    "WRAPS",
    "bilinear",
    "mipmaps",
    "mip_level_sizes",
    "box_weights",
    "level_of_detail",
    "trilinear",
    "sphere_uv",
    "plane_uv",
    "has_textures",
    "textured_materials",
    "material_textures",
    "texture_factors",
    "fragment_factors",
    "apply_textures",
    "scene_face_uvs",
    "hit_uv",
    "screen_uv_derivatives",
    "pixel_spread",
    "hit_lod",
    "hit_factors",
]

WRAPS = ("repeat", "clamp")


def _check_wrap(wrap: str) -> None:
    if wrap not in WRAPS:
        raise ValueError(f"wrap must be one of {', '.join(map(repr, WRAPS))}, got {wrap!r}")


def _check_texture(texture, name: str = "texture") -> Array:
    """``texture`` as a float ``(H, W, C)`` array, or a ValueError naming it. Integers are cast:
    the lookups cast ``uv`` and the box weights to the texture's dtype, which would truncate them."""
    if jnp.ndim(texture) != 3:
        raise ValueError(f"{name} must have shape (H, W, C), got {jnp.shape(texture)}; "
                         "add a trailing axis for a one-channel texture: t[..., None]")
    if min(jnp.shape(texture)) < 1:
        raise ValueError(f"{name} must have at least one texel and channel, got shape "
                         f"{jnp.shape(texture)}")
    texture = jnp.asarray(texture)
    if not jnp.issubdtype(texture.dtype, jnp.floating):
        texture = texture.astype(jnp.result_type(float))
    return texture


def _wrap_index(i: Int[Array, "..."], n: int, wrap: str) -> Int[Array, "..."]:
    return jnp.mod(i, n) if wrap == "repeat" else jnp.clip(i, 0, n - 1)


def bilinear(
    texture: Float[Array, "H W C"], uv: Float[Array, "*S 2"], *, wrap: str = "repeat"
) -> Float[Array, "*S C"]:
    """Bilinear lookup of ``texture`` at texture coordinates ``uv`` (any leading shape).

    The continuous texel position is ``x = u W - 0.5`` (columns) and ``y = (1 - v) H - 0.5``
    (rows, row 0 at ``v = 1``), so a ``uv`` at a texel centre returns that texel exactly; the
    four texels around ``(x, y)`` are wrapped by ``wrap`` and blended by the fractional parts.
    """
    _check_wrap(wrap)
    texture = _check_texture(texture)
    height, width = texture.shape[0], texture.shape[1]
    uv = jnp.asarray(uv, texture.dtype)
    if uv.ndim < 1 or uv.shape[-1] != 2:
        raise ValueError(f"bilinear: uv must have shape (..., 2), got {uv.shape}")
    x = uv[..., 0] * width - 0.5
    y = (1.0 - uv[..., 1]) * height - 0.5
    x0, y0 = jnp.floor(x), jnp.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    # A non-finite uv (a miss carried through) would give an undefined integer index: use 0.
    x0 = jnp.where(jnp.isfinite(x0), x0, 0.0).astype(jnp.int32)
    y0 = jnp.where(jnp.isfinite(y0), y0, 0.0).astype(jnp.int32)
    c0, c1 = _wrap_index(x0, width, wrap), _wrap_index(x0 + 1, width, wrap)
    r0, r1 = _wrap_index(y0, height, wrap), _wrap_index(y0 + 1, height, wrap)
    top = texture[r0, c0] * (1.0 - fx) + texture[r0, c1] * fx
    bottom = texture[r1, c0] * (1.0 - fx) + texture[r1, c1] * fx
    return top * (1.0 - fy) + bottom * fy


def mip_level_sizes(height: int, width: int) -> tuple[tuple[int, int], ...]:
    """``((H, W), (H // 2, W // 2), ..., (1, 1))``, each side at least 1 (OpenGL's rule)."""
    sizes = [(height, width)]
    while sizes[-1] != (1, 1):
        h, w = sizes[-1]
        sizes.append((max(1, h // 2), max(1, w // 2)))
    return tuple(sizes)


@functools.lru_cache(maxsize=64)
def box_weights(n: int, m: int) -> np.ndarray:
    """``(m, n)`` weights of the box filter from ``n`` texels down to ``m``: output texel ``k``
    is the mean of the input over its footprint ``[k n / m, (k + 1) n / m)`` (input texels read
    as constant squares), so each weight is an overlap length over ``n / m``. For ``n = 2 m``
    that is the plain 2x2 average; for an odd ``n`` (``m = n // 2``) every output texel covers
    ``n / m`` input texels, the ones at the borders of its footprint in part: the whole texture
    is used and its mean is kept exactly at every level."""
    edges = np.arange(m + 1) * (n / m)
    lo, hi = edges[:-1, None], edges[1:, None]
    j = np.arange(n)[None, :]
    overlap = np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, None)
    w = overlap / (n / m)
    w.setflags(write=False)
    return w


def mipmaps(texture: Float[Array, "H W C"]) -> tuple[Float[Array, "h w C"], ...]:
    """The mipmap pyramid of ``texture``: level 0 is the texture, each next level is the box
    filter of the previous one (:func:`box_weights`) down to the sizes of
    :func:`mip_level_sizes`, ending at 1x1. Linear in the texture, so differentiable."""
    texture = _check_texture(texture)
    levels = [texture]
    for h, w in mip_level_sizes(texture.shape[0], texture.shape[1])[1:]:
        prev = levels[-1]
        wy = jnp.asarray(box_weights(prev.shape[0], h), texture.dtype)
        wx = jnp.asarray(box_weights(prev.shape[1], w), texture.dtype)
        levels.append(jnp.einsum("ai,ijc,bj->abc", wy, prev, wx))
    return tuple(levels)


def level_of_detail(
    duv_dx: Float[Array, "*S 2"], duv_dy: Float[Array, "*S 2"], size: tuple[int, int]
) -> Float[Array, "*S"]:
    """The OpenGL level of detail ``lambda = log2(rho)``, ``rho`` the longer of the footprint's
    two axes in level-0 texels (``rho = max(|(du/dx W, dv/dx H)|, |(du/dy W, dv/dy H)|)``);
    ``-inf``-safe: a zero footprint gives a large negative level (magnification: level 0)."""
    height, width = size
    scale = jnp.asarray([width, height], duv_dx.dtype)
    ax, ay = duv_dx * scale, duv_dy * scale
    rho2 = jnp.maximum(jnp.sum(ax * ax, -1), jnp.sum(ay * ay, -1))
    tiny = jnp.finfo(duv_dx.dtype).tiny
    return 0.5 * jnp.log2(jnp.maximum(rho2, tiny))


def trilinear(
    levels: tuple[Float[Array, "h w C"], ...], uv: Float[Array, "*S 2"], lod: Float[Array, "*S"],
    *, wrap: str = "repeat",
) -> Float[Array, "*S C"]:
    """Trilinear lookup: :func:`bilinear` in the two mipmap ``levels`` around ``lod`` (clamped to
    ``[0, len(levels) - 1]``), blended by its fractional part. ``lod`` is not differentiated
    (the level choice is a filter width, not a quantity to fit)."""
    lod = jnp.clip(jax.lax.stop_gradient(jnp.asarray(lod, levels[0].dtype)), 0.0, len(levels) - 1)
    lo = jnp.floor(lod)[..., None]
    frac = lod[..., None] - lo
    out = jnp.zeros(uv.shape[:-1] + (levels[0].shape[-1],), levels[0].dtype)
    # Each level is read where it is one of the two around lod (weight 1 - frac or frac); the
    # pyramid has few levels (log2 of the size), so all are looked up and masked.
    for k, level in enumerate(levels):
        w = jnp.where(lo == k, 1.0 - frac, 0.0) + jnp.where(lo + 1 == k, frac, 0.0)
        out = out + w * bilinear(level, uv, wrap=wrap)
    return out


# --------------------------------------------------------------------------------------------
# Texture coordinates of the scene's objects.


def _safe_atan2(y, x):
    # atan2 has an undefined gradient at (0, 0) (0 / 0): feed (0, 1) there and return 0.
    zero = (x == 0) & (y == 0)
    return jnp.where(zero, 0.0, jnp.arctan2(jnp.where(zero, 0.0, y), jnp.where(zero, 1.0, x)))


def sphere_uv(direction: Float[Array, "*S 3"]) -> Float[Array, "*S 2"]:
    """Longitude and latitude of a direction from the sphere's centre (need not be unit):
    ``u = 0.5 + atan2(x, z) / (2 pi)`` (``u = 0.5`` towards +z, growing towards +x),
    ``v = 0.5 + atan2(y, sqrt(x^2 + z^2)) / pi`` (``v = 1`` at the north pole, +y)."""
    x, y, z = direction[..., 0], direction[..., 1], direction[..., 2]
    rxz2 = x * x + z * z
    rxz = jnp.where(rxz2 > 0, jnp.sqrt(jnp.where(rxz2 > 0, rxz2, 1.0)), 0.0)  # sqrt'(0) = inf
    u = 0.5 + _safe_atan2(x, z) / (2 * math.pi)
    v = 0.5 + _safe_atan2(y, rxz) / math.pi
    return jnp.stack([u, v], -1)


def plane_uv(
    rel: Float[Array, "*S 3"], normal: Float[Array, "3"], tangent: Float[Array, "3"], size, bounded: bool
) -> Float[Array, "*S 2"]:
    """Texture coordinates on a plane, ``rel`` the point minus the plane's ``point``: with the
    tangent frame ``(t, b = n x t)``, a bounded plane's square gives ``((rel.t / size + 1) / 2,
    (rel.b / size + 1) / 2)``, so it spans ``[0, 1]^2``; an unbounded plane ``(rel.t, rel.b)``."""
    b = jnp.cross(normal, tangent)
    s, t = jnp.sum(rel * tangent, -1), jnp.sum(rel * b, -1)
    if bounded:
        s, t = 0.5 * (s / size + 1.0), 0.5 * (t / size + 1.0)
    return jnp.stack([s, t], -1)


# --------------------------------------------------------------------------------------------
# Materials with textures.


def material_textures(scene) -> dict:
    """``{material index: (diffuse_texture, emission_texture, wrap)}`` for the textured materials
    in use (indices into ``scene.material_names``; ``None`` for a kind a material lacks; ``wrap``
    the material's ``texture_wrap``, a string, so ``eqx.partition`` keeps it static)."""
    names = scene.material_names
    mats = scene.materials
    return {names.index(n): (mats[n].diffuse_texture, mats[n].emission_texture, mats[n].texture_wrap)
            for n in textured_materials(scene)}


def texture_factors(
    scene_or_textures, mat_idx: Int[Array, "*S"], uv: Float[Array, "*S 2"], lod=None,
) -> tuple[Float[Array, "*S 3"] | None, Float[Array, "*S 3"] | None]:
    """``(diffuse factor, emission factor)`` at points of materials ``mat_idx`` (indices into
    ``scene.material_names``) with texture coordinates ``uv``: the texture value where the
    material has that texture, 1 elsewhere; ``None`` when no material in use has that kind.
    The first argument is a scene or its :func:`material_textures`.

    With ``lod`` (a function of a texture's ``(height, width)`` giving the level of detail per
    point), a trilinear lookup in the mipmaps; without, a bilinear one in level 0. The texture
    is chosen by a chain of selects over the (few) textured materials."""
    textures = scene_or_textures
    if not isinstance(textures, dict):
        textures = material_textures(textures)
    out = []
    for kind in range(2):
        factor = None
        for index, pair in textures.items():
            tex = pair[kind]
            if tex is None:
                continue
            tex = jnp.asarray(tex, uv.dtype)
            wrap = pair[2]
            value = (bilinear(tex, uv, wrap=wrap) if lod is None
                     else trilinear(mipmaps(tex), uv, lod(tex.shape[:2]), wrap=wrap))
            if factor is None:
                factor = jnp.ones(uv.shape[:-1] + (3,), uv.dtype)
            factor = jnp.where((mat_idx == index)[..., None], value, factor)
        out.append(factor)
    return out[0], out[1]


def sphere_faces(scene) -> np.ndarray:
    """``(F,)`` bool, static: which faces of :func:`jaxgfx.tessellate.scene_triangles` belong to
    a sphere, whose corner uvs (:func:`scene_face_uvs`) run past ``u = 1`` across the seam."""
    from .scene._types import Sphere
    from .tessellate import face_objects

    return np.asarray([isinstance(o, Sphere) for o in scene.objects], bool)[face_objects(scene)]


def wrap_seam(uv: Float[Array, "*S 2"], on_sphere: Array) -> Float[Array, "*S 2"]:
    """``u`` taken modulo 1 where ``on_sphere``: a face across a sphere's seam has its small-u
    corners lifted by 1 (so ``u`` interpolates continuously), which a ``"repeat"`` lookup reads
    right and a ``"clamp"`` one would read as the last texel column; a sphere's longitude is
    in ``[0, 1)``, as the tracers compute it."""
    u = jnp.where(on_sphere, uv[..., 0] - jnp.floor(uv[..., 0]), uv[..., 0])
    return jnp.stack([u, uv[..., 1]], -1)


def fragment_factors(scene, face_material: Int[Array, " F"], fragments):
    """The texture factors of the rasterizer's fragments (faces of
    :func:`jaxgfx.tessellate.scene_triangles`): ``uv`` from the fragment's barycentrics and its
    face's corner uvs (:func:`scene_face_uvs`), perspective-correct as the barycentrics are.
    For an image of fragments ``(H, W)`` the lookup is trilinear, its level of detail from the
    screen-space derivatives of ``uv`` (:func:`screen_uv_derivatives`, neighbours on the same
    object, periodic on spheres); other shapes get bilinear lookups in level 0."""
    from .tessellate import face_objects

    tri = jnp.maximum(fragments.tri_id, 0)
    corners = scene_face_uvs(scene)[tri]  # (*S, 3, 2)
    uv = jnp.einsum("...k,...kc->...c", fragments.bary.astype(corners.dtype), corners)
    lod = None
    spheres = jnp.asarray(sphere_faces(scene))[tri]
    if fragments.tri_id.ndim == 2:
        objects = jnp.asarray(face_objects(scene))[tri]
        dx, dy = screen_uv_derivatives(uv, jnp.where(fragments.mask, objects, -1), periodic=spheres)
        lod = functools.partial(level_of_detail, dx, dy)
    return texture_factors(scene, face_material[tri], wrap_seam(uv, spheres), lod)


def apply_textures(mat, diffuse_factor, emission_factor):
    """A material of per-point arrays with its ``diffuse`` and ``emission`` multiplied by the
    factors of :func:`texture_factors` (``None``: unchanged): a ``jaxgfx.scene.Material`` of
    ``(..., 3)`` arrays, or the tracers' ``jaxgfx._core.bsdf.Mat`` of ``V3``. Only the colours
    change: the probabilities of choosing a lobe stay those of the base material, which keeps
    the path tracer unbiased (each sampled direction's weight uses the pdf it was drawn with)."""
    from ._core.vec import V3

    core = hasattr(mat, "_replace")
    changes = {}
    for name, factor in (("diffuse", diffuse_factor), ("emission", emission_factor)):
        if factor is not None:
            base = getattr(mat, name)
            changes[name] = base.times(V3.of(factor)) if core else base * factor
    if not changes:
        return mat
    return mat._replace(**changes) if core else dataclasses.replace(mat, **changes)


def scene_face_uvs(scene) -> Float[Array, "F 3 2"]:
    """Texture coordinates at the corners of every face of :func:`jaxgfx.tessellate.scene_triangles`
    (same order), for the rasterizers to interpolate with the fragments' barycentrics.

    Meshes: their ``uvs`` (zeros without). Bounded planes: ``(0, 0), (1, 0), (1, 1), (0, 1)`` at
    the square's corners. Unbounded planes: the tangent-frame coordinates of the corners of their
    tessellation (exact, since uv is linear on the plane). Spheres: the longitude and latitude of the
    icosphere's vertices, with a face that straddles the seam ``u = 0 = 1`` given ``u + 1`` on
    its small-``u`` corners and a pole corner the mean ``u`` of the other two; interpolated
    linearly across each face, which is the documented approximation of the rasterizers on
    spheres (exact at vertices; the tracers use the exact longitude and latitude)."""
    from .scene._types import Mesh, Plane, Sphere
    from .tessellate import _plane as plane_triangles
    from .tessellate import _unit_icosphere, sphere_level

    dt = scene.dtype
    out = []
    for o in scene.objects:
        if isinstance(o, Sphere):
            unit, faces = _unit_icosphere(sphere_level(scene, o))
            out.append(jnp.asarray(_sphere_corner_uvs(unit, faces), dt))
        elif isinstance(o, Plane):
            if o.bounded:
                corners = jnp.asarray([[0, 0], [1, 0], [1, 1]] + [[0, 0], [1, 1], [0, 1]], dt)
                out.append(corners.reshape(2, 3, 2))
            else:
                # The tessellation's own corners (uv is linear on the plane, so exact).
                points, _, faces = plane_triangles(scene, o)
                uv = plane_uv(points - o.point, o.normal, o.tangent, o.size, False)
                out.append(uv[faces].astype(dt))
        elif isinstance(o, Mesh):
            nf = int(o.faces.shape[0])
            out.append(jnp.zeros((nf, 3, 2), dt) if o.uvs is None else jnp.asarray(o.uvs, dt))
    if not out:
        return jnp.zeros((0, 3, 2), dt)
    return jnp.concatenate(out)


def _sphere_corner_uvs(unit: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per-corner longitude/latitude of an icosphere (see :func:`scene_face_uvs`), numpy."""
    x, y, z = unit[:, 0], unit[:, 1], unit[:, 2]
    u = 0.5 + np.arctan2(x, z) / (2 * np.pi)
    v = 0.5 + np.arctan2(y, np.hypot(x, z)) / np.pi
    cu, cv = u[faces].copy(), v[faces]
    pole = np.hypot(x, z)[faces] < 1e-9
    # A face across the seam has corners near u = 0 and near u = 1: lift the small ones by 1.
    live = np.where(pole, np.nan, cu)
    span = np.nanmax(live, axis=1) - np.nanmin(live, axis=1)
    seam = span > 0.5
    cu = np.where(seam[:, None] & (cu < 0.5) & ~pole, cu + 1.0, cu)
    # A pole has no longitude: give it the mean of the face's other corners.
    others = np.where(pole, np.nan, cu)
    mean = np.nanmean(others, axis=1)
    cu = np.where(pole, mean[:, None], cu)
    return np.stack([cu, cv], -1)


def hit_uv(lay, world, h, p) -> Float[Array, "*S 2"]:
    """Texture coordinates at the tracers' hit ``h`` at ``p`` (core ``V3`` layout): the
    analogue of :func:`jaxgfx._core.intersect.geometric_normal` for ``uv``. Meshes interpolate
    ``world.triangle_uvs`` with the hit's barycentrics ``(1 - u - v, u, v)``."""
    from ._core.vec import V3

    dtype = p.x.dtype
    zero = jnp.zeros_like(p.x)
    uv_u, uv_v = zero, zero
    for k in range(lay.n_spheres):
        rel = p - V3.of(world.sphere_center[k])
        s = sphere_uv(jnp.stack([rel.x, rel.y, rel.z], -1))
        on = h.obj == k
        uv_u, uv_v = jnp.where(on, s[..., 0], uv_u), jnp.where(on, s[..., 1], uv_v)
    for k in range(lay.n_planes):
        rel = p - V3.of(world.plane_point[k])
        s = plane_uv(jnp.stack([rel.x, rel.y, rel.z], -1), world.plane_normal[k], world.plane_tangent[k],
                     world.plane_size[k], lay.plane_bounded[k])
        on = h.obj == lay.n_spheres + k
        uv_u, uv_v = jnp.where(on, s[..., 0], uv_u), jnp.where(on, s[..., 1], uv_v)
    if lay.mesh_ranges and getattr(world, "triangle_uvs", None) is not None:
        c = world.triangle_uvs[h.tri].astype(dtype)
        w0 = 1.0 - h.u - h.v
        m = c[..., 0, :] * w0[..., None] + c[..., 1, :] * h.u[..., None] + c[..., 2, :] * h.v[..., None]
        on = h.obj >= lay.first_mesh
        uv_u, uv_v = jnp.where(on, m[..., 0], uv_u), jnp.where(on, m[..., 1], uv_v)
    return jnp.stack([uv_u, uv_v], -1)


def screen_uv_derivatives(
    uv: Float[Array, "H W 2"], surface: Int[Array, "H W"], *, periodic=False,
) -> tuple[Float[Array, "H W 2"], Float[Array, "H W 2"]]:
    """Screen-space derivatives ``(d uv / dx, d uv / dy)`` per pixel (``x`` along a row, ``y``
    down the image) from its neighbours: along each axis the shorter of the forward and backward
    differences to a neighbour on the same ``surface`` (an object id per pixel, -1 for none),
    0 where neither neighbour is. The shorter one because a texture seam (a sphere's
    ``u = 0 = 1``, a mesh's atlas) jumps on one side of a pixel only. Where ``periodic`` (a
    bool, or one per pixel: the rasterizer sets it on spheres) each difference is taken modulo 1
    into ``[-0.5, 0.5]`` (with repeat wrap ``uv`` and ``uv + 1`` are the same texel), so that a
    seam crossed on both sides (a pixel along a sphere's seam whose neighbours above and below
    lie on either side of it) is not read as a footprint of a whole texture; a true footprint
    of more than half the texture per pixel (a sphere a few pixels wide) is then
    under-estimated. Not differentiated: the derivatives only choose a filter width."""
    def axis_diff(axis):
        n = uv.shape[axis]
        fwd = jnp.roll(uv, -1, axis) - uv
        bwd = uv - jnp.roll(uv, 1, axis)
        if periodic is not False:
            wrap = jnp.asarray(periodic)[..., None] if jnp.ndim(periodic) else periodic
            fwd = jnp.where(wrap, fwd - jnp.round(fwd), fwd)
            bwd = jnp.where(wrap, bwd - jnp.round(bwd), bwd)
        idx = jnp.arange(n)
        shape = [1, 1]
        shape[axis] = n
        idx = idx.reshape(shape)
        ok_f = (surface >= 0) & (jnp.roll(surface, -1, axis) == surface) & (idx < n - 1)
        ok_b = (surface >= 0) & (jnp.roll(surface, 1, axis) == surface) & (idx > 0)
        lf = jnp.where(ok_f, jnp.sum(fwd * fwd, -1), jnp.inf)
        lb = jnp.where(ok_b, jnp.sum(bwd * bwd, -1), jnp.inf)
        d = jnp.where((lf <= lb)[..., None], fwd, bwd)
        return jnp.where((ok_f | ok_b)[..., None], d, 0.0)

    uv = jax.lax.stop_gradient(uv)
    return axis_diff(1), axis_diff(0)


# --------------------------------------------------------------------------------------------
# The tracers: a footprint per hit, and the textured material of a hit.


def pixel_spread(camera, height: int) -> Float[Array, ""]:
    """The angle one pixel subtends at the image centre, ``2 tan(fov_y / 2) / height`` or
    ``1 / fy`` with intrinsics (the spread of a ray cone, Akenine-Moller et al. 2019, "Texture
    level of detail strategies for real-time ray tracing"); for an orthographic camera, the
    width of one pixel in world units (a beam of constant width)."""
    return camera.pixel_pitch(height)


def _uv_density(lay, world, h, p):
    """``(du/ds, dv/ds)``: texture coordinates per world unit along the surface at the hit (the
    longer axis of the map's local scale): spheres ``1 / (2 pi r cos(latitude))`` and
    ``1 / (pi r)``, bounded planes ``1 / (2 size)``, unbounded planes 1, triangles
    ``sqrt(uv area / world area)``."""
    from ._core.vec import V3

    one = jnp.ones_like(p.x)
    du, dv = one, one
    for k in range(lay.n_spheres):
        rel = p - V3.of(world.sphere_center[k])
        r = world.sphere_radius[k]
        rxz2 = rel.x * rel.x + rel.z * rel.z
        cos_lat = jnp.sqrt(jnp.maximum(rxz2, 0.0)) / r
        on = h.obj == k
        du = jnp.where(on, 1.0 / (2 * math.pi * r * jnp.maximum(cos_lat, 1e-3)), du)
        dv = jnp.where(on, 1.0 / (math.pi * r), dv)
    for k in range(lay.n_planes):
        on = h.obj == lay.n_spheres + k
        if lay.plane_bounded[k]:
            s = 1.0 / (2.0 * world.plane_size[k])
            du, dv = jnp.where(on, s, du), jnp.where(on, s, dv)
    if lay.mesh_ranges and getattr(world, "triangle_uvs", None) is not None:
        tri, c = world.triangles[h.tri], world.triangle_uvs[h.tri]
        e1, e2 = tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :]
        cr = jnp.cross(e1, e2)
        area_w = jnp.sum(cr * cr, -1)  # (2 area)^2
        f1, f2 = c[..., 1, :] - c[..., 0, :], c[..., 2, :] - c[..., 0, :]
        area_uv = jnp.abs(f1[..., 0] * f2[..., 1] - f1[..., 1] * f2[..., 0])  # 2 area
        ratio = area_uv / jnp.sqrt(jnp.maximum(area_w, jnp.finfo(p.x.dtype).tiny))
        s = jnp.sqrt(ratio)
        on = h.obj >= lay.first_mesh
        du, dv = jnp.where(on, s, du), jnp.where(on, s, dv)
    return du, dv


def hit_lod(lay, world, h, p, cos_view, eye, spread):
    """A function ``size -> level of detail`` for the tracers' hit ``h`` at ``p``: the ray cone
    of width ``spread * |p - eye|`` (the distance from the camera, a lower bound of the path's
    length after mirrors, so reflections are never blurred more than the cone would), stretched
    by ``1 / |cos|`` of the view angle on the surface, in texels of a ``size`` texture.
    ``eye = None`` (an orthographic camera) gives the constant width ``spread``."""
    from ._core.vec import V3

    if eye is None:  # orthographic: the beam keeps its width
        width = spread / jnp.maximum(jnp.abs(cos_view), 1e-3)
    else:
        to_eye = p - V3.of(eye)
        dist = jnp.sqrt(jnp.maximum(to_eye.dot(to_eye), 0.0))
        width = spread * dist / jnp.maximum(jnp.abs(cos_view), 1e-3)
    du, dv = _uv_density(lay, world, h, p)
    width, du, dv = (jax.lax.stop_gradient(x) for x in (width, du, dv))
    tiny = jnp.finfo(p.x.dtype).tiny

    def lod(size):
        height, w = size
        rho = width * jnp.maximum(du * w, dv * height)
        return jnp.log2(jnp.maximum(rho, tiny))

    return lod


def hit_factors(scene, lay, world, h, p, *, cos_view=None, spread=None):
    """The texture factors (:func:`texture_factors`) at the tracers' hit ``h`` at ``p`` (core
    ``V3`` layout), with each texture's level of detail from :func:`hit_lod` when ``cos_view``
    and ``spread`` are given, else bilinear in level 0."""
    from ._core.layout import material_index

    uv = hit_uv(lay, world, h, p)
    mat_idx = material_index(lay, h.obj)
    lod = None
    if spread is not None:
        eye = None if scene.camera.orthographic else scene.camera.position
        lod = hit_lod(lay, world, h, p, cos_view, eye, spread)
    return texture_factors(scene, mat_idx, uv, lod)
