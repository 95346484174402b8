"""The ``phongfit`` command (DESIGN.md, CLI contract).

Exit codes: 0 done (and converged); 3 finished without converging (results still
written; for ``fit-batch``: some item of the manifest failed or did not converge); 2
invalid input (one line on stderr, nothing written; also a full disk, "no space left");
1 unexpected failure; 130 interrupted.  Every option is validated before any output is
created or truncated; a closed stdout pipe (``| head``) ends the output quietly.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import NoReturn

from ._version import __version__
from .errors import InputError
from .progress import Progress, note

CONVERT_MODELS = ("phong", "blinn-phong", "normalised-blinn-phong", "beckmann", "ggx")
"""``convert``'s models (:data:`phongfit.lobes.CONVERT_MODELS`; spelled out here so that
building the parser imports no JAX; a test keeps the two equal)."""

EXIT_OK, EXIT_FAILURE, EXIT_INPUT, EXIT_NOT_CONVERGED = 0, 1, 2, 3


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line and exit 2 like every other bad input."""

    def error(self, message: str) -> None:  # noqa: D401
        where = self.prog.removeprefix("phongfit").strip()
        raise InputError(f"{where}: {message}" if where else message)


def _max_memory(text: str) -> int:
    """--max-memory: parsed and applied at once (before anything is allocated)."""
    from .limits import parse_bytes, set_budget

    try:
        value = parse_bytes(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    set_budget(value)
    return value


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress or status on stderr")
    p.add_argument("--max-memory", type=_max_memory, metavar="BYTES",
                   help="memory budget, e.g. 4G (default: half the available memory, or "
                   "PHONGFIT_MAX_MEMORY); larger requests are refused (exit 2)")


def _positive_size(value, flag: str, limit: int = 1 << 16) -> None:
    if value is not None and not 1 <= value <= limit:
        raise InputError(f"{flag}: must be between 1 and {limit}, got {value}")


# --------------------------------------------------------------------------- scene handling


def _scene_from_args(args) -> object:
    """The scene file given (or the built-in default), with CLI overrides applied."""
    from .scene import default_scene, load_scene, material_from_dict

    scene = default_scene() if args.scene is None else load_scene(args.scene)
    changes = {}
    if getattr(args, "material", None):
        mat, name = material_from_dict({"name": args.material})
        changes.update(material=mat, material_name=name)
    if getattr(args, "model", None):
        changes["model"] = args.model
    if getattr(args, "shading", None):
        from .scene import check_shading

        changes["shading"] = check_shading(args.shading, scene.geometry)
    width, height = getattr(args, "width", None), getattr(args, "height", None)
    _positive_size(width, "--width")
    _positive_size(height, "--height")
    if width is not None or height is not None:
        from dataclasses import replace

        im = scene.image
        w = width if width is not None else im.width
        h = height if height is not None else im.height
        changes["image"] = replace(im, width=w, height=h)
    return scene.replace(**changes) if changes else scene


def _check_output(path: str) -> Path:
    """Fail early (exit 2, nothing written) when the output's folder does not exist."""
    p = Path(path)
    if not p.parent.exists():
        raise InputError(f"{path}: output folder does not exist")
    return p


# --------------------------------------------------------------------------- commands


def cmd_render(args) -> int:
    from .io import write_image
    from .render import render
    from .scene import scene_to_dict

    out = _check_output(args.output)
    scene = _scene_from_args(args)
    with Progress("rendering", quiet=args.quiet):
        image = render(scene, dtype=args.dtype)
    metadata = {"phongfit_version": __version__, "scene": scene_to_dict(scene)}
    if scene.material_name:
        metadata["material_name"] = scene.material_name
    write_image(out, image, encoding=args.encoding, bits=args.bits, metadata=metadata)
    note(f"wrote {out} ({scene.image.width}x{scene.image.height}, {scene.model})", args.quiet)
    return EXIT_OK


def cmd_materials(args) -> int:
    _require_stdout()
    try:
        _print_materials(args)
    except BrokenPipeError:  # `phongfit materials | head -1`: the reader has gone
        _stdout_gone()
    return EXIT_OK


def _print_materials(args) -> None:
    from .material import material_table

    rows = material_table()
    if args.format == "json":
        print(json.dumps([e.to_dict() for e in rows], indent=2))
    elif args.format == "csv":
        import csv

        w = csv.writer(sys.stdout)
        w.writerow(["key", "ka_r", "ka_g", "ka_b", "ka_a", "kd_r", "kd_g", "kd_b", "kd_a",
                    "ks_r", "ks_g", "ks_b", "ks_a", "shininess", "source"])
        for e in rows:
            w.writerow([e.key, *e.ambient, *e.diffuse, *e.specular, e.shininess, e.source])
    else:
        def fmt(v):
            return " ".join(f"{x:.4g}" for x in v)

        print(f"{'name':<26} {'ambient RGBA':<28} {'diffuse RGBA':<28} {'specular RGBA':<28} "
              f"{'shininess':>9}")
        for e in rows:
            print(f"{e.key:<26} {fmt(e.ambient):<28} {fmt(e.diffuse):<28} "
                  f"{fmt(e.specular):<28} {e.shininess:9.4g}")
        print("\nPlain names are the Red Book's teapots.c set; 'stenseth/<name>' is Stenseth's "
              "list (translucent gems).\nSources: phongfit/data/materials.csv "
              "('phongfit materials --format csv' shows them).")
    sys.stdout.flush()


def cmd_schema(args) -> int:
    from .schema import scene_schema

    text = json.dumps(scene_schema(), indent=2, ensure_ascii=False) + "\n"
    if args.output is None:
        _print_stdout(text, end="")
    else:
        from .io import atomic_write_text

        atomic_write_text(_check_output(args.output), text)
    return EXIT_OK


def cmd_mesh(args) -> int:
    from .geometry.teapot import export_teapot

    if args.name not in ("teapot", "sphere"):
        raise InputError(f"mesh: unknown built-in mesh {args.name!r} (available: teapot, "
                         "sphere)")
    out = _check_output(args.output)
    import math

    from .limits import TRIANGLE_BYTES, check

    if args.name == "sphere":
        from .geometry.uvsphere import uv_sphere, write_obj

        if not (2 <= args.stacks <= 4096 and 3 <= args.slices <= 4096
                and math.isfinite(args.radius) and 0 < args.radius <= 1e12):
            raise InputError("mesh sphere: --stacks must be in [2, 4096], --slices in "
                             "[3, 4096] and --radius a finite number > 0")
        check(2 * args.stacks * args.slices * TRIANGLE_BYTES * 2,
              f"the UV sphere of {args.stacks} x {args.slices}")
        mesh = uv_sphere(args.stacks, args.slices, args.radius)
        write_obj(mesh, out)
        note(f"wrote {out} (UV sphere, {args.stacks} stacks x {args.slices} slices, "
             f"{mesh.num_faces} triangles)", args.quiet)
        return EXIT_OK
    if not 1 <= args.tessellation <= 4096 or not (math.isfinite(args.size)
                                                  and 0 < args.size <= 1e12):
        raise InputError("mesh: --tessellation must be in [1, 4096] and --size a finite "
                         "number > 0")
    check(32 * 2 * args.tessellation ** 2 * TRIANGLE_BYTES * 2,
          f"the teapot at --tessellation {args.tessellation}")
    export_teapot(out, size=args.size, tessellation=args.tessellation)
    note(f"wrote {out}", args.quiet)
    return EXIT_OK


def cmd_plate(args) -> int:
    from .io import write_image
    from .plate import render_plate

    out = _check_output(args.output)
    _positive_size(args.width, "--width")
    if not 1 <= args.tessellation <= 4096:
        raise InputError(f"--tessellation: must be between 1 and 4096, got {args.tessellation}")
    from .limits import TRIANGLE_BYTES, check

    w, h = args.width, round(1.2 * args.width)
    check(w * h * 4 * 8 * 3 + 24 * (w * h / 24 * 600 + 64 * args.tessellation ** 2
                                    * TRIANGLE_BYTES), f"plate 17 at --width {args.width}")
    with Progress("plate 17", total=24, quiet=args.quiet) as progress:
        image = render_plate(width=args.width, tessellation=args.tessellation,
                             on_teapot=lambda name: progress.advance(note=name))
    write_image(out, image, encoding=args.encoding, bits=args.bits)
    note(f"wrote {out}", args.quiet)
    return EXIT_OK


def _load_view(target: str, scene_path: str | None, sigma: float | None, encoding: str | None):
    """A fit view from an image and its scene (the file given, else the image's own record)."""
    from ._fit.manifest import load_view

    return load_view(target, scene_path, sigma=sigma, encoding=encoding)


def _with_shading(view, shading: str):
    """--shading: the view with its scene's shading frequency replaced."""
    import dataclasses

    from .scene import check_shading

    scene = view.scene.replace(shading=check_shading(shading, view.scene.geometry))
    return dataclasses.replace(view, scene=scene)


def _start_material(spec: str | None):
    """--start: a table name or an MTL file (None: the scene's material / the default)."""
    if spec is None:
        return None
    from .scene import material_from_dict

    if spec.lower().endswith(".mtl"):
        from .io import read_mtl

        d = read_mtl(spec)
        d.pop("name", None)
        return material_from_dict(d, path=f"--start {spec}")[0]
    return material_from_dict({"name": spec})[0]


_CLI_NAMES = {"max_steps": "--max-steps", "tol": "--tol", "noise_sigma": "--noise-sigma",
              "multistart": "--multistart", "free": "--free", "dtype": "--dtype",
              "model": "--model", "seed": "--seed"}


def _free_list(spec: str | None) -> list[str] | None:
    if spec is None:
        return None
    free = [x.strip() for x in spec.split(",") if x.strip()]
    if not free:
        raise InputError(f"--free: no parameter names in {spec!r}")
    return free


def _fit_settings(args, *, multistart: int = 0):
    """The fit's settings from the flags, every one checked before anything is read or
    written (exit 2, one line naming the flag); a preset beside a flag it sets is refused
    by the API's own check, worded for the CLI."""
    from ._fit.presets import check_preset_conflicts
    from ._fit.settings import FitSettings

    given = {"solver": args.solver, "dtype": args.dtype, "tol": args.tol,
             "max_steps": args.max_steps}
    preset = args.preset
    if preset is not None:
        check_preset_conflicts(preset, given, where=f"{args.command}: --preset",
                               spell=lambda k: "--" + k.replace("_", "-"))
    try:
        return FitSettings.make(free=_free_list(args.free), noise_sigma=args.noise_sigma,
                                multistart=multistart, model=args.model, preset=preset,
                                **given)
    except InputError as e:
        msg = str(e)
        key = msg.split(":", 1)[0]
        raise InputError(_CLI_NAMES[key] + msg[len(key):] if key in _CLI_NAMES
                         else msg) from None


def cmd_fit(args) -> int:
    from ._fit import fit
    from ._fit.identify import NOT_FREE_REASON
    from .io import atomic_write_texts, mtl_text

    out = _check_output(args.output)
    mtl = _check_output(args.mtl) if args.mtl else None
    if args.json:
        _require_stdout()
    if mtl is not None:
        mtl_text(mtl, {}, name=args.mtl_name)  # the name is checked before the fit
        if os.fspath(mtl) == os.fspath(out) and os.fspath(out) != "-":
            raise InputError(f"--mtl {mtl}: is also the -o output")
    settings = _fit_settings(args, multistart=args.multistart)
    start = _start_material(args.start)
    views = [_load_view(args.target, args.scene, args.noise_sigma, args.encoding)]
    for target, scene in args.view or []:
        views.append(_load_view(target, scene, args.noise_sigma, args.encoding))
    if args.shading:
        views = [_with_shading(v, args.shading) for v in views]
    _encoding_note(views, args)
    with Progress("fitting", quiet=args.quiet):
        result = fit(views, start=start, history=args.history, settings=settings)
    d = result.to_dict()
    text = json.dumps(d, indent=2, allow_nan=False) + "\n"
    outputs = [(out, text)]
    if mtl is not None:
        outputs.append((mtl, mtl_text(mtl, d["material"], name=args.mtl_name,
                                      model=d["model"])))
    atomic_write_texts(outputs)  # both validated and staged before either is replaced
    if args.json:
        _print_stdout(text, end="")
    if not args.quiet:
        m = d["material"]
        note(f"wrote {out}: shininess {m['shininess']:.6g}, converged {d['converged']}, "
             f"residual rms {d['residual_rms']:.3g}"
             + ("" if d["converged"] else f" ({d.get('convergence_reason')})"), args.quiet)
        held = [k for k, v in d.get("reasons", {}).items() if v]
        unknown = [k for k in held if not result.is_identifiable(k)]
        known = [k for k in held if result.is_identifiable(k)]
        if unknown:
            note(f"not identifiable (held fixed): {', '.join(unknown)}", args.quiet)
        # identified but not fitted: not among --free, or kd.a from an exact alpha
        start = [k for k in known if d["reasons"][k] == NOT_FREE_REASON.format(name=k)]
        if start:
            note(f"held at the start (not among the free parameters): {', '.join(start)}",
                 args.quiet)
        for k in known:
            if k not in start:
                note(f"held: {d['reasons'][k]}", args.quiet)
        _lossy_note(d, args.quiet)
        _censored_note(d, args.quiet)
        _adequacy_warning(d, views, args.quiet)
    return EXIT_OK if d["converged"] else EXIT_NOT_CONVERGED


def _lossy_note(d: dict, quiet: bool) -> None:
    """Say what the fit did about a lossy target (fit.json's ``lossy`` has the details)."""
    lossy = d.get("lossy")
    if quiet or not lossy:
        return
    if lossy.get("not_corrected"):
        note(f"warning: lossy target ({lossy['codec']}): the codec's bias was not removed "
             f"({lossy['not_corrected']}); the standard errors do not include it", False)
        return
    n0 = (lossy.get("uncorrected") or {}).get("shininess")
    n1 = d["material"]["shininess"]
    shift = f"; shininess {n0:.4g} -> {n1:.4g}" if isinstance(n0, (int, float)) else ""
    margin = int(lossy.get("white_margin") or 0)
    clipped = (f"; codes {255 - margin}-255 left out (a highlight clipped at white, "
               "which the codec spreads below it)" if margin > 0 else "")
    note(f"lossy target ({lossy['codec']}): removed the codec's bias by refitting "
         f"{lossy['replicates']} re-encoded replicates{shift}{clipped}; standard errors "
         "from their spread (fit.json: lossy)", False)


def _censored_note(d: dict, quiet: bool) -> None:
    """Say that clipped entries were fitted as censored (fit.json's ``censored``)."""
    c = d.get("censored")
    if quiet or not c:
        return
    if c.get("at") == "clipped-float":
        where = "at exactly 0 or 1 (the image was clipped)", "at or beyond the clip"
    else:
        where = "at code 0 or the top code", "beyond the darkest or brightest code's edge"
    note(f"{c['entries']} entries {where[0]} fitted as censored (the value is only known to "
         f"be {where[1]}; {c['steps']} Newton steps; fit.json: censored)", False)


def _encoding_note(views, args) -> None:
    """Say which encoding an 8/16-bit target without phongfit metadata was read with."""
    from .io import read_metadata

    if args.quiet or args.encoding is not None:
        return
    for v in views:
        if v.quantization_step is not None and read_metadata(v.label) is None:
            note(f"{v.label}: no phongfit metadata; decoded as {v.encoding} "
                 f"({'sRGB-encoded, as most saved images' if v.encoding == 'srgb' else 'linear'}"
                 "); raw framebuffer captures (glReadPixels) are linear: pass --encoding "
                 f"{'linear' if v.encoding == 'srgb' else 'srgb'} if that is wrong", False)


def _adequacy_warning(d: dict, views, quiet: bool) -> None:
    """One line when the residual is far above the noise the fit assumed."""
    if quiet or d.get("model_adequate") is not False:
        return
    causes = ["the shading mode (per-vertex or flat shading fitted per pixel?)",
              "the encoding (sRGB vs linear)", "a wrong scene (camera, lights, geometry)"]
    jpeg = any(str(v.label).lower().endswith((".jpg", ".jpeg")) for v in views)
    if (not jpeg and d.get("noise_sigma_source") == "estimated"
            and all(getattr(v, "quantization_step", None) is not None for v in views)):
        # an 8/16-bit image with noise beyond its codes (a photograph's, a renderer's) is
        # the common case: the fit estimated that noise and its standard errors use it
        note(f"warning: the residual is {d['residual_to_noise']:.3g}x the quantisation noise "
             "of the image's codes: either the image has noise beyond them (estimated from "
             f"the residual, noise_sigma {d['noise_sigma']:.3g}, and used for the standard "
             f"errors) or the model does not fit it; if the image should be noise-free, "
             f"check {'; '.join(causes)}", False)
        return
    if jpeg:
        causes.insert(0, "lossy compression (JPEG)")
    note(f"warning: the model does not explain the image: residual {d['residual_to_noise']:.3g}"
         f"x the assumed noise (chi-squared test); likely causes: {'; '.join(causes)}", False)


def _require_stdout() -> None:
    """Exit 2 before any work (or any file written) when standard output, which the
    command prints to, was closed at the start (``>&-``: Python's ``sys.stdout`` is None)."""
    if sys.stdout is None:
        raise InputError("cannot write to standard output: it is closed")


def _print_stdout(text: str, end: str = "\n") -> None:
    """Print to stdout; a closed pipe (``| head``) ends the output quietly, as Unix tools do."""
    _require_stdout()
    try:
        sys.stdout.write(text + end)
        sys.stdout.flush()
    except BrokenPipeError:
        _stdout_gone()


def _stdout_gone() -> None:
    """After a broken pipe: stdout to /dev/null (:func:`phongfit.io.files.
    discard_after_broken_pipe`), so the exit flush stays silent."""
    from .io.files import discard_after_broken_pipe

    discard_after_broken_pipe(sys.stdout)


def cmd_fit_batch(args) -> int:
    """Fit every item of a manifest; results appended to a JSONL file, resumable."""
    from ._fit.batch import BatchError, fit_batch
    from ._fit.manifest import ResultsFile, read_manifest

    # every option is checked before the results file is opened, created or truncated
    if args.chunk_size < 1 or args.chunk_size > 1_000_000:
        raise InputError(f"--chunk-size: must be between 1 and 1000000, got {args.chunk_size}")
    settings = _fit_settings(args)
    start = _start_material(args.start)
    items = read_manifest(args.manifest)
    out = Path(args.output)
    if args.output != "-" and out.exists():
        try:
            if os.path.samefile(out, args.manifest):
                raise InputError(f"-o {out}: is the manifest itself")
        except OSError:
            pass
    try:
        return _fit_batch_run(args, items, out, settings, start, BatchError, fit_batch,
                              ResultsFile)
    except KeyboardInterrupt:
        # Ctrl-C: what is appended is durable (fsync per chunk); leave at once with 130,
        # without the interpreter's teardown racing JAX's threads mid-computation, unless
        # this runs inside `phongfit server` (main(serve=False) there), which must live on
        if args.own_process:
            print("phongfit: interrupted", file=sys.stderr, flush=True)
            os._exit(130)
        raise


def _fit_batch_run(args, items, out, settings, start, BatchError, fit_batch,
                   ResultsFile) -> int:
    import time

    with ResultsFile(args.output, overwrite=args.overwrite) as results:
        done = results.done(retry_errors=args.retry_errors)
        todo = [it for it in items if it.id not in done]
        skipped = len(items) - len(todo)
        if skipped:
            note(f"{out}: {skipped} of {len(items)} items already done, skipped", args.quiet)
        counts = {"ok": 0, "error": 0, "not_converged": 0}
        t0 = time.perf_counter()
        with Progress("fit-batch", total=len(todo), quiet=args.quiet, unit="items") as bar:
            def record(index: int, result) -> None:
                item = todo[index]
                rec = {"id": item.id, "image": str(item.image)}
                if isinstance(result, BatchError):
                    rec.update(status="error", error=result.error)
                    counts["error"] += 1
                else:
                    rec.update(status="ok", result=result.to_dict(),
                               batch=result.extra.get("batch"))
                    counts["ok"] += 1
                    counts["not_converged"] += not result.converged
                results.append(rec)
                bar.advance(1)

            fit_batch(todo, start=start, settings=settings, chunk_size=args.chunk_size,
                      on_result=record, on_chunk=results.sync)
        elapsed = time.perf_counter() - t0
        # the exit status describes the whole file: every item fitted and converged?
        recs = [results.records.get(it.id, {}) for it in items]
        bad = sum(r.get("status") != "ok" or not r.get("result", {}).get("converged")
                  for r in recs)
    rate = len(todo) / elapsed if elapsed > 0 else float("nan")
    note(f"wrote {out}: {counts['ok']} fitted ({counts['not_converged']} not converged), "
         f"{counts['error']} failed, {skipped} skipped; {len(todo)} items in {elapsed:.1f} s "
         f"({rate:.1f} items/s)" + (f"; {bad} of {len(items)} items failed or did not "
                                    "converge" if bad else ""), args.quiet)
    return EXIT_OK if bad == 0 else EXIT_NOT_CONVERGED


def _convert_source(args, scene):
    """(material, source model or None, where that came from, strong?) of ``convert``'s input:
    an MTL's ``# phongfit model:`` line and a scene's ``model`` are declarations; a plain
    MTL's Ns (Wavefront: (N·H)^Ns) and a table material (OpenGL) are Blinn-Phong by
    convention."""
    from .io import read_mtl_model

    material = _start_material(args.material)
    if args.material is not None and args.material.lower().endswith(".mtl"):
        declared = read_mtl_model(args.material)
        if declared is not None:
            return material, declared, f"{args.material} (# phongfit model)", True
        if scene is None:
            return material, "blinn-phong", f"{args.material} (Wavefront MTL: (N·H)^Ns)", False
    if scene is not None:
        mat = material if material is not None else scene.material
        return mat, scene.model, f"{args.scene} (model)", True
    if material is not None:
        return material, "blinn-phong", "table material (OpenGL: (N·H)^n)", False
    return None, None, None, False


def cmd_convert(args) -> int:
    """Convert a material's lobe between Phong, Blinn-Phong, normalised Blinn-Phong,
    Beckmann and GGX (see ``phongfit convert --help``)."""
    import math

    import numpy as np

    from .convert import convert_parameter
    from .io import atomic_write_text, write_mtl
    from .lobes import LOBES
    from .scene import load_scene
    from .scene_convert import convert_in_scene

    _require_stdout()  # the result is printed (after -o is written)
    out = _check_output(args.output) if args.output else None
    if args.theta_d is not None and not (math.isfinite(args.theta_d)
                                         and 0.0 <= args.theta_d < 90.0):
        raise InputError(f"convert: --theta-d: expected 0 <= θd < 90 degrees, got {args.theta_d}")
    scene = load_scene(args.scene) if args.scene is not None else None
    material, declared, declared_by, strong = _convert_source(args, scene)
    from_model = args.from_model or declared
    if from_model is None:
        if args.shininess is None and args.roughness is None:
            raise InputError("convert: give a material (--material NAME or .mtl), --scene, "
                             "or --from with --shininess/--roughness")
        raise InputError("convert: --from is needed with a bare --shininess/--roughness")
    explicit_value = args.shininess is not None or args.roughness is not None
    if args.from_model and declared and strong and not explicit_value \
            and args.from_model != declared:
        raise InputError(f"convert: --from {args.from_model}, but {declared_by} says {declared}")
    to_model = args.to_model or ("phong" if from_model != "phong" else "blinn-phong")
    if to_model == from_model:
        raise InputError(f"convert: --from and --to name the same model ({to_model})")
    parameter = LOBES[from_model].parameter
    if parameter == "roughness":
        if args.shininess is not None or args.roughness is None:
            raise InputError(f"convert: --from {from_model} takes --roughness A (0 < A <= 1)")
        value = args.roughness
    else:
        if args.roughness is not None:
            raise InputError(f"convert: --from {from_model} takes --shininess, not --roughness")
        value = args.shininess if args.shininess is not None else (
            None if material is None else float(np.asarray(material.shininess)))
        if value is None:
            raise InputError("convert: no shininess: give --material, --scene or --shininess")
    if out is not None and material is None:
        raise InputError("convert: -o needs a material (--material or --scene)")
    if args.light is not None and scene is None:
        raise InputError("convert: --light needs --scene")
    if args.light is not None and not 0 <= args.light < len(scene.lights):
        raise InputError(f"convert: --light {args.light}: the scene has "
                         f"{len(scene.lights)} light(s)")
    try:
        convert_parameter(value, from_model, to_model, args.theta_d, method=args.method)
        report = convert_in_scene(scene, from_model, value, to_model, theta_d_deg=args.theta_d,
                                  light=args.light, method=args.method, material=material)
    except ValueError as e:
        raise InputError(f"convert: {e}") from None
    out_param = LOBES[to_model].parameter
    result = {"from": from_model, "from_source": declared_by if args.from_model is None
              else "--from", "to": to_model, "method": args.method,
              f"{parameter}_in": value, f"{out_param}_out": report["value"],
              "ks_scale": report["ks_scale"], **report}
    result.pop("value")
    if material is not None:
        d = material.to_dict()
        spec = list(d["specular"])
        spec[:3] = [x * report["ks_scale"] for x in spec[:3]]
        d["specular"] = spec
        d.pop("shininess")
        d[out_param] = report["value"]
        result["material"] = d
    if out is not None:
        d = dict(result["material"])
        if out.suffix.lower() == ".mtl":
            statements, comments = {}, []
            if out_param == "roughness":
                r = d.pop("roughness")
                statements["Pr"] = math.sqrt(r)
                comments = [f"{to_model} roughness alpha = {r!r} (Pr = sqrt(alpha)); Ks "
                            "multiplies the normalised distribution D; no Ns"]
            elif to_model == "normalised-blinn-phong":
                comments = ["Ks multiplies (Ns + 8)/(8 pi) (N.H)^Ns"]
            write_mtl(out, d, name="phongfit", model=to_model, statements=statements,
                      comments=tuple(comments))
        else:
            atomic_write_text(out, json.dumps({"model": to_model, "material": d}, indent=2)
                              + "\n")
    for w in report["warnings"]:
        note(f"phongfit: warning: convert: {w}", args.quiet)
    _print_stdout(json.dumps(result, allow_nan=False))
    return EXIT_OK


def cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(args.output, material=args.material, geometry=args.geometry, quiet=args.quiet)
    return EXIT_OK


# --------------------------------------------------------------------------- parser & main


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="phongfit", description="Render and fit Phong / Blinn-Phong materials.")
    parser.add_argument("--version", action="version", version=f"phongfit {__version__}")
    parser.add_argument("--no-server", action="store_true",
                        help="run in this process even when 'phongfit server' is running")
    parser.add_argument("--no-cache", action="store_true",
                        help="do not use the persistent compilation cache; implies --no-server")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)

    p = sub.add_parser("render", help="render a scene file (or the built-in default scene)")
    p.add_argument("scene", nargs="?", help="scene file (.json or .toml); default: built-in")
    p.add_argument("-o", "--output", default="render.exr", help="output image (default render.exr)")
    p.add_argument("--material", help="table material name (see 'phongfit materials')")
    p.add_argument("--model", choices=["blinn-phong", "phong"])
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    p.add_argument("--encoding", choices=["srgb", "linear"],
                   help="8/16-bit outputs: sRGB (default) or linear")
    p.add_argument("--bits", type=int, choices=[8, 16, 32], help="bits per channel")
    p.add_argument("--shading", choices=["pixel", "vertex", "flat"],
                   help="shading frequency (default: the scene's, else pixel)")
    _add_common(p)
    _add_runtime(p, served=True)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("materials", help="list the built-in material table")
    p.add_argument("--format", choices=["table", "json", "csv"], default="table")
    p.set_defaults(func=cmd_materials)

    p = sub.add_parser("schema", help="print the scene file's JSON Schema")
    p.add_argument("-o", "--output", help="write it to a file instead of stdout")
    p.set_defaults(func=cmd_schema)

    p = sub.add_parser("mesh", help="export a built-in mesh (Utah teapot, UV sphere) as OBJ")
    p.add_argument("name", help="'teapot' or 'sphere'")
    p.add_argument("-o", "--output", default="teapot.obj")
    p.add_argument("--size", type=float, default=1.0)
    p.add_argument("--tessellation", type=int, default=10, help="grid cells per patch side")
    p.add_argument("--stacks", type=int, default=16, help="sphere: rings from pole to pole")
    p.add_argument("--slices", type=int, default=32, help="sphere: segments around y")
    p.add_argument("--radius", type=float, default=1.0, help="sphere radius")
    _add_common(p)
    p.set_defaults(func=cmd_mesh)

    p = sub.add_parser("plate", help="the Red Book's Plate 17: 24 teapots.c materials")
    p.add_argument("-o", "--output", default="plate17.png")
    p.add_argument("--width", type=int, default=500, help="image width (height = 1.2 width)")
    p.add_argument("--tessellation", type=int, default=8)
    p.add_argument("--encoding", choices=["srgb", "linear"])
    p.add_argument("--bits", type=int, choices=[8, 16, 32])
    _add_common(p)
    _add_runtime(p, served=False)
    p.set_defaults(func=cmd_plate)

    p = sub.add_parser(
        "convert", help="convert a material's highlight between Phong, Blinn-Phong, "
        "normalised Blinn-Phong, Beckmann and GGX",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="""Convert a material's lobe parameter (shininess or roughness) and its
specular colour between models.

Objective: every mapping approximates the unweighted least-squares fit of the
target lobe, with its specular scale ks free, to the source lobe over the whole
highlight (every visible sample of a render, nothing else refitted). Other
objectives give other answers: fitting only the pixels >= 10 % of the peak puts
the mapping 25-201 % off at θd = 60-70° (measured, experiments/convert_accuracy.py).

  phong <-> blinn-phong   β = 4α·cosθd + 2cos²θd (θd: half the angle between L
                          and V at the highlight); within 3.0 % of least-squares
                          fits where α·cos³θd >= 1.5; ks × 2√cosθd/(1+cosθd)
  normalised-blinn-phong  same n, ks × 8π/(n+8) (exact)
  beckmann, ggx           roughness α = √(2/(n+2)), ks × πα² (peaks matched)

The source model is --from, else the MTL's '# phongfit model:' line, else the
scene's model, else Blinn-Phong (a plain MTL's Ns, a table material). With
--scene, θd is measured per light at its highlight on the scene's G-buffer
(local viewer: the local L and V there); several lights, a tube light or one
outside the mapping's domain: the image-level least-squares value on the
scene's own render, unless --light K picks one. Prints one JSON line.""")
    p.add_argument("--material", help="table name or .mtl file (default: the scene's)")
    p.add_argument("--scene", help="scene file: its material and model, and θd per light at "
                   "its highlight")
    p.add_argument("--from", dest="from_model", choices=CONVERT_MODELS,
                   help="source model (default: the MTL's, the scene's, else blinn-phong)")
    p.add_argument("--to", dest="to_model", choices=CONVERT_MODELS,
                   help="target model (default: phong from anything else, else blinn-phong)")
    p.add_argument("--shininess", type=float, help="source exponent (default: the material's)")
    p.add_argument("--roughness", type=float, help="source roughness for --from beckmann/ggx")
    p.add_argument("--theta-d", type=float, help="half the angle between L and V at the "
                   "highlight, degrees (default: measured from --scene, else 0)")
    p.add_argument("--light", type=int, help="with --scene: use light K's θd (default: the only "
                   "specular light, or the image-level fit over several)")
    p.add_argument("--method", choices=["least-squares", "classic", "half-maximum"],
                   default="least-squares", help="phong<->blinn: least-squares (default), "
                   "classic (β = 4α, ks kept) or half-maximum (ks kept)")
    p.add_argument("-o", "--output", help="write the converted material (.mtl or .json)")
    _add_common(p)
    _add_runtime(p, served=True)
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("fit", help="recover a material from one or more images")
    p.add_argument("target", help="target image (EXR/HDR/TIFF linear; PNG/JPG sRGB)")
    p.add_argument("--scene", help="scene file of the target (default: the image's record)")
    p.add_argument("--view", nargs=2, action="append", metavar=("TARGET2", "SCENE2"),
                   help="another view sharing the material (repeatable)")
    p.add_argument("-o", "--output", default="fit.json", help="result JSON (default fit.json)")
    p.add_argument("--mtl", help="also write the fitted material as a Wavefront MTL")
    p.add_argument("--mtl-name", default="phongfit", help="material name inside the MTL")
    p.add_argument("--model", choices=["blinn-phong", "phong"], help="default: the scene's")
    p.add_argument("--preset", choices=["fast", "balanced", "accurate"],
                   help="a measured speed/accuracy setting (solver, dtype, tolerance, share "
                   "of pixels; see the README); not with --solver/--dtype/--tol/--max-steps")
    p.add_argument("--solver", help="varpro (default), lm, gauss-newton, "
                   "dogleg, bfgs, jaxopt-lm, jaxopt-lbfgs, adam")
    p.add_argument("--free", help="comma-separated parameters to fit, overriding the "
                   "identifiability analysis (e.g. kd,ks,shininess or kd.r)")
    p.add_argument("--start", help="starting material: a table name or an .mtl file")
    p.add_argument("--dtype", choices=["float32", "float64"], help="default float32")
    p.add_argument("--noise-sigma", type=float, help="known noise σ of the targets (linear)")
    p.add_argument("--encoding", choices=["srgb", "linear"], help="override the targets' "
                   "encoding (8/16-bit images are sRGB by default)")
    p.add_argument("--multistart", type=int, default=0, help="starts run in one vmapped call")
    p.add_argument("--max-steps", type=int, help="solver step budget (default per solver)")
    p.add_argument("--tol", type=float, help="relative tolerance (default per dtype)")
    p.add_argument("--json", action="store_true", help="also print the result JSON on stdout")
    p.add_argument("--history", action="store_true", help="record every solver iteration "
                   "(parameters, loss, step kind) in the result's \"history\"")
    p.add_argument("--shading", choices=["pixel", "vertex", "flat"],
                   help="shading frequency of every view (default: each scene's)")
    _add_common(p)
    _add_runtime(p, served=True)
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("fit-batch", help="fit every image of a manifest (vmapped, sharded, "
                       "resumable)")
    p.add_argument("manifest", help="JSON or CSV manifest of items: image, scene (file or "
                   "inline), id, noise_sigma, encoding (e.g. data_synthetic/manifest.json)")
    p.add_argument("-o", "--output", required=True, help="results file (JSON Lines, one "
                   "record per item, appended as chunks finish; a rerun skips done items)")
    p.add_argument("--model", choices=["blinn-phong", "phong"], help="default: each scene's")
    p.add_argument("--preset", choices=["fast", "balanced", "accurate"],
                   help="as for fit; not with --solver/--dtype/--tol/--max-steps")
    p.add_argument("--solver", help="as for fit (default varpro)")
    p.add_argument("--free", help="comma-separated parameters to fit (as for fit)")
    p.add_argument("--start", help="starting material for every item: a table name or .mtl "
                   "(the manifest's materials are ignored: they are the answers)")
    p.add_argument("--dtype", choices=["float32", "float64"], help="default float32")
    p.add_argument("--noise-sigma", type=float, help="noise σ of items without their own")
    p.add_argument("--max-steps", type=int, help="solver step budget (default per solver)")
    p.add_argument("--tol", type=float, help="relative tolerance (default per dtype)")
    p.add_argument("--chunk-size", type=int, default=64, help="most items per compiled call "
                   "(default 64; bounds memory and the work lost to an interruption)")
    p.add_argument("--retry-errors", action="store_true", help="refit items recorded as "
                   "failed")
    p.add_argument("--overwrite", action="store_true", help="start a new results file "
                   "instead of resuming")
    _add_common(p)
    _add_runtime(p, served=True)
    p.set_defaults(func=cmd_fit_batch)

    from .benchmark import add_arguments as add_bench_arguments
    from .benchmark import run_from_args as run_bench

    p = sub.add_parser("bench", help="run the benchmark suite (W1-W3, baselines, scaling)")
    add_bench_arguments(p)
    _add_runtime(p, served=False)
    p.set_defaults(func=run_bench)

    p = sub.add_parser("demo", help="write the teaching demo: a static web page on fitting")
    p.add_argument("-o", "--output", default="phongfit-demo",
                   help="output folder (default phongfit-demo); gets index.html and assets/")
    p.add_argument("--material", default="gold", help="table material (default gold)")
    p.add_argument("--geometry", choices=["teapot", "sphere"], default="teapot")
    _add_common(p)
    _add_runtime(p, served=False)
    p.set_defaults(func=cmd_demo)
    _add_server_parser(sub)
    return parser


#: commands a running server takes over (the thin client forwards them)
SERVED = frozenset({"fit", "render", "fit-batch", "convert"})
#: commands that run JAX: in-process they use the compilation cache and JAX's 64-bit mode
#: (scoped to the command: :mod:`phongfit._x64`)
HEAVY = SERVED | {"plate", "bench", "demo"}


def _command_of(argv: list[str]) -> str | None:
    """The subcommand named in ``argv`` (the first word; the top-level options are flags)."""
    for tok in argv:
        if tok == "--":
            return None
        if not tok.startswith("-"):
            return tok
    return None


def _flag(argv: list[str], name: str) -> bool:
    return name in argv[:argv.index("--")] if "--" in argv else name in argv


def _cmd_server(args) -> int:
    from .server import manage

    if args.action == "start":
        return manage.start(idle_timeout=args.idle_timeout, quiet=args.quiet)
    if args.action == "stop":
        return manage.stop(quiet=args.quiet)
    return manage.status(quiet=args.quiet)


def _add_server_parser(sub) -> None:
    p = sub.add_parser("server", help="a resident process that runs fit/render/fit-batch/"
                       "convert without paying JAX's start-up (start|stop|status)")
    p.add_argument("action", choices=["start", "stop", "status"])
    p.add_argument("--idle-timeout", type=float, default=1800.0,
                   help="seconds without a request before the server exits (default 1800)")
    _add_common(p)
    p.set_defaults(func=_cmd_server)


def _add_runtime(p: argparse.ArgumentParser, served: bool) -> None:
    """--no-cache (and, for the commands a server takes, --no-server); read by main()."""
    p.add_argument("--no-cache", action="store_true", default=argparse.SUPPRESS,
                   help="do not use the persistent compilation cache (also: "
                   "PHONGFIT_CACHE_DIR=''); implies --no-server")
    if served:
        p.add_argument("--no-server", action="store_true", default=argparse.SUPPRESS,
                       help="run in this process even when 'phongfit server' is running")


def main(argv: list[str] | None = None, *, serve: bool = True) -> int:
    """The ``phongfit`` command.  Decides before importing anything heavy: a command a
    running server takes is forwarded to it (``serve``; unless --no-server/--no-cache),
    so the client never imports JAX; otherwise it runs here, with the compilation cache
    on for the commands that compile."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command_of(argv)
    no_cache = _flag(argv, "--no-cache")
    if serve and command in SERVED and not no_cache and not _flag(argv, "--no-server") \
            and not _flag(argv, "-h") and not _flag(argv, "--help"):
        from .server.client import forward

        code = forward(argv)
        if code is not None:
            return code
    try:
        args = build_parser().parse_args(argv)
        # the process is this command's own (it may leave at once on Ctrl-C), unless it
        # runs inside `phongfit server`, which calls main(serve=False) and must live on
        args.own_process = serve
        if args.command not in HEAVY:
            return args.func(args)
        from . import _cache
        from ._x64 import x64

        if no_cache:
            _cache.turn_off()
        else:
            _cache.enable_cache()
        with x64():
            return args.func(args)
    except InputError as e:
        print(f"phongfit: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("phongfit: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # unexpected: one line, exit 1 (PHONGFIT_DEBUG=1 for the traceback)
        import os

        if os.environ.get("PHONGFIT_DEBUG"):
            raise
        print(f"phongfit: unexpected failure: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_FAILURE


def run() -> NoReturn:
    """The ``phongfit`` console script and ``python -m phongfit``: :func:`main`, then the
    process leaves without the interpreter's teardown.

    Finalising an interpreter that has loaded JAX (its runtime, thread pools and some
    thousands of module objects) takes 0.2–0.3 s on a 2-core machine, a sixth of a whole
    warm ``phongfit fit``.  Nothing of phongfit's is left to it: every output is complete
    (written to a temporary name, closed and renamed) before :func:`main` returns, and the
    one thread phongfit starts (the background compilation of
    :func:`~phongfit._fit._aot.compile_ahead`) is waited for by its exit handler.  What
    the teardown would still do is done here: the exit handlers (logging's, JAX's, the
    user's) run and stdout/stderr are flushed; a reader that has gone (``| head``) is not
    an error.  Under a profiler or a debugger (``python -m cProfile -m phongfit …``),
    which report after the program returns, the process exits as usual.
    """
    import atexit

    try:
        code = main()
    except SystemExit as e:  # argparse: --help, --version and usage errors
        code = e.code
    if not isinstance(code, int):
        if code is not None:
            print(code, file=sys.stderr)
        code = EXIT_OK if code is None else EXIT_FAILURE
    if sys.getprofile() is not None or sys.gettrace() is not None:
        sys.exit(code)
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:  # None: started with the descriptor closed (>&-)
                stream.flush()
        except (BrokenPipeError, ValueError):  # the reader has gone; a closed stream
            pass
    os._exit(code)


if __name__ == "__main__":
    run()
