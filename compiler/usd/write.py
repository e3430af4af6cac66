"""The USD writer: a :class:`~lightspeed.compiler.scene.SceneSnapshot` as a stage that other
tools read from the standard schemas and :func:`.read.read_usd` reads back exactly (the
layout is in the package docstring, :mod:`lightspeed.compiler.usd`)."""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from typing import Any

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, Vt

from ..scene import (Camera, Instance, Light, LinkSet, Material, Mesh, Node, NodeTree,
                     SceneSnapshot, World)
from .common import (EXTENSIONS, MM_PER_TENTH_METRE, NS, ROOT, SUN_ANGLE_SCALE,
                     SUN_INTENSITY_SCALE, USD_FORMAT_VERSION, as_float, as_rgb, to_gf)
from .documents import custom_attr, has_negative_zero, store

__all__ = ["write_usd"]

# SceneSnapshot fields that live on prims of their own; every other field (including
# ones added later) goes into the root's lightspeed:scene document.
_PRIM_FIELDS = ("camera", "meshes", "instances", "materials", "images", "lights", "world")


def write_usd(snapshot: SceneSnapshot, path: str) -> None:
    """Write ``snapshot`` to a USD file (``.usd``/``.usdc`` binary, ``.usda`` text).

    The file is complete on its own (packed images included) and is written atomically:
    to a temporary file in the same directory, then renamed over ``path``.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in EXTENSIONS:
        raise ValueError(f"{path}: USD file names end in {', '.join(EXTENSIONS)}")
    stage = Usd.Stage.CreateInMemory()
    _Writer(snapshot, stage).write()
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".lsusd-", suffix=ext, dir=d)
    os.close(fd)
    try:
        if not stage.GetRootLayer().Export(tmp):
            raise OSError(f"{path}: USD export failed")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


# =========================================================================== names


class _Names:
    """Unique, valid prim names within one parent."""

    def __init__(self, reserved: tuple[str, ...] = ()) -> None:
        self.used = set(reserved)

    def take(self, name: str) -> str:
        base = Tf.MakeValidIdentifier(name) if name else "_"
        n, i = base, 1
        while n in self.used:
            n, i = f"{base}_{i}", i + 1
        self.used.add(n)
        return n


# =========================================================================== writer


def _follow_reroutes(tree: NodeTree, node: str, socket: str) -> tuple[Node | None, str]:
    """The node and output feeding an input, through reroutes; (None, "") when unlinked."""
    seen = set()
    while True:
        links = [ln for ln in tree.links_to(node, socket) if not ln.muted and ln.valid]
        if not links:
            return None, ""
        ln = links[0]
        try:
            src = tree.node(ln.from_node)
        except KeyError:
            return None, ""
        if src.type != "NodeReroute" or src.name in seen:
            return src, ln.from_socket
        seen.add(src.name)
        node, socket = src.name, "Input"


def _surface_node(tree: NodeTree) -> Node | None:
    """The shader node connected to the active material output's Surface."""
    outs = [n for n in tree.nodes if n.type == "ShaderNodeOutputMaterial" and not n.mute]
    outs.sort(key=lambda n: (not n.settings.get("is_active_output", False),
                             n.settings.get("target", "ALL") not in ("ALL", "CYCLES")))
    for out in outs:
        node, _ = _follow_reroutes(tree, out.name, "Surface")
        if node is not None:
            return node
    return None


def _socket_default(node: Node, key: str, fallback: Any) -> Any:
    try:
        v = node.input(key).default
    except KeyError:
        return fallback
    return fallback if v is None else v


class _Writer:
    """Builds the stage for one snapshot (see the package docstring for the layout)."""

    def __init__(self, snap: SceneSnapshot, stage: Usd.Stage) -> None:
        self.s = snap
        self.stage = stage
        self.frame = float(snap.render.frame)
        self.mesh_paths: dict[str, str] = {}
        self.material_paths: dict[str, str] = {}
        self.uv_names: dict[str, dict[str, str]] = {}  # mesh key -> uv name -> primvar
        self.instance_paths: list[tuple[str, str]] = []  # (prim path, object name)

    def write(self) -> None:
        s, stage = self.s, self.stage
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(float(s.render.fps))
        stage.SetFramesPerSecond(float(s.render.fps))
        stage.SetStartTimeCode(self.frame)
        stage.SetEndTimeCode(self.frame)
        stage.GetRootLayer().documentation = "Lightspeed for Blender scene snapshot"
        root = UsdGeom.Xform.Define(stage, ROOT).GetPrim()
        stage.SetDefaultPrim(root)

        index: dict[str, Any] = {"meshes": [], "materials": [], "images": [],
                                 "instances": [], "lights": [], "camera": None, "world": None}
        if s.meshes:
            stage.CreateClassPrim(f"{ROOT}/Meshes").SetTypeName("Scope")
            names = _Names()
            for key, mesh in s.meshes.items():
                p = f"{ROOT}/Meshes/{names.take(key)}"
                self._mesh(p, key, mesh)
                self.mesh_paths[key] = p
                index["meshes"].append([key, p])
        if s.images:
            # Abstract: images are data, not scene objects for importers to create.
            stage.CreateClassPrim(f"{ROOT}/Images")
            names = _Names()
            for key, img in s.images.items():
                p = f"{ROOT}/Images/{names.take(key)}"
                store(stage.DefinePrim(p), "image", img)
                index["images"].append([key, p])
        if s.materials:
            UsdGeom.Scope.Define(stage, f"{ROOT}/Materials")
            names = _Names()
            for key, mat in s.materials.items():
                p = f"{ROOT}/Materials/{names.take(key)}"
                self._material(p, key, mat)
                self.material_paths[key] = p
                index["materials"].append([key, p])
        if s.instances:
            UsdGeom.Scope.Define(stage, f"{ROOT}/Objects")
            names = _Names()
            for inst in s.instances:
                p = f"{ROOT}/Objects/{names.take(inst.name)}"
                self._instance(p, inst)
                index["instances"].append(p)
        index["camera"] = self._camera(f"{ROOT}/Camera", s.camera)
        if s.lights:
            UsdGeom.Scope.Define(stage, f"{ROOT}/Lights")
            names = _Names()
            for lt in s.lights:
                p = f"{ROOT}/Lights/{names.take(lt.name)}"
                self._light(p, lt)
                index["lights"].append(p)
        if s.world is not None:
            index["world"] = self._world(f"{ROOT}/World", s.world)
        self._render_settings()

        custom_attr(root, f"{NS}:formatVersion", Sdf.ValueTypeNames.Int, USD_FORMAT_VERSION)
        fields = {f.name: getattr(s, f.name) for f in dataclasses.fields(s)
                  if f.name not in _PRIM_FIELDS}
        store(root, "scene", fields, extra={"index": index})

    # ---- shared pieces

    @staticmethod
    def _names_on(prim: Usd.Prim, object_name: str | None, data_name: str | None) -> None:
        # Blender's own convention: its importer names objects and data from these.
        if object_name is not None:
            custom_attr(prim, "userProperties:blender:object_name", Sdf.ValueTypeNames.String,
                    object_name)
        if data_name is not None:
            custom_attr(prim, "userProperties:blender:data_name", Sdf.ValueTypeNames.String,
                    data_name)

    def _xform(self, prim: Usd.Prim, matrix: np.ndarray, times: np.ndarray,
               matrices: np.ndarray) -> None:
        """xformOp:transform: the static matrix as default, motion as time samples."""
        op = UsdGeom.Xformable(prim).AddTransformOp()
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape == (4, 4):
            op.Set(to_gf(m))
        times = np.asarray(times).reshape(-1)
        mats = np.asarray(matrices)
        if len(times) > 1 and mats.shape == (len(times), 4, 4):
            for t, mt in zip(times, mats):
                op.Set(to_gf(mt), Usd.TimeCode(self.frame + float(t)))

    # ---- meshes

    @staticmethod
    def _uv_primvars(mesh: Mesh, names: _Names) -> dict[str, str]:
        """UV map name -> primvar name; the render UV map is "st" (what readers expect)."""
        uvs = list(mesh.uv_maps)
        main = next((n for n in (mesh.render_uv, mesh.active_uv) if n in mesh.uv_maps),
                    uvs[0] if uvs else None)
        out = {}
        for name in uvs:
            out[name] = "st" if name == main else names.take(name)
        return out

    def _mesh(self, path: str, key: str, mesh: Mesh) -> None:
        um = UsdGeom.Mesh.Define(self.stage, path)
        prim = um.GetPrim()
        heavy: dict[int, tuple[str, np.ndarray]] = {}

        def register(arr: Any, attr: str, dtype: Any) -> None:
            if isinstance(arr, np.ndarray) and arr.dtype == np.dtype(dtype) \
                    and not has_negative_zero(arr):
                heavy[id(arr)] = (attr, arr)

        pos = np.asarray(mesh.positions)
        if pos.ndim == 2 and pos.shape[1] == 3 and pos.dtype.kind in "fiu":
            p32 = np.ascontiguousarray(pos, dtype=np.float32)
            um.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(p32))
            register(mesh.positions, "points", np.float32)
            if len(p32) and np.all(np.isfinite(p32)):
                um.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(
                    np.stack([p32.min(axis=0), p32.max(axis=0)])))
        tri = np.asarray(mesh.triangles)
        t_count = -1
        if tri.ndim == 2 and tri.shape[1] == 3 and tri.dtype.kind in "iu":
            t_count = len(tri)
            um.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(t_count, 3, np.int32)))
            um.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(
                np.ascontiguousarray(tri, dtype=np.int32).reshape(-1)))
            register(mesh.triangles, "faceVertexIndices", np.int32)
        um.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        um.CreateDoubleSidedAttr(True)  # Blender renders both sides unless culling is on
        pvs = UsdGeom.PrimvarsAPI(prim)

        def corner(name: str, arr: Any, role: str = "generic",
                   interp: str = UsdGeom.Tokens.faceVarying) -> None:
            """A per-corner (T, 3, k) or per-face (T,) array as a primvar."""
            if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiub" or t_count < 0:
                return
            k = 1
            if interp == UsdGeom.Tokens.uniform:
                if arr.shape != (t_count,):
                    return
                vt_type = Sdf.ValueTypeNames.IntArray
                value = Vt.IntArray.FromNumpy(np.ascontiguousarray(arr, dtype=np.int32))
                register(arr, f"primvars:{name}", np.int32)
            else:
                if arr.ndim != 3 or arr.shape[:2] != (t_count, 3):
                    return
                k = arr.shape[2]
                flat = np.ascontiguousarray(arr, dtype=np.float32).reshape(-1, k)
                vt_type, value = _corner_value(flat, k, role)
                register(arr, f"primvars:{name}", np.float32)
            pv = pvs.CreatePrimvar(name, vt_type, interp)
            pv.Set(value)
            if k > 4:  # no USD vector type that wide: flat floats, k per element
                pv.SetElementSize(k)

        names = _Names(("normals", "st", "displayColor", "displayOpacity"))
        corner("normals", mesh.corner_normals, "normal")
        corner(f"{NS}:materialIndex", mesh.material_index, interp=UsdGeom.Tokens.uniform)
        uv_pv = self._uv_primvars(mesh, names)
        self.uv_names[key] = uv_pv
        for name, uv in mesh.uv_maps.items():
            corner(uv_pv[name], uv, "uv")
        for name, tg in mesh.tangents.items():
            corner(f"{NS}:tangent_{uv_pv.get(name) or names.take(name)}", tg)
        for name, at in mesh.color_attributes.items():
            corner(names.take(name), at.data, "color")
        for name, at in mesh.attributes.items():
            corner(names.take(name), at.data)
        # Material slots as subsets, for tools that bind per face set.
        mi = np.asarray(mesh.material_index)
        if t_count > 0 and mi.shape == (t_count,) and mi.dtype.kind in "iu" \
                and len(np.unique(mi)) > 1:
            for slot in np.unique(mi):
                UsdGeom.Subset.CreateGeomSubset(
                    um, f"slot_{int(slot)}", UsdGeom.Tokens.face,
                    Vt.IntArray.FromNumpy(np.flatnonzero(mi == slot).astype(np.int32)),
                    UsdShade.Tokens.materialBind, UsdGeom.Tokens.nonOverlapping)
        self._names_on(prim, None, key)
        store(prim, "mesh", mesh, heavy)

    # ---- instances

    def _instance(self, path: str, inst: Instance) -> None:
        xf = UsdGeom.Xform.Define(self.stage, path)
        prim = xf.GetPrim()
        self._xform(prim, inst.matrix_world, inst.motion_times, inst.motion_matrices)
        self._names_on(prim, inst.object_name, None)
        store(prim, "instance", inst)
        self.instance_paths.append((path, inst.object_name))
        mesh_path = self.mesh_paths.get(inst.mesh)
        if mesh_path is None:
            return
        # The mesh prim has the instance's name, as in Blender's export (its importer
        # names the object after it).
        geom_path = f"{path}/{Sdf.Path(path).name}"
        geom = self.stage.DefinePrim(geom_path, "Mesh")
        geom.GetReferences().AddInternalReference(mesh_path)
        mats = [self.material_paths.get(m) if m else None for m in inst.materials]
        mesh = self.s.meshes[inst.mesh]
        mi = np.asarray(mesh.material_index)
        slots = [int(v) for v in np.unique(mi)] if mi.dtype.kind in "iu" and mi.size else [0]
        if len(slots) == 1:
            if 0 <= slots[0] < len(mats) and mats[slots[0]]:
                self._bind(geom, mats[slots[0]])
            return
        for slot in slots:
            if 0 <= slot < len(mats) and mats[slot]:
                sub = self.stage.OverridePrim(f"{geom_path}/slot_{slot}")
                self._bind(sub, mats[slot])

    def _bind(self, prim: Usd.Prim, material_path: str) -> None:
        api = UsdShade.MaterialBindingAPI.Apply(prim)
        api.Bind(UsdShade.Material(self.stage.GetPrimAtPath(material_path)))

    # ---- camera

    def _camera(self, path: str, cam: Camera) -> str:
        r = self.s.render
        uc = UsdGeom.Camera.Define(self.stage, path)
        prim = uc.GetPrim()
        self._xform(prim, cam.matrix_world, cam.motion_times, cam.motion_matrices)
        try:
            aspect = (r.resolution_x * r.pixel_aspect_x) / (r.resolution_y * r.pixel_aspect_y)
            w, h = cam.view_plane_size(aspect if aspect > 0 else 1.0)
            if cam.type == "ORTHO":
                scale = 10.0  # world units (metres) -> tenths of a unit
            else:
                scale = cam.lens / MM_PER_TENTH_METRE  # view plane at 1 -> sensor mm / 100
            fit = cam.sensor_fit
            fit_size = max(w, h) if fit == "AUTO" else (w if fit == "HORIZONTAL" else h)
            uc.CreateProjectionAttr(UsdGeom.Tokens.orthographic if cam.type == "ORTHO"
                                    else UsdGeom.Tokens.perspective)
            uc.CreateFocalLengthAttr(float(cam.lens) / MM_PER_TENTH_METRE)
            uc.CreateHorizontalApertureAttr(float(w * scale))
            uc.CreateVerticalApertureAttr(float(h * scale))
            # Blender's shift is in units of the sensor along the fit axis.
            uc.CreateHorizontalApertureOffsetAttr(float(cam.shift_x * fit_size * scale))
            uc.CreateVerticalApertureOffsetAttr(float(cam.shift_y * fit_size * scale))
            uc.CreateClippingRangeAttr(Gf.Vec2f(float(cam.clip_start), float(cam.clip_end)))
            uc.CreateFStopAttr(float(cam.dof.fstop) if cam.dof.use else 0.0)
            uc.CreateFocusDistanceAttr(float(cam.dof.focus_distance))
            open_, close = cam.shutter_interval(r.use_motion_blur)
            uc.CreateShutterOpenAttr(float(open_))
            uc.CreateShutterCloseAttr(float(close))
        except (TypeError, ValueError, ZeroDivisionError, AttributeError):
            pass  # an odd camera still round-trips through its JSON
        self._names_on(prim, cam.name, cam.name)
        store(prim, "camera", cam)
        return path

    # ---- lights

    def _light(self, path: str, lt: Light) -> None:
        stage = self.stage
        if lt.type in ("POINT", "SPOT"):
            ul = UsdLux.SphereLight.Define(stage, path)
            ul.CreateRadiusAttr(float(lt.radius))
            if lt.radius == 0:
                ul.CreateTreatAsPointAttr(True)
            ul.CreateNormalizeAttr(True)
            ul.CreateIntensityAttr(float(lt.energy) / math.pi)
            if lt.type == "SPOT":
                sh = UsdLux.ShapingAPI.Apply(ul.GetPrim())
                sh.CreateShapingConeAngleAttr(math.degrees(lt.spot_size) / 2.0)
                sh.CreateShapingConeSoftnessAttr(float(lt.spot_blend))
        elif lt.type == "AREA" and lt.shape in ("DISK", "ELLIPSE"):
            ul = UsdLux.DiskLight.Define(stage, path)
            ul.CreateRadiusAttr(float(lt.size) / 2.0)
            ul.CreateNormalizeAttr(bool(lt.normalize))
            ul.CreateIntensityAttr(float(lt.energy) / math.pi)
        elif lt.type == "AREA":
            ul = UsdLux.RectLight.Define(stage, path)
            ul.CreateWidthAttr(float(lt.size))
            ul.CreateHeightAttr(float(lt.size if lt.shape == "SQUARE" else lt.size_y))
            ul.CreateNormalizeAttr(bool(lt.normalize))
            ul.CreateIntensityAttr(float(lt.energy) / math.pi)
        elif lt.type == "SUN":
            ul = UsdLux.DistantLight.Define(stage, path)
            ul.CreateAngleAttr(math.degrees(lt.angle) / SUN_ANGLE_SCALE)
            # Snapshot suns are normalised (Blender's default); without normalize
            # Blender's importer and Cycles would dim them by the sun's solid angle.
            ul.CreateNormalizeAttr(True)
            ul.CreateIntensityAttr(float(lt.energy) / SUN_INTENSITY_SCALE)
        else:
            ul = None  # an unknown type only travels in its JSON
        prim = ul.GetPrim() if ul is not None else UsdGeom.Xform.Define(stage, path).GetPrim()
        if ul is not None:
            color = as_rgb(lt.color, (1.0, 1.0, 1.0))
            if lt.use_temperature:
                # Other renderers' colour temperature is not Blender's blackbody (USD's
                # 6500 K is white): write the colour Blender emits instead.
                tc = as_rgb(lt.temperature_color, (1.0, 1.0, 1.0))
                color = tuple(c * t for c, t in zip(color, tc))
            ul.CreateColorAttr(Gf.Vec3f(*color))
            ul.CreateEnableColorTemperatureAttr(False)
            ul.CreateExposureAttr(float(lt.exposure))
            ul.CreateDiffuseAttr(float(lt.diffuse_factor))
            ul.CreateSpecularAttr(float(lt.specular_factor))
            UsdLux.ShadowAPI.Apply(prim).CreateShadowEnableAttr(bool(lt.cast_shadow))
            api = UsdLux.LightAPI(prim)
            self._link(api.GetLightLinkCollectionAPI(), lt.receivers)
            self._link(api.GetShadowLinkCollectionAPI(), lt.blockers)
        self._xform(prim, lt.matrix_world, np.zeros(1), np.asarray(lt.matrix_world)[None])
        self._names_on(prim, lt.name, lt.data_name or lt.name)
        store(prim, "light", lt)

    def _link(self, col: Usd.CollectionAPI, ls: LinkSet | None) -> None:
        if ls is None:
            return
        col.CreateIncludeRootAttr(not ls.include)
        for p, obj in self.instance_paths:
            if obj in ls.exclude:
                col.ExcludePath(p)
            elif obj in ls.include:
                col.IncludePath(p)

    # ---- materials

    def _material(self, path: str, key: str, mat: Material) -> None:
        um = UsdShade.Material.Define(self.stage, path)
        ps = UsdShade.Shader.Define(self.stage, f"{path}/PreviewSurface")
        ps.CreateIdAttr("UsdPreviewSurface")
        self._preview(path, mat, ps)
        um.CreateSurfaceOutput().ConnectToSource(ps.ConnectableAPI(), "surface")
        self._names_on(um.GetPrim(), None, key)
        store(um.GetPrim(), "material", mat)

    def _preview(self, path: str, mat: Material, ps: UsdShade.Shader) -> None:
        """Express the Principled BSDF (or the viewport fallbacks) as UsdPreviewSurface."""
        C3, F = Sdf.ValueTypeNames.Color3f, Sdf.ValueTypeNames.Float
        tree = mat.node_tree
        node = _surface_node(tree) if tree is not None else None
        if node is None or node.type != "ShaderNodeBsdfPrincipled" or node.mute:
            ps.CreateInput("diffuseColor", C3).Set(Gf.Vec3f(*as_rgb(mat.diffuse_color,
                                                                   (0.8, 0.8, 0.8))))
            ps.CreateInput("roughness", F).Set(as_float(mat.roughness, 0.5))
            ps.CreateInput("metallic", F).Set(as_float(mat.metallic, 0.0))
            return
        d = lambda k, fb: _socket_default(node, k, fb)  # noqa: E731
        base = ps.CreateInput("diffuseColor", C3)
        base.Set(Gf.Vec3f(*as_rgb(d("Base Color", None), (0.8, 0.8, 0.8))))
        ps.CreateInput("roughness", F).Set(as_float(d("Roughness", 0.5), 0.5))
        ps.CreateInput("metallic", F).Set(as_float(d("Metallic", 0.0), 0.0))
        ps.CreateInput("ior", F).Set(as_float(d("IOR", 1.5), 1.5))
        alpha = ps.CreateInput("opacity", F)
        alpha.Set(as_float(d("Alpha", 1.0), 1.0))
        e = as_rgb(d("Emission Color", None), (1.0, 1.0, 1.0))
        es = as_float(d("Emission Strength", 0.0), 0.0)
        ps.CreateInput("emissiveColor", C3).Set(Gf.Vec3f(*(c * es for c in e)))
        ps.CreateInput("clearcoat", F).Set(as_float(d("Coat Weight", 0.0), 0.0))
        ps.CreateInput("clearcoatRoughness", F).Set(as_float(d("Coat Roughness", 0.03), 0.03))
        textures: dict[str, UsdShade.Shader] = {}
        for sock, inp, out, out_type in (("Base Color", base, "rgb", Sdf.ValueTypeNames.Float3),
                                         ("Alpha", alpha, "a", F)):
            src, src_sock = _follow_reroutes(tree, node.name, sock)
            if src is None or src.type != "ShaderNodeTexImage" or src.mute:
                continue
            if src_sock != ("Color" if out == "rgb" else "Alpha"):
                continue
            tex = textures.get(src.name) or self._texture(path, tree, src, len(textures))
            if tex is None:
                continue
            textures[src.name] = tex
            inp.ConnectToSource(tex.ConnectableAPI(), out, UsdShade.AttributeType.Output,
                                out_type)

    def _texture(self, path: str, tree: NodeTree, node: Node, n: int) -> UsdShade.Shader | None:
        img = self.s.images.get(node.image)
        if img is None or not img.filepath:
            return None  # a packed image has no file other tools could open
        tex = UsdShade.Shader.Define(self.stage, f"{path}/Texture_{n}")
        tex.CreateIdAttr("UsdUVTexture")
        if img.filepath:
            tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(img.filepath))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(
            "sRGB" if img.colorspace == "sRGB" else "raw")
        wrap = {"REPEAT": "repeat", "EXTEND": "clamp", "CLIP": "black",
                "MIRROR": "mirror"}.get(str(node.settings.get("extension", "REPEAT")), "repeat")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
        varname = "st"
        src, _ = _follow_reroutes(tree, node.name, "Vector")
        if src is not None and src.type == "ShaderNodeUVMap":
            uv = str(src.settings.get("uv_map", ""))
            # The same naming as the meshes: "st" where it is a mesh's render UV map.
            names = {pv.get(uv) for pv in self.uv_names.values() if uv in pv}
            varname = "st" if not uv or "st" in names or not names else sorted(names)[0]
        reader = UsdShade.Shader.Define(self.stage, f"{path}/UV_{n}")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set(varname)
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
            reader.ConnectableAPI(), "result", UsdShade.AttributeType.Output,
            Sdf.ValueTypeNames.Float2)
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        tex.CreateOutput("a", Sdf.ValueTypeNames.Float)
        return tex

    # ---- world and render settings

    def _world(self, path: str, world: World) -> str:
        dome = UsdLux.DomeLight.Define(self.stage, path)
        color, strength = as_rgb(world.color, (0.05, 0.05, 0.05)), as_float(world.strength, 1.0)
        tex_path = ""
        tree = world.node_tree
        if tree is not None:
            out = next((n for n in tree.nodes if n.type == "ShaderNodeOutputWorld"), None)
            bg, _ = _follow_reroutes(tree, out.name, "Surface") if out else (None, "")
            if bg is not None and bg.type == "ShaderNodeBackground":
                color = as_rgb(_socket_default(bg, "Color", color), color)
                strength = as_float(_socket_default(bg, "Strength", strength), strength)
                env, _ = _follow_reroutes(tree, bg.name, "Color")
                if env is not None and env.type == "ShaderNodeTexEnvironment":
                    img = self.s.images.get(env.image)
                    tex_path = img.filepath if img is not None else ""
                    color = (1.0, 1.0, 1.0)
        dome.CreateColorAttr(Gf.Vec3f(*color))
        dome.CreateIntensityAttr(float(strength))
        if tex_path:
            dome.CreateTextureFileAttr(Sdf.AssetPath(tex_path))
            dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
        self._names_on(dome.GetPrim(), None, world.name)
        store(dome.GetPrim(), "world", world)
        return path

    def _render_settings(self) -> None:
        r = self.s.render
        UsdGeom.Scope.Define(self.stage, f"{ROOT}/Render")
        rs = UsdRender.Settings.Define(self.stage, f"{ROOT}/Render/Settings")
        try:
            rs.CreateResolutionAttr(Gf.Vec2i(int(r.width), int(r.height)))
            rs.CreatePixelAspectRatioAttr(float(r.pixel_aspect_x) / float(r.pixel_aspect_y))
        except (TypeError, ValueError, ZeroDivisionError):
            pass
        rs.CreateCameraRel().SetTargets([Sdf.Path(f"{ROOT}/Camera")])
        self.stage.SetMetadata("renderSettingsPrimPath", f"{ROOT}/Render/Settings")


def _corner_value(flat: np.ndarray, k: int, role: str) -> tuple[Any, Any]:
    """USD type and value for per-corner float data with k components."""
    tn = Sdf.ValueTypeNames
    if k == 1:
        return tn.FloatArray, Vt.FloatArray.FromNumpy(flat.reshape(-1))
    if k == 2:
        return (tn.TexCoord2fArray if role == "uv" else tn.Float2Array), \
            Vt.Vec2fArray.FromNumpy(flat)
    if k == 3:
        vt = {"normal": tn.Normal3fArray, "color": tn.Color3fArray}.get(role, tn.Float3Array)
        return vt, Vt.Vec3fArray.FromNumpy(flat)
    if k == 4:
        return (tn.Color4fArray if role == "color" else tn.Float4Array), \
            Vt.Vec4fArray.FromNumpy(flat)
    return tn.FloatArray, Vt.FloatArray.FromNumpy(flat.reshape(-1))
