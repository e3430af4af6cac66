"""fine_geometry: thousands of sub-pixel strands, and collection instances.

Exercises: dicing and sampling of geometry much thinner than a pixel. "Strands" is one
mesh of 3000 hair-like ribbons (5 quads each, 1-4 mm wide, tapering, facing the camera,
curving outward and drooping), built with numpy and a fixed seed, with two materials
("HairDark", "HairLight") by face material index, over a ground plane. Also "Pebbles": the
collection "PebbleSet" (not linked to the scene; objects "Pebble" and "Twig") instanced
by six empties "PebbleInstance0".."5" with instance_type 'COLLECTION', so the depsgraph
yields instances (``depsgraph.object_instances`` with ``is_instance``). Lights: spot
"Key", point "Rim".
"""

from __future__ import annotations

import math
import os
import sys

if __name__ == "__main__" and not __package__:  # run as a file, not with -m:
    # import this folder as the package it is (blender_scenes in a checkout)
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    __package__ = os.path.basename(os.path.dirname(os.path.abspath(__file__)))

import bpy
import numpy as np

from . import _common as c

NAME = "fine_geometry"
N_STRANDS = 3000
SEGMENTS = 5
CAMERA = np.array([0.0, -4.2, 1.6])
SEED = 7


def strand_arrays(n: int = N_STRANDS, segments: int = SEGMENTS, seed: int = SEED,
                  eye: np.ndarray = CAMERA
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, corner indices, per-corner UVs and per-face material index of ``n``
    camera-facing ribbons with ``segments`` quads each.
    """
    rng = np.random.default_rng(seed)
    # Roots uniformly on a disk of radius 1.2.
    r = 1.2 * np.sqrt(rng.random(n))
    a = 2 * np.pi * rng.random(n)
    roots = np.stack([r * np.cos(a), r * np.sin(a), np.zeros(n)], -1)
    length = rng.uniform(0.35, 0.75, n)
    lean = rng.uniform(0.2, 0.6, n)  # outward lean
    twist = rng.uniform(-0.5, 0.5, n)

    t = np.linspace(0.0, 1.0, segments + 1)  # parameter along the strand
    out = np.stack([np.cos(a + twist), np.sin(a + twist), np.zeros(n)], -1)
    up = np.array([0.0, 0.0, 1.0])
    # A curve that rises and bends outward, drooping toward the tip.
    rise = (length[:, None] * (t - 0.25 * lean[:, None] * t ** 2))[..., None] * up
    bend = (length[:, None] * lean[:, None] * t ** 1.5)[..., None] * out[:, None, :]
    centre = roots[:, None, :] + rise + bend  # (n, S+1, 3)

    tangent = np.gradient(centre, axis=1)
    tangent /= np.linalg.norm(tangent, axis=-1, keepdims=True)
    to_eye = eye - centre
    side = np.cross(tangent, to_eye)
    side /= np.linalg.norm(side, axis=-1, keepdims=True)
    width = rng.uniform(0.001, 0.004, n)[:, None] * (1.0 - 0.8 * t)  # tapering
    half = (0.5 * width)[..., None] * side
    verts = np.stack([centre - half, centre + half], axis=2)  # (n, S+1, 2, 3)

    # Vertex (i, s, e) -> index i*(S+1)*2 + s*2 + e; quad (s): (s,0) (s,1) (s+1,1) (s+1,0)
    base = (np.arange(n) * (segments + 1) * 2)[:, None, None]
    s = np.arange(segments)[None, :, None]
    quad = np.array([0, 1, 3, 2])[None, None, :]
    corners = base + 2 * s + quad  # (n, S, 4)
    u = np.array([0.0, 1.0, 1.0, 0.0])
    v = (np.arange(segments)[:, None] + np.array([0, 0, 1, 1])[None, :]) / segments
    uvs = np.broadcast_to(np.stack([np.broadcast_to(u, v.shape), v], -1),
                          (n, segments, 4, 2))
    material = np.repeat((rng.random(n) < 0.3).astype(np.int32), segments)
    return verts.reshape(-1, 3), corners.ravel(), uvs.reshape(-1, 2), material


def build(assets_dir: str) -> bpy.types.Scene:
    """Build the fine-geometry scene (no assets on disk). Returns the scene."""
    scene = c.new_scene(NAME)
    col = c.collection(scene, "Objects")
    lights = c.collection(scene, "Lights")

    ground_mat = c.principled("Ground", (0.35, 0.3, 0.25), roughness=0.9)[0]
    hair_dark = c.principled("HairDark", (0.25, 0.12, 0.05), roughness=0.4)[0]
    hair_light = c.principled("HairLight", (0.8, 0.6, 0.3), roughness=0.35)[0]
    stone = c.principled("Stone", (0.5, 0.5, 0.52), roughness=0.6)[0]
    wood = c.principled("Wood", (0.4, 0.25, 0.12), roughness=0.7)[0]

    c.assign(c.add_object("Ground", c.grid_mesh("Ground", 10.0, 10.0), col), ground_mat)

    verts, corners, uvs, material = strand_arrays()
    strands = c.mesh_from_arrays("Strands", verts, corners, 4, uvs, smooth=True,
                                 material_indices=material)
    c.assign(c.add_object("Strands", strands, col), hair_dark, hair_light)

    # --- collection instances ---------------------------------------------------------
    pebble_set = c.unlinked_collection("PebbleSet")
    pebble = c.add_object("Pebble", c.uv_sphere_mesh("Pebble", 0.12, 16, 8), pebble_set,
                          (0.0, 0.0, 0.07), scale=(1.0, 0.7, 0.55))
    c.assign(pebble, stone)
    twig = c.add_object("Twig", c.cylinder_mesh("Twig", 0.012, 0.012, 0.35, 8),
                        pebble_set, (0.1, 0.0, 0.02), (0, 80, 30))
    c.assign(twig, wood)
    pebbles = c.collection(scene, "Pebbles")
    for k in range(6):
        a = 2 * math.pi * (k + 0.3) / 6
        empty = c.add_object(f"PebbleInstance{k}", None, pebbles,
                             (1.6 * math.cos(a), 1.6 * math.sin(a), 0.0),
                             (0, 0, 60 * k), (1.0 + 0.15 * k,) * 3)
        empty.instance_type = "COLLECTION"
        empty.instance_collection = pebble_set
        empty.empty_display_size = 0.2

    # --- lights ----------------------------------------------------------------------
    c.make_light("Key", "SPOT", lights, (-2.5, -2.5, 4.0), (0.0, 0.0, 0.3),
                 energy=1000.0, color=(1.0, 0.95, 0.85), shadow_soft_size=0.05,
                 spot_size=math.radians(50.0), spot_blend=0.2)
    c.make_light("Rim", "POINT", lights, (1.5, 3.0, 2.0), energy=300.0,
                 color=(0.8, 0.88, 1.0), shadow_soft_size=0.2)

    c.make_camera(scene, tuple(CAMERA), (0.0, 0.0, 0.35), lens=45.0)
    return scene


if __name__ == "__main__":
    c.main(NAME)
