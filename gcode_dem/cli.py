"""Command line: ``gcode-dem rectangle``, ``gcode-dem plot``.

Every user error ends with one line ``gcode-dem: error: ...`` on stderr and exit
status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .errors import GcodeDemError
from .parameters import Parameters, parse_assignment

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for our own errors
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _shared_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model and run options")
    g.add_argument("--config", metavar="PARAMS.toml", help="read parameters from a TOML file")
    g.add_argument(
        "--set",
        metavar="NAME=VALUE",
        action="append",
        default=[],
        help="set any parameter (repeatable), e.g. --set convection_coefficient=20",
    )
    g.add_argument(
        "--output-interval",
        metavar="SECONDS",
        type=float,
        help="spacing of saved frames (default 0.1 s while printing, 1 s while cooling; "
        "the paper's six instants are always saved)",
    )
    g.add_argument(
        "--cooldown",
        metavar="SECONDS",
        type=float,
        help="time simulated after the last element (default: until the plate is at ambient)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="gcode-dem",
        description="Thermal history of an FDM print by the discrete element method.",
    )
    parser.add_argument("--version", action="version", version=f"gcode-dem {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    rect = sub.add_parser(
        "rectangle",
        help="simulate the paper's rectangular zig-zag part",
        description="Simulate a solid rectangular part laid as one zig-zag filament per "
        "layer (the paper's Fig. 2), either one of Table 2's datasets or any size.",
    )
    which = rect.add_mutually_exclusive_group(required=True)
    which.add_argument("--dataset", type=int, choices=(1, 2, 3), help="Table 2 dataset")
    which.add_argument("--layers", type=int, help="layers (with --rows and --columns)")
    rect.add_argument("--rows", type=int, help="rows: elements per line of odd layers")
    rect.add_argument("--columns", type=int, help="columns: elements per line of even layers")
    rect.add_argument("-o", "--output", required=True, metavar="OUT.nc", help="NetCDF result")
    rect.add_argument("--gcode", metavar="PART.gcode", help="also write the toolpath as G-code")
    _shared_options(rect)

    plot = sub.add_parser(
        "plot",
        help="draw figures of a result",
        description="Write PNG figures of a saved result: temperature against element "
        "number and 3D maps at the paper's six instants, and temperature histories.",
    )
    plot.add_argument("result", metavar="OUT.nc")
    plot.add_argument("-o", "--output", required=True, metavar="DIR", help="directory for PNGs")
    return parser


def _parameters(args: argparse.Namespace) -> Parameters:
    params = Parameters()
    if args.config:
        params = Parameters.from_toml(args.config, params)
    if args.set:
        params = params.with_overrides(dict(parse_assignment(s) for s in args.set))
    overrides: dict[str, float] = {}
    if args.output_interval is not None:
        overrides["output_interval_printing"] = args.output_interval
        overrides["output_interval_cooling"] = args.output_interval
    if args.cooldown is not None:
        overrides["cooldown"] = args.cooldown
    return params.with_overrides(overrides) if overrides else params


def _cmd_rectangle(args: argparse.Namespace) -> int:
    from .dataset import save
    from .simulation import build_model, run_model
    from .toolpath import paper_dataset, rectangle, write_gcode

    params = _parameters(args)
    if args.dataset is not None:
        if args.rows is not None or args.columns is not None:
            raise GcodeDemError("--rows/--columns go with --layers, not --dataset")
        toolpath = paper_dataset(args.dataset, params)
        label = f"dataset {args.dataset}"
    else:
        if args.rows is None or args.columns is None:
            raise GcodeDemError("--layers needs --rows and --columns")
        toolpath = rectangle(args.layers, args.rows, args.columns, params)
        label = f"rectangle {args.layers}x{args.rows}x{args.columns}"
    start = time.perf_counter()
    if args.gcode:
        write_gcode(toolpath, args.gcode, params)
    model = build_model(toolpath, params)
    ds = run_model(model)
    save(ds, args.output)
    wall = time.perf_counter() - start
    at_end = ds.temperature.sel(time=ds.attrs["print_end_time"])
    print(
        f"{label}: {ds.sizes['element']} elements, {float(ds.time[-1]):.1f} s simulated "
        f"({ds.attrs['n_steps']} steps), wall {wall:.2f} s "
        f"(stepping {ds.attrs['stepping_wall_time']:.2f} s), at print end "
        f"{float(at_end.min()):.1f}-{float(at_end.max()):.1f} K, "
        f"energy balance error {ds.attrs['energy_balance_relative_error']:.1e} -> {args.output}"
    )
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from .dataset import open_result
    from .plotting import plot_result

    with open_result(args.result) as ds:
        paths = plot_result(ds, Path(args.output))
    print(f"wrote {len(paths)} figures to {args.output}: " + ", ".join(p.name for p in paths))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handlers = {"rectangle": _cmd_rectangle, "plot": _cmd_plot}
    try:
        return handlers[args.command](args)
    except GcodeDemError as exc:
        print(f"gcode-dem: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("gcode-dem: interrupted; no output written", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
