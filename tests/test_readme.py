"""The README's Python example runs as written (in a scratch folder) and does what it says."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs(tmp_path, monkeypatch, capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "the README has a Python example"
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        exec(compile(code, str(README), "exec"), {"__name__": "__readme__"})
    out = capsys.readouterr().out
    assert "shininess" in out
    assert (tmp_path / "gold.exr").is_file()
    # emerald and ruby: shininess 76.8 (teapots.c: 0.6 x 128), both converged
    assert out.count("76.8 True") == 2, out
