"""Property-based fuzzing of scene files and CLI arguments (issue 13 acceptance).

Every outcome is exit 0, 2 or 3; exit 2 prints exactly one stderr line and leaves no file
behind; nothing exits 1 ("unexpected failure") or prints a traceback.  Bounded: few
examples, tiny images, no deadline per example (the first render of a light set compiles).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from phongfit.cli import main

JUNK = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(10 ** 30), max_value=10 ** 30),
    st.sampled_from([10 ** 400, -1, 0, 1e308, -1e308, float("nan"), float("inf"), 1e-320]),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.lists(st.integers(-3, 3), max_size=5), st.dictionaries(st.text(max_size=3),
                                                              st.integers(), max_size=2))
SMALL = st.integers(min_value=1, max_value=6)
VEC3 = st.lists(st.floats(-3, 3, allow_nan=False), min_size=3, max_size=3)
COLOUR = st.lists(st.floats(0, 1), min_size=3, max_size=4)

LIGHT = st.fixed_dictionaries(
    {"type": st.one_of(st.sampled_from(["directional", "point", "spot", "tube"]), JUNK)},
    optional={"direction": st.one_of(VEC3, JUNK), "position": st.one_of(VEC3, JUNK),
              "start": st.one_of(VEC3, JUNK), "end": st.one_of(VEC3, JUNK),
              "samples": st.one_of(st.integers(1, 4), JUNK),
              "diffuse": st.one_of(COLOUR, JUNK), "cutoff_deg": st.one_of(st.floats(0, 180),
                                                                           JUNK),
              "attenuation": st.one_of(st.lists(st.floats(0, 2), min_size=3, max_size=3),
                                       JUNK)})
GEOMETRY = st.one_of(
    st.fixed_dictionaries({"type": st.just("sphere")},
                          optional={"radius": st.one_of(st.floats(0.1, 2), JUNK),
                                    "center": st.one_of(VEC3, JUNK)}),
    st.fixed_dictionaries({"type": st.one_of(st.just("teapot"), JUNK)},
                          optional={"tessellation": st.one_of(st.integers(1, 3), JUNK)}),
    JUNK)
SCENE = st.fixed_dictionaries(
    {"geometry": GEOMETRY, "lights": st.one_of(st.lists(LIGHT, max_size=2), JUNK)},
    optional={"image": st.one_of(st.fixed_dictionaries({"width": st.one_of(SMALL, JUNK),
                                                        "height": st.one_of(SMALL, JUNK)}),
                                 JUNK),
              "camera": st.one_of(st.fixed_dictionaries({"eye": st.one_of(VEC3, JUNK)}), JUNK),
              "model": st.one_of(st.sampled_from(["phong", "blinn-phong"]), JUNK),
              "clamp": st.one_of(st.booleans(), JUNK),
              "material": st.one_of(st.fixed_dictionaries(
                  {}, optional={"name": st.one_of(st.sampled_from(["gold", "jade"]), JUNK),
                                "diffuse": st.one_of(COLOUR, JUNK),
                                "shininess": st.one_of(st.floats(0, 200), JUNK)}), JUNK),
              "extra": JUNK})


def run_cli(argv: list[str], folder: Path) -> None:
    """Run ``phongfit argv`` in ``folder`` and check the outcome contract."""
    before = set(os.listdir(folder))
    err, out = io.StringIO(), io.StringIO()
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            code = main(argv)
    finally:
        os.chdir(cwd)
    text = err.getvalue()
    assert code in (0, 2, 3), (argv, code, text)
    assert "Traceback" not in text and "unexpected failure" not in text, (argv, text)
    if code == 2:
        lines = text.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("phongfit: error: "), (argv, text)
        assert set(os.listdir(folder)) == before, (argv, set(os.listdir(folder)) - before)


FUZZ = settings(max_examples=30, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@FUZZ
@given(scene=SCENE, nan_tokens=st.booleans(), fmt=st.sampled_from([".exr", ".png", ".tif"]))
def test_fuzzed_scene_files(scene, nan_tokens, fmt):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        try:
            text = json.dumps(scene, allow_nan=nan_tokens)
        except (ValueError, OverflowError):
            text = "{not json"
        (folder / "s.json").write_text(text)
        run_cli(["render", "s.json", "-o", f"out{fmt}", "--quiet", "--max-memory", "2G"],
                folder)


FLAG_VALUES = st.one_of(st.sampled_from(["0", "-1", "1", "2", "nan", "inf", "-inf", "1e-320",
                                         "1e308", "", ",", "x", "1e9", "99999999999999999999",
                                         "gold", "phong", "srgb", "-"]),
                        st.text(max_size=6))
COMMANDS = {
    "render": ["--width", "--height", "--material", "--model", "--dtype", "--encoding",
               "--bits", "-o"],
    "convert": ["--material", "--theta-d", "--from", "--to", "--method", "-o"],
    "mesh": ["--size", "--tessellation", "-o"],
    "materials": ["--format"],
    "fit": ["--max-steps", "--tol", "--free", "--solver", "--noise-sigma", "--multistart",
            "--dtype", "--model", "--start", "--encoding", "-o", "--mtl", "--mtl-name"],
    "fit-batch": ["--max-steps", "--tol", "--free", "--solver", "--chunk-size", "--dtype",
                  "--noise-sigma", "-o"],
}


@st.composite
def cli_args(draw) -> list[str]:
    command = draw(st.sampled_from(sorted(COMMANDS)))
    argv = [command]
    if command == "mesh":
        argv.append(draw(st.sampled_from(["teapot", "cube", ""])))
    if command in ("fit", "fit-batch"):
        argv.append(draw(st.sampled_from(["missing.exr", "s.json", "-", "."])))
    flags = draw(st.lists(st.sampled_from(COMMANDS[command]), max_size=3, unique=True))
    for flag in flags:
        argv += [flag, draw(FLAG_VALUES)]
    if command == "render":  # keep renders tiny: the fuzz is about arguments
        argv += ["--width", "4", "--height", "3"] if "--width" not in flags else []
    if command == "mesh" and "--tessellation" not in flags:
        argv += ["--tessellation", "1"]
    if command != "materials" and "-o" not in flags:
        argv += ["-o", {"render": "r.png", "convert": "c.mtl", "mesh": "m.obj", "fit": "f.json",
                        "fit-batch": "r.jsonl"}[command]]
    return argv + ["--quiet"] * (command not in ("materials", "convert"))


@settings(max_examples=40, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(argv=cli_args())
def test_fuzzed_cli_arguments(argv):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        (folder / "s.json").write_text('{"geometry": {"type": "sphere"}, "lights": []}')
        run_cli(argv, folder)
