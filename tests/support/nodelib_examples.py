"""Representative table-baked library functions (ramps and curves), registered by the
node-library tests of every backend so the registry they parametrise over does not
depend on which test module was collected first."""

from __future__ import annotations

import numpy as np


def register_table_examples() -> None:
    """Table-baked LibFuncs exist per ramp / curve: register a few representative ones
    (every interpolation kind, both extend modes) so that they are tested like the rest."""
    from lightspeed.compiler.nodelib.curves import (CurveData, CurveMappingData, float_curve,
                                                    rgb_curves, vector_curves)
    from lightspeed.compiler.nodelib.ramp import colorband_table, rgb_ramp
    pos = np.array([0.1, 0.4, 0.4, 0.9], np.float32)
    col = np.array([[1, 0, 0, 1], [0, 1, 0, 0.5], [0, 0, 1, 0.2], [1, 1, 1, 0]], np.float32)
    for ip, mode in (("LINEAR", "RGB"), ("CONSTANT", "RGB"), ("B_SPLINE", "RGB"),
                     ("LINEAR", "HSV")):
        rgb_ramp(colorband_table(pos, col, ip, mode), interpolate=(ip != "CONSTANT"))
    c1 = CurveData(((0.0, 0.1), (0.3, 0.7), (1.0, 0.9)), ("AUTO", "VECTOR", "AUTO"))
    c2 = CurveData(((-0.2, 0.0), (0.5, 0.2), (1.1, 1.0)), ("AUTO_CLAMPED",) * 3)
    for extend in ("HORIZONTAL", "EXTRAPOLATED"):
        rgb_curves(CurveMappingData((c1, c2, c1, c2), extend=extend))
        vector_curves(CurveMappingData((c2, c1, c2), -1.0, 1.0, extend))
        float_curve(CurveMappingData((c1,), extend=extend))
