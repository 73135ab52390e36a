"""Benchmark of the geometry module: one Loop step on a large mesh, and cardinal splines.

``jaxgfx bench geometry [--level L] [--repeats R] [--out FILE]`` (or ``python -m
jaxgfx.bench.geometry``). For Loop subdivision it separates the three costs that behave
differently: building the topology (numpy, once per connectivity), compiling the JAX position
update (once per shape), and running it (every call, steady state, median of ``R`` runs).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..geometry.loop import loop_apply, loop_topology
from ..geometry.mesh import icosphere
from ..geometry.spline import arc_length_parameters, cardinal_spline


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _compile_time(jitted, *args) -> tuple[float, Callable]:
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    return time.perf_counter() - t0, compiled


def run(level: int = 6, repeats: int = 5, n_spline: int = 1_000_000) -> list[tuple[str, str, str]]:
    """Return rows ``(what, size, seconds)``."""
    rows: list[tuple[str, str, str]] = []
    verts, faces = icosphere(level)
    size = f"{len(faces):,} faces -> {4 * len(faces):,}"

    topo_times = []
    for _ in range(max(1, min(repeats, 3))):
        t0 = time.perf_counter()
        topo = loop_topology(faces, len(verts))
        topo_times.append(time.perf_counter() - t0)
    rows.append(("Loop topology (numpy)", size, f"{statistics.median(topo_times):.3f}"))

    v = jnp.asarray(verts, jnp.float32)
    # The topology is passed as an argument, not closed over: a closure would bake its ~2 million
    # indices and weights into the program as constants and slow the compile down.
    step = jax.jit(loop_apply)
    t_compile, compiled = _compile_time(step, v, topo)
    rows.append(("Loop step: JAX compile", size, f"{t_compile:.3f}"))
    t_run = _median_time(lambda: compiled(v, topo), repeats)
    rows.append(("Loop step: run (steady)", size, f"{t_run:.4f}"))

    grad = jax.jit(jax.grad(lambda x, t: jnp.sum(jnp.sin(loop_apply(x, t)))))
    t_compile, compiled_grad = _compile_time(grad, v, topo)
    rows.append(("Loop step grad: JAX compile", size, f"{t_compile:.3f}"))
    rows.append(
        (
            "Loop step grad: run (steady)",
            size,
            f"{_median_time(lambda: compiled_grad(v, topo), repeats):.4f}",
        )
    )

    rng = np.random.default_rng(0)
    points = jnp.asarray(rng.standard_normal((100, 3)), jnp.float32)
    u = jnp.asarray(rng.uniform(0, 97, n_spline), jnp.float32)
    spline = jax.jit(lambda p, uu: cardinal_spline(p, uu, s=0.5))
    t_compile, compiled_spline = _compile_time(spline, points, u)
    ssize = f"100 points, {n_spline:,} u"
    rows.append(("cardinal_spline: JAX compile", ssize, f"{t_compile:.3f}"))
    rows.append(
        ("cardinal_spline: run (steady)", ssize,
         f"{_median_time(lambda: compiled_spline(points, u), repeats):.4f}")
    )  # fmt: skip

    arc = jax.jit(lambda p: arc_length_parameters(p, 1000, s=0.5, table_size=256))
    t_compile, compiled_arc = _compile_time(arc, points)
    asize = "100 points, 1,000 samples, 256/segment"
    rows.append(("arc_length_parameters: JAX compile", asize, f"{t_compile:.3f}"))
    rows.append(
        ("arc_length_parameters: run (steady)", asize,
         f"{_median_time(lambda: compiled_arc(points), repeats):.4f}")
    )  # fmt: skip
    return rows


def to_markdown(rows: list[tuple[str, str, str]]) -> str:
    dev = jax.devices()[0]
    head = (
        f"jaxgfx geometry bench: jax {jax.__version__}, {dev.platform} ({dev.device_kind}), "
        f"python {platform.python_version()}\n\n"
        "| what | size | seconds |\n| --- | --- | ---: |\n"
    )
    return head + "".join(f"| {a} | {b} | {c} |\n" for a, b, c in rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="jaxgfx bench geometry", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--level", type=int, default=6, help="icosphere level (6: 81,920 faces)")
    parser.add_argument("--repeats", type=int, default=5, help="runs per steady-state median")
    parser.add_argument("--n-spline", type=int, default=1_000_000, help="spline parameters")
    parser.add_argument("--out", help="also write the Markdown table to this file")
    args = parser.parse_args(argv)
    if args.level < 0 or args.level > 8:
        parser.error("--level must be in 0..8")
    if args.repeats < 1 or args.n_spline < 1:
        parser.error("--repeats and --n-spline must be >= 1")
    table = to_markdown(run(args.level, args.repeats, args.n_spline))
    print(table, end="")
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
