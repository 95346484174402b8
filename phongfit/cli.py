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

from . import __version__
from .errors import InputError
from .progress import Progress, note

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
    try:
        _print_materials(args)
    except BrokenPipeError:  # `phongfit materials | head -1`: the reader has gone
        _stdout_gone()
    return EXIT_OK


def _print_materials(args) -> None:
    from .materials import material_table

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


def cmd_mesh(args) -> int:
    from .geometry.teapot import export_teapot

    if args.name != "teapot":
        raise InputError(f"mesh: unknown built-in mesh {args.name!r} (available: teapot)")
    out = _check_output(args.output)
    import math

    if not 1 <= args.tessellation <= 4096 or not (math.isfinite(args.size)
                                                  and 0 < args.size <= 1e12):
        raise InputError("mesh: --tessellation must be in [1, 4096] and --size a finite "
                         "number > 0")
    from .limits import TRIANGLE_BYTES, check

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
    from .fit.manifest import load_view

    return load_view(target, scene_path, sigma=sigma, encoding=encoding)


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


def _validate_fit_options(args, *, solver: str, dtype: str, multistart: int = 0) -> None:
    """Every fit option checked before anything is read or written (exit 2, one line)."""
    from .fit.api import FitSettings

    try:
        FitSettings.make(solver, _free_list(args.free), dtype, args.noise_sigma, multistart,
                         args.max_steps, args.tol, 0, True, args.model)
    except InputError as e:
        msg = str(e)
        key = msg.split(":", 1)[0]
        raise InputError(_CLI_NAMES[key] + msg[len(key):] if key in _CLI_NAMES
                         else msg) from None


def cmd_fit(args) -> int:
    from .fit import fit
    from .io import atomic_write_texts, mtl_text

    out = _check_output(args.output)
    mtl = _check_output(args.mtl) if args.mtl else None
    if mtl is not None:
        mtl_text(mtl, {}, name=args.mtl_name)  # the name is checked before the fit
        if os.fspath(mtl) == os.fspath(out) and os.fspath(out) != "-":
            raise InputError(f"--mtl {mtl}: is also the -o output")
    free = _free_list(args.free)
    if args.preset is not None:
        given = [flag for flag, v in (("--solver", args.solver), ("--dtype", args.dtype),
                                      ("--tol", args.tol), ("--max-steps", args.max_steps))
                 if v is not None]
        if given:
            raise InputError(f"fit: --preset sets the solver, dtype, tolerance and step "
                             f"budget; drop {', '.join(given)}")
        options = {"preset": args.preset}
        _validate_fit_options(args, solver="varpro", dtype="float32",
                              multistart=args.multistart)
    else:
        options = {"solver": "varpro" if args.solver is None else args.solver,
                   "dtype": args.dtype or "float32", "max_steps": args.max_steps,
                   "tol": args.tol}
        _validate_fit_options(args, solver=options["solver"], dtype=options["dtype"],
                              multistart=args.multistart)
    start = _start_material(args.start)
    views = [_load_view(args.target, args.scene, args.noise_sigma, args.encoding)]
    for target, scene in args.view or []:
        views.append(_load_view(target, scene, args.noise_sigma, args.encoding))
    _encoding_note(views, args)
    with Progress("fitting", quiet=args.quiet):
        result = fit(views, model=args.model, free=free, start=start,
                     multistart=args.multistart, **options)
    d = result.to_dict()
    text = json.dumps(d, indent=2, allow_nan=False) + "\n"
    outputs = [(out, text)]
    if mtl is not None:
        outputs.append((mtl, mtl_text(mtl, d["material"], name=args.mtl_name)))
    atomic_write_texts(outputs)  # both validated and staged before either is replaced
    if args.json:
        _print_stdout(text, end="")
    if not args.quiet:
        m = d["material"]
        note(f"wrote {out}: shininess {m['shininess']:.6g}, converged {d['converged']}, "
             f"residual rms {d['residual_rms']:.3g}"
             + ("" if d["converged"] else f" ({d.get('convergence_reason')})"), args.quiet)
        fixed = [k for k, v in d.get("reasons", {}).items() if v]
        if fixed:
            note(f"not identifiable (held fixed): {', '.join(fixed)}", args.quiet)
        _adequacy_warning(d, views, args.quiet)
    return EXIT_OK if d["converged"] else EXIT_NOT_CONVERGED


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
    if any(str(v.label).lower().endswith((".jpg", ".jpeg")) for v in views):
        causes.insert(0, "lossy compression (JPEG)")
    note(f"warning: the model does not explain the image: residual {d['residual_to_noise']:.3g}"
         f"x the assumed noise (chi-squared test); likely causes: {'; '.join(causes)}", False)


def _print_stdout(text: str, end: str = "\n") -> None:
    """Print to stdout; a closed pipe (``| head``) ends the output quietly, as Unix tools do."""
    try:
        sys.stdout.write(text + end)
        sys.stdout.flush()
    except BrokenPipeError:
        _stdout_gone()


def _stdout_gone() -> None:
    """After a broken pipe: point stdout at /dev/null so the exit flush stays silent."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError):
        pass


def cmd_fit_batch(args) -> int:
    """Fit every item of a manifest; results appended to a JSONL file, resumable."""
    from .fit.batch import BatchError, fit_batch
    from .fit.manifest import ResultsFile, read_manifest

    # every option is checked before the results file is opened, created or truncated
    if args.chunk_size < 1 or args.chunk_size > 1_000_000:
        raise InputError(f"--chunk-size: must be between 1 and 1000000, got {args.chunk_size}")
    _validate_fit_options(args, solver=args.solver, dtype=args.dtype)
    free = _free_list(args.free)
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
        return _fit_batch_run(args, items, out, free, start, BatchError, fit_batch, ResultsFile)
    except KeyboardInterrupt:
        # Ctrl-C: what is appended is durable (fsync per chunk); leave at once with 130,
        # without the interpreter's teardown racing JAX's threads mid-computation
        print("phongfit: interrupted", file=sys.stderr, flush=True)
        os._exit(130)


def _fit_batch_run(args, items, out, free, start, BatchError, fit_batch, ResultsFile) -> int:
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

            fit_batch(todo, model=args.model, solver=args.solver,
                      free=free, dtype=args.dtype, start=start, noise_sigma=args.noise_sigma,
                      max_steps=args.max_steps, tol=args.tol, chunk_size=args.chunk_size,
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


def cmd_convert(args) -> int:
    """Convert a material's shininess between Phong (α) and Blinn-Phong (β)."""
    from .convert import convert_material, half_angle_deg
    from .io import atomic_write_text, write_mtl
    from .scene import DirectionalLight, load_scene

    if args.to_model == args.from_model:
        raise InputError("convert: --from and --to name the same model")
    theta = args.theta_d
    if theta is not None and not 0.0 <= theta < 90.0:  # NaN fails too
        raise InputError(f"--theta-d: must be a finite angle in [0, 90) degrees, got {theta}")
    material = _start_material(args.material)
    if args.scene is not None:
        scene = load_scene(args.scene)
        material = material if material is not None else scene.material
        if theta is None:
            suns = [x for x in scene.lights if isinstance(x, DirectionalLight)]
            if suns:  # θd of the first directional light against the camera's view axis
                theta = half_angle_deg(-suns[0].direction, scene.camera.backward)
    if material is None:
        raise InputError("convert: give a material (--material NAME or .mtl) or --scene")
    try:
        converted = convert_material(material, args.from_model, args.to_model, theta,
                                     method=args.method)
    except ValueError as e:  # e.g. θd from the scene outside [0, 90)
        raise InputError(f"convert: {e}") from None
    d = converted.to_dict()
    d.pop("emission", None)
    if args.output:
        out = _check_output(args.output)
        if out.suffix.lower() == ".mtl":
            write_mtl(out, d, name="phongfit")
        else:
            atomic_write_text(out, json.dumps({"material": d}, indent=2) + "\n")
    _print_stdout(json.dumps({"from": args.from_model, "to": args.to_model,
                              "theta_d_deg": theta, "method": args.method,
                              "shininess_in": float(material.shininess),
                              "shininess_out": d["shininess"]}, allow_nan=False))
    return EXIT_OK


def cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(args.output, material=args.material, geometry=args.geometry, quiet=args.quiet)
    return EXIT_OK


# --------------------------------------------------------------------------- parser & main


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="phongfit", description="Render and fit Phong / Blinn-Phong materials.")
    parser.add_argument("--version", action="version", version=f"phongfit {__version__}")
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
    _add_common(p)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("materials", help="list the built-in material table")
    p.add_argument("--format", choices=["table", "json", "csv"], default="table")
    p.set_defaults(func=cmd_materials)

    p = sub.add_parser("mesh", help="export a built-in mesh (the Utah teapot) as OBJ")
    p.add_argument("name", help="'teapot'")
    p.add_argument("-o", "--output", default="teapot.obj")
    p.add_argument("--size", type=float, default=1.0)
    p.add_argument("--tessellation", type=int, default=10, help="grid cells per patch side")
    _add_common(p)
    p.set_defaults(func=cmd_mesh)

    p = sub.add_parser("plate", help="the Red Book's Plate 17: 24 teapots.c materials")
    p.add_argument("-o", "--output", default="plate17.png")
    p.add_argument("--width", type=int, default=500, help="image width (height = 1.2 width)")
    p.add_argument("--tessellation", type=int, default=8)
    p.add_argument("--encoding", choices=["srgb", "linear"])
    p.add_argument("--bits", type=int, choices=[8, 16, 32])
    _add_common(p)
    p.set_defaults(func=cmd_plate)

    p = sub.add_parser("convert", help="convert shininess between Phong and Blinn-Phong")
    p.add_argument("--material", help="table name or .mtl file (default: the scene's)")
    p.add_argument("--scene", help="scene file: its material, and θd from its first "
                   "directional light and camera")
    p.add_argument("--from", dest="from_model", choices=["phong", "blinn-phong"],
                   default="phong")
    p.add_argument("--to", dest="to_model", choices=["phong", "blinn-phong"],
                   default="blinn-phong")
    p.add_argument("--theta-d", type=float, help="half the angle between L and V, degrees "
                   "(default 0, or from --scene)")
    p.add_argument("--method", choices=["least-squares", "classic", "half-maximum"],
                   default="least-squares", help="least-squares (default: β = 4α·cosθd + "
                   "2cos²θd), classic (β = 4α) or half-maximum")
    p.add_argument("-o", "--output", help="write the converted material (.mtl or .json)")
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
    _add_common(p)
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("fit-batch", help="fit every image of a manifest (vmapped, sharded, "
                       "resumable)")
    p.add_argument("manifest", help="JSON or CSV manifest of items: image, scene (file or "
                   "inline), id, noise_sigma, encoding (e.g. data_synthetic/manifest.json)")
    p.add_argument("-o", "--output", required=True, help="results file (JSON Lines, one "
                   "record per item, appended as chunks finish; a rerun skips done items)")
    p.add_argument("--model", choices=["blinn-phong", "phong"], help="default: each scene's")
    p.add_argument("--solver", default="varpro", help="as for fit (default varpro)")
    p.add_argument("--free", help="comma-separated parameters to fit (as for fit)")
    p.add_argument("--start", help="starting material for every item: a table name or .mtl "
                   "(the manifest's materials are ignored: they are the answers)")
    p.add_argument("--dtype", choices=["float32", "float64"], default="float32")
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
    p.set_defaults(func=cmd_fit_batch)

    from .benchmark import add_arguments as add_bench_arguments
    from .benchmark import run_from_args as run_bench

    p = sub.add_parser("bench", help="run the benchmark suite (W1-W3, baselines, scaling)")
    add_bench_arguments(p)
    p.set_defaults(func=run_bench)

    p = sub.add_parser("demo", help="write the teaching demo: a static web page on fitting")
    p.add_argument("-o", "--output", default="phongfit-demo",
                   help="output folder (default phongfit-demo); gets index.html and assets/")
    p.add_argument("--material", default="gold", help="table material (default gold)")
    p.add_argument("--geometry", choices=["teapot", "sphere"], default="teapot")
    _add_common(p)
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
