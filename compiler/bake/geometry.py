"""Geometry inputs at shading samples, computed only for the names a program reads.

A shading sample is a point on a triangle of an instance, given by the barycentric
weights ``(b1, b2)`` of corners 1 and 2.  Inputs are interpolated from the mesh's
per-corner data and transformed to world space with the instance's transform at the
frame (shading happens at the shutter centre, as the snapshot's ``matrix_world``).

Names and types are the IR's ``geom`` inputs (``ir.GEOM_TYPES`` / ``ir.GEOM_PREFIXES``):
``P``, ``N`` (interpolated split normal), ``Ng``, ``I`` (unit vector toward the
camera), ``generated``, ``object``, ``camera`` (Cycles' camera space: +Z forward),
``window`` (normalised screen position), ``parametric``, ``tangent`` (radial around the
object's Z), ``backfacing``, ``pointiness`` and ``random_per_island`` (not computed:
zeros), ``object_info:*``, ``uv:<map>`` (vec3, z = 0), ``tangent:<map>`` (world unit),
``tangent_sign:<map>``, ``color_attr:<name>`` and ``attr:<name>`` (vec4).  An empty map
or attribute name means the mesh's render UV map / render colour attribute.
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
                    sample_bary: np.ndarray, names: set[str] | list[str],
                    float64: bool = False) -> dict[str, np.ndarray]:
    """Evaluate the named geometry inputs at every shading sample (see module docstring).
    ``float64``: ``P`` in float64 (world positions far from the origin keep their
    precision; the shading programs read float32)."""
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

    view_m = np.linalg.inv(scene.camera.matrix_world)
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
        # Cycles flips N and Ng of a backfacing hit toward the viewer (sd->N, sd->Ng).
        facing = np.where(np.sum(ng * view, axis=1) < 0, -1.0, 1.0)[:, None]
        for name in names:
            kind, _, arg = name.partition(":")
            if name == "P":
                slot(name, 3, np.float64 if float64 else np.float32)[sel] = p_world
            elif name == "object":
                slot(name, 3)[sel] = p_obj
            elif name == "Ng":
                slot(name, 3)[sel] = ng * facing
            elif name == "N":
                cn = mesh.corner_normals[tri].astype(np.float64)
                slot(name, 3)[sel] = _normalize(np.einsum("kc,kcd->kd", ws, cn) @ nm.T) \
                    * facing
            elif name == "I":
                slot(name, 3)[sel] = view
            elif name == "backfacing":
                slot(name, 1)[sel] = (np.sum(ng * view, axis=1) < 0).astype(np.float32)
            elif name in ("pointiness", "random_per_island"):
                slot(name, 1)  # not computed: Cycles-only mesh analysis
            elif name == "parametric":
                slot(name, 3)[sel] = np.stack([ws[:, 0], ws[:, 1], np.zeros(len(sel))], 1)
            elif name == "camera":
                pc = p_world @ view_m[:3, :3].T + view_m[:3, 3]
                slot(name, 3)[sel] = pc * np.array([1.0, 1.0, -1.0])
            elif name == "window":
                slot(name, 3)[sel] = _window(scene, p_world)
            elif name in ("generated", "tangent"):
                src = mesh.orco if mesh.orco is not None else mesh.positions
                orco = np.einsum("kc,kcd->kd", ws, src[mesh.triangles[tri]].astype(np.float64))
                loc = np.asarray(mesh.texspace_location, dtype=np.float64)
                size = np.asarray(mesh.texspace_size, dtype=np.float64)
                size = np.where(size == 0, 1e-12, size)
                gen = ((orco - loc) / size + 1.0) * 0.5
                if name == "generated":
                    slot(name, 3)[sel] = gen
                else:
                    # Radial tangent around the object's Z, as Cycles' default tangent.
                    c = gen - 0.5
                    t = np.stack([-c[:, 1], c[:, 0], np.zeros(len(sel))], 1) @ m[:3, :3].T
                    slot(name, 3)[sel] = _normalize(t)
            elif kind in ("uv", "tangent", "tangent_sign"):
                uvname = arg or mesh.render_uv or mesh.active_uv
                if kind == "uv":
                    data = mesh.uv_maps.get(uvname)
                    if data is None:
                        slot(name, 3)  # Cycles reads zeros for a missing UV map
                        continue
                    uv = np.einsum("kc,kcd->kd", ws, data[tri].astype(np.float64))
                    slot(name, 3)[sel] = np.c_[uv, np.zeros(len(sel))]
                    continue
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
            elif kind in ("color_attr", "attr"):
                aname = arg or mesh.render_color or mesh.active_color
                at = mesh.color_attributes.get(aname) or mesh.attributes.get(aname)
                out4 = slot(name, 4)
                if at is None:
                    continue  # Cycles reads zeros for a missing attribute
                v = np.einsum("kc,kcd->kd", ws, at.data[tri].astype(np.float64))
                k = min(v.shape[1], 4)
                if k == 1:
                    out4[sel, :3] = v[:, :1]  # a float attribute reads as grey
                else:
                    out4[sel, :k] = v[:, :k]
                if v.shape[1] < 4:
                    out4[sel, 3] = 1.0
            elif name == "object_info:location":
                slot(name, 3)[sel] = m[:3, 3]
            elif name == "object_info:color":
                slot(name, 3)[sel] = np.asarray(inst.color[:3])
            elif name == "object_info:alpha":
                slot(name, 1)[sel] = inst.color[3]
            elif name == "object_info:random":
                slot(name, 1)[sel] = inst.random
            elif name in ("object_info:pass_index", "object_info:object_index"):
                # Cycles' Object Index output is the object's pass index.
                slot(name, 1)[sel] = inst.pass_index
            elif name == "object_info:material_index":
                mi = mesh.material_index[tri]
                pidx = [scene.materials[mn].pass_index if mn in scene.materials else 0
                        for mn in inst.materials] or [0]
                slot(name, 1)[sel] = np.asarray(pidx)[np.clip(mi, 0, len(pidx) - 1)]
            else:
                raise GeometryError(f"unknown geometry input '{name}'")
    out.update(alloc)
    return out


def _window(scene: SceneSnapshot, p_world: np.ndarray) -> np.ndarray:
    """Normalised screen coordinates ([0, 1], y up, z = 0) of world points."""
    from .camera import projection_matrix

    proj = projection_matrix(scene.camera, scene.render)
    view = np.linalg.inv(scene.camera.matrix_world)
    hom = np.c_[p_world, np.ones(len(p_world))] @ (proj @ view).T
    ndc = hom[:, :2] / np.where(np.abs(hom[:, 3:4]) > 1e-30, hom[:, 3:4], 1e-30)
    return np.c_[(ndc + 1.0) * 0.5, np.zeros(len(p_world))]
