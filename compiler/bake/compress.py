"""Cache compression (paper 3.4): constant channels inlined, identical channels merged.

The analysis marks what the dynamic part reads; many of those values turn out constant
over the frame (an unconnected input, a texture that covers nothing visible) or equal
to another channel (the same normal read by two lobes).  Both are found exactly (bit
equality), so compression loses nothing: constants become literals in the dynamic
program (``passes.split.rebind_channels``), duplicates read the channel they equal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .. import ir
from ..passes.split import ChannelLayout


@dataclass
class Compression:
    """What compression found for one material's channels."""

    constants: dict[str, Any] = field(default_factory=dict)  # channel -> value
    aliases: dict[str, str] = field(default_factory=dict)  # duplicate -> kept channel
    kept: list[str] = field(default_factory=list)  # channels still stored, in order
    scalars_dynamic: int = 0  # scalars the analysis cached
    scalars_varying: int = 0  # after removing constants
    scalars_unique: int = 0  # after merging duplicates

    def report(self) -> dict[str, int]:
        """The Figure 5 numbers."""
        return {"dynamic": self.scalars_dynamic, "varying": self.scalars_varying,
                "unique": self.scalars_unique}


def compress_channels(values: Mapping[str, np.ndarray], order: list[str] | None = None,
                      sizes: Mapping[str, int] | None = None) -> Compression:
    """Find constant and duplicate channels among ``values`` (name -> (n,) or (n, k))."""
    names = list(order) if order is not None else list(values)
    out = Compression()
    seen: dict[bytes, str] = {}
    for name in names:
        v = np.asarray(values[name])
        if v.ndim == 0:
            v2 = v.reshape(1, 1)
        else:
            v2 = v.reshape(len(v), int(np.prod(v.shape[1:], dtype=np.int64)))
        k = int(sizes[name]) if sizes and name in sizes else v2.shape[1]
        out.scalars_dynamic += k
        if len(v2) == 0 or np.all(v2 == v2[:1]):
            first = v2[0] if len(v2) else np.zeros(v2.shape[1], v2.dtype)
            out.constants[name] = first.tolist() if v2.shape[1] > 1 else first[0].item()
            continue
        out.scalars_varying += k
        sig = v2.dtype.str.encode() + str(v2.shape).encode() + \
            np.ascontiguousarray(v2).tobytes()
        if sig in seen:
            out.aliases[name] = seen[sig]
            continue
        seen[sig] = name
        out.kept.append(name)
        out.scalars_unique += k
    return out


# --------------------------------------------------------------------------- storage

HALF = "float16"
FLOAT = "float32"
#: The largest finite float16 value; a channel reaching beyond it would become Inf.
HALF_MAX = float(np.finfo(np.float16).max)  # 65504
#: The rounding a float16 channel may carry, relative to the channel's largest
#: magnitude.  float16 rounds normal values by at most 2**-11 = 4.9e-4 relative, so only
#: channels living in float16's subnormal range (largest value below ~3e-5) exceed it.
#: Multiplicative channels (colours, weights) pass their relative error on to the image
#: at most one to one, which keeps a half cache within the 2e-3 of the image max that
#: ``tests/stress/test_half_channels.py`` checks.
HALF_REL_TOL = 1e-3
#: Types holding points and directions in world space (``geom.P``, ``geom.I``, normals,
#: tangents, and the vectors the static program computes from them).  The dynamic
#: program differences and dots them inside the BSDF lobes: float16's rounding is 2.4e-4
#: rad on a unit vector and 1 mm at 2-4 m from the origin, and a GGX lobe of roughness
#: 0.03 turns that into 1.1-6.5% (``geom.I`` alone) and 0.7-1.7% (``geom.P`` alone) of
#: the image max, measured on the stress scene (two versions of the hider), against
#: 1.6e-4..4.2e-4 with both kept float32.  They stay float32 unless float16 holds them
#: exactly.
VECTOR_TYPES = frozenset({ir.VEC2, ir.VEC3})
#: Types stored as numbers that must stay exact (ids, flags): float16 holds integers
#: exactly only up to 2048.
EXACT_TYPES = frozenset({ir.INT, ir.BOOL, ir.STRING})


def _rows(channels: np.ndarray, scalars: int) -> np.ndarray:
    """Packed channels as ``(n, scalars)`` float32; also when every channel folded to a
    constant (``scalars == 0``: a material seen by no sample, or one with nothing to
    cache), where ``reshape(-1, 0)`` has no answer."""
    a = np.asarray(channels, dtype=np.float32)
    if a.ndim == 2 and a.shape[1] == scalars:
        return a
    return a.reshape(-1, scalars) if scalars else a.reshape(0, 0)


@dataclass
class ChannelStorage:
    """Per-channel storage type of one material's deep framebuffer, and why.

    ``dtypes`` maps a stored channel to ``"float16"`` or ``"float32"`` (a channel not
    listed is float32); ``why`` says why; ``half_error`` is the measured float16 rounding
    of each channel relative to its largest magnitude (0 where exact)."""

    dtypes: dict[str, str] = field(default_factory=dict)
    why: dict[str, str] = field(default_factory=dict)
    half_error: dict[str, float] = field(default_factory=dict)

    def dtype(self, name: str) -> str:
        """The storage type of channel ``name``."""
        return self.dtypes.get(name, FLOAT)

    def names(self, layout: ChannelLayout, dtype: str) -> list[str]:
        """The channels of ``layout`` stored as ``dtype``, in layout order."""
        return [c.name for c in layout.channels if self.dtype(c.name) == dtype]

    def columns(self, layout: ChannelLayout, dtype: str) -> np.ndarray:
        """The scalar columns of the ``(n, k)`` view stored as ``dtype``, in order."""
        cols = [np.arange(c.offset, c.offset + c.size) for c in layout.channels
                if self.dtype(c.name) == dtype]
        return np.concatenate(cols).astype(np.int64) if cols else np.zeros(0, np.int64)

    def scalars(self, layout: ChannelLayout, dtype: str) -> int:
        """How many scalars per sample are stored as ``dtype``."""
        return int(len(self.columns(layout, dtype)))

    def kind(self, layout: ChannelLayout) -> str:
        """The storage of a whole material in a word: float16, float32 or mixed."""
        kinds = {self.dtype(n) for n in layout.names}
        return kinds.pop() if len(kinds) == 1 else ("mixed" if kinds else FLOAT)

    def nbytes(self, layout: ChannelLayout, n: int) -> int:
        """Bytes ``n`` samples take in the cache with this storage."""
        return n * (2 * self.scalars(layout, HALF) + 4 * self.scalars(layout, FLOAT))

    def split(self, layout: ChannelLayout, channels: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """The ``(n, k)`` float32 view as its (float16 columns, float32 columns)."""
        a = _rows(channels, layout.scalars)
        return (np.ascontiguousarray(a[:, self.columns(layout, HALF)], dtype=np.float16),
                np.ascontiguousarray(a[:, self.columns(layout, FLOAT)], dtype=np.float32))

    def join(self, layout: ChannelLayout, half: np.ndarray, full: np.ndarray,
             n: int) -> np.ndarray:
        """Inverse of :meth:`split`: the float32 ``(n, k)`` view; raises ``ValueError``
        when the parts do not fit the layout."""
        out = np.empty((n, layout.scalars), np.float32)
        for part, dtype in ((half, HALF), (full, FLOAT)):
            cols = self.columns(layout, dtype)
            part = np.asarray(part)
            if part.shape != (n, len(cols)) or part.dtype != np.dtype(dtype):
                raise ValueError(f"{dtype} channels are {part.dtype} {part.shape}, the "
                                 f"layout needs {dtype} {(n, len(cols))}")
            out[:, cols] = part
        return out

    def to_json(self) -> dict[str, Any]:
        """JSON-able form (for the cache manifest)."""
        return {"dtypes": dict(self.dtypes), "why": dict(self.why),
                "half_error": dict(self.half_error)}

    @staticmethod
    def from_json(d: Mapping[str, Any]) -> "ChannelStorage":
        """Inverse of :meth:`to_json`; raises ``ValueError`` on an unknown type."""
        dtypes = {str(k): str(v) for k, v in d["dtypes"].items()}
        bad = sorted({v for v in dtypes.values() if v not in (HALF, FLOAT)})
        if bad:
            raise ValueError(f"unknown channel storage type {bad[0]!r}")
        return ChannelStorage(dtypes, {str(k): str(v) for k, v in d.get("why", {}).items()},
                              {str(k): float(v) for k, v in d.get("half_error", {}).items()})

    @staticmethod
    def uniform(layout: ChannelLayout, dtype: str, why: str) -> "ChannelStorage":
        """Every channel of ``layout`` stored as ``dtype``."""
        return ChannelStorage({c.name: dtype for c in layout.channels},
                              {c.name: why for c in layout.channels})

    def diagnostics(self, material: str) -> list[str]:
        """Warnings for channels that asked-for half storage could not hold (beyond
        float16's range: they would have become Inf)."""
        return [f"material '{material}': cached channel '{name}' {why}"
                for name, why in self.why.items()
                if self.dtype(name) == FLOAT and "beyond float16's range" in why]


def choose_storage(layout: ChannelLayout, packed: np.ndarray, half: bool
                   ) -> ChannelStorage:
    """Decide each channel's storage type from its values ``packed`` (``(n, k)``
    float32, finite, sample-major as ``layout.pack``).

    Without ``half`` every channel is float32.  With it, a channel is float16 unless:

    1. *range*: some value is beyond float16's range (``|v| > HALF_MAX``, it would
       become Inf): float32;
    2. float16 holds every value exactly (face normals on the axes, flags, small ids,
       values on float16's grid): float16, whatever the type;
    3. *exact types* (``EXACT_TYPES``: ints, flags, string ids) not held exactly:
       float32;
    4. *points and directions* (``VECTOR_TYPES``: positions, view vectors, normals,
       tangents): float32, the lobes amplify their rounding (figures at
       ``VECTOR_TYPES``);
    5. *relative precision*: the largest rounding error ``|half(v) - v|`` above
       ``HALF_REL_TOL`` of the channel's largest ``|v|`` (values in float16's subnormal
       range): float32;
    6. otherwise (colours, weights, cosines, roughness): float16.
    """
    a = _rows(packed, layout.scalars)
    if not half:
        return ChannelStorage.uniform(layout, FLOAT, "float32 storage (half channels not "
                                                     "asked for)")
    out = ChannelStorage()
    for c in layout.channels:
        v = a[:, c.offset:c.offset + c.size]
        with np.errstate(over="ignore"):
            back = v.astype(np.float16).astype(np.float32)
        scale = float(np.abs(v).max()) if v.size else 0.0
        err = float(np.abs(back - v).max()) if v.size else 0.0
        rel = err / scale if scale > 0 else 0.0
        if scale > HALF_MAX or not np.all(np.isfinite(back)):
            dtype, why = FLOAT, (f"reaches {scale:.3g}, beyond float16's range "
                                 f"({HALF_MAX:g}): stored as float32")
            out.dtypes[c.name], out.why[c.name] = dtype, why
            continue  # no rounding error to record: float16 would hold Inf
        elif err == 0.0:
            dtype, why = HALF, "exact in float16: stored as float16"
        elif c.type in EXACT_TYPES:
            dtype, why = FLOAT, (f"{c.type} values not exact in float16 (integers are "
                                 f"exact only up to 2048): stored as float32")
        elif c.type in VECTOR_TYPES:
            dtype, why = FLOAT, (f"a {c.type} point or direction: glossy lobes amplify "
                                 f"float16's rounding ({rel:.2g} of its largest value "
                                 f"here), stored as float32")
        elif rel > HALF_REL_TOL:
            dtype, why = FLOAT, (f"float16 rounding {rel:.2g} of its largest value "
                                 f"{scale:.3g} exceeds the tolerance {HALF_REL_TOL:g} "
                                 f"(float16's subnormal range): stored as float32")
        else:
            dtype, why = HALF, (f"float16 rounding {rel:.2g} of its largest value "
                                f"(tolerance {HALF_REL_TOL:g}): stored as float16")
        out.dtypes[c.name], out.why[c.name], out.half_error[c.name] = dtype, why, rel
    return out


def apply_storage(layout: ChannelLayout, packed: np.ndarray,
                  storage: ChannelStorage) -> np.ndarray:
    """The float32 ``(n, k)`` view of ``packed`` as stored: float16 channels rounded
    through float16, so the bake in memory equals the cache loaded back bit for bit."""
    half, full = storage.split(layout, packed)
    return storage.join(layout, half, full, len(half))
