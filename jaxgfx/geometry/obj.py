"""Wavefront OBJ reading and writing (positions, faces and per-corner normals).

Reading understands the parts of the format that carry triangle geometry:

- ``v x y z [w]``: a vertex position (a ``w`` other than 1 divides the position, as the format says);
- ``f`` with ``i``, ``i/t``, ``i//n`` or ``i/t/n`` corners; indices are 1-based, and negative ones
  count back from the last vertex read so far (``-1`` is the newest);
- polygons with more than three corners are fan-triangulated ``(0, k, k+1)``, which is exact for
  the convex planar polygons OBJ exporters write;
- a trailing ``\\`` continues a line.

- ``vn x y z``: a normal; with ``normals=True`` the ``i//n`` and ``i/t/n`` corners' normals are
  returned per face corner (what a flat-shaded export writes: one ``vn`` per face).

Texture coordinates, groups, materials, smoothing groups, lines and points are skipped.
Errors are ``ValueError("file.obj:LINE: ...")`` so a user can open the file at the bad line.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator

import numpy as np
from jaxtyping import ArrayLike, Float, Int

__all__ = ["read_obj", "write_obj"]

# Keywords that are valid OBJ but carry nothing for a triangle mesh's positions.
_SKIPPED = {
    "vt", "vp", "g", "o", "s", "mg", "usemtl", "mtllib", "usemap", "maplib", "l", "p",
    "cstype", "deg", "bmat", "step", "curv", "curv2", "surf", "parm", "trim", "hole", "scrv",
    "sp", "end", "con", "lod", "bevel", "c_interp", "d_interp", "shadow_obj", "trace_obj",
    "ctech", "stech", "call", "csh",
}  # fmt: skip


def _logical_lines(text: str) -> Iterator[tuple[int, str]]:
    """(first physical line number, joined text) with ``\\`` continuations and comments removed."""
    pending, start = "", 0
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].rstrip()
        if not pending:
            start = number
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        yield start, pending + line
        pending = ""
    if pending:
        yield start, pending


def read_obj(path: str | os.PathLike, *, normals: bool = False):
    """Read the triangles of an OBJ file.

    Returns ``(vertices, faces)``: ``(V, 3)`` float64 and ``(F, 3)`` int32 (0-based). With
    ``normals=True``, ``(vertices, faces, corner_normals)``, the last ``(F, 3, 3)`` float64 (the
    ``vn`` of each face corner, zero for a corner without one), or ``None`` when no face corner
    names a normal. Raises
    ``ValueError`` naming the file and line for a malformed ``v`` or ``f`` line, a face index that is
    0 or refers to a vertex not (yet) defined, or a face with fewer than 3 corners;
    ``FileNotFoundError`` when the file does not exist.
    """
    name = os.fspath(path)
    with open(name, encoding="utf-8", errors="replace") as fh:
        text = fh.read()
    vertices: list[tuple[float, float, float]] = []
    faces: list[tuple[int, int, int]] = []
    vn: list[tuple[float, float, float]] = []
    face_vn: list[tuple[int, int, int]] = []  # per corner: index into vn, or -1
    for lineno, line in _logical_lines(text):
        parts = line.split()
        if not parts:
            continue
        key, args = parts[0], parts[1:]
        where = f"{name}:{lineno}"
        if key == "v":
            if len(args) not in (3, 4, 6):  # 6: "v x y z r g b", the common vertex-colour form
                raise ValueError(f"{where}: 'v' needs 3 coordinates (x y z [w]), got {len(args)}")
            try:
                xyz = [float(a) for a in args[:3]]
                w = float(args[3]) if len(args) == 4 else 1.0
            except ValueError:
                raise ValueError(f"{where}: 'v' coordinates must be numbers, got {args}") from None
            if not all(math.isfinite(c) for c in xyz) or not math.isfinite(w) or w == 0.0:
                raise ValueError(f"{where}: 'v' has a NaN/inf coordinate or w = 0: {args}")
            vertices.append((xyz[0] / w, xyz[1] / w, xyz[2] / w))
        elif key == "f":
            if len(args) < 3:
                raise ValueError(f"{where}: 'f' needs at least 3 corners, got {len(args)}")
            corners, corner_vn = [], []
            for token in args:
                fields = token.split("/")
                head = fields[0]
                try:
                    i = int(head)
                except ValueError:
                    raise ValueError(
                        f"{where}: face corner {token!r} must start with an integer vertex index"
                    ) from None
                n = len(vertices)
                if i == 0:
                    raise ValueError(f"{where}: face index 0 is invalid (OBJ indices start at 1)")
                idx = i - 1 if i > 0 else n + i
                if not 0 <= idx < n:
                    raise ValueError(
                        f"{where}: face index {i} refers to a vertex not defined yet "
                        f"({n} vertices read so far)"
                    )
                corners.append(idx)
                corner_vn.append(_normal_index(fields, len(vn), where, token))
            for k in range(1, len(corners) - 1):
                faces.append((corners[0], corners[k], corners[k + 1]))
                face_vn.append((corner_vn[0], corner_vn[k], corner_vn[k + 1]))
        elif key == "vn":
            if len(args) != 3:
                raise ValueError(f"{where}: 'vn' needs 3 components (x y z), got {len(args)}")
            try:
                n = tuple(float(a) for a in args)
            except ValueError:
                raise ValueError(f"{where}: 'vn' components must be numbers, got {args}") from None
            if not all(math.isfinite(c) for c in n):
                raise ValueError(f"{where}: 'vn' has a NaN/inf component: {args}")
            vn.append(n)
        elif key in _SKIPPED:
            continue
        else:
            raise ValueError(f"{where}: unknown OBJ statement {key!r}")
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
    if not normals:
        return v, f
    idx = np.asarray(face_vn, dtype=np.int64).reshape(-1, 3)
    if not np.any(idx >= 0):
        return v, f, None
    table = np.concatenate([np.asarray(vn, np.float64).reshape(-1, 3), np.zeros((1, 3))])
    return v, f, table[idx]  # index -1 picks the appended zero row


def _normal_index(fields: list[str], n_normals: int, where: str, token: str) -> int:
    """The 0-based ``vn`` index of one ``i/t/n`` corner, or -1 when it names none."""
    if len(fields) < 3 or not fields[2]:
        return -1
    try:
        i = int(fields[2])
    except ValueError:
        raise ValueError(f"{where}: face corner {token!r}: normal index must be an integer") from None
    idx = i - 1 if i > 0 else n_normals + i
    if i == 0 or not 0 <= idx < n_normals:
        raise ValueError(f"{where}: face corner {token!r} names normal {i}, but "
                         f"{n_normals} 'vn' lines were read so far")
    return idx


def write_obj(
    path: str | os.PathLike,
    vertices: Float[ArrayLike, "V 3"],
    faces: Int[ArrayLike, "F 3"],
) -> None:
    """Write ``v`` and ``f`` lines (1-based indices).

    Positions are written with Python's shortest round-trip ``repr``, so a float64 mesh reads back
    bit for bit.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {f.shape}")
    if not np.all(np.isfinite(v)):
        bad = np.flatnonzero(~np.all(np.isfinite(v), axis=1))
        raise ValueError(
            f"vertices {bad[:5].tolist()} have NaN/inf coordinates; OBJ cannot hold them"
        )
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        bad = np.flatnonzero(np.any((f < 0) | (f >= len(v)), axis=1))
        raise ValueError(f"faces {bad[:5].tolist()} have indices outside [0, {len(v)})")
    with open(os.fspath(path), "w", encoding="utf-8") as fh:
        fh.write(f"# jaxgfx: {len(v)} vertices, {len(f)} faces\n")
        fh.writelines(f"v {x!r} {y!r} {z!r}\n" for x, y, z in v.tolist())
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f.astype(np.int64).tolist())
