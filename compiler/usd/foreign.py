"""The foreign-stage importer: stages from other tools (Blender's USD export included) read
from the standard schemas (UsdGeom meshes and cameras, UsdLux lights with ShapingAPI and
ShadowAPI, UsdShade materials with UsdPreviewSurface and UsdUVTexture, RenderSettings)
into a :class:`~lightspeed.compiler.scene.SceneSnapshot` in Blender's conventions: Z up,
metres, Blender light units, Principled BSDF node trees.  A second frontend beside the
Blender exporter; the conventions are listed in the package docstring."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade

from ..blackbody import blackbody_rgb
from ..default_nodes import link as _link
from ..default_nodes import socket as _sock
from ..scene import (Attribute, Camera, Image, Instance, Light, LinkSet, Mesh,
                     Node, NodeTree, SceneSnapshot, SnapshotError, World)
from .common import (MM_PER_TENTH_METRE, NS, SUN_ANGLE_SCALE, SUN_INTENSITY_SCALE,
                     as_rgb, check_geometry, from_gf, unique_key)
from .implicit import IMPLICIT_TYPES, ImplicitError, tessellate, vertex_normals
from .materials import PreviewSurfaceReader
from .tangents import add_needed_tangents

__all__ = ["read_foreign", "ForeignReader", "StageCamera", "stage_camera"]


def read_foreign(stage: Usd.Stage, path: str, diagnostics: list[str],
                 camera: str | None = None) -> SceneSnapshot:
    """Convert ``stage`` (opened from ``path``) from the standard schemas into a snapshot.

    ``camera``: the prim path of the scene camera (default: the RenderSettings' camera,
    else the stage's first camera).

    ``diagnostics`` is the list of messages so far; unsupported prims add theirs and it
    becomes ``snapshot.diagnostics``.  Bad data raises
    :class:`~lightspeed.compiler.scene.SnapshotError` naming the prim.
    """
    return ForeignReader(stage, path, diagnostics, camera).read()


@dataclass
class StageCamera:
    """The camera a foreign stage is seen through (what :func:`read_usd` reads)."""

    #: Prim path of the camera.
    path: str
    #: Its world matrix in Blender's conventions (Z up, metres, no scale), 4x4.
    matrix_world: np.ndarray
    #: The render resolution read_usd gives the snapshot (RenderSettings, else 1920 wide
    #: at the camera's aperture ratio).
    resolution: tuple[int, int]


def stage_camera(path: str, camera: str | None = None) -> StageCamera | None:
    """The scene camera of the USD stage at ``path`` as :func:`read_usd` chooses it
    (``camera``: a prim path; default: the RenderSettings' camera, else the first camera
    in stage order), or None when the stage has no camera.  Raises
    :class:`~lightspeed.compiler.scene.SnapshotError` when ``camera`` is not a camera of
    the stage or the stage cannot be opened."""
    path = os.fspath(path)
    try:
        stage = Usd.Stage.Open(os.path.abspath(path))
    except Exception as exc:  # noqa: BLE001 - pxr raises Tf.ErrorException and others
        raise SnapshotError(f"{path}: cannot open USD stage ({exc})") from exc
    if stage is None:
        raise SnapshotError(f"{path}: cannot open USD stage")
    reader = ForeignReader(stage, path, [], camera)
    found = reader.collect()
    rs = reader.render_settings(found["settings"])
    prim, _ = reader.choose_camera(rs, found["cameras"])
    if prim is None:
        return None
    reader.read_render(rs, [prim])
    r = reader.snap.render
    return StageCamera(path=str(prim.GetPath()),
                       matrix_world=np.array(reader.snap.camera.matrix_world, np.float64),
                       resolution=(int(r.resolution_x), int(r.resolution_y)))



def _bound(prim: Usd.Prim) -> UsdShade.Material | None:
    """The material Blender's importer binds to ``prim``: the ``full`` purpose binding
    (USD falls back to ``allPurpose``), else the ``preview`` one (measured with bpy
    5.0.1); collection-based bindings count as USD resolves them."""
    api = UsdShade.MaterialBindingAPI(prim)
    for purpose in (UsdShade.Tokens.full, UsdShade.Tokens.preview):
        mat, _ = api.ComputeBoundMaterial(purpose)
        if mat:
            return mat
    return None


_LIGHT_TYPES = ("SphereLight", "RectLight", "DiskLight", "DistantLight")
_CONTAINER_TYPES = ("", "Xform", "Scope", "GeomSubset")
_PRUNED_TYPES = ("Material", "Shader", "NodeGraph", "RenderSettings", "RenderProduct",
                 "RenderVar", "RenderPass")


class ForeignReader(PreviewSurfaceReader):
    """Reads any stage from the standard schemas into Blender conventions (one reader per
    stage: :meth:`read` makes the snapshot)."""

    def __init__(self, stage: Usd.Stage, path: str, diagnostics: list[str],
                 camera: str | None = None) -> None:
        self.stage = stage
        self.requested_camera = camera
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
        # (node tree, UV shader prim path) -> its UV Map or Mapping node
        self.st_nodes: dict[tuple[int, str], str] = {}
        self.instance_paths: list[tuple[str, str]] = []

    # ---- helpers

    def err(self, prim: Usd.Prim, what: str) -> SnapshotError:
        return SnapshotError(f"USD prim <{prim.GetPath()}>: {what}")

    def world_matrix(self, prim: Usd.Prim, offset: float = 0.0) -> np.ndarray:
        t = self.frame + offset
        cache = self.caches.get(t)
        if cache is None:
            cache = self.caches[t] = UsdGeom.XformCache(Usd.TimeCode(t))
        return self.correction @ from_gf(cache.GetLocalToWorldTransform(prim))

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

    def collect(self) -> dict[str, list[Usd.Prim]]:
        """The prims this reader converts, by kind (``meshes``: meshes and implicit
        prims, ``cameras``, ``lights``, ``domes``, ``settings``), in stage order;
        invisible prims and guide or proxy purposes are pruned, unsupported prims noted
        in the diagnostics."""
        found: dict[str, list[Usd.Prim]] = {k: [] for k in (
            "meshes", "cameras", "lights", "domes", "settings", "instancers")}
        pred = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
        it = iter(Usd.PrimRange.Stage(self.stage, pred))
        for prim in it:
            t = prim.GetTypeName()
            if t in _PRUNED_TYPES or prim.IsA(UsdShade.NodeGraph) or prim.IsA(UsdShade.Shader):
                if prim.IsA(UsdRender.Settings):
                    found["settings"].append(prim)
                it.PruneChildren()
                continue
            if prim.IsA(UsdGeom.Imageable):
                img = UsdGeom.Imageable(prim)
                if img.ComputeVisibility(self.time) == UsdGeom.Tokens.invisible or \
                        img.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
                    it.PruneChildren()
                    continue
            if prim.IsA(UsdGeom.Mesh):
                found["meshes"].append(prim)
                if prim.HasAPI(UsdLux.LightAPI):
                    self.diag.append(f"skipped the light of mesh <{prim.GetPath()}>: mesh "
                                     f"lights are not supported")
            elif t in IMPLICIT_TYPES:
                found["meshes"].append(prim)
            elif prim.IsA(UsdGeom.PointInstancer):
                # Its prototypes render only through its instances, as in Blender.
                found["instancers"].append(prim)
                it.PruneChildren()
            elif prim.IsA(UsdGeom.Camera):
                found["cameras"].append(prim)
            elif prim.IsA(UsdLux.DomeLight) or t == "DomeLight_1":
                found["domes"].append(prim)
            elif t in _LIGHT_TYPES:
                found["lights"].append(prim)
            elif t in _CONTAINER_TYPES:
                continue
            else:
                self.diag.append(f"skipped USD prim <{prim.GetPath()}>: type "
                                 f"'{t}' is not supported")
                it.PruneChildren()
        return found

    def render_settings(self, settings: list[Usd.Prim]) -> Usd.Prim | None:
        """The stage's RenderSettings prim: ``renderSettingsPrimPath``, else the first."""
        rs = settings[0] if settings else None
        sp = self.stage.GetMetadata("renderSettingsPrimPath") \
            if self.stage.HasMetadata("renderSettingsPrimPath") else ""
        if sp and self.stage.GetPrimAtPath(sp).IsA(UsdRender.Settings):
            rs = self.stage.GetPrimAtPath(sp)
        return rs

    def read(self) -> SceneSnapshot:
        found = self.collect()
        meshes, cameras, lights, domes = (found[k] for k in ("meshes", "cameras", "lights",
                                                              "domes"))
        rs = self.render_settings(found["settings"])
        self.read_render(rs, cameras)
        for prim in meshes:
            self.read_instance(prim)
        for prim in found["instancers"]:
            self.read_point_instancer(prim)
        # MikkTSpace for the UV maps the normal maps read, as Cycles computes them.
        add_needed_tangents(self.snap, self.diag)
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

    def choose_camera(self, rs: Usd.Prim | None,
                      cameras: list[Usd.Prim]) -> tuple[Usd.Prim | None, tuple[int, int] | None]:
        """The scene camera and the authored resolution (None when not authored).

        The camera is ``self.requested_camera`` when given (a prim path; an error when it
        is not a camera), else the RenderSettings' camera, else the first camera in stage
        order."""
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
        if self.requested_camera:
            want = self.stage.GetPrimAtPath(Sdf.Path(self.requested_camera)) \
                if Sdf.Path.IsValidPathString(self.requested_camera) else None
            if not want or not want.IsA(UsdGeom.Camera):
                names = ", ".join(str(c.GetPath()) for c in cameras) or "none"
                raise SnapshotError(
                    f"{self.path}: --camera {self.requested_camera} is not a camera prim of "
                    f"the stage (its cameras: {names})")
            cam_prim = want
        if cam_prim is None and cameras:
            cam_prim = cameras[0]
        return cam_prim, resolution

    def read_render(self, rs: Usd.Prim | None, cameras: list[Usd.Prim]) -> None:
        r = self.snap.render
        r.frame = int(round(self.frame))
        r.fps = float(self.stage.GetTimeCodesPerSecond())
        if rs is not None:
            par = UsdRender.Settings(rs).GetPixelAspectRatioAttr().Get()
            if par:
                r.pixel_aspect_x, r.pixel_aspect_y = float(par), 1.0
        cam_prim, resolution = self.choose_camera(rs, cameras)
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
        mm = MM_PER_TENTH_METRE * self.mpu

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
            # Blender's import reads no shutter and leaves motion blur off (measured with
            # bpy 5.0.1): the stage renders at one time; the motion samples below span
            # Blender's default shutter, for when motion blur is turned on.
            self.diag.append(f"camera <{prim.GetPath()}>: shutter [{so.Get(self.time)}, "
                             f"{sc_.Get(self.time)}] ignored (Blender's import leaves motion "
                             f"blur off, shutter 0.5 frames)")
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
                if n.startswith(("xformOp", "userProperties:", f"{NS}:")) or \
                        n in ("xformOpOrder", "visibility", "purpose"):
                    continue
                stack = a.GetPropertyStack(self.time)
                if stack:
                    parts.append((str(p.GetPath().MakeRelativePath(prim.GetPath())), n,
                                  stack[0].layer.identifier, str(stack[0].path)))
        return ("specs", prim.GetTypeName(), tuple(sorted(parts)))

    def read_instance(self, prim: Usd.Prim, placed: tuple[Usd.Prim, np.ndarray] | None = None,
                      name: str | None = None) -> None:
        """One snapshot instance of the mesh or implicit prim ``prim`` (its mesh read once
        per geometry).  ``placed`` = (point instancer, matrix): an instance of a point
        instancer's prototype, ``matrix`` its stage-space transform relative to the
        instancer (instance transform times the prim's place in its prototype)."""
        key = self.geometry_key(prim)
        known = self.mesh_keys.get(key)
        if known is None:
            mesh, subsets, uncovered = self.read_mesh(prim)
            mesh_name = unique_key(self.blender_name(prim, "data_name") or prim.GetName(),
                                    self.snap.meshes)
            self.snap.meshes[mesh_name] = mesh
            known = self.mesh_keys[key] = (mesh_name, uncovered, len(subsets))
        name_of_mesh, uncovered, n_subsets = known
        binding = UsdShade.MaterialBindingAPI(prim)
        materials = []
        if prim.GetTypeName() in IMPLICIT_TYPES:
            # Blender 5.0.1's importer binds no material to the meshes it makes of
            # implicit prims (they render with Blender's default surface): nor does this.
            if _bound(prim):
                self.diag.append(f"{prim.GetTypeName().lower()} <{prim.GetPath()}>: material "
                                 f"binding ignored (Blender's USD import binds none to "
                                 f"implicit prims)")
        elif n_subsets:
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
        if placed is None:
            inst_name = obj if obj not in used else unique_key(str(prim.GetPath()), used)
            times, mats = self.motion(prim)
            world = self.world_matrix(prim)
        else:
            instancer, rel = placed
            inst_name = unique_key(name or str(prim.GetPath()), used)
            times, mats = self.motion(instancer)
            mats = mats @ rel
            world = self.world_matrix(instancer) @ rel
        self.snap.instances.append(Instance(
            name=inst_name, object_name=obj, mesh=name_of_mesh,
            object_id=len(self.snap.instances) + 1,
            matrix_world=world, motion_times=times, motion_matrices=mats,
            materials=materials, is_instance=placed is not None or prim.IsInstanceProxy()))
        self.instance_paths.append((str(prim.GetPath()), obj))

    def read_point_instancer(self, prim: Usd.Prim) -> None:
        """Every instance of a PointInstancer, as Blender's importer renders them: each
        mesh or implicit prim under the instance's prototype placed by the instance's
        transform (scale, orientation, position, the prototype root's own transform
        included) under the instancer's; invisible and inactive ids are left out."""
        pi = UsdGeom.PointInstancer(prim)
        where = f"point instancer <{prim.GetPath()}>"
        protos = pi.GetPrototypesRel().GetForwardedTargets()
        idx = np.array(pi.GetProtoIndicesAttr().Get(self.time) or [], dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= len(protos)):
            raise self.err(prim, f"protoIndices reach {int(idx.max())} but there are "
                                 f"{len(protos)} prototypes")
        xfs = pi.ComputeInstanceTransformsAtTime(self.time, self.time)
        if len(xfs) != len(idx):
            raise self.err(prim, f"{len(idx)} protoIndices but {len(xfs)} instance "
                                 f"transforms (positions, orientations, scales disagree)")
        mask = pi.ComputeMaskAtTime(self.time)
        for a in (pi.GetPositionsAttr(), pi.GetOrientationsAttr(), pi.GetScalesAttr(),
                  pi.GetProtoIndicesAttr()):
            if a.ValueMightBeTimeVarying():
                self.diag.append(f"{where}: animated {a.GetName()} read at frame "
                                 f"{self.frame:g} (no motion blur of instances)")
        # The meshes of each prototype, and each one's place in its prototype (the root's
        # own transform is part of the instance transform).
        cache = UsdGeom.XformCache(self.time)
        parts: list[list[tuple[Usd.Prim, np.ndarray]]] = []
        for target in protos:
            root = self.stage.GetPrimAtPath(target)
            found = []
            if root:
                root_inv = np.linalg.inv(from_gf(cache.GetLocalToWorldTransform(root)))
                pred = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
                it = iter(Usd.PrimRange(root, pred))
                for p in it:
                    # Visibility and purpose from the prototype root down only: tools
                    # often hide the prototypes' container, and Blender still renders
                    # their instances (measured with bpy 5.0.1).
                    img = UsdGeom.Imageable(p) if p.IsA(UsdGeom.Imageable) else None
                    if img and (img.GetVisibilityAttr().Get(self.time) ==
                                UsdGeom.Tokens.invisible or img.GetPurposeAttr().Get()
                                in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)):
                        it.PruneChildren()
                        continue
                    if p.IsA(UsdGeom.Mesh) or p.GetTypeName() in IMPLICIT_TYPES:
                        # Its place in the root's frame (the root's own transform is in
                        # the instance transform).
                        found.append((p, root_inv @ from_gf(cache.GetLocalToWorldTransform(p))))
                    elif p != root and p.GetTypeName() not in _CONTAINER_TYPES:
                        self.diag.append(f"{where}: prototype prim <{p.GetPath()}> of type "
                                         f"'{p.GetTypeName()}' skipped")
                        it.PruneChildren()
            else:
                self.diag.append(f"{where}: prototype <{target}> not found")
            parts.append(found)
        for i, (proto, xf) in enumerate(zip(idx, xfs)):
            if mask and not mask[i]:
                continue
            inst = from_gf(xf)
            for p, rel in parts[int(proto)]:
                self.read_instance(p, (prim, inst @ rel), f"{prim.GetName()}.{i}.{p.GetName()}")

    def read_mesh(self, prim: Usd.Prim) -> tuple[Mesh, list[np.ndarray], bool]:
        t = self.time
        where = str(prim.GetPath())
        implicit = None
        if prim.GetTypeName() in IMPLICIT_TYPES:
            try:
                implicit = tessellate(prim, t)
            except ImplicitError as exc:
                raise self.err(prim, str(exc)) from exc
            points, counts, idx = implicit.points, implicit.counts, implicit.indices
            um = None
            for name in ("radius", "size", "height", "width", "length", "radiusTop",
                         "radiusBottom"):
                a = prim.GetAttribute(name)
                if a and a.ValueMightBeTimeVarying():
                    self.diag.append(f"{prim.GetTypeName().lower()} <{where}>: animated "
                                     f"{name} read at frame {self.frame:g}")
        else:
            um = UsdGeom.Mesh(prim)
            pts = um.GetPointsAttr().Get(t)
            points = np.array(pts if pts is not None else [], dtype=np.float32).reshape(-1, 3)
            counts = np.array(um.GetFaceVertexCountsAttr().Get(t) or [], dtype=np.int64)
            idx = np.array(um.GetFaceVertexIndicesAttr().Get(t) or [], dtype=np.int64)
        if counts.sum() != len(idx):
            raise self.err(prim, f"faceVertexCounts add up to {int(counts.sum())} but "
                                 f"faceVertexIndices has {len(idx)} entries")
        if counts.size and counts.min() < 3:
            f = int(np.flatnonzero(counts < 3)[0])
            raise self.err(prim, f"face {f} has {int(counts[f])} vertices (at least 3 needed)")
        check_geometry(where, points, idx)
        if um is not None and um.GetPointsAttr().ValueMightBeTimeVarying():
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
        if um is not None and um.GetOrientationAttr().Get(t) == UsdGeom.Tokens.leftHanded:
            # Blender reverses each face's corners (its front faces wind counter-clockwise)
            # and fans from the reversed first corner: corner k -> counts - 1 - k.
            n_of = counts[face_of_tri][:, None]
            corners = s[:, None] + (n_of - 1 - (corners - s[:, None]))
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
        if implicit is not None:
            if implicit.smooth:  # Blender's vertex normals, as its import shades them
                normals = vertex_normals(points, counts, idx)[tris]
        elif npv and npv.HasAuthoredValue():
            normals = per_corner(npv, "normals")
        elif um.GetNormalsAttr().HasAuthoredValue():
            normals = spread(um.GetNormalsAttr().Get(t), um.GetNormalsInterpolation(), 1,
                             "normals")
        else:
            # No normals authored: Blender's import shades the mesh smooth with its vertex
            # normals, whatever the subdivision scheme (measured with bpy 5.0.1).  A
            # left-handed mesh's faces are flipped, and so are its normals.
            vn = vertex_normals(points, counts, idx)
            if um.GetOrientationAttr().Get(t) == UsdGeom.Tokens.leftHanded:
                vn = -vn
            normals = vn[tris] if len(tris) else None
        if normals is None or normals.shape[2] != 3:
            normals = _flat_normals(points, tris)
        mesh = Mesh(name=self.blender_name(prim, "data_name") or prim.GetName(),
                    positions=points, triangles=tris, corner_normals=normals,
                    material_index=np.zeros(n_tri, np.int32))
        for pv in pvs.GetPrimvarsWithValues():
            name = pv.GetPrimvarName()
            tn = pv.GetTypeName()
            if name in ("normals",) or str(name).startswith(f"{NS}:"):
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
        mat = _bound(prim)
        if not mat:
            return ""
        p = str(mat.GetPath())
        if p not in self.material_keys:
            self.material_keys[p] = self.read_material(mat)
        return self.material_keys[p]

    def read_light(self, prim: Usd.Prim) -> Light | None:
        t = prim.GetTypeName()
        api = UsdLux.LightAPI(prim)
        where = f"light <{prim.GetPath()}>"
        g = lambda a, fb: fb if a.Get(self.time) is None else a.Get(self.time)  # noqa: E731
        used = {lt.name for lt in self.snap.lights}
        name = self.blender_name(prim, "object_name") or prim.GetName()
        name = name if name not in used else unique_key(str(prim.GetPath()), used)
        lt = Light(name=name, data_name=self.blender_name(prim, "data_name") or prim.GetName())
        intensity = float(g(api.GetIntensityAttr(), 1.0))
        lt.exposure = float(g(api.GetExposureAttr(), 0.0))
        lt.color = as_rgb(g(api.GetColorAttr(), (1.0, 1.0, 1.0)), (1.0, 1.0, 1.0))
        normalize = bool(g(api.GetNormalizeAttr(), False))
        lt.diffuse_factor = float(g(api.GetDiffuseAttr(), 1.0))
        lt.specular_factor = float(g(api.GetSpecularAttr(), 1.0))
        if bool(g(api.GetEnableColorTemperatureAttr(), False)):
            # As Blender's importer: enableColorTemperature turns Blender's temperature on
            # at whatever temperature, 6500 K included (Blender's 6500 K is not white).
            k = float(g(api.GetColorTemperatureAttr(), 6500.0))
            if math.isfinite(k):
                lt.use_temperature, lt.temperature = True, k
                lt.temperature_color = blackbody_rgb(k)
        if not all(map(math.isfinite, (intensity, lt.exposure))):
            raise self.err(prim, f"light intensity {intensity} or exposure {lt.exposure} "
                                 f"is not finite")
        m = self.world_matrix(prim) @ self.unscale
        lt.matrix_world = m
        if t == "SphereLight":
            sl = UsdLux.SphereLight(prim)
            # Blender's importer keeps the radius in scene units and Cycles applies no
            # transform scale to a point light's radius: neither does this reader.
            r = 0.0 if g(sl.GetTreatAsPointAttr(), False) else float(g(sl.GetRadiusAttr(), 0.5))
            lt.radius = r
            # Blender: power = pi * intensity with normalize as authored.  Cycles' point
            # light without normalize emits 4 pi r^2 times what it does with it, 4 times
            # at r = 0 (measured with Cycles 5.0.1), which the snapshot's (always
            # normalised) point light carries in its energy.
            factor = 1.0 if normalize else (4.0 * math.pi * r * r if r > 0 else 4.0)
            lt.energy = math.pi * intensity * factor
            lt.type = "POINT"
            cone = UsdLux.ShapingAPI(prim).GetShapingConeAngleAttr() \
                if prim.HasAPI(UsdLux.ShapingAPI) else None
            if cone is not None and cone.HasAuthoredValue():
                # A spot only where the cone angle is authored (as Blender's importer);
                # spot_size is twice the angle, unclamped, as Blender stores it.
                sh = UsdLux.ShapingAPI(prim)
                lt.type = "SPOT"
                lt.spot_size = math.radians(2.0 * float(g(cone, 90.0)))
                lt.spot_blend = float(g(sh.GetShapingConeSoftnessAttr(), 0.0))
            if prim.HasAPI(UsdLux.ShapingAPI):
                sh = UsdLux.ShapingAPI(prim)
                if float(g(sh.GetShapingFocusAttr(), 0.0)) != 0.0:
                    self.diag.append(f"{where}: shaping focus ignored (as Blender's import)")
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
            lt.angle = math.radians(SUN_ANGLE_SCALE * float(g(UsdLux.DistantLight(prim)
                                                                 .GetAngleAttr(), 0.53)))
            # Blender: strength = 4 * intensity with normalize as authored; Cycles' sun
            # without normalize gives pi sin^2(angle / 2) of the irradiance it gives with
            # it (1 at angle 0; measured with Cycles 5.0.1), carried in the energy of the
            # snapshot's (always normalised) sun.
            half = 0.5 * lt.angle
            factor = 1.0 if normalize or half == 0.0 else math.pi * math.sin(half) ** 2
            lt.energy = SUN_INTENSITY_SCALE * intensity * factor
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
        color = as_rgb(g(dome.GetColorAttr(), (1.0, 1.0, 1.0)), (1.0, 1.0, 1.0))
        # Blender's importer sets the Background strength to the intensity and ignores
        # the exposure (measured with bpy 5.0.1): so does this reader.
        strength = float(g(dome.GetIntensityAttr(), 1.0))
        if float(g(dome.GetExposureAttr(), 0.0)) != 0.0:
            self.diag.append(f"dome light <{prim.GetPath()}>: exposure ignored (as "
                             f"Blender's import)")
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
            img_name = unique_key(os.path.basename(asset.path), self.snap.images)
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


def _flat_normals(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Per-corner face normals (counter-clockwise front faces), (0, 0, 1) if degenerate."""
    if not len(tris):
        return np.zeros((0, 3, 3), np.float32)
    p = points.astype(np.float64)[tris]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 0, n / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])
    return np.repeat(n[:, None, :], 3, axis=1).astype(np.float32)
