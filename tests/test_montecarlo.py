"""Monte Carlo building blocks (jaxgfx.montecarlo) and sample generators / warps (jaxgfx.sampling).

Statistical assertions use the estimator's own standard error: a correct estimate lies within
5 standard errors of the exact value except with probability 6e-7 (normal tail; N >= 4096
samples makes the mean normal to good accuracy).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx import sampling as S
from jaxgfx.montecarlo import estimate_irradiance, mc_integrate

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

N = 4096


def _hemisphere_quadrature(f, normal, n_theta=400, n_phi=800):
    """float64 midpoint rule over the hemisphere around ``normal`` (independent of jaxgfx):
    integral of f(w) cos(theta) dw with dw = sin(theta) dtheta dphi. The midpoint rule's error
    is O(h^2) ~ (pi/800)^2 ~ 2e-5 relative for the smooth integrands used here."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    t = np.cross(n, a)
    t /= np.linalg.norm(t)
    b = np.cross(n, t)
    th = (np.arange(n_theta) + 0.5) * (np.pi / 2) / n_theta
    ph = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    w = (np.sin(TH) * np.cos(PH))[..., None] * t + (np.sin(TH) * np.sin(PH))[..., None] * b + np.cos(TH)[..., None] * n
    dw = np.sin(TH) * (np.pi / 2 / n_theta) * (2 * np.pi / n_phi)
    return float(np.sum(f(w) * np.cos(TH) * dw))


def test_uniform_sky_gives_pi_L():
    L = 1.7
    n = jnp.asarray([0.3, -0.2, 0.9])
    sky = lambda w: jnp.full(w.shape[:1], L)  # noqa: E731
    e, se = estimate_irradiance(jax.random.key(0), N, n, sky, estimator="cosine")
    # Cosine sampling: every sample is exactly pi L (zero variance), up to float32 rounding.
    assert abs(float(e) - np.pi * L) < 1e-5 and float(se) < 1e-5
    e, se = estimate_irradiance(jax.random.key(1), N, n, sky, estimator="uniform")
    assert abs(float(e) - np.pi * L) <= 5 * float(se) and float(se) > 0


@pytest.mark.parametrize("k", [1, 4])
def test_cosine_lobe_sky(k):
    """Sky L(w) = L0 max(0, w . n)^k around the normal: E = 2 pi L0 / (k + 2) (the integrand is
    cos^(k+1) over the hemisphere). Also a lobe tilted 40 degrees from the normal, against float64
    quadrature."""
    L0 = 2.0
    n = jnp.asarray([0.0, 0.0, 1.0])
    sky = lambda w: L0 * jnp.maximum(w @ n, 0.0) ** k  # noqa: E731
    exact = 2 * np.pi * L0 / (k + 2)
    for est in ("uniform", "cosine"):
        e, se = estimate_irradiance(jax.random.key(k), N, n, sky, estimator=est)
        assert abs(float(e) - exact) <= 5 * float(se), (est, float(e), exact, float(se))

    axis = np.array([np.sin(np.deg2rad(40)), 0.0, np.cos(np.deg2rad(40))])
    sky_t = lambda w: L0 * jnp.maximum(w @ jnp.asarray(axis, w.dtype), 0.0) ** k  # noqa: E731
    ref = _hemisphere_quadrature(lambda w: L0 * np.maximum(w @ axis, 0.0) ** k, [0, 0, 1])
    e, se = estimate_irradiance(jax.random.key(10 + k), N, n, sky_t, estimator="cosine")
    assert abs(float(e) - ref) <= 5 * float(se) + 1e-4 * ref, (float(e), ref, float(se))


def test_standard_error_is_honest():
    """The reported standard error matches the spread of independent estimates (16 keys):
    their ratio is within [0.6, 1.6] (the sample std of 16 values has ~18 % relative spread)."""
    n = jnp.asarray([0.0, 1.0, 0.0])
    sky = lambda w: 1.0 + 3.0 * jnp.maximum(w[:, 0], 0.0) ** 3  # noqa: E731
    f = jax.jit(lambda key: estimate_irradiance(key, 1024, n, sky, estimator="uniform"))
    es, ses = zip(*[f(jax.random.key(i)) for i in range(16)], strict=True)
    spread = np.std(np.asarray(es), ddof=1)
    ratio = spread / np.mean(np.asarray(ses))
    assert 0.6 < ratio < 1.6, ratio


def test_rgb_sky_and_bad_input():
    n = jnp.asarray([0.0, 0.0, 1.0])
    sky = lambda w: jnp.broadcast_to(jnp.asarray([1.0, 2.0, 3.0]), (w.shape[0], 3))  # noqa: E731
    e, se = estimate_irradiance(jax.random.key(0), 256, n, sky)
    np.testing.assert_allclose(np.asarray(e), np.pi * np.array([1, 2, 3]), rtol=1e-5)
    with pytest.raises(ValueError, match="estimator"):
        estimate_irradiance(jax.random.key(0), 16, n, sky, estimator="golden")
    with pytest.raises(ValueError, match="normal"):
        estimate_irradiance(jax.random.key(0), 16, jnp.ones(2), sky)
    with pytest.raises(ValueError, match="n must be"):
        mc_integrate(jax.random.key(0), lambda x: x, lambda k, n: (jnp.zeros(n), jnp.ones(n)), 1)


def test_mc_integrate_generic():
    """integral_0^1 x^2 dx = 1/3 with uniform samples, and with importance samples of density
    2x (x = sqrt(u)), which lowers the standard error (f/p = x/2 varies less than x^2)."""
    f = lambda x: x**2  # noqa: E731
    uni = lambda k, n: (jax.random.uniform(k, (n,)), jnp.ones(n))  # noqa: E731

    def lin(k, n):
        x = jnp.sqrt(jax.random.uniform(k, (n,)))
        return x, 2 * x

    m1, s1 = mc_integrate(jax.random.key(0), f, uni, N)
    m2, s2 = mc_integrate(jax.random.key(1), f, lin, N)
    for m, s in ((m1, s1), (m2, s2)):
        assert abs(float(m) - 1 / 3) <= 5 * float(s)
    # std(x^2) = sqrt(1/5 - 1/9) = 0.298; std(x/2) = sqrt(1/8 - 1/9) = 0.118.
    assert float(s2) < 0.5 * float(s1)


# ----------------------------------------------------------------------------------------------
# Warps: sample moments against closed forms, pdfs integrate to one


def _moment_check(x, exact):
    x = np.asarray(x, np.float64)
    se = x.std(ddof=1) / np.sqrt(len(x))
    assert abs(x.mean() - exact) <= 5 * se + 1e-6, (x.mean(), exact, se)


def test_warp_moments():
    u = jax.random.uniform(jax.random.key(3), (N, 2))
    w = S.square_to_uniform_hemisphere(u)
    assert np.allclose(np.linalg.norm(np.asarray(w), axis=-1), 1, atol=1e-6) and np.all(np.asarray(w)[:, 2] >= 0)
    _moment_check(w[:, 2], 1 / 2)  # E[cos] under 1/(2 pi): integral cos / (2 pi) = 1/2
    w = S.square_to_cosine_hemisphere(u)
    _moment_check(w[:, 2], 2 / 3)  # E[cos] under cos/pi: integral cos^2 / pi = 2/3
    f = 20.0
    w = S.square_to_phong_lobe(u, jnp.asarray(f))
    _moment_check(w[:, 2], (f + 1) / (f + 2))  # E[cos] under (f+1)/(2 pi) cos^f
    cos_max = 0.9
    w = S.square_to_cone(u, jnp.asarray(1 - cos_max))
    assert np.all(np.asarray(w)[:, 2] >= cos_max - 1e-6)
    _moment_check(w[:, 2], (1 + cos_max) / 2)  # cos uniform on [cos_max, 1]
    w = S.square_to_uniform_sphere(u)
    _moment_check(w[:, 2], 0.0)
    _moment_check(w[:, 2] ** 2, 1 / 3)


def test_pdfs_integrate_to_one():
    """Midpoint rule in theta (float64 grid fed to the float32 pdfs): error ~ (pi/4000)^2."""
    th = (np.arange(4000) + 0.5) * np.pi / 4000
    dw = 2 * np.pi * np.sin(th) * (np.pi / 4000)  # integrated over phi
    c = jnp.asarray(np.cos(th), jnp.float32)
    for name, pdf in [("uniform", S.uniform_hemisphere_pdf(c)), ("cosine", S.cosine_hemisphere_pdf(c)),
                      ("phong", S.phong_lobe_pdf(c, jnp.asarray(30.0)) * (c > 0))]:
        total = float(np.sum(np.asarray(pdf, np.float64) * dw))
        assert abs(total - 1) < 1e-3, (name, total)


def test_orthonormal_frame():
    n = jax.random.normal(jax.random.key(0), (64, 3))
    n = jnp.concatenate([n / jnp.linalg.norm(n, axis=-1, keepdims=True), jnp.asarray([[0, 0, -1.0], [0, 0, 1.0]])])
    t, b = S.orthonormal_frame(n)
    m = np.stack([np.asarray(t), np.asarray(b), np.asarray(n)], -2)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(m), 1, atol=1e-5)  # right-handed


# ----------------------------------------------------------------------------------------------
# Sample generators


def test_hash_uniform_numbers():
    """Chi-square of 64 bins over 65536 numbers: 63 degrees of freedom, mean 63, sd 11.2;
    assert < 63 + 5 sd. Consecutive counters must not be correlated (lag-1 correlation
    ~ N(0, 1/sqrt(n)) = 0.004)."""
    x = np.asarray(S.to_unit_float(S.hash_u32(jnp.arange(65536, dtype=jnp.uint32))))
    assert x.min() >= 0 and x.max() < 1
    counts = np.bincount((x * 64).astype(int), minlength=64)
    chi2 = np.sum((counts - 1024) ** 2 / 1024)
    assert chi2 < 63 + 5 * 11.2, chi2
    assert abs(np.corrcoef(x[:-1], x[1:])[0, 1]) < 5 * 0.004


@pytest.mark.parametrize("n", [1, 5, 16, 37])
def test_kensler_permutation_is_bijective(n):
    for seed in (0, 12345, 0xDEADBEEF):
        p = np.asarray(S.kensler_permute(jnp.arange(n, dtype=jnp.uint32), n, jnp.uint32(seed)))
        assert sorted(p.tolist()) == list(range(n))


def _is_net(x, y, m):
    """Every elementary interval [a/2^i, (a+1)/2^i) x [b/2^(m-i), ...) holds exactly one point."""
    for i in range(m + 1):
        cells = (np.floor(x * 2**i).astype(int) << (m - i)) + np.floor(y * 2 ** (m - i)).astype(int)
        if len(np.unique(cells)) != 2**m:
            return False
    return True


def test_sobol_and_scrambled_sobol_are_nets():
    """The first 2^m points of Sobol dimensions (0, 1) form a (0, m, 2)-net; Owen scrambling
    and Burley's index shuffle keep that (for the shuffled, any aligned block of 2^m points)."""
    m = 6
    idx = jnp.arange(2**m, dtype=jnp.uint32)
    to01 = lambda b: np.asarray(b, np.float64) / 2**32  # noqa: E731
    x, y = to01(S.sobol_u32(idx, 0)), to01(S.sobol_u32(idx, 1))
    assert _is_net(x, y, m)
    sx = to01(S.owen_scramble(S.sobol_u32(idx, 0), jnp.uint32(7)))
    sy = to01(S.owen_scramble(S.sobol_u32(idx, 1), jnp.uint32(99)))
    assert _is_net(sx, sy, m)
    shuffled = S.owen_scramble(idx, jnp.uint32(4242))
    assert _is_net(to01(S.sobol_u32(shuffled, 0)), to01(S.sobol_u32(shuffled, 1)), m)
    assert not np.array_equal(np.asarray(shuffled), np.asarray(idx))


def test_stratified_pad_fills_strata():
    spp = 16
    s = jnp.arange(spp, dtype=jnp.uint32)
    streams = S.path_stream(S.sample_seeds(jax.random.key(0), s), jnp.uint32(3))
    pseed = S.pixel_seed(jnp.uint32(5), jnp.uint32(3))
    u = np.stack(S.sample_pad("stratified", stream=streams, pixel_seed=pseed, sample_index=s, spp=spp, pad=1), -1)
    for pair in range(2):
        cells = np.floor(u[:, 2 * pair] * 4).astype(int) * 4 + np.floor(u[:, 2 * pair + 1] * 4).astype(int)
        assert sorted(cells.tolist()) == list(range(16))
    # The two pairs visit the strata in different orders (no correlation between dimensions).
    assert not np.allclose(np.floor(u[:, 0] * 4), np.floor(u[:, 2] * 4))
    for kind in S.SAMPLERS:
        v = np.stack(S.sample_pad(kind, stream=streams, pixel_seed=pseed, sample_index=s, spp=spp, pad=2), -1)
        assert v.shape == (spp, 4) and v.min() >= 0 and v.max() < 1
