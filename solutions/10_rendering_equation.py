"""Exercise 10: the rendering equation and Monte Carlo (Kajiya 1986; exam answers 2).

    L(P, wo) = Le(P, wo) + integral over the hemisphere of L(P, -wi) f(P, wi, wo) (wi . n) dwi

The integral is estimated by sampling: for directions w_k drawn with density p(w),
(1/N) sum_k g(w_k) / p(w_k) has expectation integral g(w) dw (unbiased). Uniform directions on
the hemisphere have p = 1 / (2 pi); their cos(theta) = w . n is uniform on [0, 1].

Irradiance from an environment of radiance L(w): E = integral L(w) cos(theta) dw. For the linear
sky L(w) = base + gradient . w used below, E = pi base + (2 pi / 3) gradient . n (the integral of
cos over the hemisphere is pi, and of (w . u) cos is (2 pi / 3) u . n).

A furnace: the camera inside a closed room whose walls all emit Le and reflect diffusely with
albedo rho. Every path hits a wall at every bounce. With max_depth counted as Mitsuba does
(1 = the emitter seen directly, 2 = one bounce, ...) the exact radiance is
Le (1 + rho + ... + rho^(D-1)) = Le (1 - rho^D) / (1 - rho). Sampling the bounce direction
uniformly, each bounce multiplies the path throughput by f cos / p = (rho / pi) cos 2 pi = 2 rho cos.
"""

import jax
import jax.numpy as jnp

TERM_CHOICES = {
    "a": "light emitted by P itself towards wo",
    "b": "light arriving at P from the direction wi",
    "c": "how much of the light arriving from wi is scattered towards wo (the BRDF)",
    "d": "the cosine between the incoming direction and the normal at P (foreshortening)",
    "e": "the light leaving P towards wo (the unknown)",
    "f": "the solid angle of the light source",
}

DIFFICULTY_STATEMENTS = {
    "A": "the unknown L appears on both sides of the equation, inside the integral",
    "B": "the integral has no closed form in general, so it must be estimated numerically",
    "C": "shadowing by other objects makes the integrand discontinuous",
    "D": "the BRDF of a diffuse surface is zero",
    "E": "choosing samples for low noise and short render times is not trivial",
    "F": "the cosine term makes the integral negative",
}


def _basis(n):
    """Two unit tangents t1, t2 with (t1, t2, n) orthonormal (Duff et al. 2017, branchless)."""
    sign = jnp.where(n[2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[2])
    b = n[0] * n[1] * a
    t1 = jnp.stack([1.0 + sign * n[0] * n[0] * a, sign * b, -sign * n[0]])
    t2 = jnp.stack([b, sign + n[1] * n[1] * a, -n[1]])
    return t1, t2


def sample_hemisphere(key, normal):
    """One direction drawn uniformly from the hemisphere around the unit ``normal`` (3,).

    cos(theta) = u1 and phi = 2 pi u2 with u1, u2 uniform on [0, 1): the area of a spherical cap
    grows linearly with 1 - cos(theta), so a uniform cos gives uniform directions.
    Returns a (3,) unit vector w with w . normal >= 0.
    """
    n = jnp.asarray(normal)
    u = jax.random.uniform(key, (2,), n.dtype)
    z = u[0]
    r = jnp.sqrt(jnp.maximum(0.0, 1.0 - z * z))
    phi = 2 * jnp.pi * u[1]
    t1, t2 = _basis(n)
    return r * jnp.cos(phi) * t1 + r * jnp.sin(phi) * t2 + z * n


def irradiance_mc(key, normal, base, gradient, *, n_samples):
    """Monte Carlo estimate of the irradiance at a point with unit ``normal`` under the sky
    L(w) = base + gradient . w, from ``n_samples`` uniform hemisphere directions.
    Returns a scalar whose expectation over keys is pi base + (2 pi / 3) gradient . normal."""
    n = jnp.asarray(normal)
    keys = jax.random.split(key, n_samples)
    w = jax.vmap(lambda k: sample_hemisphere(k, n))(keys)
    radiance = base + w @ jnp.asarray(gradient)
    cos = w @ n
    pdf = 1.0 / (2 * jnp.pi)
    return jnp.mean(radiance * cos / pdf)


def furnace(key, *, albedo, emission, max_depth):
    """One path-traced estimate of the radiance seen inside the furnace described above.

    Args:
      key: PRNG key (one path per key).
      albedo: wall albedo rho in [0, 1).
      emission: wall emitted radiance Le.
      max_depth: longest path (Python int >= 1), counted as Mitsuba does.
    Returns:
      a scalar estimate; its mean over keys is Le (1 - rho^D) / (1 - rho).
    """
    cos = jax.random.uniform(key, (max_depth,))  # uniform hemisphere: cos(theta) ~ U[0, 1)
    radiance = 0.0
    throughput = 1.0
    for depth in range(max_depth):
        radiance = radiance + throughput * emission
        throughput = throughput * (albedo / jnp.pi) * cos[depth] / (1.0 / (2 * jnp.pi))
    return jnp.asarray(radiance)


def rendering_equation_terms(choices=None):
    """What the terms A-D of exam 2's equation L = A + integral B C D dwi mean, where
    A = L^e(P, wo), B = L(P, -wi), C = f_s(P, wi, wo), D = (wi . n_P).

    Args:
      choices: dict {letter: meaning}; default ``TERM_CHOICES`` (the course's question).

    Returns:
      dict {"A": letter, "B": letter, "C": letter, "D": letter} with letters from ``choices``.
    """
    choices = TERM_CHOICES if choices is None else choices
    meaning = {"A": "light emitted by P", "B": "light arriving at P", "C": "how much of the light arriving",
               "D": "the cosine between"}
    return {term: next(k for k, text in choices.items() if text.startswith(part)) for term, part in meaning.items()}


def why_hard(statements=None):
    """The set of letters of ``statements`` (dict {letter: statement}; default
    ``DIFFICULTY_STATEMENTS``, the course's question) that are reasons why the rendering
    equation is hard to solve in general."""
    statements = DIFFICULTY_STATEMENTS if statements is None else statements
    reasons = ("the unknown L appears on both sides", "the integral has no closed form", "shadowing by other",
               "choosing samples")
    return {k for k, text in statements.items() if text.startswith(reasons)}
