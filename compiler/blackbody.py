"""The colour of a black body: the one implementation used by the Blackbody shader node,
by light colour temperature and by the USD importer's ``colorTemperature``.

It follows what Cycles does (Blender 4.x/5.0, ``svm_node_blackbody``): a piecewise fit
of the Planckian locus evaluated directly in linear Rec. 709, then converted to the
scene's linear colour space and clamped to >= 0 per channel.  There is no luminance
normalisation (older Blender versions divided by the luminance; 4.x does not), so the
result is about 1 in luminance near 6500 K only by construction of the fit.

* 800 K <= t < 12000 K: seven segments with breakpoints 965, 1167, 1449, 1902, 3315 and
  6365 K; red and green are ``a / t + b t + c``, blue is the cubic ``((a t + b) t + c) t
  + d``.
* t >= 12000 K: the constant colour of the fit's upper end.
* t < 800 K (including 0, negative and NaN temperatures, which compare false with every
  breakpoint): the constant colour Cycles uses for "very dim, deep red" (it matches OSL).
  Its green and blue are negative and clamp to 0.

The scene linear space is Blender's default, linear Rec. 709, so the colour-space
conversion is the identity here.  Blender's light ``temperature_color`` is the same
function (measured against bpy 5.0.1 in tests/compiler/test_usd_blender.py), and
tests/fidelity/test_blackbody_cycles.py compares this module with Cycles renders of the
node and of a light with ``use_temperature``.

:func:`blackbody_rgb` is the scalar (float64) form for constants; :func:`blackbody_rgb_np`
is the vectorised float32 form, evaluated with the same operations in the same order as
Cycles' kernel, for arrays of temperatures; :func:`blackbody_glsl` is its GLSL twin, made
from the same table.  The node library's ``blackbody`` op (``nodelib/blackbody.py``) is
the last two, so the IR, the constant the frontend folds and the lights agree.
"""

from __future__ import annotations

import numpy as np

__all__ = ["blackbody_rgb", "blackbody_rgb_np", "blackbody_rgb_unclamped", "blackbody_glsl",
           "BLACKBODY_MIN_K", "BLACKBODY_MAX_K"]

# Below this the colour is constant (dim red); at and above BLACKBODY_MAX_K it is constant.
BLACKBODY_MIN_K = 800.0
BLACKBODY_MAX_K = 12000.0

# The fit's data (the coefficients Cycles' kernel tables hold): segment i covers
# [_KNOTS[i-1], _KNOTS[i]) with _KNOTS[-1] = 800 K and _KNOTS[7] = 12000 K.
_KNOTS = (965.0, 1167.0, 1449.0, 1902.0, 3315.0, 6365.0)
_RED = ((1.61919106e+03, -2.05010916e-03, 5.02995757e+00),
        (2.48845471e+03, -1.11330907e-03, 3.22621544e+00),
        (3.34143193e+03, -4.86551192e-04, 1.76486769e+00),
        (4.09461742e+03, -1.27446582e-04, 7.25731635e-01),
        (4.67028036e+03, 2.91258199e-05, 1.26703442e-01),
        (4.59509185e+03, 2.87495649e-05, 1.50345020e-01),
        (3.78717450e+03, 9.35907826e-06, 3.99075871e-01))
_GREEN = ((-4.88999748e+02, 6.04330754e-04, -7.55807526e-02),
          (-7.55994277e+02, 3.16730098e-04, 4.78306139e-01),
          (-1.02363977e+03, 1.20223470e-04, 9.36662319e-01),
          (-1.26571316e+03, 4.87340896e-06, 1.27054498e+00),
          (-1.42529332e+03, -4.01150431e-05, 1.43972784e+00),
          (-1.17554822e+03, -2.16378048e-05, 1.30408023e+00),
          (-5.00799571e+02, -4.59832026e-06, 1.09098763e+00))
_BLUE = ((5.96945309e-11, -4.85742887e-08, -9.70622247e-05, -4.07936148e-03),
         (2.40430366e-11, 5.55021075e-08, -1.98503712e-04, 2.89312858e-02),
         (-1.40949732e-11, 1.89878968e-07, -3.56632824e-04, 9.10767778e-02),
         (-3.61460868e-11, 2.84822009e-07, -4.93211319e-04, 1.56723440e-01),
         (-1.97075738e-11, 1.75359352e-07, -2.50542825e-04, -2.22783266e-02),
         (-1.61997957e-13, -1.64216008e-08, 3.86216271e-04, -7.38077418e-01),
         (6.72650283e-13, -2.73078809e-08, 4.24098264e-04, -7.52335691e-01))
# Unclamped colours outside the fitted range.
_HOT = (0.8262954810464208, 0.9945080501520986, 1.566307710274283)
_COLD = (5.413294490189271, -0.20319390035873933, -0.0822535242887164)


def _segment(t: float) -> int:
    """Index of the fit segment holding ``BLACKBODY_MIN_K <= t < BLACKBODY_MAX_K``."""
    return sum(t >= k for k in _KNOTS)


def blackbody_rgb_unclamped(kelvin: float) -> tuple[float, float, float]:
    """The fit itself in linear Rec. 709, before the clamp to >= 0 (may be negative)."""
    t = float(kelvin)
    if t >= BLACKBODY_MAX_K:
        return _HOT
    if not t >= BLACKBODY_MIN_K:  # below the range, or NaN
        return _COLD
    r, g, b = _RED[_segment(t)], _GREEN[_segment(t)], _BLUE[_segment(t)]
    inv = 1.0 / t
    return (r[0] * inv + r[1] * t + r[2], g[0] * inv + g[1] * t + g[2],
            ((b[0] * t + b[1]) * t + b[2]) * t + b[3])


def blackbody_rgb(kelvin: float) -> tuple[float, float, float]:
    """Blackbody colour of a temperature in kelvin, linear Rec. 709, each channel >= 0.

    What Cycles' Blackbody node outputs and what Blender's ``Light.temperature_color``
    holds for ``kelvin`` (see the module docstring for the ranges).
    """
    rgb = blackbody_rgb_unclamped(kelvin)
    return tuple(c if c > 0.0 else 0.0 for c in rgb)  # type: ignore[return-value]


def blackbody_rgb_np(kelvin: np.ndarray) -> np.ndarray:
    """:func:`blackbody_rgb` of every temperature in ``kelvin`` (any shape), float32.

    Returns shape ``kelvin.shape + (3,)``.  Evaluated in float32 as Cycles' kernel does,
    so it agrees with the scalar form to float32 rounding (a few ulps).
    """
    t = np.asarray(kelvin, dtype=np.float32)
    seg = np.zeros(t.shape, dtype=np.intp)
    for k in _KNOTS:
        seg += t >= np.float32(k)
    red = np.asarray(_RED, dtype=np.float32)[seg]
    green = np.asarray(_GREEN, dtype=np.float32)[seg]
    blue = np.asarray(_BLUE, dtype=np.float32)[seg]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.float32(1.0) / t
        r = red[..., 0] * inv + red[..., 1] * t + red[..., 2]
        g = green[..., 0] * inv + green[..., 1] * t + green[..., 2]
        b = ((blue[..., 0] * t + blue[..., 1]) * t + blue[..., 2]) * t + blue[..., 3]
    rgb = np.stack([r, g, b], axis=-1)
    hot = t >= np.float32(BLACKBODY_MAX_K)
    cold = ~(t >= np.float32(BLACKBODY_MIN_K)) & ~hot
    rgb = np.where(hot[..., None], np.asarray(_HOT, dtype=np.float32), rgb)
    rgb = np.where(cold[..., None], np.asarray(_COLD, dtype=np.float32), rgb)
    return np.maximum(rgb, np.float32(0.0)).astype(np.float32)



def _glsl_array(name: str, rows: tuple[tuple[float, ...], ...]) -> str:
    values = ", ".join(f"{v!r}" for row in rows for v in row)
    return f"const float {name}[{sum(map(len, rows))}] = float[]({values});"


def blackbody_glsl(name: str = "blackbody") -> str:
    """GLSL 4.30 source of ``void <name>(in float temperature, out vec3 color)``: the
    same function as :func:`blackbody_rgb_np` (float32), from the same table."""
    p = name.upper()
    knots = " + ".join(f"int(t >= {k!r})" for k in _KNOTS)
    return f"""
{_glsl_array(p + "_R", _RED)}
{_glsl_array(p + "_G", _GREEN)}
{_glsl_array(p + "_B", _BLUE)}
void {name}(in float t, out vec3 color) {{
  if (t >= {BLACKBODY_MAX_K!r}) {{
    color = vec3({", ".join(map(repr, _HOT))});
  }} else if (!(t >= {BLACKBODY_MIN_K!r})) {{
    color = vec3({", ".join(map(repr, _COLD))});
  }} else {{
    int i = {knots};
    float inv = 1.0 / t;
    color = vec3({p}_R[3 * i] * inv + {p}_R[3 * i + 1] * t + {p}_R[3 * i + 2],
                 {p}_G[3 * i] * inv + {p}_G[3 * i + 1] * t + {p}_G[3 * i + 2],
                 (({p}_B[4 * i] * t + {p}_B[4 * i + 1]) * t + {p}_B[4 * i + 2]) * t
                     + {p}_B[4 * i + 3]);
  }}
  color = max(color, vec3(0.0));
}}
"""
