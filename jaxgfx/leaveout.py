"""Measuring what a compiled render contains: program size and time, for "leave out what a scene
does not need".

A scene's static fields (which lights cast shadows, which material terms are non-zero, whether
anything emits) decide which branches of a renderer are traced at all (CONTRIBUTING.md, code style 2).
This module makes that visible as numbers:

- :func:`count_equations` counts the equations of a jaxpr *recursively*, through the bodies of
  ``scan``, ``while``, ``cond``, ``pjit``/``jit``, ``custom_jvp``/``custom_vjp`` and any other
  primitive that carries sub-jaxprs in its parameters. (The top level of a jitted render is one
  ``pjit`` equation, so counting only the top level says nothing.)
- :func:`render_jaxpr` traces ``jaxgfx.render``'s program for a scene with ``jax.make_jaxpr``,
  the scene's arrays as arguments and its static fields baked in, exactly as ``render`` jits it.
- :func:`hlo_op_count` counts the operations of the lowered StableHLO module
  (``jax.jit(...).lower(...).as_text()``), i.e. what XLA is handed before its own optimisation;
  :func:`cost_analysis` reports XLA's estimate (flops, bytes) of the compiled program.
- :func:`time_render` times compilation (``lower(...).compile()``) apart from the steady-state
  call (best of ``repeats`` after one warm-up call).

Program size is deterministic, so tests may compare it; times belong in benchmarks and reports.
"""

from __future__ import annotations

import re
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore
from jaxtyping import PRNGKeyArray

from .scene._types import Scene

__all__ = [
    "ProgramSize",
    "Timing",
    "iter_equations",
    "count_equations",
    "primitive_counts",
    "render_program",
    "render_jaxpr",
    "program_size",
    "hlo_op_count",
    "cost_analysis",
    "time_render",
    "time_callable",
    "PairTiming",
    "time_pair",
    "Measurement",
    "measure",
    "LeaveOutCase",
    "cases",
    "hidden_triangles",
    "shading_scene",
    "shading_program",
]


# ----------------------------------------------------------------------------------------------
# Counting equations


def _as_jaxpr(j):
    """A ``Jaxpr`` from a ``Jaxpr`` or ``ClosedJaxpr``."""
    return j.jaxpr if isinstance(j, jcore.ClosedJaxpr) else j


def iter_equations(jaxpr) -> Iterator:
    """Every equation of ``jaxpr`` and, depth first, of every sub-jaxpr in its equations' params.

    A sub-jaxpr that appears in several equations (a ``cond`` branch reused, a shared ``pjit``)
    is counted each time it appears: that is how often it is in the program handed to XLA.
    """
    stack = [_as_jaxpr(jaxpr)]
    while stack:
        j = stack.pop()
        for eqn in j.eqns:
            yield eqn
            stack.extend(jcore.jaxprs_in_params(eqn.params))


def count_equations(jaxpr) -> int:
    """Number of equations of ``jaxpr``, counted recursively through all sub-jaxprs."""
    return sum(1 for _ in iter_equations(jaxpr))


def primitive_counts(jaxpr) -> Counter:
    """How often each primitive occurs (recursively); e.g. ``counts["while"]``, ``counts["pow"]``."""
    return Counter(eqn.primitive.name for eqn in iter_equations(jaxpr))


# ----------------------------------------------------------------------------------------------
# The program of ``jaxgfx.render`` for one scene


def _default_key(scene: Scene, key) -> PRNGKeyArray:
    if key is None:
        return jax.random.key(scene.render.seed)
    if isinstance(key, int):
        return jax.random.key(key)
    return key


def render_program(scene: Scene, *, key: PRNGKeyArray | int | None = None) -> tuple[Callable, tuple]:
    """``(f, args)``: a pure function of the scene's arrays and the key that renders ``scene``,
    the way ``jaxgfx.render`` compiles it (static fields baked in), and its arguments."""
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a Scene from jaxgfx.load_scene, got {type(scene).__name__}")
    from .render import render_fn

    fn = render_fn(scene.render.method)  # ValueError on an unknown method, before tracing
    dynamic, static = eqx.partition(scene, eqx.is_array)

    def f(dynamic, key):
        return fn(eqx.combine(dynamic, static), key)

    return f, (dynamic, _default_key(scene, key))


def render_jaxpr(scene: Scene, *, key: PRNGKeyArray | int | None = None):
    """The ``ClosedJaxpr`` of rendering ``scene`` (``jax.make_jaxpr``; nothing is compiled)."""
    f, args = render_program(scene, key=key)
    return jax.make_jaxpr(f)(*args)


@dataclass(frozen=True)
class ProgramSize:
    """Size of one scene's render program."""

    equations: int  # jaxpr equations, recursive through sub-jaxprs
    primitives: Counter  # per primitive name, recursive
    hlo_ops: int | None = None  # StableHLO operations of the lowered module (when asked for)

    def count(self, primitive: str) -> int:
        return self.primitives.get(primitive, 0)


def program_size(scene: Scene, *, key: PRNGKeyArray | int | None = None, hlo: bool = False) -> ProgramSize:
    """Equation count (recursive) and primitive histogram of ``scene``'s render program; with
    ``hlo`` also the StableHLO op count of the lowered module (slower: lowers the program)."""
    jaxpr = render_jaxpr(scene, key=key)
    counts = primitive_counts(jaxpr)
    return ProgramSize(
        equations=int(sum(counts.values())),
        primitives=counts,
        hlo_ops=hlo_op_count(scene, key=key) if hlo else None,
    )


# A StableHLO op line looks like `%3 = stablehlo.add %1, %2 : tensor<...>` or
# `%5:2 = "stablehlo.while"(...)`, or (results-free) `stablehlo.return %x` / `func.return`.
_HLO_OP = re.compile(r"(?:^|\s)\"?((?:stablehlo|chlo|mhlo|func|sdy)\.[a-z_]+)\"?[\s(<{]")


def hlo_op_count(scene: Scene, *, key: PRNGKeyArray | int | None = None, by_name: bool = False):
    """Operations in the lowered StableHLO module of ``scene``'s render (before XLA optimises).

    Counts every ``stablehlo.*`` / ``chlo.*`` / ``func.*`` operation in the module's text, nested
    regions (while and case bodies) included. With ``by_name`` returns a ``Counter`` instead.
    """
    f, args = render_program(scene, key=key)
    names = _count_hlo(jax.jit(f).lower(*args).as_text())
    return names if by_name else int(sum(names.values()))


def _count_hlo(text: str) -> Counter:
    names = Counter()
    for line in text.splitlines():
        m = _HLO_OP.search(line)
        if m:
            names[m.group(1)] += 1
    return names


def cost_analysis(scene: Scene, *, key: PRNGKeyArray | int | None = None) -> dict:
    """XLA's cost estimate of the compiled program (``flops``, ``bytes accessed``, ... where the
    backend reports them). Compiles the program."""
    f, args = render_program(scene, key=key)
    ca = jax.jit(f).lower(*args).compile().cost_analysis()
    if isinstance(ca, (list, tuple)):  # older jax returned one dict per device
        ca = ca[0] if ca else {}
    return dict(ca or {})


# ----------------------------------------------------------------------------------------------
# Timing: compile apart from the steady-state call


@dataclass(frozen=True)
class Timing:
    compile_s: float  # jax.jit(f).lower(...).compile()
    run_s: float  # best steady-state call (after one warm-up)
    runs: tuple  # every timed call


def time_callable(f: Callable, *args, repeats: int = 3) -> Timing:
    """Compile ``jax.jit(f)`` for ``args`` (timed), warm it up once, then time ``repeats`` calls
    (each waited for with ``block_until_ready``)."""
    if repeats < 1:
        raise ValueError(f"repeats: expected at least 1, got {repeats}")
    t0 = time.perf_counter()
    compiled = jax.jit(f).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
    return Timing(compile_s=compile_s, run_s=float(np.min(runs)), runs=tuple(runs))


def time_render(scene: Scene, *, key: PRNGKeyArray | int | None = None, repeats: int = 3) -> Timing:
    """Compile time and best steady-state time of rendering ``scene`` (the program of
    :func:`render_program`)."""
    f, args = render_program(scene, key=key)
    return time_callable(f, *args, repeats=repeats)


@dataclass(frozen=True)
class PairTiming:
    """Two programs timed against each other in the same run, interleaved (:func:`time_pair`).

    ``ratio`` is ``a_s / b_s`` (best against best); ``ratio_lo`` and ``ratio_hi`` are the lowest
    and highest of the per-round ratios ``a_i / b_i``, where round ``i`` timed ``a`` and ``b`` back
    to back: a slow neighbour slows both calls of a round alike, so the spread of the per-round
    ratios is the spread the comparison has on this machine."""

    a_s: float  # best (minimum) time of one call of a
    b_s: float  # best time of one call of b
    ratio: float  # a_s / b_s
    ratio_lo: float  # lowest per-round a_i / b_i
    ratio_hi: float  # highest per-round a_i / b_i
    ratio_median: float  # median per-round a_i / b_i
    ratio_q25: float  # lower quartile of the per-round ratios
    ratio_q75: float  # upper quartile
    rounds: int
    calls: int  # calls of each program per timed sample (fast programs are timed in batches)

    @property
    def spread(self) -> str:
        return f"{self.ratio_lo:.3g}-{self.ratio_hi:.3g}"


def _sample(f: Callable, calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        out = f()
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / calls


def time_pair(a: Callable, b: Callable, *, rounds: int = 7, min_sample_s: float = 0.02,
              max_calls: int = 1000) -> PairTiming:
    """Time two zero-argument callables (compiled programs with their arguments bound) against
    each other: ``rounds`` rounds, each timing ``a`` and ``b`` back to back, the order alternating
    between rounds so that neither always runs first. A program faster than ``min_sample_s`` is
    called ``calls`` times per sample (the same count for both, chosen from a warm-up call of
    each) so that a sample is long against the clock's resolution and the call overhead.

    Returns best-against-best and the range of the per-round ratios (see :class:`PairTiming`)."""
    if rounds < 1:
        raise ValueError(f"rounds: expected at least 1, got {rounds}")
    warm = min(_sample(a, 1), _sample(b, 1))  # also the warm-up call of each
    calls = int(min(max_calls, max(1, np.ceil(min_sample_s / max(warm, 1e-9)))))
    ta, tb = [], []
    for i in range(rounds):
        if i % 2 == 0:
            ta.append(_sample(a, calls))
            tb.append(_sample(b, calls))
        else:
            tb.append(_sample(b, calls))
            ta.append(_sample(a, calls))
    ta, tb = np.asarray(ta), np.asarray(tb)
    per_round = ta / tb
    return PairTiming(a_s=float(ta.min()), b_s=float(tb.min()), ratio=float(ta.min() / tb.min()),
                      ratio_lo=float(per_round.min()), ratio_hi=float(per_round.max()),
                      ratio_median=float(np.median(per_round)), ratio_q25=float(np.quantile(per_round, 0.25)),
                      ratio_q75=float(np.quantile(per_round, 0.75)), rounds=rounds, calls=calls)


@dataclass(frozen=True)
class Measurement:
    size: ProgramSize  # equations (and HLO ops of the same lowering)
    timing: Timing


def measure(scene: Scene, *, key: PRNGKeyArray | int | None = None, repeats: int = 3) -> Measurement:
    """Program size and timing of ``scene``'s render from one lowering: jaxpr equations
    (recursive), StableHLO ops of the lowered module, compile time, best steady-state run."""
    if repeats < 1:
        raise ValueError(f"repeats: expected at least 1, got {repeats}")
    f, args = render_program(scene, key=key)
    counts = primitive_counts(jax.make_jaxpr(f)(*args))
    lowered = jax.jit(f).lower(*args)
    hlo = _count_hlo(lowered.as_text())
    t0 = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
    size = ProgramSize(equations=int(sum(counts.values())), primitives=counts, hlo_ops=int(sum(hlo.values())))
    return Measurement(size, Timing(compile_s=compile_s, run_s=float(np.min(runs)), runs=tuple(runs)))


# ----------------------------------------------------------------------------------------------
# The leave-out cases: the same scene with one feature on and off


@dataclass(frozen=True)
class LeaveOutCase:
    """A scene with a feature the renderer can leave out, and the same scene without it."""

    name: str  # e.g. "shadows (raytrace)"
    feature: str  # what is left out when the scene does not need it
    on: Scene
    off: Scene


def _default(method: str, size: int, **changes):
    from .scene import load_scene

    overrides = {"render": {"method": method, "width": size, "height": size, **changes.pop("render", {})}}
    overrides.update(changes)
    return load_scene("default", overrides=overrides)


def _default_lights(cast_shadows: bool) -> list:
    # default.toml's lights, with the point light's shadow flag set.
    return [{"type": "point", "position": [2.5, 4, 3], "color": [0.9, 0.9, 0.85], "cast_shadows": cast_shadows},
            {"type": "ambient", "color": [0.15, 0.15, 0.18]}]


def _emitter_scenes(size: int, spp: int):
    """sphere-on-floor (an emissive sphere lights it) and the same scene with the sphere's
    emission 0 and a point light at its centre instead, so that both images are lit alike."""
    from .scene import load_scene

    r = {"render": {"width": size, "height": size, "spp": spp}}
    on = load_scene("sphere-on-floor", overrides=r)
    # A sphere of radius R and radiance Le radiates like a point of intensity Le pi R^2 (far away).
    intensity = 250.0 * np.pi * 0.25**2
    off = load_scene("sphere-on-floor", overrides={
        **r, "materials": {"light": {"emission": [0, 0, 0]}},
        "lights": [{"type": "point", "position": [2, 3, 2], "color": [intensity] * 3}]})
    return on, off


def shading_scene(method: str, size: int, *, specular: bool = True, lights: int = 8) -> Scene:
    """A scene whose render time is mostly shading: the camera looks straight down at a bounded
    plane (two triangles for the raster) that fills the whole image, lit by ``lights`` point
    lights without shadows, so every pixel evaluates the Phong model ``lights`` times; with
    ``specular`` the plane's material has a specular colour (shininess 40), else none."""
    from .scene import load_scene

    if lights < 1:
        raise ValueError(f"lights: expected at least one light, got {lights}")
    ring = [(2.0 * np.cos(2 * np.pi * k / lights), 1.0 + 0.25 * (k % 3), 2.0 * np.sin(2 * np.pi * k / lights))
            for k in range(lights)]
    material = {"ambient": [0.2, 0.2, 0.2], "diffuse": [0.5, 0.5, 0.5], "shininess": 40.0,
                "specular": [0.5, 0.5, 0.5] if specular else [0.0, 0.0, 0.0]}
    return load_scene({
        "render": {"method": method, "width": size, "height": size, "background": [0, 0, 0]},
        # Straight down (up is -z so that it is not parallel to the view direction).
        "camera": {"position": [0, 5, 0], "target": [0, 0, 0], "up": [0, 0, -1], "fov_y": 40.0},
        "lights": [{"type": "point", "position": list(p), "color": [0.2, 0.2, 0.2]} for p in ring]
                  + [{"type": "ambient", "color": [0.1, 0.1, 0.1]}],
        "materials": {"floor": material},
        # Half-extent 3 > 5 tan(20 deg) = 1.82, the half-width of the view at the plane.
        "objects": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "tangent": [1, 0, 0],
                     "size": 3.0, "material": "floor"}],
    })


def cases(*, size: int = 32, spp: int = 4, shading_size: int | None = None) -> list[LeaveOutCase]:
    """The leave-out cases at ``size`` x ``size`` pixels (``spp`` for pathtrace; the
    specular cases at ``shading_size``, default ``size``).

    Shadows: the default scene with its point light casting shadows or not. Specular: the
    shading-bound :func:`shading_scene` (eight lights over a plane that fills the image), where
    the specular term is a visible part of the time; in the default scene it is a few operations
    per pixel next to the intersection or rasterization work and its saving is below the timing
    noise. Emitters: the path tracer's sphere-on-floor, lit by its emissive sphere or by a point
    light in its place."""
    out = []
    for method in ("raytrace", "raster"):
        out.append(LeaveOutCase(
            f"shadows ({method})", "no shadow-casting light: no shadow pass",
            _default(method, size, lights=_default_lights(True)),
            _default(method, size, lights=_default_lights(False))))
        out.append(LeaveOutCase(
            f"specular ({method})", "no specular colour in any material: no specular term",
            shading_scene(method, shading_size or size, specular=True),
            shading_scene(method, shading_size or size, specular=False)))
    on, off = _emitter_scenes(size, spp)
    out.append(LeaveOutCase("emitters (pathtrace)", "no emissive object: no emitter sampling", on, off))
    return out


def hidden_triangles(scene: Scene, count: int, *, where: str = "behind", seed: int = 0) -> Scene:
    """``scene`` with ``count`` extra small triangles that the camera cannot see: ``"behind"``
    the camera (every corner with camera-space z > 0) or ``"offscreen"`` (in front, but outside
    the view frustum to the side). Added as one mesh object after the others (the ray tracer's
    BVH is not rebuilt: the scene is meant for the rasterizers)."""
    from .scene._types import Mesh

    if where not in ("behind", "offscreen"):
        raise ValueError(f"where: expected 'behind' or 'offscreen', got {where!r}")
    if count < 1:
        raise ValueError(f"count: expected a positive number of triangles, got {count}")
    rng = np.random.default_rng(seed)
    cam = scene.camera
    m = np.asarray(cam.world_to_camera(), np.float64)
    rot, t = m[:3, :3], m[:3, 3]
    ax, bx, ay, by = (float(v) for v in cam.film_window(scene.render.width, scene.render.height))
    rx, ry = abs(bx) + ax, abs(by) + ay  # half-extents of a centred window holding the film
    if where == "behind":
        centres = np.stack([rng.uniform(-5, 5, count), rng.uniform(-5, 5, count), rng.uniform(0.5, 5, count)], -1)
    else:  # in front, at depth d, beyond x = +-2 d rx (twice the half-width of the view)
        d = rng.uniform(1, 20, count)
        side = np.where(rng.uniform(size=count) < 0.5, -1.0, 1.0)
        scale = np.ones_like(d) if cam.orthographic else d  # a parallel view does not widen
        centres = np.stack([side * scale * rx * rng.uniform(2, 4, count), rng.uniform(-1, 1, count) * scale * ry,
                            -d], -1)
    corners = centres[:, None, :] + rng.uniform(-0.05, 0.05, (count, 3, 3))
    if where == "behind":
        corners[..., 2] = np.maximum(corners[..., 2], 0.1)
    world = (corners.reshape(-1, 3) - t) @ rot  # camera -> world (rot is orthonormal)
    mesh = Mesh(vertices=jnp.asarray(world, scene.dtype),
                faces=jnp.arange(3 * count, dtype=jnp.int32).reshape(count, 3),
                material=scene.objects[0].material)
    return eqx.tree_at(lambda s: s.objects, scene, scene.objects + (mesh,))


def shading_program(scene: Scene) -> tuple[Callable, tuple]:
    """``(f, args)``: the Phong sum alone (``jaxgfx.shading.phong`` with the scene's lights) at
    the points a :func:`shading_scene` image sees, one per pixel: the part of its render that
    the specular term belongs to, timed without the renderer around it. The points are where
    the pixel-centre rays meet the plane ``y = 0`` (normal +y, viewer direction back to the
    camera), computed once here; ``f(p, n, v)`` is what is timed."""
    from .camera import camera_rays
    from .shading import phong

    if not isinstance(scene, Scene) or len(scene.objects) != 1:
        raise ValueError("scene: expected a scene made by jaxgfx.leaveout.shading_scene")
    r, cam = scene.render, scene.camera
    o, d = camera_rays(cam, r.height, r.width)
    p = o + (-o[..., 1:2] / d[..., 1:2]) * d  # the plane y = 0 (every ray meets it: it looks down)
    n = jnp.broadcast_to(jnp.asarray([0.0, 1.0, 0.0], p.dtype), p.shape)
    v = -d
    mat, lights = scene.materials["floor"], scene.lights

    def f(p, n, v):
        return phong(mat, p, n, v, lights)

    return f, (p, n, v)
