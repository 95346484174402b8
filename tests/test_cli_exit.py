"""The console script's exit (phongfit.cli.run): main()'s exit code, then os._exit without
the interpreter's teardown — exit handlers still run, output is flushed.  (A closed
pipe: tests/test_limits_and_crashes.py::test_broken_pipe_exits_quietly, through
``python -m phongfit``, which is run() too.)"""

import subprocess
import sys
import textwrap

from phongfit.cli import EXIT_INPUT, EXIT_OK


def _run(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args],
                          capture_output=True, text=True, timeout=120)


def test_exit_code_output_and_exit_handlers():
    r = _run("""
        import atexit, sys
        atexit.register(lambda: print("handler ran", file=sys.stderr))
        sys.argv[0] = "phongfit"
        from phongfit.cli import run
        print("buffered", end="")  # not flushed yet: run() must flush it
        run()
        """, "materials", "--format", "csv")
    assert r.returncode == EXIT_OK
    assert r.stdout.startswith("buffered") and "gold" in r.stdout
    assert "handler ran" in r.stderr


def test_usage_error_and_input_error_codes():
    usage = _run("from phongfit.cli import run; run()", "render", "--no-such-option")
    assert usage.returncode == EXIT_INPUT and "unrecognized arguments" in usage.stderr
    bad = _run("from phongfit.cli import run; run()", "fit", "/no/such/target.exr")
    assert bad.returncode == EXIT_INPUT
    assert bad.stderr.strip().splitlines() == [
        "phongfit: error: /no/such/target.exr: cannot read image: no such file"]

