"""SceneSnapshot: the plain description of a scene that crosses from Blender.

Everything the compiler, the baker and the runtime know about a scene is in these
dataclasses.  They hold numpy arrays, plain Python scalars, strings, tuples, lists and
dicts only; nothing here refers to bpy, so a snapshot can be written to disk, sent to
another process, hashed and compared.

Units and conventions (Blender's, unchanged):

* Right-handed world space, Z up, metres.  Matrices are 4x4 ``float64`` numpy arrays
  that map column vectors (``p_world = M @ p_local``), as ``Object.matrix_world``.
* Cameras look down their local -Z axis with +Y up (Blender's camera frame).
* Angles are radians everywhere (spot size is the full cone angle, sun angle is the full
  angular diameter, area spread is the full angle).
* Light energy is Blender's: watts for point, spot and area lights, irradiance in W/m^2
  for suns.  Colours are scene-linear RGB (Rec.709 primaries, Blender's default).
* Times are in frames, relative to ``render.frame``; ``Camera.shutter`` and the motion
  samples follow Blender's "shutter" (fraction of a frame) and "motion blur position".
* Meshes are triangulated.  Per-corner data (split normals, UVs, tangents, colour
  attributes) is stored per triangle corner, shape ``(T, 3, k)``; positions are per
  vertex, shape ``(V, 3)`` ``float32``, indexed by ``triangles`` ``(T, 3)`` ``int32``.
* Materials are node trees as data: node ``type`` is the Blender ``bl_idname`` (for
  example ``ShaderNodeBsdfPrincipled``), sockets are addressed by their ``identifier``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

FORMAT_VERSION = 1

LIGHT_TYPES = ("POINT", "SPOT", "AREA", "SUN")
AREA_SHAPES = ("SQUARE", "RECTANGLE", "DISK", "ELLIPSE")
CAMERA_TYPES = ("PERSP", "ORTHO")
SENSOR_FITS = ("AUTO", "HORIZONTAL", "VERTICAL")
FILTER_TYPES = ("BOX", "GAUSSIAN", "BLACKMAN_HARRIS")


class SnapshotError(ValueError):
    """A snapshot is inconsistent; the message names the object and what is wrong."""


def _identity() -> np.ndarray:
    return np.eye(4, dtype=np.float64)


# --------------------------------------------------------------------------- render


@dataclass
class RenderSettings:
    """Output and film settings (``Scene.render``, ``Scene.cycles``, colour management)."""

    resolution_x: int = 1920
    resolution_y: int = 1080
    resolution_percentage: int = 100
    pixel_aspect_x: float = 1.0
    pixel_aspect_y: float = 1.0
    filter_type: str = "BLACKMAN_HARRIS"
    filter_width: float = 1.5
    film_transparent: bool = False
    view_transform: str = "Standard"
    look: str = "None"
    exposure: float = 0.0
    gamma: float = 1.0
    display_device: str = "sRGB"
    frame: int = 1
    fps: float = 24.0
    samples: int = 64
    use_motion_blur: bool = False

    @property
    def width(self) -> int:
        """Output width in pixels after the resolution percentage."""
        return max(1, int(self.resolution_x * self.resolution_percentage // 100))

    @property
    def height(self) -> int:
        """Output height in pixels after the resolution percentage."""
        return max(1, int(self.resolution_y * self.resolution_percentage // 100))


# --------------------------------------------------------------------------- camera


@dataclass
class DepthOfField:
    """Thin-lens depth of field (``Camera.dof``); aperture as an f-stop, as Blender."""

    use: bool = False
    focus_distance: float = 10.0
    fstop: float = 2.8
    blades: int = 0
    rotation: float = 0.0
    ratio: float = 1.0


@dataclass
class Camera:
    """The scene camera.  ``motion_matrices`` are world transforms at ``motion_times``."""

    name: str = "Camera"
    type: str = "PERSP"
    matrix_world: np.ndarray = field(default_factory=_identity)
    lens: float = 50.0  # focal length, mm
    sensor_width: float = 36.0  # mm
    sensor_height: float = 24.0  # mm
    sensor_fit: str = "AUTO"
    ortho_scale: float = 6.0
    shift_x: float = 0.0
    shift_y: float = 0.0
    clip_start: float = 0.1
    clip_end: float = 1000.0
    dof: DepthOfField = field(default_factory=DepthOfField)
    shutter: float = 0.5  # fraction of a frame
    shutter_position: str = "CENTER"  # CENTER, START, END
    motion_times: np.ndarray = field(default_factory=lambda: np.zeros(1))
    motion_matrices: np.ndarray = field(default_factory=lambda: _identity()[None])

    def shutter_interval(self, use_motion_blur: bool) -> tuple[float, float]:
        """Shutter open and close, in frames relative to the current frame."""
        if not use_motion_blur:
            return (0.0, 0.0)
        if self.shutter_position == "START":
            return (0.0, self.shutter)
        if self.shutter_position == "END":
            return (-self.shutter, 0.0)
        return (-0.5 * self.shutter, 0.5 * self.shutter)

    def fov(self, aspect: float) -> tuple[float, float]:
        """Horizontal and vertical field of view (radians) for an image aspect w/h."""
        w, h = self.view_plane_size(aspect)
        if self.type == "ORTHO":
            return (0.0, 0.0)
        return (2.0 * math.atan(0.5 * w), 2.0 * math.atan(0.5 * h))

    def view_plane_size(self, aspect: float) -> tuple[float, float]:
        """Width and height of the view plane at distance 1 (or in world units, ortho)."""
        fit = self.sensor_fit
        if fit == "AUTO":
            fit = "HORIZONTAL" if aspect >= 1.0 else "VERTICAL"
            sensor = self.sensor_width
        else:
            sensor = self.sensor_width if fit == "HORIZONTAL" else self.sensor_height
        size = self.ortho_scale if self.type == "ORTHO" else sensor / self.lens
        if fit == "HORIZONTAL":
            return (size, size / aspect)
        return (size * aspect, size)


# --------------------------------------------------------------------------- geometry


@dataclass
class Attribute:
    """A generic per-corner attribute (colour attributes and named attributes)."""

    name: str
    data_type: str  # FLOAT, FLOAT_VECTOR, FLOAT_COLOR, BYTE_COLOR, FLOAT2, INT, BOOLEAN
    domain: str  # the domain it had in Blender (POINT, CORNER, FACE); data is per corner
    data: np.ndarray  # (T, 3, k) float32


@dataclass
class Mesh:
    """A triangulated mesh after modifiers, in object space."""

    name: str
    positions: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (T, 3) int32
    corner_normals: np.ndarray  # (T, 3, 3) float32, split normals
    material_index: np.ndarray  # (T,) int32, index into the instance's material slots
    uv_maps: dict[str, np.ndarray] = field(default_factory=dict)  # (T, 3, 2) float32
    active_uv: str = ""
    render_uv: str = ""
    tangents: dict[str, np.ndarray] = field(default_factory=dict)  # (T, 3, 4): xyz, sign
    color_attributes: dict[str, Attribute] = field(default_factory=dict)
    active_color: str = ""
    render_color: str = ""  # the render (default) colour attribute, as Cycles uses
    attributes: dict[str, Attribute] = field(default_factory=dict)
    texspace_location: tuple[float, float, float] = (0.0, 0.0, 0.0)
    texspace_size: tuple[float, float, float] = (1.0, 1.0, 1.0)
    # Positions of the undeformed mesh (before modifiers) per vertex, when they differ:
    # Cycles' generated coordinates use them.  None means "same as positions".
    orco: np.ndarray | None = None

    @property
    def triangle_count(self) -> int:
        """Number of triangles."""
        return int(self.triangles.shape[0])


@dataclass
class LinkSet:
    """A light- or shadow-linking collection: object names with include/exclude state.

    Blender semantics: if any object is INCLUDE, only included objects are linked;
    EXCLUDE entries are removed.  ``None`` in a light means "everything".
    """

    collection: str
    include: list[str] = field(default_factory=list)
    exclude: list[str] = field(default_factory=list)

    def contains(self, object_name: str) -> bool:
        """Whether an object is linked (receives light, or blocks it)."""
        if object_name in self.exclude:
            return False
        if self.include:
            return object_name in self.include
        return True


@dataclass
class Instance:
    """One placed copy of a mesh (a real object or a depsgraph instance)."""

    name: str  # unique within the snapshot
    object_name: str  # the Blender object it comes from (shadow/light linking use it)
    mesh: str  # key into SceneSnapshot.meshes
    object_id: int
    matrix_world: np.ndarray = field(default_factory=_identity)
    motion_times: np.ndarray = field(default_factory=lambda: np.zeros(1))
    motion_matrices: np.ndarray = field(default_factory=lambda: _identity()[None])
    materials: list[str] = field(default_factory=list)  # slot -> material name ("" none)
    visible_camera: bool = True
    cast_shadow: bool = True
    visible_diffuse: bool = True
    visible_glossy: bool = True
    holdout: bool = False
    visible_transmission: bool = True
    is_instance: bool = False
    parent: str = ""  # instancer object for depsgraph instances
    pass_index: int = 0
    color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    random: float = 0.0  # Object Info "Random", as Cycles computes it from the name hash
    lightgroup: str = ""

    @property
    def has_motion(self) -> bool:
        """Whether the transform changes over the shutter."""
        m = self.motion_matrices
        return m.shape[0] > 1 and not np.allclose(m, m[:1], rtol=0.0, atol=1e-9)


# --------------------------------------------------------------------------- shading


@dataclass
class Socket:
    """A node socket: identifier (stable), name (UI), type and default value."""

    identifier: str
    name: str
    type: str  # VALUE, INT, BOOLEAN, VECTOR, RGBA, SHADER, STRING, MENU, ...
    default: Any = None  # float, int, bool, str, tuple of floats, or None
    enabled: bool = True
    linked: bool = False


@dataclass
class Node:
    """A shader node as data.  ``settings`` holds the node's own properties."""

    name: str
    type: str  # bl_idname
    label: str = ""
    mute: bool = False
    inputs: list[Socket] = field(default_factory=list)
    outputs: list[Socket] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)
    group: str = ""  # for group nodes: key into SceneSnapshot.node_groups
    image: str = ""  # for image/environment textures: key into SceneSnapshot.images
    parent: str = ""  # frame node it sits in (layout only)

    def input(self, key: str) -> Socket:
        """Input socket by identifier, or by name when no identifier matches."""
        for s in self.inputs:
            if s.identifier == key:
                return s
        for s in self.inputs:
            if s.name == key:
                return s
        raise KeyError(f"node '{self.name}' ({self.type}) has no input '{key}'")

    def output(self, key: str) -> Socket:
        """Output socket by identifier, or by name when no identifier matches."""
        for s in self.outputs:
            if s.identifier == key:
                return s
        for s in self.outputs:
            if s.name == key:
                return s
        raise KeyError(f"node '{self.name}' ({self.type}) has no output '{key}'")


@dataclass
class Link:
    """A link between two sockets, by node name and socket identifier."""

    from_node: str
    from_socket: str
    to_node: str
    to_socket: str
    muted: bool = False
    valid: bool = True


@dataclass
class InterfaceSocket:
    """A node group's interface socket (its inputs and outputs)."""

    identifier: str
    name: str
    in_out: str  # INPUT or OUTPUT
    type: str
    default: Any = None
    min_value: float | None = None
    max_value: float | None = None


@dataclass
class NodeTree:
    """A shader node tree (material, light, world or node group)."""

    name: str
    nodes: list[Node] = field(default_factory=list)
    links: list[Link] = field(default_factory=list)
    interface: list[InterfaceSocket] = field(default_factory=list)

    def node(self, name: str) -> Node:
        """Node by name."""
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"node tree '{self.name}' has no node '{name}'")

    def links_to(self, node: str, socket: str) -> list[Link]:
        """Links arriving at one input socket."""
        return [ln for ln in self.links if ln.to_node == node and ln.to_socket == socket]


@dataclass
class Image:
    """An image a texture node refers to.  Packed images carry their file bytes."""

    name: str
    filepath: str = ""  # absolute path, "" when generated or packed without a path
    source: str = "FILE"  # FILE, GENERATED, SEQUENCE, TILED, MOVIE
    colorspace: str = "sRGB"  # colour space name (sRGB, Non-Color, Linear Rec.709, ...)
    alpha_mode: str = "STRAIGHT"
    size: tuple[int, int] = (0, 0)
    file_format: str = ""
    packed_data: bytes | None = None  # the packed file, as Blender stores it
    pixels: np.ndarray | None = None  # (H, W, 4) float32 for generated images only
    # (Blender's row order: row 0 is the bottom of the image)


@dataclass
class Material:
    """A material: its node tree (``None`` when it uses no nodes) and fallbacks."""

    name: str
    node_tree: NodeTree | None = None
    diffuse_color: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    roughness: float = 0.4
    metallic: float = 0.0
    pass_index: int = 0
    blend_method: str = "DITHERED"  # surface_render_method: DITHERED or BLENDED
    use_backface_culling: bool = False


@dataclass
class Light:
    """A light object with its light data.  Energy in W (W/m^2 for suns)."""

    name: str  # object name (what --set addresses)
    data_name: str = ""
    type: str = "POINT"
    matrix_world: np.ndarray = field(default_factory=_identity)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    energy: float = 10.0
    exposure: float = 0.0  # Blender 4.x light exposure (stops), multiplies energy by 2^x
    normalize: bool = True  # area lights: power independent of size (Blender 4.x)
    radius: float = 0.1  # shadow_soft_size, for point and spot
    use_soft_falloff: bool = True
    spot_size: float = math.radians(45.0)
    spot_blend: float = 0.15
    shape: str = "SQUARE"
    size: float = 0.25
    size_y: float = 0.25
    spread: float = math.pi
    angle: float = math.radians(0.526)  # sun angular diameter
    cast_shadow: bool = True
    diffuse_factor: float = 1.0
    specular_factor: float = 1.0
    transmission_factor: float = 1.0
    # Blender 4.x+ colour temperature: when on, the emitted colour is
    # color * temperature_color (Blender's blackbody RGB for the temperature, scene linear).
    use_temperature: bool = False
    temperature: float = 6500.0  # kelvin
    temperature_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    # Object ray visibility (Cycles): which BSDF components the light reaches directly.
    visible_camera: bool = True
    visible_diffuse: bool = True
    visible_glossy: bool = True
    visible_transmission: bool = True
    node_tree: NodeTree | None = None
    receivers: LinkSet | None = None  # light linking
    blockers: LinkSet | None = None  # shadow linking
    lightgroup: str = ""

    @property
    def location(self) -> np.ndarray:
        """World-space position."""
        return np.asarray(self.matrix_world[:3, 3], dtype=np.float64)

    @property
    def direction(self) -> np.ndarray:
        """World-space emission axis (the light's local -Z), normalised."""
        d = -np.asarray(self.matrix_world[:3, 2], dtype=np.float64)
        n = np.linalg.norm(d)
        return d / n if n > 0 else np.array([0.0, 0.0, -1.0])


@dataclass
class World:
    """The world: background colour and strength, and its node tree when it has one."""

    name: str = "World"
    color: tuple[float, float, float] = (0.05, 0.05, 0.05)
    strength: float = 1.0
    node_tree: NodeTree | None = None


# --------------------------------------------------------------------------- snapshot


def plain_digest(obj: Any) -> str:
    """SHA-256 of any snapshot object's plain form (its JSON tree, then its arrays with
    dtype and shape): the same content gives the same digest in every process."""
    arrays: dict[str, np.ndarray] = {}
    tree = _to_plain(obj, arrays)
    h = hashlib.sha256()
    h.update(json.dumps(tree, sort_keys=True, separators=(",", ":")).encode())
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


@dataclass
class SceneSnapshot:
    """A whole scene at one frame: the only thing that crosses from Blender."""

    name: str = "Scene"
    source: str = ""  # the file it came from
    render: RenderSettings = field(default_factory=RenderSettings)
    camera: Camera = field(default_factory=Camera)
    meshes: dict[str, Mesh] = field(default_factory=dict)
    instances: list[Instance] = field(default_factory=list)
    materials: dict[str, Material] = field(default_factory=dict)
    node_groups: dict[str, NodeTree] = field(default_factory=dict)
    images: dict[str, Image] = field(default_factory=dict)
    lights: list[Light] = field(default_factory=list)
    world: World | None = None
    diagnostics: list[str] = field(default_factory=list)  # export warnings

    # ---- queries

    def light(self, name: str) -> Light:
        """Light by object name."""
        for lt in self.lights:
            if lt.name == name:
                return lt
        raise KeyError(f"scene '{self.name}' has no light '{name}'")

    def instance(self, name: str) -> Instance:
        """Instance by name."""
        for inst in self.instances:
            if inst.name == name:
                return inst
        raise KeyError(f"scene '{self.name}' has no instance '{name}'")

    @property
    def triangle_count(self) -> int:
        """Triangles over all instances (what the hider rasterises)."""
        return sum(self.meshes[i.mesh].triangle_count for i in self.instances)

    def summary(self) -> dict[str, Any]:
        """A small JSON-able description: counts, camera, lights, materials."""
        light_types: dict[str, int] = {}
        for lt in self.lights:
            light_types[lt.type] = light_types.get(lt.type, 0) + 1
        return {
            "name": self.name,
            "source": self.source,
            "resolution": [self.render.width, self.render.height],
            "frame": self.render.frame,
            "filter": [self.render.filter_type, self.render.filter_width],
            "camera": {
                "type": self.camera.type,
                "lens": self.camera.lens,
                "dof": self.camera.dof.use,
                "motion_blur": self.render.use_motion_blur,
            },
            "meshes": len(self.meshes),
            "instances": len(self.instances),
            "moving_instances": sum(1 for i in self.instances if i.has_motion),
            "triangles": self.triangle_count,
            "materials": sorted(self.materials),
            "images": sorted(self.images),
            "lights": len(self.lights),
            "light_types": light_types,
            "light_linking": sum(1 for lt in self.lights if lt.receivers is not None),
            "shadow_linking": sum(1 for lt in self.lights if lt.blockers is not None),
            "world": None if self.world is None else self.world.name,
            "diagnostics": list(self.diagnostics),
        }

    # ---- checks

    def validate(self) -> None:
        """Raise SnapshotError naming the object when something is inconsistent."""
        for key, mesh in self.meshes.items():
            try:
                _validate_mesh(key, mesh)
            except SnapshotError as exc:  # name the objects: that is what users see
                users = sorted({i.object_name for i in self.instances if i.mesh == key})
                if not users:
                    raise
                raise SnapshotError(f"object{'s' if len(users) > 1 else ''} "
                                    f"{', '.join(repr(u) for u in users)}: {exc}; fix the "
                                    f"mesh (or hide the object) and export again") from None
        ids: set[int] = set()
        names: set[str] = set()
        for inst in self.instances:
            if inst.mesh not in self.meshes:
                raise SnapshotError(f"instance '{inst.name}' refers to missing mesh '{inst.mesh}'")
            if inst.name in names:
                raise SnapshotError(f"instance name '{inst.name}' is not unique")
            names.add(inst.name)
            if inst.object_id in ids:
                raise SnapshotError(f"instance '{inst.name}': object id {inst.object_id} reused")
            ids.add(inst.object_id)
            _check_matrix(f"instance '{inst.name}'", inst.matrix_world)
            if inst.motion_matrices.shape != (len(inst.motion_times), 4, 4):
                raise SnapshotError(
                    f"instance '{inst.name}': motion_matrices has shape "
                    f"{inst.motion_matrices.shape}, expected ({len(inst.motion_times)}, 4, 4)"
                )
            for m in inst.materials:
                if m and m not in self.materials:
                    raise SnapshotError(f"instance '{inst.name}' uses missing material '{m}'")
        for lt in self.lights:
            if lt.type not in LIGHT_TYPES:
                raise SnapshotError(f"light '{lt.name}': unknown type '{lt.type}'")
            if lt.type == "AREA" and lt.shape not in AREA_SHAPES:
                raise SnapshotError(f"light '{lt.name}': unknown area shape '{lt.shape}'")
            _check_matrix(f"light '{lt.name}'", lt.matrix_world)
            for v, what in ((lt.energy, "energy"), (lt.radius, "radius"), (lt.size, "size"),
                            (lt.size_y, "size_y"), (lt.spot_size, "spot_size"),
                            (lt.spot_blend, "spot_blend"), (lt.angle, "angle"),
                            (lt.exposure, "exposure"), (lt.diffuse_factor, "diffuse_factor"),
                            (lt.specular_factor, "specular_factor"),
                            *((c, "color") for c in lt.color)):
                if not math.isfinite(v):
                    raise SnapshotError(f"light '{lt.name}': {what} is not finite ({v})")
        if self.camera.type not in CAMERA_TYPES:
            raise SnapshotError(f"camera '{self.camera.name}': unknown type '{self.camera.type}'")
        _check_matrix(f"camera '{self.camera.name}'", self.camera.matrix_world)
        if self.render.filter_type not in FILTER_TYPES:
            raise SnapshotError(f"render: unknown pixel filter '{self.render.filter_type}'")
        for mat in self.materials.values():
            if mat.node_tree is not None:
                _validate_tree(f"material '{mat.name}'", mat.node_tree, self)
        for name, tree in self.node_groups.items():
            _validate_tree(f"node group '{name}'", tree, self)

    # ---- serialisation

    def to_plain(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """A JSON-able tree plus the arrays it refers to by key."""
        arrays: dict[str, np.ndarray] = {}
        return _to_plain(self, arrays), arrays

    def content_hash(self) -> str:
        """SHA-256 of the snapshot's content (stable across processes and runs)."""
        return plain_digest(self)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the snapshot to one ``.lssnap`` file (a zip of JSON and .npy), atomically."""
        tree, arrays = self.to_plain()
        path = os.fspath(path)
        d = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(prefix=".snap-", dir=d)
        try:
            with os.fdopen(fd, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_STORED) as z:
                z.writestr("snapshot.json", json.dumps(
                    {"format": "lightspeed-snapshot", "version": FORMAT_VERSION, "scene": tree}))
                for key, a in arrays.items():
                    buf = io.BytesIO()
                    np.save(buf, a, allow_pickle=False)
                    z.writestr(f"arrays/{key}.npy", buf.getvalue())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @staticmethod
    def load(path: str | os.PathLike[str]) -> "SceneSnapshot":
        """Read a snapshot written by :meth:`save`."""
        try:
            with zipfile.ZipFile(path) as z:
                head = json.loads(z.read("snapshot.json"))
                if head.get("format") != "lightspeed-snapshot":
                    raise SnapshotError(f"{path}: not a Lightspeed snapshot")
                if head.get("version") != FORMAT_VERSION:
                    raise SnapshotError(
                        f"{path}: snapshot format {head.get('version')}, this build reads "
                        f"{FORMAT_VERSION}; export the scene again")
                arrays = {
                    n[len("arrays/"):-len(".npy")]: np.load(io.BytesIO(z.read(n)),
                                                          allow_pickle=False)
                    for n in z.namelist() if n.startswith("arrays/")
                }
        except (zipfile.BadZipFile, KeyError, json.JSONDecodeError) as exc:
            raise SnapshotError(f"{path}: corrupt snapshot ({exc})") from exc
        return _from_plain(SceneSnapshot, head["scene"], arrays)


# --------------------------------------------------------------------------- validation


def _check_matrix(what: str, m: np.ndarray) -> None:
    if np.shape(m) != (4, 4):
        raise SnapshotError(f"{what}: matrix has shape {np.shape(m)}, expected (4, 4)")
    if not np.all(np.isfinite(m)):
        raise SnapshotError(f"{what}: transform has NaN or Inf")


def _validate_mesh(key: str, mesh: Mesh) -> None:
    t = mesh.triangle_count
    v = mesh.positions.shape[0]
    if mesh.positions.ndim != 2 or mesh.positions.shape[1] != 3:
        raise SnapshotError(f"mesh '{key}': positions shape {mesh.positions.shape}")
    if mesh.triangles.shape != (t, 3):
        raise SnapshotError(f"mesh '{key}': triangles shape {mesh.triangles.shape}")
    if t and (mesh.triangles.min() < 0 or mesh.triangles.max() >= v):
        raise SnapshotError(f"mesh '{key}': triangle index out of range (0..{v - 1})")
    if not np.all(np.isfinite(mesh.positions)):
        raise SnapshotError(f"mesh '{key}': positions contain NaN or Inf")
    if mesh.corner_normals.shape != (t, 3, 3):
        raise SnapshotError(f"mesh '{key}': corner_normals shape {mesh.corner_normals.shape}")
    if mesh.material_index.shape != (t,):
        raise SnapshotError(f"mesh '{key}': material_index shape {mesh.material_index.shape}")
    for name, uv in mesh.uv_maps.items():
        if uv.shape != (t, 3, 2):
            raise SnapshotError(f"mesh '{key}': UV map '{name}' shape {uv.shape}")
    for name, tg in mesh.tangents.items():
        if tg.shape != (t, 3, 4):
            raise SnapshotError(f"mesh '{key}': tangents '{name}' shape {tg.shape}")
    for name, at in {**mesh.color_attributes, **mesh.attributes}.items():
        if at.data.ndim != 3 or at.data.shape[:2] != (t, 3):
            raise SnapshotError(f"mesh '{key}': attribute '{name}' shape {at.data.shape}")
    # Shading reads these at every sample: NaN or Inf would reach the image.
    for what, data in ([("corner normals", mesh.corner_normals)]
                       + [(f"UV map '{n}'", a) for n, a in mesh.uv_maps.items()]
                       + [(f"tangents '{n}'", a) for n, a in mesh.tangents.items()]):
        if not np.all(np.isfinite(data)):
            raise SnapshotError(f"mesh '{key}': {what} contain NaN or Inf")


def _validate_tree(what: str, tree: NodeTree, scene: SceneSnapshot) -> None:
    names = {n.name for n in tree.nodes}
    if len(names) != len(tree.nodes):
        raise SnapshotError(f"{what}: node names are not unique")
    for n in tree.nodes:
        if n.group and n.group not in scene.node_groups:
            raise SnapshotError(f"{what}: node '{n.name}' uses missing group '{n.group}'")
        if n.image and n.image not in scene.images:
            raise SnapshotError(f"{what}: node '{n.name}' uses missing image '{n.image}'")
    for ln in tree.links:
        if ln.from_node not in names or ln.to_node not in names:
            raise SnapshotError(
                f"{what}: link {ln.from_node}.{ln.from_socket} -> {ln.to_node}.{ln.to_socket} "
                f"names a missing node")


# --------------------------------------------------------------------------- plain form

_ARRAY_TAG = "__array__"
_BYTES_TAG = "__bytes__"
_TUPLE_TAG = "__tuple__"


def _to_plain(obj: Any, arrays: dict[str, np.ndarray], path: str = "s") -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _to_plain(getattr(obj, f.name), arrays, f"{path}.{f.name}")
                for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray):
        key = f"a{len(arrays):05d}"
        arrays[key] = obj
        return {_ARRAY_TAG: key}
    if isinstance(obj, bytes):
        key = f"a{len(arrays):05d}"
        arrays[key] = np.frombuffer(obj, dtype=np.uint8)
        return {_BYTES_TAG: key}
    if isinstance(obj, dict):
        return {str(k): _to_plain(v, arrays, f"{path}[{k}]") for k, v in obj.items()}
    if isinstance(obj, tuple):
        return {_TUPLE_TAG: [_to_plain(v, arrays, path) for v in obj]}
    if isinstance(obj, list):
        return [_to_plain(v, arrays, path) for v in obj]
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        if isinstance(obj, float) and not math.isfinite(obj):
            return {"__float__": repr(obj)}
        return obj
    raise TypeError(f"{path}: cannot store a {type(obj).__name__} in a snapshot")


def _plain_value(v: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(v, dict):
        if _ARRAY_TAG in v:
            return arrays[v[_ARRAY_TAG]]
        if _BYTES_TAG in v:
            return arrays[v[_BYTES_TAG]].tobytes()
        if _TUPLE_TAG in v:
            return tuple(_plain_value(x, arrays) for x in v[_TUPLE_TAG])
        if "__float__" in v:
            return float(v["__float__"])
        return {k: _plain_value(x, arrays) for k, x in v.items()}
    if isinstance(v, list):
        return [_plain_value(x, arrays) for x in v]
    return v




def _from_plain(cls: type, data: dict[str, Any], arrays: dict[str, np.ndarray]) -> Any:
    kwargs = {}
    hints = _field_types(cls)
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        raw = data[f.name]
        sub = hints.get(f.name)
        if raw is None:
            kwargs[f.name] = None
        elif sub is not None and isinstance(sub, tuple):
            kind, inner = sub
            if kind == "one":
                kwargs[f.name] = _from_plain(inner, raw, arrays)
            elif kind == "list":
                kwargs[f.name] = [_from_plain(inner, x, arrays) for x in raw]
            else:
                kwargs[f.name] = {k: _from_plain(inner, x, arrays) for k, x in raw.items()}
        else:
            kwargs[f.name] = _plain_value(raw, arrays)
    return cls(**kwargs)


_DATACLASSES = {c.__name__: c for c in (
    RenderSettings, DepthOfField, Camera, Attribute, Mesh, LinkSet, Instance, Socket, Node,
    Link, InterfaceSocket, NodeTree, Image, Material, Light, World, SceneSnapshot)}


def _field_types(cls: type) -> dict[str, tuple[str, type]]:
    """Map field name -> ("one"|"list"|"dict", dataclass) from the string annotations."""
    out = {}
    for f in dataclasses.fields(cls):
        ann = str(f.type).replace(" ", "")
        for name, dc in _DATACLASSES.items():
            if ann in (name, f"{name}|None"):
                out[f.name] = ("one", dc)
            elif ann == f"list[{name}]":
                out[f.name] = ("list", dc)
            elif ann == f"dict[str,{name}]":
                out[f.name] = ("dict", dc)
    return out


# --------------------------------------------------------------------------- comparison


def iter_differences(a: Any, b: Any, rtol: float = 0.0, atol: float = 0.0,
                     path: str = "scene") -> Iterator[str]:
    """Yield a readable line for every place two snapshots (or parts) differ."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        if type(a) is not type(b):
            yield f"{path}: {type(a).__name__} vs {type(b).__name__}"
            return
        for f in dataclasses.fields(a):
            yield from iter_differences(getattr(a, f.name), getattr(b, f.name), rtol, atol,
                                        f"{path}.{f.name}")
        return
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            yield f"{path}: array vs {type(b).__name__}"
        elif a.shape != b.shape:
            yield f"{path}: shape {a.shape} vs {b.shape}"
        elif a.dtype.kind in "fc" or b.dtype.kind in "fc":
            if not np.allclose(a, b, rtol=rtol, atol=atol, equal_nan=True):
                err = float(np.nanmax(np.abs(a.astype(np.float64) - b.astype(np.float64))))
                yield f"{path}: values differ (max abs {err:.3g})"
        elif not np.array_equal(a, b):
            yield f"{path}: values differ"
        return
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                yield f"{path}[{k!r}]: only in {'second' if k not in a else 'first'}"
            else:
                yield from iter_differences(a[k], b[k], rtol, atol, f"{path}[{k!r}]")
        return
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            yield f"{path}: length {len(a)} vs {len(b)}"
            return
        for i, (x, y) in enumerate(zip(a, b)):
            yield from iter_differences(x, y, rtol, atol, f"{path}[{i}]")
        return
    if isinstance(a, float) or isinstance(b, float):
        if isinstance(a, (int, float)) and isinstance(b, (int, float)) \
                and not isinstance(a, bool) and not isinstance(b, bool):
            if (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=rtol,
                                                                   abs_tol=atol):
                return
        yield f"{path}: {a!r} vs {b!r}"
        return
    if a != b:
        yield f"{path}: {a!r} vs {b!r}"


def differences(a: Any, b: Any, rtol: float = 0.0, atol: float = 0.0) -> list[str]:
    """All differences between two snapshots, as readable lines (empty when equal)."""
    return list(iter_differences(a, b, rtol, atol))
