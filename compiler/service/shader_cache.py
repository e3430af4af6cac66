"""Compiled materials reused across bakes, keyed by content hash.

The specializing compiler (lowering a node tree, then ``program.compile_material``) is
most of a small bake's time, and the add-on re-bakes whenever the camera moves while
the materials stay the same.  :class:`ShaderCache` stores each compiled material in a
directory (default ``~/.cache/lightspeed/shaders``; ``$LIGHTSPEED_SHADER_CACHE``, or the
service's ``--shader-cache`` flag, moves it) so the next bake loads it instead.

Identity of an entry
--------------------
The *key* is the SHA-256 of the material as data (its node tree and fallbacks, from the
snapshot), the sorted editable inputs and the compiler version (the package version plus
a hash of the compiler's source files, so editing the compiler never serves old
programs).  A node tree alone does not decide its program, though: lowering also reads
the rest of the snapshot (the camera for Camera Data and Light Path, the transforms of
the objects using the material for object-space coordinates, node groups, images and
their files).  So the lowering runs on a *recording view* of the snapshot that notes
every value it reads (path and digest); an entry holds that list, and a lookup is a hit
only if every recorded value is the same in the new snapshot.  A camera move therefore
reuses a plain Principled material, and recompiles one that reads the camera.

Entries are JSON (programs through :mod:`ir_json`, floats exact), written atomically;
an unreadable, corrupt or mismatched entry is ignored, deleted and written again.  A
loaded entry gives a :class:`CompiledMaterial` equal to the one the compiler makes (the
dependence graph is rebuilt by the analysis pass; it is cheap).
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import os
import tempfile
import types
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from .. import __version__, ir_json
from ..passes.dependence import analyse
from ..passes.manager import Rewrite
from ..passes.split import ChannelLayout
from ..ir import Program
from ..program import CompiledMaterial
from ..scene import SceneSnapshot

ENTRY_FORMAT = 1
MAX_VARIANTS = 8  # entries kept per key (e.g. one camera-dependent material, 8 cameras)
ENV_VAR = "LIGHTSPEED_SHADER_CACHE"

Compile = Callable[[Any], tuple[CompiledMaterial, list[str]]]


def default_dir() -> str:
    """``$LIGHTSPEED_SHADER_CACHE``, else ``$XDG_CACHE_HOME`` (default ``~/.cache``)
    ``/lightspeed/shaders``."""
    env = os.environ.get(ENV_VAR, "").strip()
    if env:
        return os.path.abspath(os.path.expanduser(env))
    base = os.environ.get("XDG_CACHE_HOME", "").strip() or os.path.join(
        os.path.expanduser("~"), ".cache")
    return os.path.join(base, "lightspeed", "shaders")


def from_env() -> "ShaderCache | None":
    """The cache ``$LIGHTSPEED_SHADER_CACHE`` names, or None when it is unset (the
    baker's default: in-process bakes use no cache unless asked)."""
    env = os.environ.get(ENV_VAR, "").strip()
    return ShaderCache(env) if env else None


@lru_cache(maxsize=1)
def compiler_version() -> str:
    """Package version plus a hash of every source file of ``lightspeed.compiler``."""
    root = Path(__file__).resolve().parent.parent  # the whole compiler package
    h = hashlib.sha256(__version__.encode())
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return f"{__version__}+{h.hexdigest()[:16]}"


# --------------------------------------------------------------------------- digests


class _Missing:
    """A value the snapshot does not have (a missing key, a list too short)."""


MISSING = _Missing()


def _feed(h: Any, v: Any) -> None:
    """Feed a canonical encoding of ``v`` to hash ``h`` (TypeError for unknown types)."""
    if v is MISSING:
        h.update(b"M")
    elif v is None:
        h.update(b"N")
    elif isinstance(v, (bool, np.bool_)):
        h.update(b"B1" if v else b"B0")
    elif isinstance(v, (int, np.integer)):
        h.update(b"I%d;" % int(v))
    elif isinstance(v, (float, np.floating)):
        h.update(b"F" + float(v).hex().encode() + b";")
    elif isinstance(v, str):
        b = v.encode()
        h.update(b"S%d:" % len(b) + b)
    elif isinstance(v, bytes):
        h.update(b"Y%d:" % len(v) + v)
    elif isinstance(v, np.ndarray):
        a = np.ascontiguousarray(v)
        h.update(f"A{a.dtype.str}{a.shape}:".encode())
        h.update(a.tobytes())
    elif isinstance(v, (list, tuple)):
        h.update(b"L%d:" % len(v) if isinstance(v, list) else b"T%d:" % len(v))
        for x in v:
            _feed(h, x)
    elif isinstance(v, dict):
        h.update(b"D%d:" % len(v))
        for k in v:  # insertion order: iteration order is part of what code may read
            _feed(h, k)
            _feed(h, v[k])
    elif dataclasses.is_dataclass(v) and not isinstance(v, type):
        h.update(b"C" + type(v).__name__.encode() + b":")
        for f in dataclasses.fields(v):
            _feed(h, getattr(v, f.name))
    else:
        raise TypeError(f"cannot digest a {type(v).__name__}")


def digest(v: Any) -> str:
    """SHA-256 (hex, 32 digits) of a snapshot value's canonical encoding."""
    h = hashlib.sha256()
    _feed(h, v)
    return h.hexdigest()[:32]


def _image_file_state(img: Any) -> Any:
    """What the frontend may read from disk for an image: (path, size, mtime) or None."""
    if getattr(img, "packed_data", None) is not None:
        return "packed"
    path = getattr(img, "filepath", "")
    try:
        st = os.stat(path) if path else None
    except OSError:
        st = None
    if st is None:
        return None
    return [os.path.abspath(path), st.st_size, st.st_mtime_ns]


# --------------------------------------------------------------------------- recording


#: One step of a recorded path: ("a", attribute), ("k", dict key), ("has", dict key),
#: ("i", list index), ("len",), ("keys",) or ("file",) (an image's file on disk).
Step = tuple


def _has_dataclass(values: Any) -> bool:
    return any(dataclasses.is_dataclass(x) and not isinstance(x, type) for x in values)


class _Recorder:
    """Collects (path, digest) of every snapshot value the lowering reads."""

    #: Top-level dicts recorded whole per key (their values are small, plain data that
    #: refers back to the snapshot only by name); everything else is recorded per field.
    WHOLE = ("materials", "node_groups", "images")

    def __init__(self, own_material: str) -> None:
        self.own = own_material
        self.deps: dict[tuple[Step, ...], str] = {}

    def record(self, path: tuple[Step, ...], value: Any) -> None:
        """Note that the value at ``path`` was read."""
        if path not in self.deps:
            self.deps[path] = digest(value)

    def wrap(self, value: Any, path: tuple[Step, ...]) -> Any:
        """The value at ``path``, as the lowering should see it (a recording view for
        containers of dataclasses, the raw value, recorded, for leaves)."""
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return _ObjView(value, path, self)
        if isinstance(value, dict):
            if len(path) == 1 and path[0][1] in self.WHOLE:
                return _DictView(value, path, self, whole=True)
            if _has_dataclass(value.values()):
                return _DictView(value, path, self, whole=False)
        elif isinstance(value, (list, tuple)) and _has_dataclass(value):
            return _ListView(value, path, self)
        self.record(path, value)
        return value


class _ObjView:
    """Attribute access to a dataclass, recorded; methods and properties run on the view
    so what they read is recorded too."""

    __slots__ = ("_obj", "_path", "_rec")

    def __init__(self, obj: Any, path: tuple[Step, ...], rec: _Recorder) -> None:
        object.__setattr__(self, "_obj", obj)
        object.__setattr__(self, "_path", path)
        object.__setattr__(self, "_rec", rec)

    def __getattr__(self, name: str) -> Any:
        static = inspect.getattr_static(type(self._obj), name, None)
        if isinstance(static, property):
            return static.fget(self)
        if isinstance(static, (staticmethod, classmethod)):
            return getattr(self._obj, name)
        if isinstance(static, types.FunctionType):
            return types.MethodType(static, self)
        return self._rec.wrap(getattr(self._obj, name), self._path + (("a", name),))

    def __setattr__(self, name: str, value: Any) -> None:
        raise TypeError("the snapshot is read-only while a material is lowered")


class _DictView:
    """A dict of dataclasses; ``whole`` dicts record each value read as one digest."""

    def __init__(self, d: dict, path: tuple[Step, ...], rec: _Recorder, whole: bool) -> None:
        self._d, self._path, self._rec, self._whole = d, path, rec, whole

    def _item(self, key: Any) -> Any:
        p = self._path + (("k", key),)
        if key not in self._d:
            self._rec.record(p, MISSING)
            raise KeyError(key)
        value = self._d[key]
        if not self._whole:
            return self._rec.wrap(value, p)
        if self._path == (("a", "materials"),) and key == self._rec.own:
            return value  # the material itself is part of the key
        self._rec.record(p, value)
        if self._path == (("a", "images"),):
            self._rec.record(p + (("file",),), _image_file_state(value))
        return value

    def __getitem__(self, key: Any) -> Any:
        return self._item(key)

    def get(self, key: Any, default: Any = None) -> Any:
        """``dict.get``, recorded."""
        try:
            return self._item(key)
        except KeyError:
            return default

    def __contains__(self, key: Any) -> bool:
        found = key in self._d
        self._rec.record(self._path + (("has", key),), found)
        return found

    def keys(self) -> list:
        """``dict.keys``, recorded (order included)."""
        keys = list(self._d)
        self._rec.record(self._path + (("keys",),), keys)
        return keys

    def __iter__(self) -> Iterator:
        return iter(self.keys())

    def __len__(self) -> int:
        return len(self.keys())

    def values(self) -> list:
        """``dict.values``, recorded."""
        return [self._item(k) for k in self.keys()]

    def items(self) -> list:
        """``dict.items``, recorded."""
        return [(k, self._item(k)) for k in self.keys()]


class _ListView:
    """A list of dataclasses; its length is recorded whenever it is walked."""

    def __init__(self, seq: list | tuple, path: tuple[Step, ...], rec: _Recorder) -> None:
        self._s, self._path, self._rec = seq, path, rec

    def __len__(self) -> int:
        self._rec.record(self._path + (("len",),), len(self._s))
        return len(self._s)

    def __iter__(self) -> Iterator:
        for k in range(len(self)):
            yield self._rec.wrap(self._s[k], self._path + (("i", k),))

    def __getitem__(self, k: Any) -> Any:
        n = len(self)
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(n))]
        k = int(k)
        return self._rec.wrap(self._s[k], self._path + (("i", k % n if n else k),))

    def __bool__(self) -> bool:
        return len(self) > 0


def _resolve(scene: SceneSnapshot, path: list) -> Any:
    """The value a recorded path names in ``scene`` (MISSING when it has none)."""
    cur: Any = scene
    for step in path:
        kind = step[0]
        try:
            if kind == "a":
                cur = getattr(cur, step[1])
            elif kind == "k":
                if step[1] not in cur:
                    return MISSING
                cur = cur[step[1]]
            elif kind == "has":
                return step[1] in cur
            elif kind == "i":
                if not 0 <= int(step[1]) < len(cur):
                    return MISSING
                cur = cur[int(step[1])]
            elif kind == "len":
                return len(cur)
            elif kind == "keys":
                return list(cur)
            elif kind == "file":
                return _image_file_state(cur)
            else:
                return MISSING
        except (AttributeError, TypeError, KeyError, IndexError):
            return MISSING
    return cur


# --------------------------------------------------------------------------- entries


_PROGRAMS = ("source", "lowered", "optimized", "static", "dynamic")


def _programs_to_json(progs: dict[str, Program]) -> dict[str, Any]:
    """Each program on its own: a node table shared between programs would merge nodes
    that are equal but have different origins (equality ignores origins)."""
    return {k: ir_json.program_to_json(p) for k, p in progs.items()}


def _programs_from_json(d: dict[str, Any]) -> dict[str, Program]:
    return {k: ir_json.program_from_json(v) for k, v in d.items()}


def _compiled_to_json(cm: CompiledMaterial) -> dict[str, Any]:
    return {
        "name": cm.name,
        "programs": _programs_to_json({k: getattr(cm, k) for k in _PROGRAMS}),
        "layout": cm.layout.to_json(),
        "bake_outputs": list(cm.bake_outputs),
        "dynamic_params": sorted(cm.dynamic_params),
        "graph_dynamic": sorted(cm.graph.dynamic_params),
        "trail": [[r.pass_name, r.node, r.reason] for r in cm.trail],
        "warnings": list(cm.warnings),
    }


def _compiled_from_json(d: dict[str, Any]) -> CompiledMaterial:
    progs = _programs_from_json(d["programs"])
    return CompiledMaterial(
        name=d["name"], source=progs["source"], lowered=progs["lowered"],
        optimized=progs["optimized"], static=progs["static"], dynamic=progs["dynamic"],
        layout=ChannelLayout.from_json(d["layout"]),
        bake_outputs=tuple(d["bake_outputs"]),
        dynamic_params=frozenset(d["dynamic_params"]),
        # The compiler's last pass is this analysis over the optimized program.
        graph=analyse(progs["optimized"], d["graph_dynamic"]),
        trail=[Rewrite(*r) for r in d["trail"]],
        warnings=list(d["warnings"]))


class ShaderCache:
    """A directory of compiled materials (see the module docstring).

    ``hits``, ``misses`` and ``rejected`` (corrupt or mismatched entries met) count this
    object's lookups; :meth:`stats` reports them.
    """

    def __init__(self, root: str | os.PathLike[str] | None = None) -> None:
        self.root = os.path.abspath(os.fspath(root)) if root else default_dir()
        self.hits = 0
        self.misses = 0
        self.rejected = 0

    def stats(self) -> dict[str, Any]:
        """Directory and counters, JSON-able."""
        return {"dir": self.root, "hits": self.hits, "misses": self.misses,
                "rejected": self.rejected}

    # ---- identity

    @staticmethod
    def key(scene: SceneSnapshot, material: str, editable: frozenset[str] | set[str]) -> str:
        """Content hash of (material as data, editable inputs, compiler version)."""
        h = hashlib.sha256()
        _feed(h, [ENTRY_FORMAT, compiler_version(), material, sorted(editable)])
        _feed(h, scene.materials.get(material))
        return h.hexdigest()

    def _dir(self, key: str) -> str:
        return os.path.join(self.root, key[:2], key)

    # ---- use

    def compile(self, scene: SceneSnapshot, material: str, editable: frozenset[str],
                compile_fn: Compile) -> tuple[CompiledMaterial, list[str]]:
        """The compiled material and its lowering diagnostics: from the cache when an
        entry's recorded reads all match ``scene``, else ``compile_fn(view)`` run on a
        recording view of ``scene`` and stored."""
        key = self.key(scene, material, editable)
        found = self._lookup(scene, key)
        if found is not None:
            self.hits += 1
            return found
        self.misses += 1
        rec = _Recorder(material)
        try:
            cm, diags = compile_fn(rec.wrap(scene, ()))
        except Exception:  # noqa: BLE001 - maybe the view; the real snapshot decides
            return compile_fn(scene)  # not stored: its reads are unknown
        self._store(key, material, editable, rec, cm, diags)
        return cm, diags

    def _lookup(self, scene: SceneSnapshot, key: str) -> tuple[CompiledMaterial,
                                                               list[str]] | None:
        d = self._dir(key)
        try:
            names = sorted(n for n in os.listdir(d) if n.endswith(".json"))
        except OSError:
            return None
        for n in names:
            path = os.path.join(d, n)
            try:
                with open(path, encoding="utf-8") as f:
                    entry = json.load(f)
                if (entry.get("format") != ENTRY_FORMAT or entry.get("key") != key
                        or entry.get("version") != compiler_version()):
                    raise ValueError("entry of another key, format or compiler version")
                if all(digest(_resolve(scene, p)) == dg for p, dg in entry["deps"]):
                    return _compiled_from_json(entry["compiled"]), list(entry["diagnostics"])
            except Exception:  # noqa: BLE001 - any bad entry is dropped and rebuilt
                self.rejected += 1
                try:
                    os.unlink(path)
                except OSError:
                    pass
        return None

    def _store(self, key: str, material: str, editable: frozenset[str], rec: _Recorder,
               cm: CompiledMaterial, diags: list[str]) -> None:
        try:
            deps = [[[list(s) for s in p], dg] for p, dg in rec.deps.items()]
            entry = {"format": ENTRY_FORMAT, "key": key, "version": compiler_version(),
                     "material": material, "editable": sorted(editable), "deps": deps,
                     "compiled": _compiled_to_json(cm), "diagnostics": list(diags)}
            text = json.dumps(entry, separators=(",", ":"))
        except (TypeError, ValueError):
            return  # something not storable: this material is simply not cached
        d = self._dir(key)
        variant = hashlib.sha256(json.dumps(deps).encode()).hexdigest()[:16]
        try:
            os.makedirs(d, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".part", dir=d)
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    f.write(text)
                os.replace(tmp, os.path.join(d, variant + ".json"))
            except BaseException:
                if os.path.exists(tmp):
                    os.unlink(tmp)
                raise
            self._trim(d)
        except OSError:
            return  # a read-only or full disk costs speed, never the bake

    @staticmethod
    def _trim(d: str) -> None:
        """Keep the newest MAX_VARIANTS entries of one key."""
        paths = [os.path.join(d, n) for n in os.listdir(d) if n.endswith(".json")]
        if len(paths) <= MAX_VARIANTS:
            return
        paths.sort(key=lambda p: os.stat(p).st_mtime_ns)
        for p in paths[:-MAX_VARIANTS]:
            try:
                os.unlink(p)
            except OSError:
                pass
