"""The demo's fixed choices: scene, noise, solver, start, the page's ranges and sizes."""

from __future__ import annotations

from pathlib import Path

DEFAULT_DIR = "phongfit-demo"
DEFAULT_MATERIAL = "gold"
GEOMETRIES = ("teapot", "sphere")
DEFAULT_SIZE = 160  # image height in pixels (width 4/3 of it, as the default scene)
NOISE_SIGMA = 0.005  # Gaussian noise added to the target (linear units)
SEED = 0
FIT_SOLVER = "lm"  # its iterations are recorded (fit(..., history=True))
LESSON_SOLVER = "lm"
MAX_FRAMES = 24  # animation frames at most (the fit's iterations, evenly thinned beyond)
FREE = ("ka.r", "ka.g", "ka.b", "kd.r", "kd.g", "kd.b", "ks.r", "ks.g", "ks.b", "shininess")
# The start: a dull grey plastic with a broad, dim highlight, far from gold (its
# brightest pixel stays below 1: nothing saturates; section 2 says the measured value).
START = {"ambient": [0.1, 0.1, 0.1, 1.0], "diffuse": [0.35, 0.35, 0.35, 1.0],
         "specular": [0.25, 0.25, 0.25, 1.0], "shininess": 4.0}
SHININESS_RANGE = (0.1, 10000.0)  # the page's log slider
PLAYBACK_MS = 700  # per iteration in the page's playback
WEB = Path(__file__).resolve().parents[1] / "web"  # shade.js, app.js
LANDSCAPE_GRID = 36  # points per axis of the loss landscape
ASSETS = "assets"
NARROW_PAGE_PX = 752  # the content width of an 800 px wide window (1.5em padding)
MIN_TEXT_PX = 11.0  # smallest text of a figure there
BACKGROUND = (0.13, 0.13, 0.14)  # display background of renders (sRGB)

# Section 6: on a smooth convex surface every directional or point light makes a
# highlight where N = H, so the "moved" light is a spotlight whose cone misses that
# point.  (position, aim) per geometry, cutoff 30° as the default scene's spot.
LESSON_SPOT = {
    "teapot": ((0.4, 1.39, 0.69), (1.0, 0.4, 1.0)),
    "sphere": ((0.41, 0.86, 2.31), (-1.5, 0.8, 1.0)),
}
REL_FLOOR = 0.01  # errors of parameters whose true value is (near) 0 are relative to this
