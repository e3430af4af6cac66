"""USD I/O for :class:`~lightspeed.compiler.scene.SceneSnapshot` (usd-core, never bpy).

``write_usd`` writes a stage that other tools read as ordinary USD *and* that
``read_usd`` turns back into exactly the snapshot it came from.  ``read_usd`` also reads
stages written by other tools (Blender's USD export included) from the standard schemas.

Layout of a file written here (Z up, metersPerUnit 1, defaultPrim ``/root``)::

    /root                      Xform  lightspeed:formatVersion, lightspeed:scene (JSON)
    /root/Meshes               class Scope (abstract: renderers skip the prototypes)
    /root/Meshes/<mesh>        Mesh   points, faceVertexCounts (all 3), faceVertexIndices,
                                      primvars:normals (faceVarying), UV maps as texCoord2f
                                      faceVarying primvars (the render UV map is "st"),
                                      colour and generic attributes as faceVarying
                                      primvars, primvars:lightspeed:materialIndex (uniform
                                      int), primvars:lightspeed:tangent_<uv> (float4),
                                      GeomSubsets slot_<i> (familyName materialBind),
                                      lightspeed:mesh (JSON)
    /root/Objects/<instance>   Xform  xformOp:transform (static matrix as default value,
                                      one time sample per motion time at frame + time),
                                      lightspeed:instance (JSON)
    /root/Objects/<instance>/<instance>
                               Mesh   internal reference to /root/Meshes/<mesh>, material
                                      bindings (on the prim, or on its slot_<i> subsets)
    /root/Camera               Camera focalLength/apertures in tenths of a scene unit (as
                                      Blender writes them: 35 mm -> 0.35), clippingRange,
                                      fStop, focusDistance, shutter:open/close, transform
    /root/Lights/<light>       SphereLight (+ShapingAPI) / RectLight / DiskLight /
                               DistantLight, ShadowAPI, light/shadow link collections,
                               lightspeed:light (JSON)
    /root/Materials/<mat>      Material -> PreviewSurface (UsdPreviewSurface), Texture_<n>
                               (UsdUVTexture), UV_<n> (UsdPrimvarReader_float2),
                               lightspeed:material (JSON: the whole node tree)
    /root/Images/<image>       untyped prims under a class prim: lightspeed:image (JSON)
                               and its arrays; packed bytes base64 in
                               lightspeed:image:packed_data
    /root/World                DomeLight (colour, strength), lightspeed:world (JSON)
    /root/Render/Settings      RenderSettings (resolution, pixelAspectRatio, camera)

Every ``lightspeed:<kind>`` attribute is a JSON document ``{"data": ..., "arrays": ...}``:
``data`` is the object's plain form (as ``scene._to_plain`` makes it, so any field added
to the dataclasses later travels without changes here) and ``arrays`` maps each array in
it to the USD attribute that holds it (the real geometry attribute where there is one,
else a typed ``lightspeed:<kind>:<field>`` attribute or a base64 string), with dtype and
shape, so the round trip is exact.

Blender -> USD light conversions (measured with bpy 5.0.1's ``wm.usd_export``; this
module writes the same and inverts them when reading):

* point/spot: SphereLight, normalize=1, intensity = W / pi, radius = shadow_soft_size
  (treatAsPoint when 0); spot: ShapingAPI cone:angle = degrees(spot_size) / 2,
  cone:softness = spot_blend.
* area: intensity = W / pi, normalize = Light.normalize; SQUARE -> RectLight width =
  height = size; RECTANGLE -> RectLight width = size, height = size_y; DISK and ELLIPSE
  -> DiskLight radius = size / 2.
* sun: DistantLight intensity = strength / 4, angle = degrees(angle) / 2.
* all: inputs:exposure = exposure, inputs:color = color, inputs:diffuse and
  inputs:specular = the diffuse and specular factors.  Blender writes
  enableColorTemperature=1 for every light and colorTemperature when it is not 6500,
  whether use_temperature is on or not; this module writes color * temperature_color
  with enableColorTemperature=0, and reads a temperature other than 6500 K as Blender's
  (use_temperature, temperature_color = Blender's blackbody).

Blender's importer applies the same inverses to the files written here.  Reading other
tools' stages also follows the schemas: a SphereLight with normalize=0 emits its
intensity as radiance (power = pi * intensity * 4 pi r^2); metersPerUnit and upAxis
(USD's fallbacks 0.01 and Y when unauthored) go into the world matrices (Y up turns +90
degrees about X); camera lengths are tenths of a scene unit; polygons are fan
triangulated, left-handed faces flipped; missing normals are flat; time-sampled
transforms become motion samples over the camera's shutter (Blender's default 0.5
centred shutter when none is authored, with motion blur off).
"""

from __future__ import annotations

import base64
import dataclasses
import json
import math
import os
import tempfile
from typing import Any

import numpy as np
from pxr import Ar, Gf, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, Vt

from .scene import (
    _ARRAY_TAG,
    _BYTES_TAG,
    _TUPLE_TAG,
    Attribute,
    Camera,
    Image,
    Instance,
    Light,
    Link,
    LinkSet,
    Material,
    Mesh,
    Node,
    NodeTree,
    SceneSnapshot,
    SnapshotError,
    Socket,
    World,
    _from_plain,
)

__all__ = ["write_usd", "read_usd", "blackbody_rgb", "USD_FORMAT_VERSION"]

USD_FORMAT_VERSION = 1
_ROOT = "/root"
_NS = "lightspeed"
_EXTENSIONS = (".usd", ".usda", ".usdc")
# SceneSnapshot fields that live on prims of their own; every other field (including
# ones added later) goes into the root's lightspeed:scene document.
_PRIM_FIELDS = ("camera", "meshes", "instances", "materials", "images", "lights", "world")

# Blender's USD exporter writes sun strength / 4 and half the sun angle; see module doc.
_SUN_INTENSITY_SCALE = 4.0
_SUN_ANGLE_SCALE = 2.0
# USD camera lengths are in tenths of a scene unit: at 1 m per unit, 1 USD unit = 100 mm.
_MM_PER_TENTH_METRE = 100.0


# =========================================================================== public API


def write_usd(snapshot: SceneSnapshot, path: str) -> None:
    """Write ``snapshot`` to a USD file (``.usd``/``.usdc`` binary, ``.usda`` text).

    The file is complete on its own (packed images included) and is written atomically:
    to a temporary file in the same directory, then renamed over ``path``.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in _EXTENSIONS:
        raise ValueError(f"{path}: USD file names end in {', '.join(_EXTENSIONS)}")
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


def read_usd(path: str, standard_only: bool = False) -> SceneSnapshot:
    """Read a USD stage into a snapshot.

    A file written by :func:`write_usd` comes back exactly as it was written.  Any other
    stage (or any stage with ``standard_only=True``, which ignores our ``lightspeed:``
    attributes) is converted from the standard schemas into Blender's conventions:
    Z up, metres, Blender light units, Principled BSDF node trees.  Unsupported prims are
    skipped with a line in ``snapshot.diagnostics``; bad data raises
    :class:`~lightspeed.compiler.scene.SnapshotError` naming the prim.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(path)
    # A layer still registered under this path would be reused without rereading the file
    # (write_usd replaces files under their readers' feet).
    layer = Sdf.Layer.Find(os.path.abspath(path))
    if layer is not None:
        layer.Reload(True)
    try:
        stage = Usd.Stage.Open(os.path.abspath(path))
    except Tf.ErrorException as exc:
        raise SnapshotError(f"{path}: cannot open USD stage ({exc})") from exc
    if stage is None:
        raise SnapshotError(f"{path}: cannot open USD stage")
    diagnostics: list[str] = []
    if not standard_only:
        root = stage.GetPrimAtPath(_ROOT)
        attr = root.GetAttribute(f"{_NS}:formatVersion") if root else None
        if attr and attr.HasAuthoredValue():
            version = attr.Get()
            if version == USD_FORMAT_VERSION:
                return _read_lightspeed(stage, path)
            diagnostics.append(
                f"{path}: lightspeed data format {version}, this build reads "
                f"{USD_FORMAT_VERSION}; read from the standard USD schemas instead")
    return _StandardReader(stage, path, diagnostics).read()


# =========================================================================== plain form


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


def _custom(prim: Usd.Prim, name: str, type_name: Sdf.ValueTypeName, value: Any) -> None:
    prim.CreateAttribute(name, type_name, True).Set(value)


class _Sink:
    """Collects the arrays of one object and writes them as attributes of one prim.

    ``heavy`` maps ``id(array)`` to a geometry attribute already written on the prim
    that holds exactly that array (same dtype), so geometry is stored once.
    """

    def __init__(self, prim: Usd.Prim, kind: str,
                 heavy: dict[int, tuple[str, np.ndarray]] | None = None) -> None:
        self.prim = prim
        self.prefix = f"{_NS}:{kind}:"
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
        _custom(self.prim, name, Sdf.ValueTypeNames.String, base64.b64encode(b).decode("ascii"))
        self.specs[key] = {"attr": name, "enc": "b64", "dtype": "|u1", "shape": [len(b)]}
        return key


def _write_array(prim: Usd.Prim, name: str, a: np.ndarray) -> str:
    """Store an array in a typed attribute (flattened), or as base64 when USD has no type."""
    if a.dtype.hasobject:
        raise TypeError(f"<{prim.GetPath()}> {name}: object arrays cannot be stored")
    vt = _VT_ARRAYS.get(a.dtype) if a.dtype.isnative else None
    if vt is not None and not _has_negative_zero(a):
        _custom(prim, name, vt[0], vt[1].FromNumpy(np.ascontiguousarray(a).reshape(-1)))
        return "vt"
    raw = np.ascontiguousarray(a).tobytes()
    _custom(prim, name, Sdf.ValueTypeNames.String, base64.b64encode(raw).decode("ascii"))
    return "b64"


def _has_negative_zero(a: np.ndarray) -> bool:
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


def _store(prim: Usd.Prim, kind: str, tree_of: Any,
           heavy: dict[int, tuple[str, np.ndarray]] | None = None,
           extra: dict[str, Any] | None = None) -> None:
    """Write ``lightspeed:<kind>``: the plain form of an object (or of a dict of fields)."""
    sink = _Sink(prim, kind, heavy)
    if isinstance(tree_of, dict):
        data = {k: _plain(v, sink, (k,)) for k, v in tree_of.items()}
    else:
        data = _plain(tree_of, sink, ())
    doc = {"data": data, "arrays": sink.specs, **(extra or {})}
    _custom(prim, f"{_NS}:{kind}", Sdf.ValueTypeNames.String,
            json.dumps(doc, separators=(",", ":"), allow_nan=True))


def _load_doc(prim: Usd.Prim, kind: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read ``lightspeed:<kind>`` and the arrays it refers to."""
    where = f"USD prim <{prim.GetPath()}>"
    attr = prim.GetAttribute(f"{_NS}:{kind}") if prim else None
    if not attr or not attr.HasAuthoredValue():
        raise SnapshotError(f"{where}: missing {_NS}:{kind}")
    try:
        doc = json.loads(attr.Get())
    except (TypeError, ValueError) as exc:
        raise SnapshotError(f"{where}: {_NS}:{kind} is not valid JSON ({exc})") from exc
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


def _load(prim: Usd.Prim, kind: str, cls: type) -> Any:
    doc, arrays = _load_doc(prim, kind)
    return _from_plain(cls, doc["data"], arrays)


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


def _unique_key(name: str, used: set[str] | dict[str, Any]) -> str:
    """Blender-style unique name: Name, Name.001, Name.002 ..."""
    name = name or "Unnamed"
    n, i = name, 1
    while n in used:
        n, i = f"{name}.{i:03d}", i + 1
    return n


def _gf(m: np.ndarray) -> Gf.Matrix4d:
    # Snapshot matrices map column vectors; Gf matrices map row vectors: transpose.
    return Gf.Matrix4d(*np.asarray(m, dtype=np.float64).T.reshape(-1).tolist())


def _np(m: Gf.Matrix4d) -> np.ndarray:
    return np.array(m, dtype=np.float64).T


def _f(v: Any, fallback: float) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return fallback
    return x


def _rgb(v: Any, fallback: tuple[float, float, float]) -> tuple[float, float, float]:
    try:
        t = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        return fallback
    return (t + fallback)[:3] if len(t) < 3 else t[:3]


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
    """Builds the stage for one snapshot (see the module docstring for the layout)."""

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
        root = UsdGeom.Xform.Define(stage, _ROOT).GetPrim()
        stage.SetDefaultPrim(root)

        index: dict[str, Any] = {"meshes": [], "materials": [], "images": [],
                                 "instances": [], "lights": [], "camera": None, "world": None}
        if s.meshes:
            stage.CreateClassPrim(f"{_ROOT}/Meshes").SetTypeName("Scope")
            names = _Names()
            for key, mesh in s.meshes.items():
                p = f"{_ROOT}/Meshes/{names.take(key)}"
                self._mesh(p, key, mesh)
                self.mesh_paths[key] = p
                index["meshes"].append([key, p])
        if s.images:
            # Abstract: images are data, not scene objects for importers to create.
            stage.CreateClassPrim(f"{_ROOT}/Images")
            names = _Names()
            for key, img in s.images.items():
                p = f"{_ROOT}/Images/{names.take(key)}"
                _store(stage.DefinePrim(p), "image", img)
                index["images"].append([key, p])
        if s.materials:
            UsdGeom.Scope.Define(stage, f"{_ROOT}/Materials")
            names = _Names()
            for key, mat in s.materials.items():
                p = f"{_ROOT}/Materials/{names.take(key)}"
                self._material(p, key, mat)
                self.material_paths[key] = p
                index["materials"].append([key, p])
        if s.instances:
            UsdGeom.Scope.Define(stage, f"{_ROOT}/Objects")
            names = _Names()
            for inst in s.instances:
                p = f"{_ROOT}/Objects/{names.take(inst.name)}"
                self._instance(p, inst)
                index["instances"].append(p)
        index["camera"] = self._camera(f"{_ROOT}/Camera", s.camera)
        if s.lights:
            UsdGeom.Scope.Define(stage, f"{_ROOT}/Lights")
            names = _Names()
            for lt in s.lights:
                p = f"{_ROOT}/Lights/{names.take(lt.name)}"
                self._light(p, lt)
                index["lights"].append(p)
        if s.world is not None:
            index["world"] = self._world(f"{_ROOT}/World", s.world)
        self._render_settings()

        _custom(root, f"{_NS}:formatVersion", Sdf.ValueTypeNames.Int, USD_FORMAT_VERSION)
        fields = {f.name: getattr(s, f.name) for f in dataclasses.fields(s)
                  if f.name not in _PRIM_FIELDS}
        _store(root, "scene", fields, extra={"index": index})

    # ---- shared pieces

    @staticmethod
    def _names_on(prim: Usd.Prim, object_name: str | None, data_name: str | None) -> None:
        # Blender's own convention: its importer names objects and data from these.
        if object_name is not None:
            _custom(prim, "userProperties:blender:object_name", Sdf.ValueTypeNames.String,
                    object_name)
        if data_name is not None:
            _custom(prim, "userProperties:blender:data_name", Sdf.ValueTypeNames.String,
                    data_name)

    def _xform(self, prim: Usd.Prim, matrix: np.ndarray, times: np.ndarray,
               matrices: np.ndarray) -> None:
        """xformOp:transform: the static matrix as default, motion as time samples."""
        op = UsdGeom.Xformable(prim).AddTransformOp()
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape == (4, 4):
            op.Set(_gf(m))
        times = np.asarray(times).reshape(-1)
        mats = np.asarray(matrices)
        if len(times) > 1 and mats.shape == (len(times), 4, 4):
            for t, mt in zip(times, mats):
                op.Set(_gf(mt), Usd.TimeCode(self.frame + float(t)))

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
                    and not _has_negative_zero(arr):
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
        corner(f"{_NS}:materialIndex", mesh.material_index, interp=UsdGeom.Tokens.uniform)
        uv_pv = self._uv_primvars(mesh, names)
        self.uv_names[key] = uv_pv
        for name, uv in mesh.uv_maps.items():
            corner(uv_pv[name], uv, "uv")
        for name, tg in mesh.tangents.items():
            corner(f"{_NS}:tangent_{uv_pv.get(name) or names.take(name)}", tg)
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
        _store(prim, "mesh", mesh, heavy)

    # ---- instances

    def _instance(self, path: str, inst: Instance) -> None:
        xf = UsdGeom.Xform.Define(self.stage, path)
        prim = xf.GetPrim()
        self._xform(prim, inst.matrix_world, inst.motion_times, inst.motion_matrices)
        self._names_on(prim, inst.object_name, None)
        _store(prim, "instance", inst)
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
                scale = cam.lens / _MM_PER_TENTH_METRE  # view plane at 1 -> sensor mm / 100
            fit = cam.sensor_fit
            fit_size = max(w, h) if fit == "AUTO" else (w if fit == "HORIZONTAL" else h)
            uc.CreateProjectionAttr(UsdGeom.Tokens.orthographic if cam.type == "ORTHO"
                                    else UsdGeom.Tokens.perspective)
            uc.CreateFocalLengthAttr(float(cam.lens) / _MM_PER_TENTH_METRE)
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
        _store(prim, "camera", cam)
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
            ul.CreateAngleAttr(math.degrees(lt.angle) / _SUN_ANGLE_SCALE)
            ul.CreateIntensityAttr(float(lt.energy) / _SUN_INTENSITY_SCALE)
        else:
            ul = None  # an unknown type only travels in its JSON
        prim = ul.GetPrim() if ul is not None else UsdGeom.Xform.Define(stage, path).GetPrim()
        if ul is not None:
            color = _rgb(lt.color, (1.0, 1.0, 1.0))
            if lt.use_temperature:
                # Other renderers' colour temperature is not Blender's blackbody (USD's
                # 6500 K is white): write the colour Blender emits instead.
                tc = _rgb(lt.temperature_color, (1.0, 1.0, 1.0))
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
        _store(prim, "light", lt)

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
        _store(um.GetPrim(), "material", mat)

    def _preview(self, path: str, mat: Material, ps: UsdShade.Shader) -> None:
        """Express the Principled BSDF (or the viewport fallbacks) as UsdPreviewSurface."""
        C3, F = Sdf.ValueTypeNames.Color3f, Sdf.ValueTypeNames.Float
        tree = mat.node_tree
        node = _surface_node(tree) if tree is not None else None
        if node is None or node.type != "ShaderNodeBsdfPrincipled" or node.mute:
            ps.CreateInput("diffuseColor", C3).Set(Gf.Vec3f(*_rgb(mat.diffuse_color,
                                                                   (0.8, 0.8, 0.8))))
            ps.CreateInput("roughness", F).Set(_f(mat.roughness, 0.5))
            ps.CreateInput("metallic", F).Set(_f(mat.metallic, 0.0))
            return
        d = lambda k, fb: _socket_default(node, k, fb)  # noqa: E731
        base = ps.CreateInput("diffuseColor", C3)
        base.Set(Gf.Vec3f(*_rgb(d("Base Color", None), (0.8, 0.8, 0.8))))
        ps.CreateInput("roughness", F).Set(_f(d("Roughness", 0.5), 0.5))
        ps.CreateInput("metallic", F).Set(_f(d("Metallic", 0.0), 0.0))
        ps.CreateInput("ior", F).Set(_f(d("IOR", 1.5), 1.5))
        alpha = ps.CreateInput("opacity", F)
        alpha.Set(_f(d("Alpha", 1.0), 1.0))
        e = _rgb(d("Emission Color", None), (1.0, 1.0, 1.0))
        es = _f(d("Emission Strength", 0.0), 0.0)
        ps.CreateInput("emissiveColor", C3).Set(Gf.Vec3f(*(c * es for c in e)))
        ps.CreateInput("clearcoat", F).Set(_f(d("Coat Weight", 0.0), 0.0))
        ps.CreateInput("clearcoatRoughness", F).Set(_f(d("Coat Roughness", 0.03), 0.03))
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
        color, strength = _rgb(world.color, (0.05, 0.05, 0.05)), _f(world.strength, 1.0)
        tex_path = ""
        tree = world.node_tree
        if tree is not None:
            out = next((n for n in tree.nodes if n.type == "ShaderNodeOutputWorld"), None)
            bg, _ = _follow_reroutes(tree, out.name, "Surface") if out else (None, "")
            if bg is not None and bg.type == "ShaderNodeBackground":
                color = _rgb(_socket_default(bg, "Color", color), color)
                strength = _f(_socket_default(bg, "Strength", strength), strength)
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
        _store(dome.GetPrim(), "world", world)
        return path

    def _render_settings(self) -> None:
        r = self.s.render
        UsdGeom.Scope.Define(self.stage, f"{_ROOT}/Render")
        rs = UsdRender.Settings.Define(self.stage, f"{_ROOT}/Render/Settings")
        try:
            rs.CreateResolutionAttr(Gf.Vec2i(int(r.width), int(r.height)))
            rs.CreatePixelAspectRatioAttr(float(r.pixel_aspect_x) / float(r.pixel_aspect_y))
        except (TypeError, ValueError, ZeroDivisionError):
            pass
        rs.CreateCameraRel().SetTargets([Sdf.Path(f"{_ROOT}/Camera")])
        self.stage.SetMetadata("renderSettingsPrimPath", f"{_ROOT}/Render/Settings")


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


# =========================================================================== lossless read


def _read_lightspeed(stage: Usd.Stage, path: str) -> SceneSnapshot:
    root = stage.GetPrimAtPath(_ROOT)
    doc, arrays = _load_doc(root, "scene")
    snap = _from_plain(SceneSnapshot, doc["data"], arrays)
    index = doc.get("index", {})

    def prim_at(p: str) -> Usd.Prim:
        prim = stage.GetPrimAtPath(p)
        if not prim:
            raise SnapshotError(f"{path}: USD prim <{p}> named in {_NS}:scene is missing")
        return prim

    snap.meshes = {}
    for key, p in index.get("meshes", []):
        mesh = _load(prim_at(p), "mesh", Mesh)
        _check_geometry(p, np.asarray(mesh.positions), np.asarray(mesh.triangles))
        snap.meshes[key] = mesh
    snap.images = {key: _load(prim_at(p), "image", Image) for key, p in index.get("images", [])}
    snap.materials = {key: _load(prim_at(p), "material", Material)
                      for key, p in index.get("materials", [])}
    snap.instances = [_load(prim_at(p), "instance", Instance)
                      for p in index.get("instances", [])]
    if index.get("camera"):
        snap.camera = _load(prim_at(index["camera"]), "camera", Camera)
    snap.lights = [_load(prim_at(p), "light", Light) for p in index.get("lights", [])]
    snap.world = _load(prim_at(index["world"]), "world", World) if index.get("world") else None
    return snap


def _check_geometry(where: str, points: np.ndarray, indices: np.ndarray) -> None:
    if points.size and not np.all(np.isfinite(points)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(points.reshape(len(points), -1)), axis=1))[0])
        raise SnapshotError(f"USD prim <{where}>: points contain NaN or Inf (point {bad})")
    if indices.size:
        lo, hi = int(indices.min()), int(indices.max())
        if lo < 0 or hi >= len(points):
            bad = lo if lo < 0 else hi
            raise SnapshotError(
                f"USD prim <{where}>: face vertex index {bad} out of range (the mesh has "
                f"{len(points)} points)")


# =========================================================================== standard read


def _sock(ident: str, typ: str, default: Any = None, enabled: bool = True) -> Socket:
    return Socket(identifier=ident, name=ident, type=typ, default=default, enabled=enabled)


# Blender 5.0.1's Principled BSDF inputs with their defaults, in Blender's order.
_PRINCIPLED_INPUTS = (
    ("Base Color", "RGBA", (0.8, 0.8, 0.8, 1.0), True),
    ("Metallic", "VALUE", 0.0, True),
    ("Roughness", "VALUE", 0.5, True),
    ("IOR", "VALUE", 1.5, True),
    ("Alpha", "VALUE", 1.0, True),
    ("Normal", "VECTOR", (0.0, 0.0, 0.0), True),
    ("Weight", "VALUE", 0.0, False),
    ("Diffuse Roughness", "VALUE", 0.0, True),
    ("Subsurface Weight", "VALUE", 0.0, True),
    ("Subsurface Radius", "VECTOR", (1.0, 0.2, 0.1), True),
    ("Subsurface Scale", "VALUE", 0.05, True),
    ("Subsurface IOR", "VALUE", 1.4, False),
    ("Subsurface Anisotropy", "VALUE", 0.0, True),
    ("Specular IOR Level", "VALUE", 0.5, True),
    ("Specular Tint", "RGBA", (1.0, 1.0, 1.0, 1.0), True),
    ("Anisotropic", "VALUE", 0.0, True),
    ("Anisotropic Rotation", "VALUE", 0.0, True),
    ("Tangent", "VECTOR", (0.0, 0.0, 0.0), True),
    ("Transmission Weight", "VALUE", 0.0, True),
    ("Coat Weight", "VALUE", 0.0, True),
    ("Coat Roughness", "VALUE", 0.03, True),
    ("Coat IOR", "VALUE", 1.5, True),
    ("Coat Tint", "RGBA", (1.0, 1.0, 1.0, 1.0), True),
    ("Coat Normal", "VECTOR", (0.0, 0.0, 0.0), True),
    ("Sheen Weight", "VALUE", 0.0, True),
    ("Sheen Roughness", "VALUE", 0.5, True),
    ("Sheen Tint", "RGBA", (1.0, 1.0, 1.0, 1.0), True),
    ("Emission Color", "RGBA", (1.0, 1.0, 1.0, 1.0), True),
    ("Emission Strength", "VALUE", 0.0, True),
    ("Thin Film Thickness", "VALUE", 0.0, True),
    ("Thin Film IOR", "VALUE", 1.33, True),
)


def _principled(name: str = "Principled BSDF") -> Node:
    return Node(name=name, type="ShaderNodeBsdfPrincipled",
                inputs=[_sock(*row) for row in _PRINCIPLED_INPUTS],
                outputs=[_sock("BSDF", "SHADER")],
                settings={"distribution": "MULTI_GGX", "subsurface_method": "RANDOM_WALK"})


def _material_output(name: str = "Material Output") -> Node:
    return Node(name=name, type="ShaderNodeOutputMaterial",
                inputs=[_sock("Surface", "SHADER"), _sock("Volume", "SHADER"),
                        _sock("Displacement", "VECTOR", (0.0, 0.0, 0.0)),
                        _sock("Thickness", "VALUE", 0.0)],
                settings={"is_active_output": True, "target": "ALL"})


def _image_node(name: str, image: str, extension: str) -> Node:
    return Node(name=name, type="ShaderNodeTexImage", image=image,
                inputs=[_sock("Vector", "VECTOR", (0.0, 0.0, 0.0))],
                outputs=[_sock("Color", "RGBA", (0.8, 0.8, 0.8, 1.0)),
                         _sock("Alpha", "VALUE", 0.0)],
                settings={"projection": "FLAT", "interpolation": "Linear",
                          "projection_blend": 0.0, "extension": extension})


def _uv_node(name: str, uv_map: str) -> Node:
    return Node(name=name, type="ShaderNodeUVMap",
                outputs=[_sock("UV", "VECTOR", (0.0, 0.0, 0.0))],
                settings={"from_instancer": False, "uv_map": uv_map})


def _link(tree: NodeTree, a: str, a_sock: str, b: str, b_sock: str) -> None:
    tree.links.append(Link(a, a_sock, b, b_sock))
    tree.node(a).output(a_sock).linked = True
    tree.node(b).input(b_sock).linked = True


def _set_input(node: Node, key: str, value: Any) -> None:
    node.input(key).default = value


_WRAP_TO_EXTENSION = {"repeat": "REPEAT", "clamp": "EXTEND", "black": "CLIP",
                      "mirror": "MIRROR", "useMetadata": "REPEAT"}
_LIGHT_TYPES = ("SphereLight", "RectLight", "DiskLight", "DistantLight")
_CONTAINER_TYPES = ("", "Xform", "Scope", "GeomSubset")
_PRUNED_TYPES = ("Material", "Shader", "NodeGraph", "RenderSettings", "RenderProduct",
                 "RenderVar", "RenderPass")


class _StandardReader:
    """Reads any stage from the standard schemas into Blender conventions."""

    def __init__(self, stage: Usd.Stage, path: str, diagnostics: list[str]) -> None:
        self.stage = stage
        self.path = path
        self.diag = diagnostics
        self.mpu = float(UsdGeom.GetStageMetersPerUnit(stage)) or 1.0
        if not stage.HasAuthoredMetadata("metersPerUnit"):
            self.diag.append(f"{path}: metersPerUnit not authored; using USD's fallback "
                             f"{self.mpu:g} m per unit")
        self.up = UsdGeom.GetStageUpAxis(stage)
        rot = np.eye(4)
        if self.up == UsdGeom.Tokens.y:
            # Y up -> Z up: a +90 degree turn about X, as Blender's importer does.
            rot[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
        self.correction = np.diag([self.mpu, self.mpu, self.mpu, 1.0]) @ rot
        self.unscale = np.diag([1.0 / self.mpu] * 3 + [1.0])
        self.frame = float(stage.GetStartTimeCode()) if stage.HasAuthoredTimeCodeRange() \
            else 1.0
        self.time = Usd.TimeCode(self.frame)
        self.shutter = (-0.25, 0.25)  # Blender's default shutter (0.5, centred)
        self.caches: dict[float, UsdGeom.XformCache] = {}
        self.snap = SceneSnapshot(name=os.path.splitext(os.path.basename(path))[0],
                                  source=os.path.abspath(path))
        self.mesh_keys: dict[Any, tuple[str, bool, int]] = {}
        self.material_keys: dict[str, str] = {}
        self.image_keys: dict[str, str] = {}
        self.instance_paths: list[tuple[str, str]] = []

    # ---- helpers

    def err(self, prim: Usd.Prim, what: str) -> SnapshotError:
        return SnapshotError(f"USD prim <{prim.GetPath()}>: {what}")

    def world_matrix(self, prim: Usd.Prim, offset: float = 0.0) -> np.ndarray:
        t = self.frame + offset
        cache = self.caches.get(t)
        if cache is None:
            cache = self.caches[t] = UsdGeom.XformCache(Usd.TimeCode(t))
        return self.correction @ _np(cache.GetLocalToWorldTransform(prim))

    def motion(self, prim: Usd.Prim, unscale: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Motion times (frames from the current one) and world matrices over the shutter."""
        chain, p = [], prim
        while p and not p.IsPseudoRoot():
            if p.IsA(UsdGeom.Xformable):
                chain.append(UsdGeom.Xformable(p))
            p = p.GetParent()
        post = self.unscale if unscale else np.eye(4)
        if not any(x.TransformMightBeTimeVarying() for x in chain):
            return np.zeros(1), (self.world_matrix(prim) @ post)[None]
        lo, hi = self.shutter
        times = {lo, hi} | ({0.0} if lo <= 0.0 <= hi else set())
        interval = Gf.Interval(self.frame + lo, self.frame + hi)
        for x in chain:
            # frame + offset - frame is not always the offset in floating point: round
            times |= {round(float(s) - self.frame, 9)
                      for s in x.GetTimeSamplesInInterval(interval)}
        t = np.array(sorted(times), dtype=np.float64)
        return t, np.stack([self.world_matrix(prim, float(x)) @ post for x in t])

    @staticmethod
    def blender_name(prim: Usd.Prim, key: str) -> str | None:
        """A Blender name recorded by Blender's exporter (or ours) on the prim or above."""
        p = prim
        while p and not p.IsPseudoRoot():
            a = p.GetAttribute(f"userProperties:blender:{key}")
            if a and a.HasAuthoredValue():
                return str(a.Get())
            if key == "data_name":
                break
            p = p.GetParent()
        return None

    # ---- main

    def read(self) -> SceneSnapshot:
        meshes, cameras, lights, domes, settings = [], [], [], [], []
        pred = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
        it = iter(Usd.PrimRange.Stage(self.stage, pred))
        for prim in it:
            t = prim.GetTypeName()
            if t in _PRUNED_TYPES or prim.IsA(UsdShade.NodeGraph) or prim.IsA(UsdShade.Shader):
                if prim.IsA(UsdRender.Settings):
                    settings.append(prim)
                it.PruneChildren()
                continue
            if prim.IsA(UsdGeom.Imageable):
                img = UsdGeom.Imageable(prim)
                if img.ComputeVisibility(self.time) == UsdGeom.Tokens.invisible or \
                        img.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
                    it.PruneChildren()
                    continue
            if prim.IsA(UsdGeom.Mesh):
                meshes.append(prim)
                if prim.HasAPI(UsdLux.LightAPI):
                    self.diag.append(f"skipped the light of mesh <{prim.GetPath()}>: mesh "
                                     f"lights are not supported")
            elif prim.IsA(UsdGeom.Camera):
                cameras.append(prim)
            elif prim.IsA(UsdLux.DomeLight) or t == "DomeLight_1":
                domes.append(prim)
            elif t in _LIGHT_TYPES:
                lights.append(prim)
            elif t in _CONTAINER_TYPES:
                continue
            else:
                self.diag.append(f"skipped USD prim <{prim.GetPath()}>: type "
                                 f"'{t}' is not supported")
                it.PruneChildren()
        rs = settings[0] if settings else None
        sp = self.stage.GetMetadata("renderSettingsPrimPath") \
            if self.stage.HasMetadata("renderSettingsPrimPath") else ""
        if sp and self.stage.GetPrimAtPath(sp).IsA(UsdRender.Settings):
            rs = self.stage.GetPrimAtPath(sp)
        self.read_render(rs, cameras)
        for prim in meshes:
            self.read_instance(prim)
        for prim in lights:
            lt = self.read_light(prim)
            if lt is not None:
                self.snap.lights.append(lt)
        if domes:
            self.snap.world = self.read_world(domes[0])
            for d in domes[1:]:
                self.diag.append(f"skipped USD prim <{d.GetPath()}>: only one dome light "
                                 f"becomes the world")
        self.snap.diagnostics = self.diag
        self.snap.validate()
        return self.snap

    # ---- render settings and camera

    def read_render(self, rs: Usd.Prim | None, cameras: list[Usd.Prim]) -> None:
        r = self.snap.render
        r.frame = int(round(self.frame))
        r.fps = float(self.stage.GetTimeCodesPerSecond())
        cam_prim = None
        resolution = None
        if rs is not None:
            s = UsdRender.Settings(rs)
            targets = s.GetCameraRel().GetForwardedTargets()
            if targets and self.stage.GetPrimAtPath(targets[0]).IsA(UsdGeom.Camera):
                cam_prim = self.stage.GetPrimAtPath(targets[0])
            res = s.GetResolutionAttr().Get()
            if s.GetResolutionAttr().HasAuthoredValue() and res is not None:
                resolution = (int(res[0]), int(res[1]))
            par = s.GetPixelAspectRatioAttr().Get()
            if par:
                r.pixel_aspect_x, r.pixel_aspect_y = float(par), 1.0
        if cam_prim is None and cameras:
            cam_prim = cameras[0]
        for c in cameras:
            if c != cam_prim:
                self.diag.append(f"skipped camera <{c.GetPath()}>: the scene camera is "
                                 f"<{cam_prim.GetPath()}>")
        if cam_prim is None:
            self.diag.append(f"{self.path}: no camera; using a default one")
            if resolution:
                r.resolution_x, r.resolution_y = resolution
            return
        self.snap.camera = self.read_camera(cam_prim, resolution)

    def read_camera(self, prim: Usd.Prim, resolution: tuple[int, int] | None) -> Camera:
        uc = UsdGeom.Camera(prim)
        r = self.snap.render
        mm = _MM_PER_TENTH_METRE * self.mpu

        def length(attr: Usd.Attribute) -> float:
            # Authored values are tenths of a scene unit; the schema fallbacks are in mm.
            v = float(attr.Get(self.time))
            return v * mm if attr.HasAuthoredValue() else v

        cam = Camera(name=self.blender_name(prim, "object_name") or prim.GetName())
        ortho = uc.GetProjectionAttr().Get(self.time) == UsdGeom.Tokens.orthographic
        lens = length(uc.GetFocalLengthAttr())
        hap = length(uc.GetHorizontalApertureAttr())
        vap = length(uc.GetVerticalApertureAttr())
        if not (lens > 0 and hap > 0 and vap > 0) or not all(map(math.isfinite,
                                                                  (lens, hap, vap))):
            raise self.err(prim, f"camera focal length {lens} mm or aperture {hap} x {vap} "
                                 f"mm is not positive")
        hoff = float(uc.GetHorizontalApertureOffsetAttr().Get(self.time)) * mm
        voff = float(uc.GetVerticalApertureOffsetAttr().Get(self.time)) * mm
        if resolution:
            r.resolution_x, r.resolution_y = resolution
        else:
            r.resolution_x = 1920
            r.resolution_y = max(1, int(round(1920 * vap / hap)))
        cam.lens = lens
        cam.sensor_width, cam.sensor_height = hap, vap
        cam.sensor_fit = "AUTO" if hap >= vap else "VERTICAL"
        fit = hap if hap >= vap else vap
        if ortho:
            cam.type = "ORTHO"
            # tenths of a unit -> metres; in mm-equivalent terms fit is already scaled
            cam.ortho_scale = fit / 1000.0
        cam.shift_x, cam.shift_y = hoff / fit, voff / fit
        clip = uc.GetClippingRangeAttr().Get(self.time)
        cam.clip_start, cam.clip_end = float(clip[0]) * self.mpu, float(clip[1]) * self.mpu
        fstop = float(uc.GetFStopAttr().Get(self.time))
        cam.dof.use = fstop > 0.0
        if fstop > 0.0:
            cam.dof.fstop = fstop
        if uc.GetFocusDistanceAttr().HasAuthoredValue():
            cam.dof.focus_distance = float(uc.GetFocusDistanceAttr().Get(self.time)) * self.mpu
        so, sc_ = uc.GetShutterOpenAttr(), uc.GetShutterCloseAttr()
        if so.HasAuthoredValue() or sc_.HasAuthoredValue():
            lo, hi = float(so.Get(self.time)), float(sc_.Get(self.time))
            if hi > lo:
                r.use_motion_blur = True
                cam.shutter = hi - lo
                cam.shutter_position = "START" if lo == 0 else ("END" if hi == 0 else "CENTER")
                if cam.shutter_position == "CENTER" and not math.isclose(lo, -hi):
                    self.diag.append(f"camera <{prim.GetPath()}>: shutter [{lo}, {hi}] is "
                                     f"not centred, start or end; read as centred")
                self.shutter = cam.shutter_interval(True)
        cam.motion_times, cam.motion_matrices = self.motion(prim, unscale=True)
        cam.matrix_world = self.world_matrix(prim) @ self.unscale
        return cam

    # ---- meshes and instances

    def geometry_key(self, prim: Usd.Prim) -> Any:
        """Equal for prims whose geometry comes from the same specs (references)."""
        if prim.IsInstanceProxy():
            return ("prototype", str(prim.GetPrimInPrototype().GetPath()))
        parts = []
        for p in [prim] + [c for c in prim.GetChildren() if c.IsA(UsdGeom.Subset)]:
            for a in p.GetAuthoredAttributes():
                n = a.GetName()
                if n.startswith(("xformOp", "userProperties:", f"{_NS}:")) or \
                        n in ("xformOpOrder", "visibility", "purpose"):
                    continue
                stack = a.GetPropertyStack(self.time)
                if stack:
                    parts.append((str(p.GetPath().MakeRelativePath(prim.GetPath())), n,
                                  stack[0].layer.identifier, str(stack[0].path)))
        return ("specs", tuple(sorted(parts)))

    def read_instance(self, prim: Usd.Prim) -> None:
        key = self.geometry_key(prim)
        known = self.mesh_keys.get(key)
        if known is None:
            mesh, subsets, uncovered = self.read_mesh(prim)
            name = _unique_key(self.blender_name(prim, "data_name") or prim.GetName(),
                               self.snap.meshes)
            self.snap.meshes[name] = mesh
            known = self.mesh_keys[key] = (name, uncovered, len(subsets))
        name, uncovered, n_subsets = known
        binding = UsdShade.MaterialBindingAPI(prim)
        materials = []
        if n_subsets:
            for sub in binding.GetMaterialBindSubsets():
                materials.append(self.bound_material(sub.GetPrim()))
            if uncovered:
                materials.append(self.bound_material(prim))
        else:
            materials.append(self.bound_material(prim))
        if not any(materials):
            materials = []
        obj = self.blender_name(prim, "object_name") or prim.GetName()
        used = {i.name for i in self.snap.instances}
        inst_name = obj if obj not in used else _unique_key(str(prim.GetPath()), used)
        times, mats = self.motion(prim)
        self.snap.instances.append(Instance(
            name=inst_name, object_name=obj, mesh=name, object_id=len(self.snap.instances) + 1,
            matrix_world=self.world_matrix(prim), motion_times=times, motion_matrices=mats,
            materials=materials, is_instance=prim.IsInstanceProxy()))
        self.instance_paths.append((str(prim.GetPath()), obj))

    def read_mesh(self, prim: Usd.Prim) -> tuple[Mesh, list[np.ndarray], bool]:
        um = UsdGeom.Mesh(prim)
        t = self.time
        pts = um.GetPointsAttr().Get(t)
        points = np.array(pts if pts is not None else [], dtype=np.float32).reshape(-1, 3)
        counts = np.array(um.GetFaceVertexCountsAttr().Get(t) or [], dtype=np.int64)
        idx = np.array(um.GetFaceVertexIndicesAttr().Get(t) or [], dtype=np.int64)
        where = str(prim.GetPath())
        if counts.sum() != len(idx):
            raise self.err(prim, f"faceVertexCounts add up to {int(counts.sum())} but "
                                 f"faceVertexIndices has {len(idx)} entries")
        if counts.size and counts.min() < 3:
            f = int(np.flatnonzero(counts < 3)[0])
            raise self.err(prim, f"face {f} has {int(counts[f])} vertices (at least 3 needed)")
        _check_geometry(where, points, idx)
        if um.GetPointsAttr().ValueMightBeTimeVarying():
            self.diag.append(f"mesh <{where}>: deforming points read at frame {self.frame:g} "
                             f"(deformation motion blur is not supported)")
        # Fan triangulation in corner indices: face f, corners start[f] + (0, j+1, j+2).
        ntri = counts - 2
        face_of_tri = np.repeat(np.arange(len(counts)), ntri)
        start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        first_tri = np.concatenate([[0], np.cumsum(ntri)[:-1]]).astype(np.int64)
        j = np.arange(int(ntri.sum())) - np.repeat(first_tri, ntri)
        s = start[face_of_tri]
        corners = np.stack([s, s + j + 1, s + j + 2], axis=1) if len(j) else \
            np.zeros((0, 3), np.int64)
        if um.GetOrientationAttr().Get(t) == UsdGeom.Tokens.leftHanded:
            corners = corners[:, [0, 2, 1]]  # Blender's front faces wind counter-clockwise
        tris = idx[corners].astype(np.int32) if len(corners) else np.zeros((0, 3), np.int32)
        n_tri = len(tris)

        def spread(val: Any, interp: str, k: int, what: str) -> np.ndarray | None:
            """Values with a USD interpolation, as (T, 3, n) per triangle corner."""
            if val is None:
                return None
            arr = np.array(val, dtype=np.float32)
            arr = arr.reshape(len(arr), -1) if arr.ndim else arr.reshape(1, 1)
            if k > 1:
                arr = arr.reshape(-1, arr.shape[1] * k)
            need = {UsdGeom.Tokens.constant: 1, UsdGeom.Tokens.uniform: len(counts),
                    UsdGeom.Tokens.vertex: len(points), UsdGeom.Tokens.varying: len(points),
                    UsdGeom.Tokens.faceVarying: len(idx)}.get(interp)
            if need is None or len(arr) < need:
                raise self.err(prim, f"primvar '{what}' has {len(arr)} {interp} values, "
                                     f"expected {need}")
            if interp == UsdGeom.Tokens.constant:
                out = np.broadcast_to(arr[0], (n_tri, 3, arr.shape[1]))
            elif interp == UsdGeom.Tokens.uniform:
                out = np.broadcast_to(arr[face_of_tri][:, None, :], (n_tri, 3, arr.shape[1]))
            elif interp == UsdGeom.Tokens.faceVarying:
                out = arr[corners]
            else:
                out = arr[tris]
            return np.ascontiguousarray(out, dtype=np.float32).reshape(n_tri, 3, arr.shape[1])

        def per_corner(pv: UsdGeom.Primvar, what: str) -> np.ndarray | None:
            # ComputeFlattened applies the primvar's indices, if it has any.
            return spread(pv.ComputeFlattened(t), pv.GetInterpolation(), pv.GetElementSize(),
                          what)

        pvs = UsdGeom.PrimvarsAPI(prim)
        normals = None
        npv = pvs.GetPrimvar("normals")
        if npv and npv.HasAuthoredValue():
            normals = per_corner(npv, "normals")
        elif um.GetNormalsAttr().HasAuthoredValue():
            normals = spread(um.GetNormalsAttr().Get(t), um.GetNormalsInterpolation(), 1,
                             "normals")
        if normals is None or normals.shape[2] != 3:
            normals = _flat_normals(points, tris)
        mesh = Mesh(name=self.blender_name(prim, "data_name") or prim.GetName(),
                    positions=points, triangles=tris, corner_normals=normals,
                    material_index=np.zeros(n_tri, np.int32))
        for pv in pvs.GetPrimvarsWithValues():
            name = pv.GetPrimvarName()
            tn = pv.GetTypeName()
            if name in ("normals",) or str(name).startswith(f"{_NS}:"):
                continue
            role = tn.role
            scalar = str(tn.scalarType)
            data = None
            if role == Sdf.ValueRoleNames.TextureCoordinate or (
                    scalar in ("float2", "double2", "half2") and name in ("st", "uv")):
                data = per_corner(pv, name)
                if data is not None:
                    mesh.uv_maps[name] = data[:, :, :2].copy()
                continue
            domain = {UsdGeom.Tokens.vertex: "POINT", UsdGeom.Tokens.varying: "POINT",
                      UsdGeom.Tokens.uniform: "FACE"}.get(pv.GetInterpolation(), "CORNER")
            if role == Sdf.ValueRoleNames.Color and scalar in ("color3f", "color4f", "color3d",
                                                               "color4d", "color3h", "color4h"):
                data = per_corner(pv, name)
                if data is None:
                    continue
                if data.shape[2] == 3:
                    data = np.concatenate([data, np.ones((n_tri, 3, 1), np.float32)], axis=2)
                mesh.color_attributes[name] = Attribute(name, "FLOAT_COLOR", domain, data)
                continue
            data_type = {"float": "FLOAT", "double": "FLOAT", "half": "FLOAT", "int": "INT",
                         "bool": "BOOLEAN", "float2": "FLOAT2", "double2": "FLOAT2",
                         "float3": "FLOAT_VECTOR", "double3": "FLOAT_VECTOR",
                         "vector3f": "FLOAT_VECTOR", "normal3f": "FLOAT_VECTOR",
                         "point3f": "FLOAT_VECTOR"}.get(scalar)
            if data_type is None:
                continue
            data = per_corner(pv, name)
            if data is not None:
                mesh.attributes[name] = Attribute(name, data_type, domain, data)
        if mesh.uv_maps:
            main = "st" if "st" in mesh.uv_maps else next(iter(mesh.uv_maps))
            mesh.active_uv = mesh.render_uv = main
        if mesh.color_attributes:
            mesh.active_color = mesh.render_color = next(iter(mesh.color_attributes))
        # Material slots: one per materialBind subset, then one for faces in none.
        subsets = [np.array(s.GetIndicesAttr().Get(t) or [], dtype=np.int64)
                   for s in UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets()]
        uncovered = False
        if subsets:
            slot = np.full(len(counts), -1, np.int64)
            for i, ind in enumerate(subsets):
                if ind.size and (ind.min() < 0 or ind.max() >= len(counts)):
                    raise self.err(prim, f"GeomSubset {i} indexes face {int(ind.max())} "
                                         f"of {len(counts)}")
                slot[ind] = i
            uncovered = bool(np.any(slot < 0))
            slot[slot < 0] = len(subsets)
            mesh.material_index = slot[face_of_tri].astype(np.int32)
        return mesh, subsets, uncovered

    # ---- materials

    def bound_material(self, prim: Usd.Prim) -> str:
        mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        if not mat:
            return ""
        p = str(mat.GetPath())
        if p not in self.material_keys:
            self.material_keys[p] = self.read_material(mat)
        return self.material_keys[p]

    def read_material(self, mat: UsdShade.Material) -> str:
        prim = mat.GetPrim()
        name = _unique_key(self.blender_name(prim, "data_name") or prim.GetName(),
                           self.snap.materials)
        tree = NodeTree(name=name, nodes=[_principled(), _material_output()])
        _link(tree, "Principled BSDF", "BSDF", "Material Output", "Surface")
        out = Material(name=name, node_tree=tree)
        shader = mat.ComputeSurfaceSource()[0]
        if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
            self.diag.append(f"material <{prim.GetPath()}>: no UsdPreviewSurface surface; "
                             f"using a default Principled BSDF")
            self.snap.materials[name] = out
            return name
        p = tree.node("Principled BSDF")
        textures: dict[str, str] = {}

        def source(inp_name: str, fallback: Any) -> tuple[Any, UsdShade.Shader | None, str]:
            """Value of a preview input, or the UsdUVTexture and output feeding it."""
            inp = shader.GetInput(inp_name)
            if not inp:
                return fallback, None, ""
            for a in inp.GetValueProducingAttributes():
                if UsdShade.Utils.GetType(a.GetName()) == UsdShade.AttributeType.Output:
                    src = UsdShade.Shader(a.GetPrim())
                    if src and src.GetIdAttr().Get() == "UsdUVTexture":
                        return fallback, src, UsdShade.Utils.GetBaseNameAndType(a.GetName())[0]
                    self.diag.append(f"material <{prim.GetPath()}>: input {inp_name} is "
                                     f"driven by an unsupported shader <{a.GetPrim().GetPath()}>"
                                     f"; using its value")
                    return fallback, None, ""
                v = a.Get(self.time)
                return (fallback if v is None else v), None, ""
            v = inp.Get(self.time)
            return (fallback if v is None else v), None, ""

        def texture(tex: UsdShade.Shader, color: bool) -> str:
            key = str(tex.GetPath())
            if key not in textures:
                textures[key] = self.read_texture(prim, tree, tex, color)
            return textures[key]

        diffuse, tex, _ = source("diffuseColor", (0.18, 0.18, 0.18))
        rgb = _rgb(diffuse, (0.18, 0.18, 0.18))
        _set_input(p, "Base Color", rgb + (1.0,))
        if tex is not None:
            _link(tree, texture(tex, True), "Color", "Principled BSDF", "Base Color")
        for usd, blender, fb in (("roughness", "Roughness", 0.5), ("metallic", "Metallic", 0.0),
                                 ("ior", "IOR", 1.5), ("clearcoat", "Coat Weight", 0.0),
                                 ("clearcoatRoughness", "Coat Roughness", 0.01)):
            v, tex_, _ = source(usd, fb)
            _set_input(p, blender, _f(v, fb))
            if tex_ is not None:
                self.diag.append(f"material <{prim.GetPath()}>: texture on {usd} ignored; "
                                 f"using {fb}")
        opacity, tex, out_name = source("opacity", 1.0)
        _set_input(p, "Alpha", _f(opacity, 1.0))
        if tex is not None:
            if out_name == "a":
                _link(tree, texture(tex, False), "Alpha", "Principled BSDF", "Alpha")
            else:
                self.diag.append(f"material <{prim.GetPath()}>: opacity from texture output "
                                 f"'{out_name}' ignored")
        emissive, tex, _ = source("emissiveColor", (0.0, 0.0, 0.0))
        e = _rgb(emissive, (0.0, 0.0, 0.0))
        if tex is not None:
            _link(tree, texture(tex, True), "Color", "Principled BSDF", "Emission Color")
            _set_input(p, "Emission Strength", 1.0)
        elif any(c != 0.0 for c in e):
            _set_input(p, "Emission Color", e + (1.0,))
            _set_input(p, "Emission Strength", 1.0)
        _, tex, _ = source("normal", None)
        if tex is not None:
            self.diag.append(f"material <{prim.GetPath()}>: normal map ignored")
        if int(_f(source("useSpecularWorkflow", 0)[0], 0)):
            self.diag.append(f"material <{prim.GetPath()}>: specular workflow read as "
                             f"metallic/roughness")
        out.diffuse_color = rgb + (1.0,)
        out.roughness = _f(p.input("Roughness").default, 0.5)
        out.metallic = _f(p.input("Metallic").default, 0.0)
        self.snap.materials[name] = out
        return name

    def read_texture(self, mat_prim: Usd.Prim, tree: NodeTree, tex: UsdShade.Shader,
                     color: bool) -> str:
        """Add an Image Texture node (and a UV Map node when needed) for a UsdUVTexture."""
        where = f"material <{mat_prim.GetPath()}>"
        f = tex.GetInput("file")
        asset = f.Get(self.time) if f else None
        raw = asset.path if asset is not None else ""
        resolved = asset.resolvedPath if asset is not None else ""
        wrap = str(tex.GetInput("wrapS").Get(self.time) or "useMetadata") \
            if tex.GetInput("wrapS") else "useMetadata"
        cs = str(tex.GetInput("sourceColorSpace").Get(self.time) or "auto") \
            if tex.GetInput("sourceColorSpace") else "auto"
        for extra in ("scale", "bias"):
            inp = tex.GetInput(extra)
            if inp and inp.Get(self.time) is not None and tuple(inp.Get(self.time)) != (
                    (1.0,) * 4 if extra == "scale" else (0.0,) * 4):
                self.diag.append(f"{where}: texture <{tex.GetPath()}> {extra} ignored")
        file_key = resolved or raw
        img_key = self.image_keys.get(file_key)
        if img_key is None:
            name = _unique_key(os.path.basename(raw.rstrip("]").split("[")[-1]) or
                               tex.GetPrim().GetName(), self.snap.images)
            img = Image(name=name,
                        colorspace="sRGB" if cs == "sRGB" or (cs == "auto" and color)
                        else "Non-Color")
            if "[" in resolved:  # inside a USDZ package: keep the bytes
                try:
                    data = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
                    img.packed_data = bytes(memoryview(data.GetBuffer())) if data else None
                except Exception as exc:  # noqa: BLE001 - any resolver failure: report it
                    self.diag.append(f"{where}: cannot read packaged texture {raw} ({exc})")
            else:
                img.filepath = resolved or (os.path.normpath(os.path.join(
                    os.path.dirname(os.path.abspath(self.path)), raw)) if raw else "")
                if raw and not resolved:
                    self.diag.append(f"{where}: texture file {raw} not found")
            img.file_format = os.path.splitext(raw.rstrip("]"))[1].lstrip(".").upper()
            self.snap.images[name] = img
            img_key = self.image_keys[file_key] = name
        node_name = _unique_key("Image Texture", {n.name for n in tree.nodes})
        tree.nodes.append(_image_node(node_name, img_key, _WRAP_TO_EXTENSION.get(wrap, "REPEAT")))
        st = tex.GetInput("st")
        for a in (st.GetValueProducingAttributes() if st else []):
            src = UsdShade.Shader(a.GetPrim())
            if UsdShade.Utils.GetType(a.GetName()) != UsdShade.AttributeType.Output or not src:
                continue
            sid = src.GetIdAttr().Get()
            if sid == "UsdTransform2d":
                self.diag.append(f"{where}: UV transform <{src.GetPath()}> ignored")
                inner = src.GetInput("in")
                prods = inner.GetValueProducingAttributes() if inner else []
                src = UsdShade.Shader(prods[0].GetPrim()) if prods else None
                sid = src.GetIdAttr().Get() if src else None
            if sid and str(sid).startswith("UsdPrimvarReader"):
                vn = src.GetInput("varname")
                varname = str(vn.Get(self.time) or "st") if vn else "st"
                if varname != "st":
                    uv_name = _unique_key("UV Map", {n.name for n in tree.nodes})
                    tree.nodes.append(_uv_node(uv_name, varname))
                    _link(tree, uv_name, "UV", node_name, "Vector")
        return node_name

    # ---- lights and world

    def read_light(self, prim: Usd.Prim) -> Light | None:
        t = prim.GetTypeName()
        api = UsdLux.LightAPI(prim)
        where = f"light <{prim.GetPath()}>"
        g = lambda a, fb: fb if a.Get(self.time) is None else a.Get(self.time)  # noqa: E731
        used = {lt.name for lt in self.snap.lights}
        name = self.blender_name(prim, "object_name") or prim.GetName()
        name = name if name not in used else _unique_key(str(prim.GetPath()), used)
        lt = Light(name=name, data_name=self.blender_name(prim, "data_name") or prim.GetName())
        intensity = float(g(api.GetIntensityAttr(), 1.0))
        lt.exposure = float(g(api.GetExposureAttr(), 0.0))
        lt.color = _rgb(g(api.GetColorAttr(), (1.0, 1.0, 1.0)), (1.0, 1.0, 1.0))
        normalize = bool(g(api.GetNormalizeAttr(), False))
        lt.diffuse_factor = float(g(api.GetDiffuseAttr(), 1.0))
        lt.specular_factor = float(g(api.GetSpecularAttr(), 1.0))
        if bool(g(api.GetEnableColorTemperatureAttr(), False)):
            # 6500 K is USD's white point (and what Blender 5.0.1 writes for every light,
            # temperature on or not): only other temperatures become Blender's.
            k = float(g(api.GetColorTemperatureAttr(), 6500.0))
            if k != 6500.0 and math.isfinite(k):
                lt.use_temperature, lt.temperature = True, k
                lt.temperature_color = blackbody_rgb(k)
        if not all(map(math.isfinite, (intensity, lt.exposure))):
            raise self.err(prim, f"light intensity {intensity} or exposure {lt.exposure} "
                                 f"is not finite")
        m = self.world_matrix(prim) @ self.unscale
        lt.matrix_world = m
        if t == "SphereLight":
            sl = UsdLux.SphereLight(prim)
            r = 0.0 if g(sl.GetTreatAsPointAttr(), False) else float(g(sl.GetRadiusAttr(), 0.5))
            lt.radius = r * self.mpu
            # normalize=1: power = pi * intensity (what Blender writes: W / pi);
            # otherwise the radiance is the intensity over a sphere of area 4 pi r^2.
            area = 4.0 * math.pi * lt.radius ** 2
            lt.energy = math.pi * intensity * (1.0 if normalize or area == 0 else area)
            lt.type = "POINT"
            if prim.HasAPI(UsdLux.ShapingAPI):
                sh = UsdLux.ShapingAPI(prim)
                lt.type = "SPOT"
                lt.spot_size = math.radians(2.0 * float(g(sh.GetShapingConeAngleAttr(), 90.0)))
                lt.spot_size = min(lt.spot_size, math.pi)
                lt.spot_blend = float(g(sh.GetShapingConeSoftnessAttr(), 0.0))
                if float(g(sh.GetShapingFocusAttr(), 0.0)) != 0.0:
                    self.diag.append(f"{where}: shaping focus ignored")
                if sh.GetShapingIesFileAttr().HasAuthoredValue():
                    self.diag.append(f"{where}: IES profile ignored")
        elif t in ("RectLight", "DiskLight"):
            lt.type = "AREA"
            lt.normalize = normalize
            lt.energy = math.pi * intensity
            if t == "RectLight":
                rl = UsdLux.RectLight(prim)
                w, h = float(g(rl.GetWidthAttr(), 1.0)), float(g(rl.GetHeightAttr(), 1.0))
                lt.shape = "SQUARE" if w == h else "RECTANGLE"
                lt.size, lt.size_y = w * self.mpu, h * self.mpu
                if rl.GetTextureFileAttr().HasAuthoredValue():
                    self.diag.append(f"{where}: light texture ignored")
            else:
                lt.shape = "DISK"
                lt.size = lt.size_y = 2.0 * float(g(UsdLux.DiskLight(prim).GetRadiusAttr(),
                                                    0.5)) * self.mpu
            if prim.HasAPI(UsdLux.ShapingAPI):
                self.diag.append(f"{where}: shaping of an area light ignored")
        elif t == "DistantLight":
            lt.type = "SUN"
            lt.energy = _SUN_INTENSITY_SCALE * intensity
            lt.angle = math.radians(_SUN_ANGLE_SCALE * float(g(UsdLux.DistantLight(prim)
                                                                 .GetAngleAttr(), 0.53)))
        if prim.HasAPI(UsdLux.ShadowAPI):
            lt.cast_shadow = bool(g(UsdLux.ShadowAPI(prim).GetShadowEnableAttr(), True))
        lt.receivers = self.link_set(api.GetLightLinkCollectionAPI(), lt.name, "lightLink")
        lt.blockers = self.link_set(api.GetShadowLinkCollectionAPI(), lt.name, "shadowLink")
        return lt

    def link_set(self, col: Usd.CollectionAPI, light: str, which: str) -> LinkSet | None:
        """A UsdLux link collection as a Blender link set (None: everything)."""
        authored = (col.GetIncludesRel().HasAuthoredTargets() or
                    col.GetExcludesRel().HasAuthoredTargets() or
                    col.GetIncludeRootAttr().HasAuthoredValue() or
                    col.GetExpansionRuleAttr().HasAuthoredValue() or
                    col.GetMembershipExpressionAttr().HasAuthoredValue())
        if not authored:
            return None
        query = col.ComputeMembershipQuery()
        inc, exc = [], []
        for p, obj in self.instance_paths:
            (inc if query.IsPathIncluded(Sdf.Path(p)) else exc).append(obj)
        inc = list(dict.fromkeys(inc))
        exc = [o for o in dict.fromkeys(exc) if o not in inc]
        if not exc:
            return None
        return LinkSet(collection=f"{light}.{which}", include=inc, exclude=exc)

    def read_world(self, prim: Usd.Prim) -> World:
        dome = UsdLux.DomeLight(prim)
        g = lambda a, fb: fb if a.Get(self.time) is None else a.Get(self.time)  # noqa: E731
        color = _rgb(g(dome.GetColorAttr(), (1.0, 1.0, 1.0)), (1.0, 1.0, 1.0))
        strength = float(g(dome.GetIntensityAttr(), 1.0)) * 2.0 ** float(
            g(dome.GetExposureAttr(), 0.0))
        name = self.blender_name(prim, "data_name") or prim.GetName()
        tree = NodeTree(name=name, nodes=[
            Node(name="Background", type="ShaderNodeBackground",
                 inputs=[_sock("Color", "RGBA", color + (1.0,)),
                         _sock("Strength", "VALUE", strength),
                         _sock("Weight", "VALUE", 0.0, False)],
                 outputs=[_sock("Background", "SHADER")]),
            Node(name="World Output", type="ShaderNodeOutputWorld",
                 inputs=[_sock("Surface", "SHADER"), _sock("Volume", "SHADER")],
                 settings={"is_active_output": True, "target": "ALL"})])
        _link(tree, "Background", "Background", "World Output", "Surface")
        asset = g(dome.GetTextureFileAttr(), None)
        if asset is not None and asset.path:
            img_name = _unique_key(os.path.basename(asset.path), self.snap.images)
            self.snap.images[img_name] = Image(
                name=img_name, colorspace="Linear Rec.709",
                filepath=asset.resolvedPath or os.path.normpath(os.path.join(
                    os.path.dirname(os.path.abspath(self.path)), asset.path)),
                file_format=os.path.splitext(asset.path)[1].lstrip(".").upper())
            tree.nodes.append(Node(
                name="Environment Texture", type="ShaderNodeTexEnvironment", image=img_name,
                inputs=[_sock("Vector", "VECTOR", (0.0, 0.0, 0.0))],
                outputs=[_sock("Color", "RGBA", (0.8, 0.8, 0.8, 1.0))],
                settings={"projection": "EQUIRECTANGULAR", "interpolation": "Linear"}))
            _link(tree, "Environment Texture", "Color", "Background", "Color")
        return World(name=name, color=color, strength=strength, node_tree=tree)


# Cycles' piecewise fit of the Planckian locus in linear Rec.709 (svm_math_blackbody_color_
# rec709): R and G are a/t + b*t + c, B is a cubic in t; segment i starts at _BB_KNOTS[i-1].
_BB_KNOTS = (965.0, 1167.0, 1449.0, 1902.0, 3315.0, 6365.0)
_BB_R = ((1.61919106e+03, -2.05010916e-03, 5.02995757e+00),
         (2.48845471e+03, -1.11330907e-03, 3.22621544e+00),
         (3.34143193e+03, -4.86551192e-04, 1.76486769e+00),
         (4.09461742e+03, -1.27446582e-04, 7.25731635e-01),
         (4.67028036e+03, 2.91258199e-05, 1.26703442e-01),
         (4.59509185e+03, 2.87495649e-05, 1.50345020e-01),
         (3.78717450e+03, 9.35907826e-06, 3.99075871e-01))
_BB_G = ((-4.88999748e+02, 6.04330754e-04, -7.55807526e-02),
         (-7.55994277e+02, 3.16730098e-04, 4.78306139e-01),
         (-1.02363977e+03, 1.20223470e-04, 9.36662319e-01),
         (-1.26571316e+03, 4.87340896e-06, 1.27054498e+00),
         (-1.42529332e+03, -4.01150431e-05, 1.43972784e+00),
         (-1.17554822e+03, -2.16378048e-05, 1.30408023e+00),
         (-5.00799571e+02, -4.59832026e-06, 1.09098763e+00))
_BB_B = ((5.96945309e-11, -4.85742887e-08, -9.70622247e-05, -4.07936148e-03),
         (2.40430366e-11, 5.55021075e-08, -1.98503712e-04, 2.89312858e-02),
         (-1.40949732e-11, 1.89878968e-07, -3.56632824e-04, 9.10767778e-02),
         (-3.61460868e-11, 2.84822009e-07, -4.93211319e-04, 1.56723440e-01),
         (-1.97075738e-11, 1.75359352e-07, -2.50542825e-04, -2.22783266e-02),
         (-1.61997957e-13, -1.64216008e-08, 3.86216271e-04, -7.38077418e-01),
         (6.72650283e-13, -2.73078809e-08, 4.24098264e-04, -7.52335691e-01))


def blackbody_rgb(kelvin: float) -> tuple[float, float, float]:
    """Blender's light ``temperature_color``: blackbody RGB (linear Rec.709), >= 0.

    Checked against bpy 5.0.1's ``Light.temperature_color`` in the Blender tests.
    """
    t = float(kelvin)
    if t >= 12000.0:
        rgb = (0.8262954810464208, 0.9945080501520986, 1.566307710274283)
    elif t < 800.0:
        rgb = (5.413294490189271, -0.20319390035873933, -0.0822535242887164)
    else:
        i = sum(t >= k for k in _BB_KNOTS)
        r, g, b = _BB_R[i], _BB_G[i], _BB_B[i]
        rgb = (r[0] / t + r[1] * t + r[2], g[0] / t + g[1] * t + g[2],
               ((b[0] * t + b[1]) * t + b[2]) * t + b[3])
    return tuple(max(0.0, c) for c in rgb)  # type: ignore[return-value]


def _flat_normals(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Per-corner face normals (counter-clockwise front faces), (0, 0, 1) if degenerate."""
    if not len(tris):
        return np.zeros((0, 3, 3), np.float32)
    p = points.astype(np.float64)[tris]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 0, n / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])
    return np.repeat(n[:, None, :], 3, axis=1).astype(np.float32)

