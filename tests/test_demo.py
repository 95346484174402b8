"""``phongfit demo``: the page, its images, a headless-browser check and bad input."""

from __future__ import annotations

import json
import os
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from phongfit.demo import run_demo
from phongfit.demo.output import publish
from phongfit.demo.settings import ASSETS
from phongfit.errors import InputError

SMALL = 48  # render height of the test runs (the default is 160)


class _Links(HTMLParser):
    """Every <img> (src, alt) and <a href>, every <script>, and the text of each section."""

    def __init__(self):
        super().__init__()
        self.images: list[tuple[str, str | None]] = []
        self.links: list[str] = []
        self.scripts = 0
        self.script_srcs: list[str] = []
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
            self.script_srcs.append(a.get("src", ""))
        elif tag == "section":
            self._section = a.get("id")
            self.sections[self._section] = []

    def handle_endtag(self, tag):
        if tag == "section":
            self._section = None

    def handle_data(self, data):
        if self._section is not None:
            self.sections[self._section].append(data)


PROGRESS: list[tuple[int, int | None]] = []  # (done, total) at every draw of the demo's bar


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory) -> Path:
    """One demo build shared by the module (the progress bar's draws recorded)."""
    import phongfit.io.files as pio_files
    import phongfit.progress as progress

    class Recording(progress.Progress):
        def _draw(self, note: str = "") -> None:
            PROGRESS.append((self.done, self.total))

    out = tmp_path_factory.mktemp("demo") / "page"
    old = os.umask(0o027)
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(progress, "Progress", Recording)
            # io caches the umask: read this one, then restore
            mp.setattr(pio_files, "_umask", None)
            page = run_demo(out, quiet=True, size=SMALL, frames=8)
    finally:
        os.umask(old)
    assert page == out / "index.html"
    return out


def test_folder_mode_follows_the_umask(demo_dir):
    """Built under umask 027: the folder is 0750 (mkdtemp alone gives 0700)."""
    assert demo_dir.stat().st_mode & 0o777 == 0o750


def test_progress_total_is_fixed_and_reached(demo_dir):
    """(``demo_dir``: the draws are recorded while the module's demo is built, also where
    xdist runs this test in another worker than the rest of the module.)"""
    assert PROGRESS, "the demo drew no progress"
    totals = {t for _, t in PROGRESS}
    assert len(totals) == 1
    assert PROGRESS[-1][0] == PROGRESS[-1][1]


def test_progress_line_never_says_nan(monkeypatch):
    import io

    from phongfit.progress import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    err = Tty()
    monkeypatch.setattr("sys.stderr", err)
    with Progress("x", total=3) as p:
        p.advance()
    text = err.getvalue()
    assert "nan" not in text and "eta --" in text and "1/3" in text


def test_within_wording_never_contradicts_itself():
    from phongfit.demo.compute import FitRun
    from phongfit.demo.sections import iterations_to_within
    from phongfit.demo.settings import FREE

    truth = np.zeros(16)
    from phongfit._fit.params import NAMES

    idx = [NAMES.index(n) for n in FREE]
    truth[idx] = 0.5
    last = truth.copy()
    last[idx[2]] = 0.5 * 1.0104  # ka.b 1.04 % off: above 1 %, rounds to "1.0 %"
    run = FitRun(xs=[truth * 2, truth, last], losses=[1, 0, 0], result=None)
    text = iterations_to_within(run, truth, 0.01)
    assert "1.04 %" in text and "all parameters but ka.b" in text, text
    assert "within 1% of their true values" in text


def _parse(page: Path) -> _Links:
    p = _Links()
    p.feed(page.read_text(encoding="utf-8"))
    return p


def test_page_and_every_referenced_file(demo_dir):
    page = demo_dir / "index.html"
    assert page.is_file()
    links = _parse(page)
    assert links.scripts == 3  # data, renderer, page logic (all local)
    assert len(links.images) >= 8
    for src, alt in links.images:
        assert alt and alt.strip(), f"<img src={src!r}> has no alt text"
    files = {src for src, _ in links.images} | {h for h in links.links if not h.startswith("#")
                                                 and h.endswith((".png", ".gif"))}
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
    # the scripts are local files, and nothing on the page or in them loads from a network
    for src in links.script_srcs:
        assert src.startswith(f"{ASSETS}/") and (demo_dir / src).is_file(), src
    for f in [page, *(demo_dir / ASSETS).glob("*.js")]:
        assert not re.search(r"https?://|//cdn|@import|fonts\.", f.read_text()), f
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
    # the animation is the fit's own iterations (fit.json's history), from a start that
    # does not saturate
    fit_json = json.loads((demo_dir / ASSETS / "fit.json").read_text())
    rows = fit_json["history"]["iterations"]
    anim = text["animation"]
    assert f"converged after {fit_json['iterations']} iterations" in anim, anim
    m = re.search(r"brightest pixel is ([0-9.]+)", anim)
    assert m and float(m.group(1)) < 1.0
    assert rows[0]["kind"] == "start" and rows[-1]["kind"] == "polish"
    with Image.open(demo_dir / ASSETS / "fit.gif") as im:
        assert im.n_frames == min(len(rows), 8)


def _chromium() -> str | None:
    if os.path.exists("/usr/bin/chromium"):
        return "/usr/bin/chromium"
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def _need_browser(why: str):
    """Skip, or under CI=true fail: CI installs Chromium (.ci/run), so a missing one there
    is a broken setup, not a reason to skip."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI=true but {why}")
    pytest.skip(why)


def test_missing_browser_fails_under_ci_and_skips_elsewhere(monkeypatch):
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI=true"):
        _need_browser("no Chromium")
    monkeypatch.setenv("CI", "false")
    with pytest.raises(pytest.skip.Exception):
        _need_browser("no Chromium")


@pytest.fixture(scope="module")
def browser():
    """Headless system Chromium driven by Playwright (no browser download)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _need_browser("the playwright package is not installed")
    exe = _chromium()
    if exe is None:
        _need_browser("no Chromium installed (apt-get install chromium)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=["--no-sandbox", "--disable-gpu"])
        yield b
        b.close()


class _Page:
    """A page with its console errors and uncaught exceptions collected."""

    def __init__(self, browser, url: str, width: int = 1280, js: bool = True):
        self.context = browser.new_context(viewport={"width": width, "height": 900},
                                           java_script_enabled=js)
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error"
                     else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("requestfailed", lambda r: self.errors.append(f"failed: {r.url}"))
        self.page.goto(url)
        if js:
            self.page.wait_for_function("window.phongfit && window.phongfit.ready",
                                        timeout=30000)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.context.close()

    def eval(self, js: str, arg=None):
        return self.page.evaluate(js, arg)

    def canvas(self, cid: str = "live") -> np.ndarray:
        """The canvas's RGBA pixels (H, W, 4) uint8."""
        w, h, data = self.eval("""(id) => { const c = document.getElementById(id);
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            return [c.width, c.height, Array.from(d)]; }""", cid)
        return np.asarray(data, np.uint8).reshape(h, w, 4)

    def set_fragment(self, fragment: str) -> None:
        self.eval("(f) => { location.hash = f; }", fragment)
        self.page.wait_for_function("(f) => window.phongfit.applied === f", arg=fragment,
                                    timeout=10000)

    def slide(self, cid: str, value) -> None:
        self.eval("""([id, v]) => { const s = document.getElementById(id); s.value = v;
            s.dispatchEvent(new Event('input')); }""", [cid, value])


def _url(demo_dir: Path, fragment: str = "") -> str:
    return (demo_dir / "index.html").resolve().as_uri() + fragment


def test_page_in_browser_no_errors_every_image_loads(browser, demo_dir):
    with _Page(browser, _url(demo_dir)) as p:
        broken = p.eval("""Array.from(document.images).filter(
            im => !im.complete || im.naturalWidth === 0).map(im => im.src)""")
        total = p.eval("document.images.length")
        assert total >= 8 and broken == []
        assert p.eval("document.querySelectorAll('.interactive[hidden]').length") == 0
        live = p.eval("[document.getElementById('live').width, "
                      "document.getElementById('live').height]")
        scene = json.loads((demo_dir / ASSETS / "scene.json").read_text())
        assert live == [scene["image"]["width"], scene["image"]["height"]]
        fps = p.eval("window.phongfit.benchmark(20)")
        assert fps["frames"] == 20 and fps["median_ms"] >= 0
        assert p.errors == []


def test_page_without_javascript_shows_every_static_image(browser, demo_dir):
    with _Page(browser, _url(demo_dir), js=False) as p:
        p.page.wait_for_load_state("load")
        broken = p.eval("Array.from(document.images).filter(im => im.naturalWidth === 0).length")
        assert broken == 0 and p.eval("document.images.length") >= 8
        # the interactive parts stay hidden
        assert p.eval("Array.from(document.querySelectorAll('.interactive'))"
                      ".every(e => e.hidden)")


def test_slider_input_changes_the_canvas(browser, demo_dir):
    with _Page(browser, _url(demo_dir)) as p:
        before = p.canvas()
        p.slide("n-slider", 900)
        after_n = p.canvas()
        assert np.any(before != after_n)
        p.eval("""() => { const s = document.querySelector('input[data-param="kd.r"]');
            s.value = 0.9; s.dispatchEvent(new Event('input')); }""")
        after_kd = p.canvas()
        assert np.any(after_kd != after_n)
        # a colour picked for ks: its sRGB code, decoded, sets the three channels
        p.eval("""() => { const s = document.getElementById('pick-ks'); s.value = '#ff8000';
            s.dispatchEvent(new Event('input')); }""")
        ks = p.eval("window.phongfit.state.m.specular")
        from phongfit.io import srgb_decode

        np.testing.assert_allclose(ks[:3], srgb_decode(np.array([255, 128, 0]) / 255),
                                   rtol=1e-9)
        assert np.any(p.canvas() != after_kd)
        assert p.errors == []


# materials the parity test draws (colours and shininess as in the fragment contract)
PARITY = [
    ((0.1745, 0.01175, 0.01175), (0.61424, 0.04136, 0.04136), (0.727811, 0.626959, 0.626959),
     76.8),  # ruby
    ((0.02, 0.3, 0.05), (0.1, 0.55, 0.2), (0.9, 0.9, 0.4), 3.7),
    ((0.3, 0.3, 0.3), (0.05, 0.05, 0.08), (1.0, 1.0, 1.0), 420.0),
    ((0.0, 0.0, 0.0), (0.8, 0.6, 0.2), (0.0, 0.0, 0.0), 1.0),
]


def _fragment(ka, kd, ks, n, model) -> str:
    c = lambda v: ",".join(f"{x:g}" for x in v)  # noqa: E731
    return f"#ka={c(ka)}&kd={c(kd)}&ks={c(ks)}&n={n:g}&model={model}"


def _phongfit_render(demo_dir: Path, tmp_path: Path, ka, kd, ks, n, model) -> np.ndarray:
    """``phongfit render assets/scene.json -o x.png`` with the material and model set."""
    from phongfit.cli import main

    scene = json.loads((demo_dir / ASSETS / "scene.json").read_text())
    scene["material"] = {"ambient": list(ka), "diffuse": list(kd), "specular": list(ks),
                         "shininess": n}
    scene["model"] = model
    path = tmp_path / f"scene-{model}.json"
    path.write_text(json.dumps(scene))
    png = tmp_path / "x.png"
    assert main(["render", str(path), "-o", str(png), "--quiet"]) == 0
    with Image.open(png) as im:
        return np.asarray(im.convert("RGBA"))


@pytest.mark.parametrize("model", ["blinn-phong", "phong"])
def test_live_canvas_matches_phongfit_render(browser, demo_dir, tmp_path, model):
    """Through the fragment contract: ≤ 1 code value on ≥ 99 % of the covered pixels."""
    with _Page(browser, _url(demo_dir)) as p:
        for ka, kd, ks, n in PARITY:
            p.set_fragment(_fragment(ka, kd, ks, n, model))
            live = p.canvas().astype(int)
            ref = _phongfit_render(demo_dir, tmp_path, ka, kd, ks, n, model).astype(int)
            covered = ref[..., 3] > 0
            assert covered.sum() > 100
            diff = np.abs(live[covered][:, :3] - ref[covered][:, :3]).max(axis=1)
            share = float(np.mean(diff <= 1))
            assert share >= 0.99, (model, n, share, int(diff.max()))
            assert np.all(live[covered][:, 3] == 255)
        assert p.errors == []


def test_fragment_reloads_set_the_material(browser, demo_dir):
    frag = _fragment((0.2, 0.1, 0.0), (0.3, 0.6, 0.9), (0.5, 0.5, 0.5), 12.5, "phong")
    with _Page(browser, _url(demo_dir, frag)) as p:
        assert p.eval("window.phongfit.applied") == frag
        st = p.eval("[window.phongfit.state.m, window.phongfit.state.model]")
        assert st[1] == "phong" and st[0]["shininess"] == 12.5
        assert st[0]["diffuse"][:3] == [0.3, 0.6, 0.9]
        assert p.eval("document.getElementById('model').value") == "phong"


def test_history_playback_ends_at_the_fitted_material(browser, demo_dir):
    fit_json = json.loads((demo_dir / ASSETS / "fit.json").read_text())
    rows = fit_json["history"]["iterations"]
    with _Page(browser, _url(demo_dir)) as p:
        p.eval("() => { window.PHONGFIT_DATA.playback_ms = 1; }")
        p.page.click("#watch")
        p.page.wait_for_function("window.phongfit.playback === 'done'", timeout=30000)
        m = p.eval("window.phongfit.state.m")
        mat = fit_json["material"]
        np.testing.assert_allclose(m["diffuse"], mat["diffuse"], rtol=1e-12)
        np.testing.assert_allclose(m["specular"], mat["specular"], rtol=1e-12)
        assert m["shininess"] == pytest.approx(mat["shininess"], rel=1e-12)
        status = p.eval("document.getElementById('playback-status').textContent")
        assert f"iteration {len(rows) - 1} of {len(rows) - 1}" in status
        assert p.eval("window.phongfit.frames") >= len(rows)
        assert p.errors == []


def test_identifiability_stderr_grows_and_matches_the_library(browser, demo_dir):
    with _Page(browser, _url(demo_dir)) as p:
        lib = p.eval("window.PHONGFIT_DATA.lesson.library_se_highlight")
        here = p.eval("window.phongfit.stderrN(0)")
        assert here == pytest.approx(lib, rel=1e-3)  # the page's JᵀJ against the library's
        hidden = p.eval("String(window.phongfit.stderrN(1))")
        assert hidden == "Infinity" or float(hidden) > 100 * lib


def test_phong_widget_uses_the_library_conversion(browser, demo_dir):
    from phongfit.convert import phong_to_blinn_exponent

    with _Page(browser, _url(demo_dir)) as p:
        table = p.eval("window.PHONGFIT_DATA.phong")
        k = len(table["alpha"]) // 2
        p.slide("alpha", k)
        shown = float(p.eval("document.getElementById('beta-conv').textContent"))
        expected = phong_to_blinn_exponent(table["alpha"][k], table["theta_d_deg"])
        assert shown == pytest.approx(expected, rel=1e-3)
        assert np.any(p.canvas("diff-conv") != p.canvas("diff-4a"))


@pytest.mark.parametrize("width", [390, 800])
def test_layout_fits_narrow_screens(browser, demo_dir, width):
    with _Page(browser, _url(demo_dir), width=width) as p:
        assert p.eval("document.documentElement.scrollWidth") <= width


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
    publish(staging, out)
    assert (out / "index.html").read_text() == "new page"
    assert sorted(p.name for p in (out / ASSETS).iterdir()) == ["new.png"]
    assert (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == [ASSETS, "index.html", "notes.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]
    # a new folder is one rename
    staging2 = tmp_path / ".fresh.tmp1"
    (staging2 / ASSETS).mkdir(parents=True)
    (staging2 / "index.html").write_text("fresh")
    publish(staging2, tmp_path / "fresh")
    assert (tmp_path / "fresh" / "index.html").read_text() == "fresh"
    assert not staging2.exists()


def test_schematic_draws_the_material_colour_and_the_spot_cone():
    """The diagram's object takes the material's colour (ruby is red, not gold), and the
    spotlight gets a cone (a translucent surface and its rim)."""
    from matplotlib.figure import Figure

    from phongfit.demo import demo_scene
    from phongfit.demo.figures import schematic

    for name, check in (("ruby", lambda r, g, b: r > 2 * g and r > 2 * b),
                        ("jade", lambda r, g, b: g > r and g > b)):
        fig = Figure()
        ax = fig.add_subplot(projection="3d")
        schematic(ax, demo_scene("sphere", name, 24))
        body = ax.collections[0]
        r, g, b = np.asarray(body.get_facecolor())[:, :3].mean(axis=0)
        assert check(r, g, b), (name, r, g, b)
        translucent = [c for c in ax.collections[1:] if np.allclose(c.get_alpha() or 1, 0.15)]
        assert len(translucent) == 1  # the default scene has one spotlight
