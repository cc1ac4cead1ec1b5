"""The ``interlock`` command: make, verify, render, view, bench.

Every failure ends with one line on stderr and a documented exit code (see README "When it fails"):
0 ok, 1 verification failed, 2 bad input, 3 cannot reach the requested puzzle (or out of memory),
4 output problem, 70 internal error (a bug: please report it), 130 interrupted (Ctrl-C or SIGTERM).
``--debug`` shows the Python traceback as well.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
from functools import partial
from pathlib import Path

from . import __version__
from .directions import DIRECTION_NAMES
from .errors import (
    EXIT_BAD_INPUT,
    EXIT_INTERRUPTED,
    EXIT_OUTPUT,
    EXIT_UNREACHABLE,
    EXIT_VERIFY_FAILED,
    BadInputError,
    InterlockError,
    OutputError,
    param,
)
from .export.formats import ALL_FORMATS, DEFAULT_FORMATS, parse_formats, preload_modules
from .options import MakeOptions, WriteOptions, default_of
from .text_safe import printable

#: Exit status of an unexpected error (a bug), after sysexits' EX_SOFTWARE.
EXIT_INTERNAL = 70

EPILOG_MAIN = """\
example:
  interlock make bunny.stl --pieces 10 --voxels 12 --size 120 --clearance 0.1
  interlock verify outputs/bunny
  interlock view outputs/bunny

exit codes: 0 ok, 1 verification failed, 2 bad input, 3 cannot reach the requested puzzle
(or out of memory), 4 output problem, 70 internal error, 130 interrupted.
"""

EPILOG_MAKE = """\
example:
  interlock make bunny.stl --size 120 --voxels 12 --pieces 10 --clearance 0.1 --formats all

  Cuts bunny.stl, scaled to 120 mm along its longest side, into a 12-cell-long voxel grid and then into
  10 pieces that come apart in one order only, the key (piece 1) first, sliding up. Writes
  outputs/bunny/: puzzle.json, pieces/piece-NN.stl and .step, assembly.step, puzzle.scad (pitch and
  clearance are live variables), puzzle_freecad.py, plate-1.3mf (ready to slice), pictures, viewer.html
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
        self.exit(2, f"interlock: error: {printable(message)} (see --help)\n")


#: Options whose values may start with "-" (argparse would take ``-x`` for an unknown option).
_DASHED_VALUES = {"--key-direction": re.compile(r"[+-][xyzXYZ]")}


def _joined_values(argv: list[str]) -> list[str]:
    """``--key-direction -x`` -> ``--key-direction=-x`` (also for an abbreviated option name), so values
    that look like options parse as a person types them."""
    out: list[str] = []
    index = 0
    while index < len(argv):
        token = argv[index]
        if token == "--":
            out += argv[index:]
            break
        option = next((name for name in _DASHED_VALUES if len(token) > 3 and name.startswith(token)), None)
        if option is not None and index + 1 < len(argv) and _DASHED_VALUES[option].fullmatch(argv[index + 1]):
            out.append(f"{token}={argv[index + 1]}")
            index += 2
            continue
        out.append(token)
        index += 1
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="interlock",
        description="Turn a 3D model into a printable recursive interlocking puzzle, delivered as CAD solids.",
        epilog=EPILOG_MAIN, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"interlock {__version__}")
    parser.add_argument("--debug", action="store_true", help="show Python tracebacks on errors")
    # --debug is accepted after the command too; SUPPRESS keeps it from undoing a --debug given before
    common = _Parser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show Python tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    make = sub.add_parser("make", help="make a puzzle from a mesh (or the built-in demo model)",
                          description="Make a verified recursive interlocking puzzle from a closed triangle mesh.",
                          epilog=EPILOG_MAKE, formatter_class=argparse.RawDescriptionHelpFormatter,
                          parents=[common])
    make.add_argument("model", nargs="?", type=Path,
                      help="STL, OBJ, PLY, OFF, GLB/GLTF or 3MF file; omit for the built-in demo model")
    make_default = partial(default_of, MakeOptions)
    write_default = partial(default_of, WriteOptions)
    make.add_argument("--pieces", "-k", type=int, default=make_default("pieces"),
                      help=f"number of pieces K (default {make_default('pieces')})")
    grid = make.add_mutually_exclusive_group()
    grid.add_argument("--voxels", "-n", type=int, default=None,
                      help=f"cells along the model's longest side (default {make_default('voxels')})")
    grid.add_argument("--pitch", type=_positive_float, default=None, help="cell edge in mm, instead of --voxels")
    make.add_argument("--clearance", "-c", type=_positive_float, default=make_default("clearance"),
                      help=f"gap per face in mm (default {make_default('clearance'):g}; mating faces end up 2x "
                           f"apart; 0.05-0.15 for FDM)")
    make.add_argument("--size", type=_positive_float, default=make_default("size"),
                      help="scale the model so its longest side is SIZE mm (many files carry no units)")
    make.add_argument("--seed", type=int, default=make_default("seed"),
                      help="random seed; same input and seed give the same puzzle")
    make.add_argument("--beta", type=_positive_float, default=make_default("beta"),
                      help=f"how strictly pieces grow by a rule (default {make_default('beta'):g}; 1 to 6 is "
                           f"sensible): each piece prefers cells near the outside of what is left and in thin "
                           f"parts, so the model is peeled from the outside and its core stays solid; a higher "
                           f"value follows that rule more strictly, a lower one grows the pieces more at random "
                           f"(try another value, or --seed, when a puzzle cannot be cut)")
    make.add_argument("--key-direction", default=make_default("key_direction"),
                      metavar="{" + ",".join(DIRECTION_NAMES) + "}",
                      help=f"direction the key (piece 1) slides out: +x -x +y -y +z -z, after --up (default "
                           f"{make_default('key_direction')}, up)")
    make.add_argument("--up", default=make_default("up"),
                      metavar="{" + ",".join(DIRECTION_NAMES) + "}",
                      help=f"which axis of the model file points up: +x -x +y -y +z -z (default "
                           f"{make_default('up')}; many scans and game models are +y); the model is turned so "
                           f"it stands on the plate before it is cut")
    make.add_argument("--repair", action="store_true",
                      help="repair a scan: close holes and remove non-manifold edges and self-intersections "
                           "with MeshFix before cutting (the summary says what changed)")
    make.add_argument("--time-limit", type=_positive_float, default=make_default("time_limit"),
                      help=f"seconds the partition search may take before giving up (default "
                           f"{make_default('time_limit'):g})")
    make.add_argument("--max-memory", type=_positive_float, default=None, metavar="MB",
                      help="stop with exit 3 when the run needs more than MB megabytes of memory on top of "
                           "the libraries it loads (an address-space limit; default none)")
    make.add_argument("--surface", default=make_default("surface"), metavar="voxel|smooth",
                      help=f"voxel: pieces are unions of cubes; smooth: pieces keep the model's surface outside "
                           f"(default {make_default('surface')})")
    make.add_argument("--min-wall", type=_positive_float, default=make_default("min_wall"), metavar="MM",
                      help=f"smooth surface: thinnest wall behind a cut in mm; also the thinnest wall left behind "
                           f"an engraved number (--labels) (default {make_default('min_wall'):g})")
    make.add_argument("--labels", action="store_true",  # issue 20
                      help="engrave each piece's number, shallow, on a face hidden when assembled (a face it "
                           "shares with another piece), in every format; voxel surface only")
    make.add_argument("--formats", default=None,
                      help=f"comma list of {','.join(ALL_FORMATS)} or 'all' (default {','.join(DEFAULT_FORMATS)})")
    plate = write_default("plate")
    make.add_argument("--plate", type=_plate, default=plate,
                      help=f"print plate WxD in mm (default {plate[0]:g}x{plate[1]:g})")
    make.add_argument("--plate-margin", type=float, default=write_default("plate_margin"), metavar="MM",
                      help=f"free border kept on every side of the plate, so a skirt stays on the bed (default "
                           f"{write_default('plate_margin'):g})")
    make.add_argument("--out", "-o", type=Path, default=None, help="output folder (default outputs/<model name>)")
    make.add_argument("--force", "-f", action="store_true", help="replace an existing output folder")
    make.add_argument("--no-render", action="store_true", help="skip pictures and the 3D viewer")
    make.add_argument("--jobs", "-j", type=int, default=write_default("jobs"),
                      help="processes for the partition search and the per-piece work: meshes, solids, STEP files, "
                           "pictures (default: every core); the files are the same for any value")
    make.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")
    make.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")

    verify = sub.add_parser("verify", help="re-check a written puzzle folder",
                            description="Re-check puzzle.json and the piece meshes of a puzzle folder, "
                                        "independently of how it was made. Exit 0 when all checks pass, else 1.",
                            epilog="example:\n  interlock verify outputs/demo",
                            formatter_class=argparse.RawDescriptionHelpFormatter, parents=[common])
    verify.add_argument("folder", type=Path, help="a folder written by 'interlock make' (or its puzzle.json)")

    render = sub.add_parser("render", help="redraw the pictures of a puzzle folder",
                            description="Draw the pictures of a puzzle folder again from its puzzle.json and "
                                        "piece STL files (assembled, exploded, every piece, the disassembly "
                                        "steps); prints the path of each picture written.",
                            epilog="example:\n  interlock render outputs/demo",
                            formatter_class=argparse.RawDescriptionHelpFormatter, parents=[common])
    render.add_argument("folder", type=Path, help="a folder written by 'interlock make'")

    view = sub.add_parser("view", help="open the puzzle's 3D viewer in the browser",
                          description="Open the folder's viewer.html (a self-contained 3D view of the pieces "
                                      "with an explode slider and the disassembly steps) in the web browser; "
                                      "writes it first when the folder has none. Prints the page's path.",
                          epilog="example:\n  interlock view outputs/demo",
                          formatter_class=argparse.RawDescriptionHelpFormatter, parents=[common])
    view.add_argument("folder", type=Path, help="a folder written by 'interlock make'")

    bench = sub.add_parser("bench", help="run the benchmark suite",
                           description="Time the generator against Song et al. 2012 (cube and bunny), the "
                                       "most pieces reached on small cubes, the model corpus, scaling with "
                                       "voxels and pieces, the CAD solids and verification; writes "
                                       "results.json, BENCHMARKS.md and benchmarks.png into --out (runs from a "
                                       "source checkout only). Exit 1 when a generated puzzle failed "
                                       "verification.",
                           epilog="example:\n  interlock bench --quick",
                           formatter_class=argparse.RawDescriptionHelpFormatter, parents=[common])
    bench.add_argument("--quick", action="store_true", help="one small case of each kind (under a minute)")
    bench.add_argument("--only", default=None, metavar="SECTION",  # issue 19: re-measure one section quickly
                       help="run one section alone and write only into --out: song, records, corpus, scaling, "
                            "cad or whole-run (interlock make run twice per case, default against --formats stl "
                            "--no-render, for the cube 25^3 K=100, the bunny 30/75 and the cow 12/8)")
    bench.add_argument("--out", type=Path, default=Path("outputs/bench"),
                       help="folder for results.json, BENCHMARKS.md and benchmarks.png (default outputs/bench)")
    from .export import coupon  # the clearance coupon subcommand (logic in export/coupon.py)
    coupon.add_arguments(sub.add_parser("coupon", help=coupon.HELP, description=coupon.DESCRIPTION,
                                        epilog=coupon.EPILOG, parents=[common],
                                        formatter_class=argparse.RawDescriptionHelpFormatter), _plate)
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


def _address_space() -> int:
    """Bytes of address space this process holds now (0 where /proc is not available)."""
    try:
        with open("/proc/self/statm") as handle:
            return int(handle.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError, AttributeError):
        return 0


#: Imported up front with Ctrl-C held (see :func:`_import_uninterrupted`).
CORE_MODULES = ("numpy", "scipy.ndimage", "trimesh", "interlock.core.load", "interlock.core.verify")


def _import_uninterrupted(names) -> None:
    """Import modules with SIGINT/SIGTERM held until done: trimesh wraps its optional imports in
    ``except BaseException``, so a Ctrl-C landing there would be swallowed and the run would go on."""
    import importlib

    from .pipeline import signals_deferred

    with signals_deferred():
        for name in names:
            try:
                importlib.import_module(name)
            except ImportError:
                pass  # the stage that needs it reports that in its own words


def _preload_stages(formats: tuple[str, ...], render: bool) -> None:
    """Import the modules a run will use before capping memory, so ``--max-memory`` budgets the run's
    data rather than the libraries' code (numpy alone maps ~350 MB of address space)."""
    names = ["interlock.core.default_model", "interlock.core.load", "interlock.core.voxelize",
             "interlock.core.partition", "interlock.core.verify", "interlock.solids.erosion", "interlock.export.stl",
             "interlock.puzzle_file", "interlock.show.report", "manifold3d", "scipy.sparse.csgraph",
             "interlock.core.partition_exact", "interlock.parallel", "multiprocessing.connection"]
    names += preload_modules(formats)
    if render:
        names += ["interlock.show.render", "interlock.show.viewer", "pyvista", "pyvista.plotting"]
    _import_uninterrupted(names)


def _limit_memory(megabytes: float) -> None:
    """Cap this process's address space (RLIMIT_AS) at its current size plus ``megabytes``.

    Past the cap, allocations fail with MemoryError, which :func:`main` turns into exit 3.
    """
    try:
        import resource
    except ImportError:
        raise BadInputError("--max-memory is not supported on this system (no resource limits); "
                            "leave it out") from None
    if not hasattr(resource, "RLIMIT_AS"):
        raise BadInputError("--max-memory is not supported on this system (no RLIMIT_AS); leave it out")
    limit = _address_space() + int(megabytes * 2**20)
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    if limit >= 2**63 - 1 or (hard == resource.RLIM_INFINITY and limit >= 2**62):
        raise BadInputError(f"{param('max_memory_mb', format(megabytes, 'g'))} MB is more memory than this system can "
                            f"address; give a smaller value or leave it out")
    if hard != resource.RLIM_INFINITY and limit > hard:
        raise BadInputError(f"--max-memory {megabytes:g} MB is above this session's hard limit of "
                            f"{hard / 2**20:.0f} MB of address space; give a smaller value")
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def _cmd_make(args: argparse.Namespace) -> int:
    from .options import MakeOptions, WriteOptions, check_labels, check_make_options, check_write_options
    from .pipeline import check_destination, compute, default_out_dir, write

    options = MakeOptions(
        model=args.model, pieces=args.pieces,
        voxels=args.voxels if args.voxels is not None or args.pitch is not None else default_of(MakeOptions, "voxels"),
        pitch=args.pitch, clearance=args.clearance, size=args.size, seed=args.seed, beta=args.beta,
        key_direction=args.key_direction, time_limit=args.time_limit, up=args.up, repair=args.repair,
        surface=args.surface, min_wall=args.min_wall, jobs=args.jobs)
    output = WriteOptions(formats=parse_formats(args.formats) if args.formats is not None
                          else default_of(WriteOptions, "formats"),
                          plate=args.plate, plate_margin=args.plate_margin, render=not args.no_render,
                          force=args.force, jobs=args.jobs, labels=args.labels)
    check_make_options(options)
    check_write_options(output)
    check_labels(options.surface, output.labels)
    early = _early_destination(args)
    if early is not None:  # before loading anything: "already exists" should not wait for a big mesh
        check_destination(early, output.force, args.model)
    if args.max_memory is not None:
        if not (math.isfinite(args.max_memory) and args.max_memory > 0):
            raise BadInputError(f"{param('max_memory_mb', format(args.max_memory, 'g'))} must be a positive number "
                                f"of megabytes")
        _preload_stages(output.formats, output.render)  # refuse bad options before touching the limits
        _limit_memory(args.max_memory)
    bars = _progress_bar_factory(not args.quiet and not args.json)
    destination: list[Path] = []

    def claim_destination(loaded) -> None:
        for warning in getattr(loaded, "warnings", ()):
            _error_line(f"interlock: warning: {warning}")
        destination.append(Path(args.out) if args.out is not None else default_out_dir(loaded.name))
        check_destination(destination[0], output.force, args.model)

    computed = compute(options, bar_factory=bars, on_loaded=claim_destination)
    if not args.quiet:
        from .errors import render

        for warning in computed.warnings:
            print(f"interlock: warning: {render(warning, cli=True)}", file=sys.stderr)
    summary = write(computed, destination[0], output, bar_factory=bars)
    if not args.quiet:  # write-time warnings (issue 20: pieces --labels found no room on)
        for warning in summary["warnings"][len(computed.warnings):]:
            print(f"interlock: warning: {warning}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    elif not args.quiet:
        from .show.report import summary_table

        print(summary_table(summary))
    return 0


def _early_destination(args: argparse.Namespace) -> Path | None:
    """The output folder when it is known before loading the model (``--out``, or the model's file name)."""
    from .pipeline import default_out_dir

    if args.out is not None:
        return Path(args.out)
    if args.model is None:
        return default_out_dir("demo")
    name = Path(args.model).stem
    return default_out_dir(name.encode("utf-8", "surrogateescape").decode("utf-8", "replace")) if name else None


def _cmd_verify(args: argparse.Namespace) -> int:
    from .api import verify

    folder = args.folder
    report = verify(folder)  # an unreadable puzzle.json is bad input (exit 2), not a failed check
    for check in report.checks:
        print(f"{'ok  ' if check.ok else 'FAIL'} {check.name}: {printable(check.detail)}")
    if report.ok:
        return 0
    failed = report.failed
    first = failed[0] if failed else None
    detail = f"; first: {first.name}: {first.detail}" if first else ""
    _error_line(f"interlock: verify: {len(failed)} of {len(report.checks)} checks failed for {folder}{detail}")
    return EXIT_VERIFY_FAILED


def _drawable(folder: Path) -> None:
    """Check a folder before drawing it: a readable puzzle.json whose every piece has its STL file."""
    from .api import puzzle_file
    from .puzzle_file import read_puzzle_json

    if not folder.is_dir():
        raise BadInputError(f"{folder}: no such folder (give a folder written by 'interlock make')")
    record = read_puzzle_json(puzzle_file(folder))
    for piece in sorted(record.pieces, key=lambda p: p["id"]):
        name = piece.get("files", {}).get("stl")
        if name is None:
            raise BadInputError(f"{folder}: piece {piece['id']} lists no STL file in puzzle.json; make the puzzle "
                                f"again with --formats including stl")
        relative = Path(name)
        target = folder / relative
        if relative.is_absolute() or ".." in relative.parts:
            raise BadInputError(f"{folder}: piece {piece['id']}'s file {name} is outside the folder; make the "
                                f"puzzle again")
        if not target.is_file() or target.stat().st_size == 0:
            what = "is empty" if target.is_file() else "is missing"
            raise BadInputError(f"{folder}: piece {piece['id']}'s mesh {name} {what}; make the puzzle again")


def _cmd_render(args: argparse.Namespace) -> int:
    from .show.render import render_directory

    _drawable(args.folder)
    for path in render_directory(args.folder):
        print(printable(path))
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from .show.viewer import open_viewer

    folder = args.folder
    if not folder.is_dir():
        raise BadInputError(f"{folder}: no such folder (give a folder written by 'interlock make')")
    page = folder / "viewer.html"
    if not page.is_file():
        _drawable(folder)  # open_viewer writes the page from puzzle.json and the piece meshes
    print(printable(open_viewer(folder)))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.out.exists() and not args.out.is_dir():
        raise OutputError(f"{args.out}: exists and is not a folder; choose another --out")
    checkout = Path(__file__).resolve().parent.parent
    if not (checkout / "benchmarks" / "bench.py").is_file():
        raise BadInputError("the benchmark suite runs from a source checkout (benchmarks/ beside generator/); "
                            "run 'make bench' there")
    if str(checkout) not in sys.path:
        sys.path.insert(0, str(checkout))
    from benchmarks.bench import run_bench

    return run_bench(quick=args.quick, out_dir=args.out, only=args.only)


def _cmd_coupon(args: argparse.Namespace) -> int:
    from .export.coupon import run
    return run(args)


COMMANDS = {"make": _cmd_make, "verify": _cmd_verify, "render": _cmd_render, "view": _cmd_view,
            "bench": _cmd_bench, "coupon": _cmd_coupon}


def _one_line(text: object, limit: int = 200) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _raise_interrupt(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
    from .pipeline import note_interrupt

    note_interrupt(signum)
    raise KeyboardInterrupt


def _quiet_interrupts(hook):
    """An ``sys.unraisablehook`` that drops the KeyboardInterrupt our handler raised where Python cannot
    propagate it (e.g. inside logging's at-fork lock release): the interrupt is recorded and still ends the
    run with exit 130 and one line, so the "Exception ignored in" traceback would only break that promise."""

    def unraisable(info) -> None:
        if isinstance(info.exc_value, KeyboardInterrupt):
            return
        hook(info)

    return unraisable


def _install_interrupt_handlers() -> dict:
    """SIGINT, SIGTERM and SIGHUP end the run like Ctrl-C, and are recorded (see pipeline.note_interrupt)."""
    from .pipeline import INTERRUPT_SIGNALS

    previous = {}
    for name in INTERRUPT_SIGNALS:
        number = getattr(signal, name, None)
        if number is None:
            continue
        try:
            if signal.getsignal(number) is signal.SIG_IGN:
                continue  # e.g. started with nohup: SIGHUP stays ignored
            previous[number] = signal.signal(number, _raise_interrupt)
        except (ValueError, OSError):  # not the main thread
            break
    return previous


def _out_of_memory(args: argparse.Namespace) -> str:
    limit = getattr(args, "max_memory", None)
    if limit is not None:
        return (f"out of memory: the run needed more than --max-memory {limit:g} MB; use fewer --voxels "
                f"(or a larger --pitch) or a larger --max-memory")
    return "out of memory; use fewer --voxels (or a larger --pitch), or free some memory"


def _silence_stdout() -> None:
    """After a broken pipe, point stdout at /dev/null so the interpreter's final flush stays quiet."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def _route_library_logs(debug: bool) -> None:
    """Library warnings (trimesh logs parse failures with tracebacks) show only with --debug."""
    import logging

    root = logging.getLogger()
    if root.handlers:
        return  # the embedding program configured logging itself
    if debug:
        logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    else:
        root.addHandler(logging.NullHandler())


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit status. Every failure is one ``interlock: ...`` line on stderr."""
    parser = build_parser()
    try:
        args = parser.parse_args(_joined_values(sys.argv[1:] if argv is None else list(argv)))
    except SystemExit as done:  # --help, --version, or a usage error already printed on one line
        return done.code if isinstance(done.code, int) else EXIT_BAD_INPUT
    if args.command is None:
        parser.print_help()
        print("interlock: error: no command given; choose one of make, verify, render, view, bench",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    debug = getattr(args, "debug", False)
    _route_library_logs(debug)
    from .pipeline import clear_interrupts, interrupted

    clear_interrupts()
    previous = _install_interrupt_handlers()
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _quiet_interrupts(previous_hook)
    try:
        try:
            if args.command != "bench":
                _import_uninterrupted(CORE_MODULES)
            code = COMMANDS[args.command](args)
            if interrupted():  # a Ctrl-C swallowed by a library after the output was complete
                raise KeyboardInterrupt
            return code
        except BaseException as err:  # noqa: BLE001 - every failure becomes one line and its exit code
            if isinstance(err, (SystemExit, GeneratorExit)):
                raise
            if debug:
                import traceback

                traceback.print_exc()
            # An interrupt that a library turned into another error (ImportError: initialization failed)
            # is still an interrupt.
            return _report_failure(KeyboardInterrupt() if interrupted() else err, args)
    finally:
        sys.unraisablehook = previous_hook
        for number, handler in previous.items():
            try:
                signal.signal(number, handler)
            except (ValueError, OSError, TypeError):
                pass


def _report_failure(err: BaseException, args: argparse.Namespace) -> int:
    """Print the one line for ``err`` on stderr and return its exit status."""
    from .pipeline import memory_capped

    if isinstance(err, InterlockError):
        _error_line(f"interlock: error: {_one_line(err.cli_message(), 1000)}")
        return err.exit_code
    if isinstance(err, KeyboardInterrupt):
        left = "; no partial output was left behind" if args.command == "make" else ""
        _error_line(f"interlock: interrupted{left}")
        return EXIT_INTERRUPTED
    if isinstance(err, MemoryError):
        _error_line(f"interlock: error: {_out_of_memory(args)}")
        return EXIT_UNREACHABLE
    if isinstance(err, BrokenPipeError):
        _silence_stdout()
        _error_line("interlock: error: the output pipe was closed before everything was printed")
        return EXIT_OUTPUT
    if isinstance(err, OSError):
        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        _error_line(f"interlock: error: {where}{err.strerror or _one_line(err)}; check the path, its permissions "
                    f"and the free space")
        return EXIT_OUTPUT
    if getattr(args, "max_memory", None) is not None and memory_capped():
        # Under an address-space cap, C libraries report a failed allocation in their own words
        # ("Failed to write STEP file", ImportError from a library that could not map itself).
        _error_line(f"interlock: error: {_out_of_memory(args)} (the failure was: {type(err).__name__}: "
                    f"{_one_line(err, 120)})")
        return EXIT_UNREACHABLE
    _error_line(f"interlock: internal error: {type(err).__name__}: {_one_line(err)} (rerun with --debug for the "
                f"traceback and please report it)")
    return EXIT_INTERNAL


def _error_line(text: str) -> None:
    """One line on stderr, with terminal control characters (from file names) made visible."""
    print(printable(text), file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
