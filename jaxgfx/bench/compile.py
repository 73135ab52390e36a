"""``jaxgfx bench compile``: what a new process waits for before its first image, with and without the cache.

    jaxgfx bench compile                                   # every built-in scene and method, 2 sizes
    jaxgfx bench compile --scenes cornell --methods raster,soft --sizes small
    jaxgfx bench compile --md docs/benchmarks.md           # replace the "## Compile time" section
    jaxgfx bench compile --profile --scenes cornell --methods raster   # where the compile time goes
    jaxgfx bench compile --methods raytrace --scenes cornell --no-fit   # one case, no fit rows

For each scene, method and size, two fresh Python processes render the scene through
``jaxgfx.render``'s compiled program, one after the other, sharing an empty persistent cache
folder made for that case: the FIRST compiles (and writes the cache), the SECOND finds the
programs in the cache, as a user's second ``jaxgfx render`` does. Each process times, for the
render program: ``lower`` (tracing the Python renderer to a jaxpr and lowering it to StableHLO;
never cached), ``compile`` (``lowered.compile()``: XLA's passes and code generation, or reading
the program from the cache) and ``render`` (the first call of the compiled program). ``total``
is the process's wall time from start to exit, imports and scene loading included, measured
by this process. Separate processes are the point: within one process JAX's in-memory caches
would hide the cost.

Then ``jaxgfx fit`` (unless ``--no-fit``): the example of docs/inverse.md, in two fresh processes
sharing an empty cache folder, timed from the process's start to its first step's result.

``--profile`` splits the compile time of each case instead (no persistent cache; one fresh
process per setting): tracing and lowering apart (JAX's own duration events), XLA's compile at
its default optimisation and with LLVM's optimisation off (the difference is what code
generation's optimisation costs), and the size of the program: jaxpr equations, StableHLO ops,
and in the optimised HLO the instructions, fusions (each a kernel on the CPU) and loops.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCENES = ("seed-sphere", "default", "furnace", "cornell", "sphere-on-floor")
METHODS = ("raster", "soft", "raytrace", "pathtrace")
SMALL = 64
# Set by the parent so that the children measure jaxgfx's default cache, not the caller's.
_JAX_CACHE_VARS = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                   "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "JAX_COMPILATION_CACHE_MAX_SIZE",
                   "JAX_ENABLE_COMPILATION_CACHE")
_BACKEND_EVENT = "/jax/core/compile/backend_compile_duration"
_RETRIEVAL_EVENT = "/jax/compilation_cache/cache_retrieval_time_sec"
_FAST_XLA = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"


def machine() -> str:
    """CPU model and core count, for the table's heading."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}"


def hlo_counts(optimized_hlo: str) -> dict:
    """Instructions, fusions and while loops of an optimised HLO module's text."""
    instructions = fusions = loops = 0
    for line in optimized_hlo.splitlines():
        if " = " not in line or not line.startswith(" "):
            continue
        instructions += 1
        op = line.split(" = ", 1)[1]
        # "f32[4]{0} fusion(...)" or "(f32[], s32[]) while(...)": the opcode follows the shape.
        m = re.search(r"\}?\s([a-z][a-z0-9_-]*)\(", op)
        if m is None:
            continue
        fusions += m.group(1) == "fusion"
        loops += m.group(1) == "while"
    return {"hlo_instructions": instructions, "fusions": fusions, "while_loops": loops}


def _child(scene_name: str, method: str, width: int, height: int, count: bool, spawned: float) -> dict:
    """One measurement in this (fresh) process; the parent reads the JSON it prints.

    ``spawned`` is the parent's ``time.time()`` just before it started this process.
    """
    startup = time.time() - spawned  # interpreter start and ``import jaxgfx`` (by ``-m``)
    t_start = time.perf_counter()
    import jax
    import jax.monitoring

    events: dict = {}
    counts: dict = {}

    def listener(event, duration, **_):
        events[event] = events.get(event, 0.0) + duration
        counts[event] = counts.get(event, 0) + 1

    jax.monitoring.register_event_duration_secs_listener(listener)

    from .. import _cache
    from ..render import lower_render
    from ..scene import load_scene

    state = _cache.enable()  # as jaxgfx.render does on its first call
    t_import = time.perf_counter()
    over: dict = {"method": method}
    if width:
        over.update(width=width, height=height)
    scene = load_scene(scene_name, overrides={"render": over})
    key = jax.random.key(scene.render.seed)
    t_load = time.perf_counter()
    before = {k: events.get(k, 0.0) for k in events}
    c_load = time.process_time()  # CPU seconds of every thread: comparable under load
    lowered, args, how = lower_render(scene, key)  # as jaxgfx.render and jaxgfx render do
    t_lower, c_lower = time.perf_counter(), time.process_time()
    compiled = lowered.compile()
    t_compile, c_compile = time.perf_counter(), time.process_time()
    jax.block_until_ready(compiled(*args))
    t_render, c_render = time.perf_counter(), time.process_time()
    out = {
        "scene": scene_name, "method": method, "width": scene.render.width,
        "height": scene.render.height, "spp": scene.render.spp,
        "program": how,
        "startup_s": startup, "import_s": t_import - t_start, "load_s": t_load - t_import, "lower_s": t_lower - t_load,
        "compile_s": t_compile - t_lower, "render_s": t_render - t_compile,
        "lower_cpu_s": c_lower - c_load, "compile_cpu_s": c_compile - c_lower, "render_cpu_s": c_render - c_compile,
        "cache": str(state.directory) if state.enabled else f"off: {state.reason}",
        "entries": _cache.folder_stats(state.directory)[0] if state.enabled else 0,
        # Of the render program alone: JAX's events since the scene was loaded.
        "trace_s": events.get("/jax/core/compile/jaxpr_trace_duration", 0.0)
        - before.get("/jax/core/compile/jaxpr_trace_duration", 0.0),
        "to_mlir_s": events.get("/jax/core/compile/jaxpr_to_mlir_module_duration", 0.0)
        - before.get("/jax/core/compile/jaxpr_to_mlir_module_duration", 0.0),
        # Of the whole process: every program compiled or read from the cache.
        "programs": counts.get(_BACKEND_EVENT, 0),
        "backend_s": events.get(_BACKEND_EVENT, 0.0),
        "cache_hits": counts.get(_RETRIEVAL_EVENT, 0),
        "cache_read_s": events.get(_RETRIEVAL_EVENT, 0.0),
    }
    if count:
        import equinox as eqx

        from ..render import render_fn

        dyn, static = eqx.partition((scene, key), eqx.is_array)
        jaxpr = jax.make_jaxpr(lambda d: render_fn(scene.render.method)(*eqx.combine(d, static)))(dyn)
        out["jaxpr_equations"] = _count_eqns(jaxpr.jaxpr)
        out["stablehlo_ops"] = sum(1 for ln in lowered.as_text().splitlines() if " = " in ln)
        # equinox's Compiled wraps jax's (the traced path); the exported path's is jax's own.
        out.update(hlo_counts(getattr(compiled, "compiled", compiled).as_text()))
    return out


FIT_METHODS = ("raytrace", "raster")


def _fit_child(scene_path: str, target_path: str, spawned: float) -> dict:
    """``jaxgfx fit`` in this (fresh) process, timing its first step from the process's start."""
    import jax
    import jax.monitoring

    from ..fit import _solvers
    from ..fit import cli as fit_cli

    first: dict = {}
    step = _solvers._step
    compiled = [0]  # XLA compiles (or reads from the persistent cache) so far, every thread

    def listener(event, duration, **_):
        compiled[0] += event == _BACKEND_EVENT

    jax.monitoring.register_event_duration_secs_listener(listener)

    def timed_step(*a, **kw):
        out = step(*a, **kw)
        if "first_step_s" not in first:
            jax.block_until_ready(out)
            first["first_step_s"] = time.time() - spawned
            first["first_step_cpu_s"] = time.process_time()  # this process's CPU seconds so far
            first["programs"] = compiled[0]
        return out

    _solvers._step = timed_step
    argv = [scene_path, target_path, "--no-progress", "--max-steps", "60"]
    for p in FIT_PARAMS:
        argv += ["--param", p]
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as err:
        code = fit_cli.main(argv)
    m = re.search(r"([0-9.]+) s \(([0-9.]+) s to the first step\)", err.getvalue())
    return {"exit": code, **first, "end_s": time.time() - spawned,
            "fit_s": float(m.group(1)) if m else None, "fit_compile_s": float(m.group(2)) if m else None,
            "message": err.getvalue().strip().splitlines()[-1][:200] if err.getvalue().strip() else ""}


# The shell example of docs/inverse.md: the glossy ball of ``jaxgfx bench fit`` from its wrong
# guess, its colours, shininess and light position fitted to the truth's render.
FIT_PARAMS = ("materials.ball.diffuse", "materials.ball.specular", "materials.ball.shininess",
              "lights[0].position")


def run_fit_child(scene_path: str, target_path: str, *, cache_dir: str, timeout: float = 900) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in _JAX_CACHE_VARS}
    env["JAX_PLATFORMS"] = os.environ.get("JAX_PLATFORMS", "cpu")
    env["JAXGFX_CACHE"] = "1"
    env["JAXGFX_CACHE_DIR"] = cache_dir
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(x for x in (root, env.get("PYTHONPATH", "")) if x)
    cmd = [sys.executable, "-m", "jaxgfx.bench.compile", "--fit-child", scene_path, target_path,
           repr(time.time())]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        last = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"error": last[:200], "total_s": wall}
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["total_s"] = wall
    return out


def bench_fit(methods, *, log=print) -> list:
    """First and second ``jaxgfx fit`` process of the ball case per method (raytrace, raster)."""
    import numpy as np

    from ..render import render
    from ..scene import load_scene
    from .fit import BALL_START, BALL_TRUTH, ball_scene

    rows = []
    for method in [m for m in methods if m in FIT_METHODS]:
        folder = tempfile.mkdtemp(prefix="jaxgfx-bench-fit-")
        try:
            scene_path = os.path.join(folder, "ball.json")
            target_path = os.path.join(folder, "target.npy")
            Path(scene_path).write_text(json.dumps(ball_scene(BALL_START, method=method)))
            np.save(target_path, np.asarray(render(load_scene(ball_scene(BALL_TRUTH, method=method)))))
            cache = os.path.join(folder, "cache")
            first = run_fit_child(scene_path, target_path, cache_dir=cache)
            second = run_fit_child(scene_path, target_path, cache_dir=cache) if "error" not in first else first
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        row = {"method": method, "first": first, "second": second, "load": round(os.getloadavg()[0], 2)}
        rows.append(row)
        log(json.dumps(row))
    return rows


def _count_eqns(jaxpr) -> int:
    """Equations of a jaxpr, those of its sub-jaxprs (loop bodies, branches, calls) included."""
    from jax.extend import core as jex_core

    n = 0
    for eqn in jaxpr.eqns:
        n += 1
        for v in eqn.params.values():
            for sub in v if isinstance(v, (list, tuple)) else (v,):
                if isinstance(sub, jex_core.ClosedJaxpr):
                    n += _count_eqns(sub.jaxpr)
                elif isinstance(sub, jex_core.Jaxpr):
                    n += _count_eqns(sub)
    return n


def run_child(scene: str, method: str, size: int | None, *, cache_dir: str | None,
              xla_flags: str = "", count: bool = False, timeout: float = 900) -> dict:
    """Run ``_child`` in a fresh interpreter; ``cache_dir=None`` switches the cache off."""
    env = {k: v for k, v in os.environ.items() if k not in _JAX_CACHE_VARS}
    env["JAX_PLATFORMS"] = os.environ.get("JAX_PLATFORMS", "cpu")
    if cache_dir is None:
        env["JAXGFX_CACHE"] = "0"
    else:
        env["JAXGFX_CACHE"] = "1"
        env["JAXGFX_CACHE_DIR"] = cache_dir
    env["XLA_FLAGS"] = " ".join(x for x in (env.get("XLA_FLAGS", ""), xla_flags) if x)
    # The children import this checkout's jaxgfx, as the parent did.
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(x for x in (root, env.get("PYTHONPATH", "")) if x)
    cmd = [sys.executable, "-m", "jaxgfx.bench.compile", "--child", scene, method,
           str(size or 0), str(size or 0), repr(time.time())] + (["--count"] if count else [])
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        last = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"scene": scene, "method": method, "error": last[:200], "total_s": wall}
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["total_s"] = wall
    return out


def _cases(scenes, methods, sizes):
    for scene in scenes:
        for method in methods:
            for size in sizes:
                yield scene, method, (None if size == "default" else int(size))


def bench(scenes, methods, sizes, *, log=print) -> dict:
    """First and second process of every case (see the module docstring)."""
    from ..scene import load_scene

    header = {
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": machine(), "load_before": [round(x, 2) for x in os.getloadavg()],
        "python": platform.python_version(),
    }
    import jax
    import jaxlib

    header["jax"] = f"jax {jax.__version__}, jaxlib {jaxlib.__version__}"
    rows = []
    for scene, method, size in _cases(scenes, methods, sizes):
        if size is not None:
            r = load_scene(scene).render
            if (r.width, r.height) == (size, size):
                continue  # the same case as the default size
        folder = tempfile.mkdtemp(prefix="jaxgfx-bench-compile-")
        try:
            first = run_child(scene, method, size, cache_dir=folder)
            second = run_child(scene, method, size, cache_dir=folder) if "error" not in first else first
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        row = {"scene": scene, "method": method, "size": "default" if size is None else size,
               "first": first, "second": second, "load": round(os.getloadavg()[0], 2)}
        rows.append(row)
        log(_row_text(row))
    header["load_after"] = [round(x, 2) for x in os.getloadavg()]
    return {**header, "rows": rows}


def profile(scenes, methods, sizes, *, log=print) -> dict:
    """Compile time split by stage for each case, no persistent cache."""
    header = {
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": machine(), "load_before": [round(x, 2) for x in os.getloadavg()],
    }
    rows = []
    for scene, method, size in _cases(scenes, methods, sizes):
        full = run_child(scene, method, size, cache_dir=None, count=True)
        fast = run_child(scene, method, size, cache_dir=None, xla_flags=_FAST_XLA) \
            if "error" not in full else full
        row = {"scene": scene, "method": method, "size": "default" if size is None else size,
               "default": full, "llvm_opt_off": fast, "load": round(os.getloadavg()[0], 2)}
        rows.append(row)
        log(json.dumps(row))
    header["load_after"] = [round(x, 2) for x in os.getloadavg()]
    return {**header, "rows": rows}


def _row_text(row) -> str:
    a, b = row["first"], row["second"]
    if "error" in a:
        return f"{row['scene']:>15} {row['method']:>9} {row['size']!s:>7}: error: {a['error']}"
    return (f"{row['scene']:>15} {row['method']:>9} {a['width']}x{a['height']:<4}: first lower "
            f"{a['lower_s']:.2f} compile {a['compile_s']:.2f} render {a['render_s']:.2f} total "
            f"{a['total_s']:.1f} | second lower {b['lower_s']:.2f} compile {b['compile_s']:.2f} "
            f"render {b['render_s']:.2f} total {b['total_s']:.1f} | load {row['load']:.1f}")


def markdown(result: dict, command: str) -> str:
    """The ``## Compile time`` section of docs/benchmarks.md."""
    lb, la = result["load_before"], result["load_after"]
    lines = [
        "## Compile time", "",
        f"`{command}`, {result['date']}, on {result['machine']}; {result['jax']}, Python "
        f"{result['python']}. Load average (1, 5, 15 min) {lb[0]:.2f} {lb[1]:.2f} {lb[2]:.2f} before, "
        f"{la[0]:.2f} {la[1]:.2f} {la[2]:.2f} after; the load column is the 1-minute average after each case.",
        "",
        "Each case runs two fresh processes in turn, sharing a persistent cache folder that starts "
        "empty: the first compiles, the second reads the cache, as a second `jaxgfx render` of the "
        "same scene does. Both render through `jaxgfx.render`'s program: where the first process "
        "exports it (`jaxgfx._exported`, docs/cache.md), the second reads it back instead of tracing "
        "(`2nd program`: `read`). `lower`: tracing and lowering the render program, or reading the "
        "exported one and lowering its call; `compile`: `lowered.compile()` (XLA, or reading the "
        "cache); `render`: the first call; `total`: the process's wall time, interpreter start, "
        "imports and scene loading included. `2nd/1st`: the second process's lower + compile over "
        "the first's. Seconds of wall time; `CPU l+c`: the lower + compile CPU seconds of each "
        "process (every thread), for comparisons under load.",
        "",
        "| scene | method | size | spp | 1st lower | 1st compile | 1st render | 1st total "
        "| 2nd lower | 2nd compile | 2nd render | 2nd total | 2nd/1st | 2nd program | CPU l+c 1st, 2nd | load |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: |",
    ]
    for row in result["rows"]:
        a, b = row["first"], row["second"]
        if "error" in a:
            lines.append(f"| {row['scene']} | {row['method']} | {row['size']} | | error: {a['error']} "
                         "| | | | | | | | | | | |")
            continue
        ratio = (b["lower_s"] + b["compile_s"]) / (a["lower_s"] + a["compile_s"])
        lines.append(
            f"| {row['scene']} | {row['method']} | {a['width']}x{a['height']} | {a['spp']} "
            f"| {a['lower_s']:.2f} | {a['compile_s']:.2f} | {a['render_s']:.2f} | {a['total_s']:.1f} "
            f"| {b['lower_s']:.2f} | {b['compile_s']:.2f} | {b['render_s']:.2f} | {b['total_s']:.1f} "
            f"| {ratio:.2f} | {b.get('program', '')} "
            f"| {a['lower_cpu_s'] + a['compile_cpu_s']:.2f}, {b['lower_cpu_s'] + b['compile_cpu_s']:.2f} "
            f"| {row['load']:.1f} |")
    if result.get("fit"):
        lines += [
            "",
            "`jaxgfx fit` (skipped with `--no-fit`): the shell example of docs/inverse.md (the glossy ball of `jaxgfx "
            "bench fit` from its wrong guess, 48x48, four parameters, Levenberg-Marquardt, "
            "`--max-steps 60`), two fresh processes sharing an empty cache folder. `first step`: "
            "seconds from the process's start (interpreter and imports included) until the first "
            "step's result is ready; `CPU`: the process's CPU seconds by then; `programs`: the programs "
            "compiled (or read from the cache) by then, small ones included; `total`: the process's "
            "wall time.",
            "",
            "| method | 1st first step | 1st CPU | 1st programs | 1st total | 2nd first step | 2nd CPU | 2nd total "
            "| steps | load |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |",
        ]
        for row in result["fit"]:
            a, b = row["first"], row["second"]
            if "error" in a:
                lines.append(f"| {row['method']} | error: {a['error']} | | | | | | | | |")
                continue
            steps = re.search(r"(\d+) steps", a.get("message", ""))
            lines.append(
                f"| {row['method']} | {a['first_step_s']:.1f} | {a['first_step_cpu_s']:.1f} "
                f"| {a.get('programs', '')} | {a['total_s']:.1f} "
                f"| {b['first_step_s']:.1f} | {b['first_step_cpu_s']:.1f} | {b['total_s']:.1f} "
                f"| {steps.group(1) if steps else ''} | {row['load']:.1f} |")
    return "\n".join(lines) + "\n"


def replace_section(md_path: str, section: str, title: str = "## Compile time") -> None:
    """Replace the ``title`` section of ``md_path`` (appended when absent); others are left alone."""
    p = Path(md_path)
    text = p.read_text() if p.exists() else "# Benchmarks\n\n"
    start = text.find(title + "\n")
    if start < 0:
        text = text.rstrip() + "\n\n" + section
    else:
        nxt = text.find("\n## ", start + len(title))
        text = text[:start] + section + ("" if nxt < 0 else "\n" + text[nxt + 1:])
    p.write_text(text)


def _names(text: str, allowed, what: str):
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in names if x not in allowed]
    if bad or not names:
        raise SystemExit(f"jaxgfx bench compile: --{what}: unknown {', '.join(bad) or '(empty)'}; "
                         f"expected a comma-separated list of {', '.join(allowed)}")
    return names


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "--fit-child":
        print(json.dumps(_fit_child(argv[1], argv[2], float(argv[3]))))
        return 0
    if argv and argv[0] == "--child":
        scene, method, w, h, spawned = argv[1], argv[2], int(argv[3]), int(argv[4]), float(argv[5])
        print(json.dumps(_child(scene, method, w, h, "--count" in argv, spawned)))
        return 0
    ap = argparse.ArgumentParser(prog="jaxgfx bench compile", description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated built-in scenes")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated methods")
    ap.add_argument("--sizes", default=f"default,{SMALL}",
                    help=f"comma-separated: 'default' (the scene's own size) and/or square sizes "
                         f"(default: default,{SMALL})")
    ap.add_argument("--profile", action="store_true", help="split the compile time by stage instead")
    ap.add_argument("--no-fit", action="store_true",
                    help="skip the `jaxgfx fit` rows (by default the ball of docs/inverse.md is fitted "
                         f"through {' and '.join(FIT_METHODS)}, where in --methods, and its first step "
                         "timed from the process's start, first and second process)")
    ap.add_argument("--md", help="markdown file whose '## Compile time' section is replaced")
    ap.add_argument("--json", help="write all numbers as JSON")
    a = ap.parse_args(argv)
    scenes = _names(a.scenes, SCENES, "scenes")
    methods = _names(a.methods, METHODS, "methods")
    sizes = [x.strip() for x in a.sizes.split(",") if x.strip()]
    for s in sizes:
        if s != "default" and not (s.isdigit() and int(s) > 0):
            raise SystemExit(f"jaxgfx bench compile: --sizes: expected 'default' or a positive "
                             f"integer, got {s!r}")
    print(f"{machine()}; load average {os.getloadavg()[0]:.2f}", flush=True)
    log = lambda s: print(s, flush=True)  # noqa: E731
    result = profile(scenes, methods, sizes, log=log) if a.profile else bench(scenes, methods, sizes, log=log)
    if not a.no_fit and not a.profile:
        result["fit"] = bench_fit(methods, log=log)
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2))
    if a.md and not a.profile:
        # The recorded command is the one that regenerates the section: with --md, without the
        # JSON side file (its path is the caller's own).
        kept = [x for x in argv if not x.startswith(("--md", "--json")) and x not in (a.md, a.json)]
        command = "jaxgfx bench compile " + " ".join(kept + ["--md", a.md])
        replace_section(a.md, markdown(result, command.strip()))
        print(f"wrote the '## Compile time' section of {a.md}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
