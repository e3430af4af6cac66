"""Which LibFunc implements which Blender shader node: a lookup table for the frontend.

``BLENDER_NODES[bl_idname]`` is a :class:`NodeEntry`: the LibFunc name (or, for table
nodes, the factory that makes one), the module whose docstring gives the parameter order
and conventions, and the node properties that become int settings with the dict that
maps Blender's enum identifiers to the setting's values.  The parameter order of every
LibFunc is ``LIBRARY[name].params`` (node inputs in socket order, then settings).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .color import COLOR_MODES
from .math import CLAMP_TYPES, MAP_RANGE_TYPES, MATH_OPS
from .mix import BLEND_TYPES
from .mapping import MAPPING_TYPES
from .normal import NORMAL_MAP_SPACES
from .textures_basic import (GRADIENT_TYPES, WAVE_BANDS_DIRECTIONS, WAVE_PROFILES,
                             WAVE_RINGS_DIRECTIONS, WAVE_TYPES)
from .textures_noise import NOISE_TYPES
from .vector_math import VECTOR_MATH_OPS
from .voronoi import VORONOI_FEATURES, VORONOI_METRICS

DIMENSIONS = {"1D": 1, "2D": 2, "3D": 3, "4D": 4}
BOOL = {False: 0, True: 1}


@dataclass(frozen=True)
class NodeEntry:
    """How one Blender node maps onto the library."""

    libfunc: str
    module: str
    settings: dict = field(default_factory=dict)  # setting param -> (node property, enum map)
    note: str = ""


BLENDER_NODES: dict[str, NodeEntry] = {
    "ShaderNodeMath": NodeEntry("math", "math", {"op": ("operation", MATH_OPS),
                                                 "use_clamp": ("use_clamp", BOOL)}),
    "ShaderNodeClamp": NodeEntry("clamp_float", "math",
                                 {"clamp_type": ("clamp_type", CLAMP_TYPES)}),
    "ShaderNodeMapRange": NodeEntry(
        "map_range | map_range_vector", "math",
        {"interpolation": ("interpolation_type", MAP_RANGE_TYPES), "use_clamp": ("clamp", BOOL)},
        "map_range for data_type FLOAT, map_range_vector for FLOAT_VECTOR"),
    "ShaderNodeVectorMath": NodeEntry("vector_math", "vector_math",
                                      {"op": ("operation", VECTOR_MATH_OPS)}),
    "ShaderNodeMix": NodeEntry(
        "mix_float | mix_vector | mix_vector_non_uniform | mix_color", "mix",
        {"blend": ("blend_type", BLEND_TYPES), "clamp_factor": ("clamp_factor", BOOL),
         "clamp_result": ("clamp_result", BOOL)},
        "by data_type (FLOAT, VECTOR + factor_mode, RGBA); ROTATION is not supported"),
    "ShaderNodeMixRGB": NodeEntry("mix_color", "mix", {"blend": ("blend_type", BLEND_TYPES)},
                                  "legacy node: clamp_factor = 1, clamp_result = use_clamp"),
    "ShaderNodeSeparateColor": NodeEntry("separate_color", "color",
                                         {"mode": ("mode", COLOR_MODES)}),
    "ShaderNodeCombineColor": NodeEntry("combine_color", "color", {"mode": ("mode", COLOR_MODES)}),
    "ShaderNodeHueSaturation": NodeEntry("hue_saturation", "color"),
    "ShaderNodeInvert": NodeEntry("invert", "color"),
    "ShaderNodeGamma": NodeEntry("gamma", "color"),
    "ShaderNodeBrightContrast": NodeEntry("bright_contrast", "color"),
    "ShaderNodeRGBToBW": NodeEntry("rgb_to_bw", "color", note="luminance = REC709_LUMINANCE"),
    "ShaderNodeValToRGB": NodeEntry("ramp.rgb_ramp(colorband_table(...))", "ramp"),
    "ShaderNodeRGBCurve": NodeEntry("curves.rgb_curves(mapping)", "curves"),
    "ShaderNodeVectorCurve": NodeEntry("curves.vector_curves(mapping)", "curves"),
    "ShaderNodeFloatCurve": NodeEntry("curves.float_curve(mapping)", "curves"),
    "ShaderNodeTexNoise": NodeEntry(
        "tex_noise", "textures_noise",
        {"dimensions": ("noise_dimensions", DIMENSIONS), "noise_type": ("noise_type", NOISE_TYPES),
         "normalize": ("normalize", BOOL)}),
    "ShaderNodeTexWhiteNoise": NodeEntry("tex_white_noise", "textures_noise",
                                         {"dimensions": ("noise_dimensions", DIMENSIONS)}),
    "ShaderNodeTexVoronoi": NodeEntry(
        "tex_voronoi", "voronoi",
        {"dimensions": ("voronoi_dimensions", DIMENSIONS),
         "feature": ("feature", VORONOI_FEATURES), "distance": ("distance", VORONOI_METRICS),
         "normalize": ("normalize", BOOL)}),
    "ShaderNodeTexChecker": NodeEntry("tex_checker", "textures_basic"),
    "ShaderNodeTexGradient": NodeEntry("tex_gradient", "textures_basic",
                                       {"gradient_type": ("gradient_type", GRADIENT_TYPES)}),
    "ShaderNodeTexMagic": NodeEntry("tex_magic", "textures_basic",
                                    {"depth": ("turbulence_depth", None)}),
    "ShaderNodeTexWave": NodeEntry(
        "tex_wave", "textures_basic",
        {"wave_type": ("wave_type", WAVE_TYPES),
         "direction": ("bands_direction | rings_direction",
                       {"BANDS": WAVE_BANDS_DIRECTIONS, "RINGS": WAVE_RINGS_DIRECTIONS}),
         "profile": ("wave_profile", WAVE_PROFILES)}),
    "ShaderNodeMapping": NodeEntry("mapping", "mapping",
                                   {"vector_type": ("vector_type", MAPPING_TYPES)}),
    "ShaderNodeSeparateXYZ": NodeEntry("separate_xyz", "mapping"),
    "ShaderNodeCombineXYZ": NodeEntry("combine_xyz", "mapping"),
    "ShaderNodeNormalMap": NodeEntry("normal_map", "normal",
                                     {"space": ("space", NORMAL_MAP_SPACES)}),
    "ShaderNodeBump": NodeEntry("bump", "normal", {"invert": ("invert", BOOL)},
                                "height at P, P + dPdx, P + dPdy: see bump_offsets"),
    "ShaderNodeFresnel": NodeEntry("fresnel", "normal"),
    "ShaderNodeLayerWeight": NodeEntry("layer_weight", "normal"),
}
