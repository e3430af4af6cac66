"""The Blackbody node (Cycles' svm_node_blackbody) as a library op.

LibFuncs
--------
``blackbody(temperature) -> (color)``
    ShaderNodeBlackbody: the colour of a black body at ``temperature`` kelvin in linear
    Rec. 709, clamped to >= 0; constant below 800 K and from 12000 K up.  The function,
    its table and its GLSL live in :mod:`lightspeed.compiler.blackbody`, which the lights
    and the USD importer use too.
"""

from __future__ import annotations

import numpy as np

from ..blackbody import blackbody_glsl, blackbody_rgb_np
from . import LibFunc, register
from ._util import batch_size, out_vec, scal


def blackbody_np(temperature: np.ndarray) -> tuple[np.ndarray]:
    """numpy definition of ``blackbody`` (``compiler.blackbody.blackbody_rgb_np``)."""
    t = scal(temperature)
    return (out_vec(blackbody_rgb_np(t), batch_size(t)),)


register(LibFunc(
    name="blackbody",
    params=(("temperature", "float"),),
    outputs=(("color", "color"),),
    numpy=blackbody_np,
    glsl=blackbody_glsl("blackbody"),
    doc="ShaderNodeBlackbody (Temperature, kelvin).",
    ranges=(("temperature", 500.0, 16000.0),),
))
