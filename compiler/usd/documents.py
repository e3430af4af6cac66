"""The ``lightspeed:<kind>`` documents: an object's plain form as JSON plus its arrays as
typed USD attributes, written by :mod:`.write` and read back exactly by :mod:`.read`."""

from __future__ import annotations

import base64
import dataclasses
import json
import math
from typing import Any

import numpy as np
from pxr import Sdf, Tf, Usd, Vt

from ..scene import _ARRAY_TAG, _BYTES_TAG, _TUPLE_TAG, SnapshotError, _from_plain
from .common import NS

_VT_ARRAYS = {
    np.dtype(np.float32): (Sdf.ValueTypeNames.FloatArray, Vt.FloatArray),
    np.dtype(np.float64): (Sdf.ValueTypeNames.DoubleArray, Vt.DoubleArray),
    np.dtype(np.float16): (Sdf.ValueTypeNames.HalfArray, Vt.HalfArray),
    np.dtype(np.int32): (Sdf.ValueTypeNames.IntArray, Vt.IntArray),
    np.dtype(np.int64): (Sdf.ValueTypeNames.Int64Array, Vt.Int64Array),
    np.dtype(np.uint32): (Sdf.ValueTypeNames.UIntArray, Vt.UIntArray),
    np.dtype(np.uint64): (Sdf.ValueTypeNames.UInt64Array, Vt.UInt64Array),
    np.dtype(np.uint8): (Sdf.ValueTypeNames.UCharArray, Vt.UCharArray),
    np.dtype(np.bool_): (Sdf.ValueTypeNames.BoolArray, Vt.BoolArray),
}


def custom_attr(prim: Usd.Prim, name: str, type_name: Sdf.ValueTypeName, value: Any) -> None:
    """Create custom attribute ``name`` of ``type_name`` on ``prim`` and set ``value``."""
    prim.CreateAttribute(name, type_name, True).Set(value)


class _Sink:
    """Collects the arrays of one object and writes them as attributes of one prim.

    ``heavy`` maps ``id(array)`` to a geometry attribute already written on the prim
    that holds exactly that array (same dtype), so geometry is stored once.
    """

    def __init__(self, prim: Usd.Prim, kind: str,
                 heavy: dict[int, tuple[str, np.ndarray]] | None = None) -> None:
        self.prim = prim
        self.prefix = f"{NS}:{kind}:"
        self.heavy = heavy or {}
        self.specs: dict[str, dict[str, Any]] = {}
        self.used: set[str] = set()

    def _attr_name(self, parts: tuple[str, ...]) -> str:
        base = self.prefix + (Tf.MakeValidIdentifier("_".join(parts)) if parts else "value")
        name, i = base, 1
        while name in self.used:
            name, i = f"{base}_{i}", i + 1
        self.used.add(name)
        return name

    def add(self, a: np.ndarray, parts: tuple[str, ...]) -> str:
        key = f"a{len(self.specs)}"
        known = self.heavy.get(id(a))
        if known is not None and known[1] is a:
            name, enc = known[0], "vt"
        else:
            name = self._attr_name(parts)
            enc = _write_array(self.prim, name, a)
        self.specs[key] = {"attr": name, "enc": enc, "dtype": a.dtype.str,
                           "shape": list(a.shape)}
        return key

    def add_bytes(self, b: bytes, parts: tuple[str, ...]) -> str:
        key = f"a{len(self.specs)}"
        name = self._attr_name(parts)
        custom_attr(self.prim, name, Sdf.ValueTypeNames.String,
                    base64.b64encode(b).decode("ascii"))
        self.specs[key] = {"attr": name, "enc": "b64", "dtype": "|u1", "shape": [len(b)]}
        return key


def _write_array(prim: Usd.Prim, name: str, a: np.ndarray) -> str:
    """Store an array in a typed attribute (flattened), or as base64 when USD has no type."""
    if a.dtype.hasobject:
        raise TypeError(f"<{prim.GetPath()}> {name}: object arrays cannot be stored")
    vt = _VT_ARRAYS.get(a.dtype) if a.dtype.isnative else None
    if vt is not None and not has_negative_zero(a):
        custom_attr(prim, name, vt[0], vt[1].FromNumpy(np.ascontiguousarray(a).reshape(-1)))
        return "vt"
    raw = np.ascontiguousarray(a).tobytes()
    custom_attr(prim, name, Sdf.ValueTypeNames.String, base64.b64encode(raw).decode("ascii"))
    return "b64"


def has_negative_zero(a: np.ndarray) -> bool:
    """Whether a float array holds -0.0 (which a typed usdc attribute would lose)."""
    # usdc stores whole-number float arrays as integers, which loses the sign of -0.0.
    return a.dtype.kind == "f" and bool(np.any(np.signbit(a) & (a == 0)))


def _plain(obj: Any, sink: _Sink, parts: tuple[str, ...]) -> Any:
    """``scene._to_plain`` with arrays sent to ``sink`` (named after their field path)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name), sink, parts + (f.name,))
                for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray):
        return {_ARRAY_TAG: sink.add(obj, parts)}
    if isinstance(obj, (bytes, bytearray, memoryview)):
        return {_BYTES_TAG: sink.add_bytes(bytes(obj), parts)}
    if isinstance(obj, dict):
        return {str(k): _plain(v, sink, parts + (str(k),)) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return {_TUPLE_TAG: [_plain(v, sink, parts + (str(i),)) for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return [_plain(v, sink, parts + (str(i),)) for i, v in enumerate(obj)]
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return {"__float__": repr(obj)}
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"{'.'.join(parts)}: cannot store a {type(obj).__name__} in USD")


def store(prim: Usd.Prim, kind: str, tree_of: Any,
           heavy: dict[int, tuple[str, np.ndarray]] | None = None,
           extra: dict[str, Any] | None = None) -> None:
    """Write ``lightspeed:<kind>``: the plain form of an object (or of a dict of fields)."""
    sink = _Sink(prim, kind, heavy)
    if isinstance(tree_of, dict):
        data = {k: _plain(v, sink, (k,)) for k, v in tree_of.items()}
    else:
        data = _plain(tree_of, sink, ())
    doc = {"data": data, "arrays": sink.specs, **(extra or {})}
    custom_attr(prim, f"{NS}:{kind}", Sdf.ValueTypeNames.String,
            json.dumps(doc, separators=(",", ":"), allow_nan=True))


def load_doc(prim: Usd.Prim, kind: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read ``lightspeed:<kind>`` and the arrays it refers to."""
    where = f"USD prim <{prim.GetPath()}>"
    attr = prim.GetAttribute(f"{NS}:{kind}") if prim else None
    if not attr or not attr.HasAuthoredValue():
        raise SnapshotError(f"{where}: missing {NS}:{kind}")
    try:
        doc = json.loads(attr.Get())
    except (TypeError, ValueError) as exc:
        raise SnapshotError(f"{where}: {NS}:{kind} is not valid JSON ({exc})") from exc
    arrays: dict[str, np.ndarray] = {}
    for key, sp in doc.get("arrays", {}).items():
        a = prim.GetAttribute(sp["attr"])
        value = a.Get() if a else None
        if value is None:
            raise SnapshotError(f"{where}: attribute {sp['attr']} is missing")
        dtype = np.dtype(sp["dtype"])
        if sp["enc"] == "b64":
            arr = np.frombuffer(base64.b64decode(value), dtype=dtype).copy()
        else:
            arr = np.array(value)
        try:
            arr = arr.reshape(sp["shape"])
        except ValueError as exc:
            raise SnapshotError(f"{where}: {sp['attr']} has {arr.size} values, expected "
                                f"shape {tuple(sp['shape'])}") from exc
        if arr.dtype != dtype:
            arr = arr.astype(dtype)
        arrays[key] = arr
    return doc, arrays


def load(prim: Usd.Prim, kind: str, cls: type) -> Any:
    """The ``cls`` instance stored in ``lightspeed:<kind>`` on ``prim``."""
    doc, arrays = load_doc(prim, kind)
    return _from_plain(cls, doc["data"], arrays)
