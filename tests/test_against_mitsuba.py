"""Regressions found by comparing the path tracer with Mitsuba 3 on random small scenes.

They need no Mitsuba at run time: the expected values are closed forms."""

import jax
import jax.numpy as jnp
import numpy as np

import jaxgfx
from jaxgfx._core.lights import power_heuristic


def test_power_heuristic_survives_densities_whose_square_overflows():
    # An area light seen edge-on from far away has a solid-angle pdf d^2 / (A cos) beyond
    # sqrt(float32 max) ~ 1.8e19; squaring it gave inf / inf = NaN.
    a = jnp.array([1e20, 3e38, jnp.inf, 2.0, 0.0, 1e-30], jnp.float32)
    b = jnp.array([1e19, 3e38, 1.0, 1.0, 0.0, 1e-31], jnp.float32)
    w, w_rev = np.asarray(power_heuristic(a, b)), np.asarray(power_heuristic(b, a))
    np.testing.assert_allclose(w, [100 / 101, 0.5, 1.0, 0.8, 0.0, 100 / 101], rtol=1e-6)
    np.testing.assert_allclose(w_rev, [1 / 101, 0.5, 0.0, 0.2, 0.0, 1 / 101], rtol=1e-5, atol=1e-7)
    g = jax.grad(lambda x: power_heuristic(x, jnp.float32(2.0)))(jnp.float32(1.0))
    np.testing.assert_allclose(float(g), 8 / 25, rtol=1e-6)  # d/da a^2 / (a^2 + 4) at a = 1


def test_floor_near_the_horizon_under_a_small_area_light_is_finite():
    # The camera looks along an infinite floor, so its lower rows meet the floor more than 1e5
    # away; from there the small horizontal emitter is seen edge-on and its pdf overflows
    # when squared for the MIS weight. Every pixel must stay finite (and non-negative).
    light = {"emission": [5.0, 5.0, 5.0], "diffuse": [0, 0, 0]}
    sd = {"render": {"method": "pathtrace", "width": 4, "height": 4, "spp": 4, "max_depth": 2, "estimator": "mis"},
          "camera": {"position": [0, 1, 0], "direction": [0, 0, -1], "fov_y": 0.001},
          "materials": {"floor": {"diffuse": [0.5, 0.5, 0.5]}, "light": light},
          "objects": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "material": "floor"},
                      {"type": "plane", "point": [0, 0.01, -1.0], "normal": [0, 1, 0], "size": 0.01,
                       "material": "light"},
                      {"type": "mesh", "vertices": [[0.2, 0.01, -1], [0.22, 0.01, -1], [0.2, 0.01, -1.02]],
                       "faces": [[0, 1, 2]], "material": "light"}]}
    img = np.asarray(jaxgfx.render(jaxgfx.load_scene(sd), key=jax.random.key(0)))
    assert np.isfinite(img).all(), np.argwhere(~np.isfinite(img).all(-1)).tolist()
    assert (img >= 0).all()
