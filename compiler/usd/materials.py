"""UsdPreviewSurface materials and their UsdUVTexture / UsdPrimvarReader /
UsdTransform2d inputs, read as Blender's importer builds them (a Principled BSDF node
tree with Image Texture, UV Map, Mapping, Vector Math, Separate Color and Normal Map
nodes): the material half of :class:`~lightspeed.compiler.usd.foreign.ForeignReader`,
which mixes :class:`PreviewSurfaceReader` in."""

from __future__ import annotations

import math
import os
from typing import Any

from pxr import Ar, Usd, UsdShade

from ..default_nodes import link as _link
from ..default_nodes import material_output_node as _material_output
from ..default_nodes import principled_node as _principled
from ..default_nodes import socket as _sock
from ..scene import Image, Material, Node, NodeTree
from .common import as_float, as_rgb, unique_key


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


def _vector_math_node(name: str, operation: str, b: tuple[float, ...],
                      c: tuple[float, ...]) -> Node:
    return Node(name=name, type="ShaderNodeVectorMath",
                inputs=[_sock("Vector", "VECTOR", (0.0, 0.0, 0.0)),
                        _sock("Vector_001", "VECTOR", tuple(b)),
                        _sock("Vector_002", "VECTOR", tuple(c)),
                        _sock("Scale", "VALUE", 1.0)],
                outputs=[_sock("Vector", "VECTOR", (0.0, 0.0, 0.0)),
                         _sock("Value", "VALUE", 0.0)],
                settings={"operation": operation})


def _separate_color_node(name: str) -> Node:
    return Node(name=name, type="ShaderNodeSeparateColor",
                inputs=[_sock("Color", "RGBA", (0.8, 0.8, 0.8, 1.0))],
                outputs=[_sock("Red", "VALUE", 0.0), _sock("Green", "VALUE", 0.0),
                         _sock("Blue", "VALUE", 0.0)],
                settings={"mode": "RGB"})


def _mapping_node(name: str, location: tuple[float, ...], rotation: tuple[float, ...],
                  scale: tuple[float, ...]) -> Node:
    return Node(name=name, type="ShaderNodeMapping",
                inputs=[_sock("Vector", "VECTOR", (0.0, 0.0, 0.0)),
                        _sock("Location", "VECTOR", tuple(location)),
                        _sock("Rotation", "VECTOR", tuple(rotation)),
                        _sock("Scale", "VECTOR", tuple(scale))],
                outputs=[_sock("Vector", "VECTOR", (0.0, 0.0, 0.0))],
                settings={"vector_type": "POINT"})


def _normal_map_node(name: str) -> Node:
    return Node(name=name, type="ShaderNodeNormalMap",
                inputs=[_sock("Strength", "VALUE", 1.0),
                        _sock("Color", "RGBA", (0.5, 0.5, 1.0, 1.0))],
                outputs=[_sock("Normal", "VECTOR", (0.0, 0.0, 0.0))],
                settings={"space": "TANGENT", "uv_map": ""})


def _set_input(node: Node, key: str, value: Any) -> None:
    node.input(key).default = value


_WRAP_TO_EXTENSION = {"repeat": "REPEAT", "clamp": "EXTEND", "black": "CLIP",
                      "mirror": "MIRROR", "useMetadata": "REPEAT"}


class PreviewSurfaceReader:
    """Material reading for :class:`~lightspeed.compiler.usd.foreign.ForeignReader`
    (its ``snap``, ``diag``, ``time``, ``path``, ``image_keys``, ``st_nodes`` and
    ``blender_name``)."""

    def read_material(self, mat: UsdShade.Material) -> str:
        prim = mat.GetPrim()
        name = unique_key(self.blender_name(prim, "data_name") or prim.GetName(),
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
        textures: dict[str, tuple[str, tuple[str, str]]] = {}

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

        def texture(tex: UsdShade.Shader, color: bool) -> tuple[str, tuple[str, str]]:
            """The Image Texture node of ``tex`` and its rgb output (node, socket)."""
            key = str(tex.GetPath())
            if key not in textures:  # its first use decides its colour space
                textures[key] = self.read_texture(prim, tree, tex, color)
            return textures[key]

        separators: dict[str, str] = {}

        def feed(tex: UsdShade.Shader, out_name: str, color: bool, target: str) -> None:
            """Link texture output ``out_name`` into the Principled input ``target`` as
            Blender's importer does: r, g, b through one Separate Color per texture; a
            from the image's Alpha, or from the scale/bias node's vector when there is
            one (Blender reads it as a value, the mean of its components)."""
            node, rgb = texture(tex, color)
            if out_name in ("r", "g", "b"):
                sep = separators.get(node)
                if sep is None:
                    sep = separators[node] = unique_key("Separate Color",
                                                         {n.name for n in tree.nodes})
                    tree.nodes.append(_separate_color_node(sep))
                    _link(tree, *rgb, sep, "Color")
                _link(tree, sep, {"r": "Red", "g": "Green", "b": "Blue"}[out_name],
                      "Principled BSDF", target)
            elif out_name == "a":
                _link(tree, *(rgb if rgb[0] != node else (node, "Alpha")), "Principled BSDF",
                      target)
            else:
                _link(tree, *rgb, "Principled BSDF", target)

        diffuse, tex, _ = source("diffuseColor", (0.18, 0.18, 0.18))
        rgb = as_rgb(diffuse, (0.18, 0.18, 0.18))
        _set_input(p, "Base Color", rgb + (1.0,))
        if tex is not None:
            _link(tree, *texture(tex, True)[1], "Principled BSDF", "Base Color")
        # The colour inputs first: a texture's first use decides its colour space, and
        # Blender's importer reads the colour inputs before the others.
        emissive, tex, _ = source("emissiveColor", (0.0, 0.0, 0.0))
        e = as_rgb(emissive, (0.0, 0.0, 0.0))
        if tex is not None:
            _link(tree, *texture(tex, True)[1], "Principled BSDF", "Emission Color")
            _set_input(p, "Emission Strength", 1.0)
        elif any(c != 0.0 for c in e):
            _set_input(p, "Emission Color", e + (1.0,))
            _set_input(p, "Emission Strength", 1.0)
        for usd, blender, fb in (("roughness", "Roughness", 0.5), ("metallic", "Metallic", 0.0),
                                 ("ior", "IOR", 1.5), ("clearcoat", "Coat Weight", 0.0),
                                 ("clearcoatRoughness", "Coat Roughness", 0.01)):
            v, tex_, out_name = source(usd, fb)
            _set_input(p, blender, as_float(v, fb))
            if tex_ is not None:
                feed(tex_, out_name, False, blender)
        opacity, tex, out_name = source("opacity", 1.0)
        _set_input(p, "Alpha", as_float(opacity, 1.0))
        if tex is not None:
            feed(tex, out_name, False, "Alpha")
        _, tex, _ = source("normal", None)
        if tex is not None:
            self.read_normal_map(prim, tree, tex)
        if int(as_float(source("useSpecularWorkflow", 0)[0], 0)):
            self.diag.append(f"material <{prim.GetPath()}>: specular workflow read as "
                             f"metallic/roughness")
        out.diffuse_color = rgb + (1.0,)
        out.roughness = as_float(p.input("Roughness").default, 0.5)
        out.metallic = as_float(p.input("Metallic").default, 0.0)
        self.snap.materials[name] = out
        return name

    def read_normal_map(self, mat_prim: Usd.Prim, tree: NodeTree, tex: UsdShade.Shader) -> None:
        """The nodes Blender's importer makes of a UsdUVTexture on ``normal`` (measured
        with bpy 5.0.1): a tangent-space Normal Map node (the mesh's render UV map,
        strength 1) into the Principled BSDF's Normal, fed by the image (Non-Color
        unless ``sRGB``).  Blender reads the usual encoding (rgb scale 2 and bias -1,
        or scale and bias at their fallbacks 1 and 0) as the Normal Map node's own;
        any other scale or bias (an alpha off its fallback counts too) becomes a
        Multiply Add of their rgb and a second one of 0.5 and 0.5, which turns the
        decoded vector back into the node's [0, 1] encoding."""
        nm = unique_key("Normal Map", {n.name for n in tree.nodes})
        tree.nodes.append(_normal_map_node(nm))
        _link(tree, nm, "Normal", "Principled BSDF", "Normal")
        scale, bias = (self.vec4(tex, k, fb) for k, fb in (("scale", 1.0), ("bias", 0.0)))
        into = (nm, "Color")
        if (scale != (1.0,) * 4 or bias != (0.0,) * 4) and \
                (scale[:3] != (2.0,) * 3 or bias[:3] != (-1.0,) * 3):
            vm = unique_key("Vector Math", {n.name for n in tree.nodes})
            tree.nodes.append(_vector_math_node(vm, "MULTIPLY_ADD", scale[:3], bias[:3]))
            back = unique_key("Vector Math", {n.name for n in tree.nodes})
            tree.nodes.append(_vector_math_node(back, "MULTIPLY_ADD", (0.5,) * 3, (0.5,) * 3))
            _link(tree, vm, "Vector", back, "Vector")
            _link(tree, back, "Vector", nm, "Color")
            into = (vm, "Vector")
        img, _ = self.read_texture(mat_prim, tree, tex, False, scale_bias=False)
        _link(tree, img, "Color", *into)

    def read_texture(self, mat_prim: Usd.Prim, tree: NodeTree, tex: UsdShade.Shader,
                     color: bool, scale_bias: bool = True) -> tuple[str, tuple[str, str]]:
        """Add the nodes Blender's importer makes of a UsdUVTexture: an Image Texture
        (wrapS as its extension, sourceColorSpace as the image's colour space), a Vector
        Math multiply-add after it when scale or bias is authored, and before it a UV Map
        and a Mapping node for a UsdTransform2d.  Returns the Image Texture node's name
        and the (node, socket) its rgb comes out of (``scale_bias=False``: the caller
        applies scale and bias, as for normal maps)."""
        where = f"material <{mat_prim.GetPath()}>"
        f = tex.GetInput("file")
        asset = f.Get(self.time) if f else None
        raw = asset.path if asset is not None else ""
        resolved = asset.resolvedPath if asset is not None else ""

        def token(name: str, fallback: str) -> str:
            inp = tex.GetInput(name)
            return str(inp.Get(self.time) or fallback) if inp else fallback

        # Blender's importer reads wrapS alone (measured with bpy 5.0.1).
        wrap, cs = token("wrapS", "useMetadata"), token("sourceColorSpace", "auto")
        if token("wrapT", wrap) != wrap:
            self.diag.append(f"{where}: texture <{tex.GetPath()}> wrapT '{token('wrapT', '')}'"
                             f" read as wrapS '{wrap}' (as Blender's import)")
        file_key = resolved or raw
        img_key = self.image_keys.get(file_key)
        if img_key is not None:
            self.image_use(img_key, tex, color)
        else:
            name = unique_key(os.path.basename(raw.rstrip("]").split("[")[-1]) or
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
        names = {n.name for n in tree.nodes}
        node_name = unique_key("Image Texture", names)
        tree.nodes.append(_image_node(node_name, img_key, _WRAP_TO_EXTENSION.get(wrap, "REPEAT")))
        rgb = (node_name, "Color")
        scale, bias = (self.vec4(tex, k, fb) for k, fb in (("scale", 1.0), ("bias", 0.0)))
        if scale_bias and (scale != (1.0,) * 4 or bias != (0.0,) * 4):
            # Blender: Color * scale.rgb + bias.rgb in a Vector Math node; alpha untouched.
            vm = unique_key("Vector Math", {n.name for n in tree.nodes})
            tree.nodes.append(_vector_math_node(vm, "MULTIPLY_ADD", scale[:3], bias[:3]))
            _link(tree, node_name, "Color", vm, "Vector")
            rgb = (vm, "Vector")
            if scale[3] != 1.0 or bias[3] != 0.0:
                self.diag.append(f"{where}: texture <{tex.GetPath()}> alpha scale/bias "
                                 f"ignored (as Blender's import)")
        st = tex.GetInput("st")
        for a in (st.GetValueProducingAttributes() if st else []):
            src = UsdShade.Shader(a.GetPrim())
            if UsdShade.Utils.GetType(a.GetName()) != UsdShade.AttributeType.Output or not src:
                continue
            sid = src.GetIdAttr().Get()
            into = (node_name, "Vector")
            if sid == "UsdTransform2d" and (id(tree), str(src.GetPath())) in self.st_nodes:
                # Blender makes one node per UV shader of a material, shared by its users.
                _link(tree, self.st_nodes[id(tree), str(src.GetPath())], "Vector",
                      node_name, "Vector")
                continue
            if sid == "UsdTransform2d":
                # Blender: a Mapping node (Point): in * scale, rotated, + translation.
                mp = unique_key("Mapping", {n.name for n in tree.nodes})
                self.st_nodes[id(tree), str(src.GetPath())] = mp
                sc = self.vec4(src, "scale", 1.0)
                tr = self.vec4(src, "translation", 0.0)
                rot = src.GetInput("rotation")
                angle = float(rot.Get(self.time) or 0.0) if rot else 0.0
                tree.nodes.append(_mapping_node(mp, (tr[0], tr[1], 0.0),
                                                (0.0, 0.0, math.radians(angle)),
                                                (sc[0], sc[1], 1.0)))
                _link(tree, mp, "Vector", node_name, "Vector")
                into = (mp, "Vector")
                inner = src.GetInput("in")
                prods = inner.GetValueProducingAttributes() if inner else []
                src = UsdShade.Shader(prods[0].GetPrim()) if prods else None
                sid = src.GetIdAttr().Get() if src else None
            if sid and str(sid).startswith("UsdPrimvarReader"):
                vn = src.GetInput("varname")
                varname = str(vn.Get(self.time) or "st") if vn else "st"
                # Blender adds a UV Map node for every primvar reader, st included.
                uv_name = self.st_nodes.get((id(tree), str(src.GetPath())))
                if uv_name is None:
                    uv_name = unique_key("UV Map", {n.name for n in tree.nodes})
                    self.st_nodes[id(tree), str(src.GetPath())] = uv_name
                    tree.nodes.append(_uv_node(uv_name, varname))
                _link(tree, uv_name, "UV", *into)
        return node_name, rgb

    def image_use(self, image: str, tex: UsdShade.Shader, color: bool) -> None:
        """Another use of an image already read: Blender's import keeps one image per
        file, which any raw or non-colour ``auto`` use makes Non-Color for every use."""
        inp = tex.GetInput("sourceColorSpace")
        cs = str(inp.Get(self.time) or "auto") if inp else "auto"
        if cs == "raw" or (cs == "auto" and not color):
            self.snap.images[image].colorspace = "Non-Color"

    def vec4(self, shader: UsdShade.Shader, name: str, fallback: float) -> tuple[float, ...]:
        """A shader input as four floats (missing components: ``fallback``)."""
        inp = shader.GetInput(name)
        v = inp.Get(self.time) if inp else None
        vals = [float(x) for x in v] if v is not None else []
        return tuple(vals[:4] + [fallback] * (4 - len(vals[:4])))

    # ---- lights and world

