"""Monte Carlo integration, the building block of the path tracer, for exercises.

The estimator of ``I = integral of f(x) dx`` from samples ``x_i`` with density ``p`` is
``I_N = (1/N) sum f(x_i) / p(x_i)``: unbiased wherever ``p > 0`` on the support of ``f``, with
standard error ``std(f/p) / sqrt(N)``, so halving the error costs four times the samples, and a
density shaped like ``f`` lowers ``std(f/p)`` (importance sampling).

:func:`estimate_irradiance` applies it to the diffuse lighting equation of lecture notes 4,
``E = integral over the hemisphere of L(w) cos(theta) dw`` (then ``L_o = rho/pi E`` for a
Lambertian surface). Checks with closed forms: a uniform sky of radiance L gives ``E = pi L``
(the cosine integrates to pi), and a sky ``L(w) = L0 max(0, w . n)^k`` gives
``E = 2 pi L0 / (k + 2)``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from . import sampling as S

__all__ = ["mc_integrate", "estimate_irradiance", "IRRADIANCE_ESTIMATORS"]

IRRADIANCE_ESTIMATORS = ("uniform", "cosine")


def mc_integrate(
    key: PRNGKeyArray,
    f: Callable[[Array], Array],
    sampler: Callable[[PRNGKeyArray, int], tuple[Array, Array]],
    n: int,
) -> tuple[Array, Array]:
    """Monte Carlo estimate of ``integral f`` and its standard error.

    Args:
      key: PRNG key.
      f: the integrand, batched: ``f(x)`` for samples ``x`` of shape ``(n, ...)`` returns
        ``(n,)`` or ``(n, c)`` (several integrands at once, e.g. RGB).
      sampler: ``sampler(key, n) -> (x, pdf)`` with ``pdf`` of shape ``(n,)``, the density of
        each sample with respect to the integration measure.
      n: number of samples (>= 2 for a standard error).

    Returns:
      ``(mean, standard_error)``, each of the shape of one ``f`` value.
    """
    if not isinstance(n, int) or n < 2:
        raise ValueError(f"mc_integrate: n must be an integer >= 2 (for a standard error), got {n!r}")
    x, pdf = sampler(key, n)
    fx = jnp.asarray(f(x))
    if fx.shape[:1] != (n,) or pdf.shape != (n,):
        raise ValueError(f"mc_integrate: f(x) must have leading dimension n={n} and pdf shape (n,); "
                         f"got f {fx.shape}, pdf {pdf.shape}")
    # A sample with pdf 0 cannot have been drawn; guard it anyway so that it adds 0, not nan.
    ok = pdf > 0
    ratio = jnp.where(ok.reshape((n,) + (1,) * (fx.ndim - 1)),
                      fx / jnp.where(ok, pdf, 1.0).reshape((n,) + (1,) * (fx.ndim - 1)), 0.0)
    mean = jnp.mean(ratio, axis=0)
    stderr = jnp.std(ratio, axis=0, ddof=1) / jnp.sqrt(n)
    return mean, stderr


def estimate_irradiance(
    key: PRNGKeyArray,
    n_samples: int,
    normal: Float[Array, "3"],
    sky_radiance_fn: Callable[[Float[Array, "n 3"]], Array],
    *,
    estimator: str = "cosine",
) -> tuple[Array, Array]:
    """Irradiance ``E = integral over the hemisphere around normal of L(w) (w . n) dw``.

    Args:
      key: PRNG key.
      n_samples: number of directions (>= 2).
      normal: the surface normal (normalised here).
      sky_radiance_fn: ``L(w)`` for unit directions ``w`` of shape ``(n, 3)`` (pointing away
        from the surface, towards the sky), returning ``(n,)`` or ``(n, 3)``.
      estimator: ``"uniform"`` (density 1/(2 pi): estimates ``2 pi L cos``) or ``"cosine"``
        (density cos/pi: estimates ``pi L``, exact for a uniform sky).

    Returns:
      ``(E, standard_error)``.
    """
    if estimator not in IRRADIANCE_ESTIMATORS:
        raise ValueError(f"estimate_irradiance: estimator must be one of {IRRADIANCE_ESTIMATORS}, "
                         f"got {estimator!r}")
    normal = jnp.asarray(normal)
    if normal.shape != (3,):
        raise ValueError(f"estimate_irradiance: normal must have shape (3,), got {normal.shape}")
    dtype = normal.dtype if jnp.issubdtype(normal.dtype, jnp.floating) else jnp.float32
    normal = normal.astype(dtype)
    normal = normal / jnp.linalg.norm(normal)

    def sampler(k, n):
        u = jax.random.uniform(k, (n, 2), dtype)
        if estimator == "uniform":
            local = S.square_to_uniform_hemisphere(u)
            pdf = S.uniform_hemisphere_pdf(local[:, 2])
        else:
            local = S.square_to_cosine_hemisphere(u)
            pdf = S.cosine_hemisphere_pdf(local[:, 2])
        return S.to_world(local, normal), pdf

    def integrand(w):
        radiance = jnp.asarray(sky_radiance_fn(w))
        cos = jnp.maximum(w @ normal, 0.0)
        return radiance * (cos if radiance.ndim == 1 else cos[:, None])

    return mc_integrate(key, integrand, sampler, n_samples)
