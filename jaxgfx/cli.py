"""The ``jaxgfx`` command line: render, info, bench, grade, fit, report, cache.

Subcommands that belong to a part of the library are implemented beside it and only wired here
(``jaxgfx.bench.<name>.main``, ``jaxgfx.grading.cli.main``, ``jaxgfx.fit.cli.main``,
``jaxgfx.report.main``, ``jaxgfx._cache.main``), so that this file stays a table of contents.

``render`` and ``fit`` keep compiled programs in jaxgfx's persistent compilation cache
(``jaxgfx._cache``). ``bench`` and ``report`` measure the compiler and ``grade`` runs untrusted
code, so they run without it unless ``JAXGFX_CACHE`` says otherwise.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
from pathlib import Path

__all__ = ["main"]

BENCHES = ("raytrace", "raster", "soft", "shadows", "pathtrace", "geometry", "grade", "fit", "compile")


def _save_png(path: str, img) -> None:
    """Linear radiance to an sRGB-encoded 8-bit PNG (the .npy keeps the linear values)."""
    from .io import write_image

    write_image(path, img)


def _check_output(args: argparse.Namespace) -> str | None:
    """The image path to write, with its format and options checked before any rendering."""
    from .io import IMAGE_FORMATS

    out = args.output or ("out.png" if not args.npy else None)
    if out is None:
        return None
    suffix = Path(out).suffix.lower()
    if suffix not in IMAGE_FORMATS:
        raise ValueError(f"-o {out}: unknown image format {suffix or '(no extension)'!r}; "
                         f"supported: {', '.join(IMAGE_FORMATS)}")
    if suffix in (".exr", ".npy") and (args.exposure != 0.0 or args.tonemap != "clip"):
        raise ValueError(f"--exposure/--tonemap: {suffix} keeps linear radiance as rendered; "
                         "they apply to .png and .jpg only")
    if args.npy and Path(args.npy).suffix.lower() != ".npy":
        raise ValueError(f"--npy {args.npy}: expected a file name ending in .npy")
    if suffix == ".exr":
        from .io import _openexr

        _openexr()  # a missing extra is reported now, not after a long render
    return out


def _render(args: argparse.Namespace) -> int:
    import jax
    import numpy as np

    from .scene import SceneError, load_scene

    overrides: dict = {"render": {}}
    for key in ("method", "spp", "width", "height", "seed"):  # checked as the scene's keys
        v = getattr(args, key)
        if v is not None:
            overrides["render"][key] = v
    src = args.scene or "default"
    try:
        out = _check_output(args)
        scene = load_scene(src, overrides=overrides)
    except (SceneError, ValueError, ModuleNotFoundError) as e:
        print(f"jaxgfx render: {e}", file=sys.stderr)
        return 2
    r = scene.render
    print(f"scene {src}: {r.method}, {r.width}x{r.height}, {r.spp} spp, "
          f"{len(scene.objects)} objects, {len(scene.lights)} lights", flush=True)
    key = jax.random.key(r.seed)
    if r.method == "pathtrace" and r.spp > 1 and not args.no_progress:
        from .pathtrace import render_progressive

        img, stats = render_progressive(scene, key=key, progress=True)
        print(f"compile {stats['compile_s']:.2f} s, render {stats['render_s']:.2f} s "
              f"({stats['spp_done']} spp{', stopped early' if stats.get('interrupted') else ''}; "
              f"relative standard error {stats['rel_stderr_text']})")
    else:
        from .render import lower_render

        # Two stages, each announced before it starts so a long compile or render is not silent.
        # lower_render is render's own program: the exported one a previous run kept, if any.
        print("compiling ...", end=" ", flush=True)
        t0 = time.perf_counter()
        lowered, call_args, _how = lower_render(scene, key)
        compiled = lowered.compile()
        t1 = time.perf_counter()
        print(f"{t1 - t0:.2f} s; rendering ...", end=" ", flush=True)
        img = jax.block_until_ready(compiled(*call_args))
        t2 = time.perf_counter()
        print(f"{t2 - t1:.3f} s")
        print(f"compile {t1 - t0:.2f} s, render {t2 - t1:.3f} s")
    img = np.asarray(img, np.float32)
    if not np.all(np.isfinite(img)):
        print("jaxgfx render: warning: the image has NaN or inf pixels", file=sys.stderr)
    if out:
        from .io import write_image

        write_image(out, img, exposure=args.exposure, tonemap=args.tonemap)
        print(f"wrote {out}")
    if args.npy:
        np.save(args.npy, img)
        print(f"wrote {args.npy} (linear float32, shape {img.shape})")
    return 0


def _info(args: argparse.Namespace) -> int:
    import platform

    import jax

    from . import __version__, scenes

    info = {"jaxgfx": __version__, "python": platform.python_version()}
    for mod in ("jax", "jaxlib", "equinox", "optimistix", "lineax", "numpy", "skimage"):
        try:
            info[mod] = importlib.import_module(mod).__version__
        except Exception:  # noqa: BLE001 - report, do not fail
            info[mod] = "not installed"
    info["backend"] = jax.default_backend()
    info["devices"] = [str(d) for d in jax.devices()]
    info["scenes"] = scenes.names()
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        for k, v in info.items():
            print(f"{k:>11}: {', '.join(v) if isinstance(v, list) else v}")
    return 0


def _delegate(module: str, argv: list[str]) -> int:
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        print(f"jaxgfx: this command is not available ({e})", file=sys.stderr)
        return 2
    return int(mod.main(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("render", "fit"):
        from . import _cache

        try:
            _cache.enable()
        except ValueError as e:  # a bad JAXGFX_CACHE_MAX_MB
            print(f"jaxgfx: {e}", file=sys.stderr)
            return 2
    elif argv and argv[0] in ("bench", "report", "grade"):
        os.environ.setdefault("JAXGFX_CACHE", "0")
    # Subcommands with their own parsers get the rest of the line untouched.
    if argv and argv[0] == "bench":
        if len(argv) < 2 or argv[1] not in BENCHES:
            print(f"usage: jaxgfx bench {{{','.join(BENCHES)}}} [options]", file=sys.stderr)
            return 2
        return _delegate(f"jaxgfx.bench.{argv[1]}", argv[2:])
    if argv and argv[0] == "grade":
        return _delegate("jaxgfx.grading.cli", argv[1:])
    if argv and argv[0] == "fit":
        return _delegate("jaxgfx.fit.cli", argv[1:])
    if argv and argv[0] == "report":
        return _delegate("jaxgfx.report", argv[1:])
    if argv and argv[0] == "cache":
        return _delegate("jaxgfx._cache", argv[1:])

    parser = argparse.ArgumentParser(prog="jaxgfx", description="JAX graphics course kit")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"jaxgfx {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("render", help="render a scene file or built-in scene")
    p.add_argument("scene", nargs="?", help="scene file (.toml/.json) or built-in name (default: default)")
    p.add_argument("-o", "--output",
                   help="image to write: .png/.jpg (sRGB 8-bit), .exr (linear float), .npy (linear "
                        "float32); default out.png unless --npy is given")
    p.add_argument("--npy", help="write the linear float32 image as .npy")
    p.add_argument("--exposure", type=float, default=0.0,
                   help="PNG/JPEG: scale by 2**EXPOSURE (stops) before the tone map (default 0)")
    p.add_argument("--tonemap", choices=("clip", "reinhard", "aces"), default="clip",
                   help="PNG/JPEG: clip (default), reinhard (Reinhard et al. 2002) or aces (Narkowicz)")
    p.add_argument("--method", choices=("raster", "soft", "raytrace", "pathtrace"))
    p.add_argument("--spp", type=int)
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--seed", type=int, help="PRNG seed (default: the scene's render.seed)")
    p.add_argument("--no-progress", action="store_true", help="render in one go without a progress bar")
    p.set_defaults(func=_render)
    p = sub.add_parser("info", help="versions and devices")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_info)
    for name, hlp in (("bench", "benchmarks"), ("grade", "grade exercises"), ("fit", "inverse shading"),
                      ("report", "error-vs-time report"), ("cache", "compilation cache: info, clear")):
        sub.add_parser(name, help=hlp)
    args = parser.parse_args(argv)
    if args.command == "render" and args.scene and not Path(args.scene).exists():
        from . import scenes

        if args.scene not in scenes.names():
            parser.error(f"no scene file {args.scene!r} and no built-in scene of that name "
                         f"(built-in: {', '.join(scenes.names())})")
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
