r"""The page's eight sections, one function each: the prose around the numbers of
:mod:`.compute` and the figures of :mod:`.figures`, returned as a :class:`~.markup.Fragment`
(HTML + the files it wrote); the live widgets' HTML (their data is :mod:`.live`'s).

1. the scene (a 3-D schematic with the lights) and the target image;
2. be the optimiser (the live view ``<canvas id="live">`` with sliders, loss and relative
   errors; the fit's recorded iterations played back) and the fit converging
   (animation: estimate, target, signed residual);
3. loss and every parameter against iteration, true values dashed;
4. table: true, recovered, standard error, relative error;
5. the loss landscape over (ks, shininess) with the optimiser's path;
6. identifiability: the lights moved so that no highlight is visible;
7. Phong against Blinn-Phong at α and 4α;
8. the ADS decomposition, with the measured error of ambient + diffuse + specular.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..metrics import relative_error
from .compute import (
    Demo,
    FitRun,
    ads_decomposition,
    correlation,
    free_names,
    index_of,
    ks_mean,
    landscape,
    landscape_ranges,
    phong_renders,
    relative_errors,
    rms_difference,
    shade_values,
    variation_along_n,
)
from .figures import (
    Assets,
    ads_figure,
    fit_animation,
    identifiability_figure,
    landscape_figure,
    phong_figure,
    scene_figures,
    traces_figure,
)
from .markup import Fragment, esc, fmt, img, para
from .settings import FREE, LANDSCAPE_GRID, NOISE_SIGMA, REL_FLOOR, SHININESS_RANGE

# --------------------------------------------------------------------------- section 1: scene


def section_scene(demo: Demo, assets: Assets) -> Fragment:
    scene = demo.scene
    schematic_png, target = scene_figures(demo, assets)
    m = demo.truth
    kinds = ", ".join(sorted({type(x).__name__.replace("Light", "").lower()
                              for x in scene.lights}))
    text = para(
        f"A lighting model needs the light sources, the material, the location of the viewer "
        f"and the surface orientation. Here a {esc(demo.material_name)} {demo.geometry} is lit "
        f"by the global ambient light and by {len(scene.lights)} light sources ({kinds}): "
        "arrows show where the directional light travels and the spotlight points (its cone "
        "drawn to the object's depth), the bar is the distributed (tube) light, the object is "
        "drawn in its diffuse + ambient colour, and the camera is a local viewer.",
        f"The target image is what the renderer computes with the true material "
        f"(shininess {float(m.shininess):g}, model {scene.model}), plus Gaussian noise of "
        f"σ = {NOISE_SIGMA:g} like a real photograph; the fit must recover the material from "
        "it alone.")
    body = (text + '<div class="row">'
            + img(schematic_png, "3-D schematic of the scene: the object at the origin, the "
                   "directional light as an arrow, the spotlight with its cone, the tube light "
                   "as a bar and the camera as a square") +
            img(target, f"target image: the {demo.material_name} {demo.geometry} rendered "
                 "with the true material plus noise", "render") + "</div>")
    return Fragment("scene", "1. The scene and the target", body, [schematic_png, target])


# --------------------------------------------------------------------------- section 2: animation


def _slider(param: str, label: str, value: float) -> str:
    key = param.replace(".", "-")
    return (f'<label>{esc(label)} <input type="range" min="0" max="1" step="0.001" '
            f'value="{value:.3f}" data-param="{param}" aria-label="{esc(param)}"> '
            f'<output id="v-{key}"></output></label>')


def _live_controls(demo: Demo) -> str:
    """The live view, its controls and the playback (hidden until app.js runs)."""
    w, h = demo.scene.image.width, demo.scene.image.height
    groups = []
    for g, title in (("ka", "ambient ka"), ("kd", "diffuse kd"), ("ks", "specular ks")):
        sliders = "".join(_slider(f"{g}.{c}", c.upper(), 0.0) for c in "rgb")
        groups.append(f'<fieldset><legend>{title} <input type="color" id="pick-{g}" '
                      f'aria-label="{g} as a colour"></legend>{sliders}</fieldset>')
    lo, hi = SHININESS_RANGE
    groups.append(
        '<fieldset><legend>shininess n (log scale)</legend><label>n <input type="range" '
        'id="n-slider" min="0" max="1000" step="1" aria-label="shininess"> <output '
        f'id="n-value"></output></label><span class="small">{lo:g} … {hi:g}</span></fieldset>')
    groups.append(
        '<fieldset><legend>model and light</legend><label>model <select id="model">'
        '<option value="blinn-phong">Blinn-Phong (N·H)^n</option><option value="phong">'
        'Phong (R·V)^n</option></select></label><div id="light-controls"><label>key light '
        'azimuth <input type="range" id="light-az" min="-180" max="180" step="1"></label>'
        '<label>elevation <input type="range" id="light-el" min="-89" max="89" step="1">'
        '</label> <output id="light-value"></output></div></fieldset>')
    rel = "".join(f'<span>{esc(n)} <b id="rel-{n.replace(".", "-")}">—</b></span>'
                  for n in FREE)
    return (
        '<div class="interactive" hidden>'
        "<h3>Be the optimiser</h3>"
        "<p>Move the sliders until your material (left) matches the target (right). Each "
        "colour box shows a coefficient as a colour (sRGB-encoded) and sets all three "
        "channels when you pick one. The loss is the mean squared difference of the linear "
        "RGB over the object, as the fitter sees it; below it, how far each parameter is "
        "from the truth.</p>"
        '<div class="row"><figure><canvas id="live" width="' + str(w) + '" height="'
        + str(h) + '" class="render"></canvas><figcaption>live: your material</figcaption>'
        '</figure><figure><img src="assets/target.png" class="render" alt="the target '
        'image again, beside the live view"><figcaption>target</figcaption></figure></div>'
        '<div class="controls">' + "".join(groups) + "</div>"
        '<p>loss (MSE): <b id="loss">—</b> (the noise alone gives σ² = '
        f'{NOISE_SIGMA ** 2:.1e})</p>'
        f'<p class="relerr">relative error: {rel}</p>'
        '<p><button id="watch" type="button">watch phongfit fit it</button> '
        '<button id="reset" type="button">back to the start</button> '
        '<span id="playback-status"></span></p>'
        '<canvas id="losscurve" width="480" height="200" class="plot"></canvas>'
        "</div>")


def section_animation(demo: Demo, assets: Assets) -> Fragment:
    run = demo.main
    gif, last, shown, recorded = fit_animation(demo, assets)
    result = run.result
    steps = int(result.iterations)
    conv = (f"The solver converged after {steps} iterations ({esc(result.solver)}: "
            f"{result.evaluations} evaluations)." if result.converged else
            f"The solver stopped after {steps} iterations without converging.")
    thinned = ("" if shown == recorded else
               f" The GIF shows {shown} of the {recorded} recorded iterations.")
    start_max = float(np.max(shade_values(demo.shader, run.xs[0])[:3]))
    text = para(
        "The fitter starts from a dull grey plastic with a broad, dim highlight (its brightest "
        f"pixel is {start_max:.2f} in linear units, nothing saturates) and changes the "
        "ambient, diffuse and specular coefficients and the shininess until the render matches "
        "the target.",
        "Each frame is one iteration the library's Levenberg-Marquardt solver took, recorded "
        "by <code>fit(..., history=True)</code>: the current estimate, the target, and the "
        "signed residual (red where the estimate is too bright, blue where it is too dark). "
        "Its first step only evaluates the start, and the last frame is the exact linear "
        "solve of the colours at the fitted shininess (the fit's answer).", conv + thinned)
    body = (_live_controls(demo) + "<h3>The fit converging</h3>" + text + '<div class="row">'
            + img(gif, "animation of the fit: estimate, target and "
                   "signed residual heat map, one frame per solver iteration", "anim") + "</div>"
            + f'<p class="small">The animation is also a file for slides: <a href="{gif}">'
            f'fit.gif</a> ({shown} frames); last frame: <a href="{last}">fit_final.png'
            "</a>.</p>")
    return Fragment("animation", "2. Be the optimiser; the fit converging", body, [gif, last])


# --------------------------------------------------------------------------- section 3: traces


def section_traces(demo: Demo, assets: Assets) -> Fragment:
    run = demo.main
    src = traces_figure(demo, assets)
    within = iterations_to_within(run, demo.x_true, 0.01)
    text = para(
        "The loss and every fitted parameter against the solver's iteration; dashed lines are "
        "the true values.",
        f"The loss falls to the noise floor σ² = {NOISE_SIGMA ** 2:.1e}: below it the "
        "remaining difference is the noise, which no material can explain.",
        within)
    body = text + img(src, "plots of the loss and of every parameter against iteration, with "
                       "the true values as dashed lines", "wide")
    return Fragment("traces", "3. Loss and parameters against iteration", body, [src])


def iterations_to_within(run: FitRun, x_true, tol: float) -> str:
    """When every parameter came within ``tol`` of the truth, or which did not (their
    final errors with enough digits that "above 1 %" never reads "1.0 %")."""
    rel = relative_errors(run.xs, x_true)
    ok = _from_here_on(np.all(rel <= tol, axis=1))
    if ok.any():
        k = int(np.argmax(ok))
        return (f"Every parameter is within {tol:.0%} of its true value from iteration {k} "
                "on.")
    off = [i for i, r in enumerate(rel[-1]) if r > tol]
    rest = _from_here_on(np.all(np.delete(rel, off, axis=1) <= tol, axis=1))
    k = int(np.argmax(rest)) if rest.any() else None
    worst = ", ".join(f"{FREE[i]} ends {_pct(rel[-1, i], tol)} off" for i in off)
    head = (f"From iteration {k} on, all parameters but {', '.join(FREE[i] for i in off)} are "
            f"within {tol:.0%} of their true values; " if k is not None else "")
    return (head + worst + ": the noise moves a small coefficient by about its standard "
            "error (section 4).")


def _from_here_on(ok: np.ndarray) -> np.ndarray:
    """ok[k] and every later ok: the iterations from which a condition holds to the end."""
    return np.logical_and.accumulate(ok[::-1])[::-1]


def _pct(r: float, tol: float) -> str:
    """A percentage with as many digits as it takes to differ visibly from ``tol``."""
    for digits in (1, 2, 3, 4):
        text = f"{100 * r:.{digits}f}"
        if float(text) > 100 * tol:
            return text + " %"
    return f"{100 * r:.4g} %"


# --------------------------------------------------------------------------- section 4: table


def _table(result, x_true, names) -> str:
    rows = []
    for name in names:
        j = index_of(name)
        true, rec = float(x_true[j]), float(result.x[j])
        se = float(result.stderr[j])
        fitted = bool(result.free[j])
        rel = float(relative_error(rec, true, floor=REL_FLOOR)) if fitted else float("nan")
        ident = "yes" if result.identifiable[j] else "<b>no</b>"
        shown = f"{rec:.5g}" if fitted else f"held at {rec:.5g} (start)"
        rows.append(f"<tr><td>{esc(name)}</td><td>{true:.5g}</td><td>{shown}</td>"
                    f"<td>{'±' + fmt(se, 2) if math.isfinite(se) else 'none'}</td>"
                    f"<td>{fmt(rel * 100, 2) + ' %' if math.isfinite(rel) else '—'}</td>"
                    f"<td>{ident}</td></tr>")
    return ("<table><thead><tr><th>parameter</th><th>true</th><th>recovered</th>"
            "<th>standard error</th><th>relative error*</th><th>identifiable</th></tr></thead>"
            "<tbody>" + "".join(rows) + "</tbody></table>"
            f'<p class="small">* |recovered − true| / max(|true|, {REL_FLOOR:g}); the floor '
            "keeps coefficients that are truly 0 from dividing by zero.</p>")


def section_table(demo: Demo, assets: Assets) -> Fragment:
    result = demo.main.result
    held = [f"{esc(k)}" for k in result.reasons]
    recovered = ", ".join(free_names(result))
    text = para(
        f"The material recovered from the target with its standard errors, from the fitter's "
        f"Gauss-Newton covariance (noise σ = {NOISE_SIGMA:g} given), and the relative error "
        "of each parameter.",
        f"Recovered: {esc(recovered)}.",
        "The other entries of the material are held at their start value, each with the "
        f"fitter's reason: {', '.join(held)} (e.g. {esc(next(iter(result.reasons.values()), ''))}"
        ").")
    return Fragment("table", "4. True and recovered material",
                    text + _table(result, demo.x_true, FREE), [])


# --------------------------------------------------------------------------- section 5: landscape


def section_landscape(demo: Demo, assets: Assets) -> Fragment:
    run = demo.main
    ks_range, n_range = landscape_ranges(demo.x_true, run.xs)
    s, t, loss, _ = landscape(demo.shader, demo.scene, demo.y, demo.x_true, ks_range, n_range,
                               LANDSCAPE_GRID)
    ks_ref = ks_mean(demo.x_true)
    src, levels = landscape_figure(demo, assets, s, t, loss)
    demo.notes["landscape_levels"] = levels
    demo.notes["landscape_ranges"] = ((s[0], s[-1]), (t[0], t[-1]))
    corr = correlation(run.result, "ks.r", "shininess")
    i, j = np.unravel_index(np.argmin(loss), loss.shape)
    n_true = float(demo.x_true[index_of("shininess")])
    demo.notes["variation_along_n"] = variation_along_n(s, t, loss, 1.0, n_true / 2, 4 * n_true)
    text = para(
        "The loss as a function of the specular coefficient ks and the shininess n, with the "
        f"other parameters at their true values, evaluated on a {LANDSCAPE_GRID}×"
        f"{LANDSCAPE_GRID} grid with the library's shader (vmapped); white: the optimiser's "
        "path (through all ten parameters, projected).",
        "ks sets how bright the highlight is and n how fast it falls off as the angle between "
        "the halfway vector and the normal grows, and both are read from the same highlight "
        "pixels, so they trade against each other along the valley"
        + (f" (the fitter's correlation of ks.r and n: {corr:+.2f})." if corr is not None
           else "."),
        f"The grid's lowest point is at ks ≈ {s[j] * ks_ref:.3g}, n ≈ {math.exp(t[i]):.3g}; "
        f"the truth is ks = {ks_ref:.3g}, n = {float(demo.x_true[index_of('shininess')]):g}.")
    body = text + img(src, "contour map of the loss over ks and shininess with the optimiser's "
                       "path drawn on it, from the start to the minimum near the true value",
                       "wide")
    return Fragment("landscape", "5. The loss landscape", body, [src])


# --------------------------------------------------------------------------- section 6: lesson


def section_identifiability(demo: Demo, assets: Assets) -> Fragment:
    L = demo.lesson
    run, result = L["run"], L["run"].result
    ident = result.identifiable
    not_ident = [n for n in FREE if not ident[index_of(n)]]
    recovered = [n for n in FREE if ident[index_of(n)]]
    j = index_of("shininess")
    n_true = float(demo.x_true[j])
    ks_range, n_range = demo.notes.get("landscape_ranges") or landscape_ranges(demo.x_true, run.xs)
    n_range = (n_range[0], max(n_range[1], math.log(20 * n_true)))
    s, t, loss, _ = landscape(L["shader"], L["scene"], L["y"], demo.x_true, ks_range, n_range,
                               LANDSCAPE_GRID)
    src = identifiability_figure(demo, assets, s, t, loss, demo.notes.get("landscape_levels"))
    forced = float(L["forced_se"][j])
    main_se = float(demo.main.result.stderr[j])
    reasons = {n: result.reasons[n] for n in not_ident if n in result.reasons}
    lo, hi = n_true / 2, 4 * n_true
    here = variation_along_n(s, t, loss, 1.0, lo, hi)
    before = demo.notes.get("variation_along_n")
    flags = (f"the fitter flags <b>{esc(', '.join(not_ident))}</b> as <b>not identifiable</b>: "
             "held at the start value, with no standard error"
             if not_ident else "the fitter still reports every parameter as identifiable")
    why = ""
    if "shininess" in reasons:
        why = f" (its reason for the shininess: “{esc(reasons['shininess'])}”)"
    elif reasons:
        name, r = next(iter(reasons.items()))
        why = f" (its reason for {esc(name)}: “{esc(r)}”)"
    hidden = L["max_spec"] < 0.1 * NOISE_SIGMA
    seen = (f"The brightest specular contribution anywhere in this target is {L['max_spec']:.1e} "
            f"(the noise is σ = {NOISE_SIGMA:g}; the spot lights {L['lit']:.0%} of the object)")
    flat = (f"between n = {lo:g} and {hi:g} the loss changes by {here:.1e}"
            + (f", against {before:.1e} in section 5 with the highlight" if before is not None
               else ""))
    if hidden:
        evidence = (seen + ": nothing in the image says how sharp the highlight would be, and "
                    f"the loss is flat along n: {flat}.")
    else:
        evidence = (seen + f": with this material's shininess ({n_true:g}) the highlight is "
                    "so broad that some of it still reaches the lit part of the surface, so the "
                    f"loss is not flat: {flat}. The lesson needs a sharper highlight, e.g. "
                    "gold or chrome.")
    text = para(
        "On a smooth convex surface every directional or positional light makes a highlight "
        "somewhere (where N = H), so here the three lights are replaced by one spotlight, moved "
        "and aimed so that its cone lights only a part of the surface whose mirror direction "
        "points away from the eye; the global ambient light still shows the rest.",
        evidence,
        "The same fit (the same free parameters and noise, started from the material "
        "recovered in section 4, with the damped Levenberg-Marquardt solver) "
        + ("cannot recover the shininess: " if not_ident else "gives: ")
        + f"{flags}{why}."
        + ((f" Forced to fit n anyway, its Gauss-Newton standard error would be ±{forced:.2g}, "
            f"against ±{fmt(main_se, 2)} with the highlight." if "shininess" in not_ident else
            f" The standard error of n grows from ±{fmt(main_se, 2)} with the highlight to "
            f"±{fmt(float(result.stderr[j]), 2)}.") if math.isfinite(forced) else ""),
        f"Recovered here: {esc(', '.join(recovered)) or 'nothing'}.")
    table = _table(result, demo.x_true, FREE)
    w, h = demo.scene.image.width, demo.scene.image.height
    live = (
        '<div class="interactive" hidden><h3>Move the light off the highlight</h3>'
        "<p>The same spotlight and object, with the true material. At the slider's left end "
        "the spot is aimed at the point that mirrors it into the eye; moving right swings it "
        "towards this section's aim, where the lit part of the surface shows no highlight. "
        "The page computes the Gauss-Newton standard error of n from the information matrix "
        f"JᵀJ/σ² (σ = {NOISE_SIGMA:g}) of the ten free parameters over every visible sample, "
        "as the fitter does.</p>"
        '<p><label>spotlight aim <input type="range" id="spot-move" min="0" max="100" '
        'value="0" step="1"></label></p><div class="row"><figure><canvas id="lesson-live" '
        f'width="{w}" height="{h}" class="render"></canvas><figcaption>the true material '
        "under the moved spotlight</figcaption></figure><div><p>standard error of n here: "
        '<b id="se-now">—</b></p><p>with the highlight (slider at 0): <b id="se-highlight">'
        '—</b>, the library\'s <code>cramer_rao</code> there: <b id="se-library">'
        + fmt(demo.notes.get("library_se_highlight"), 4)
        + '</b></p><p>growth: <b id="se-ratio">—</b></p></div></div></div>')
    body = text + img(src, "left: the target lit by one spotlight with no visible highlight; "
                       "right: the loss over ks and shininess, flat along the shininess axis, "
                       "with the fit's start and end", "wide") + table + live
    return Fragment("identifiability", "6. Identifiability: no highlight, no shininess", body,
                    [src])


# --------------------------------------------------------------------------- section 7: Phong


def section_phong(demo: Demo, assets: Assets) -> Fragment:
    phong = phong_renders(demo)
    renders, alpha = phong["renders"], phong["alpha"]
    src = phong_figure(assets, phong)

    same = rms_difference(renders[("phong", "1")], renders[("blinn", "1")])
    matched = rms_difference(renders[("phong", "1")], renders[("blinn", "4")])
    text = para(
        "Phong's specular term uses the angle between the perfect reflector R and the viewer, "
        "(R·V)^α; Blinn-Phong uses the halfway vector H between L and V, (N·H)^β, which is "
        "cheaper because R is not needed.",
        "The angle between N and H is about half the angle between R and V, so with the same "
        "exponent the Blinn-Phong highlight is wider, and β ≈ 4α gives about the same size.",
        f"Measured here: the RMS difference between Phong at α = {alpha:g} and Blinn-Phong at "
        f"the same exponent is {same:.2e}; against Blinn-Phong at 4α = {4 * alpha:g} it is "
        f"{matched:.2e}.")
    theta = demo.notes.get("theta_d_deg", 0.0)
    w, h = demo.scene.image.width, demo.scene.image.height

    def canvas(cid: str, caption: str) -> str:
        return (f'<figure class="small-f"><canvas id="{cid}" width="{w}" height="{h}" '
                f'class="render"></canvas><figcaption>{caption}</figcaption></figure>')

    live = (
        '<div class="interactive" hidden><h3>Try an exponent</h3>'
        '<p><label>Phong exponent α <input type="range" id="alpha" min="0" max="'
        f'{len(demo.notes.get("phong_alpha", [0])) - 1}" step="1" value="'
        f'{demo.notes.get("phong_start", 0)}"></label> α = <b id="alpha-value"></b>; '
        f"converted (θd = {theta:.1f}°, <code>phong_to_blinn_exponent</code>) β = "
        '<b id="beta-conv"></b>; textbook 4α = <b id="beta-4a"></b>.</p><div class="row">'
        + canvas("phong-a", "Phong, α") + canvas("blinn-conv", "Blinn-Phong, converted β")
        + canvas("blinn-4a", "Blinn-Phong, 4α") + "</div><div class=\"row\">"
        + canvas("diff-conv", 'Phong − converted, RMS <b id="rms-conv"></b>')
        + canvas("diff-4a", 'Phong − 4α, RMS <b id="rms-4a"></b>')
        + '<p class="small">difference colour scale <span id="diff-scale"></span> (mean RGB; '
        "red: Phong brighter)</p></div></div>")
    body = text + img(src, "Phong and Blinn-Phong renders side by side at exponents α and 4α, "
                       "with their signed difference as a heat map", "wide") + live
    return Fragment("phong", "7. Phong against Blinn-Phong", body, [src])


# --------------------------------------------------------------------------- section 8: ADS


def section_ads(demo: Demo, assets: Assets) -> Fragment:
    ads = ads_decomposition(demo)
    src = ads_figure(demo, assets, ads)
    err, emits = ads["max_abs_error"], ads["emits"]
    text = para(
        "The ADS model adds three reflections per colour channel and per light: I = I_ambient "
        "+ I_diffuse + I_specular.",
        "Ambient is light ambient × material ambient, equal everywhere; diffuse follows "
        "Lambert's cosine law, max(N·L, 0); specular is the highlight, placed where light is "
        "reflected most directly towards the eye and sized by the shininess.",
        "The three images below come straight from the renderer's shading terms and add up to "
        "the render" + (" (with the emission, here in the ambient image)" if emits else "")
        + f": the largest absolute difference of the sum from the render is <b>{err:.2e}</b> "
        "(computed).")
    body = text + img(src, "the ambient, diffuse and specular images of the object and the "
                       "render they add up to", "wide")
    return Fragment("ads", "8. The ADS decomposition", body, [src])


SECTIONS: tuple[tuple[str, Callable[[Demo, Assets], Fragment]], ...] = (
    ("scene", section_scene),
    ("animation", section_animation),
    ("traces", section_traces),
    ("table", section_table),
    ("landscape", section_landscape),
    ("identifiability", section_identifiability),
    ("phong", section_phong),
    ("ads", section_ads),
)


__all__ = ["SECTIONS", "iterations_to_within", "section_scene", "section_animation",
           "section_traces", "section_table", "section_landscape", "section_identifiability",
           "section_phong", "section_ads"]
