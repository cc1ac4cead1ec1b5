"""The ``interlock`` command: make, verify, render, view, bench.

Every failure ends with one line on stderr and a documented exit code (see README "When it fails"):
0 ok, 1 verification failed, 2 bad input, 3 cannot reach the requested puzzle, 4 output problem,
130 interrupted. ``--debug`` shows the Python traceback as well.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import __version__
from .errors import EXIT_INTERRUPTED, EXIT_OUTPUT, EXIT_VERIFY_FAILED, BadInputError, InterlockError

EPILOG_MAIN = """\
example:
  interlock make bunny.stl --pieces 10 --voxels 12 --size 120 --clearance 0.1
  interlock verify outputs/bunny
  interlock view outputs/bunny

exit codes: 0 ok, 1 verification failed, 2 bad input, 3 cannot reach the requested puzzle,
4 output problem, 130 interrupted.
"""

EPILOG_MAKE = """\
example:
  interlock make bunny.stl --size 120 --voxels 12 --pieces 10 --clearance 0.1 --formats all

  Cuts bunny.stl, scaled to 120 mm along its longest side, into a 12-cell-long voxel grid and then into
  10 pieces that come apart in one order only, the key (piece 1) first, sliding up. Writes
  outputs/bunny/: puzzle.json, pieces/piece-NN.stl and .step, assembly.step, puzzle.scad (pitch and
  clearance are live variables), puzzle_freecad.py, plate.3mf (ready to slice), pictures, viewer.html
  and report.md. Without MODEL it uses the built-in demo model.
"""


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    return value


def _plate(text: str) -> tuple[float, float]:
    parts = text.lower().replace("×", "x").split("x")
    try:
        width, depth = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxDEPTH in mm, e.g. 220x220") from None
    return width, depth


class _Parser(argparse.ArgumentParser):
    """argparse that exits 2 with one line, like every other bad input."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"interlock: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="interlock",
        description="Turn a 3D model into a printable recursive interlocking puzzle, delivered as CAD solids.",
        epilog=EPILOG_MAIN, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"interlock {__version__}")
    parser.add_argument("--debug", action="store_true", help="show Python tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    make = sub.add_parser("make", help="make a puzzle from a mesh (or the built-in demo model)",
                          description="Make a verified recursive interlocking puzzle from a closed triangle mesh.",
                          epilog=EPILOG_MAKE, formatter_class=argparse.RawDescriptionHelpFormatter)
    make.add_argument("model", nargs="?", type=Path,
                      help="STL, OBJ, PLY, OFF, GLB/GLTF or 3MF file; omit for the built-in demo model")
    make.add_argument("--pieces", "-k", type=int, default=6, help="number of pieces K (default 6)")
    grid = make.add_mutually_exclusive_group()
    grid.add_argument("--voxels", "-n", type=int, default=None,
                      help="cells along the model's longest side (default 10)")
    grid.add_argument("--pitch", type=_positive_float, default=None, help="cell edge in mm, instead of --voxels")
    make.add_argument("--clearance", "-c", type=_positive_float, default=0.1,
                      help="gap per face in mm (default 0.1; mating faces end up 2x apart; 0.05-0.15 for FDM)")
    make.add_argument("--size", type=_positive_float, default=None,
                      help="scale the model so its longest side is SIZE mm (many files carry no units)")
    make.add_argument("--seed", type=int, default=0, help="random seed; same input and seed give the same puzzle")
    make.add_argument("--beta", type=_positive_float, default=3.0,
                      help="growth sharpness: higher takes thin, hard-to-reach voxels first (default 3)")
    make.add_argument("--key-direction", default="+z", help="direction the key slides out (default +z, up)")
    make.add_argument("--time-limit", type=_positive_float, default=120.0,
                      help="seconds the partition search may take before giving up (default 120)")
    make.add_argument("--formats", default=None,
                      help="comma list of stl,step,scad,3mf,freecad,fcstd,xmpuzzle,puzzlecad or 'all' "
                           "(default stl,step,scad,3mf,freecad)")
    make.add_argument("--plate", type=_plate, default=(220.0, 220.0), help="print plate WxD in mm (default 220x220)")
    make.add_argument("--out", "-o", type=Path, default=None, help="output folder (default outputs/<model name>)")
    make.add_argument("--force", "-f", action="store_true", help="replace an existing output folder")
    make.add_argument("--no-render", action="store_true", help="skip pictures and the 3D viewer")
    make.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")
    make.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")

    verify = sub.add_parser("verify", help="re-check a written puzzle folder",
                            description="Re-check puzzle.json and the piece meshes of a puzzle folder, "
                                        "independently of how it was made. Exit 0 when all checks pass, else 1.",
                            epilog="example:\n  interlock verify outputs/demo",
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    verify.add_argument("folder", type=Path)

    render = sub.add_parser("render", help="redraw the pictures of a puzzle folder",
                            epilog="example:\n  interlock render outputs/demo",
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    render.add_argument("folder", type=Path)

    view = sub.add_parser("view", help="open the puzzle's 3D viewer in the browser",
                          epilog="example:\n  interlock view outputs/demo",
                          formatter_class=argparse.RawDescriptionHelpFormatter)
    view.add_argument("folder", type=Path)

    bench = sub.add_parser("bench", help="run the benchmark suite",
                           epilog="example:\n  interlock bench --quick",
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    bench.add_argument("--quick", action="store_true", help="one small case of each kind (under a minute)")
    bench.add_argument("--out", type=Path, default=Path("outputs/bench"))
    return parser


def _progress_bar_factory(enabled: bool):
    if not enabled or not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None

    def factory(**kwargs):
        return tqdm(file=sys.stderr, leave=False, **kwargs)

    return factory


def _cmd_make(args: argparse.Namespace) -> int:
    from .pipeline import DEFAULT_FORMATS, MakeOptions, make_puzzle, parse_formats

    options = MakeOptions(
        model=args.model, out=args.out, pieces=args.pieces,
        voxels=args.voxels if args.voxels is not None or args.pitch is not None else 10,
        pitch=args.pitch, clearance=args.clearance, size=args.size, seed=args.seed, beta=args.beta,
        key_direction=args.key_direction, time_limit=args.time_limit,
        formats=parse_formats(args.formats) if args.formats else DEFAULT_FORMATS,
        plate=args.plate, render=not args.no_render, force=args.force)
    result = make_puzzle(options, bar_factory=_progress_bar_factory(not args.quiet and not args.json))
    if args.json:
        print(json.dumps(result.summary, indent=2, default=str))
    elif not args.quiet:
        try:
            from .report import summary_table
        except ImportError:
            summary_table = None
        if summary_table is not None:
            print(summary_table(result.summary))
        else:
            print(f"wrote {result.out_dir} ({result.puzzle.piece_count} pieces)")
    return 0


def _cmd_verify(args: argparse.Namespace) -> int:
    from .verify import verify_directory

    folder = args.folder
    if not folder.exists():
        raise BadInputError(f"{folder}: no such folder (give a folder written by 'interlock make')")
    checks = verify_directory(folder)
    for check in checks:
        print(f"{'ok  ' if check.ok else 'FAIL'} {check.name}: {check.detail}")
    return 0 if checks and all(c.ok for c in checks) else EXIT_VERIFY_FAILED


def _cmd_render(args: argparse.Namespace) -> int:
    from .render import render_directory

    if not (args.folder / "puzzle.json").is_file():
        raise BadInputError(f"{args.folder}: no puzzle.json here (give a folder written by 'interlock make')")
    for path in render_directory(args.folder):
        print(path)
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from .viewer import open_viewer

    page = args.folder / "viewer.html"
    if not page.is_file():
        raise BadInputError(f"{args.folder}: no viewer.html here (make the puzzle without --no-render, "
                            f"or run 'interlock render' first)")
    print(open_viewer(page))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    try:
        from .bench import run_bench
    except ImportError as exc:
        raise BadInputError(f"the benchmark suite is not available in this build ({exc})") from exc
    return run_bench(quick=args.quick, out_dir=args.out)


COMMANDS = {"make": _cmd_make, "verify": _cmd_verify, "render": _cmd_render, "view": _cmd_view,
            "bench": _cmd_bench}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return COMMANDS[args.command](args)
    except InterlockError as err:
        if args.debug:
            raise
        print(f"interlock: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("interlock: interrupted; nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MemoryError:
        if args.debug:
            raise
        print("interlock: error: out of memory; use fewer --voxels", file=sys.stderr)
        return 3
    except OSError as err:
        if args.debug:
            raise
        print(f"interlock: error: {getattr(err, 'filename', '') or ''} {err.strerror or err}".strip(),
              file=sys.stderr)
        return EXIT_OUTPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
