"""Runs a GLSL kernel through moderngl: tests and the CPU-side reference.

:class:`GlslRunner` compiles a :class:`~.glsl_kernel.GlslKernel` and runs it on a
channel array, with buffers that live for one run; the runtime builds its own pipeline
on top of the same kernels and shares :func:`set_uniform`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from .. import ir
from ..ir import STRING
from .glsl import GlslError
from .glsl_kernel import GlslKernel, visibility_rows
from .numpy_backend import LightInstance


def set_uniform(prog: Any, name: str, value: Any) -> None:
    """Set uniform ``name`` of a moderngl program if the program has it (the GLSL
    compiler drops unused ones).  One dictionary look-up: ``name in prog`` walks every
    member, which at a dozen uniforms a dispatch was a tenth of a small edit's time."""
    member = prog.get(name, None)
    if member is not None:
        member.value = value


@dataclass
class GlslRunner:
    """Compiles a :class:`GlslKernel` with moderngl and runs it; call :meth:`release`.

    ``ctx`` is a moderngl context (OpenGL 4.3).  Buffers live for one :meth:`run` and are
    released before it returns; the program lives until :meth:`release`.
    """

    ctx: Any
    kernel: GlslKernel
    _program: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self._program = self.ctx.compute_shader(self.kernel.source)

    def __enter__(self) -> "GlslRunner":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()

    def release(self) -> None:
        """Release the GL program."""
        if self._program is not None:
            self._program.release()
            self._program = None

    def _set(self, name: str, value: Any) -> None:
        set_uniform(self._program, name, value)

    def run(self, channels: np.ndarray, n: int, lights: Sequence[LightInstance],
            params: Mapping[str, Any] | None = None,
            visibility: Sequence[np.ndarray | None] | None = None,
            include_emission: bool = True,
            light_range: tuple[int, int] | None = None,
            normals: np.ndarray | None = None) -> np.ndarray:
        """RGB ``(n, 3)`` for packed ``channels`` (the kernel's storage order).

        ``light_range = (first, count)`` shades only those lights (a light cache sums
        the others once); emission is added when ``include_emission``; ``normals``
        ``(n, 3)``: the rows' light normals (a kernel whose lights read them).
        """
        if self.kernel.normals and normals is None:
            raise GlslError("this kernel's lights sample about the shading normal: "
                            "pass normals")
        first, count = light_range if light_range is not None else (0, len(lights))
        params = params or {}
        for u in self.kernel.surface.uniforms:
            v = params.get(u.param, u.default)
            if u.type == STRING and isinstance(v, str):
                v = ir.string_id(v)
            self._set(u.glsl, tuple(float(x) for x in v) if ir.is_vector(u.type) else v)
        self._set("u_n", n)
        self._set("u_first_row", 0)
        self._set("u_out_offset", 0)
        self._set("u_light_first", first)
        self._set("u_light_count", count)
        self._set("u_vis_first", sum(li.samples for li in lights[:first]))
        self._set("u_vis_stride", n)
        self._set("u_vis_row_size", 0)
        self._set("u_emission", 1 if include_emission else 0)
        self._set("u_use_base", 0)
        self._set("u_scale", 1.0)
        data = [np.ascontiguousarray(channels, np.float32).reshape(-1),
                self.kernel.pack_lights(lights), np.zeros(3 * n, np.float32)]
        if self.kernel.shadows:
            data.append(visibility_rows(lights, visibility, n).reshape(-1))
        buffers = [self.ctx.buffer(d.tobytes() if d.size else b"\0" * 4) for d in data]
        if self.kernel.normals:
            buffers.append(self.ctx.buffer(np.ascontiguousarray(normals, np.float32)
                                           .tobytes() or b"\0" * 12))
        dummy = self.ctx.buffer(b"\0" * 12)
        buffers.append(dummy)
        try:
            for k, b in enumerate(buffers[:len(data)]):
                b.bind_to_storage_buffer(k)
            if self.kernel.normals:
                buffers[len(data)].bind_to_storage_buffer(6)
            dummy.bind_to_storage_buffer(4)
            groups = (n + self.kernel.local_size - 1) // self.kernel.local_size
            self._program.run(group_x=max(groups, 1))
            out = np.frombuffer(buffers[2].read(), np.float32).reshape(n, 3).copy()
        finally:
            for b in buffers:
                b.release()
        return out
