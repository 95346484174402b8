"""Issue 13, defects 1-5: nothing destroyed, nothing half-written.

Every test reproduces a reported defect through the CLI (``phongfit.cli.main``) or the
function the CLI calls, and checks that the files involved are left exactly as they were.
"""

from __future__ import annotations

import fcntl
import json
import os
import stat
import threading
from pathlib import Path

import numpy as np
import pytest

from phongfit._fit.manifest import ResultsFile
from phongfit.cli import main
from phongfit.errors import InputError
from phongfit.io import write_image
from phongfit.render import render
from phongfit.scene import scene_from_dict

TINY = {
    "image": {"width": 12, "height": 12},
    "camera": {"eye": [0, 0, 3], "fov_y_deg": 45},
    "geometry": {"type": "sphere", "radius": 1},
    "lights": [{"type": "directional", "direction": [-1, -1, -1]}],
    "material": {"name": "jade"},
}


@pytest.fixture(scope="module")
def batch(tmp_path_factory) -> Path:
    """A one-item manifest of a 12x12 float render (the manifest's path)."""
    d = tmp_path_factory.mktemp("batch")
    image = np.asarray(render(scene_from_dict(TINY), dtype="float64"))
    write_image(d / "a.exr", image, metadata={"scene": TINY})
    (d / "m.json").write_text(json.dumps({"items": [{"id": "a", "image": "a.exr"}]}))
    return d / "m.json"


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


# --------------------------------------------------------------------------- 1. the lock


def test_second_fit_batch_on_the_same_results_is_refused_with_the_pid(batch, tmp_path, capsys):
    out = tmp_path / "r.jsonl"
    with ResultsFile(out) as held:  # a first run holds the file
        flags = fcntl.fcntl(held._fd, fcntl.F_GETFL)
        assert flags & os.O_APPEND, "appends must use O_APPEND"
        assert main(["fit-batch", str(batch), "-o", str(out), "--quiet"]) == 2
        line = one_error_line(capsys)
        assert f"in use by PID {os.getpid()}" in line
    assert out.read_bytes() == b""  # nothing appended by the refused run
    # once released, a run goes ahead
    assert main(["fit-batch", str(batch), "-o", str(out), "--quiet", "--dtype", "float64"]) == 0
    recs = [json.loads(x) for x in out.read_text().splitlines()]
    assert [r["id"] for r in recs] == ["a"] and recs[0]["status"] == "ok"


def test_two_runs_creating_the_same_new_results_file_at_once(tmp_path, monkeypatch):
    """The second of two runs that start on a path that does not exist yet is refused the
    lock and must leave the first run's new file alone (a check for existence before the
    open made both take it as theirs, and the refused one removed it)."""
    out = tmp_path / "new.jsonl"
    real_open = ResultsFile._open
    first = []

    def open_after_the_other_run(self, flags):
        if not first:  # the other run creates the file and takes the lock just now
            first.append(None)
            first[0] = ResultsFile(out)
            first[0].append({"id": "x", "status": "ok"})
        return real_open(self, flags)

    monkeypatch.setattr(ResultsFile, "_open", open_after_the_other_run)
    with pytest.raises(InputError, match=f"in use by PID {os.getpid()}"):
        ResultsFile(out)
    monkeypatch.undo()
    assert out.exists(), "the refused run removed the other run's results file"
    first[0].close()
    assert json.loads(out.read_text()) == {"id": "x", "status": "ok"}


# --------------------------------------------------------------------------- 2. validate first


@pytest.mark.parametrize("bad", [["--solver", "nope"], ["--solver", ""], ["--max-steps", "0"],
                                 ["--tol", "nan"], ["--free", ","], ["--chunk-size", "0"],
                                 ["--start", "unobtainium"], ["--noise-sigma", "1e-320"]])
def test_overwrite_with_a_bad_option_leaves_the_results_intact(batch, tmp_path, capsys, bad):
    out = tmp_path / "r.jsonl"
    before = b'{"id":"a","image":"a.exr","status":"error","error":"x"}\n'
    out.write_bytes(before)
    assert main(["fit-batch", str(batch), "-o", str(out), "--overwrite", *bad]) == 2
    one_error_line(capsys)
    assert out.read_bytes() == before


def test_bad_option_on_a_new_path_creates_nothing(batch, tmp_path, capsys):
    out = tmp_path / "new.jsonl"
    assert main(["fit-batch", str(batch), "-o", str(out), "--solver", "nope"]) == 2
    one_error_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize("content", [
    b'{"items": [{"id": "a", "image": "a.exr"}]}',          # one line, no newline
    b'{"items": [{"id": "a", "image": "a.exr"}]}\n',        # one line, not a record
    b'{\n  "items": []\n}\n',                               # pretty-printed JSON
    b'{"id":"a","image":"a.exr","status":"ok","result":{}}\nhello',  # a foreign tail
    b"\x89PNG\r\n\x1a\n",
    # a whole JSON object with an "id" first, not a record, without a newline: once
    # taken for a torn record and cut (the file emptied, then the results written)
    b'{"id":"mine","note":"important"}',
    b'{"id": 7, "status": "pending"}',
    b'{"id":"a","image":"a.exr","status":"ok","result":{}}\n{"id":"b","status":"queued"}',
])
def test_a_foreign_file_is_never_repaired_or_overwritten(batch, tmp_path, capsys, content):
    out = tmp_path / "other.json"
    out.write_bytes(content)
    for extra in ([], ["--overwrite"]):
        assert main(["fit-batch", str(batch), "-o", str(out), "--quiet", *extra]) == 2
        assert "not a phongfit results file" in one_error_line(capsys)
        assert out.read_bytes() == content


def test_results_onto_the_manifest_is_refused(batch, capsys):
    before = batch.read_bytes()
    assert main(["fit-batch", str(batch), "-o", str(batch), "--overwrite"]) == 2
    assert "manifest" in one_error_line(capsys)
    assert batch.read_bytes() == before


def test_a_torn_record_of_our_own_is_cut_and_a_lost_newline_restored(tmp_path):
    out = tmp_path / "r.jsonl"
    good = b'{"id":"a","image":"a.exr","status":"error","error":"x"}\n'
    out.write_bytes(good + b'{"id":"b","image":"b.ex')
    with ResultsFile(out) as r:
        assert set(r.records) == {"a"}
    assert out.read_bytes() == good
    out.write_bytes(good.rstrip(b"\n"))  # a whole record, its newline lost
    with ResultsFile(out) as r:
        r.append({"id": "c", "image": "c.exr", "status": "error", "error": "y"})
    assert [json.loads(x)["id"] for x in out.read_text().splitlines()] == ["a", "c"]


def test_disk_full_is_exit_2_with_no_space_left(batch, capsys):
    assert main(["fit-batch", str(batch), "-o", "/dev/full", "--quiet",
                 "--dtype", "float64"]) == 2
    assert "no space left" in one_error_line(capsys).lower()


# --------------------------------------------------------------------------- 3. special files


def _read_fifo(path: Path, got: list) -> threading.Thread:
    def reader():
        with open(path, "rb") as f:
            got.append(f.read())

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    return t


def test_output_onto_a_fifo_writes_into_it_and_keeps_it(tmp_path, capsys):
    fifo = tmp_path / "pipe.mtl"
    os.mkfifo(fifo)
    got: list = []
    t = _read_fifo(fifo, got)
    assert main(["convert", "--material", "gold", "-o", str(fifo)]) == 0
    t.join(10)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)  # still a FIFO, not a regular file
    assert b"newmtl phongfit" in got[0]
    assert sorted(os.listdir(tmp_path)) == ["pipe.mtl"]  # no temp file left


def test_output_onto_a_device_node_and_stdout(capsys, tmp_path):
    # never the system's /dev/null: a regression would replace it (as root) for everyone;
    # a private null device (c 1 3) in the test folder when we may create one
    null = tmp_path / "null"
    try:
        os.mknod(null, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    except (PermissionError, OSError):
        null = None
    if null is not None:
        assert main(["convert", "--material", "gold", "-o", str(null)]) == 0
        assert stat.S_ISCHR(os.stat(null).st_mode)  # still the device
        assert sorted(os.listdir(tmp_path)) == ["null"]
    capsys.readouterr()
    assert main(["convert", "--material", "gold", "-o", "-"]) == 0
    out = capsys.readouterr().out
    assert '"material"' in out and '"shininess_out"' in out


def test_fit_json_to_stdout_with_dash(batch, capsys):
    image = batch.parent / "a.exr"
    assert main(["fit", str(image), "-o", "-", "--quiet", "--dtype", "float64"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["converged"] is True


# --------------------------------------------------------------------------- 4. sidecars


def test_render_keeps_a_users_file_named_like_a_sidecar(tmp_path, capsys):
    scene = tmp_path / "r.exr.json"  # the user's scene, named after the image
    scene.write_text(json.dumps(TINY))
    before = scene.read_bytes()
    assert main(["render", str(scene), "-o", str(tmp_path / "r.exr"), "--quiet"]) == 0
    assert scene.read_bytes() == before
    tif_scene = tmp_path / "r.tif.json"
    tif_scene.write_text(json.dumps(TINY))
    before = tif_scene.read_bytes()
    # a .tif needs a sidecar for its scene: refused rather than overwriting the user's file
    assert main(["render", str(tif_scene), "-o", str(tmp_path / "r.tif")]) == 2
    assert "not a sidecar phongfit wrote" in one_error_line(capsys)
    assert tif_scene.read_bytes() == before and not (tmp_path / "r.tif").exists()
    # written without metadata, the user's file stays as well
    write_image(tmp_path / "r.tif", np.zeros((4, 4, 4)))
    assert tif_scene.read_bytes() == before


def test_own_sidecar_is_still_replaced_and_removed(tmp_path):
    p = tmp_path / "m.jpg"
    write_image(p, np.zeros((4, 4, 4)), metadata={"scene": TINY})
    write_image(p, np.zeros((4, 4, 4)), metadata={"scene": {**TINY, "model": "phong"}})
    assert json.loads((tmp_path / "m.jpg.json").read_text())["scene"]["model"] == "phong"
    write_image(p, np.zeros((4, 4, 4)))
    assert not (tmp_path / "m.jpg.json").exists()


# --------------------------------------------------------------------------- 5. all or nothing


def test_fit_with_a_bad_mtl_writes_no_fit_json(batch, tmp_path, capsys):
    image = batch.parent / "a.exr"
    out = tmp_path / "fit.json"
    assert main(["fit", str(image), "-o", str(out), "--mtl", str(tmp_path / "f.mtl"),
                 "--mtl-name", "two words"]) == 2
    one_error_line(capsys)
    assert os.listdir(tmp_path) == []


def test_multi_file_write_is_all_or_nothing(tmp_path):
    from phongfit.io import atomic_write_texts

    a = tmp_path / "a.json"
    a.write_text("old")
    with pytest.raises(InputError):
        atomic_write_texts([(a, "new"), (tmp_path / "missing" / "b.mtl", "x")])
    assert a.read_text() == "old" and os.listdir(tmp_path) == ["a.json"]


def test_dev_stdout_redirected_to_a_file_gets_the_output(tmp_path):
    """/dev/stdout of a shell redirect resolves to a regular file; a rename over it would
    leave the shell's descriptor on the old, deleted file (the output lost)."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "captured.txt"
    with open(out, "w") as f:
        run = subprocess.run([sys.executable, "-m", "phongfit", "convert", "--material", "gold",
                              "-o", "/dev/stdout"], stdout=f, stderr=subprocess.PIPE,
                             text=True, timeout=120, cwd=root)
    assert run.returncode == 0, run.stderr
    text = out.read_text()
    assert text.count("\"shininess\"") >= 1 and "\"shininess_out\"" in text
    assert sorted(os.listdir(tmp_path)) == ["captured.txt"]
