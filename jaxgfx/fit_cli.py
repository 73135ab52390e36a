"""``jaxgfx fit SCENE TARGET --param PATH [--param PATH ...]``: inverse shading from the shell.

Prints the fitted values as ONE JSON object on stdout (``{"materials.ball.diffuse": [...], ...}``);
progress and diagnostics go to stderr. ``-o fitted.toml`` / ``-o fitted.json`` writes the fitted
scene in the scene file format.

TARGET is any image :func:`jaxgfx.io.read_image` reads: a ``.npy`` array or ``.exr`` of linear
radiance ``(H, W, 3)``, or a ``.png``/``.jpg`` (8- or 16-bit sRGB, decoded to linear with the sRGB
EOTF); an alpha channel is dropped.

Exit status: 0 when the fit converged, 1 when it stopped for another reason (the values are still
printed, the reason goes to stderr), 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import numpy as np

__all__ = ["main", "read_target", "write_scene", "to_toml"]


def read_target(path: str) -> np.ndarray:
    """Linear float radiance ``(H, W, 3)`` through :func:`jaxgfx.io.read_image` (alpha dropped)."""
    from .io import read_image

    try:
        img = read_image(path)
    except (ValueError, ModuleNotFoundError) as e:
        raise ValueError(f"TARGET: {e}") from None
    return img[..., :3]


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(d: dict) -> str:
    """The scene dict of :func:`jaxgfx.scene.scene_to_dict` as TOML (tables, arrays of tables)."""
    out: list[str] = []

    def table(name: str, body: dict, array: bool = False) -> None:
        out.append(f"[[{name}]]" if array else f"[{name}]")
        for k, v in body.items():
            out.append(f"{_key(k)} = {_toml_value(v)}")
        out.append("")

    for section, body in d.items():
        if isinstance(body, dict) and section == "materials":
            for name, mat in body.items():
                table(f"materials.{_key(name)}", mat)
        elif isinstance(body, dict):
            table(section, body)
        elif isinstance(body, list):
            for item in body:
                table(section, item, array=True)
        else:
            out.insert(0, f"{_key(section)} = {_toml_value(body)}")
    return "\n".join(out)


def write_scene(scene, path: str) -> None:
    """Write ``scene`` as ``.toml`` or ``.json`` (chosen by the suffix)."""
    from .scene import scene_to_dict

    d = scene_to_dict(scene)
    suffix = Path(path).suffix.lower()
    if suffix == ".json":
        Path(path).write_text(json.dumps(d, indent=2) + "\n")
    elif suffix == ".toml":
        Path(path).write_text("# written by jaxgfx fit\n" + to_toml(d))
    else:
        raise ValueError(f"-o: expected a .toml or .json file name, got {path!r}")


def _parse_param(text: str):
    """``PATH`` or ``PATH=VALUE`` (VALUE a number or a JSON list)."""
    if "=" not in text:
        return text.strip(), None
    path, value = text.split("=", 1)
    try:
        return path.strip(), json.loads(value)
    except json.JSONDecodeError:
        raise ValueError(f"--param {text!r}: the start after '=' must be a number or a JSON list "
                         "such as [1, 2, 3]") from None


def _parse_bound(text: str):
    m = re.fullmatch(r"(.+?)=([^,]*),([^,]*)", text)
    if not m:
        raise ValueError(f"--bound {text!r}: expected PATH=LO,HI (either end may be empty)")

    def num(s):
        return None if s.strip() == "" else float(s)

    return m.group(1).strip(), (num(m.group(2)), num(m.group(3)))


def _jsonable(v: np.ndarray):
    v = np.asarray(v, np.float64)
    return float(v) if v.shape == () else v.tolist()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="jaxgfx fit",
        description="Fit scene parameters so that the rendered image matches TARGET. "
                    "Prints the fitted values as one JSON object on stdout.")
    parser.add_argument("scene", help="scene file (.toml/.json) or built-in scene name")
    parser.add_argument("target", help="target image: .npy or .exr (linear float), .png or .jpg (sRGB)")
    parser.add_argument("--param", action="append", required=True, metavar="PATH[=START]",
                        help="key path to fit, e.g. materials.ball.diffuse or 'lights[0].position=[1,2,3]' "
                             "(repeat for several)")
    parser.add_argument("--solver", default="lm", help="lm | gauss_newton | bfgs | adam (default lm)")
    parser.add_argument("--loss", default="l2", help="l2 | huber | cauchy (default l2)")
    parser.add_argument("--loss-scale", type=float, default=0.1, help="robust loss scale (default 0.1)")
    parser.add_argument("--max-steps", type=int, default=50)
    parser.add_argument("--rtol", type=float)
    parser.add_argument("--atol", type=float)
    parser.add_argument("--bound", action="append", default=[], metavar="PATH=LO,HI",
                        help="domain of a fitted parameter (either end may be empty)")
    parser.add_argument("--mask", help="weights (H, W) as .npy, or a PNG (white = counts)")
    parser.add_argument("--method", choices=("raster", "soft", "raytrace", "pathtrace"))
    parser.add_argument("--width", type=int)
    parser.add_argument("--height", type=int)
    parser.add_argument("--spp", type=int)
    parser.add_argument("--seed", type=int, help="PRNG seed of every render (default: render.seed)")
    parser.add_argument("--learning-rate", type=float, default=0.05, help="adam only")
    parser.add_argument("--decay", type=float, default=1.0, help="adam only: learning-rate decay per step")
    parser.add_argument("-o", "--output", help="write the fitted scene (.toml or .json)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    args = parser.parse_args(argv)

    from .fit import fit
    from .scene import SceneError, load_scene

    overrides: dict = {"render": {}}
    for k in ("method", "width", "height", "spp"):
        if getattr(args, k) is not None:
            overrides["render"][k] = getattr(args, k)
    try:
        if args.output and Path(args.output).suffix.lower() not in (".toml", ".json"):
            raise ValueError(f"-o: expected a .toml or .json file name, got {args.output!r}")
        scene = load_scene(args.scene, overrides=overrides)
        target = read_target(args.target)
        pairs = [_parse_param(p) for p in args.param]
        if any(v is not None for _, v in pairs):
            params = {p: (v if v is not None else np.asarray(scene.get(p))) for p, v in pairs}
        else:
            params = [p for p, _ in pairs]
        bounds = dict(_parse_bound(b) for b in args.bound)
        mask = None
        if args.mask:
            if args.mask.lower().endswith(".npy"):
                mask = np.load(args.mask)
            else:
                from skimage import io

                m = io.imread(args.mask)
                mask = (m[..., 0] if m.ndim == 3 else m).astype(np.float64) / np.iinfo(m.dtype).max
        result = fit(scene, target, params, solver=args.solver, loss=args.loss, loss_scale=args.loss_scale,
                     mask=mask, max_steps=args.max_steps, rtol=args.rtol, atol=args.atol,
                     key=args.seed, bounds=bounds or None, progress=not args.no_progress,
                     learning_rate=args.learning_rate, decay=args.decay)
    except (SceneError, ValueError) as e:
        print(f"jaxgfx fit: {e}", file=sys.stderr)
        return 2
    print(f"jaxgfx fit: {result.message}; loss {result.loss:.3g} (start {result.history[0]:.3g}), "
          f"{result.steps} steps, {result.seconds:.2f} s ({result.compile_seconds:.2f} s to the first step)",
          file=sys.stderr)
    print(json.dumps({k: _jsonable(v) for k, v in result.values.items()}))
    if args.output:
        write_scene(result.scene, args.output)
        print(f"jaxgfx fit: wrote {args.output}", file=sys.stderr)
    return 0 if result.converged else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
