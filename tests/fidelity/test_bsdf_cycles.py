"""BSDF response of the lowered closures against Cycles, one sun light, no bounces.

Set-up: every pixel of an orthographic camera sees its own flat quad, tilted so that its
normal is one of a spread of directions over the visible hemisphere (flat shading, so the
shading normal is exactly that normal; the view direction is +Z for every pixel).  One
sun light (angle 0, no shadows, strength E) lights every case; Cycles renders one sample
per pixel with ``max_bounces = 0`` and a tiny box filter, so each pixel is exactly
``sum_lobes f * cos * E`` (a delta light is evaluated, not sampled: noise-free).

The same Blender materials go through the real exporter (``export_scene``), the frontend
(``lower_material``), ``closures.lower_surface`` and the numpy backend's ``shade`` with
the sun's light program (``compiler.lights``), at the same normals.  Each case states its
tolerance on ``|numpy - cycles|`` (absolute, in units of the pixel values, which are at
most about 1 here) and, where a model is approximated, why.  Principled cases use the
'GGX' distribution where the case is about the single-scattering lobe and 'MULTI_GGX'
(Blender's default) where it is about the energy compensation, which the frontend models
as Cycles does (a weight on the single-scattering lobe).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import bpy
import numpy as np
import pytest

from lightspeed.addon.engine.export import export_scene
from lightspeed.compiler import ir
from lightspeed.compiler.backends.numpy_backend import Env, LightInstance, shade
from lightspeed.compiler.closures import lower_surface
from lightspeed.compiler.frontends.blender_nodes import lower_light_tree, lower_material
from lightspeed.compiler.frontends.textures import load_image
from lightspeed.compiler.lights import light_instance
from tests.support.cycles_harness import reset_scene

pytestmark = [pytest.mark.blender, pytest.mark.cycles]

WIDTH = 16
ROWS = 8  # WIDTH * ROWS normals per case
SUN_STRENGTH = 2.0
MEASURED: dict[str, float] = {}


def hemisphere_normals(n: int, min_z: float = 0.12) -> np.ndarray:
    """``n`` directions spread over the cap z >= min_z (Fibonacci spiral)."""
    i = np.arange(n) + 0.5
    z = 1.0 - i / n * (1.0 - min_z)
    r = np.sqrt(1.0 - z * z)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


@dataclass
class Case:
    """One material: ``build(nodes, links)`` returns the socket for the Surface output."""

    name: str
    build: Callable
    atol: float
    why: str = ""
    front_only: bool = False  # compare only where the light is well above the true normal


def _new(tree, idname: str, **inputs):
    n = tree.nodes.new(idname)
    for key, value in inputs.items():
        if key.startswith("_"):
            setattr(n, key[1:], value)
            continue
        sock = next(s for s in n.inputs if s.identifier == key or s.name == key)
        if isinstance(value, bpy.types.NodeSocket):
            tree.links.new(value, sock)
        else:
            sock.default_value = value
    return n


def principled(tree, distribution="GGX", **kw):
    """A Principled BSDF with the given inputs (colour tuples get alpha 1)."""
    kw = {k: (tuple(v) + (1.0,) if isinstance(v, tuple) and len(v) == 3 else v)
          for k, v in kw.items()}
    return _new(tree, "ShaderNodeBsdfPrincipled", _distribution=distribution, **kw).outputs[0]


def _tangent_x(tree):
    return _new(tree, "ShaderNodeCombineXYZ", X=1.0, Y=0.0, Z=0.0).outputs[0]


CASES_TOP = [
    Case("diffuse", lambda t: _new(t, "ShaderNodeBsdfDiffuse",
                                   Color=(0.7, 0.5, 0.3, 1.0)).outputs[0], 1e-4,
         "Lambert: exact up to float32"),
    Case("diffuse_oren_nayar", lambda t: _new(t, "ShaderNodeBsdfDiffuse",
                                              Color=(0.8, 0.8, 0.8, 1.0),
                                              Roughness=0.7).outputs[0], 1e-4,
         "closures' Oren-Nayar follows Cycles' bsdf_oren_nayar.h"),
    Case("principled_dielectric_rough",
         lambda t: principled(t, **{"Base Color": (0.2, 0.4, 0.8), "Roughness": 0.6}), 3e-3,
         "GGX single scatter; layering albedo s by 16-point quadrature (Cycles: table)"),
    Case("principled_dielectric_smooth",
         lambda t: principled(t, **{"Base Color": (0.8, 0.3, 0.2), "Roughness": 0.2}), 6e-3,
         "sharp highlight: float32 D near the peak; layering as above"),
    Case("principled_dielectric_multiscatter",
         lambda t: principled(t, "MULTI_GGX", **{"Base Color": (0.5, 0.5, 0.5),
                                                "Roughness": 0.8}), 3e-3,
         "MULTI_GGX as 1 + Fms (1-E)/E with our E tables"),
    Case("principled_ior_level_tint",
         lambda t: principled(t, **{"Base Color": (0.1, 0.1, 0.1), "Roughness": 0.35,
                                    "Specular IOR Level": 0.8,
                                    "Specular Tint": (1.0, 0.6, 0.3), "IOR": 1.45}), 2e-3,
         "IOR Level remaps F0 and the IOR; Specular Tint scales F0"),
    Case("principled_metallic",
         lambda t: principled(t, **{"Base Color": (0.95, 0.7, 0.3), "Metallic": 1.0,
                                    "Roughness": 0.4, "Specular Tint": (1.0, 0.9, 0.8)}),
         1e-3, "F82-tint Fresnel"),
    Case("principled_metallic_multiscatter",
         lambda t: principled(t, "MULTI_GGX", **{"Base Color": (0.9, 0.9, 0.9),
                                                "Metallic": 1.0, "Roughness": 0.7}), 4e-3,
         "energy compensation of a bright rough metal, E and E_avg from our tables"),
    Case("principled_anisotropic",
         lambda t: principled(t, **{"Base Color": (0.9, 0.9, 0.9), "Metallic": 1.0,
                                    "Roughness": 0.5, "Anisotropic": 0.8,
                                    "Tangent": _tangent_x(t)}), 1e-3,
         "anisotropic GGX around an explicit tangent"),
    Case("glossy_ggx", lambda t: _new(t, "ShaderNodeBsdfAnisotropic", _distribution="GGX",
                                      Color=(0.9, 0.8, 0.7, 1.0), Roughness=0.3).outputs[0],
         3e-3, "GGX, no Fresnel"),
    Case("glossy_multi_ggx", lambda t: _new(t, "ShaderNodeBsdfAnisotropic",
                                            _distribution="MULTI_GGX",
                                            Color=(0.8, 0.8, 0.8, 1.0),
                                            Roughness=0.6).outputs[0], 2e-3,
         "MULTI_GGX with constant Fresnel = the colour"),
    Case("principled_coat",
         lambda t: principled(t, **{"Base Color": (0.6, 0.1, 0.1), "Roughness": 0.5,
                                    "Coat Weight": 1.0, "Coat Roughness": 0.25,
                                    "Coat Tint": (0.9, 0.9, 1.0)}), 3e-3,
         "coat GGX (always energy-compensated) + tint absorption + layering"),
    Case("principled_default_multiscatter",
         lambda t: principled(t, "MULTI_GGX", **{"Base Color": (0.8, 0.8, 0.8)}), 5e-3,
         "Blender's default Principled (MULTI_GGX, roughness 0.5)"),
    Case("principled_diffuse_roughness",
         lambda t: principled(t, **{"Base Color": (0.7, 0.7, 0.7), "Roughness": 0.5,
                                    "Diffuse Roughness": 0.8}), 6e-3,
         "Oren-Nayar base under the specular layer (Blender 4.3+)"),
    Case("principled_alpha",
         lambda t: principled(t, **{"Base Color": (0.3, 0.7, 0.3), "Roughness": 0.4,
                                    "Alpha": 0.4}), 3e-3,
         "alpha scales every lobe; the transparent part sees the black world"),
    Case("principled_transmission",
         lambda t: principled(t, **{"Base Color": (0.9, 0.9, 0.9), "Roughness": 0.3,
                                    "Transmission Weight": 1.0}), 0.02,
         "reflection lobe only: where the sun is behind a grazing surface Cycles also "
         "refracts some light through it (up to 0.013 here), which we drop"),
    Case("glass", lambda t: _new(t, "ShaderNodeBsdfGlass", _distribution="GGX",
                                 Color=(1.0, 1.0, 1.0, 1.0), Roughness=0.3,
                                 IOR=1.5).outputs[0], 0.02,
         "reflection lobe only (as principled_transmission)"),
    Case("metallic_f82", lambda t: _new(t, "ShaderNodeBsdfMetallic", _distribution="GGX",
                                        **{"Base Color": (0.9, 0.6, 0.4, 1.0),
                                           "Edge Tint": (0.9, 0.9, 0.9, 1.0),
                                           "Roughness": 0.4}).outputs[0], 1e-3,
         "Metallic BSDF node, F82 tint"),
    Case("metallic_conductor", lambda t: _new(t, "ShaderNodeBsdfMetallic",
                                              _distribution="GGX",
                                              _fresnel_type="PHYSICAL_CONDUCTOR",
                                              Roughness=0.4).outputs[0], 1e-3,
         "Metallic BSDF node, physical conductor (complex IOR)"),
    Case("sheen_node", lambda t: _new(t, "ShaderNodeBsdfSheen", _distribution="MICROFIBER",
                                      Color=(0.9, 0.9, 0.9, 1.0), Roughness=0.4).outputs[0],
         0.08, "Sheen BSDF: LTC sheen from fits (see principled_sheen)"),
    Case("principled_sheen",
         lambda t: principled(t, **{"Base Color": (0.1, 0.1, 0.3), "Roughness": 0.8,
                                    "Sheen Weight": 1.0, "Sheen Roughness": 0.5,
                                    "Sheen Tint": (1.0, 1.0, 1.0)}), 0.06,
         "Cycles' LTC sheen from MaterialX's fits of its tables: ~12% off at grazing view"),
]

CASES_EMISSION = [
    Case("emission", lambda t: _new(t, "ShaderNodeEmission", Color=(1.0, 0.5, 0.25, 1.0),
                                    Strength=1.5).outputs[0], 1e-4,
         "emission is exact"),
    Case("principled_emission",
         lambda t: principled(t, **{"Base Color": (0.0, 0.0, 0.0), "Roughness": 0.5,
                                    "Emission Color": (0.2, 0.9, 0.4),
                                    "Emission Strength": 0.5, "Specular IOR Level": 0.0}),
         1e-4, "emission with every reflective lobe off"),
]



def _emit(tree, color=None, strength=None):
    e = _new(tree, "ShaderNodeEmission")
    for key, sock in (("Color", color), ("Strength", strength)):
        if sock is not None:
            tree.links.new(sock, e.inputs[key])
    return e.outputs[0]


def _value(tree, v: float):
    node = _new(tree, "ShaderNodeValue")
    node.outputs[0].default_value = v
    return node.outputs[0]


def _muted_math(tree, linked: bool):
    m = _new(tree, "ShaderNodeMath", _operation="MULTIPLY", Value=0.3)
    m.inputs[1].default_value = 5.0
    if linked:
        tree.links.new(_value(tree, 0.7), m.inputs[0])
    m.mute = True
    return _emit(tree, strength=m.outputs[0])


CASES_EMISSION += [
    Case("convert_color_to_float",
         lambda t: _emit(t, strength=_new(t, "ShaderNodeMix", _data_type="RGBA",
                                          Factor_Float=0.0, A_Color=(0.2, 0.5, 0.9, 1.0))
                         .outputs[2]), 1e-5,
         "colour -> float is Rec. 709 luminance"),
    Case("convert_vector_to_float",
         lambda t: _emit(t, strength=_new(t, "ShaderNodeCombineXYZ", X=0.3, Y=0.6, Z=1.2)
                         .outputs[0]), 1e-5, "vector -> float is the average"),
    Case("convert_float_to_shader", lambda t: _value(t, 0.5), 1e-5,
         "a float linked to a shader socket is an emission of that strength (0.5 here)"),
    Case("blackbody_3000", lambda t: _emit(t, color=_new(t, "ShaderNodeBlackbody",
                                                         Temperature=3000.0).outputs[0]),
         1e-5, "Cycles' piecewise fit (compiler/blackbody.py)"),
    Case("blackbody_9000", lambda t: _emit(t, color=_new(t, "ShaderNodeBlackbody",
                                                         Temperature=9000.0).outputs[0]),
         1e-5, "as blackbody_3000"),
    Case("muted_unlinked", lambda t: _muted_math(t, False), 1e-5,
         "a muted node passes its first input; unlinked: that input's default"),
    Case("muted_linked", lambda t: _muted_math(t, True), 1e-5,
         "a muted node passes the linked input"),
]



def _coords(tree):
    """Object coordinates scaled by 1/4 with z fixed at 0.3 (quads are tilted, so z would
    carry the sub-pixel sample jitter)."""
    tc = tree.nodes.new("ShaderNodeTexCoord")
    mp = _new(tree, "ShaderNodeMapping", Vector=tc.outputs["Object"],
              Location=(0.0, 0.0, 0.3), Scale=(0.25, 0.25, 0.0))
    return mp.outputs[0]


def _ramp(tree, fac, interp, stops):
    r = _new(tree, "ShaderNodeValToRGB", Fac=fac)
    ramp = r.color_ramp
    ramp.interpolation = interp
    ramp.elements[0].position, ramp.elements[0].color = stops[0]
    ramp.elements[1].position, ramp.elements[1].color = stops[-1]
    for pos, col in stops[1:-1]:
        ramp.elements.new(pos).color = col
    return r


STOPS = [(0.2, (0.9, 0.1, 0.1, 1.0)), (0.5, (0.1, 0.8, 0.2, 1.0)), (0.8, (0.2, 0.3, 1.0, 1.0))]


def _noise(tree, **kw):
    return _new(tree, "ShaderNodeTexNoise", Vector=_coords(tree), Scale=2.0, Detail=3.0, **kw)


def _gradient(tree, kind):
    # fract() of the coordinates, centred: the same pattern in every case's rows.
    fr = _new(tree, "ShaderNodeVectorMath", _operation="FRACTION", Vector=_coords(tree))
    mp = _new(tree, "ShaderNodeMapping", Vector=fr.outputs[0], Location=(-0.5, -0.5, -0.3))
    return _new(tree, "ShaderNodeTexGradient", Vector=mp.outputs[0], _gradient_type=kind)


def _curves(tree):
    c = _new(tree, "ShaderNodeRGBCurve", Color=_noise(tree).outputs["Color"])
    c.mapping.curves[3].points.new(0.4, 0.7)
    c.mapping.curves[1].points.new(0.5, 0.2)
    c.mapping.update()
    return c.outputs[0]


_IMAGE_DIR: list[str] = []


def _image(name: str, float_buffer: bool = False, colorspace: str = "sRGB"):
    """An 8x6 image file (8-bit PNG, or float EXR) with varied colours and alpha."""
    import tempfile

    import OpenImageIO as oiio

    img = bpy.data.images.get(name)
    if img is not None:
        return img
    if not _IMAGE_DIR:
        _IMAGE_DIR.append(tempfile.mkdtemp(prefix="lightspeed-bsdf-"))
    rng = np.random.default_rng(7)
    px = rng.uniform(0.0, 1.0, (6, 8, 4)).astype(np.float32)
    px[..., 3] = np.linspace(0.2, 1.0, 8)[None, :]
    px[0, 0, 3] = 0.0
    path = f"{_IMAGE_DIR[0]}/{name}.{'exr' if float_buffer else 'png'}"
    out = oiio.ImageOutput.create(path)
    spec = oiio.ImageSpec(8, 6, 4, oiio.FLOAT if float_buffer else oiio.UINT8)
    out.open(path, spec)
    out.write_image(px if float_buffer else (px * 255 + 0.5).astype(np.uint8))
    out.close()
    img = bpy.data.images.load(path)
    img.name = name
    img.colorspace_settings.name = colorspace
    return img


def _tex_image(tree, interp: str, ext: str, out: str = "Color", **kw):
    tc = tree.nodes.new("ShaderNodeTexCoord")
    mp = _new(tree, "ShaderNodeMapping", Vector=tc.outputs["Object"],
              Location=(-0.31, -0.27, 0.0), Scale=(0.053, 0.061, 0.0))
    node = _new(tree, "ShaderNodeTexImage", Vector=mp.outputs[0], _interpolation=interp,
                _extension=ext)
    node.image = _image(**kw) if kw else _image("Pattern")
    return node if out == "node" else node.outputs[out]


def _emit_both(node):
    """Emission of an image node's Color at the strength of its own Alpha output."""
    return _emit(node.id_data, color=node.outputs["Color"], strength=node.outputs["Alpha"])


CASES_TEXTURES = [
    Case("image_linear_repeat", lambda t: _emit(t, color=_tex_image(t, "Linear", "REPEAT")),
         2e-3, "8-bit sRGB image, bilinear; sample jitter moves the lookup by 0.002 texel"),
    Case("image_closest_clip", lambda t: _emit(t, color=_tex_image(t, "Closest", "CLIP")),
         1e-5, "nearest texel; CLIP reads 0 outside; alpha associated in 8 bits as Cycles"),
    Case("image_cubic_mirror", lambda t: _emit(t, color=_tex_image(t, "Cubic", "MIRROR")),
         1e-3, "cubic B-spline, MIRROR"),
    Case("image_extend_alpha", lambda t: _emit_both(_tex_image(t, "Closest", "EXTEND",
                                                              "node")), 1e-5,
         "Alpha linked: Cycles un-premultiplies the colour"),
    Case("image_float_linear", lambda t: _emit(t, color=_tex_image(
        t, "Closest", "REPEAT", name="PatternF", float_buffer=True,
        colorspace="Linear Rec.709")), 1e-5, "float image, scene linear"),

    Case("tex_checker", lambda t: _emit(t, color=_new(
        t, "ShaderNodeTexChecker", Vector=_coords(t), Color1=(0.9, 0.2, 0.1, 1.0),
        Color2=(0.1, 0.3, 0.8, 1.0), Scale=1.7).outputs["Color"]), 1e-6, "svm_checker"),
    Case("tex_gradient_linear", lambda t: _emit(t, color=_gradient(t, "LINEAR").outputs[0]),
         5e-4, "svm_gradient; the +-0.005 px sample jitter moves x by up to 0.00125 here"),
    Case("tex_gradient_sphere", lambda t: _emit(t, color=_gradient(t, "QUADRATIC_SPHERE")
                                                .outputs[0]), 5e-4, "as tex_gradient_linear"),
    Case("tex_gradient_radial", lambda t: _emit(t, color=_gradient(t, "RADIAL").outputs[0]),
         5e-4, "as tex_gradient_linear"),
    Case("tex_noise", lambda t: _emit(t, color=_noise(t).outputs["Color"]), 2e-3,
         "node library noise; sub-pixel sample jitter (+-0.005 px) moves the lookup"),
    Case("ramp_ease", lambda t: _emit(t, color=_ramp(t, _gradient(t, "LINEAR").outputs[1],
                                                     "EASE", STOPS).outputs[0]), 2e-3,
         "Cycles' 256-entry ramp table, reproduced"),
    Case("ramp_bspline", lambda t: _emit(t, color=_ramp(t, _gradient(t, "LINEAR").outputs[1],
                                                        "B_SPLINE", STOPS).outputs[0]), 2e-3,
         "Cycles' 256-entry ramp table, reproduced"),
    Case("ramp_constant", lambda t: _emit(t, color=_ramp(t, _gradient(t, "LINEAR").outputs[1],
                                                         "CONSTANT", STOPS).outputs[0]), 1e-6,
         "steps at Cycles' table cells"),
    Case("rgb_curves", lambda t: _emit(t, color=_curves(t)), 2e-3,
         "Blender's curve map port + Cycles' table; noise jitter as tex_noise"),
    Case("mix_overlay", lambda t: _emit(t, color=_new(
        t, "ShaderNodeMix", _data_type="RGBA", _blend_type="OVERLAY", Factor_Float=0.7,
        A_Color=_new(t, "ShaderNodeTexChecker", Vector=_coords(t)).outputs["Color"],
        B_Color=(0.3, 0.6, 0.9, 1.0)).outputs[2]), 1e-5, "node library mix_color"),
    Case("hue_saturation", lambda t: _emit(t, color=_new(
        t, "ShaderNodeHueSaturation", Hue=0.3, Saturation=1.4,
        Color=_gradient(t, "LINEAR").outputs[0]).outputs[0]), 5e-4,
         "node library; jitter as tex_gradient_linear"),
    Case("tex_voronoi_f1", lambda t: _emit(t, color=_new(
        t, "ShaderNodeTexVoronoi", Vector=_coords(t), Scale=1.5, _feature="F1",
        _distance="EUCLIDEAN").outputs["Color"]), 1e-5, "node library Voronoi (cell colour)"),
    Case("tex_voronoi_smooth", lambda t: _emit(t, strength=_new(
        t, "ShaderNodeTexVoronoi", Vector=_coords(t), Scale=1.5, _feature="SMOOTH_F1",
        _distance="MANHATTAN").outputs["Distance"]), 2e-3,
         "node library Voronoi; jitter as tex_noise"),
    Case("tex_magic", lambda t: _emit(t, color=_new(
        t, "ShaderNodeTexMagic", Vector=_coords(t), Scale=2.0, _turbulence_depth=3)
        .outputs["Color"]), 1e-2,
         "node library Magic: high frequency, so the +-0.005 px jitter moves it most"),
    Case("tex_wave_rings", lambda t: _emit(t, color=_new(
        t, "ShaderNodeTexWave", Vector=_coords(t), Scale=1.0, _wave_type="RINGS",
        _rings_direction="SPHERICAL", _wave_profile="TRI").outputs["Color"]), 3e-3,
         "node library Wave; jitter as tex_noise"),
    Case("mapping_texture", lambda t: _emit(t, color=_new(
        t, "ShaderNodeTexChecker", Scale=1.0, Vector=_new(
            t, "ShaderNodeMapping", _vector_type="TEXTURE", Vector=_coords(t),
            Location=(0.3, 0.1, 0.0), Rotation=(0.0, 0.0, 0.4), Scale=(1.5, 0.7, 1.0))
        .outputs[0]).outputs["Color"]), 1e-6, "Mapping TEXTURE type into a checker"),
    Case("fresnel", lambda t: _emit(t, strength=_new(t, "ShaderNodeFresnel", IOR=1.45)
                                    .outputs[0]), 1e-5, "fresnel_dielectric_cos(N.I)"),
    Case("layer_weight_facing", lambda t: _emit(t, strength=_new(
        t, "ShaderNodeLayerWeight", Blend=0.3).outputs["Facing"]), 1e-5, "svm_layer_weight"),
    Case("geometry_normal", lambda t: _emit(t, color=_new(
        t, "ShaderNodeVectorMath", _operation="MULTIPLY_ADD",
        Vector=t.nodes.new("ShaderNodeNewGeometry").outputs["Normal"],
        Vector_001=(0.5, 0.5, 0.5), Vector_002=(0.5, 0.5, 0.5)).outputs[0]), 1e-5,
         "the shading normal"),
    Case("generated_coords", lambda t: _emit(t, color=_new(
        t, "ShaderNodeSeparateXYZ", Vector=t.nodes.new("ShaderNodeTexCoord")
        .outputs["Generated"]).outputs["X"]), 1e-3,
         "Generated from the exported texture space (x only: z carries sample jitter)"),
]


def _bump_diffuse(tree):
    sep = _new(tree, "ShaderNodeSeparateXYZ",
               Vector=tree.nodes.new("ShaderNodeTexCoord").outputs["Object"])
    wave = _new(tree, "ShaderNodeMath", _operation="SINE",
                Value=_new(tree, "ShaderNodeMath", _operation="MULTIPLY", Value=sep.outputs[0],
                           Value_001=0.3).outputs[0])
    bump = _new(tree, "ShaderNodeBump", Strength=1.0, Distance=1.0, Height=wave.outputs[0])
    return _new(tree, "ShaderNodeBsdfDiffuse", Color=(0.8, 0.8, 0.8, 1.0),
                Normal=bump.outputs[0]).outputs[0]


def _displaced_diffuse(tree):
    sep = _new(tree, "ShaderNodeSeparateXYZ",
               Vector=tree.nodes.new("ShaderNodeTexCoord").outputs["Object"])
    wave = _new(tree, "ShaderNodeMath", _operation="SINE",
                Value=_new(tree, "ShaderNodeMath", _operation="MULTIPLY", Value=sep.outputs[0],
                           Value_001=0.3).outputs[0])
    disp = _new(tree, "ShaderNodeDisplacement", Height=wave.outputs[0], Midlevel=0.0,
                Scale=1.0, _space="WORLD")
    diffuse = _new(tree, "ShaderNodeBsdfDiffuse", Color=(0.8, 0.8, 0.8, 1.0)).outputs[0]
    return diffuse, disp.outputs[0]


CASES_TOP.append(Case("displacement_bump_only", _displaced_diffuse, 0.01,
                      "Material displacement with Cycles' default Bump Only method: as "
                      "bump_diffuse", front_only=True))
CASES_TOP.append(Case("bump_diffuse", _bump_diffuse, 0.01,
                      "Bump of sin(0.3 x): our 1e-3 world-unit finite difference against "
                      "Cycles' forward difference over 0.1 pixel footprint: O(k * step) "
                      "apart.  Near the terminator Cycles' closure evaluation also applies its "
                      "bump shadowing term and skips reflection closures with the light below "
                      "Ng, which closures.lower_surface does not model: only pixels with "
                      "dot(Ng, L) > 0.3 are compared",
                      front_only=True))

CASES_BOTTOM = [
    Case("translucent", lambda t: _new(t, "ShaderNodeBsdfTranslucent",
                                       Color=(0.6, 0.8, 0.4, 1.0)).outputs[0], 2e-4,
         "Lambert on the back side: exact up to float32"),
]


def _reset():
    sc = reset_scene()
    world = bpy.data.worlds.new("World")
    world.color = (0.0, 0.0, 0.0)
    bg = world.node_tree.nodes.get("Background")
    if bg is not None:
        bg.inputs["Strength"].default_value = 0.0
    sc.world = world
    return sc


def render(cases: list[Case], light_dir: np.ndarray, tmp_path,
           point_light: Callable | None = None) -> tuple[np.ndarray, np.ndarray, list]:
    """Cycles pixels (K, N, 3) and the numpy evaluation (K, N, 3) of the same cases.

    ``point_light(light)``, when given, replaces the sun by a point light above the
    quads and may give it a node tree; the numpy side then lowers the light's tree.
    """
    import OpenImageIO as oiio

    sc = _reset()
    n = WIDTH * ROWS
    normals = hemisphere_normals(n)
    k = len(cases)
    w, h = WIDTH, ROWS * k
    sc.render.resolution_x, sc.render.resolution_y = w, h
    sc.render.resolution_percentage = 100
    ii, jj = np.meshgrid(np.arange(w), np.arange(h))
    ii, jj = ii.ravel(), jj.ravel()
    case_of = jj // ROWS
    elem_of = (jj % ROWS) * w + ii
    nrm = normals[elem_of]
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
    verts = np.zeros((ii.size, 4, 3))
    verts[:, :, 0] = ii[:, None] + corners[None, :, 0]
    verts[:, :, 1] = jj[:, None] + corners[None, :, 1]
    dx = verts[:, :, 0] - (ii[:, None] + 0.5)
    dy = verts[:, :, 1] - (jj[:, None] + 0.5)
    verts[:, :, 2] = -(nrm[:, None, 0] * dx + nrm[:, None, 1] * dy) / nrm[:, None, 2]
    mesh = bpy.data.meshes.new("quads")
    mesh.vertices.add(ii.size * 4)
    mesh.vertices.foreach_set("co", verts.reshape(-1).astype(np.float32))
    mesh.loops.add(ii.size * 4)
    mesh.loops.foreach_set("vertex_index", np.arange(ii.size * 4, dtype=np.int32))
    mesh.polygons.add(ii.size)
    mesh.polygons.foreach_set("loop_start", np.arange(0, ii.size * 4, 4, dtype=np.int32))
    mesh.update()
    mesh.validate()
    mesh.polygons.foreach_set("use_smooth", np.zeros(ii.size, dtype=bool))
    mesh.polygons.foreach_set("material_index", case_of.astype(np.int32))
    obj = bpy.data.objects.new("quads", mesh)
    obj.visible_shadow = False  # tilted neighbours must not shadow each other
    sc.collection.objects.link(obj)
    for case in cases:
        mat = bpy.data.materials.new(case.name)
        # Emissive quads must not light their neighbours (Cycles samples mesh emission).
        mat.cycles.emission_sampling = "NONE"
        tree = mat.node_tree
        for nd in list(tree.nodes):
            tree.nodes.remove(nd)
        out = tree.nodes.new("ShaderNodeOutputMaterial")
        built = case.build(tree)
        surface, disp = built if isinstance(built, tuple) else (built, None)
        tree.links.new(surface, out.inputs["Surface"])
        if disp is not None:
            tree.links.new(disp, out.inputs["Displacement"])
        mesh.materials.append(mat)

    cam = bpy.data.cameras.new("cam")
    cam.type = "ORTHO"
    cam.ortho_scale = float(max(w, h))
    cam.clip_start, cam.clip_end = 0.01, 100.0
    cam_obj = bpy.data.objects.new("cam", cam)
    cam_obj.location = (w / 2, h / 2, 20.0)
    sc.collection.objects.link(cam_obj)
    sc.camera = cam_obj

    if point_light is None:
        sun = bpy.data.lights.new("Sun", "SUN")
        sun.energy = SUN_STRENGTH
        sun.angle = 0.0
        sun.use_shadow = False
        sun_obj = bpy.data.objects.new("Sun", sun)
        from mathutils import Vector

        sun_obj.rotation_euler = Vector(tuple(-light_dir)).to_track_quat("-Z", "Y").to_euler()
        sun_obj.location = (w / 2, h / 2, 30.0)
    else:
        lamp = bpy.data.lights.new("Sun", "POINT")
        lamp.shadow_soft_size = 0.0
        lamp.use_shadow = False
        point_light(lamp)
        sun_obj = bpy.data.objects.new("Sun", lamp)
        sun_obj.location = (w * 0.3, h * 0.6, 6.0)
    sc.collection.objects.link(sun_obj)

    path = str(tmp_path / "bsdf.exr")
    sc.render.filepath = path
    bpy.ops.render.render(write_still=True)
    img = oiio.ImageInput.open(path)
    spec = img.spec()
    px = np.asarray(img.read_image(0, 0, 0, 3, "float"), dtype=np.float32)
    img.close()
    px = px.reshape(spec.height, spec.width, 3)[::-1][jj, ii]
    cycles = np.zeros((k, n, 3), np.float32)
    cycles[case_of, elem_of] = px

    snap = export_scene(bpy.context.evaluated_depsgraph_get())
    light = light_instance(snap.light("Sun"))
    if point_light is not None:
        prog, params, _ = lower_light_tree(snap, snap.light("Sun"))
        light = LightInstance(prog, {**light.params, **params}, 1, "Sun")
    ours = np.zeros_like(cycles)
    diags = []
    mesh = snap.meshes[snap.instance("quads").mesh]
    centre = np.stack([ii + 0.5, jj + 0.5, np.zeros(ii.size)], axis=-1)
    loc, size = np.asarray(mesh.texspace_location), np.asarray(mesh.texspace_size)
    geom_all = {"object": centre, "generated": ((centre - loc) / size + 1.0) * 0.5}
    geom = {"N": normals.astype(np.float32), "Ng": normals.astype(np.float32),
            "I": np.tile(np.float32([0.0, 0.0, 1.0]), (n, 1)),
            "backfacing": np.zeros(n, np.float32),
            "tangent": np.tile(np.float32([1.0, 0.0, 0.0]), (n, 1))}
    for ci, case in enumerate(cases):
        sel = np.flatnonzero(case_of == ci)
        order = sel[np.argsort(elem_of[sel])]
        geom["P"] = geom["object"] = geom_all["object"][order].astype(np.float32)
        if point_light is not None:  # the hit point is on the tilted quad, z = 0 at centres
            geom["P"] = geom["object"]
        geom["generated"] = geom_all["generated"][order].astype(np.float32)
        prog, d = lower_material(snap, case.name, set())
        ir.validate(prog)
        diags.extend(d)
        low = lower_surface(prog)
        images = {x.attr("image"): load_image(snap, x.attr("image"))
                  for x in low.nodes if x.op == "tex2d"}
        ours[ci] = shade(low, Env(n=n, geom=geom, images=images), [light])
    return cycles, ours, diags


def _check(cases: list[Case], cycles: np.ndarray, ours: np.ndarray,
           light: np.ndarray) -> list[str]:
    failures = []
    front = hemisphere_normals(WIDTH * ROWS) @ light > 0.3
    for ci, case in enumerate(cases):
        keep = front if case.front_only else np.ones_like(front)
        err = float(np.abs(ours[ci] - cycles[ci])[keep].max())
        scale = float(np.abs(cycles[ci]).max())
        MEASURED[case.name] = err
        print(f"{case.name:38s} max|err| {err:.2e}  (max value {scale:.3f}, tol {case.atol})")
        assert np.isfinite(ours[ci]).all(), case.name
        if not err <= case.atol:
            i = int(np.argmax(np.abs(ours[ci] - cycles[ci]).max(axis=1) * keep))
            failures.append(f"{case.name}: max error {err:.3g} > {case.atol} ({case.why}); "
                            f"worst normal {hemisphere_normals(WIDTH * ROWS)[i]}: cycles "
                            f"{cycles[ci, i]} ours {ours[ci, i]}")
    return failures


def test_bsdfs_lit_from_above(tmp_path):
    """Every reflective closure with the sun above the surfaces."""
    light = np.array([0.45, 0.25, 0.86])
    light /= np.linalg.norm(light)
    cycles, ours, _ = render(CASES_TOP, light, tmp_path)
    failures = _check(CASES_TOP, cycles, ours, light)
    assert not failures, "\n".join(failures)


def test_emission(tmp_path):
    """Emission (own render: with bounces off, BSDF rays still see emissive neighbours)."""
    light = np.array([0.45, 0.25, 0.86])
    light /= np.linalg.norm(light)
    cycles, ours, _ = render(CASES_EMISSION, light, tmp_path)
    failures = _check(CASES_EMISSION, cycles, ours, light)
    assert not failures, "\n".join(failures)


def test_texture_and_input_nodes(tmp_path):
    """Texture, colour and geometry nodes through Emission, with object coordinates."""
    light = np.array([0.45, 0.25, 0.86])
    light /= np.linalg.norm(light)
    cycles, ours, _ = render(CASES_TEXTURES, light, tmp_path)
    failures = _check(CASES_TEXTURES, cycles, ours, light)
    for ci, case in enumerate(CASES_TEXTURES):  # no case may be vacuous
        assert float(np.std(cycles[ci])) > 0.01 or case.name.startswith("fresnel"), case.name
    assert not failures, "\n".join(failures)


def test_translucent_lit_from_behind(tmp_path):
    """Translucent: the sun below the surfaces, seen from above."""
    light = np.array([0.3, -0.2, -0.93])
    light /= np.linalg.norm(light)
    cycles, ours, _ = render(CASES_BOTTOM, light, tmp_path)
    failures = _check(CASES_BOTTOM, cycles, ours, light)
    assert float(cycles.max()) > 0.05, "the back-lit translucent case received no light"
    assert not failures, "\n".join(failures)


def _light_tree(lamp, falloff: str | None):
    """Emission colour/strength (and optionally a Light Falloff output) in a light tree."""
    lamp.energy = 800.0
    lamp.use_nodes = True
    tree = lamp.node_tree
    emission = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeEmission")
    emission.inputs["Color"].default_value = (1.0, 0.6, 0.3, 1.0)
    emission.inputs["Strength"].default_value = 1.5
    if falloff is not None:
        fo = tree.nodes.new("ShaderNodeLightFalloff")
        fo.inputs["Strength"].default_value = 0.2
        fo.inputs["Smooth"].default_value = 2.0
        tree.links.new(fo.outputs[falloff], emission.inputs["Strength"])


@pytest.mark.parametrize("falloff", [None, "Linear", "Constant"])
def test_light_node_tree(tmp_path, falloff):
    """A point light with a node tree (Emission colour/strength, Light Falloff) against
    Cycles, on the diffuse case: lower_light_tree multiplies the light program."""
    cases = [c for c in CASES_TOP if c.name == "diffuse"]
    cycles, ours, _ = render(cases, np.zeros(3), tmp_path,
                             point_light=lambda lamp: _light_tree(lamp, falloff))
    err = float(np.abs(ours - cycles).max())
    MEASURED[f"light_tree_{falloff}"] = err
    print(f"light tree falloff={falloff}: max|err| {err:.2e} (max {cycles.max():.3f})")
    assert float(cycles.max()) > 0.05
    assert err <= 2e-3 * max(1.0, float(cycles.max())), err
