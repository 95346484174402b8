"""The ``phongfit`` command (DESIGN.md, CLI contract).

Exit codes: 0 done (and converged); 3 finished without converging (results still
written); 2 invalid input (one line on stderr, nothing written); 1 unexpected failure.
"""

from __future__ import annotations

import argparse
import json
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


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress or status on stderr")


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
    if getattr(args, "width", None) or getattr(args, "height", None):
        from dataclasses import replace

        im = scene.image
        w, h = args.width or im.width, args.height or im.height
        if w < 1 or h < 1:
            raise InputError("--width/--height: must be positive")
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

    scene = _scene_from_args(args)
    out = _check_output(args.output)
    with Progress("rendering", quiet=args.quiet):
        image = render(scene, dtype=args.dtype)
    metadata = {"phongfit_version": __version__, "scene": scene_to_dict(scene)}
    if scene.material_name:
        metadata["material_name"] = scene.material_name
    write_image(out, image, encoding=args.encoding, bits=args.bits, metadata=metadata)
    note(f"wrote {out} ({scene.image.width}x{scene.image.height}, {scene.model})", args.quiet)
    return EXIT_OK


def cmd_materials(args) -> int:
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
    return EXIT_OK


def cmd_mesh(args) -> int:
    from .geometry.teapot import export_teapot

    if args.name != "teapot":
        raise InputError(f"mesh: unknown built-in mesh {args.name!r} (available: teapot)")
    out = _check_output(args.output)
    if args.tessellation < 1 or args.size <= 0:
        raise InputError("mesh: --tessellation must be >= 1 and --size > 0")
    export_teapot(out, size=args.size, tessellation=args.tessellation)
    note(f"wrote {out}", args.quiet)
    return EXIT_OK


def cmd_plate(args) -> int:
    from .io import write_image
    from .plate import render_plate

    out = _check_output(args.output)
    with Progress("plate 17", total=24, quiet=args.quiet) as progress:
        image = render_plate(width=args.width, tessellation=args.tessellation,
                             on_teapot=lambda name: progress.advance(note=name))
    write_image(out, image, encoding=args.encoding, bits=args.bits)
    note(f"wrote {out}", args.quiet)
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

    try:
        from .fit.cli import add_fit_commands
    except ImportError:  # fitting not installed in this build
        add_fit_commands = None
    if add_fit_commands is not None:
        add_fit_commands(sub, _add_common)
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
