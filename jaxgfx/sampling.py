"""Random numbers and warps for Monte Carlo rendering.

Two halves:

* **Sample generators** turn ``(seed, pixel, sample index, dimension)`` into a uniform number in
  [0, 1). They are counter-based (a pure function of their arguments, no state), so a sample's
  value does not depend on how the samples are batched: the path tracer's progressive renderer
  and its one-shot renderer see the same numbers. Three kinds: ``"independent"`` (a hash of the
  counters; PCG-style integer mixing instead of JAX's threefry, which costs several times more
  per number), ``"stratified"`` (per pixel, jittered strata visited in a hashed random order per
  dimension pair, like pbrt's stratified sampler with Kensler's permutation) and ``"sobol"``
  (Sobol points with hash-based Owen scrambling and index shuffling, Burley 2020).
  Dimensions come in *pads* of four: pad 0 is the pixel jitter, each bounce uses two more.
* **Warps** map the unit square to directions with a known density: uniform and cosine-weighted
  hemispheres, the normalised Phong lobe, the cone of directions towards a sphere, the sphere,
  and an orthonormal frame to carry local directions into world space.

Every warp is written for one sample (unbatched) and broadcasts over leading dimensions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray, UInt32

__all__ = [
    "SAMPLERS",
    "hash_u32",
    "hash_combine",
    "to_unit_float",
    "key_to_seed",
    "sample_seeds",
    "path_stream",
    "pixel_seed",
    "sample_pad",
    "kensler_permute",
    "sobol_u32",
    "owen_scramble",
    "square_to_uniform_hemisphere",
    "uniform_hemisphere_pdf",
    "square_to_cosine_hemisphere",
    "cosine_hemisphere_pdf",
    "square_to_phong_lobe",
    "phong_lobe_pdf",
    "square_to_cone",
    "cone_pdf",
    "square_to_uniform_sphere",
    "uniform_sphere_pdf",
    "orthonormal_frame",
    "to_world",
    "uniform_hemisphere_xyz",
    "cosine_hemisphere_xyz",
    "phong_lobe_xyz",
    "cone_xyz",
    "uniform_sphere_xyz",
    "frame_xyz",
    "to_world_xyz",
]

SAMPLERS = ("independent", "stratified", "sobol")

_U32 = jnp.uint32


# ----------------------------------------------------------------------------------------------
# Integer hashing


def hash_u32(x: UInt32[Array, "..."]) -> UInt32[Array, "..."]:
    """A 32-bit integer mixing function (Wellons' "lowbias32", 2018): every input bit flips
    each output bit with probability close to 1/2. Six integer ops per number, versus threefry's
    twenty rounds; the quality is ample for Monte Carlo rendering (it passes the avalanche tests
    that matter for decorrelating pixels and dimensions)."""
    x = jnp.asarray(x, _U32)
    x = x ^ (x >> 16)
    x = x * _U32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * _U32(0x846CA68B)
    x = x ^ (x >> 16)
    return x


def hash_combine(seed: UInt32[Array, "..."], value) -> UInt32[Array, "..."]:
    """Hash of an ordered pair: ``hash(seed ^ hash(value + golden))``."""
    v = jnp.asarray(value).astype(_U32)
    return hash_u32(jnp.asarray(seed, _U32) ^ hash_u32(v + _U32(0x9E3779B9)))


def to_unit_float(bits: UInt32[Array, "..."], dtype=jnp.float32) -> Float[Array, "..."]:
    """Uniform float in [0, 1) from 32 random bits. float32 keeps the top 24 bits so that every
    value is exactly representable and 1.0 is never returned."""
    bits = jnp.asarray(bits, _U32)
    if jnp.dtype(dtype) == jnp.float64:
        return bits.astype(jnp.float64) * (1.0 / 4294967296.0)
    return (bits >> 8).astype(jnp.float32) * jnp.float32(1.0 / 16777216.0)


def key_to_seed(key: PRNGKeyArray) -> UInt32[Array, ""]:
    """A 32-bit seed from a JAX key: the words of its key data hashed together in order.
    (Not ``jax.random.bits(key)``: one threefry call compiles to a loop of its own on the CPU,
    which adds kernels and compile time to the path tracer's batch program; docs/pathtrace.md
    gives the count.) Keys made by ``jax.random.key``,
    ``split`` or ``fold_in`` differ in their data, so they give different seeds."""
    data = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    words = jnp.asarray(data, _U32).reshape(-1)
    seed = hash_u32(words[0] ^ _U32(0x85EBCA6B))
    for i in range(1, words.shape[0]):
        seed = hash_combine(seed, words[i])
    return seed


def sample_seeds(key: PRNGKeyArray, sample_index: Array) -> UInt32[Array, "..."]:
    """The seed of sample ``s``: :func:`hash_combine` of :func:`key_to_seed` and ``s``. Derived per
    sample (not per batch) so that any batching of the samples reproduces the same numbers.
    (Not ``bits(fold_in(key, s))``: those are two threefry calls per sample, which XLA's CPU
    backend compiles to two loops of their own in the path tracer's batch program, with their
    share of its compile time; docs/pathtrace.md measures it.)"""
    idx = jnp.asarray(sample_index, _U32)
    return hash_combine(key_to_seed(key) ^ _U32(0x2545F491), idx)


# ----------------------------------------------------------------------------------------------
# Kensler's permutation (Correlated Multi-Jittered Sampling, Pixar 2013)


def kensler_permute(i: UInt32[Array, "..."], n: int, seed: UInt32[Array, "..."]) -> UInt32[Array, "..."]:
    """A hashed random permutation of ``0 .. n-1`` evaluated at ``i`` (bijective for each seed).

    Kensler's mixing is a bijection on ``[0, 2^k)`` (2^k the next power of two above n); values
    that land outside ``[0, n)`` are mixed again ("cycle walking") until they fall inside.
    Fewer than two rounds on average; a ``while_loop`` runs until every lane is inside.
    """
    if n <= 1:
        return jnp.zeros_like(jnp.asarray(i, _U32))
    w = np.uint32((1 << int(n - 1).bit_length()) - 1)
    seed = jnp.asarray(seed, _U32)

    def mix(x):
        x = x ^ seed
        x = x * _U32(0xE170893D)
        x = x ^ (seed >> 16)
        x = x ^ ((x & w) >> 4)
        x = x ^ (seed >> 8)
        x = x * _U32(0x0929EB3F)
        x = x ^ (seed >> 23)
        x = x ^ ((x & w) >> 1)
        x = x * (_U32(1) | (seed >> 27))
        x = x * _U32(0x6935FA69)
        x = x ^ ((x & w) >> 11)
        x = x * _U32(0x74DCB303)
        x = x ^ ((x & w) >> 2)
        x = x * _U32(0x9E501CC3)
        x = x ^ ((x & w) >> 2)
        x = x * _U32(0xC860A3DF)
        x = x & w
        x = x ^ (x >> 5)
        return x

    x0 = mix(jnp.asarray(i, _U32) & w)
    x0 = jnp.broadcast_to(x0, jnp.broadcast_shapes(x0.shape, seed.shape))

    def cond(x):
        return jnp.any(x >= n)

    def body(x):
        return jnp.where(x >= n, mix(x), x)

    x = jax.lax.while_loop(cond, body, x0)
    return (x + (seed % _U32(n))) % _U32(n)


# ----------------------------------------------------------------------------------------------
# Sobol points with hash-based Owen scrambling (Burley, "Practical Hash-based Owen Scrambling",
# JCGT 2020)


def _sobol_matrices(dims: int = 4) -> np.ndarray:
    """Generator matrices (as 32 column bit patterns per dimension) of the first Sobol
    dimensions, from the primitive polynomials and initial direction numbers of Joe and Kuo
    (2008): dim 1 is van der Corput; dims 2-4 use (s, a, m) = (1, 0, [1]), (2, 1, [1, 3]),
    (3, 1, [1, 3, 1])."""
    params = [(1, 0, [1]), (2, 1, [1, 3]), (3, 1, [1, 3, 1])]
    out = np.zeros((dims, 32), np.uint64)
    out[0] = [1 << (31 - b) for b in range(32)]
    for d, (s, a, m_init) in enumerate(params[: dims - 1], start=1):
        m = list(m_init)
        for k in range(s, 32):
            v = m[k - s] ^ (m[k - s] << s)
            for j in range(1, s):
                if (a >> (s - 1 - j)) & 1:
                    v ^= m[k - j] << j
            m.append(v)
        out[d] = [m[b] << (31 - b) for b in range(32)]
    return (out & 0xFFFFFFFF).astype(np.uint32)


_SOBOL = _sobol_matrices(4)


def sobol_u32(index: UInt32[Array, "..."], dim: int) -> UInt32[Array, "..."]:
    """Sobol point ``index`` in dimension ``dim`` (0..3) as a 32-bit binary fraction."""
    index = jnp.asarray(index, _U32)
    out = jnp.zeros_like(index)
    for b in range(32):
        out = out ^ jnp.where((index >> b) & 1, _U32(int(_SOBOL[dim, b])), _U32(0))
    return out


def _reverse_bits(x: UInt32[Array, "..."]) -> UInt32[Array, "..."]:
    x = ((x >> 1) & _U32(0x55555555)) | ((x & _U32(0x55555555)) << 1)
    x = ((x >> 2) & _U32(0x33333333)) | ((x & _U32(0x33333333)) << 2)
    x = ((x >> 4) & _U32(0x0F0F0F0F)) | ((x & _U32(0x0F0F0F0F)) << 4)
    x = ((x >> 8) & _U32(0x00FF00FF)) | ((x & _U32(0x00FF00FF)) << 8)
    return (x >> 16) | (x << 16)


def _laine_karras(x: UInt32[Array, "..."], seed: UInt32[Array, "..."]) -> UInt32[Array, "..."]:
    # Burley 2020, listing 3: each step only carries information from low bits to high bits.
    x = x + seed
    x = x ^ (x * _U32(0x6C50B47C))
    x = x ^ (x * _U32(0xB82F1E52))
    x = x ^ (x * _U32(0xC7AFE638))
    x = x ^ (x * _U32(0x8D22F6E6))
    return x


def owen_scramble(x: UInt32[Array, "..."], seed: UInt32[Array, "..."]) -> UInt32[Array, "..."]:
    """Nested uniform (Owen) scramble of the binary fraction ``x``: each bit is flipped by a
    hash of the bits above it, so every stratum of every base-2 elementary interval is kept."""
    return _reverse_bits(_laine_karras(_reverse_bits(jnp.asarray(x, _U32)), jnp.asarray(seed, _U32)))


# ----------------------------------------------------------------------------------------------
# Samplers: four uniform numbers per (pixel, sample, pad)


def _strata(n: int) -> tuple[int, int]:
    """An ``nx * ny = n`` grid as close to square as possible."""
    nx = int(np.floor(np.sqrt(n)))
    while n % nx:
        nx -= 1
    return n // nx, nx


def path_stream(seed: UInt32[Array, "..."], pixel: UInt32[Array, "..."]) -> UInt32[Array, "..."]:
    """The independent random stream of one sample of one pixel (hashed once per path)."""
    return hash_combine(seed, pixel)


def pixel_seed(base: UInt32[Array, ""], pixel: UInt32[Array, "..."]) -> UInt32[Array, "..."]:
    """The per-pixel seed shared by all samples of a pixel (strata order, scrambling)."""
    return hash_combine(base, jnp.asarray(pixel, _U32) ^ _U32(0x5BD1E995))


def sample_pad(
    kind: str, *, stream: UInt32[Array, "..."], pixel_seed: UInt32[Array, "..."],
    sample_index: UInt32[Array, "..."], spp: int, pad, dtype=jnp.float32,
) -> tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
    """Four uniform numbers in [0, 1) for one pad of dimensions (a tuple of four arrays).

    Args:
      kind: ``"independent"``, ``"stratified"`` or ``"sobol"``.
      stream: the sample's own stream (:func:`path_stream` of the sample's seed and the pixel);
        different for every sample of every pixel.
      pixel_seed: :func:`pixel_seed` of the render's seed and the pixel: the same for all
        samples of a pixel, it fixes the strata order and the scrambling, so that the samples of
        one pixel are spread out together.
      sample_index: the sample's index (0 .. spp-1); spp: the total sample count, which sets
        the strata (stratified) and is ignored otherwise.
      pad: 0 for the pixel jitter, then two per bounce.
    """
    pad = jnp.asarray(pad, _U32)
    if kind == "independent":
        state = hash_u32(jnp.asarray(stream, _U32) ^ hash_u32(pad * _U32(0x9E3779B9) + _U32(0x7F4A7C15)))
        return tuple(to_unit_float(hash_u32(state + _U32((j * 0x632BE5AB) & 0xFFFFFFFF)), dtype)
                     for j in range(4))
    pix = hash_u32(jnp.asarray(pixel_seed, _U32) ^ hash_u32(pad + _U32(0x68E31DA4)))
    s = jnp.asarray(sample_index, _U32)
    if kind == "stratified":
        # Dimensions (0, 1) share an nx * ny grid, (2, 3) another; each pair visits its strata in
        # its own random order, so dimensions are not correlated with each other.
        nx, ny = _strata(spp)
        jitter = sample_pad("independent", stream=stream, pixel_seed=pixel_seed, sample_index=s,
                            spp=spp, pad=pad, dtype=dtype)
        out = []
        for pair in range(2):
            cell = kensler_permute(s % _U32(spp), spp, hash_u32(pix + _U32(pair)))
            cx, cy = (cell % _U32(nx)).astype(dtype), (cell // _U32(nx)).astype(dtype)
            out.append((cx + jitter[2 * pair]) / nx)
            out.append((cy + jitter[2 * pair + 1]) / ny)
        return tuple(out)
    if kind == "sobol":
        # Burley 2020: shuffle the sequence per pixel and pad (an Owen scramble of the index keeps
        # every aligned block of 2^m points a (0, m, 2)-net), then Owen-scramble each dimension.
        idx = owen_scramble(s, hash_u32(pix))
        return tuple(to_unit_float(owen_scramble(sobol_u32(idx, d), hash_u32(pix + _U32(d + 1))), dtype)
                     for d in range(4))
    raise ValueError(f"sample_pad: kind must be one of {SAMPLERS}, got {kind!r}")


# ----------------------------------------------------------------------------------------------
# Warps. Local frame: z is the normal (or the lobe/cone axis).

_TWO_PI = 2.0 * np.pi


def cos_sin_2pi(u: Float[Array, "..."]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """``(cos(2 pi u), sin(2 pi u))`` for u in [0, 1), by polynomials instead of ``cos``/``sin``.

    XLA's CPU ``sin``/``cos`` do a general range reduction and are recomputed in every fused
    loop that needs them; here the angle is known to be one turn at most, so: a = pi (u - 1/2)
    lies in [-pi/2, pi/2], where Taylor polynomials of degree 11 (sin) and 12 (cos) are within
    6e-8 (the first omitted terms, (pi/2)^13/13! and (pi/2)^14/14!), and the double-angle
    formulas give the full circle: cos(2 pi u) = -(c^2 - s^2), sin(2 pi u) = -2 s c.
    """
    a = np.pi * (u - 0.5)
    a2 = a * a
    s = a * (1.0 + a2 * (-1 / 6 + a2 * (1 / 120 + a2 * (-1 / 5040 + a2 * (1 / 362880 + a2 * (-1 / 39916800))))))
    c = 1.0 + a2 * (-1 / 2 + a2 * (1 / 24 + a2 * (-1 / 720 + a2 * (1 / 40320 + a2 * (-1 / 3628800 + a2 / 479001600)))))
    return s * s - c * c, -2.0 * s * c

# Each warp has a component form (``*_xyz``: takes and returns separate arrays, which keeps
# batched code in structure-of-arrays layout) and a stacked form on ``(..., 2)`` -> ``(..., 3)``.


def uniform_hemisphere_xyz(u0, u1):
    z = u0
    r = jnp.sqrt(jnp.maximum(0.0, 1.0 - z * z))
    cp, sp = cos_sin_2pi(u1)
    return r * cp, r * sp, z


def square_to_uniform_hemisphere(u: Float[Array, "... 2"]) -> Float[Array, "... 3"]:
    """Uniform directions on the hemisphere z >= 0 (density 1 / 2 pi)."""
    return jnp.stack(uniform_hemisphere_xyz(u[..., 0], u[..., 1]), -1)


def uniform_hemisphere_pdf(cos_theta: Float[Array, "..."]) -> Float[Array, "..."]:
    cos_theta = jnp.asarray(cos_theta)
    return jnp.where(cos_theta > 0, 1.0 / _TWO_PI, 0.0).astype(cos_theta.dtype)


def cosine_hemisphere_xyz(u0, u1):
    r = jnp.sqrt(u0)
    cp, sp = cos_sin_2pi(u1)
    z = jnp.sqrt(jnp.maximum(0.0, 1.0 - u0))
    return r * cp, r * sp, z


def square_to_cosine_hemisphere(u: Float[Array, "... 2"]) -> Float[Array, "... 3"]:
    """Cosine-weighted directions (density cos(theta) / pi): Malley's method, a uniform point
    on the unit disk (r = sqrt(u0)) lifted to the hemisphere."""
    return jnp.stack(cosine_hemisphere_xyz(u[..., 0], u[..., 1]), -1)


def cosine_hemisphere_pdf(cos_theta: Float[Array, "..."]) -> Float[Array, "..."]:
    return jnp.maximum(cos_theta, 0.0) / np.pi


def phong_lobe_xyz(u0, u1, exponent):
    # 1 - u0 so that u0 = 0 maps to the lobe axis without a 0^0.
    cos_a = jnp.power(1.0 - u0, 1.0 / (exponent + 1.0))
    sin_a = jnp.sqrt(jnp.maximum(0.0, 1.0 - cos_a * cos_a))
    cp, sp = cos_sin_2pi(u1)
    return sin_a * cp, sin_a * sp, cos_a


def square_to_phong_lobe(u: Float[Array, "... 2"], exponent: Float[Array, "..."]) -> Float[Array, "... 3"]:
    """Directions around the z axis with density ``(f + 1)/(2 pi) cos^f(alpha)`` (the
    normalised Phong lobe, Lafortune and Willems 1994): ``cos alpha = (1 - u0)^(1/(f+1))``."""
    return jnp.stack(phong_lobe_xyz(u[..., 0], u[..., 1], exponent), -1)


def phong_lobe_pdf(cos_alpha: Float[Array, "..."], exponent: Float[Array, "..."]) -> Float[Array, "..."]:
    from ._safe import safe_pow

    # Zero outside the lobe's hemisphere at every exponent: safe_pow's 0^0 = 1 would give an
    # exponent of 0 density 1/(2 pi) on the far side too, where the sampler never goes (the pdf
    # would integrate to 2).
    return jnp.where(cos_alpha > 0, (exponent + 1.0) / _TWO_PI * safe_pow(cos_alpha, exponent), 0.0)


def cone_xyz(u0, u1, one_minus_cos_max):
    one_minus_cos = u0 * one_minus_cos_max
    cos_t = 1.0 - one_minus_cos
    # sin^2 = (1 - cos)(1 + cos), exact for small angles, unlike 1 - cos^2.
    sin_t = jnp.sqrt(jnp.maximum(0.0, one_minus_cos * (2.0 - one_minus_cos)))
    cp, sp = cos_sin_2pi(u1)
    return sin_t * cp, sin_t * sp, cos_t


def square_to_cone(u: Float[Array, "... 2"], one_minus_cos_max: Float[Array, "..."]) -> Float[Array, "... 3"]:
    """Uniform directions in the cone ``cos(theta) >= cos_max`` around z (density
    1 / (2 pi (1 - cos_max))). The cone is given by ``1 - cos_max`` so that the tiny cones of
    small, far lights keep their precision in float32."""
    return jnp.stack(cone_xyz(u[..., 0], u[..., 1], one_minus_cos_max), -1)


def cone_pdf(one_minus_cos_max: Float[Array, "..."]) -> Float[Array, "..."]:
    return 1.0 / (_TWO_PI * one_minus_cos_max)


def uniform_sphere_xyz(u0, u1):
    z = 1.0 - 2.0 * u0
    r = jnp.sqrt(jnp.maximum(0.0, 1.0 - z * z))
    cp, sp = cos_sin_2pi(u1)
    return r * cp, r * sp, z


def square_to_uniform_sphere(u: Float[Array, "... 2"]) -> Float[Array, "... 3"]:
    return jnp.stack(uniform_sphere_xyz(u[..., 0], u[..., 1]), -1)


def uniform_sphere_pdf(dtype=jnp.float32) -> Float[Array, ""]:
    return jnp.asarray(1.0 / (4.0 * np.pi), dtype)


def frame_xyz(x, y, z):
    """Tangents ``(t, b)`` (each a triple) of the unit normal ``(x, y, z)``, with ``(t, b, n)``
    right-handed and no branch that could jump (Duff et al., "Building an Orthonormal Basis,
    Revisited", JCGT 2017)."""
    sign = jnp.where(z >= 0, 1.0, -1.0).astype(jnp.result_type(z))
    a = -1.0 / (sign + z)
    b = x * y * a
    return (1.0 + sign * x * x * a, sign * b, -sign * x), (b, sign + y * y * a, -y)


def orthonormal_frame(n: Float[Array, "... 3"]) -> tuple[Float[Array, "... 3"], Float[Array, "... 3"]]:
    """Two unit tangents ``(t, b)`` with ``(t, b, n)`` right-handed (see :func:`frame_xyz`)."""
    t, b = frame_xyz(n[..., 0], n[..., 1], n[..., 2])
    return jnp.stack(t, -1), jnp.stack(b, -1)


def to_world_xyz(lx, ly, lz, nx, ny, nz):
    """Local direction (z along the unit ``n``) to world space, componentwise."""
    (tx, ty, tz), (bx, by, bz) = frame_xyz(nx, ny, nz)
    return (lx * tx + ly * bx + lz * nx, lx * ty + ly * by + lz * ny, lx * tz + ly * bz + lz * nz)


def to_world(local: Float[Array, "... 3"], n: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """A direction given in the frame whose z axis is the unit vector ``n``, in world space."""
    return jnp.stack(to_world_xyz(local[..., 0], local[..., 1], local[..., 2],
                                  n[..., 0], n[..., 1], n[..., 2]), -1)
