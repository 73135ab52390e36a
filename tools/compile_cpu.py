"""CPU seconds of lowering, compiling and rendering one built-in scene at several XLA settings.

    python -m tools.compile_cpu cornell:raytrace,default:soft default,O1,O0

Each case runs in a fresh process without a persistent cache and reports the CPU time (every
thread of the process) of ``lower``, ``compile`` and three calls of the compiled render program.
CPU time, not wall time, because the machines it runs on are shared: it moves little with the
load. Settings: ``default`` (what ``render`` does: jaxgfx's per-method compile options of
``jaxgfx._xla``), ``fusion`` and ``elemental`` (XLA's CPU fusion emitters on or off for every
method: naming the flag in ``XLA_FLAGS`` makes ``jaxgfx._xla`` step aside), ``O1``
(``--xla_backend_optimization_level=1``), ``noexp`` (``--xla_llvm_disable_expensive_passes=true``)
and ``O0`` (both, what ``jax_disable_most_optimizations`` sets).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys

SETTINGS = {"default": "", "fusion": "--xla_cpu_use_fusion_emitters=true",
            "elemental": "--xla_cpu_use_fusion_emitters=false", "O1": "--xla_backend_optimization_level=1",
            "noexp": "--xla_llvm_disable_expensive_passes=true",
            "O0": "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"}


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _child(scene_name: str, method: str) -> dict:
    import jax

    from jaxgfx.render import _render_jit
    from jaxgfx.scene import load_scene

    scene = load_scene(scene_name, overrides={"render": {"method": method}})
    key = jax.random.key(scene.render.seed)
    c0 = _cpu()
    lowered = _render_jit.lower(scene, key)
    c1 = _cpu()
    compiled = lowered.compile()
    c2 = _cpu()
    renders = []
    for _ in range(3):
        a = _cpu()
        jax.block_until_ready(compiled(scene, key))
        renders.append(round(_cpu() - a, 3))
    return {"lower": round(c1 - c0, 2), "compile": round(c2 - c1, 2), "render": renders}


def main(argv: list[str]) -> int:
    if argv[0] == "--child":
        print(json.dumps(_child(argv[1], argv[2])))
        return 0
    cases = [c.split(":") for c in argv[0].split(",")]
    names = argv[1].split(",") if len(argv) > 1 else list(SETTINGS)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for scene, method in cases:
        for name in names:
            env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
            env.update(JAXGFX_CACHE="0", JAX_PLATFORMS="cpu", XLA_FLAGS=SETTINGS[name],
                       PYTHONPATH=os.pathsep.join(x for x in (root, env.get("PYTHONPATH", "")) if x))
            p = subprocess.run([sys.executable, "-m", "tools.compile_cpu", "--child", scene, method],
                               env=env, capture_output=True, text=True, cwd=root)
            out = p.stdout.strip().splitlines()[-1] if p.returncode == 0 else p.stderr.strip()[-300:]
            print(f"{scene} {method} {name} {out} load {os.getloadavg()[0]:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
