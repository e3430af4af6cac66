"""The cache directory: versioned, hashed, written atomically, never half-loaded.

Layout of ``CACHE/``::

    manifest.json          format version, scene and option hashes, camera, resolution,
                           channel layout, refinement prefixes, tiles, statistics, timings,
                           and the checksum of every other file
    images/*.exr           image-shaped arrays (alpha, background weights, coarse levels)
                           as OpenEXR through OpenImageIO
    arrays/*.npy           sample-shaped arrays (deep framebuffer channels: float32, and
                           float16 where half storage holds a channel; IFB lists)
    shaders/*.glsl         generated GLSL
    docs/*.json            IR programs and other structured data
    blobs/*                opaque files (the scene snapshot)
    graph.json             the computation graph

A cache is written into a temporary sibling directory and renamed into place in one
step; the previous cache, if any, is kept until the new one is complete.  Loading checks
the format version, the hashes the caller expects and every file's checksum, so a stale
or damaged cache raises :class:`CacheError` and is never used.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np

CACHE_FORMAT = 2  # 2: computation graph format 2 (typed edges as objects)


class CacheError(RuntimeError):
    """A cache is missing, stale, from another format, or damaged; says which and why."""


@dataclass
class CacheContents:
    """Everything stored in a cache directory, in memory."""

    manifest: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    images: dict[str, np.ndarray] = field(default_factory=dict)
    shaders: dict[str, str] = field(default_factory=dict)
    docs: dict[str, Any] = field(default_factory=dict)
    blobs: dict[str, bytes] = field(default_factory=dict)
    graph: dict[str, Any] = field(default_factory=dict)


def _sha(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_cache(path: str, contents: CacheContents) -> None:
    """Write a cache directory atomically (see the module docstring)."""
    from ..imageio import write_image

    path = os.path.abspath(path)
    parent = os.path.dirname(path)
    os.makedirs(parent, exist_ok=True)
    _remove_dead_partials(path)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(path)}.partial-{os.getpid()}-",
                           dir=parent)
    try:
        files: dict[str, str] = {}
        for sub in ("arrays", "images", "shaders", "docs", "blobs"):
            os.makedirs(os.path.join(tmp, sub))
        for name, a in contents.arrays.items():
            rel = f"arrays/{name}.npy"
            np.save(os.path.join(tmp, rel), np.ascontiguousarray(a), allow_pickle=False)
            files[rel] = ""
        for name, img in contents.images.items():
            rel = f"images/{name}.exr"
            write_image(os.path.join(tmp, rel), img)
            files[rel] = ""
        for name, src in contents.shaders.items():
            rel = f"shaders/{name}.glsl"
            with open(os.path.join(tmp, rel), "w") as f:
                f.write(src)
            files[rel] = ""
        for name, doc in contents.docs.items():
            rel = f"docs/{name}.json"
            with open(os.path.join(tmp, rel), "w") as f:
                json.dump(doc, f, separators=(",", ":"), default=_json_default)
            files[rel] = ""
        for name, data in contents.blobs.items():
            rel = f"blobs/{name}"
            with open(os.path.join(tmp, rel), "wb") as f:
                f.write(data)
            files[rel] = ""
        with open(os.path.join(tmp, "graph.json"), "w") as f:
            json.dump(contents.graph, f, indent=1, sort_keys=True)
        files["graph.json"] = ""
        for rel in files:
            files[rel] = _sha(os.path.join(tmp, rel))
        manifest = dict(contents.manifest)
        manifest["format"] = CACHE_FORMAT
        manifest["files"] = files
        with open(os.path.join(tmp, "manifest.json"), "w") as f:
            json.dump(manifest, f, indent=1, sort_keys=True, default=_json_default)
            f.flush()
            os.fsync(f.fileno())
        # Swap into place: the old cache stays whole until the new one is renamed in.
        old = None
        if os.path.exists(path):
            old = tempfile.mkdtemp(prefix=f".{os.path.basename(path)}.old-", dir=parent)
            os.rmdir(old)
            os.replace(path, old)
        os.replace(tmp, path)
        if old:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _remove_dead_partials(path: str) -> None:
    """Delete partial writes of this cache left by processes that no longer exist."""
    parent, base = os.path.dirname(path), os.path.basename(path)
    prefix = f".{base}.partial-"
    for name in os.listdir(parent):
        if not name.startswith(prefix):
            continue
        pid = name[len(prefix):].split("-", 1)[0]
        try:
            os.kill(int(pid), 0)
            continue  # still being written by a live process
        except (ValueError, ProcessLookupError):
            shutil.rmtree(os.path.join(parent, name), ignore_errors=True)
        except PermissionError:
            continue


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"cannot store {type(o).__name__} in the manifest")


def read_manifest(path: str) -> dict[str, Any]:
    """The manifest of a cache, checked for format only."""
    mpath = os.path.join(path, "manifest.json")
    if not os.path.isfile(mpath):
        raise CacheError(f"{path}: no cache here (manifest.json missing); bake the scene")
    try:
        with open(mpath) as f:
            manifest = json.load(f)
    except (OSError, json.JSONDecodeError) as exc:
        raise CacheError(f"{path}: manifest.json is unreadable ({exc}); bake again") from exc
    if manifest.get("format") != CACHE_FORMAT:
        raise CacheError(f"{path}: cache format {manifest.get('format')}, this build reads "
                         f"{CACHE_FORMAT}; bake again")
    return manifest


def read_cache(path: str, scene_hash: str | None = None,
               options_hash: str | None = None) -> CacheContents:
    """Load a cache, refusing a stale one (hash mismatch) or a damaged one (checksum)."""
    from ..imageio import read_image

    manifest = read_manifest(path)
    for key, want in (("scene_hash", scene_hash), ("options_hash", options_hash)):
        if want is not None and manifest.get(key) != want:
            raise CacheError(f"{path}: stale cache ({key} {str(manifest.get(key))[:12]}, the "
                             f"scene now has {want[:12]}); bake again")
    out = CacheContents(manifest=manifest)
    for rel, digest in manifest.get("files", {}).items():
        full = os.path.join(path, rel)
        if not os.path.isfile(full):
            raise CacheError(f"{path}: {rel} is missing; bake again")
        if _sha(full) != digest:
            raise CacheError(f"{path}: {rel} is damaged (checksum mismatch); bake again")
        name = os.path.splitext(os.path.basename(rel))[0]
        if rel.startswith("blobs/"):
            with open(full, "rb") as f:
                out.blobs[os.path.basename(rel)] = f.read()
        elif rel.startswith("docs/"):
            with open(full) as f:
                out.docs[name] = json.load(f)
        elif rel.startswith("arrays/"):
            out.arrays[name] = np.load(full, allow_pickle=False)
        elif rel.startswith("images/"):
            out.images[name] = read_image(full)
        elif rel.startswith("shaders/"):
            with open(full) as f:
                out.shaders[name] = f.read()
        elif rel == "graph.json":
            with open(full) as f:
                out.graph = json.load(f)
    return out


def options_hash(options: dict[str, Any]) -> str:
    """A stable hash of bake options (sorted JSON)."""
    return hashlib.sha256(json.dumps(options, sort_keys=True, default=_json_default)
                          .encode()).hexdigest()
