"""``jaxgfx bench raster``: the hard rasterizer against OpenGL (Mesa llvmpipe) in the same run.

    jaxgfx bench raster                       # 10k and 100k triangles at 256x256, Phong
    jaxgfx bench raster --tessellation-table  # seed sphere error and time per icosphere level
    jaxgfx bench raster --memory              # peak memory of the compiled program, 100k @ 512^2
    jaxgfx bench raster --hidden              # + 100k triangles behind / off screen vs a 2k scene
    jaxgfx bench raster --gradients           # fwd+bwd: raster, raster + antialias, soft (10k)
    jaxgfx bench raster --fits                # pose and vertex fits: raster + antialias vs soft

Both renderers draw the same mesh (a bumpy latitude-longitude sphere) from the same camera with
per-pixel Phong and read the colour back (``fbo.read`` for OpenGL); JAX's compile time is
reported separately. The frame table also times the frame with ``render.antialias = true``
(``aa_ms``) and its overhead over the plain frame.

The frame table is measured in interleaved rounds (``--repeats`` of them): each round times one
JAX frame, one llvmpipe frame and one antialiased JAX frame, in the order jax, gl, aa on even
rounds and aa, gl, jax on odd ones, so a change of the machine's load between rounds moves all
three alike and cancels in the per-round ratios. Reported: the medians of each time, ``ratio``
= the median over rounds of the per-round JAX / llvmpipe ratio, ``ratio_min`` = the fastest
JAX frame over the fastest llvmpipe frame, ``aa_overhead`` = the median per-round aa / jax
ratio less 1, and the median process CPU time per frame (``time.process_time``, which counts
every thread of the process: XLA's and llvmpipe's) with ``cpu_ratio``, their quotient (time spent
waiting for a core that a neighbour holds is not counted). Elsewhere times are medians of steady state runs. The
gradient table times value and gradient of a weighted image sum with respect to all vertex
positions through ``raster``, ``raster`` + antialias and ``soft`` on the same mesh. moderngl is optional: without it (or
without EGL) the OpenGL column says "unavailable".
"""

from __future__ import annotations

import argparse
import statistics
import time

import equinox as eqx
import jax
import numpy as np

from ..geometry.mesh import uv_sphere

SIZES = {"10k": (51, 100), "100k": (251, 200)}  # uv_sphere(n_lat, n_lon): 2 n_lon (n_lat - 1) faces


def bumpy_sphere(n_lat: int, n_lon: int) -> tuple[np.ndarray, np.ndarray]:
    v, f = uv_sphere(n_lat, n_lon)
    theta = np.arccos(np.clip(v[:, 2], -1, 1))
    phi = np.arctan2(v[:, 1], v[:, 0])
    r = 1.0 + 0.08 * np.sin(6 * theta) * np.cos(5 * phi)
    return (v * r[:, None]).astype(np.float64), f


def mesh_scene(vertices, faces, size: int) -> dict:
    return {
        "render": {"method": "raster", "width": size, "height": size, "background": [0, 0, 0]},
        "camera": {"position": [0.0, 0.6, 3.2], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45.0,
                   "near": 0.1, "far": 100.0},
        "lights": [{"type": "point", "position": [2.0, 3.0, 3.0], "color": [1, 1, 1]}],
        "materials": {"m": {"diffuse": [0.7, 0.5, 0.3], "specular": [0.4, 0.4, 0.4], "shininess": 16.0}},
        "objects": [{"type": "mesh", "vertices": vertices.tolist(), "faces": faces.tolist(), "material": "m"}],
    }


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _timed(fn) -> tuple[float, float]:
    """``(wall seconds, process CPU seconds)`` of one call of ``fn`` (waited for). The CPU time
    is the whole process's (``time.process_time``): XLA's and llvmpipe's worker threads count."""
    c0, t0 = time.process_time(), time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t0, time.process_time() - c0


def _jax_frame(scene):
    """``(compile seconds, frame function, image)`` of ``render_raster`` under jit, compiled with
    the options ``render`` uses (``jaxgfx._xla``)."""
    from .. import _xla
    from ..raster import render_raster

    f = eqx.filter_jit(render_raster, compiler_options=_xla.compiler_options("raster"))
    key = jax.random.key(0)
    t0 = time.perf_counter()
    img = jax.block_until_ready(f(scene, key))
    return time.perf_counter() - t0, (lambda: f(scene, key)), np.asarray(img)


def time_jax(scene, repeats: int = 7) -> tuple[float, float, np.ndarray]:
    """``(compile seconds, steady-state seconds, image)`` of ``render_raster`` under jit."""
    compile_s, frame, img = _jax_frame(scene)
    return compile_s, _median_time(frame, repeats), img


_VERT = """#version 330
uniform mat4 mvp; in vec3 in_pos; in vec3 in_nrm; out vec3 v_pos; out vec3 v_nrm;
void main() { v_pos = in_pos; v_nrm = in_nrm; gl_Position = mvp * vec4(in_pos, 1.0); }"""
_FRAG = """#version 330
in vec3 v_pos; in vec3 v_nrm; out vec4 colour;
uniform vec3 eye; uniform vec3 light; uniform vec3 cd; uniform vec3 cs; uniform float shininess;
void main() {
  vec3 n = normalize(v_nrm); vec3 v = normalize(eye - v_pos);
  if (dot(n, v) < 0.0) n = -n;
  vec3 wi = normalize(light - v_pos); float nl = dot(n, wi);
  vec3 wr = 2.0 * nl * n - wi;
  float s = nl > 0.0 ? pow(max(dot(v, wr), 0.0), shininess) : 0.0;
  colour = vec4(cd * max(nl, 0.0) + cs * s, 1.0);
}"""


def _llvmpipe_frame(scene_obj, positions, normals, faces, size: int):
    """``(frame, release)`` for Mesa's llvmpipe drawing the same mesh (``frame()`` draws and
    reads the colour back as a flat float32 array), or ``None`` if unavailable."""
    try:
        import moderngl

        ctx = moderngl.create_standalone_context(backend="egl")
    except Exception:  # noqa: BLE001 - optional peer: any failure means "unavailable"
        return None
    from ..raster import view_projection

    prog = ctx.program(vertex_shader=_VERT, fragment_shader=_FRAG)
    mvp = np.asarray(view_projection(scene_obj), np.float32)
    prog["mvp"].write(mvp.T.copy().tobytes())  # GLSL matrices are column-major
    prog["eye"].value = tuple(np.asarray(scene_obj.camera.position, float))
    prog["light"].value = tuple(np.asarray(scene_obj.lights[0].position, float))
    mat = scene_obj.materials["m"]
    prog["cd"].value = tuple(np.asarray(mat.diffuse, float))
    prog["cs"].value = tuple(np.asarray(mat.specular, float))
    prog["shininess"].value = float(mat.shininess)
    data = np.concatenate([positions, normals], 1).astype("f4")[np.asarray(faces).reshape(-1)]
    vbo = ctx.buffer(data.tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f 3f", "in_pos", "in_nrm")])
    fbo = ctx.framebuffer(color_attachments=[ctx.texture((size, size), 4, dtype="f4")],
                          depth_attachment=ctx.depth_renderbuffer((size, size)))
    fbo.use()
    ctx.enable(moderngl.DEPTH_TEST)

    def frame():
        fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        vao.render()
        return np.frombuffer(fbo.read(components=3, dtype="f4"), np.float32)

    frame()
    return frame, ctx.release


def time_llvmpipe(scene_obj, positions, normals, faces, size: int, repeats: int = 7):
    """Seconds per frame of Mesa's llvmpipe for the same mesh, or ``None`` if unavailable."""
    peer = _llvmpipe_frame(scene_obj, positions, normals, faces, size)
    if peer is None:
        return None, None
    frame, release = peer
    t = _median_time(frame, repeats)
    img = frame().reshape(size, size, 3)[::-1]
    release()
    return t, img


def bench_speed(size: int, repeats: int) -> list[dict]:
    """The frame against llvmpipe, in interleaved rounds.

    Each of ``repeats`` rounds times one JAX frame, one llvmpipe frame and one JAX frame with
    ``render.antialias``, in the order jax, gl, aa on even rounds and aa, gl, jax on odd ones,
    so a change of the machine's load hits all three alike. ``ratio`` and ``aa_overhead`` are
    medians over rounds of the per-round ratios; ``ratio_min`` is min(jax) / min(gl) over
    rounds (each at its least disturbed); the ``*_cpu_ms`` columns are medians of the process
    CPU time per frame (``time.process_time``, all threads, llvmpipe's included).
    """
    from ..scene import load_scene
    from ..tessellate import scene_triangles

    rows = []
    for name, (n_lat, n_lon) in SIZES.items():
        v, f = bumpy_sphere(n_lat, n_lon)
        scene = load_scene(mesh_scene(v, f, size))
        compile_s, jax_frame, img = _jax_frame(scene)
        d = mesh_scene(v, f, size)
        d["render"]["antialias"] = True
        _, aa_frame, _ = _jax_frame(load_scene(d))
        pos, nrm, faces, _ = scene_triangles(scene)
        peer = _llvmpipe_frame(scene, np.asarray(pos), np.asarray(nrm), np.asarray(faces), size)
        frames = {"jax": jax_frame, "aa": aa_frame}
        if peer is not None:
            frames["gl"] = peer[0]
        wall = {k: [] for k in frames}
        cpu = {k: [] for k in frames}
        for r in range(repeats):
            order = [k for k in ("jax", "gl", "aa") if k in frames]
            for k in order if r % 2 == 0 else order[::-1]:
                t, c = _timed(frames[k])
                wall[k].append(t)
                cpu[k].append(c)
        jx, aa = np.asarray(wall["jax"]), np.asarray(wall["aa"])
        row = dict(mesh=name, faces=len(f), jax_ms=np.median(jx) * 1e3, compile_s=compile_s,
                   gl_ms=None, aa_ms=np.median(aa) * 1e3, aa_overhead=float(np.median(aa / jx) - 1))
        if peer is not None:
            gl = np.asarray(wall["gl"])
            gl_img = peer[0]().reshape(size, size, 3)[::-1]
            peer[1]()
            row.update(gl_ms=np.median(gl) * 1e3, ratio=float(np.median(jx / gl)),
                       mean_abs_diff=float(np.abs(gl_img - img).mean()),
                       ratio_min=float(jx.min() / gl.min()))
        row.update({f"{k}_cpu_ms": float(np.median(c)) * 1e3 for k, c in cpu.items()})
        if peer is not None:
            row["cpu_ratio"] = row["jax_cpu_ms"] / row["gl_cpu_ms"]
        rows.append(row)
    return rows


def bench_gradients(size: int, repeats: int, mesh: str = "10k") -> list[dict]:
    """Value and gradient of ``sum(image * weights)`` w.r.t. all vertex positions, per method."""
    from .. import _xla
    from ..render import render_fn
    from ..scene import load_scene

    v, f = bumpy_sphere(*SIZES[mesh])
    weights = jax.random.uniform(jax.random.key(1), (size, size, 3))
    rows = []
    for label, method, aa in (("raster", "raster", False), ("raster + antialias", "raster", True),
                              ("soft", "soft", False)):
        d = mesh_scene(v, f, size)
        d["render"].update(method=method, antialias=aa)
        scene = load_scene(d)
        render = render_fn(method)
        verts = scene.objects[0].vertices
        key = jax.random.key(0)
        g = eqx.filter_jit(jax.value_and_grad(
            lambda x, s=scene, r=render, k=key: (r(s.with_value("objects[0].vertices", x), k) * weights).sum()),
            compiler_options=_xla.compiler_options(method))
        t0 = time.perf_counter()
        jax.block_until_ready(g(verts))
        compile_s = time.perf_counter() - t0
        t = _median_time(lambda g=g, x=verts: g(x), repeats if method == "raster" else max(3, repeats // 2))
        rows.append(dict(method=label, faces=len(f), fwd_bwd_ms=t * 1e3, compile_s=compile_s))
    soft_ms = rows[-1]["fwd_bwd_ms"]
    for r in rows:
        r["soft_over_this"] = soft_ms / r["fwd_bwd_ms"]
    return rows


def _box_pose_fit(method: str, size: int, max_steps: int) -> dict:
    """A flat white box's pose (rotation vector, shift) from its image: ``raster`` with
    ``antialias`` on the RGB image (flat colour: every derivative comes from the silhouette),
    ``soft`` on its silhouette (``output="silhouette"``, its best form); LM, forward mode."""
    import jax.numpy as jnp

    from ..fit import fit, posed_vertices, rotation_matrix, silhouette
    from ..scene import load_scene
    from .fit import POSE_TRUTH, box_scene

    d = box_scene(size=size, sigma=1e-3)
    d["render"].update(method=method, antialias=method == "raster")
    base = load_scene(d)
    truth = base.with_value("objects[0].vertices", posed_vertices(base.objects[0].vertices,
                                                                  jnp.asarray(POSE_TRUTH, base.dtype)))
    from ..render import render

    if method == "raster":
        target, output = np.asarray(render(truth)), "rgb"
    else:
        target, output = np.asarray(silhouette(truth)), "silhouette"
    res = fit(base, target, ["objects[0].pose"], solver="lm", output=output, max_steps=max_steps)
    got = np.asarray(res.values["objects[0].pose"], np.float64)
    R = np.asarray(rotation_matrix(jnp.asarray(got[:3]))).T @ np.asarray(rotation_matrix(jnp.asarray(POSE_TRUTH[:3])))
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    shift = float(np.linalg.norm(got[3:] - np.asarray(POSE_TRUTH[3:])))
    steps = max(res.steps, 1)
    return dict(problem="box pose (6)", method=method + (" + antialias" if method == "raster" else ""),
                steps=res.steps, ms_per_step=(res.seconds - res.compile_seconds) / steps * 1e3,
                compile_s=res.compile_seconds, final_loss=res.loss, error=f"{angle:.2g} deg, {shift:.2g}",
                stopped=res.stopped)


def _sphere_vertex_fit(method: str, size: int, max_steps: int) -> dict:
    """A lumpy sphere's vertex positions (icosphere level 2, 162 vertices) from one lit image,
    starting from the round sphere; BFGS, reverse mode. Error: RMS vertex distance to the truth
    over the vertices facing the camera, relative to the radius."""
    import jax.numpy as jnp

    from ..fit import fit
    from ..geometry.mesh import icosphere
    from ..render import render
    from ..scene import load_scene

    v, f = icosphere(2)
    rng = np.random.default_rng(0)
    lumps = v * (1.0 + 0.12 * np.sin(3 * v[:, :1]) * np.cos(2 * v[:, 1:2]) + 0.04 * rng.normal(size=(len(v), 1)))

    def scene(vertices):
        return {"render": {"method": method, "width": size, "height": size, "sigma": 1e-4, "gamma": 1e-4,
                           "antialias": method == "raster", "background": [0.1, 0.1, 0.1]},
                "camera": {"position": [0, 0, 3.2], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 40.0},
                "lights": [{"type": "point", "position": [1.5, 2.0, 3.0], "color": [1, 1, 1]},
                           {"type": "ambient", "color": [0.2, 0.2, 0.2]}],
                "materials": {"m": {"diffuse": [0.8, 0.6, 0.4], "ambient": [1, 1, 1]}},
                "objects": [{"type": "mesh", "vertices": np.asarray(vertices).tolist(), "faces": f.tolist(),
                             "material": "m"}]}

    target = np.asarray(render(load_scene(scene(lumps))))
    res = fit(load_scene(scene(v)), target, ["objects[0].vertices"], solver="bfgs", jac="bwd",
              max_steps=max_steps)
    got = np.asarray(res.values["objects[0].vertices"], np.float64)
    front = lumps[:, 2] > 0.2
    err = float(np.sqrt(np.mean(np.sum((got - lumps)[front] ** 2, -1))))
    start = float(np.sqrt(np.mean(np.sum((v - lumps)[front] ** 2, -1))))
    steps = max(res.steps, 1)
    del jnp
    return dict(problem="sphere vertices (486)", method=method + (" + antialias" if method == "raster" else ""),
                steps=res.steps, ms_per_step=(res.seconds - res.compile_seconds) / steps * 1e3,
                compile_s=res.compile_seconds, final_loss=res.loss,
                error=f"{err:.3g} (start {start:.3g})", stopped=res.stopped)


def bench_fits(size: int = 48, max_steps: int = 60) -> list[dict]:
    rows = []
    for method in ("raster", "soft"):
        rows.append(_box_pose_fit(method, 32, max_steps))
    for method in ("raster", "soft"):
        rows.append(_sphere_vertex_fit(method, size, max_steps))
    return rows


def bench_tessellation(levels=range(0, 7)) -> list[dict]:
    """Seed sphere through ``raster``: centre pixel error against 1/sqrt(2) and the mean
    absolute error against the ray traced (exact sphere) image, per icosphere level."""
    from ..render import render
    from ..scene import load_scene

    exact = np.asarray(render(load_scene("seed-sphere")))
    rows = []
    for level in levels:
        s = load_scene("seed-sphere", overrides={"render": {"method": "raster", "tessellation": level}})
        compile_s, t, img = time_jax(s, repeats=5)
        both = (img.sum(-1) > 0) & (exact.sum(-1) > 0)
        rows.append(dict(level=level, faces=20 * 4**level, centre_error=float(abs(img[32, 32, 0] - 2**-0.5)),
                         mean_abs_error=float(np.abs(img - exact)[both].mean()),
                         silhouette_pixels=int(((img.sum(-1) > 0) != (exact.sum(-1) > 0)).sum()),
                         ms=t * 1e3, compile_s=compile_s))
    return rows


def bench_memory(size: int = 512) -> dict:
    """Peak temporary memory of the compiled 100k-triangle program (XLA's memory analysis) and
    the process's peak resident set size."""
    import resource

    from ..raster import render_raster
    from ..scene import load_scene

    v, f = bumpy_sphere(*SIZES["100k"])
    scene = load_scene(mesh_scene(v, f, size))
    dyn, static = eqx.partition(scene, eqx.is_array)
    compiled = jax.jit(lambda d, k: render_raster(eqx.combine(d, static), k)).lower(
        dyn, jax.random.key(0)).compile()
    mem = compiled.memory_analysis()
    jax.block_until_ready(compiled(dyn, jax.random.key(0)))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out = dict(size=size, faces=len(f), rss_peak_mb=rss)
    if mem is not None:
        out.update(temp_mb=mem.temp_size_in_bytes / 2**20, argument_mb=mem.argument_size_in_bytes / 2**20,
                   output_mb=mem.output_size_in_bytes / 2**20)
    out["pixels_x_triangles_mb"] = size * size * len(f) * 4 / 2**20
    return out


def two_k_scene(size: int):
    """About 2000 triangles: an icosphere of level 3 (1280 faces) on a 19 x 19 quad floor (722),
    a point light without shadows (the report's leave-out base scene)."""
    from ..geometry.mesh import icosphere, plane_mesh
    from ..scene import load_scene

    v, f = icosphere(3)
    pv, pf = plane_mesh(4.0, 19)
    pv = pv[:, [0, 2, 1]] * np.array([1, 1, -1]) + np.array([0, -1, 0])  # z = 0 -> y = -1, facing +y
    pf = pf[:, [0, 2, 1]]
    return load_scene({
        "render": {"method": "raster", "width": size, "height": size},
        "camera": {"position": [0, 1.2, 4.5], "target": [0, 0.1, 0], "up": [0, 1, 0], "fov_y": 40.0},
        "lights": [{"type": "point", "position": [2.5, 4, 3]}, {"type": "ambient", "color": [0.15, 0.15, 0.18]}],
        "materials": {"m": {"ambient": [0.6, 0.6, 0.6], "diffuse": [0.6, 0.6, 0.6]}},
        "objects": [{"type": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "material": "m"},
                    {"type": "mesh", "vertices": pv.tolist(), "faces": pf.tolist(), "material": "m"}],
    })


def bench_hidden(sizes=(64, 256), count: int = 100_000, rounds: int = 9) -> list[dict]:
    """Render time of the 2k-triangle scene alone and with ``count`` triangles behind the camera
    or off screen (``jaxgfx.leaveout.hidden_triangles``). The three programs are timed in
    interleaved rounds (a busy neighbour slows a whole round alike); reported: the best time of
    each and best / best of the base, with the range of the per-round ratios. ``normals_ms``: the
    hidden mesh's vertex normals alone (``geometry.mesh.vertex_normals``), the part of the cost
    that the rasterizer's cull does not reach (tessellation computes them before the camera)."""
    from .. import _xla
    from ..geometry.mesh import vertex_normals
    from ..leaveout import hidden_triangles
    from ..raster import render_raster

    f = eqx.filter_jit(render_raster, compiler_options=_xla.compiler_options("raster"))
    key = jax.random.key(0)
    rows = []
    for size in sizes:
        base = two_k_scene(size)
        scenes = {"base": base, **{w: hidden_triangles(base, count, where=w) for w in ("behind", "offscreen")}}
        for sc in scenes.values():
            jax.block_until_ready(f(sc, key))
        times = {k: [] for k in scenes}
        for _ in range(rounds):
            for k, sc in scenes.items():
                t0 = time.perf_counter()
                jax.block_until_ready(f(sc, key))
                times[k].append(time.perf_counter() - t0)
        mesh = scenes["behind"].objects[-1]
        vn = jax.jit(lambda v, fc: vertex_normals(v, fc))
        normals_s = min(_median_time(lambda vn=vn, m=mesh: vn(m.vertices, m.faces), 1) for _ in range(rounds))
        tb = np.asarray(times["base"])
        for k in ("behind", "offscreen"):
            tk = np.asarray(times[k])
            per_round = tk / tb
            rows.append(dict(size=f"{size}x{size}", hidden=k, base_ms=tb.min() * 1e3, with_hidden_ms=tk.min() * 1e3,
                             ratio=tk.min() / tb.min(), round_ratio_lo=per_round.min(),
                             round_ratio_hi=per_round.max(), normals_ms=normals_s * 1e3))
    return rows


def _fmt(v):
    if v is None:
        return "unavailable"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _table(rows: list[dict]) -> str:
    keys = list(rows[0])
    for r in rows:
        keys += [k for k in r if k not in keys]
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(_fmt(r.get(k)) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="jaxgfx bench raster", description=__doc__.split("\n")[0])
    p.add_argument("--size", type=int, default=256)
    p.add_argument("--repeats", type=int, default=7,
                   help="timed frames per program (interleaved rounds in the frame table)")
    p.add_argument("--tessellation-table", action="store_true")
    p.add_argument("--memory", action="store_true")
    p.add_argument("--hidden", action="store_true",
                   help="2k-triangle scene alone and with 100k triangles behind the camera / off screen")
    p.add_argument("--hidden-sizes", type=int, nargs="+", default=[64, 256])
    p.add_argument("--gradients", action="store_true",
                   help="value and gradient w.r.t. vertices: raster, raster + antialias, soft (10k)")
    p.add_argument("--fits", action="store_true",
                   help="a box's pose and a sphere's vertices: raster + antialias next to soft")
    a = p.parse_args(argv)
    print(f"device: {jax.devices()[0].device_kind}, {jax.device_count()} device(s)")
    if a.tessellation_table:
        print(_table(bench_tessellation()))
    elif a.memory:
        print(_table([bench_memory()]))
    elif a.hidden:
        print(_table(bench_hidden(tuple(a.hidden_sizes))))
    elif a.fits:
        print(_table(bench_fits()))
    elif a.gradients:
        print(_table(bench_gradients(a.size, a.repeats)))
    else:
        rows = bench_speed(a.size, a.repeats)
        if rows[0]["gl_ms"] is None:
            print("llvmpipe: unavailable (pip install moderngl; needs EGL: libegl1 libgl1-mesa-dri)")
        print(_table(rows))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
