"""Reading USD: :func:`read_usd` reads a stage written by :func:`.write.write_usd` exactly
from our ``lightspeed:`` documents, and hands any other stage to the foreign importer
(:mod:`.foreign`)."""

from __future__ import annotations

import os

import numpy as np
from pxr import Sdf, Tf, Usd

from ..scene import (Camera, Image, Instance, Light, Material, Mesh, SceneSnapshot,
                     SnapshotError, World, _from_plain)
from .common import NS, ROOT, USD_FORMAT_VERSION, check_geometry
from .documents import load, load_doc
from .foreign import read_foreign

__all__ = ["read_usd"]


def read_usd(path: str, standard_only: bool = False,
             camera: str | None = None) -> SceneSnapshot:
    """Read a USD stage into a snapshot.

    A file written by :func:`write_usd` comes back exactly as it was written.  Any other
    stage (or any stage with ``standard_only=True``, which ignores our ``lightspeed:``
    attributes) is converted from the standard schemas into Blender's conventions:
    Z up, metres, Blender light units, Principled BSDF node trees.  Unsupported prims are
    skipped with a line in ``snapshot.diagnostics``; bad data raises
    :class:`~lightspeed.compiler.scene.SnapshotError` naming the prim.

    ``camera``: the prim path of the scene camera of a stage from another tool (default:
    the RenderSettings' camera, else the first camera in stage order).  A stage written
    by :func:`write_usd` keeps the camera it was written with; naming another one there
    is an error.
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
        root = stage.GetPrimAtPath(ROOT)
        attr = root.GetAttribute(f"{NS}:formatVersion") if root else None
        if attr and attr.HasAuthoredValue():
            version = attr.Get()
            if version == USD_FORMAT_VERSION:
                snap = _read_lightspeed(stage, path)
                if camera and camera != _stored_camera_path(stage):
                    raise SnapshotError(
                        f"{path}: written by Lightspeed with the camera "
                        f"{_stored_camera_path(stage) or '(none)'}; --camera {camera} "
                        f"applies to stages from other tools only")
                return snap
            diagnostics.append(
                f"{path}: lightspeed data format {version}, this build reads "
                f"{USD_FORMAT_VERSION}; read from the standard USD schemas instead")
    return read_foreign(stage, path, diagnostics, camera)


def _stored_camera_path(stage: Usd.Stage) -> str | None:
    """The camera prim path recorded in a Lightspeed stage's index."""
    doc, _ = load_doc(stage.GetPrimAtPath(ROOT), "scene")
    return doc.get("index", {}).get("camera") or None


def _read_lightspeed(stage: Usd.Stage, path: str) -> SceneSnapshot:
    """The snapshot stored in our own documents, exactly as it was written."""
    root = stage.GetPrimAtPath(ROOT)
    doc, arrays = load_doc(root, "scene")
    snap = _from_plain(SceneSnapshot, doc["data"], arrays)
    index = doc.get("index", {})

    def prim_at(p: str) -> Usd.Prim:
        prim = stage.GetPrimAtPath(p)
        if not prim:
            raise SnapshotError(f"{path}: USD prim <{p}> named in {NS}:scene is missing")
        return prim

    snap.meshes = {}
    for key, p in index.get("meshes", []):
        mesh = load(prim_at(p), "mesh", Mesh)
        check_geometry(p, np.asarray(mesh.positions), np.asarray(mesh.triangles))
        snap.meshes[key] = mesh
    snap.images = {key: load(prim_at(p), "image", Image) for key, p in index.get("images", [])}
    snap.materials = {key: load(prim_at(p), "material", Material)
                      for key, p in index.get("materials", [])}
    snap.instances = [load(prim_at(p), "instance", Instance)
                      for p in index.get("instances", [])]
    if index.get("camera"):
        snap.camera = load(prim_at(index["camera"]), "camera", Camera)
    snap.lights = [load(prim_at(p), "light", Light) for p in index.get("lights", [])]
    snap.world = load(prim_at(index["world"]), "world", World) if index.get("world") else None
    return snap
