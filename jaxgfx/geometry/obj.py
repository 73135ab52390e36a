"""Wavefront OBJ reading and writing.

Reading understands the parts of the format that carry triangle geometry:

- ``v x y z [w]``: a vertex position (a ``w`` other than 1 divides the position, as the format says);
- ``f`` with ``i``, ``i/t``, ``i//n`` or ``i/t/n`` corners; indices are 1-based, and negative ones
  count back from the last vertex (texture coordinate, normal) read so far (``-1`` is the newest);
- polygons with more than three corners are fan-triangulated ``(0, k, k+1)``, which is exact for
  the convex planar polygons OBJ exporters write;
- a trailing ``\\`` continues a line.

:func:`read_obj` returns positions and triangles only. :func:`read_obj_mesh` also keeps what a
renderer shades with: ``vt`` and ``vn`` per triangle corner (OBJ indexes them separately from the
positions, so they are per corner, not per vertex) and the ``Kd``, ``Ks``, ``Ns`` and ``map_Kd`` of
the MTL materials named by ``mtllib`` and chosen by ``usemtl``.
Groups, smoothing groups, lines, points and free-form geometry are skipped.
Errors are ``ValueError("file.obj:LINE: ...")`` so a user can open the file at the bad line.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator

import numpy as np
from jaxtyping import ArrayLike, Float, Int

__all__ = ["read_obj", "read_obj_mesh", "read_mtl", "write_obj"]

# Keywords that are valid OBJ but carry nothing for a triangle mesh.
_SKIPPED = {
    "vp", "g", "o", "s", "mg", "usemap", "maplib", "l", "p",
    "cstype", "deg", "bmat", "step", "curv", "curv2", "surf", "parm", "trim", "hole", "scrv",
    "sp", "end", "con", "lod", "bevel", "c_interp", "d_interp", "shadow_obj", "trace_obj",
    "ctech", "stech", "call", "csh",
}  # fmt: skip
# Read only by read_obj_mesh; read_obj skips them unparsed, so a file whose texture coordinates or
# materials are malformed still gives its triangles.
_ATTRIBUTES = {"vt", "vn", "usemtl", "mtllib"}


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


def _records(text: str, name: str) -> Iterator[tuple[str, list[str], str]]:
    """``(keyword, arguments, "file:line")`` of every non-empty logical line of an OBJ or MTL file."""
    for lineno, line in _logical_lines(text):
        parts = line.split()
        if parts:
            yield parts[0], parts[1:], f"{name}:{lineno}"


def _numbers(args: list[str], where: str, key: str) -> list[float]:
    try:
        out = [float(a) for a in args]
    except ValueError:
        raise ValueError(f"{where}: '{key}' values must be numbers, got {args}") from None
    if not all(math.isfinite(x) for x in out):
        raise ValueError(f"{where}: '{key}' has a NaN/inf value: {args}")
    return out


def _resolve(index: str, count: int, where: str, token: str, what: str) -> int:
    """A 1-based or negative OBJ index into a 0-based one, checked against ``count`` read so far."""
    try:
        i = int(index)
    except ValueError:
        raise ValueError(f"{where}: face corner {token!r}: the {what} index must be an integer") from None
    if i == 0:
        raise ValueError(f"{where}: face index 0 is invalid (OBJ indices start at 1)")
    idx = i - 1 if i > 0 else count + i
    if not 0 <= idx < count:
        raise ValueError(
            f"{where}: face {what} index {i} refers to a {what} not defined yet "
            f"({count} read so far)"
        )
    return idx


def read_mtl(path: str | os.PathLike) -> dict[str, dict]:
    """The materials of an MTL file: ``{name: {"Kd": ..., "Ks": ..., "Ns": ..., "map_Kd": ...}}``.

    ``Kd`` and ``Ks`` are ``(3,)`` float64 (``Kd r`` alone means ``r r r``, as the MTL format says),
    ``Ns`` a float, ``map_Kd`` the texture's path made absolute against the MTL file's folder
    (options such as ``-s 1 1 1`` or ``-clamp on`` before the file name are skipped). A key is
    present only when the file sets it. Other statements (``Ka``, ``d``, ``illum``, ``map_Bump``,
    ...) are accepted and not returned. Raises ``ValueError("file.mtl:LINE: ...")`` for a
    non-numeric colour or exponent, or a statement before the first ``newmtl``.
    """
    name = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(name))
    # utf-8-sig: Windows tools often start the file with a byte-order mark, which is not part of
    # the first keyword.
    with open(name, encoding="utf-8-sig", errors="replace") as fh:
        text = fh.read()
    materials: dict[str, dict] = {}
    current: dict | None = None
    for key, args, where in _records(text, name):
        if key == "newmtl":
            if not args:
                raise ValueError(f"{where}: 'newmtl' needs a material name")
            current = materials.setdefault(" ".join(args), {})
            continue
        if key not in ("Kd", "Ks", "Ns", "map_Kd"):
            continue
        if current is None:
            raise ValueError(f"{where}: {key!r} before the first 'newmtl'")
        if key in ("Kd", "Ks"):
            if args and args[0] in ("spectral", "xyz"):
                raise ValueError(f"{where}: '{key} {args[0]}' is not supported; give 'Kd r g b'")
            if len(args) not in (1, 3):
                raise ValueError(f"{where}: '{key}' needs 1 or 3 numbers (r [g b]), got {len(args)}")
            rgb = _numbers(args, where, key)
            current[key] = np.asarray(rgb * 3 if len(rgb) == 1 else rgb, np.float64)
        elif key == "Ns":
            if len(args) != 1:
                raise ValueError(f"{where}: 'Ns' needs one number, got {len(args)}")
            current["Ns"] = _numbers(args, where, key)[0]
        else:
            file_name = _map_file_name(args, where)
            current["map_Kd"] = os.path.normpath(os.path.join(folder, file_name.replace("\\", "/")))
    return materials


# Options of MTL texture-map statements and how many values each takes (the MTL specification,
# "Texture map statements"); -o, -s and -t take 1 to 3 numbers.
_MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1,
                "-imfchan": 1, "-mm": 2, "-texres": 1, "-type": 1, "-o": 3, "-s": 3, "-t": 3}


def _map_file_name(args: list[str], where: str) -> str:
    k = 0
    while k < len(args) and args[k] in _MAP_OPTIONS:
        n = _MAP_OPTIONS[args[k]]
        k += 1
        if args[k - 1] in ("-o", "-s", "-t"):  # up to 3 numbers: stop at the first non-number
            for _ in range(n):
                try:
                    float(args[k])
                except (ValueError, IndexError):
                    break
                k += 1
        else:
            k += n
    if k >= len(args):
        raise ValueError(f"{where}: 'map_Kd' needs a file name")
    return " ".join(args[k:])


def _parse_obj(path: str | os.PathLike, *, attributes: bool):
    name = os.fspath(path)
    # utf-8-sig: Windows tools often start the file with a byte-order mark, which is not part of
    # the first keyword.
    with open(name, encoding="utf-8-sig", errors="replace") as fh:
        text = fh.read()
    vertices: list[tuple[float, float, float]] = []
    texcoords: list[tuple[float, float]] = []
    normals: list[tuple[float, float, float]] = []
    faces: list[tuple[int, int, int]] = []
    corner_uv: list[tuple[int, int, int]] = []  # per triangle: indices into texcoords, -1 = none
    corner_normal: list[tuple[int, int, int]] = []
    face_material: list[int] = []
    material_names: list[str] = []  # in order of first use by usemtl
    libraries: list[tuple[str, str]] = []  # (path, "file:line") of each mtllib
    current_material = -1
    for key, args, where in _records(text, name):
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
            corners, uv_of, normal_of = [], [], []
            for token in args:
                fields = token.split("/")
                head = fields[0]
                try:
                    int(head)
                except ValueError:
                    raise ValueError(
                        f"{where}: face corner {token!r} must start with an integer vertex index"
                    ) from None
                corners.append(_resolve(head, len(vertices), where, token, "vertex"))
                if attributes:
                    t = fields[1] if len(fields) > 1 else ""
                    n = fields[2] if len(fields) > 2 else ""
                    uv_of.append(_resolve(t, len(texcoords), where, token, "texture coordinate")
                                 if t else -1)
                    normal_of.append(_resolve(n, len(normals), where, token, "normal") if n else -1)
            for k in range(1, len(corners) - 1):
                faces.append((corners[0], corners[k], corners[k + 1]))
                if attributes:
                    corner_uv.append((uv_of[0], uv_of[k], uv_of[k + 1]))
                    corner_normal.append((normal_of[0], normal_of[k], normal_of[k + 1]))
                    face_material.append(current_material)
        elif key in _ATTRIBUTES and attributes:
            if key == "vt":
                if not 1 <= len(args) <= 3:
                    raise ValueError(f"{where}: 'vt' needs 1 to 3 numbers (u [v [w]]), got {len(args)}")
                uvw = _numbers(args, where, key)
                texcoords.append((uvw[0], uvw[1] if len(uvw) > 1 else 0.0))
            elif key == "vn":
                if len(args) != 3:
                    raise ValueError(f"{where}: 'vn' needs 3 numbers (i j k), got {len(args)}")
                normals.append(tuple(_numbers(args, where, key)))
            elif key == "usemtl":
                if not args:
                    raise ValueError(f"{where}: 'usemtl' needs a material name")
                material = " ".join(args)
                if material not in material_names:
                    material_names.append(material)
                current_material = material_names.index(material)
            else:  # mtllib: file names are separated by spaces
                if not args:
                    raise ValueError(f"{where}: 'mtllib' needs a file name")
                folder = os.path.dirname(os.path.abspath(name))
                # Exporters such as Blender write a file name that contains spaces as is, so the
                # whole argument is one file when such a file exists.
                whole = os.path.join(folder, " ".join(args))
                files = [whole] if len(args) > 1 and os.path.isfile(whole) else \
                    [os.path.join(folder, a) for a in args]
                libraries.extend((f, where) for f in files)
        elif key in _SKIPPED or key in _ATTRIBUTES:
            continue
        else:
            raise ValueError(f"{where}: unknown OBJ statement {key!r}")
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
    if not attributes:
        return v, f
    return _assemble(name, v, f, texcoords, normals, corner_uv, corner_normal, face_material,
                     material_names, libraries)


def _assemble(name, v, f, texcoords, normals, corner_uv, corner_normal, face_material,
              material_names, libraries):
    from ..io import MeshData

    def per_corner(table, index, width, fill):
        index = np.asarray(index, np.int64).reshape(-1, 3)
        if not np.any(index >= 0):
            return None
        values = np.asarray(table, np.float64).reshape(-1, width)
        out = values[np.maximum(index, 0)]
        missing = index < 0
        if np.any(missing):
            out[missing] = fill[missing] if fill.ndim == 3 else fill
        return out

    # A face written without "/n" in a file that has normals shades flat: its corners get the
    # face's own unit normal (zero for a degenerate face, which covers no pixel).
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(cross, axis=1, keepdims=True)
    face_normal = np.where(length > 0, cross / np.where(length > 0, length, 1.0), 0.0)
    corner_fill = np.broadcast_to(face_normal[:, None, :], (len(f), 3, 3))
    out_normals = per_corner(normals, corner_normal, 3, corner_fill)
    if out_normals is not None:  # unit length, as the other formats' readers give them
        length = np.linalg.norm(out_normals, axis=2, keepdims=True)
        out_normals = np.where(length > 0, out_normals / np.where(length > 0, length, 1.0), 0.0)
    # Corners without "/t" in a file that has texture coordinates get (0, 0).
    out_uvs = per_corner(texcoords, corner_uv, 2, np.zeros(2))

    library: dict[str, dict] = {}
    for lib, where in libraries:
        if not os.path.isfile(lib):
            import warnings

            warnings.warn(f"{where}: material library {lib!r} not found; materials are left out",
                          stacklevel=3)
            continue
        library.update(read_mtl(lib))
    names = list(material_names) + [m for m in library if m not in material_names]
    materials = {m: library.get(m, {}) for m in names}
    face_materials = np.asarray(face_material, np.int32).reshape(-1)
    used = face_materials[face_materials >= 0]
    first = names[int(used[0])] if used.size else (names[0] if names else None)
    return MeshData(
        vertices=v,
        faces=f,
        normals=out_normals,
        uvs=out_uvs,
        material=dict(materials[first]) if first is not None else {},
        materials=materials,
        face_materials=face_materials if names else None,
    )


def read_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read the triangles of an OBJ file.

    Returns ``(vertices, faces)``: ``(V, 3)`` float64 and ``(F, 3)`` int32 (0-based). Raises
    ``ValueError`` naming the file and line for a malformed ``v`` or ``f`` line, a face index that is
    0 or refers to a vertex not (yet) defined, or a face with fewer than 3 corners;
    ``FileNotFoundError`` when the file does not exist. ``vt``, ``vn``, ``mtllib`` and ``usemtl``
    are skipped; :func:`read_obj_mesh` reads them.
    """
    return _parse_obj(path, attributes=False)


def read_obj_mesh(path: str | os.PathLike):
    """Read an OBJ file with its per-corner texture coordinates, normals and MTL materials.

    Returns a :class:`jaxgfx.io.MeshData`: ``vertices`` and ``faces`` as :func:`read_obj` gives
    them; ``uvs`` ``(F, 3, 2)`` from ``vt`` (u, v with v up, as OBJ writes them; a ``w`` is
    dropped) and ``normals`` ``(F, 3, 3)`` from ``vn`` (scaled to unit length; a zero one stays zero), both indexed by
    triangle and corner, ``None`` when no face refers to any. In a file where only some faces have
    them, the other corners get ``(0, 0)`` and their face's unit geometric normal.
    ``materials`` maps each material named by ``usemtl`` or defined in an ``mtllib`` file to its
    :func:`read_mtl` entry; ``face_materials`` ``(F,)`` int32 indexes ``list(materials)`` (``-1``:
    a face before any ``usemtl``), ``None`` when the file names no material; ``material`` is the
    first used one's entry (``{}`` when there is none). A missing MTL file is a warning, not an
    error, because OBJ files often travel without theirs. Errors as :func:`read_obj`, plus
    malformed ``vt``/``vn`` lines and ``t``/``n`` indices out of range.
    """
    return _parse_obj(path, attributes=True)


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
