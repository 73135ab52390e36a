"""A new light type is one class and one scene-file entry (docs/architecture.md).

The spot light below is written here, outside the library, the way a new light is added to
``jaxgfx/_core/lights.py``: a subclass of :class:`AbstractLight` that answers ``incidence``
(the course Phong model: raster, soft, raytrace) and ``sample`` (next-event estimation: the path
and distribution tracers), plus its entry in ``LIGHT_TYPES`` (how the scene file's keys are
read). Nothing else is touched, and every method renders with it.
"""

from __future__ import annotations

import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import Array, Float

import jaxgfx
from jaxgfx._core.lights import AbstractLight, LightSample
from jaxgfx._core.vec import V3, safe_unit
from jaxgfx.scene import _load

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

SIZE = 24


class SpotLight(AbstractLight):
    """A point light of intensity ``color`` inside the cone of half-angle ``cutoff_deg`` around
    ``axis`` (the direction it shines), dark outside; inverse-square in every method."""

    position: Float[Array, "3"]
    axis: Float[Array, "3"]
    color: Float[Array, "3"]
    cutoff_deg: Float[Array, ""]
    cast_shadows: bool = eqx.field(static=True, default=False)
    shadow_map: ClassVar[str | None] = "point"  # a cube map around the position serves a cone too

    def _towards(self, p: V3):
        to = V3.of(self.position) - p
        d2 = to.dot(to)
        wi = safe_unit(to)
        inside = -wi.dot(V3.of(self.axis)) >= jnp.cos(jnp.deg2rad(self.cutoff_deg))
        return wi, jnp.sqrt(d2), jnp.where(inside & (d2 > 0), 1.0 / jnp.where(d2 > 0, d2, 1.0), 0.0)

    def incidence(self, p: V3):
        return self._towards(p)

    def sample(self, p: V3, here, u) -> LightSample:
        wi, dist, scale = self._towards(p)
        return LightSample(wi, dist, V3.of(self.color), scale, jnp.zeros((), p.x.dtype), True)


SPOT_ENTRY = _load.LightType(SpotLight, {
    "position": _load.LightKey(_load._read_position),
    "axis": _load.LightKey(_load._read_direction),
    "color": _load._COLOUR,
    "cutoff_deg": _load.LightKey(lambda v, path: _load._number(v, path, lo=0, lo_open=True, hi=90)),
    "cast_shadows": _load._SHADOWS,
})

EYE_HEIGHT, FOV_Y, ALBEDO, INTENSITY, CUTOFF = 3.0, 60.0, 0.8, 4.0, 40.0
LIGHT_AT = np.array([0.3, 1.5, -0.2])


def spot_scene(method: str, spp: int = 1) -> dict:
    return {
        "render": {"method": method, "width": SIZE, "height": SIZE, "spp": spp, "max_depth": 2},
        "camera": {"position": [0, EYE_HEIGHT, 0], "target": [0, 0, 0], "up": [0, 0, -1], "fov_y": FOV_Y},
        "lights": [{"type": "spot", "position": LIGHT_AT.tolist(), "axis": [0, -1, 0],
                    "color": [INTENSITY] * 3, "cutoff_deg": CUTOFF}],
        "materials": {"floor": {"diffuse": [ALBEDO] * 3}},
        "objects": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "size": 4.0, "material": "floor"}],
    }


@pytest.fixture
def spot(monkeypatch):
    monkeypatch.setitem(_load.LIGHT_TYPES, "spot", SPOT_ENTRY)


def _course_phong_at_pixel_centres():
    """Float64 reference: the floor point each pixel centre sees (camera straight down, right
    = +x, up = -z), and Cd I cos / d^2 inside the cone; plus the pixels too close to the cone's
    edge to judge (where float32 rounding may put the centre on either side)."""
    r = math.tan(math.radians(FOV_Y) / 2)
    c = (np.arange(SIZE) + 0.5) * 2 / SIZE - 1
    x, y = np.meshgrid(c, -c)  # NDC, row 0 at the top
    p = np.stack([EYE_HEIGHT * r * x, np.zeros_like(x), -EYE_HEIGHT * r * y], -1)
    to = LIGHT_AT - p
    d = np.linalg.norm(to, axis=-1)
    cos_axis = to[..., 1] / d  # the angle to the axis (0, -1, 0), seen from the light
    inside = cos_axis >= math.cos(math.radians(CUTOFF))
    value = np.where(inside, ALBEDO * INTENSITY * (to[..., 1] / d) / d**2, 0.0)
    edge = np.abs(cos_axis - math.cos(math.radians(CUTOFF))) < 1e-4
    return value, edge


@pytest.mark.parametrize("method", ["raster", "raytrace"])
def test_spot_light_from_the_scene_file_in_the_phong_methods(spot, method):
    scene = jaxgfx.load_scene(spot_scene(method))
    assert isinstance(scene.lights[0], SpotLight)
    assert jaxgfx.scene_to_dict(scene)["lights"][0]["type"] == "spot"
    img = np.asarray(jaxgfx.render(scene))
    value, edge = _course_phong_at_pixel_centres()
    assert (value > 0).mean() > 0.2 and (value == 0).mean() > 0.2, "the cone should cover part of the floor"
    # float32 positions (raster: interpolated) against float64: relative 1e-3
    np.testing.assert_allclose(img[~edge], np.repeat(value[~edge][:, None], 3, -1), rtol=1e-3, atol=1e-6)


def test_spot_light_path_traced_matches_whitted(spot):
    """Diffuse floor, direct light only: the path tracer's reflected radiance is
    (Cd / pi) I cos / d^2 where the course model's is Cd I cos / d^2 (Phong's diffuse term has
    no 1/pi), so pi times the path-traced image estimates the Whitted image, pixel by pixel,
    over the same box filter. Judged by Welch's t over independent renders of each."""
    pt, rt = (jaxgfx.load_scene(spot_scene(m, spp=4)) for m in ("pathtrace", "raytrace"))
    runs = 8
    a = np.stack([np.pi * np.asarray(jaxgfx.render(pt, key=jax.random.key(k))).mean(-1) for k in range(runs)])
    b = np.stack([np.asarray(jaxgfx.render(rt, key=jax.random.key(50 + k))).mean(-1) for k in range(runs)])
    diff = a.mean(0) - b.mean(0)
    se2 = a.var(0, ddof=1) / runs + b.var(0, ddof=1) / runs
    # Where every sample of both is the same (inside the cone far from its edge the radiance
    # still varies across a pixel, so this is the dark outside): equal to rounding.
    ok = np.where(se2 > 0, np.abs(diff) <= 4.5 * np.sqrt(se2), np.abs(diff) <= 1e-6)
    # |t| > 4.5 at 7 or more degrees of freedom: probability below 3e-3 per pixel by chance
    assert ok.mean() >= 0.99, f"only {ok.mean():.2%} of the pixels agree"
    z = diff.mean() / np.sqrt(se2.sum() / diff.size**2)
    assert abs(z) <= 4.0, f"mean difference {diff.mean():.2e} is {z:.1f} standard errors from 0"
    assert b.mean() > 0.05
