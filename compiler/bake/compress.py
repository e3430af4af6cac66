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
