r"""``phongfit demo``: a self-contained teaching web page about ADS shading and fitting.

:func:`run_demo` renders a built-in scene (the default scene's gold Utah teapot, or a
sphere, under its global ambient, directional, spot and tube lights), fits the material
back from a noisy render and writes ``DIR/index.html`` with its images in ``DIR/assets/``
(PNG figures and the fit animation ``fit.gif``).  The page opens offline from ``file://``:
no external files, relative links only.  Without JavaScript it is a static report; with
it, ``assets/shade.js`` (a port of the lighting equation, checked against ``phongfit
render`` in ``tests/test_demo.py``) re-renders the embedded G-buffer
(``assets/data.js``) live, and ``assets/app.js`` drives the interactive parts.  Its
eight sections are listed in :mod:`.sections`.

Every number comes from the library: renders from :func:`phongfit.render.make_shader`,
the ADS terms from :func:`phongfit.shading.shading_terms` / :func:`~phongfit.shading.combine`,
the fit, standard errors and identifiability from :func:`phongfit.fit`.  The
animation and the page's playback show the Levenberg-Marquardt fit's own iterations,
recorded by ``fit(..., solver="lm", history=True)`` (:mod:`phongfit._fit.history`): one
frame per iteration the solver took, no restarts.  Section 6 runs the same solver to
convergence without a highlight.  The URL fragment
``index.html#ka=r,g,b&kd=r,g,b&ks=r,g,b&n=x&model=blinn-phong|phong`` sets the live
material; ``assets/scene.json`` is the scene the live view draws (its material aside).

The modules: :mod:`.settings` (the demo's fixed choices), :mod:`.compute` (every number,
through the library), :mod:`.figures` (matplotlib / Pillow pictures), :mod:`.sections`
(each section one small function returning a :class:`~.markup.Fragment`: HTML + the files
it wrote), :mod:`.markup` (HTML helpers and the page), :mod:`.live` (the scripts and their
data), :mod:`.output` (the page is built in a temporary folder beside ``DIR`` and moved
into place at the end by :func:`~.output.publish`, so a failure never leaves a
half-written page) and :mod:`.driver` (:func:`run_demo`).
"""

from .compute import demo_scene as demo_scene
from .driver import run_demo as run_demo
from .settings import DEFAULT_DIR as DEFAULT_DIR
from .settings import DEFAULT_MATERIAL as DEFAULT_MATERIAL
from .settings import GEOMETRIES as GEOMETRIES

__all__ = ["run_demo", "demo_scene", "DEFAULT_DIR", "DEFAULT_MATERIAL", "GEOMETRIES"]
