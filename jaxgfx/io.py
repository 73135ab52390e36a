"""Images and meshes from and to files: ``read_image``, ``write_image``, ``read_mesh``.

Images are linear radiance in memory, ``float32 (H, W, 3)`` (or ``(H, W, 4)`` with a linear
alpha), row 0 at the top. The file's extension chooses the encoding:

| extension | on disk | read | write |
| --- | --- | --- | --- |
| ``.png`` | 8-bit (or 16-bit on read) sRGB | sRGB decoded to linear | exposure, tone map, sRGB encode, 8-bit |
| ``.jpg``, ``.jpeg`` | 8-bit sRGB | as PNG | as PNG (no alpha) |
| ``.exr`` | linear float (OpenEXR; the ``exr`` extra) | as stored | float32, as given |
| ``.npy`` | linear float32 (numpy) | as stored | float32, as given |

The sRGB curves are IEC 61966-2-1's. Tone maps, applied to ``2**exposure * image``:
``clip`` (clamp to [0, 1]); ``reinhard``, the global operator of Reinhard et al. 2002 (eq. 3,
``L / (1 + L)``) on the Rec. 709 luminance ``L``, the colour scaled by the same factor so that
hue is kept; ``aces``, Narkowicz's fit of the ACES RRT + ODT (2016),
``x (2.51 x + 0.03) / (x (2.43 x + 0.59) + 0.14)`` per channel, pre-exposed so that 1 maps to
about 0.8. Each result is clamped to [0, 1] before the sRGB encoding.

Meshes: ``.obj`` through jaxgfx's own OBJ/MTL reader (per-corner ``vt`` and ``vn``, ``Kd``, ``Ks``,
``Ns``, ``map_Kd``); ``.ply``, ``.stl``, ``.gltf`` and ``.glb`` through trimesh (the ``meshes``
extra), read with ``process=False`` so that no vertex is merged or dropped and per-corner
normals and texture coordinates stay attached to their triangles.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np
from jaxtyping import ArrayLike

__all__ = [
    "IMAGE_FORMATS",
    "MESH_FORMATS",
    "TONEMAPS",
    "MeshData",
    "read_image",
    "read_mesh",
    "srgb_decode",
    "srgb_encode",
    "tonemap",
    "write_image",
]

IMAGE_FORMATS = (".png", ".jpg", ".jpeg", ".exr", ".npy")
MESH_FORMATS = (".obj", ".ply", ".stl", ".gltf", ".glb")
TONEMAPS = ("clip", "reinhard", "aces")
_LINEAR_FORMATS = (".exr", ".npy")

# Rec. 709 / sRGB primaries: the luminance weights of linear RGB.
_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def _suffix(path: str | os.PathLike, supported: tuple[str, ...], what: str, arg: str) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in supported:
        raise ValueError(
            f"{arg}: cannot tell the {what} format of {os.fspath(path)!r} from its extension "
            f"{suffix or '(none)'!r}; supported: {', '.join(supported)}"
        )
    return suffix


def _missing_extra(package: str, extra: str, what: str) -> ModuleNotFoundError:
    return ModuleNotFoundError(
        f"{what} needs the {package!r} package: pip install 'jaxgfx[{extra}]' (or pip install {package})"
    )


# --------------------------------------------------------------------------------------------
# Colour


def srgb_decode(encoded: ArrayLike) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear (IEC 61966-2-1's EOTF), float64."""
    x = np.asarray(encoded, np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((np.maximum(x, 0.04045) + 0.055) / 1.055) ** 2.4)


def srgb_encode(linear: ArrayLike) -> np.ndarray:
    """Linear values, clamped to [0, 1], to sRGB-encoded values in [0, 1] (the inverse EOTF)."""
    x = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def tonemap(image: ArrayLike, *, exposure: float = 0.0, method: str = "clip") -> np.ndarray:
    """Linear radiance ``(..., 3)`` to display-linear values in [0, 1] (float64).

    ``exposure`` in stops scales by ``2**exposure`` first. ``method``: ``"clip"``, ``"reinhard"``
    (Reinhard et al. 2002, eq. 3, on luminance) or ``"aces"`` (Narkowicz 2016); see the module
    docstring for the formulas. Negative and NaN inputs count as 0.
    """
    if method not in TONEMAPS:
        raise ValueError(f"tonemap: expected one of {', '.join(TONEMAPS)}, got {method!r}")
    exposure = float(exposure)
    if not np.isfinite(exposure):
        raise ValueError(f"exposure: expected a finite number of stops, got {exposure}")
    x = np.asarray(image, np.float64)
    x = np.where(np.isnan(x), 0.0, np.maximum(x, 0.0)) * 2.0**exposure
    if method == "reinhard" and x.shape[-1] != 3:
        raise ValueError(f"image: reinhard needs RGB (..., 3), got shape {x.shape}")
    # An infinite or overflowing pixel becomes inf / inf = NaN below, mapped to white at the end.
    with np.errstate(over="ignore", invalid="ignore"):
        if method == "reinhard":
            lum = x @ _LUMINANCE
            # L / (1 + L) divided by L is 1 / (1 + L): finite at L = 0, no division by L.
            x = x / (1.0 + lum)[..., None]
        elif method == "aces":
            x = x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14)
    return np.clip(np.where(np.isnan(x), 1.0, x), 0.0, 1.0)  # inf / inf is NaN: a saturated pixel


# --------------------------------------------------------------------------------------------
# Images


def _as_rgb(img: np.ndarray, path: str) -> np.ndarray:
    """(H, W) grey and (H, W, 2) grey + alpha to (H, W, 3) / (H, W, 4)."""
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4):
        raise ValueError(f"{path!r}: expected an image of shape (H, W), (H, W, 3) or (H, W, 4), "
                         f"got {img.shape}")
    if img.shape[2] in (1, 2):
        grey = np.repeat(img[..., :1], 3, axis=2)
        img = np.concatenate([grey, img[..., 1:]], axis=2)
    return img


def read_image(path: str | os.PathLike) -> np.ndarray:
    """A linear ``float32 (H, W, 3)`` image (``(H, W, 4)`` when the file has alpha).

    ``.png``/``.jpg``: 8- or 16-bit sRGB, decoded to linear; an alpha channel is kept as stored
    (alpha is not sRGB-encoded). ``.exr``: its ``R``, ``G``, ``B`` (and ``A``) channels, or ``Y``
    for grey, as stored. ``.npy``: a float array as stored. Grey images come back as 3 equal
    channels. Raises ``ValueError`` for an unknown extension (naming the supported ones), a
    missing file, or an array of the wrong shape or type.
    """
    name = os.fspath(path)
    suffix = _suffix(name, IMAGE_FORMATS, "image", "path")
    if not os.path.isfile(name):
        raise ValueError(f"path: no file {name!r}")
    if suffix == ".npy":
        img = np.load(name)
        if not np.issubdtype(img.dtype, np.floating):
            raise ValueError(f"{name!r} holds {img.dtype}; a .npy image must be linear float radiance")
        return _as_rgb(img, name).astype(np.float32)
    if suffix == ".exr":
        return _as_rgb(_read_exr(name), name).astype(np.float32)
    from skimage import io as skio

    raw = skio.imread(name)
    if raw.dtype == np.uint8:
        scaled = raw.astype(np.float64) / 255.0
    elif raw.dtype == np.uint16:
        scaled = raw.astype(np.float64) / 65535.0
    else:
        raise ValueError(f"{name!r}: expected 8- or 16-bit samples, got {raw.dtype}")
    img = _as_rgb(scaled, name)
    rgb = srgb_decode(img[..., :3])
    return np.concatenate([rgb, img[..., 3:]], axis=2).astype(np.float32)


def write_image(
    path: str | os.PathLike,
    image: ArrayLike,
    *,
    exposure: float = 0.0,
    tonemap: str = "clip",
) -> None:
    """Write a linear ``(H, W, 3)`` or ``(H, W, 4)`` image; the extension chooses the format.

    ``.png``/``.jpg``: ``2**exposure * image`` through the tone map (``"clip"``, ``"reinhard"``,
    ``"aces"``), sRGB-encoded, rounded to 8 bits; alpha is clamped and written linear (JPEG has no
    alpha: a ``ValueError``). ``.exr`` (``float32``, ZIP-compressed) and ``.npy`` keep the linear
    values as given, so ``exposure`` and ``tonemap`` must stay at their defaults there.
    Raises ``ValueError`` for an unknown extension (naming the supported ones) or a bad shape.
    """
    name = os.fspath(path)
    suffix = _suffix(name, IMAGE_FORMATS, "image", "path")
    img = np.asarray(image, np.float32)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"image: expected shape (H, W, 3) or (H, W, 4), got {img.shape}")
    if tonemap not in TONEMAPS:
        raise ValueError(f"tonemap: expected one of {', '.join(TONEMAPS)}, got {tonemap!r}")
    if suffix in _LINEAR_FORMATS:
        if exposure != 0.0 or tonemap != "clip":
            raise ValueError(f"exposure/tonemap: {suffix} keeps linear radiance as rendered; "
                             "they apply to .png and .jpg only")
        if suffix == ".npy":
            np.save(name, img)
        else:
            _write_exr(name, img)
        return
    if suffix in (".jpg", ".jpeg") and img.shape[2] == 4:
        raise ValueError("image: JPEG has no alpha channel; write a .png or pass image[..., :3]")
    rgb = srgb_encode(_tonemap(img[..., :3], exposure=exposure, method=tonemap))
    alpha = np.clip(np.nan_to_num(img[..., 3:].astype(np.float64)), 0.0, 1.0)
    out = np.floor(np.concatenate([rgb, alpha], axis=2) * 255.0 + 0.5).astype(np.uint8)
    from skimage import io as skio

    skio.imsave(name, out, check_contrast=False)


_tonemap = tonemap  # write_image's keyword shadows the function's name inside it


def _openexr():
    try:
        import OpenEXR
    except ModuleNotFoundError:
        raise _missing_extra("openexr", "exr", "reading and writing .exr") from None
    return OpenEXR


def _read_exr(name: str) -> np.ndarray:
    OpenEXR = _openexr()
    with OpenEXR.File(name, separate_channels=True) as f:
        channels = {k: np.asarray(v.pixels) for k, v in f.channels().items()}
    if all(c in channels for c in "RGB"):
        order = ["R", "G", "B"] + (["A"] if "A" in channels else [])
    elif "Y" in channels:
        order = ["Y"] + (["A"] if "A" in channels else [])
    else:
        raise ValueError(f"{name!r}: expected R, G, B (or Y) channels, found {sorted(channels)}")
    return np.stack([channels[c].astype(np.float32) for c in order], axis=2)


def _write_exr(name: str, img: np.ndarray) -> None:
    OpenEXR = _openexr()
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    channels = {"RGB" if img.shape[2] == 3 else "RGBA": np.ascontiguousarray(img, np.float32)}
    with OpenEXR.File(header, channels) as f:
        f.write(name)


# --------------------------------------------------------------------------------------------
# Meshes


class MeshData(NamedTuple):
    """A triangle mesh as a file holds it, with what shading and texturing need.

    - ``vertices``: ``(V, 3)`` float64 positions.
    - ``faces``: ``(F, 3)`` int32, 0-based, counter-clockwise as the file orders them.
    - ``normals``: ``(F, 3, 3)`` float64, the file's unit normal at each triangle corner, or ``None``.
    - ``uvs``: ``(F, 3, 2)`` float64 texture coordinates per corner (``v`` up: texture row 0 is at
      ``v = 1``, the OBJ convention; glTF's ``v`` down is flipped on reading), or ``None``.
    - ``material``: the first material's ``{"Kd": (3,), "Ks": (3,), "Ns": float, "map_Kd": ...}``,
      with only the keys the file sets; ``map_Kd`` is an absolute path, or for a glTF texture
      embedded in the file a linear ``float32 (H, W, 3|4)`` array. ``{}`` when there is none.
    - ``materials``: every material by name, the same kind of dict.
    - ``face_materials``: ``(F,)`` int32 index into ``list(materials)`` (``-1``: none), or ``None``.

    Per-corner arrays are indexed like ``vertices[faces]``, so a seam (one position, two normals or
    texture coordinates) needs no duplicated vertex.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    uvs: np.ndarray | None
    material: dict
    materials: dict
    face_materials: np.ndarray | None


def read_mesh(path: str | os.PathLike) -> MeshData:
    """Read a triangle mesh from ``.obj``, ``.ply``, ``.stl``, ``.gltf`` or ``.glb``.

    OBJ goes through :func:`jaxgfx.geometry.obj.read_obj_mesh` (no extra needed). The others need
    trimesh (``pip install 'jaxgfx[meshes]'``); they are read without merging vertices, so the
    triangles and their per-corner data are those of the file:

    - PLY: ``nx ny nz`` vertex normals and ``s t`` / ``u v`` texture coordinates become per-corner.
    - STL: triangles only (its facet normals are the geometric normals by definition, so
      ``normals`` is ``None``). STL repeats each position per triangle; positions that are exactly
      equal are merged so that the mesh is connected (no tolerance: nothing moves).
    - glTF/GLB: every mesh node of the default scene, placed by its node transforms (normals by
      the inverse transpose), ``NORMAL`` and ``TEXCOORD_0`` per corner, and each primitive's
      ``baseColorFactor`` (``Kd``) and ``baseColorTexture`` (``map_Kd``).

    Polygons with more than three corners are fan-triangulated. Raises ``ValueError`` naming the
    supported extensions for any other extension, ``ValueError`` for a missing, empty or malformed
    file, and ``ModuleNotFoundError`` naming the extra when trimesh is not installed.
    """
    name = os.fspath(path)
    suffix = _suffix(name, MESH_FORMATS, "mesh", "path")
    if not os.path.isfile(name):
        raise ValueError(f"path: no file {name!r}")
    if suffix == ".obj":
        from .geometry.obj import read_obj_mesh

        mesh = read_obj_mesh(name)
    else:
        try:
            import trimesh
        except ModuleNotFoundError:
            raise _missing_extra("trimesh", "meshes", f"reading {suffix} meshes") from None
        try:
            loaded = trimesh.load(name, process=False, force=None)
        except Exception as e:  # noqa: BLE001 - trimesh raises many types for a malformed file
            raise ValueError(f"{name!r}: not a readable {suffix} mesh ({type(e).__name__}: {e})") from None
        mesh = _from_trimesh(loaded, suffix, name)
    if len(mesh.faces) == 0:
        raise ValueError(f"{name!r}: the file has no triangles")
    return mesh


def _stored_vertex_normals(mesh) -> np.ndarray | None:
    """The normals a loader read from the file, or None.

    ``Trimesh.vertex_normals`` computes normals when the file had none, so the file's own ones are
    told apart by being in the mesh's cache before that property is first read.
    """
    cache = getattr(mesh, "_cache", None)
    if cache is not None and "vertex_normals" in cache:
        return np.asarray(mesh.vertex_normals, np.float64)
    return None


def _material_of(visual) -> tuple[str | None, dict]:
    """glTF's metallic-roughness material as ``Kd`` / ``map_Kd``; other formats carry none."""
    from trimesh.visual.material import PBRMaterial

    material = getattr(visual, "material", None)
    if not isinstance(material, PBRMaterial):
        return None, {}
    out: dict = {}
    factor = getattr(material, "baseColorFactor", None)
    if factor is not None:
        # trimesh keeps glTF's linear factor as uint8 RGBA (0..255).
        out["Kd"] = np.asarray(factor, np.float64)[:3] / 255.0
    texture = getattr(material, "baseColorTexture", None)
    if texture is not None:
        # glTF base colour textures are sRGB-encoded (glTF 2.0, 3.9.2).
        pixels = np.asarray(texture)
        img = _as_rgb(pixels.astype(np.float64) / 255.0, "baseColorTexture")
        out["map_Kd"] = np.concatenate([srgb_decode(img[..., :3]), img[..., 3:]], axis=2).astype(np.float32)
    return getattr(material, "name", None), out


def _from_trimesh(loaded, suffix: str, name: str) -> MeshData:
    import trimesh

    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            transform, geometry = loaded.graph[node]
            geom = loaded.geometry[geometry]
            if isinstance(geom, trimesh.Trimesh):
                parts.append((np.asarray(transform, np.float64), geom))
    elif isinstance(loaded, trimesh.Trimesh):
        parts = [(np.eye(4), loaded)]
    else:
        raise ValueError(f"{name!r}: holds {type(loaded).__name__}, not a triangle mesh")
    if not parts:
        raise ValueError(f"{name!r}: the file has no triangle meshes")

    vertices, faces, normals, uvs, face_materials = [], [], [], [], []
    materials: dict[str, dict] = {}
    any_normals = any_uvs = False
    offset = 0
    for transform, geom in parts:
        v = np.asarray(geom.vertices, np.float64)
        f = np.asarray(geom.faces, np.int64)
        vn = _stored_vertex_normals(geom) if suffix != ".stl" else None
        uv = getattr(geom.visual, "uv", None) if geom.visual.kind == "texture" else None
        linear = transform[:3, :3]
        v = v @ linear.T + transform[:3, 3]
        tri = v[f]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        if np.linalg.det(linear) < 0:  # a mirroring node flips the winding; keep it counter-clockwise
            f = f[:, ::-1]
            cross = -cross
        if vn is not None:
            any_normals = True
            # Normals transform by the inverse transpose (they are covectors).
            n = vn @ np.linalg.inv(linear)
            length = np.linalg.norm(n, axis=1, keepdims=True)
            normals.append((n / np.where(length > 0, length, 1.0))[f])
        else:
            length = np.linalg.norm(cross, axis=1, keepdims=True)
            unit = np.where(length > 0, cross / np.where(length > 0, length, 1.0), 0.0)
            normals.append(np.broadcast_to(unit[:, None, :], (len(f), 3, 3)))
        if uv is not None and len(uv) == len(v):
            any_uvs = True
            uvs.append(np.asarray(uv, np.float64)[f])
        else:
            uvs.append(np.zeros((len(f), 3, 2)))
        mat_name, mat = _material_of(geom.visual)
        if mat_name is not None or mat:
            key = mat_name or f"material_{len(materials)}"
            materials.setdefault(key, mat)
            face_materials.append(np.full(len(f), list(materials).index(key), np.int32))
        else:
            face_materials.append(np.full(len(f), -1, np.int32))
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
    v = np.concatenate(vertices)
    f = np.concatenate(faces).astype(np.int32)
    if suffix == ".stl":
        v, inverse = np.unique(v, axis=0, return_inverse=True)
        f = inverse.reshape(-1)[f].astype(np.int32)
    fm = np.concatenate(face_materials)
    first = [m for m in fm if m >= 0]
    return MeshData(
        vertices=v,
        faces=f,
        normals=np.concatenate(normals) if any_normals else None,
        uvs=np.concatenate(uvs) if any_uvs else None,
        material=dict(materials[list(materials)[first[0]]]) if first else {},
        materials=materials,
        face_materials=fm if materials else None,
    )
