"""USD for :class:`~lightspeed.compiler.scene.SceneSnapshot` (usd-core, never bpy).

``write_usd`` writes a stage that other tools read as ordinary USD *and* that
``read_usd`` turns back into exactly the snapshot it came from.  ``read_usd`` also reads
stages written by other tools (Blender's USD export included) from the standard schemas.

Layout of a file written here (Z up, metersPerUnit 1, defaultPrim ``/root``)::

    /root                      Xform  lightspeed:formatVersion, lightspeed:scene (JSON)
    /root/Meshes               class Scope (abstract: renderers skip the prototypes)
    /root/Meshes/<mesh>        Mesh   points, faceVertexCounts (all 3), faceVertexIndices,
                                      primvars:normals (faceVarying), UV maps as texCoord2f
                                      faceVarying primvars (the render UV map is "st"),
                                      colour and generic attributes as faceVarying
                                      primvars, primvars:lightspeed:materialIndex (uniform
                                      int), primvars:lightspeed:tangent_<uv> (float4),
                                      GeomSubsets slot_<i> (familyName materialBind),
                                      lightspeed:mesh (JSON)
    /root/Objects/<instance>   Xform  xformOp:transform (static matrix as default value,
                                      one time sample per motion time at frame + time),
                                      lightspeed:instance (JSON)
    /root/Objects/<instance>/<instance>
                               Mesh   internal reference to /root/Meshes/<mesh>, material
                                      bindings (on the prim, or on its slot_<i> subsets)
    /root/Camera               Camera focalLength/apertures in tenths of a scene unit (as
                                      Blender writes them: 35 mm -> 0.35), clippingRange,
                                      fStop, focusDistance, shutter:open/close, transform
    /root/Lights/<light>       SphereLight (+ShapingAPI) / RectLight / DiskLight /
                               DistantLight, ShadowAPI, light/shadow link collections,
                               lightspeed:light (JSON)
    /root/Materials/<mat>      Material -> PreviewSurface (UsdPreviewSurface), Texture_<n>
                               (UsdUVTexture), UV_<n> (UsdPrimvarReader_float2),
                               lightspeed:material (JSON: the whole node tree)
    /root/Images/<image>       untyped prims under a class prim: lightspeed:image (JSON)
                               and its arrays; packed bytes base64 in
                               lightspeed:image:packed_data
    /root/World                DomeLight (colour, strength), lightspeed:world (JSON)
    /root/Render/Settings      RenderSettings (resolution, pixelAspectRatio, camera)

Every ``lightspeed:<kind>`` attribute is a JSON document ``{"data": ..., "arrays": ...}``:
``data`` is the object's plain form (as ``scene._to_plain`` makes it, so any field added
to the dataclasses later travels without changes here) and ``arrays`` maps each array in
it to the USD attribute that holds it (the real geometry attribute where there is one,
else a typed ``lightspeed:<kind>:<field>`` attribute or a base64 string), with dtype and
shape, so the round trip is exact.

Blender -> USD light conversions (measured with bpy 5.0.1's ``wm.usd_export``; this
module writes the same and inverts them when reading):

* point/spot: SphereLight, normalize=1, intensity = W / pi, radius = shadow_soft_size
  (treatAsPoint when 0); spot: ShapingAPI cone:angle = degrees(spot_size) / 2,
  cone:softness = spot_blend.
* area: intensity = W / pi, normalize = Light.normalize; SQUARE -> RectLight width =
  height = size; RECTANGLE -> RectLight width = size, height = size_y; DISK and ELLIPSE
  -> DiskLight radius = size / 2.
* sun: DistantLight intensity = strength / 4, angle = degrees(angle) / 2.
* all: inputs:exposure = exposure, inputs:color = color, inputs:diffuse and
  inputs:specular = the diffuse and specular factors.  Blender writes
  enableColorTemperature=1 for every light and colorTemperature when it is not 6500,
  whether use_temperature is on or not; the writer writes color * temperature_color
  with enableColorTemperature=0, and the importer reads a temperature other than 6500 K
  as Blender's (use_temperature, temperature_color = ``compiler.blackbody.blackbody_rgb``,
  the fit Cycles and Blender use).

Blender's importer applies the same inverses to the files written here.  Other tools'
stages are read as Blender's importer builds them, not as the UsdLux spec reads them
(``docs/usd.md`` lists every difference): power = pi * intensity (sun: 4 * intensity)
with ``normalize`` as Blender's, whose Cycles factors for point lights (4 pi r^2) and
suns (pi sin^2(angle / 2)) are folded into the energy; sphere light radii in scene units;
spots only where a cone angle is authored; enableColorTemperature on at any temperature;
implicit prims tessellated as Blender does, without material bindings.  metersPerUnit and
upAxis (USD's fallbacks 0.01 and Y when unauthored) go into the world matrices (Y up
turns +90 degrees about X); camera lengths are tenths of a scene unit; polygons are fan
triangulated (a left-handed face's corners reversed first, as Blender does); missing
normals are Blender's smooth vertex normals; subdivision schemes are not applied (the
control cage); materials bind by the ``full`` purpose, else ``preview``; point
instancers and instanceable prims become instances; the stage is read at its start time
code with motion blur off and no shutter read (as Blender's import), time-sampled
transforms giving motion samples over Blender's default 0.5 centred shutter.

Modules: :mod:`.write` (the writer), :mod:`.read` (``read_usd``: our own stages, exactly),
:mod:`.foreign` (other tools' stages from the standard schemas: a second frontend beside
the Blender exporter), :mod:`.implicit` (implicit prims as Blender's importer meshes
them), :mod:`.documents` (the ``lightspeed:<kind>`` documents both our writer and reader
use) and :mod:`.common` (constants and conversions all of them share).
"""

from .common import USD_FORMAT_VERSION
from .read import read_usd
from .write import write_usd

__all__ = ["write_usd", "read_usd", "USD_FORMAT_VERSION"]
