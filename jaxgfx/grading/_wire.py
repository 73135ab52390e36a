"""The safe message format from a grading worker (untrusted student code) back to the grader.

The worker runs student code, so nothing it sends may be unpickled: a crafted pickle would run
code in the grader, which holds the references. A message is a JSON header followed by raw
``.npy`` blobs, decoded with ``allow_pickle=False``. Leaves allowed in a tree: ``None``, bool,
int, float, str, lists, tuples, dicts with string keys, sets of strings and numeric/bool arrays.
"""

from __future__ import annotations

import io
import json
import math
import struct
from typing import Any

import numpy as np

__all__ = ["encode", "decode", "to_wire_tree", "WireError", "MAX_MESSAGE"]

MAX_MESSAGE = 64 * 1024 * 1024  # a reply larger than this is refused (and reported) by the grader


class WireError(ValueError):
    """A value that cannot be sent back (unsupported type, object array, too large)."""


def _describe(x: Any) -> str:
    return f"{type(x).__module__}.{type(x).__qualname__}"


def to_wire_tree(x: Any, blobs: list[np.ndarray], depth: int = 0) -> Any:
    """Replace arrays in ``x`` by ``{"__nd__": i}`` references into ``blobs`` (worker side)."""
    if depth > 32:
        raise WireError("the returned value is nested more than 32 levels deep")
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, (int, np.integer)) and not isinstance(x, np.bool_):
        return {"__int__": str(int(x))}
    if isinstance(x, float):
        return {"__float__": repr(x)} if not math.isfinite(x) else x
    if isinstance(x, (list, tuple)):
        items = [to_wire_tree(v, blobs, depth + 1) for v in x]
        return {"__tuple__": items} if isinstance(x, tuple) else items
    if isinstance(x, (set, frozenset)):
        if not all(isinstance(v, str) for v in x):
            raise WireError("sets may only hold strings (answers such as {'A', 'C'})")
        return {"__set__": sorted(x)}
    if isinstance(x, dict):
        if not all(isinstance(k, str) for k in x):
            raise WireError("dict keys must be strings")
        return {"__dict__": {k: to_wire_tree(v, blobs, depth + 1) for k, v in x.items()}}
    # numpy / JAX arrays and scalars (anything with __array__), never objects.
    if hasattr(x, "__array__") or isinstance(x, np.generic):
        try:
            a = np.asarray(x)
        except Exception as e:  # noqa: BLE001 - e.g. a tracer that escaped
            raise WireError(f"could not convert the returned {_describe(x)} to an array: {e}") from None
        if a.dtype == object or a.dtype.kind not in "biufc":
            raise WireError(f"arrays must be numeric or boolean, got dtype {a.dtype}")
        blobs.append(a)
        return {"__nd__": len(blobs) - 1}
    raise WireError(f"cannot return a value of type {_describe(x)}; return arrays, numbers, "
                    "strings, tuples, dicts or sets of strings")


def _from_wire_tree(x: Any, arrays: list[np.ndarray]) -> Any:
    if isinstance(x, list):
        return [_from_wire_tree(v, arrays) for v in x]
    if isinstance(x, dict):
        if "__nd__" in x:
            return arrays[int(x["__nd__"])]
        if "__int__" in x:
            return int(x["__int__"])
        if "__float__" in x:
            return float(x["__float__"])
        if "__tuple__" in x:
            return tuple(_from_wire_tree(v, arrays) for v in x["__tuple__"])
        if "__set__" in x:
            return frozenset(str(v) for v in x["__set__"])
        if "__dict__" in x:
            return {str(k): _from_wire_tree(v, arrays) for k, v in x["__dict__"].items()}
        raise WireError("malformed message")
    return x


def encode(header: dict, blobs: list[np.ndarray] = ()) -> bytes:
    """``header`` (JSON-able, arrays already replaced) plus the arrays it refers to."""
    parts = []
    for a in blobs:
        buf = io.BytesIO()
        np.save(buf, np.array(a, order="C", copy=True), allow_pickle=False)  # keeps 0-d arrays 0-d
        parts.append(buf.getvalue())
    head = json.dumps(header, allow_nan=True).encode()
    out = struct.pack("<II", len(head), len(parts)) + head
    for p in parts:
        out += struct.pack("<Q", len(p)) + p
    if len(out) > MAX_MESSAGE:
        raise WireError(f"the reply is {len(out)} bytes, more than the {MAX_MESSAGE} allowed")
    return out


def decode(data: bytes) -> tuple[dict, list[np.ndarray]]:
    """Inverse of :func:`encode` (grader side; never unpickles)."""
    try:
        n_head, n_blobs = struct.unpack_from("<II", data, 0)
        pos = 8
        header = json.loads(data[pos:pos + n_head].decode())
        pos += n_head
        arrays = []
        for _ in range(n_blobs):
            (n,) = struct.unpack_from("<Q", data, pos)
            pos += 8
            arrays.append(np.load(io.BytesIO(data[pos:pos + n]), allow_pickle=False))
            pos += n
    except Exception as e:  # noqa: BLE001 - any malformed reply is the worker's fault
        raise WireError(f"malformed reply from the worker: {type(e).__name__}: {e}") from None
    if not isinstance(header, dict):
        raise WireError("malformed reply from the worker: header is not an object")
    return header, arrays


def tree_from_wire(tree: Any, arrays: list[np.ndarray]) -> Any:
    """Rebuild a value sent with :func:`to_wire_tree`."""
    return _from_wire_tree(tree, arrays)
