"""Texture mapping of the hard rasterizer against OpenGL (Mesa llvmpipe through moderngl/EGL).

OpenGL is the outside reference for what docs/textures.md describes: perspective-correct
interpolation of uv, the texel-centre convention with ``v`` up (texture row 0 at ``v = 1``), the
bilinear lookup with repeat and clamp wrap, the mipmap pyramid, the trilinear blend and its
level of detail ``lambda = log2(rho)``, and the textured Phong colour. All inputs are random,
textures are float32 (``dtype="f4"``) so that no 8-bit quantisation enters, and every image is
64x64 or smaller.

Row order: a texture array of the library has row 0 at ``v = 1`` (the top of the image file);
OpenGL's first row of texel data lies at ``t = 0``. So the documented relation is
``library(texture, uv) == OpenGL(texture uploaded with its rows reversed, uv)``, which is how
every texture is handed to OpenGL here (and one check shows the unreversed upload disagrees).

What OpenGL leaves to the implementation, and how it is bounded here (llvmpipe only: other
drivers filter with fixed-point weights and other level-of-detail approximations, so the module
skips them rather than widen its tolerances):

- the filter that builds mipmaps (``glGenerateMipmap``: "no particular filter algorithm is
  required"): compared for power-of-two sides only, where Mesa uses the 2x2 box that the
  library documents; for odd sides the library documents its own exact box integral, which
  Mesa does not use, and every trilinear check uploads the library's own levels to OpenGL;
- the level of detail of implicit-derivative lookups: llvmpipe computes
  ``lambda = 0.5 * fastlog2(rho^2)``, the piecewise-linear ``log2`` (exponent plus mantissa
  minus one), which is at most ``FASTLOG2_ERR / 2`` below ``0.5 * log2(rho^2)``, and it takes
  one level of detail per 2x2 quad from differences inside the quad. Those checks read OpenGL's
  own level of detail (``textureQueryLod``), confirm that its colour is the library's trilinear
  lookup at that level, and bound the difference of the two levels of detail by the fastlog2
  error plus the spread of the finite-difference footprints in the pixel's 3x3 neighbourhood.

Spheres: OpenGL draws the library's icosphere and computes the documented longitude and
latitude exactly per fragment; the library's interpolated corner uvs agree to the documented
approximation with repeat wrap. With clamp wrap they do not (an expected failure): the seam
faces' corners lifted to ``u + 1`` are read through the clamp, as the last texel column.

GL_NEAREST and GL_MIRRORED_REPEAT have no counterpart in the library (its lookups are bilinear
or trilinear, its wraps ``repeat`` and ``clamp``): nearest sampling is compared only where the
two must agree (at and around texel centres), and a mirrored wrap is checked to be refused.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

moderngl = pytest.importorskip("moderngl")

import jaxgfx  # noqa: E402
import jaxgfx.transforms as T  # noqa: E402
from jaxgfx.raster import interpolate, rasterize, view_projection  # noqa: E402
from jaxgfx.scene import SceneError  # noqa: E402
from jaxgfx.tessellate import face_objects, scene_triangles  # noqa: E402
from jaxgfx.texture import (  # noqa: E402
    bilinear,
    level_of_detail,
    mipmaps,
    screen_uv_derivatives,
    trilinear,
)

# Compiling is most of this module's time (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

H = W = 64
EPS = 2.0**-24  # float32 unit round-off
# max over x in [1, 2) of log2(x) - (x - 1), at x = 1 / ln 2: how far the piecewise-linear
# log2 of llvmpipe falls below log2.
FASTLOG2_ERR = math.log2(1 / math.log(2)) - (1 / math.log(2) - 1)  # 0.0861
N_TRI = 8  # every rasterized input has 8 triangles: one compiled library rasterizer for all


@pytest.fixture(scope="module")
def ctx():
    try:
        c = moderngl.create_standalone_context(backend="egl")
    except Exception as err:  # no EGL on this machine
        pytest.skip(f"no OpenGL context: {err}")
    renderer = c.info["GL_RENDERER"]
    if "llvmpipe" not in renderer:
        c.release()
        pytest.skip(f"tolerances are those of Mesa llvmpipe's float32 sampling, got {renderer}")
    yield c
    c.release()


# --- OpenGL side -----------------------------------------------------------------------------

def gl_texture(ctx, levels, *, wrap="repeat", mipmapped=True):
    """A float32 RGB texture from the library's level arrays (row 0 at v = 1): each level's rows
    reversed, since OpenGL's first row is at t = 0. One level: GL_LINEAR, no mipmaps; several:
    the library's own pyramid in the levels (GL_LINEAR_MIPMAP_LINEAR)."""
    base = np.asarray(levels[0], np.float32)
    tex = ctx.texture((base.shape[1], base.shape[0]), 3, np.ascontiguousarray(base[::-1]).tobytes(), dtype="f4")
    if len(levels) > 1:
        tex.build_mipmaps()  # allocates every level; each is then overwritten
        for k, lev in enumerate(levels[1:], 1):
            tex.write(np.ascontiguousarray(np.asarray(lev, np.float32)[::-1]).tobytes(), level=k)
    minify = moderngl.LINEAR_MIPMAP_LINEAR if mipmapped and len(levels) > 1 else moderngl.LINEAR
    tex.filter = (minify, moderngl.LINEAR)
    tex.repeat_x = tex.repeat_y = wrap == "repeat"  # GL_REPEAT, else GL_CLAMP_TO_EDGE
    tex.anisotropy = 1.0
    return tex


def _framebuffer(ctx, depth):
    fbo = ctx.framebuffer(color_attachments=[ctx.texture((W, H), 4, dtype="f4")],
                          depth_attachment=ctx.depth_renderbuffer((W, H)) if depth else None)
    fbo.use()
    return fbo


def gl_lookup(ctx, tex, inputs, body):
    """One fragment per texel of ``inputs`` ((h, w, 4) float32): a full-screen pass whose
    fragment shader reads its inputs ``d`` with texelFetch and runs ``body`` (sampler ``tex``,
    output ``c``). Returns the (h, w, 4) outputs in the same layout as ``inputs``."""
    h, w, _ = inputs.shape
    assert (h, w) == (H, W)
    prog = ctx.program(
        vertex_shader="#version 410\nin vec2 p; void main() { gl_Position = vec4(p, 0, 1); }",
        fragment_shader="#version 410\nuniform sampler2D tex; uniform sampler2D data; out vec4 c;\n"
                        "void main() { vec4 d = texelFetch(data, ivec2(gl_FragCoord.xy), 0); " + body + " }")
    data = ctx.texture((w, h), 4, np.ascontiguousarray(inputs, np.float32).tobytes(), dtype="f4")
    data.filter = (moderngl.NEAREST, moderngl.NEAREST)
    tex.use(0)
    data.use(1)
    prog["tex"].value, prog["data"].value = 0, 1
    vbo = ctx.buffer(np.array([-1, -1, 1, -1, 1, 1, -1, -1, 1, 1, -1, 1], "f4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "2f", "p")])
    fbo = _framebuffer(ctx, depth=False)
    fbo.clear(0.0, 0.0, 0.0, 0.0)
    vao.render()
    out = np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(h, w, 4)
    for obj in (vao, vbo, fbo, data, prog):
        obj.release()
    return out


_DRAW_VS = """#version 410
in vec4 clip; in vec2 uv; in vec3 pos; in vec3 nrm;
out vec2 v_uv; out vec3 v_pos; out vec3 v_nrm;
void main() { v_uv = uv; v_pos = pos; v_nrm = nrm; gl_Position = clip; }"""


def gl_draw(ctx, clip, uv, body, *, tex=None, pos=None, nrm=None, uniforms=None):
    """Triangles (three rows of ``clip`` each, per-corner ``uv``, world ``pos`` and ``nrm``)
    with the depth test; the fragment shader runs ``body`` (inputs v_uv, v_pos, v_nrm, sampler
    tex; output c, whose alpha is set to gl_PrimitiveID). Returns (H, W, 4) with row 0 at the
    top, as the library's images; alpha -1 where nothing was drawn."""
    n = len(clip)
    pos = np.zeros((n, 3)) if pos is None else pos
    nrm = np.zeros((n, 3)) if nrm is None else nrm
    prog = ctx.program(vertex_shader=_DRAW_VS, fragment_shader=(
        "#version 410\nuniform sampler2D tex; uniform vec3 eye; uniform vec3 light; uniform vec3 light_colour;\n"
        "uniform vec3 ambient; uniform vec3 cd; uniform vec3 cs; uniform float shininess;\n"
        "in vec2 v_uv; in vec3 v_pos; in vec3 v_nrm; out vec4 c;\n"
        "void main() { " + body + " c.a = float(gl_PrimitiveID); }"))
    for name, value in (uniforms or {}).items():
        if name in prog:
            prog[name].value = value
    if tex is not None and "tex" in prog:
        tex.use(0)
        prog["tex"].value = 0
    data = np.concatenate([clip, uv, pos, nrm], 1).astype("f4")
    vbo = ctx.buffer(data.tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "4f 2f 3f 3f", "clip", "uv", "pos", "nrm")], skip_errors=True)
    fbo = _framebuffer(ctx, depth=True)
    ctx.enable(moderngl.DEPTH_TEST)
    fbo.clear(0.0, 0.0, 0.0, -1.0, depth=1.0)
    vao.render()
    out = np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(H, W, 4)[::-1].copy()
    for obj in (vao, vbo, fbo, prog):
        obj.release()
    return out


def gl_ids(out):
    return np.where(out[..., 3] >= 0, np.round(out[..., 3]), -1).astype(int)


# --- Library side ----------------------------------------------------------------------------

_FACES = np.arange(3 * N_TRI, dtype=np.int32).reshape(N_TRI, 3)


@jax.jit
def _lib_raster(clip, corner_uv):
    fr = rasterize(clip, jnp.asarray(_FACES), height=H, width=W)
    return fr.tri_id, interpolate(corner_uv, jnp.asarray(_FACES), fr)


def lib_raster(clip, corner_uv):
    """The library's triangle id and perspective-correct uv per pixel for ``N_TRI`` triangles
    given corner by corner (``rasterize`` + ``interpolate``)."""
    assert clip.shape == (3 * N_TRI, 4)
    tid, uv = _lib_raster(jnp.asarray(clip, jnp.float32), jnp.asarray(corner_uv, jnp.float32))
    return np.asarray(tid), np.asarray(uv)


def library_lod(scene, tid, uv, size):
    """The level of detail the raster pipeline uses at each pixel (as ``fragment_factors``
    does): screen-space uv differences between neighbours on the same object."""
    objects = np.where(tid >= 0, face_objects(scene)[np.maximum(tid, 0)], -1)
    dx, dy = screen_uv_derivatives(jnp.asarray(uv), jnp.asarray(objects))
    return np.asarray(level_of_detail(dx, dy, size)), objects


def interior(objects):
    """Pixels whose whole 3x3 neighbourhood lies on the same object (no silhouette nearby)."""
    pad = np.pad(objects, 1, constant_values=-2)
    ok = objects >= 0
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            ok &= pad[1 + di:H + 1 + di, 1 + dj:W + 1 + dj] == objects
    ok[0, :] = ok[-1, :] = ok[:, 0] = ok[:, -1] = False
    return ok


def footprint_lod_range(uv, size):
    """Per pixel, the least and greatest ``0.5 log2 max(|dx|^2, |dy|^2)`` (texel units) over the
    horizontal and vertical neighbour differences inside its 3x3 neighbourhood. The library's
    one-sided differences and OpenGL's 2x2-quad differences at that pixel are both among them."""
    scale = np.asarray([size[1], size[0]], np.float64)
    dx2 = (((uv[:, 1:] - uv[:, :-1]) * scale) ** 2).sum(-1)  # pair (j, j + 1) of row i
    dy2 = (((uv[1:] - uv[:-1]) * scale) ** 2).sum(-1)  # pair (i, i + 1) of column j
    hmin, hmax, vmin, vmax = (np.full((H, W), np.nan) for _ in range(4))
    for i in range(1, H - 1):
        for j in range(1, W - 1):
            hh, vv = dx2[i - 1:i + 2, j - 1:j + 1], dy2[i - 1:i + 1, j - 1:j + 2]
            hmin[i, j], hmax[i, j], vmin[i, j], vmax[i, j] = hh.min(), hh.max(), vv.min(), vv.max()
    tiny = np.finfo(np.float32).tiny
    return (0.5 * np.log2(np.maximum(np.maximum(hmin, vmin), tiny)),
            0.5 * np.log2(np.maximum(np.maximum(hmax, vmax), tiny)))


def rotation(axis, angle):
    """Rodrigues' rotation matrix about ``axis`` by ``angle`` radians."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross


def random_quads(rng, *, half=0.5, uv_scale=(0.35, 0.35), uv_offset=0.0, max_tilt=65.0, facing_last=False,
                 scales=None):
    """Four square meshes (two triangles each), one per cell of a 2x2 grid at the origin, each
    given in its own plane z = 0 with a ``transform`` that turns it about a random axis by up to
    ``max_tilt`` degrees away from facing the camera; the second square's transform also
    mirrors (determinant -1: the loader reverses its corners, uvs with them). Their uvs are one
    random affine map of the square's own coordinates (so uv is a single smooth projective
    function of the screen over both triangles): a random 2x2 matrix whose rows have absolute
    sums ``uv_scale`` (a range: a log-uniform draw; or ``scales``, one per square), plus a random
    offset of up to ``uv_offset``; given one per vertex, or three per face for odd squares."""
    objs = []
    sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    for k in range(4):
        if facing_last and k == 3:
            rot = np.eye(3)
        else:
            axis = rng.normal(size=3)
            axis[2] = 0.0  # tilt about an axis in the image plane ...
            spin = rotation([0, 0, 1], rng.uniform(0, 2 * np.pi))  # ... after a turn in it
            rot = rotation(axis, np.radians(rng.uniform(20, max_tilt))) @ spin
        if k == 1:
            rot = rot @ np.diag([-1.0, 1.0, 1.0])
        matrix = np.eye(4)
        matrix[:3, :3] = rot
        matrix[:3, 3] = [(k % 2) * 1.6 - 0.8, (k // 2) * 1.6 - 0.8, rng.uniform(-0.4, 0.4)]
        a = rng.normal(size=(2, 2))
        scale = np.exp(rng.uniform(*np.log(uv_scale))) if scales is None else scales[k]
        a *= scale / np.abs(a).sum(1, keepdims=True)
        uv = 0.5 + rng.uniform(-uv_offset, uv_offset, 2) + sq @ a.T
        objs.append({"type": "mesh", "vertices": np.concatenate([sq * half, np.zeros((4, 1))], 1).tolist(),
                     "faces": faces.tolist(), "uvs": (uv[faces] if k % 2 else uv).tolist(),
                     "transform": matrix.tolist(), "material": "t"})
    return objs


def dict_corners(scene, objects):
    """OpenGL's input, built from the scene dict's own objects (not from the library's loader):
    per triangle corner, the clip-space position (the library's camera matrix,
    ``view_projection``, float32), the uv given for that vertex or corner, the world position and
    the face's unit normal. Faces in the order given, corners in the order given (OpenGL draws
    both orientations: nothing is culled)."""
    clip, uvs, world, normals = [], [], [], []
    m = np.asarray(view_projection(scene), np.float64)
    for o in objects:
        v, f, uv = (np.asarray(o[key], np.float64) for key in ("vertices", "faces", "uvs"))
        f = f.astype(int)
        t = np.asarray(o.get("transform", np.eye(4)), np.float64)
        p = (v @ t[:3, :3].T + t[:3, 3])[f]  # (F, 3, 3)
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        world.append(p.reshape(-1, 3))
        normals.append(np.repeat(n, 3, axis=0))
        uvs.append((uv[f] if uv.ndim == 2 else uv).reshape(-1, 2))
        hom = np.concatenate([p.reshape(-1, 3), np.ones((3 * len(f), 1))], 1)
        clip.append(hom @ m.T)
    return tuple(np.concatenate(x).astype(np.float32) for x in (clip, uvs, world, normals))


def emissive_scene(texture, objects, wrap="repeat"):
    """``raster`` with no lights and a material whose only term is ``emission = 1`` times the
    texture: each pixel's colour is the texture lookup itself (docs/phong.md, Ce)."""
    return jaxgfx.load_scene({
        "render": {"method": "raster", "width": W, "height": H, "background": [0, 0, 0]},
        "camera": {"position": [0.3, 0.2, 4.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45.0,
                   "near": 0.1, "far": 100.0},
        "lights": [],
        "materials": {"t": {"emission": [1, 1, 1], "ambient": [0, 0, 0], "diffuse": [0, 0, 0],
                            "emission_texture": np.asarray(texture).tolist(), "texture_wrap": wrap}},
        "objects": objects,
    })


# --- 1. Perspective-correct interpolation of uv ------------------------------------------------

def test_interpolated_uv_matches_opengl_in_clip_space(ctx):
    # Random camera-space triangles, some across the near plane (OpenGL clips those before the
    # divide, the library rasterizes them homogeneously), random corner uvs: OpenGL outputs its
    # interpolated uv as the colour of a float32 framebuffer.
    rng = np.random.default_rng(20)
    cam = rng.uniform([-2, -2, -1.5], [2, 2, 1.5], (N_TRI, 3, 3))
    cam[..., 2] += rng.uniform(-7.0, -1.5, (N_TRI, 1))
    cam[:3, 0, 2] = rng.uniform(-0.4, 1.0, 3)  # three triangles reach behind the near plane
    near = 0.5
    crossing = ((cam[..., 2] > -near).any(1) & (cam[..., 2] < -near).any(1)).sum()
    assert crossing >= 3  # the data exercises near-plane clipping
    proj = np.asarray(T.perspective_fov(60.0, 1.0, near, 20.0), np.float64)
    clip = (np.concatenate([cam, np.ones((N_TRI, 3, 1))], -1) @ proj.T).reshape(-1, 4).astype(np.float32)
    uv = rng.uniform(-1.0, 2.0, (3 * N_TRI, 2)).astype(np.float32)
    tid, lib_uv = lib_raster(clip, uv)
    gl = gl_draw(ctx, clip, uv, "c = vec4(v_uv, 0, 0);")
    gid = gl_ids(gl)
    assert (tid >= 0).sum() > 0.3 * H * W
    # Coverage and visibility: the same winner except a handful of pixels (OpenGL snaps
    # vertices to 1/256 pixel before its top-left test; its depth buffer is 24-bit).
    assert (tid != gid).sum() <= 4, np.argwhere(tid != gid)
    both = (tid == gid) & (tid >= 0)
    # float32 round-off: each side forms uv as a ratio of sums of the corner values weighted by
    # edge functions over w, each with a few roundings of relative size EPS; |uv| <= 2 and the
    # spread of 1 / w over a visible triangle is at most w_max / near, which amplifies them.
    w_ratio = clip[:, 3].max() / near
    tol = 16 * EPS * np.abs(uv).max() * w_ratio
    err = np.abs(lib_uv - gl[..., :2])[both]
    assert err.max() <= tol, (err.max(), tol)


def test_scene_uv_through_the_raster_pipeline_matches_opengl(ctx):
    # A whole scene (load_scene, method "raster") of oblique textured squares (placed by their
    # transforms, one of them mirroring; uvs per vertex or per face corner), which OpenGL gets
    # from the scene dict itself (dict_corners), not from the loader. The texture is a
    # ramp: red = u and green = v at every texel centre (texel (i, j) at u = (j + 0.5) / W,
    # v = 1 - (i + 0.5) / H). A bilinear lookup of a ramp between its texel centres is the ramp
    # itself, and the box-filtered mipmap levels of a ramp are ramps again, so the rendered
    # colour is (u, v, 0) at every pixel, at any level of detail up to 4 (4x4 texels: linear on
    # [1/8, 7/8]) for uv inside [0.15, 0.85]. OpenGL outputs its interpolated uv.
    rng = np.random.default_rng(21)
    n = 64
    ramp = np.zeros((n, n, 3), np.float32)
    ramp[..., 0] = ((np.arange(n) + 0.5) / n)[None, :]
    ramp[..., 1] = (1 - (np.arange(n) + 0.5) / n)[:, None]
    objects = random_quads(rng, uv_scale=(0.3, 0.35))
    scene = emissive_scene(ramp, objects)
    img = np.asarray(jaxgfx.render(scene))
    clip, uv, _, _ = dict_corners(scene, objects)
    assert uv.min() >= 0.15 and uv.max() <= 0.85
    gl = gl_draw(ctx, clip, uv, "c = vec4(v_uv, 0, 0);")
    gid = gl_ids(gl)
    tid, lib_uv = lib_raster(clip, uv)
    lod, _ = library_lod(scene, tid, lib_uv, (n, n))
    assert lod[tid >= 0].max() < 4.0  # the ramp stays linear at every level used
    covered = img[..., 0] > 0  # uv >= 0.15 on every covered pixel, the background is 0
    assert covered.sum() > 0.3 * H * W
    assert (covered != (gid >= 0)).sum() <= 4, np.argwhere(covered != (gid >= 0))
    both = covered & (gid >= 0)
    # float32: uv is interpolated to ~1e-7 (|uv| < 1, camera far from the near plane); the
    # ramp's lookups and the trilinear blend add a few roundings of values below 1.
    err = np.abs(img[..., :2] - gl[..., :2])[both]
    assert err.max() <= 64 * EPS, err.max()
    np.testing.assert_array_equal(img[..., 2], 0.0)


# --- 2. Texture filtering ----------------------------------------------------------------------

@pytest.mark.parametrize("wrap", ["repeat", "clamp"])
@pytest.mark.parametrize("size", [(5, 7), (16, 8), (1, 6)])
def test_bilinear_lookup_matches_gl_linear(ctx, wrap, size):
    # GL_LINEAR with GL_REPEAT / GL_CLAMP_TO_EDGE at random uv in [-2, 3]^2 (both wraps matter
    # outside [0, 1]), odd and power-of-two sides, against jaxgfx.texture.bilinear.
    rng = np.random.default_rng(30 + size[0] + size[1])
    tex = rng.random(size + (3,)).astype(np.float32)
    uv = rng.uniform(-2.0, 3.0, (H, W, 2)).astype(np.float32)
    inputs = np.concatenate([uv, np.zeros((H, W, 2), np.float32)], -1)
    gtex = gl_texture(ctx, [tex], wrap=wrap)
    gl = gl_lookup(ctx, gtex, inputs, "c = vec4(textureLod(tex, d.xy, 0.0).rgb, 1);")[..., :3]
    lib = np.asarray(bilinear(jnp.asarray(tex), jnp.asarray(uv), wrap=wrap))
    # The texel position x = u W - 0.5 (y likewise) is rounded by each side in its own way
    # (OpenGL takes fract(u) first for repeat): a few roundings of |x| <= 3 W; texel values are
    # in [0, 1], so the value moves by at most that much; then the blend's own roundings.
    tol = 4 * EPS * 3 * (size[0] + size[1]) + 8 * EPS
    assert np.abs(gl - lib).max() <= tol, (np.abs(gl - lib).max(), tol)
    if wrap == "repeat" and size[0] > 1:
        # The row order matters: the same texture uploaded without reversing its rows
        # (row 0 at t = 0) is a different lookup (a one-row texture is its own reversal).
        flipped = ctx.texture((size[1], size[0]), 3, tex.tobytes(), dtype="f4")
        flipped.filter = (moderngl.LINEAR, moderngl.LINEAR)
        other = gl_lookup(ctx, flipped, inputs, "c = vec4(textureLod(tex, d.xy, 0.0).rgb, 1);")[..., :3]
        assert np.abs(other - lib).max() > 0.1
        flipped.release()
    gtex.release()


def test_texel_centres_and_cells_match_gl_nearest(ctx):
    # Texel (i, j) of an H x W texture is centred at u = (j + 0.5) / W, v = 1 - (i + 0.5) / H.
    # Power-of-two sides make those centres exact in float32. There, the library's bilinear
    # lookup, GL_LINEAR and GL_NEAREST all return texel (i, j) exactly; anywhere inside the
    # texel's cell (up to 0.45 texel from the centre) GL_NEAREST still returns texel (i, j),
    # which pins down the library's row order and centre convention without any blending.
    rng = np.random.default_rng(31)
    th, tw = 8, 16
    tex = rng.random((th, tw, 3)).astype(np.float32)
    ii, jj = np.meshgrid(np.arange(H) % th, np.arange(W) % tw, indexing="ij")
    centre = np.stack([(jj + 0.5) / tw, 1 - (ii + 0.5) / th], -1).astype(np.float32)
    jitter = rng.uniform(-0.45, 0.45, (H, W, 2)) / np.asarray([tw, th])
    inside = (centre + jitter).astype(np.float32)
    expected = tex[ii, jj]
    np.testing.assert_array_equal(np.asarray(bilinear(jnp.asarray(tex), jnp.asarray(centre))), expected)
    body = "c = vec4(textureLod(tex, d.xy, 0.0).rgb, 1);"
    for filt in (moderngl.LINEAR, moderngl.NEAREST):
        gtex = gl_texture(ctx, [tex])
        gtex.filter = (filt, filt)
        for where in (centre,) + ((inside,) if filt == moderngl.NEAREST else ()):
            inputs = np.concatenate([where, np.zeros((H, W, 2), np.float32)], -1)
            np.testing.assert_array_equal(gl_lookup(ctx, gtex, inputs, body)[..., :3], expected)
        gtex.release()


@pytest.mark.parametrize("size", [(16, 32), (8, 8), (32, 4), (7, 12), (5, 9)])
def test_mipmap_levels_match_gl_generate_mipmap(ctx, size):
    # The pyramid's sizes are OpenGL's (max(1, n // 2) per side, down to 1x1) for every size:
    # each of OpenGL's levels read back has the library's level's shape. Values:
    # glGenerateMipmap's filter is implementation-defined (a box is recommended); Mesa's is the
    # 2x2 box for even sides, which is what the library documents for them: every level equal
    # to float32 round-off (each texel of level k is a mean of 4^k texels in [0, 1], rounded k
    # times on each side). A side that reaches 1 before the other (32x4) halves only the
    # other. Where a side is odd on the way down (7 x 12, 5 x 9) the library documents its own
    # exact box integral (docs/textures.md), which Mesa's filter is not: only sizes are compared.
    rng = np.random.default_rng(32)
    tex = rng.random(size + (3,)).astype(np.float32)
    levels = mipmaps(jnp.asarray(tex))
    assert levels[-1].shape[:2] == (1, 1)
    gtex = ctx.texture((size[1], size[0]), 3, np.ascontiguousarray(tex[::-1]).tobytes(), dtype="f4")
    gtex.build_mipmaps()
    power_of_two = all(n & (n - 1) == 0 for n in size)
    for k, lev in enumerate(levels):
        lev = np.asarray(lev)
        data = gtex.read(level=k)
        assert len(data) == lev.size * 4, (k, len(data) // 12, lev.shape)
        if power_of_two:
            gl = np.frombuffer(data, np.float32).reshape(lev.shape)[::-1]
            assert np.abs(gl - lev).max() <= 2 * k * EPS, (k, np.abs(gl - lev).max())
    gtex.release()


@pytest.mark.parametrize("wrap", ["repeat", "clamp"])
def test_trilinear_lookup_matches_gl_linear_mipmap_linear(ctx, wrap):
    # GL_LINEAR_MIPMAP_LINEAR with an explicit level of detail (textureLod: no derivatives, no
    # approximation of log2) on the library's own pyramid of a 24 x 40 texture (odd levels
    # 3 x 5, 1 x 2 on the way), at random uv in [-2, 3]^2 and random levels in [-1, 7.5]:
    # below 0 both read level 0 bilinearly (OpenGL's magnification filter is GL_LINEAR), above
    # the last level both clamp to it, in between both blend the two levels around it by its
    # fractional part.
    rng = np.random.default_rng(33)
    tex = rng.random((24, 40, 3)).astype(np.float32)
    levels = mipmaps(jnp.asarray(tex))
    uv = rng.uniform(-2.0, 3.0, (H, W, 2)).astype(np.float32)
    lod = rng.uniform(-1.0, len(levels) + 0.5, (H, W)).astype(np.float32)
    lod[:4] = np.round(lod[:4])  # some integer levels: one level alone
    inputs = np.concatenate([uv, lod[..., None], np.zeros((H, W, 1), np.float32)], -1)
    gtex = gl_texture(ctx, levels, wrap=wrap)
    gl = gl_lookup(ctx, gtex, inputs, "c = vec4(textureLod(tex, d.xy, d.z).rgb, 1);")[..., :3]
    gtex.release()
    lib = np.asarray(trilinear(levels, jnp.asarray(uv), jnp.asarray(lod), wrap=wrap))
    # As for bilinear lookups at level 0 (|x| <= 3 x 40 at most), plus the blend of two levels.
    tol = 4 * EPS * 3 * (24 + 40) + 16 * EPS
    assert np.abs(gl - lib).max() <= tol, (np.abs(gl - lib).max(), tol)


def test_raster_trilinear_filtering_matches_opengl(ctx):
    # The raster pipeline's own filtering of a random 16 x 64 texture (not square: the level of
    # detail scales du by the width and dv by the height; its pyramid reaches one row before
    # one column) with repeat wrap on four squares (three oblique, one facing the camera) whose
    # uv maps span magnification and minification (levels of detail from below 0 to past the
    # last level) and leave [0, 1] (repeat at every level), against OpenGL's
    # implicit-derivative GL_LINEAR_MIPMAP_LINEAR on the same pyramid.
    rng = np.random.default_rng(34)
    size = (16, 64)
    tex = rng.random(size + (3,)).astype(np.float32)
    levels = mipmaps(jnp.asarray(tex))
    objects = random_quads(rng, scales=(0.1, 1.5, 12.0, 3.0), uv_offset=1.0, facing_last=True)
    scene = emissive_scene(tex, objects)
    img = np.asarray(jaxgfx.render(scene))
    clip, uv, _, _ = dict_corners(scene, objects)
    gtex = gl_texture(ctx, levels)
    colour = gl_draw(ctx, clip, uv, "c = vec4(texture(tex, v_uv).rgb, 0);", tex=gtex)
    query = gl_draw(ctx, clip, uv, "c = vec4(v_uv, textureQueryLod(tex, v_uv).y, 0);", tex=gtex)
    gtex.release()
    tid, lib_uv = lib_raster(clip, uv)
    gid = gl_ids(query)
    assert (tid != gid).sum() <= 4
    both = (tid == gid) & (tid >= 0)
    gl_uv, gl_lod = query[..., :2], query[..., 2]
    lod, objects = library_lod(scene, tid, lib_uv, size)
    assert lod[both].min() < -0.3 and lod[both].max() > len(levels) - 1  # magnified, minified past the top
    assert (np.abs(gl_uv[both]) > 1.2).any()  # outside [0, 1]: repeat wraps
    # Rounding of the texel positions x = u W - 0.5, y = (1 - v) H - 0.5 at each pixel's uv (a
    # few roundings of |x| and |y| each, as in the explicit-level test), then the blend's.
    tol_uv = 4 * EPS * (np.abs(gl_uv[..., 0]) * size[1] + (np.abs(gl_uv[..., 1]) + 1) * size[0]) + 16 * EPS

    # (a) OpenGL's colour is the library's trilinear lookup at OpenGL's own uv and level of
    # detail: the peer samples with the level it reports.
    at_gl = np.asarray(trilinear(levels, jnp.asarray(gl_uv), jnp.asarray(gl_lod)))
    assert np.all((np.abs(at_gl - colour[..., :3]).max(-1) <= tol_uv) | ~both)

    # (b) The two levels of detail. Away from silhouettes, the library's (shorter one-sided
    # neighbour difference per axis) and OpenGL's (differences inside the pixel's 2x2 quad, one
    # level per quad) are both 0.5 log2 max(|dx|^2, |dy|^2) of neighbour differences within
    # the pixel's 3x3 neighbourhood, OpenGL's then lowered by its fastlog2 by up to half of
    # FASTLOG2_ERR. OpenGL differences its own uv, which differs from the library's by the
    # rounding of (a) (in texels: tol_uv): a difference of two of them moves by twice that,
    # so log2 of a footprint of at least 2^lo texels by 2 tol_uv / (2^lo ln 2); a few ulps of
    # the levels themselves on top.
    inner = interior(objects) & both
    lo, hi = footprint_lod_range(lib_uv.astype(np.float64), size)
    slack = 2 * tol_uv / (2.0**lo * math.log(2)) + 1e-5
    assert inner.sum() > 0.2 * H * W
    assert np.all((lod >= lo - 1e-5) & (lod <= hi + 1e-5) | ~inner)  # the library's is one of them
    assert np.all((gl_lod >= lo - FASTLOG2_ERR / 2 - slack) & (gl_lod <= hi + slack) | ~inner), \
        np.argwhere(((gl_lod < lo - FASTLOG2_ERR / 2 - slack) | (gl_lod > hi + slack)) & inner)[:5]
    facing = inner & (objects == 3)
    spread = (hi - lo)[facing]
    assert facing.sum() > 50 and spread.max() < 0.02  # nearly affine there: the bound is tight

    # (c) The rendered image against OpenGL's: trilinear lookups are piecewise linear in the
    # level of detail, so at each pixel the colours differ by at most |lod - gl_lod| times the
    # largest difference between consecutive levels (at that uv) over the levels between the
    # two, plus the uv round-off of (a).
    per_level = np.stack([np.asarray(bilinear(lev, jnp.asarray(lib_uv))) for lev in levels])
    top = len(levels) - 1
    lmin = np.clip(np.minimum(lod, gl_lod), 0, top)
    lmax = np.clip(np.maximum(lod, gl_lod), 0, top)
    slope = np.zeros((H, W))
    for k in range(top):
        touched = (lmax >= k) & (lmin <= k + 1)
        slope = np.maximum(slope, np.where(touched, np.abs(per_level[k + 1] - per_level[k]).max(-1), 0.0))
    err = np.abs(img - colour[..., :3]).max(-1)
    bound = slope * np.abs(lod - gl_lod) + tol_uv
    assert np.all((err <= bound) | ~both), np.argwhere((err > bound) & both)[:5]


@pytest.mark.parametrize("wrap", ["repeat", "clamp"])
def test_sphere_uv_matches_opengl_longitude_latitude(ctx, wrap):
    # A sphere's uv is its longitude and latitude (docs/textures.md): u = 0.5 + atan2(d_x, d_z)
    # / (2 pi), v = 0.5 + atan2(d_y, |d_xz|) / pi, d = p - centre. OpenGL draws the library's own
    # icosphere (level 4; scene_triangles, geometry only) and computes that uv exactly at each
    # fragment, then looks the texture up at level 0; the library interpolates the corners'
    # uvs over each face (documented as exact at the vertices, an approximation between them
    # that converges with render.tessellation). The camera looks at the seam u = 0 = 1.
    # The texture is the ramp of the scene uv test (red = u, green = v at texel centres), 8 x 16,
    # magnified; a lookup of it changes by at most 15 per unit of uv (across the seam, where
    # repeat blends the last and first columns; by 1 elsewhere).
    th, tw = 8, 16
    ramp = np.zeros((th, tw, 3), np.float32)
    ramp[..., 0] = ((np.arange(tw) + 0.5) / tw)[None, :]
    ramp[..., 1] = (1 - (np.arange(th) + 0.5) / th)[:, None]
    centre = [0.1, 0.0, 0.0]
    scene = jaxgfx.load_scene({
        "render": {"method": "raster", "width": W, "height": H, "tessellation": 4},
        "camera": {"position": [0.4, 0.3, -3.0], "target": centre, "up": [0, 1, 0], "fov_y": 45.0},
        "lights": [],
        "materials": {"t": {"emission": [1, 1, 1], "diffuse": [0, 0, 0], "emission_texture": ramp.tolist(),
                            "texture_wrap": wrap}},
        "objects": [{"type": "sphere", "center": centre, "radius": 1.0, "material": "t"}],
    })
    img = np.asarray(jaxgfx.render(scene))
    pos, _, faces, _ = scene_triangles(scene, with_normals=False)
    world = np.asarray(pos, np.float32)[np.asarray(faces).reshape(-1)]
    m = np.asarray(view_projection(scene), np.float32)
    clip = np.concatenate([world, np.ones((len(world), 1), np.float32)], 1) @ m.T
    gtex = gl_texture(ctx, [ramp], wrap=wrap)
    lonlat = (f"vec3 d = v_pos - vec3({centre[0]}, {centre[1]}, {centre[2]});"
              " vec2 s = vec2(0.5 + atan(d.x, d.z) / 6.283185307179586,"
              " 0.5 + atan(d.y, length(d.xz)) / 3.141592653589793);")
    gl = gl_draw(ctx, clip, np.zeros((len(clip), 2)), lonlat + " c = vec4(textureLod(tex, s, 0.0).rgb, 0);",
                 tex=gtex, pos=world)
    query = gl_draw(ctx, clip, np.zeros((len(clip), 2)), lonlat + " c = vec4(s, textureQueryLod(tex, s).y, 0);",
                    tex=gtex, pos=world)
    gtex.release()
    gl_uv, gl_lod = query[..., :2], query[..., 2]
    covered = gl_ids(gl) >= 0
    assert (covered != (img.sum(-1) > 0)).sum() <= 4
    band = covered & (img.sum(-1) > 0) & (np.abs(gl_uv[..., 1] - 0.5) <= 1 / 3)  # latitude up to 60 deg
    assert band.sum() > 0.4 * H * W
    seam = band & ((gl_uv[..., 0] < 0.5 / tw) | (gl_uv[..., 0] > 1 - 0.5 / tw))
    assert seam.sum() > 20  # pixels where repeat and clamp read different texels
    # Magnified: OpenGL's level of detail away from the seam (where its derivatives of the
    # exact u jump by 1) and from the silhouette (where they come from points extrapolated
    # off the sphere) is below -1; the library's differs by a fraction of a level
    # (test_raster_trilinear_filtering_matches_opengl), and the mipmaps of a ramp are ramps.
    off_seam = band & interior(np.where(covered, 0, -1)) & (gl_uv[..., 0] > 0.05) & (gl_uv[..., 0] < 0.95)
    assert off_seam.sum() > 0.2 * H * W and gl_lod[off_seam].max() < -1.0, gl_lod[off_seam].max()
    # The documented approximation: linear interpolation of (u, v) over a face, against the
    # exact values at its points, errs by about h^2 / 8 times the map's second derivative along
    # the surface (level-4 edges h ~ 0.066; below 1.1 up to 60 degrees of latitude): 6e-4 in uv,
    # so 15 x 6e-4 in the ramp's value.
    err = np.abs(img - gl[..., :3]).max(-1)[band]
    assert err.max() <= 15 * 6e-4, (err.max(), (err > 15 * 6e-4).sum())


# --- 3. Textured Phong -------------------------------------------------------------------------

def test_textured_phong_matches_opengl(ctx):
    # docs/phong.md with a diffuse texture: C = Ca Ia + I (Cd tex(uv) max(0, n.wi)
    # + Cs max(0, v.wr)^f [n.wi > 0]), two-sided (n turned to the viewer), a point light without
    # falloff and an ambient light, written in GLSL. The 6 x 5 texture is magnified everywhere
    # (both levels of detail stay below 0), so both sides read level 0 bilinearly; clamp
    # wrap, with uv reaching outside [0, 1].
    rng = np.random.default_rng(40)
    tex = rng.random((6, 5, 3)).astype(np.float32)
    light = {"type": "point", "position": [1.5, 2.0, 3.0], "color": [0.9, 0.8, 1.0]}
    amb = [0.2, 0.15, 0.1]
    mat = {"ambient": [0.3, 0.4, 0.5], "diffuse": rng.uniform(0.3, 1.0, 3).tolist(),
           "specular": [0.5, 0.5, 0.4], "shininess": 20.0,
           "diffuse_texture": tex.tolist(), "texture_wrap": "clamp"}
    objects = random_quads(rng, half=0.7, uv_scale=(0.6, 0.8), uv_offset=0.3)
    scene = jaxgfx.load_scene({
        "render": {"method": "raster", "width": W, "height": H},
        "camera": {"position": [0.3, 0.2, 4.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45.0},
        "lights": [light, {"type": "ambient", "color": amb}],
        "materials": {"t": mat},
        "objects": objects,
    })
    img = np.asarray(jaxgfx.render(scene))
    clip, uv, pos, nrm = dict_corners(scene, objects)
    gtex = gl_texture(ctx, [tex], wrap="clamp")
    body = """
      vec3 n = normalize(v_nrm); vec3 v = normalize(eye - v_pos);
      if (dot(n, v) < 0.0) n = -n;
      vec3 wi = normalize(light - v_pos); float nl = dot(n, wi);
      vec3 wr = 2.0 * nl * n - wi;
      float s = nl > 0.0 ? pow(max(dot(v, wr), 0.0), shininess) : 0.0;
      c.rgb = ambient + light_colour * (cd * texture(tex, v_uv).rgb * max(nl, 0.0) + cs * s);"""
    uniforms = {"eye": (0.3, 0.2, 4.0), "light": tuple(light["position"]), "light_colour": tuple(light["color"]),
                "ambient": tuple(np.multiply(mat["ambient"], amb)), "cd": tuple(mat["diffuse"]),
                "cs": tuple(mat["specular"]), "shininess": mat["shininess"]}
    gl = gl_draw(ctx, clip, uv, body, tex=gtex, pos=pos, nrm=nrm, uniforms=uniforms)
    query = gl_draw(ctx, clip, uv, "c = vec4(v_uv, textureQueryLod(tex, v_uv).y, 0);", tex=gtex)
    gtex.release()
    gid = gl_ids(gl)
    covered = gid >= 0
    assert covered.sum() > 0.3 * H * W
    tid, lib_uv = lib_raster(clip, uv)
    lod, _ = library_lod(scene, tid, lib_uv, tex.shape[:2])
    # magnified: level 0 only, on both sides
    assert query[..., 2][covered].max() < 0.0 and lod[tid >= 0].max() < 0.0
    assert ((query[..., :2] < 0) | (query[..., :2] > 1)).any(-1)[covered].mean() > 0.1  # clamp matters
    lit = img.sum(-1) > 0  # the ambient term lights every covered pixel; the background is 0
    assert (lit != covered).sum() <= 4
    both = lit & covered
    # float32: normalisations and dot products to a few EPS; pow(x, 20) multiplies the relative
    # error of x by 20; colours are below 3.
    err = np.abs(img - gl[..., :3])[both]
    assert err.max() <= 3 * 64 * EPS, err.max()


# --- Wraps OpenGL has and the library does not --------------------------------------------------

def test_mirrored_repeat_is_refused():
    # GL_MIRRORED_REPEAT has no counterpart: the library's wraps are "repeat" and "clamp"
    # (docs/textures.md, docs/scene-format.md); another name is an error, not a silent default.
    with pytest.raises(ValueError, match="wrap"):
        bilinear(jnp.ones((2, 2, 3)), jnp.zeros((1, 2)), wrap="mirror")
    with pytest.raises(SceneError, match="texture_wrap"):
        jaxgfx.load_scene({
            "camera": {"position": [0, 0, 3], "target": [0, 0, 0]},
            "materials": {"t": {"diffuse_texture": [[[1, 1, 1]]], "texture_wrap": "mirror"}},
            "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "t"}],
        })
