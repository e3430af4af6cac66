"""Geometry inputs at shading samples, computed only for the names a program reads.

A shading sample is a point on a triangle of an instance, given by the barycentric
weights ``(b1, b2)`` of corners 1 and 2.  Inputs are interpolated from the mesh's
per-corner data and transformed to world space with the instance's transform at the
frame (shading happens at the shutter centre, as the snapshot's ``matrix_world``).

Names (the IR's ``geom`` inputs): ``P``, ``N`` (interpolated split normal), ``Ng``,
``I`` (unit vector from the point toward the camera), ``backfacing``, ``uv:<map>``,
``tangent:<map>`` (world, unit), ``tangent_sign:<map>``, ``generated``, ``object``
(object-space position), ``color_attr:<name>``, ``attr:<name>``, ``object_location``,
``object_color``, ``object_random``, ``object_pass_index``, ``object_index``.
"""

from __future__ import annotations

import numpy as np

from ..scene import SceneSnapshot


class GeometryError(ValueError):
    """An input was asked for that the mesh does not have; names object and input."""


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)


def geometry_inputs(scene: SceneSnapshot, instances: tuple[str, ...],
                    sample_instance: np.ndarray, sample_triangle: np.ndarray,
                    sample_bary: np.ndarray, names: set[str] | list[str]) -> dict[str, np.ndarray]:
    """Evaluate the named geometry inputs at every shading sample (see module docstring)."""
    n = len(sample_triangle)
    names = set(names)
    out: dict[str, np.ndarray] = {}
    if not names:
        return out
    b = np.asarray(sample_bary, dtype=np.float64)
    w = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], axis=1)  # (n, 3)
    by_name = {i.name: i for i in scene.instances}
    cam_pos = scene.camera.matrix_world[:3, 3]
    ortho = scene.camera.type == "ORTHO"
    cam_axis = scene.camera.matrix_world[:3, 2]
    alloc = {}

    def slot(name: str, k: int, dtype=np.float32) -> np.ndarray:
        if name not in alloc:
            alloc[name] = np.zeros((n, k) if k > 1 else n, dtype=dtype)
        return alloc[name]

    for idx in np.unique(sample_instance):
        sel = np.nonzero(sample_instance == idx)[0]
        inst = by_name[instances[idx]]
        mesh = scene.meshes[inst.mesh]
        tri = sample_triangle[sel]
        ws = w[sel]
        m = np.asarray(inst.matrix_world, dtype=np.float64)
        nm = np.linalg.inv(m[:3, :3]).T
        corners = mesh.positions[mesh.triangles[tri]].astype(np.float64)  # (k, 3, 3)
        p_obj = np.einsum("kc,kcd->kd", ws, corners)
        p_world = p_obj @ m[:3, :3].T + m[:3, 3]
        ng = _normalize(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
                        @ nm.T)
        if np.linalg.det(m[:3, :3]) < 0:
            ng = -ng  # mirrored instances keep outward geometric normals
        view = _normalize(np.broadcast_to(cam_axis, p_world.shape).copy()) if ortho \
            else _normalize(cam_pos - p_world)
        for name in names:
            if name == "P":
                slot(name, 3)[sel] = p_world
            elif name == "object":
                slot(name, 3)[sel] = p_obj
            elif name == "Ng":
                slot(name, 3)[sel] = ng
            elif name == "N":
                cn = mesh.corner_normals[tri].astype(np.float64)
                slot(name, 3)[sel] = _normalize(np.einsum("kc,kcd->kd", ws, cn) @ nm.T)
            elif name == "I":
                slot(name, 3)[sel] = view
            elif name == "backfacing":
                slot(name, 1)[sel] = (np.sum(ng * view, axis=1) < 0).astype(np.float32)
            elif name == "generated":
                src = mesh.orco if mesh.orco is not None else mesh.positions
                orco = np.einsum("kc,kcd->kd", ws, src[mesh.triangles[tri]].astype(np.float64))
                loc = np.asarray(mesh.texspace_location, dtype=np.float64)
                size = np.where(np.asarray(mesh.texspace_size) == 0, 1e-12,
                                np.asarray(mesh.texspace_size, dtype=np.float64))
                slot(name, 3)[sel] = ((orco - loc) / size + 1.0) * 0.5
            elif name.startswith(("uv:", "tangent:", "tangent_sign:")):
                kind, _, uvname = name.partition(":")
                uvname = uvname or mesh.render_uv or mesh.active_uv
                if kind == "uv":
                    data = mesh.uv_maps.get(uvname)
                    if data is None:
                        # Cycles reads zeros for a missing UV map.
                        slot(name, 2)
                        continue
                    slot(name, 2)[sel] = np.einsum("kc,kcd->kd", ws, data[tri].astype(np.float64))
                else:
                    tg = mesh.tangents.get(uvname)
                    if tg is None:
                        raise GeometryError(
                            f"object '{inst.object_name}': no tangents for UV map '{uvname}' "
                            f"(needed by a normal map or anisotropic shader)")
                    if kind == "tangent":
                        t = np.einsum("kc,kcd->kd", ws, tg[tri, :, :3].astype(np.float64))
                        slot(name, 3)[sel] = _normalize(t @ m[:3, :3].T)
                    else:
                        slot(name, 1)[sel] = np.sign(tg[tri, 0, 3])
            elif name.startswith(("color_attr:", "attr:")):
                kind, _, aname = name.partition(":")
                table = mesh.color_attributes if kind == "color_attr" else mesh.attributes
                if not aname:
                    aname = mesh.active_color
                at = table.get(aname) or mesh.attributes.get(aname) \
                    or mesh.color_attributes.get(aname)
                k = 4 if kind == "color_attr" else (at.data.shape[2] if at is not None else 1)
                if at is None:
                    slot(name, k)  # Cycles reads zeros for a missing attribute
                    continue
                v = np.einsum("kc,kcd->kd", ws, at.data[tri].astype(np.float64))
                slot(name, at.data.shape[2])[sel] = v if at.data.shape[2] > 1 else v[:, 0]
            elif name == "object_location":
                slot(name, 3)[sel] = m[:3, 3]
            elif name == "object_color":
                slot(name, 4)[sel] = np.asarray(inst.color)
            elif name == "object_random":
                slot(name, 1)[sel] = inst.random
            elif name == "object_pass_index":
                slot(name, 1)[sel] = inst.pass_index
            elif name == "object_index":
                slot(name, 1)[sel] = inst.object_id
            else:
                raise GeometryError(f"unknown geometry input '{name}'")
    out.update(alloc)
    return out
