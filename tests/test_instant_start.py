"""Instant start (issue 11): light imports, no side effects on the user's JAX, the
persistent compilation cache, and the resident server (same results with and without).

Every check of a fresh process runs in a subprocess (``phongfit`` itself or
``python -c``); they share the session's compilation cache (``tests/conftest.py``) and use
the 40×40 scene of ``tests/test_cli_fit.py``, so their programs are mostly compiled once.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import stat
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from processes import interruptible_children
from scenes import JADE_TWO_LIGHTS

from phongfit.io import read_image, write_image
from phongfit.material import get_entry
from phongfit.render import render
from phongfit.scene import scene_from_dict

ROOT = Path(__file__).resolve().parents[1]
SCENE = JADE_TWO_LIGHTS
JADE_SHININESS = get_entry("jade").shininess


def env(**changes) -> dict:
    e = {**os.environ, "PYTHONPATH": str(ROOT)}
    for k, v in changes.items():
        if v is None:
            e.pop(k, None)
        else:
            e[k] = str(v)
    return e


def phongfit(args, cwd, **env_changes) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "phongfit", *args], cwd=cwd,
                          env=env(**env_changes), capture_output=True, text=True, timeout=600)


def python(code: str, **env_changes) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env(**env_changes),
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def target(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("instant")
    (d / "scene.json").write_text(json.dumps(SCENE))
    write_image(d / "target.exr", np.asarray(render(scene_from_dict(SCENE), dtype="float64")),
                metadata={"scene": SCENE})
    return d


# --------------------------------------------------------------------------- imports


def test_import_and_help_load_no_jax():
    r = python("""
        import sys
        import phongfit
        after_import = sorted(m for m in ("jax", "matplotlib", "colour", "trimesh")
                              if m in sys.modules)
        from phongfit.cli import main
        try:
            main(["--help"])
        except SystemExit as e:
            assert e.code == 0
        print("LOADED", after_import, "jax" in sys.modules, phongfit.__version__)
    """)
    assert r.returncode == 0, r.stderr
    line = [x for x in r.stdout.splitlines() if x.startswith("LOADED")][0]
    assert line.startswith("LOADED [] False "), line
    assert "server" in r.stdout and "--no-server" in r.stdout


def test_user_float32_stays_float32_and_float64_fit_is_scoped(target):
    """Importing phongfit flips no JAX flag; a float64 fit still reaches float64 accuracy
    (so x64 was on inside it), and the user's arrays and defaults stay 32-bit after it;
    fitting an EXR loads no plotting or mesh library."""
    r = python(f"""
        import sys
        import jax, jax.numpy as jnp
        x = jnp.ones(3)
        import phongfit
        assert not jax.config.jax_enable_x64
        from phongfit._fit import fit, View
        from phongfit.io import read_image
        from phongfit.scene import scene_from_dict
        import json
        scene = scene_from_dict(json.loads(open({str(target / 'scene.json')!r}).read()))
        img = read_image({str(target / 'target.exr')!r})
        img32 = phongfit.render(scene)
        img64 = phongfit.render(scene, dtype="float64")
        fit(View.from_image(img, scene))  # an EXR's fit (float32 pixels)
        res = fit(View(target=img64, scene=scene), dtype="float64")
        err = abs(res.material.shininess - {JADE_SHININESS}) / {JADE_SHININESS}
        print("RESULT", json.dumps({{
            "x64_flag": bool(jax.config.jax_enable_x64), "x": str(x.dtype),
            "x_plus": str((x + 1.5).dtype), "new": str(jnp.asarray([0.5]).dtype),
            "arange": str(jnp.arange(3).dtype), "err": float(err),
            "converged": bool(res.converged), "render32": str(img32.dtype),
            "render64": str(img64.dtype),
            "heavy": sorted(m for m in ("matplotlib", "colour", "trimesh", "equinox",
                                        "optimistix") if m in sys.modules),
        }}))
    """)
    assert r.returncode == 0, r.stderr
    out = json.loads([x for x in r.stdout.splitlines() if x.startswith("RESULT")][0][7:])
    assert out["x64_flag"] is False
    assert out["x"] == out["x_plus"] == out["new"] == "float32" and out["arange"] == "int32"
    assert out["converged"] and out["err"] < 1e-9  # float64 accuracy: x64 was on inside
    assert out["render32"] == "float32" and out["render64"] == "float64"
    assert out["heavy"] == []


# --------------------------------------------------------------------------- the cache


def test_second_process_reuses_the_cache(target, tmp_path):
    cache = tmp_path / "cache"
    args = ["render", "scene.json", "-o", str(tmp_path / "a.exr"), "--quiet"]
    first = phongfit(args, target, PHONGFIT_CACHE_DIR=cache)
    assert first.returncode == 0, first.stderr
    entries = sorted(p.name for p in (cache / "xla").glob("*-cache"))
    assert any(name.startswith("jit_fn-") for name in entries), entries  # the shader
    second = phongfit(args, target, PHONGFIT_CACHE_DIR=cache, JAX_LOG_COMPILES=1)
    assert second.returncode == 0, second.stderr
    assert "Persistent compilation cache hit for 'jit_fn'" in second.stderr
    # off: nothing read or written
    off = phongfit(args + ["--no-cache"], target, PHONGFIT_CACHE_DIR=tmp_path / "c2",
                   JAX_LOG_COMPILES=1)
    assert off.returncode == 0 and "cache hit" not in off.stderr
    assert not (tmp_path / "c2").exists()
    # a fit with --no-cache stores no programs either (the store is on in library use)
    fit = phongfit(["fit", "target.exr", "--quiet", "--no-cache", "-o", str(tmp_path / "f.json")],
                   target, PHONGFIT_CACHE_DIR=tmp_path / "c3")
    assert fit.returncode == 0, fit.stderr
    assert not (tmp_path / "c3").exists()
    empty = phongfit(args, target, PHONGFIT_CACHE_DIR="")
    assert empty.returncode == 0 and empty.stderr == ""


@pytest.mark.slow  # (suite time: a heavy run; `pytest -m slow` runs it)
def test_second_fit_process_loads_the_stored_programs(target, tmp_path):
    """The fit's programs are stored compiled: a second process neither traces nor
    compiles them, and fits the same."""
    cache = tmp_path / "cache"
    args = ["fit", "target.exr", "-o", str(tmp_path / "{}.json"), "--quiet"]
    first = phongfit([a.format("a") for a in args], target, PHONGFIT_CACHE_DIR=cache,
                     PHONGFIT_STORED_PROGRAMS="1")
    assert first.returncode == 0, first.stderr
    assert len(list((cache / "programs").glob("*.program"))) >= 3  # terms, information, solve
    second = phongfit([a.format("b") for a in args], target, PHONGFIT_CACHE_DIR=cache,
                      JAX_LOG_COMPILES=1, PHONGFIT_STORED_PROGRAMS="1")
    assert second.returncode == 0, second.stderr
    assert "Finished tracing flat" not in second.stderr  # loaded, not traced
    assert "Compiling jit(flat)" not in second.stderr
    a, b = (json.loads((tmp_path / f"{n}.json").read_text()) for n in "ab")
    assert _strip_times(a) == _strip_times(b)
    # a corrupt stored program: one warning, compiled afresh, the same fit
    for p in (cache / "programs").glob("*.program"):
        p.write_bytes(b"garbage")
    third = phongfit([a.format("c") for a in args], target, PHONGFIT_CACHE_DIR=cache,
                     PHONGFIT_STORED_PROGRAMS="1")
    assert third.returncode == 0
    lines = third.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("phongfit: warning: compiled program"), lines
    assert _strip_times(json.loads((tmp_path / "c.json").read_text())) == _strip_times(a)


def test_corrupt_or_unwritable_cache_degrades_with_one_warning(target, tmp_path):
    cache = tmp_path / "cache"
    out = tmp_path / "a.exr"
    args = ["render", "scene.json", "-o", str(out), "--quiet"]
    assert phongfit(args, target, PHONGFIT_CACHE_DIR=cache).returncode == 0
    good = read_image(out).pixels
    entries = list((cache / "xla").glob("*-cache"))
    assert entries
    for p in entries:
        p.write_bytes(b"not an executable")
    out.unlink()
    r = phongfit(args, target, PHONGFIT_CACHE_DIR=cache)
    assert r.returncode == 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("phongfit: warning: compilation cache"), lines
    np.testing.assert_array_equal(read_image(out).pixels, good)
    # the corrupt entries are gone (rebuilt or removed): the next process is fine
    assert all(p.read_bytes() != b"not an executable" for p in entries if p.exists())
    # a cache folder that cannot be created: one warning, then uncached
    blocker = tmp_path / "file"
    blocker.write_text("")
    out.unlink()
    r = phongfit(args, target, PHONGFIT_CACHE_DIR=blocker / "cache")
    assert r.returncode == 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "not usable" in lines[0], lines
    np.testing.assert_array_equal(read_image(out).pixels, good)


# --------------------------------------------------------------------------- the server


def _strip_times(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in ("time_s", "compile_s")}


@pytest.fixture(scope="module")
def server(target, tmp_path_factory):
    run = tmp_path_factory.mktemp("xdg-run")
    start = phongfit(["server", "start", "--idle-timeout", "600"], target, XDG_RUNTIME_DIR=run)
    assert start.returncode == 0, start.stderr
    yield run
    phongfit(["server", "stop"], target, XDG_RUNTIME_DIR=run)


def test_server_accepts_at_once_and_only_its_owner(server, target):
    status = phongfit(["server", "status"], target, XDG_RUNTIME_DIR=server)
    assert status.returncode == 0 and "running" in status.stdout
    sock = server / "phongfit" / "server.sock"
    assert stat.S_ISSOCK(sock.stat().st_mode)
    assert stat.S_IMODE(sock.stat().st_mode) == 0o600  # only the owner may connect...
    assert stat.S_IMODE(sock.parent.stat().st_mode) == 0o700  # ...or even reach it


CASES = {  # relative paths: resolved in the client's working directory
    "render": ["render", "scene.json", "-o", "out/r.exr", "--width", "24", "--height", "20"],
    "fit": ["fit", "target.exr", "-o", "out/f.json", "--json"],
    "not_converged": ["fit", "target.exr", "--scene", "scene.json", "-o", "out/n.json",
                      "--solver", "lm", "--max-steps", "1", "--start", "stenseth/pewter"],
    "bad_input": ["fit", "missing.exr", "-o", "out/b.json"],
    "bad_usage": ["render", "--width", "-1", "-o", "out/x.exr"],
    "convert": ["convert", "--material", "gold", "--theta-d", "20", "-o", "out/c.mtl"],
}


@pytest.mark.parametrize("case", list(CASES))
def test_served_equals_in_process(server, target, tmp_path, case):
    """Exit code, stdout, stderr and files are the same when the server runs the command
    (relative paths resolved in the client's working directory) as in-process."""
    before = _served_count(server, target)
    results = {}
    for mode in ("served", "local"):
        cwd = tmp_path / mode
        (cwd / "out").mkdir(parents=True)
        for name in ("scene.json", "target.exr"):
            (cwd / name).write_bytes((target / name).read_bytes())
        extra = ["--no-server"] if mode == "local" else []
        results[mode] = (phongfit(CASES[case] + extra, cwd, XDG_RUNTIME_DIR=server), cwd / "out")
    (served, s_out), (local, l_out) = results["served"], results["local"]
    assert served.returncode == local.returncode, (served.stderr, local.stderr)
    assert served.returncode == {"render": 0, "fit": 0, "not_converged": 3, "bad_input": 2,
                                 "bad_usage": 2, "convert": 0}[case]
    assert sorted(p.name for p in s_out.iterdir()) == sorted(p.name for p in l_out.iterdir())
    for p in s_out.iterdir():
        q = l_out / p.name
        if p.suffix == ".mtl":
            assert p.read_text() == q.read_text()
        elif p.suffix == ".json":
            assert (_strip_times(json.loads(p.read_text()))
                    == _strip_times(json.loads(q.read_text())))
        else:
            np.testing.assert_array_equal(read_image(p).pixels, read_image(q).pixels)
    if case == "fit":
        assert _strip_times(json.loads(served.stdout)) == _strip_times(json.loads(local.stdout))
    else:
        assert served.stdout == local.stdout
    assert served.stderr == local.stderr
    # the served run did run on the server (the --no-server one did not), which is still
    # up after a failing request
    assert _served_count(server, target) == before + 1


@pytest.mark.parametrize("output", ["/dev/stdout", "/proc/self/fd/1"])
def test_output_to_this_process_stdout_is_not_served(server, target, tmp_path, output):
    """`fit -o /dev/stdout > file` with a server running: the server opened its own
    /dev/stdout, so the user's file stayed empty (0 bytes, exit 0).  Such a command runs
    in the client's process."""
    before = _served_count(server, target)
    run = subprocess.run(f"{sys.executable} -m phongfit fit target.exr -o {output} --quiet "
                         f"> {tmp_path / 'out.json'}", shell=True, cwd=target,
                         env=env(XDG_RUNTIME_DIR=server), capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stderr
    d = json.loads((tmp_path / "out.json").read_text())
    assert d["material"]["shininess"] == pytest.approx(JADE_SHININESS, rel=1e-3)
    assert _served_count(server, target) == before


def test_served_output_into_a_closed_pipe_exits_quietly(server, target):
    """`fit ... --json | head -c 1` through the server: the client's relay of the
    output raised BrokenPipeError (a traceback, exit 1, in some runs)."""
    proc = subprocess.Popen([sys.executable, "-m", "phongfit", "fit", "target.exr", "-o", "-",
                             "--json", "--history", "--quiet"], cwd=target,
                            env=env(XDG_RUNTIME_DIR=server), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.read(1)
    proc.stdout.close()  # the reader goes; ~40 KB are still to come
    err = proc.stderr.read()
    assert proc.wait(timeout=600) == 0 and err == b"", err


def test_client_drops_output_to_a_gone_reader():
    from phongfit.server import client

    class Gone:
        buffer = None

        def write(self, s):
            raise BrokenPipeError(32, "Broken pipe")

        def fileno(self):
            raise ValueError("no descriptor")

    client._write(Gone(), b"x")  # no exception


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "0"])
def test_bad_idle_timeout_is_exit_2_and_starts_nothing(tmp_path, value):
    """--idle-timeout nan passed the "> 0" check (NaN compares false) and the server
    failed to start: exit 1 ("ValueError: Invalid value NaN")."""
    run = tmp_path / "xdg"
    run.mkdir(mode=0o700)
    r = phongfit(["server", "start", "--idle-timeout", value], tmp_path, XDG_RUNTIME_DIR=run)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--idle-timeout" in lines[0], lines
    assert not (run / "phongfit" / "server.sock").exists()


def _served_count(server, target) -> int:
    status = phongfit(["server", "status"], target, XDG_RUNTIME_DIR=server)
    assert status.returncode == 0, status.stderr
    return int(status.stdout.split(" requests served")[0].rsplit(" ", 1)[-1])


def test_other_users_connection_is_refused(tmp_path):
    """The peer-credential check: a server owned by another uid refuses this process."""
    from phongfit.server import client
    from phongfit.server import protocol as W
    from phongfit.server.daemon import Server, peer_uid

    path = tmp_path / "s" / "server.sock"
    srv = Server(path, idle_s=120.0, owner_uid=os.getuid() + 1)
    srv.bind()
    thread = threading.Thread(target=srv.serve, daemon=True)
    thread.start()
    try:
        conn = W.connect(path)
        assert conn is not None
        with conn:
            # the server refuses before reading: it may have closed before this send
            # (EPIPE), its refusal is still in this socket's receive buffer
            with contextlib.suppress(BrokenPipeError):
                W.send_json(conn, W.REQUEST, {"op": "ping"})
            kind, payload = W.recv(conn)
        assert kind == W.EXIT and "refused" in json.loads(payload)
        a, b = socket.socketpair(socket.AF_UNIX)
        with a, b:
            assert peer_uid(a) in (os.getuid(), None)
        os.environ["XDG_RUNTIME_DIR"], saved = str(tmp_path), os.environ["XDG_RUNTIME_DIR"]
        (tmp_path / "phongfit").symlink_to(path.parent)
        try:
            assert client.ping() is None and client.forward(["convert"]) is None
        finally:
            os.environ["XDG_RUNTIME_DIR"] = saved
    finally:
        srv._stop = True
        thread.join(10)


def test_client_ctrl_c_cancels_its_request(server, target, tmp_path):
    """Ctrl-C in the client interrupts the request on the server (exit 130, as in-process),
    and the server goes on serving.  The request is a fit-batch of 200 one-item chunks; the
    SIGINT comes once its first result is on disk, so it is certainly still running."""
    import shutil

    shutil.copy(target / "target.exr", tmp_path / "a.exr")
    (tmp_path / "m.json").write_text(json.dumps([{"id": f"i{k}", "image": "a.exr"}
                                                 for k in range(200)]))
    results = tmp_path / "r.jsonl"
    with interruptible_children():
        proc = subprocess.Popen([sys.executable, "-m", "phongfit", "fit-batch", "m.json", "-o",
                                 "r.jsonl", "--chunk-size", "1"], cwd=tmp_path,
                                env=env(XDG_RUNTIME_DIR=server),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not (results.exists() and results.read_text().count("\n") >= 1):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "phongfit: interrupted"
    assert results.read_text().count("\n") < 200
    assert phongfit(["server", "status"], tmp_path, XDG_RUNTIME_DIR=server).returncode == 0


@pytest.mark.slow
def test_bench_processes_one_round():
    """``phongfit bench --processes``' measurement: every row timed, W1 recovered by every
    whole-process fit (float32 target: ≤ 1e-4), ratios against the SciPy script."""
    from phongfit.benchmark.processes import ROWS, measure, table

    result = measure(rounds=1, quiet=True)
    assert set(result["median_s"]) == set(ROWS)
    assert all(v > 0 for v in result["median_s"].values())
    assert result["ratio_to_scipy"]["scipy"] == 1.0
    assert max(result["max_rel_error"].values()) <= 1e-4
    assert "served" in table(result)


def test_stale_socket_is_cleaned_and_idle_server_exits(tmp_path):
    """A socket left by a dead server is removed by ``server start``; a server with no
    request for ``--idle-timeout`` seconds exits and removes its socket."""
    run = tmp_path / "run"
    sock_path = run / "phongfit" / "server.sock"
    sock_path.parent.mkdir(parents=True, mode=0o700)
    dead = socket.socket(socket.AF_UNIX)
    dead.bind(str(sock_path))
    dead.close()  # the file stays, nothing listens: stale
    status = phongfit(["server", "status"], tmp_path, XDG_RUNTIME_DIR=run)
    assert status.returncode == 3 and "stale socket" in status.stderr
    start = phongfit(["server", "start", "--idle-timeout", "2"], tmp_path, XDG_RUNTIME_DIR=run)
    assert start.returncode == 0, start.stderr
    assert "removed a stale socket" in start.stderr and "started" in start.stderr
    deadline = time.monotonic() + 60
    while sock_path.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not sock_path.exists()
    status = phongfit(["server", "status"], tmp_path, XDG_RUNTIME_DIR=run)
    assert status.returncode == 3 and status.stderr.strip() == "phongfit server: not running"


def test_a_stored_program_failing_at_its_first_call_is_recompiled(tmp_path, capsys):
    """A deserialised executable can fail at its first dispatch ("Function … not found"):
    the entry is removed with one warning and the program compiled afresh, so the call
    returns what a traced program returns."""
    import jax.numpy as jnp

    from phongfit import _cache
    from phongfit._fit import _stored

    def broken(*_):
        raise RuntimeError("Function add_rsqrt_fusion not found")

    entry = tmp_path / "x.program"
    entry.write_bytes(b"stored")
    compiles = []

    def recompile():
        compiles.append(1)
        return lambda x: x * 2.0

    _cache._state["warned"] = False
    program = _stored._Loaded(broken, entry, recompile)
    assert float(program(jnp.asarray(3.0))) == 6.0
    assert float(program(jnp.asarray(4.0))) == 8.0
    assert compiles == [1] and not entry.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "failed at its first call (RuntimeError)" in err[0]
    assert _stored.unloadable(entry).exists()  # later processes do not store it again
    # a loaded program that works is called as it is, and nothing is removed
    entry.write_bytes(b"stored")
    fine = _stored._Loaded(lambda x: x + 1.0, entry, recompile)
    assert float(fine(jnp.asarray(1.0))) == 2.0 and entry.exists() and compiles == [1]


def test_a_key_marked_unloadable_is_compiled_and_not_stored(tmp_path, monkeypatch):
    """After a stored program failed at its first call, its key is compiled as a traced
    program (JAX's own cache) and never stored again, so the failure does not recur in
    every other process."""
    import jax
    import jax.numpy as jnp

    from phongfit._fit import _stored

    monkeypatch.setattr(_stored, "_folder", lambda: tmp_path)
    jitted = jax.jit(lambda x: jnp.sqrt(x) + 1.0)
    args = (jnp.arange(4.0),)
    sig = ("unloadable-test", jax.tree.structure(args), (((4,), "<f4", None),))
    path = tmp_path / f"{_stored._key(sig)}.program"
    _stored._write(_stored.unloadable(path), b"")
    exe = _stored.compiled(sig, jitted, args)
    assert float(exe(*args)[1]) == 2.0
    assert not path.exists() and list(tmp_path.glob("*.program")) == []
    # without the marker the same key is stored (the marker is what stops it)
    _stored.unloadable(path).unlink()
    _stored.compiled(sig, jitted, args)
    assert path.exists()


def test_a_library_process_stores_its_programs_without_touching_jaxs_cache(target, tmp_path):
    """A script that never calls enable_cache(): its second run loads the fit's programs
    from phongfit's store, and JAX's own (process-wide) cache stays off; an empty
    PHONGFIT_CACHE_DIR keeps the store off too."""
    code = textwrap.dedent(f"""
        import json, jax
        import phongfit
        from phongfit.io import read_image
        from phongfit._fit import _aot
        from jax.experimental import serialize_executable as se
        loads = []
        real = se.deserialize_and_load
        se.deserialize_and_load = lambda *a, **k: loads.append(1) or real(*a, **k)
        img = read_image({str(target / "target.exr")!r})
        r = phongfit.fit(img.pixels, phongfit.scene_from_dict(img.metadata["scene"]))
        print(json.dumps({{"loads": len(loads), "converged": r.converged,
                          "jax_cache": jax.config.jax_compilation_cache_dir}}))
    """)
    cache = tmp_path / "cache"
    runs = [json.loads(python(code, PHONGFIT_CACHE_DIR=str(cache)).stdout.strip().splitlines()[-1])
            for _ in range(2)]
    assert [r["loads"] for r in runs] == [0, 3]  # terms, information, solve
    assert all(r["converged"] and r["jax_cache"] is None for r in runs)
    assert not (cache / "xla").exists()
    off = json.loads(python(code, PHONGFIT_CACHE_DIR="").stdout.strip().splitlines()[-1])
    assert off["loads"] == 0
