"""``phongfit demo``: the page, its images, a headless-browser check and bad input."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest
from PIL import Image

from phongfit.demo import ASSETS, _publish, run_demo
from phongfit.errors import InputError

SMALL = 48  # render height of the test runs (the default is 160)


class _Links(HTMLParser):
    """Every <img> (src, alt) and <a href>, every <script>, and the text of each section."""

    def __init__(self):
        super().__init__()
        self.images: list[tuple[str, str | None]] = []
        self.links: list[str] = []
        self.scripts = 0
        self.sections: dict[str, list[str]] = {}
        self._section: str | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append((a.get("src", ""), a.get("alt")))
        elif tag == "a" and "href" in a:
            self.links.append(a["href"])
        elif tag == "script":
            self.scripts += 1
        elif tag == "section":
            self._section = a.get("id")
            self.sections[self._section] = []

    def handle_endtag(self, tag):
        if tag == "section":
            self._section = None

    def handle_data(self, data):
        if self._section is not None:
            self.sections[self._section].append(data)


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "page"
    page = run_demo(out, quiet=True, size=SMALL, frames=8)
    assert page == out / "index.html"
    return out


def _parse(page: Path) -> _Links:
    p = _Links()
    p.feed(page.read_text(encoding="utf-8"))
    return p


def test_page_and_every_referenced_file(demo_dir):
    page = demo_dir / "index.html"
    assert page.is_file()
    links = _parse(page)
    assert links.scripts == 0  # a static page
    assert len(links.images) >= 8
    for src, alt in links.images:
        assert alt and alt.strip(), f"<img src={src!r}> has no alt text"
    files = {src for src, _ in links.images} | {h for h in links.links if not h.startswith("#")}
    gifs = 0
    for rel in files:
        assert not re.match(r"^[a-z]+:|^/", rel), f"not a relative link: {rel}"
        path = demo_dir / rel
        assert path.is_file(), f"missing {rel}"
        with Image.open(path) as im:
            im.verify()  # a valid image file
        with Image.open(path) as im:
            assert im.width > 0 and im.height > 0
            if im.format == "GIF":
                gifs += 1
                assert getattr(im, "n_frames", 1) > 1, "the animation has a single frame"
    assert gifs >= 1
    # nothing left over from the build
    assert not [p.name for p in demo_dir.parent.iterdir() if p.name.startswith(".")]
    assert sorted(p.name for p in demo_dir.iterdir()) == [ASSETS, "index.html"]


def test_page_sections_say_what_was_recovered(demo_dir):
    links = _parse(demo_dir / "index.html")
    assert list(links.sections) == ["scene", "animation", "traces", "table", "landscape",
                                    "identifiability", "phong", "ads"]
    text = {k: " ".join(" ".join(v).split()) for k, v in links.sections.items()}
    assert "Recovered: ka.r, ka.g, ka.b, kd.r, kd.g, kd.b, ks.r, ks.g, ks.b, shininess" \
        in text["table"]
    lesson = text["identifiability"]
    m = re.search(r"the fitter flags (.*?) as not identifiable", lesson)
    assert m and "shininess" in m.group(1), lesson
    m = re.search(r"Recovered here: ((?:[a-z]+\.[a-z]+(?:, )?)+)", lesson)
    assert m and "kd.r" in m.group(1) and "shininess" not in m.group(1), lesson
    # the ADS sum is checked against the render, and the number is on the page
    m = re.search(r"difference of the sum from the render is ([0-9.e+-]+)", text["ads"])
    assert m and float(m.group(1)) < 1e-4, text["ads"]
    assert "4α" in text["phong"]


def _chromium() -> str | None:
    if os.path.exists("/usr/bin/chromium"):
        return "/usr/bin/chromium"
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


_PROBE = ("<script>window.addEventListener('load',function(){var b=0,im=document.images;"
          "for(var i=0;i<im.length;i++){if(!im[i].complete||im[i].naturalWidth===0)b++;}"
          "document.title='broken:'+b+'/'+im.length;});</script>")


@pytest.mark.skipif(_chromium() is None, reason="no Chromium/Chrome installed")
def test_page_in_headless_chromium(demo_dir, tmp_path):
    """Load the page from file:// and count images that failed to load (naturalWidth 0)."""
    page = (demo_dir / "index.html").read_text(encoding="utf-8")
    probe = demo_dir / "probe.html"  # a copy with a tiny script, beside the page
    probe.write_text(page.replace("</body>", _PROBE + "</body>"), encoding="utf-8")
    try:
        cmd = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu",
               "--disable-background-networking", "--disable-component-update",
               "--disable-sync", "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
               "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000",
               "--dump-dom", probe.resolve().as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    finally:
        probe.unlink()
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = re.search(r"<title>broken:(\d+)/(\d+)</title>", proc.stdout)
    assert m, proc.stdout[:500]
    broken, total = int(m.group(1)), int(m.group(2))
    assert total >= 8 and broken == 0, f"{broken} of {total} images failed to load"
    assert "ERR_FILE_NOT_FOUND" not in proc.stderr


# --------------------------------------------------------------------------- bad input


def test_unknown_material_writes_nothing(tmp_path):
    out = tmp_path / "demo"
    with pytest.raises(InputError, match="unknown material"):
        run_demo(out, material="unobtainium", quiet=True, size=SMALL)
    assert list(tmp_path.iterdir()) == []


def test_cli_bad_input_exits_2(tmp_path, capsys):
    from phongfit.cli import main

    out = tmp_path / "demo"
    for args in (["--material", "unobtainium"], ["--geometry", "cube"]):
        assert main(["demo", "-o", str(out), *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("phongfit: error: "), err
    assert list(tmp_path.iterdir()) == []


def test_unwritable_folder(tmp_path, capsys):
    from phongfit.cli import main

    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(InputError):
        run_demo(blocker / "demo", quiet=True, size=SMALL)
    assert main(["demo", "-o", str(blocker / "demo"), "--quiet"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    with pytest.raises(InputError, match="not a folder"):
        run_demo(blocker, quiet=True, size=SMALL)
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        try:
            with pytest.raises(InputError, match="cannot write"):
                run_demo(locked / "demo", quiet=True, size=SMALL)
        finally:
            locked.chmod(0o700)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"] + (
        ["locked"] if os.geteuid() != 0 else [])


def test_publish_replaces_page_and_assets_only(tmp_path):
    """An existing folder gets the new index.html and assets/; other files stay."""
    out = tmp_path / "demo"
    (out / ASSETS).mkdir(parents=True)
    (out / ASSETS / "old.png").write_bytes(b"old")
    (out / "index.html").write_text("old page")
    (out / "notes.txt").write_text("mine")
    staging = tmp_path / ".demo.tmp123"
    (staging / ASSETS).mkdir(parents=True)
    (staging / ASSETS / "new.png").write_bytes(b"new")
    (staging / "index.html").write_text("new page")
    _publish(staging, out)
    assert (out / "index.html").read_text() == "new page"
    assert sorted(p.name for p in (out / ASSETS).iterdir()) == ["new.png"]
    assert (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == [ASSETS, "index.html", "notes.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]
    # a new folder is one rename
    staging2 = tmp_path / ".fresh.tmp1"
    (staging2 / ASSETS).mkdir(parents=True)
    (staging2 / "index.html").write_text("fresh")
    _publish(staging2, tmp_path / "fresh")
    assert (tmp_path / "fresh" / "index.html").read_text() == "fresh"
    assert not staging2.exists()
