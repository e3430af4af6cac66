"""The compiler service without bakes that reach GL: token, loopback, validation, a
failing job, the client's errors, and the shader cache on compiled materials."""

from __future__ import annotations

import http.client
import json
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from lightspeed.cli import main as cli
from lightspeed.compiler import ir_json
from lightspeed.compiler.bake.baker import compile_scene_materials, used_materials
from lightspeed.compiler.scene import (Camera, Image, Instance, Link, Material, Mesh, Node,
                                       NodeTree, RenderSettings, SceneSnapshot, Socket)
from lightspeed.compiler.service.server import (Handler, RequestError, make_server, peer_is_loopback,
                                         validate_job)
from lightspeed.compiler.service.client import (TOKEN_HEADER, Client, ServiceError,
                                                start_service)
from lightspeed.compiler.service.shader_cache import ShaderCache

# --------------------------------------------------------------------------- scenes


def _sock(ident, stype, default=None, linked=False):
    return Socket(ident, ident, stype, default, linked=linked)


def _output(surface_from: str) -> tuple[Node, Link]:
    out = Node("Material Output", "ShaderNodeOutputMaterial",
               inputs=[_sock("Surface", "SHADER", linked=True)],
               settings={"is_active_output": True, "target": "ALL"})
    return out, Link(surface_from, "BSDF", "Material Output", "Surface")


def _principled(name: str, color, extra: list[Node] = (), links: list[Link] = ()) -> Material:
    bsdf = Node("BSDF", "ShaderNodeBsdfPrincipled",
                inputs=[_sock("Base Color", "RGBA", (*color, 1.0)),
                        _sock("Roughness", "VALUE", 0.4), _sock("Metallic", "VALUE", 0.0)],
                outputs=[_sock("BSDF", "SHADER")])
    out, ln = _output("BSDF")
    return Material(name, NodeTree(name, [bsdf, out, *extra], [ln, *links]))


def _camera_material() -> Material:
    """Base colour from Camera Data's view distance: its program reads the camera."""
    cam = Node("Cam", "ShaderNodeCameraData",
               outputs=[_sock("View Vector", "VECTOR"), _sock("View Z Depth", "VALUE"),
                        _sock("View Distance", "VALUE")])
    m = _principled("CamMat", (0.5, 0.5, 0.5), [cam],
                    [Link("Cam", "View Distance", "BSDF", "Base Color")])
    m.node_tree.nodes[0].inputs[0].linked = True
    return m


def _image_material(image: str) -> Material:
    tex = Node("Tex", "ShaderNodeTexImage", image=image, inputs=[_sock("Vector", "VECTOR")],
               outputs=[_sock("Color", "RGBA"), _sock("Alpha", "VALUE")],
               settings={"interpolation": "Linear", "extension": "REPEAT",
                         "projection": "FLAT"})
    m = _principled("ImgMat", (0.5, 0.5, 0.5), [tex], [Link("Tex", "Color", "BSDF", "Base Color")])
    m.node_tree.nodes[0].inputs[0].linked = True
    return m


def _bumpy_material() -> Material:
    """Noise -> Bump -> Principled: constants equal in value but from different nodes."""
    noise = Node("Noise", "ShaderNodeTexNoise",
                 inputs=[_sock("Vector", "VECTOR"), _sock("Scale", "VALUE", 5.0),
                         _sock("Detail", "VALUE", 2.0), _sock("Roughness", "VALUE", 0.5),
                         _sock("Lacunarity", "VALUE", 2.0), _sock("Distortion", "VALUE", 0.0)],
                 outputs=[_sock("Fac", "VALUE"), _sock("Color", "RGBA")],
                 settings={"noise_dimensions": "3D", "noise_type": "FBM", "normalize": True})
    bump = Node("Bump", "ShaderNodeBump",
                inputs=[_sock("Strength", "VALUE", 0.4), _sock("Distance", "VALUE", 0.4),
                        _sock("Height", "VALUE", 0.0, linked=True), _sock("Normal", "VECTOR")],
                outputs=[_sock("Normal", "VECTOR")], settings={"invert": False})
    m = _principled("Bumpy", (0.4, 0.4, 0.4), [noise, bump],
                    [Link("Noise", "Fac", "Bump", "Height"),
                     Link("Bump", "Normal", "BSDF", "Normal")])
    m.node_tree.nodes[0].inputs.append(_sock("Normal", "VECTOR", linked=True))
    return m


def _quad() -> Mesh:
    pos = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    normals = np.tile(np.float32([0, 0, 1]), (2, 3, 1))
    uv = ((pos[tris][:, :, :2] + 1) / 2).astype(np.float32)
    return Mesh("quad", pos, tris, normals, np.zeros(2, np.int32), uv_maps={"UVMap": uv},
                render_uv="UVMap", active_uv="UVMap")


def _scene(image_path: str | None = None) -> SceneSnapshot:
    mats = {"Plain": _principled("Plain", (0.8, 0.2, 0.1)), "CamMat": _camera_material(),
            "Bumpy": _bumpy_material()}
    images = {}
    if image_path:
        mats["ImgMat"] = _image_material("Img")
        images["Img"] = Image("Img", filepath=image_path, colorspace="sRGB")
    insts = [Instance(n, n, "quad", k + 1, materials=[n]) for k, n in enumerate(mats)]
    cam = np.eye(4)
    cam[2, 3] = 5.0
    return SceneSnapshot(render=RenderSettings(resolution_x=16, resolution_y=16),
                         camera=Camera(matrix_world=cam), meshes={"quad": _quad()},
                         materials=mats, images=images, instances=insts)


def _programs(compiled) -> dict:
    return {n: [ir_json.dumps(getattr(cm, k)) for k in
                ("source", "lowered", "optimized", "static", "dynamic")]
            + [cm.layout.to_json(), sorted(cm.dynamic_params), list(cm.bake_outputs),
               [str(r) for r in cm.trail], list(cm.warnings), len(cm.graph.dynamic)]
            for n, cm in compiled.items()}


# --------------------------------------------------------------------------- shader cache


def test_shader_cache_gives_the_compilers_programs_and_counts_hits(tmp_path) -> None:
    snap = _scene()
    names = used_materials(snap)
    dyn = ("Plain.BSDF.Roughness",)
    plain, d0 = compile_scene_materials(snap, names, dyn)
    first = ShaderCache(tmp_path)
    missed, d1 = compile_scene_materials(snap, names, dyn, first)
    second = ShaderCache(tmp_path)
    t0 = time.perf_counter()
    hit, d2 = compile_scene_materials(snap, names, dyn, second)
    print(f"compile from the shader cache: {time.perf_counter() - t0:.3f} s")
    assert (first.misses, first.hits) == (len(names), 0)
    assert (second.hits, second.misses, second.rejected) == (len(names), 0, 0)
    assert _programs(plain) == _programs(missed) == _programs(hit)
    assert d0 == d1 == d2
    assert hit["Plain"].dynamic_params == {"Plain.BSDF.Roughness"}
    # A material's editable inputs are part of its key (CamMat has none either way).
    other = ShaderCache(tmp_path)
    compile_scene_materials(snap, names, (), other)
    assert (other.misses, other.hits) == (1, len(names) - 1)


def test_camera_move_recompiles_only_materials_that_read_the_camera(tmp_path) -> None:
    snap = _scene()
    names = used_materials(snap)
    compile_scene_materials(snap, names, (), ShaderCache(tmp_path))
    moved = _scene()
    moved.camera.matrix_world[0, 3] = 2.0
    cache = ShaderCache(tmp_path)
    got, _ = compile_scene_materials(moved, names, (), cache)
    assert (cache.hits, cache.misses) == (len(names) - 1, 1)  # only CamMat rebuilt
    fresh, _ = compile_scene_materials(moved, names, (), None)
    assert _programs(got) == _programs(fresh)
    # Both cameras are now cached side by side.
    back = ShaderCache(tmp_path)
    compile_scene_materials(_scene(), names, (), back)
    assert (back.hits, back.misses) == (len(names), 0)


def test_an_edited_node_tree_or_image_file_misses(tmp_path) -> None:
    from lightspeed.compiler.imageio import write_image

    png = tmp_path / "img.png"
    write_image(str(png), np.full((4, 4, 3), 0.5, np.float32))
    root = tmp_path / "cache"
    snap = _scene(str(png))
    names = used_materials(snap)
    compile_scene_materials(snap, names, (), ShaderCache(root))
    edited = _scene(str(png))
    edited.materials["Plain"].node_tree.nodes[0].inputs[1].default = 0.9
    cache = ShaderCache(root)
    compile_scene_materials(edited, names, (), cache)
    assert (cache.hits, cache.misses) == (len(names) - 1, 1)
    # The image file changes on disk (an RGBA file now): the image material misses.
    write_image(str(png), np.full((4, 4, 4), 0.25, np.float32))
    os.utime(png, ns=(time.time_ns(), time.time_ns() + 10 ** 9))
    cache = ShaderCache(root)
    got, _ = compile_scene_materials(edited, names, (), cache)
    assert (cache.hits, cache.misses) == (len(names) - 1, 1)
    assert _programs(got) == _programs(compile_scene_materials(edited, names, ())[0])


def test_corrupt_and_mismatched_entries_are_ignored_and_rewritten(tmp_path) -> None:
    snap = _scene()
    names = used_materials(snap)
    compile_scene_materials(snap, names, (), ShaderCache(tmp_path))
    entries = sorted(p for p in tmp_path.rglob("*.json"))
    assert len(entries) == len(names)
    entries[0].write_text(entries[0].read_text()[:1000])  # truncated
    doc = json.loads(entries[1].read_text())
    doc["version"] = "0.0.0+old"
    entries[1].write_text(json.dumps(doc))
    cache = ShaderCache(tmp_path)
    got, _ = compile_scene_materials(snap, names, (), cache)
    assert (cache.hits, cache.misses, cache.rejected) == (len(names) - 2, 2, 2)
    assert _programs(got) == _programs(compile_scene_materials(snap, names, ())[0])
    again = ShaderCache(tmp_path)
    compile_scene_materials(snap, names, (), again)
    assert (again.hits, again.rejected) == (len(names), 0)  # rewritten whole


def test_shader_cache_directory_follows_the_environment(tmp_path, monkeypatch) -> None:
    from lightspeed.compiler.service import shader_cache

    monkeypatch.setenv("LIGHTSPEED_SHADER_CACHE", str(tmp_path / "env"))
    assert shader_cache.default_dir() == str(tmp_path / "env")
    assert shader_cache.from_env().root == str(tmp_path / "env")
    monkeypatch.delenv("LIGHTSPEED_SHADER_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert shader_cache.default_dir() == str(tmp_path / "xdg" / "lightspeed" / "shaders")
    assert shader_cache.from_env() is None  # in-process bakes: no cache unless asked


# --------------------------------------------------------------------------- service


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    """One running service for this module (stopped at the end)."""
    sp = start_service(shader_cache=str(tmp_path_factory.mktemp("shaders")), timeout=60)
    yield sp
    sp.stop()
    assert not sp.alive()


def _raw(sp, method: str, path: str, headers: dict | None = None, body: bytes | None = None):
    host, port = sp.url.split("//")[1].rsplit(":", 1)
    conn = http.client.HTTPConnection(host, int(port), timeout=10)
    try:
        conn.request(method, path, body=body, headers=headers or {})
        r = conn.getresponse()
        return r.status, json.loads(r.read())
    finally:
        conn.close()


def test_start_line_and_ping(service) -> None:
    assert service.url.startswith("http://127.0.0.1:") and len(service.token) >= 40
    info = service.client().ping()
    assert info["pid"] == service.pid and info["service"] == "lightspeed"
    assert "jobs" in info and info["version"]


def test_every_endpoint_needs_the_token(service) -> None:
    for method, path in (("GET", "/ping"), ("GET", "/jobs"), ("POST", "/jobs"),
                         ("GET", "/jobs/x"), ("POST", "/jobs/x/cancel"),
                         ("POST", "/shutdown")):
        status, doc = _raw(service, method, path, body=b"{}" if method == "POST" else None)
        assert status == 401 and TOKEN_HEADER in doc["error"], (method, path)
        status, _ = _raw(service, method, path, {TOKEN_HEADER: service.token[:-1] + "?"},
                         b"{}" if method == "POST" else None)
        assert status == 401
    with pytest.raises(ServiceError) as err:
        Client(service.url, "wrong").ping()
    assert err.value.status == 401
    assert service.client().ping()["pid"] == service.pid  # still serving


class _FakeServer:
    def __init__(self, token: str) -> None:
        self.service = type("S", (), {"token": token})()


def test_peer_check_refuses_non_loopback_addresses() -> None:
    for addr, ok in ((("127.0.0.1", 5), True), (("127.3.4.5", 5), True),
                     (("::1", 5, 0, 0), True), (("::ffff:127.0.0.1", 5, 0, 0), True),
                     (("192.168.1.20", 5), False), (("10.0.0.1", 5), False),
                     (("::ffff:10.0.0.1", 5, 0, 0), False), (("fe80::1%eth0", 5, 0, 2), False),
                     (("garbage", 5), False)):
        assert peer_is_loopback(addr) is ok, addr
    h = Handler.__new__(Handler)  # the real handler's check, without a socket
    h.server = _FakeServer("tok")
    h.headers = {TOKEN_HEADER: "tok"}
    h.client_address = ("192.168.1.20", 40000)
    with pytest.raises(RequestError) as err:
        h.check_request()
    assert err.value.status == 403
    h.client_address = ("127.0.0.1", 40000)
    h.check_request()  # loopback with the token: accepted
    h.headers = {}
    with pytest.raises(RequestError) as err:
        h.check_request()
    assert err.value.status == 401


def _non_loopback_ipv4() -> str:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("192.0.2.123", 9))  # no packet is sent: this only picks a route
        ip = s.getsockname()[0]
    except OSError:
        ip = ""
    finally:
        s.close()
    if ip and not ip.startswith("127."):
        return ip
    pytest.fail("this machine has no non-loopback IPv4 address to test the binding with")


def test_service_is_unreachable_through_a_non_loopback_address(service) -> None:
    ip = _non_loopback_ipv4()
    port = int(service.url.rsplit(":", 1)[1])
    # Control: a socket bound to every address is reachable through that address.
    probe = socket.socket()
    probe.bind(("0.0.0.0", 0))
    probe.listen(1)
    try:
        socket.create_connection((ip, probe.getsockname()[1]), timeout=5).close()
    finally:
        probe.close()
    with pytest.raises(OSError):
        socket.create_connection((ip, port), timeout=5).close()
    with pytest.raises(ServiceError, match="not running"):
        Client(f"http://{ip}:{port}", service.token, timeout=5).ping()


def test_binding_anything_but_loopback_is_refused(capsys) -> None:
    for host in ("0.0.0.0", "::", "192.168.1.20", "example.com"):
        with pytest.raises(ServiceError, match="loopback"):
            make_server(host, 0)
    assert cli.main(["serve", "--host", "0.0.0.0", "--json"]) == 1
    assert "loopback" in json.loads(capsys.readouterr().out)["error"]
    proc = subprocess.run([sys.executable, "-m", "lightspeed.compiler.service", "--host",
                           "0.0.0.0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "loopback" in proc.stderr and not proc.stdout


def test_submissions_are_validated_and_errors_name_the_field(service, tmp_path) -> None:
    snap = tmp_path / "s.lssnap"
    _scene().save(snap)
    cache = str(tmp_path / "c")
    c = service.client()
    bad = [
        ({"spp": "4"}, "options.spp"), ({"spp": True}, "options.spp"),
        ({"spp": 0}, "options.spp"), ({"colour": 1}, "options.colour"),
        ({"shading_rate": "x"}, "options.shading_rate"),
        ({"opacity_threshold": 0}, "options.opacity_threshold"),
        ({"dynamic": "Mat.Node.Input"}, "options.dynamic"),
        ({"dynamic": ["Roughness"]}, "options.dynamic[0]"),
        ({"resolution": [32]}, "options.resolution"),
        ({"resolution": [32, -1]}, "options.resolution[1]"),
        ({"half_channels": 1}, "options.half_channels"),
        ({"memory_budget_mb": 0}, "options.memory_budget_mb"),
    ]
    for options, field in bad:
        with pytest.raises(ServiceError) as err:
            c.submit_bake(str(snap), cache, options)
        assert err.value.status == 400 and field in str(err.value), (options, str(err.value))
    for scene, what in ((tmp_path / "missing.lssnap", "does not exist"),
                        (tmp_path / "scene.txt", "unknown extension")):
        with pytest.raises(ServiceError) as err:
            c.submit_bake(str(scene), cache)
        assert err.value.status == 400 and "scene:" in str(err.value) and what in str(err.value)
    for body, field in (({"kind": "render", "scene": str(snap), "cache": cache}, "kind"),
                        ({"scene": "rel.lssnap", "cache": cache}, "scene"),
                        ({"scene": str(snap), "cache": cache, "extra": 1}, "extra"),
                        ({"scene": str(snap)}, "cache")):
        with pytest.raises(RequestError) as err:
            validate_job(body)
        assert err.value.status == 400 and str(err.value).startswith(field)
    status, doc = _raw(service, "POST", "/jobs", {TOKEN_HEADER: service.token}, b"{not json")
    assert status == 400 and "not JSON" in doc["error"]
    ok = validate_job({"scene": str(snap), "cache": cache, "options": {
        "spp": 4, "shading_rate": 1, "max_layers": 2, "opacity_threshold": 0.99, "seed": 3,
        "dynamic": ["Plain.BSDF.Roughness"], "resolution": [32, 18], "half_channels": False,
        "memory_budget_mb": 64}})
    assert ok["options"]["resolution"] == [32, 18] and ok["cache"] == cache


def test_out_of_range_options_are_400_with_the_schemas_message(service, tmp_path) -> None:
    """The service's checks are the bake-options schema's: the CLI's range text, HTTP 400;
    every field (ifb_min_weight, compress included) is accepted and reaches the job."""
    from lightspeed.compiler.bake.options import BakeOptions, OptionError
    from lightspeed.compiler.service.job import bake_options

    snap = tmp_path / "s.lssnap"
    _scene().save(snap)
    c = service.client()
    for options in ({"spp": -3}, {"shading_rate": -1}, {"ifb_min_weight": 0.2},
                    {"resolution": [100000, 100000]}, {"opacity_threshold": 0}):
        (name, value), = options.items()
        value = tuple(value) if isinstance(value, list) else value
        with pytest.raises(OptionError) as want:  # what BakeOptions (and the CLI) say
            BakeOptions(**{name: value})
        with pytest.raises(ServiceError) as err:
            c.submit_bake(str(snap), str(tmp_path / "c"), options)
        assert err.value.status == 400 and f"options.{want.value}" in str(err.value), \
            str(err.value)
    assert "options.spp: -3 is outside 1..4096" in _submit_error(c, snap, tmp_path,
                                                                 {"spp": -3})
    assert "options.shading_rate: -1 is outside [0, 64]" in _submit_error(
        c, snap, tmp_path, {"shading_rate": -1})
    every = {"spp": 2, "shading_rate": 0.5, "max_layers": 2, "opacity_threshold": 0.9,
             "seed": 1, "dynamic": ["Plain.BSDF.Roughness"], "resolution": [16, 8],
             "half_channels": True, "compress": False, "memory_budget_mb": 8,
             "ifb_min_weight": 0.0}
    job = validate_job({"scene": str(snap), "cache": str(tmp_path / "c"), "options": every})
    assert bake_options(job["options"]) == BakeOptions(
        spp=2, shading_rate=0.5, max_layers=2, opacity_threshold=0.9, seed=1,
        dynamic=("Plain.BSDF.Roughness",), resolution=(16, 8), half_channels=True,
        compress=False, memory_budget_mb=8.0, ifb_min_weight=0.0)


def _submit_error(c, snap, tmp_path, options) -> str:
    with pytest.raises(ServiceError) as err:
        c.submit_bake(str(snap), str(tmp_path / "c"), options)
    assert err.value.status == 400
    return str(err.value)


def test_unknown_jobs_and_endpoints_are_404(service) -> None:
    c = service.client()
    for call in (lambda: c.job("nope"), lambda: c.cancel("nope")):
        with pytest.raises(ServiceError) as err:
            call()
        assert err.value.status == 404 and "nope" in str(err.value)
    status, doc = _raw(service, "GET", "/nothing", {TOKEN_HEADER: service.token})
    assert status == 404 and "/jobs/<id>" in doc["error"]


def test_a_corrupt_scene_fails_its_job_and_the_service_keeps_serving(service, tmp_path) -> None:
    bad = tmp_path / "corrupt.lssnap"
    bad.write_bytes(b"PK\x03\x04 this is not a zip file")
    c = service.client()
    jid = c.submit_bake(str(bad), str(tmp_path / "cache"))
    st = c.wait(jid, timeout=60)
    assert st["state"] == "failed" and "corrupt.lssnap" in st["error"], st
    assert st["finished"] >= st["started"] >= st["created"] and st["result"] is None
    assert not (tmp_path / "cache").exists()
    assert c.ping()["jobs"].get("failed", 0) >= 1
    assert any(j["id"] == jid for j in c.jobs())


def test_client_errors_say_what_to_do(tmp_path) -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    with pytest.raises(ServiceError, match="not running.*restarted on the next bake"):
        Client(f"http://127.0.0.1:{port}", "t").ping()
    with pytest.raises(ServiceError, match="http://HOST:PORT"):
        Client("127.0.0.1:80", "t")
    with pytest.raises(ServiceError, match="cannot start"):
        start_service(python=str(tmp_path / "no-such-python"))
    with pytest.raises(ServiceError, match="did not start.*exited with status"):
        start_service(env={"PYTHONPATH": ""}, python="/bin/false", timeout=20)


def test_lightspeed_serve_prints_its_line_serves_and_shuts_down(tmp_path) -> None:
    exe = os.path.join(os.path.dirname(sys.executable), "lightspeed")
    proc = subprocess.Popen([exe, "serve", "--port", "0", "--shader-cache",
                             str(tmp_path / "shaders"), "--max-jobs", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        info = json.loads(proc.stdout.readline())
        assert set(info) == {"url", "token", "pid"} and info["pid"] == proc.pid
        c = Client(info["url"], info["token"])
        ping = c.ping()
        assert ping["max_jobs"] == 2 and ping["shader_cache"] == str(tmp_path / "shaders")
        c.shutdown()
        assert proc.wait(20) == 0
        assert proc.stdout.read() == ""  # one line, nothing else
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()


def test_the_service_exits_when_its_starter_goes_away(tmp_path) -> None:
    sp = start_service(shader_cache=str(tmp_path / "shaders"), timeout=60)
    try:
        sp.proc.stdin.close()  # what the add-on's death looks like to the service
        assert sp.proc.wait(20) == 0
    finally:
        sp.stop()
    assert not os.path.exists(sp.log_path)  # a clean exit removes its log
