"""Exercise 06: the Phong reflection model (Phong 1975; lecture notes 2.2, exam answers 1).

With one white-or-coloured point light of intensity I (no distance falloff), the course model is

    C = Ce + Ca + I * (Cd max(0, n . wi) + Cs max(0, v . wr)^f)

where n is the unit surface normal, wi the unit vector from the point to the light, v the unit
vector from the point to the eye, and wr = 2 (n . wi) n - wi the mirror direction of wi about n.
The specular term is 0 where the light is behind the surface (n . wi <= 0). Surfaces are
two-sided: if n points away from the eye (n . v < 0) it is flipped first. Inputs are NOT assumed
to be unit length: normalise them.
"""

import jax.numpy as jnp

# Choices for phong_components: what each symbol of the model stands for.
COMPONENT_CHOICES = {
    "A": "light the surface gives off by itself, with no light source at all",
    "B": "a constant base colour standing in for light bounced around the environment",
    "C": "matte reflection, brighter when the light hits the surface head-on, the same from every view",
    "D": "the highlight, bright where the light's mirror direction points at the eye",
    "E": "how tight the highlight is: larger values give a smaller, sharper highlight",
    "F": "the fraction of light transmitted through the surface",
}


def _normalize(x):
    return x / jnp.linalg.norm(x, axis=-1, keepdims=True)


def reflect(w, n):
    """Mirror the unit vector ``w`` (pointing away from the surface) about the unit normal ``n``:
    wr = 2 (n . w) n - w."""
    w, n = jnp.asarray(w), jnp.asarray(n)
    return 2 * jnp.sum(n * w, axis=-1, keepdims=True) * n - w


def phong(p, n, eye, light_pos, light_color, *, emission, ambient, diffuse, specular, shininess):
    """Colour (3,) of the surface point ``p`` with normal ``n`` seen from ``eye`` (all (3,)),
    lit by a point light at ``light_pos`` with intensity ``light_color`` (3,).

    Material: ``emission`` Ce, ``ambient`` Ca, ``diffuse`` Cd, ``specular`` Cs (each (3,)) and
    ``shininess`` f (scalar).
    """
    p = jnp.asarray(p)
    n = _normalize(jnp.asarray(n))
    v = _normalize(jnp.asarray(eye) - p)
    n = jnp.where(jnp.dot(n, v) < 0, -n, n)  # two-sided: the normal faces the viewer
    wi = _normalize(jnp.asarray(light_pos) - p)
    ndotl = jnp.dot(n, wi)
    wr = reflect(wi, n)
    spec = jnp.where(ndotl > 0, jnp.maximum(jnp.dot(v, wr), 0.0) ** shininess, 0.0)
    direct = jnp.asarray(diffuse) * jnp.maximum(ndotl, 0.0) + jnp.asarray(specular) * spec
    return jnp.asarray(emission) + jnp.asarray(ambient) + jnp.asarray(light_color) * direct


def seed_sphere_k(light=None):
    """The centre pixel of exam answers 1's sphere is (k, k, k): compute k with :func:`phong`.

    Sphere: radius 1 at the origin; camera at (3, 0, 0) looking along -x (the centre pixel's ray
    hits the sphere at h = (1, 0, 0), normal n = h); a white point light at ``light`` ((3,);
    default (2, 0, 1), the exam's; the grader also moves it); Ce = Ca = 0,
    Cd = Cs = (0.5, 0.5, 0.5), f = 1. Returns k as a scalar.
    """
    light = jnp.array([2.0, 0.0, 1.0]) if light is None else jnp.asarray(light)
    eye = jnp.array([3.0, 0.0, 0.0])
    d = jnp.array([-1.0, 0.0, 0.0])
    # Ray-sphere: |eye + t d|^2 = 1 -> t = 2, the nearer root.
    b = jnp.dot(d, eye)
    t = -b - jnp.sqrt(b * b - (jnp.dot(eye, eye) - 1.0))
    h = eye + t * d
    half = jnp.full(3, 0.5)
    c = phong(h, h, eye, light, jnp.ones(3), emission=jnp.zeros(3),
              ambient=jnp.zeros(3), diffuse=half, specular=half, shininess=1.0)
    return c[0]


def phong_components(choices=None):
    """Match each symbol of the model to its meaning among ``choices``.

    Args:
      choices: dict {letter: meaning}; default ``COMPONENT_CHOICES`` (the course's question; the
        grader also asks the same meanings under other letters).

    Returns:
      dict {"Ce": letter, "Ca": letter, "Cd": letter, "Cs": letter, "f": letter}.
    """
    choices = COMPONENT_CHOICES if choices is None else choices
    meaning = {"Ce": "light the surface gives off by itself", "Ca": "a constant base colour",
               "Cd": "matte reflection", "Cs": "the highlight, bright where", "f": "how tight the highlight is"}
    return {sym: next(k for k, text in choices.items() if text.startswith(part)) for sym, part in meaning.items()}
