"""Small synthetic scenes for the GL-layer tests (no bpy): a floor, a box, two lights."""

from __future__ import annotations

import math

import numpy as np

from lightspeed.compiler.scene import (Camera, Image, Instance, Light, Link, Material, Mesh,
                                       Node, NodeTree, RenderSettings, SceneSnapshot, Socket)


def principled(name: str, color, rough: float, alpha: float = 1.0, image: str = "") -> Material:
    bsdf = Node("Principled BSDF", "ShaderNodeBsdfPrincipled", inputs=[
        Socket("Base Color", "Base Color", "RGBA", (*color, 1.0)),
        Socket("Roughness", "Roughness", "VALUE", rough),
        Socket("Metallic", "Metallic", "VALUE", 0.0),
        Socket("Alpha", "Alpha", "VALUE", alpha)],
        outputs=[Socket("BSDF", "BSDF", "SHADER")])
    out = Node("Material Output", "ShaderNodeOutputMaterial",
               inputs=[Socket("Surface", "Surface", "SHADER", linked=True)])
    nodes, links = [bsdf, out], [Link("Principled BSDF", "BSDF", "Material Output", "Surface")]
    if image:
        tex = Node("Tex", "ShaderNodeTexImage", image=image,
                   inputs=[Socket("Vector", "Vector", "VECTOR", (0.0, 0.0, 0.0))],
                   outputs=[Socket("Color", "Color", "RGBA"), Socket("Alpha", "Alpha", "VALUE")],
                   settings={"interpolation": "Linear", "extension": "REPEAT",
                             "projection": "FLAT"})
        nodes.append(tex)
        links.append(Link("Tex", "Color", "Principled BSDF", "Base Color"))
        bsdf.inputs[0].linked = True
    return Material(name, NodeTree(name, nodes, links))


def grid(n: int = 6, z: float = 0.0, size: float = 2.0) -> Mesh:
    xs = np.linspace(-size, size, n)
    gx, gy = np.meshgrid(xs, xs)
    pos = np.stack([gx.ravel(), gy.ravel(), np.full(n * n, z)], 1).astype(np.float32)
    tris = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            tris += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    tris = np.asarray(tris, np.int32)
    normals = np.tile(np.float32([0, 0, 1]), (len(tris), 3, 1))
    uv = ((pos[tris][:, :, :2] / size + 1) / 2).astype(np.float32)
    return Mesh("grid", pos, tris, normals, np.zeros(len(tris), np.int32),
                uv_maps={"UVMap": uv}, render_uv="UVMap", active_uv="UVMap")


def scene(alpha: float = 1.0, image: Image | None = None) -> SceneSnapshot:
    cam = Camera(matrix_world=np.array([[1, 0, 0, 0], [0, 0.8, -0.6, -4], [0, 0.6, 0.8, 5],
                                        [0, 0, 0, 1.0]]))
    cube = np.eye(4)
    cube[:3, :3] *= 0.4
    cube[2, 3] = 0.6
    mats = {"Floor": principled("Floor", (0.6, 0.6, 0.6), 0.5,
                                 image=image.name if image else ""),
            "Box": principled("Box", (0.8, 0.2, 0.1), 0.3, alpha=alpha)}
    return SceneSnapshot(
        render=RenderSettings(resolution_x=48, resolution_y=32),
        camera=cam, meshes={"grid": grid()}, materials=mats,
        images={image.name: image} if image else {},
        instances=[Instance("Floor", "Floor", "grid", 1, materials=["Floor"]),
                   Instance("Box", "Box", "grid", 2, matrix_world=cube, materials=["Box"])],
        lights=[Light("Key", type="POINT", energy=200.0, radius=0.2,
                      matrix_world=np.array([[1, 0, 0, 1], [0, 1, 0, -1], [0, 0, 1, 3],
                                             [0, 0, 0, 1.0]])),
                Light("Sun", type="SUN", energy=2.0, angle=math.radians(3),
                      matrix_world=np.array([[1, 0, 0, 0], [0, 0.9, -0.43, 0],
                                             [0, 0.43, 0.9, 0], [0, 0, 0, 1.0]]))])


def scene_with_panel(energy: float = 80.0) -> SceneSnapshot:
    """:func:`scene` with a 1.5 m square area light "Panel" above it (16 light samples by
    default: what coarse levels and adaptive shadow sampling work on)."""
    sc = scene()
    sc.lights.append(Light("Panel", type="AREA", energy=energy, size=1.5, matrix_world=np.array(
        [[1, 0, 0, -1], [0, 1, 0, 0.5], [0, 0, 1, 2.2], [0, 0, 0, 1.0]])))
    return sc
