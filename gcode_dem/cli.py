"""Command line: ``gcode-dem rectangle | simulate | inspect | bonds | plot | export | view |
sweep | calibrate | optimize``.

Every user error ends with one line ``gcode-dem: error: ...`` on stderr and exit
status 2; no traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import shlex
import sys
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

from ._version import __version__
from .config import parse_assignment
from .errors import GcodeDemError
from .parameters import Parameters

EXIT_USAGE = 2
#: ``optimize``: the file is written but some layers cannot meet the bounds.
EXIT_UNMET = 1


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for our own errors
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _shared_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model and run options")
    g.add_argument("--config", metavar="PARAMS.toml", help="read parameters from a TOML file")
    g.add_argument(
        "--material",
        metavar="NAME|FILE.toml",
        help="pla (default), petg, abs, asa, pc, pa12, or a TOML file of your material; "
        "values from --config and --set override its own",
    )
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


def _run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--resume",
        action="store_true",
        help="go on from the last checkpoint of an interrupted run writing the same output "
        "(kept in OUT.nc.partial; checkpoints every checkpoint_interval = 60 s of wall time)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar or progress lines")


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
    _run_options(rect)
    _shared_options(rect)

    simulate = sub.add_parser(
        "simulate",
        help="simulate a sliced G-code file",
        description="Read a G-code file from any common slicer, place elements along its "
        "extrusions and simulate the thermal history of the print.",
    )
    simulate.add_argument("gcode", metavar="PART.gcode")
    simulate.add_argument("-o", "--output", required=True, metavar="OUT.nc", help="NetCDF result")
    _run_options(simulate)
    _shared_options(simulate)

    inspect = sub.add_parser(
        "inspect",
        help="show what the reader sees in a G-code file, without simulating",
        description="Layers, extrusion, element count, print time (by feed rate, with "
        "acceleration, and the slicer's own estimate), temperatures, fan and warnings.",
    )
    inspect.add_argument("gcode", metavar="PART.gcode")
    inspect.add_argument("--layers", action="store_true", help="list every layer")
    _shared_options(inspect)

    bonds = sub.add_parser(
        "bonds",
        help="bond times and healing of a result, per contact kind and layer",
        description="Tables of each contact's time above the bonding threshold and degree "
        "of healing: per kind (intrafilament, intralayer, interlayer), per layer, and the "
        "weakest contacts.",
    )
    bonds.add_argument("result", metavar="OUT.nc")
    bonds.add_argument("--csv", metavar="BONDS.csv", help="also write the tables as CSV")
    bonds.add_argument(
        "--weakest", type=int, default=10, metavar="N", help="weakest contacts to list (10)"
    )

    plot = sub.add_parser(
        "plot",
        help="draw figures of a result",
        description="Write PNG figures of a saved result: temperature against element "
        "number and 3D maps at the paper's six instants, temperature histories, and bond "
        "figures (bond time per kind, against layer, a map of the weakest contacts).",
    )
    plot.add_argument("result", metavar="OUT.nc")
    plot.add_argument("-o", "--output", required=True, metavar="DIR", help="directory for PNGs")
    plot.add_argument(
        "--summary",
        metavar="NAME",
        help="a sweep's summary to map (default: healing_p5 and healed_fraction)",
    )
    plot.add_argument(
        "--kind", default="interlayer", help="a sweep's contact kind for per-kind summaries"
    )
    _export_parsers(sub)
    _sweep_parser(sub)
    _calibrate_parser(sub)
    _optimize_parser(sub)
    return parser


def _part_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("gcode", nargs="?", metavar="PART.gcode", help="a sliced G-code file")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--dataset", type=int, choices=(1, 2, 3), help="a Table 2 dataset instead")
    which.add_argument("--layers", type=int, help="a rectangle instead (with --rows, --columns)")
    p.add_argument("--rows", type=int, help="rows of the rectangle")
    p.add_argument("--columns", type=int, help="columns of the rectangle")


def _calibrate_parser(sub) -> None:  # noqa: ANN001 - argparse's subparsers action
    cal = sub.add_parser(
        "calibrate",
        help="fit parameters to measured temperature histories (thermocouples, IR lines)",
        description="Fit the named parameters (scipy.optimize.least_squares, within bounds) "
        "so that the model's temperatures at the probes match the measured ones; print the "
        "fitted values with 95%% confidence intervals and the residual per probe, write a "
        "parameters TOML for --config and a report for gcode-dem plot.",
    )
    _part_options(cal)
    cal.add_argument(
        "--measured",
        required=True,
        metavar="PROBES.csv",
        help="columns time (s since the first deposition), x, y, z (mm), temperature (K)",
    )
    cal.add_argument("--fit", required=True, metavar="NAME,NAME", help="parameters to fit")
    cal.add_argument(
        "--bounds",
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH",
        help="bounds of a fitted parameter (default: a tenth to ten times its start)",
    )
    cal.add_argument("-o", "--output", required=True, metavar="FIT.toml", help="fitted parameters")
    cal.add_argument(
        "--report", metavar="FIT.nc", help="measured and fitted histories (default: beside -o)"
    )
    cal.add_argument("--max-evaluations", type=int, default=200, metavar="N", help="(200)")
    _shared_options(cal)


def _optimize_parser(sub) -> None:  # noqa: ANN001 - argparse's subparsers action
    opt = sub.add_parser(
        "optimize",
        help="rewrite a G-code file's speeds, dwells, fan and nozzle per layer for strong bonds",
        description="Simulate the print and rewrite, layer by layer, the feed rates of its "
        "extrusions, dwells (G4) between layers, the part fan (M106) and the nozzle "
        "temperature (M104) so that every layer heals onto the one below (--min-healing) and "
        "is not too hot when the next one covers it (--max-temperature-at-cover), in the "
        "shortest print; the written file is read back and simulated to check it. Only F "
        "words and G4/M106/M104 lines differ from the input (and a comment header).",
    )
    opt.add_argument("gcode", metavar="PART.gcode")
    opt.add_argument("-o", "--output", required=True, metavar="OUT.gcode", help="rewritten file")
    opt.add_argument(
        "--min-healing",
        type=float,
        default=0.8,
        metavar="H",
        help="lowest 5th percentile of each layer's interlayer healing, 0..1 (0.8)",
    )
    opt.add_argument(
        "--max-temperature-at-cover",
        type=float,
        metavar="K",
        help="hottest a layer may be when the next one covers it, K (default: the material's "
        "max_cover_temperature, PLA 363.15 K = 90 C)",
    )
    opt.add_argument(
        "--cover-percentile",
        type=float,
        default=95.0,
        metavar="P",
        help="of each layer's elements, the percentile held to that bound (95; 100: all)",
    )
    opt.add_argument(
        "--levers", default="speed,fan,nozzle,dwell", metavar="L,L", help="(speed,fan,nozzle,dwell)"
    )
    opt.add_argument("--min-speed", type=float, default=20.0, metavar="MM/S", help="(20)")
    opt.add_argument("--max-speed", type=float, default=300.0, metavar="MM/S", help="(300)")
    opt.add_argument(
        "--layers",
        default="2:-1",
        metavar="FIRST:LAST",
        help="layers to change and hold to the bounds (2:-1, all but the first; -1 the last)",
    )
    opt.add_argument(
        "--features",
        metavar="NAME,NAME",
        help="only these features' (;TYPE: tags) feed rates are scaled (default: all)",
    )
    opt.add_argument("--priority", choices=("quality", "speed"), default="quality")
    opt.add_argument("--max-time-increase", metavar="PERCENT", help="e.g. 20%% (default: no limit)")
    opt.add_argument("--max-simulations", type=int, default=20, metavar="N", help="(20)")
    opt.add_argument("--report", metavar="REPORT.nc", help="per-layer report for gcode-dem plot")
    opt.add_argument(
        "--no-check", action="store_true", help="do not re-read and simulate the written file"
    )
    opt.add_argument("--quiet", action="store_true", help="no progress lines")
    _shared_options(opt)


def _sweep_parser(sub) -> None:  # noqa: ANN001 - argparse's subparsers action
    sweep = sub.add_parser(
        "sweep",
        help="simulate a part over a grid of parameter values (process window), on Dask",
        description="Run the same toolpath for every combination of the varied parameters "
        "(any parameter, and speed_factor, which scales the feed rates) on a dask.distributed "
        "cluster: a local one with a worker process per core, or any cluster (--scheduler). "
        "Writes one NetCDF file: a dimension per varied parameter and per run the healing and "
        "bond-time statistics per contact kind, the healed fraction, reheat peak, print "
        "time, wall time, energy balance and the run's error if it failed.",
    )
    _part_options(sweep)
    sweep.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="NAME=A:B:STEP|V1,V2",
        help="a varied parameter: a range A to B inclusive, or a list (repeatable: a grid)",
    )
    sweep.add_argument(
        "--table",
        metavar="RUNS.csv",
        help="combinations instead: a CSV file with a header of parameter names and a row per run",
    )
    sweep.add_argument("-o", "--output", required=True, metavar="WINDOW.nc", help="the summary")
    sweep.add_argument(
        "--healed",
        type=float,
        default=0.9,
        metavar="H",
        help="healing threshold of healed_fraction (0.9)",
    )
    sweep.add_argument(
        "--keep-runs",
        metavar="DIR",
        help="keep every run's NetCDF here; runs whose results are there are not repeated",
    )
    sweep.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler (tcp://host:8786) instead of a local cluster",
    )
    sweep.add_argument("--workers", type=int, metavar="N", help="local workers (one per core)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    _shared_options(sweep)


def _export_parsers(sub) -> None:  # noqa: ANN001 - argparse's subparsers action
    export = sub.add_parser(
        "export",
        help="write a result for ParaView (.xdmf, .pvd, .vtu) or a 3D viewer (.ply, .glb)",
        description="Export a saved result. .xdmf (or .xmf): ParaView time series of bead "
        "boxes and contact lines, temperatures referenced in the result, not copied. "
        ".pvd: the same as one .vtu per frame (small parts). .vtu: one frame. .ply, .glb, "
        ".gltf: a mesh of bead boxes (or with --points a point cloud) coloured by one "
        "quantity, its colour bar range in the file's metadata.",
    )
    export.add_argument("result", metavar="OUT.nc")
    export.add_argument("-o", "--output", required=True, metavar="FILE", help="file to write")
    export.add_argument(
        "--quantity",
        help="meshes: what colours them: temperature (default), time_above_tg, "
        "reheat_peak_temperature, deposition_time, layer, healing, bond_time (healing and "
        "bond time: each element's weakest contact)",
    )
    export.add_argument(
        "--time",
        type=float,
        metavar="SECONDS",
        help="one frame (.vtu, meshes): the frame nearest this time (default: end of printing)",
    )
    export.add_argument("--points", action="store_true", help="meshes: a point per element")
    export.add_argument(
        "--every", type=int, default=1, metavar="K", help="time series: every K-th frame"
    )
    export.add_argument(
        "--copy", action="store_true", help=".xdmf: copy the temperatures into the .h5 file"
    )

    view = sub.add_parser(
        "view",
        help="write one self-contained HTML page of a result",
        description="A page that opens in any browser without a network: the part in 3D "
        "coloured by temperature with a time slider, per-element and per-contact results, "
        "histories of picked elements. Big parts are decimated (every k-th element).",
    )
    view.add_argument("result", metavar="OUT.nc")
    view.add_argument("-o", "--output", required=True, metavar="PAGE.html", help="page to write")
    view.add_argument(
        "--max-points", type=int, default=30_000, metavar="N", help="elements drawn (30000)"
    )
    view.add_argument(
        "--max-frames", type=int, default=150, metavar="N", help="frames on the slider (150)"
    )


def _parameters(args: argparse.Namespace) -> Parameters:
    from .config import read_toml

    params = Parameters()
    table = dict(read_toml(args.config)) if args.config else {}
    if args.material:
        if "material" in table:
            raise GcodeDemError(f"--material and {args.config}'s material: give the material once")
        table = {"material": args.material, **table}
    if table:
        params = params.with_overrides(table)  # (a material first, then the values with it)
    if args.set:
        sets = dict(parse_assignment(s) for s in args.set)
        # a temperature given on the command line overrides the file's
        for quantity in ("deposition_temperature", "plate_temperature"):
            if quantity in sets and f"{quantity}_from_file" not in sets:
                sets[f"{quantity}_from_file"] = "false"
        params = params.with_overrides(sets)
    overrides: dict[str, float] = {}
    if args.output_interval is not None:
        overrides["output_interval_printing"] = args.output_interval
        overrides["output_interval_cooling"] = args.output_interval
    if args.cooldown is not None:
        overrides["cooldown"] = args.cooldown
    return params.with_overrides(overrides) if overrides else params


def _cmd_rectangle(args: argparse.Namespace) -> int:
    import numpy as np

    from .simulation import build_model, run_to_file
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
    with _progress(args, model) as (progress, log):
        # (the summary needs no xarray)
        result = run_to_file(model, args.output, progress, resume=args.resume, log=log)
    wall = time.perf_counter() - start
    a, at_end = result.attrs, result.print_end_frame
    print(
        f"{label}: {len(model.elements)} elements, {a['end_time']:.1f} s simulated "
        f"({a['n_steps']} steps), wall {wall:.2f} s "
        f"(stepping {a['stepping_wall_time']:.2f} s), at print end "
        f"{np.nanmin(at_end):.1f}-{np.nanmax(at_end):.1f} K, "
        f"energy balance error {a['energy_balance_relative_error']:.1e} -> {args.output}"
    )
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .gcode import read_gcode_report
    from .simulation import build_model, run_to_file

    params = _parameters(args)
    start = time.perf_counter()
    toolpath, report = read_gcode_report(args.gcode, params)
    read_wall = time.perf_counter() - start
    model = build_model(toolpath, params)
    with _progress(args, model) as (progress, log):
        a = run_to_file(model, args.output, progress, resume=args.resume, log=log).attrs
    wall = time.perf_counter() - start
    ignored = ", ".join(f"{k} x{v}" for k, v in sorted(report.ignored.items())) or "none"
    print(
        f"read {args.gcode}: {report.lines} lines, {report.moves} moves "
        f"({report.extrusion_moves} extruding, {report.arcs} arcs) in {read_wall:.2f} s"
    )
    print(f"ignored commands: {ignored}")
    for w in report.warnings:
        print(f"warning: {w}")
    print(
        f"{len(model.elements)} elements on {toolpath.n_layers} layers, print time "
        f"{a['print_end_time']:.1f} s, simulated {a['end_time']:.1f} s "
        f"({a['n_steps']} steps of <= {model.time_step * 1e3:.2f} ms), wall {wall:.2f} s, "
        f"energy balance error {a['energy_balance_relative_error']:.1e} -> {args.output}"
    )
    return 0


@contextlib.contextmanager
def _progress(args: argparse.Namespace, model) -> Iterator[tuple]:  # noqa: ANN001 - a Model
    """A progress bar on a terminal; elsewhere (batch jobs, clusters, CI) a plain line
    every 30 s on stderr; nothing with ``--quiet``."""
    if args.quiet:
        yield None, None
        return
    if not sys.stderr.isatty():
        yield None, sys.stderr
        return
    from tqdm import tqdm

    from .simulation import TimeLeft

    end = float(model.schedule.end)
    # tqdm's own estimate assumes a constant rate: the time left is TimeLeft's instead
    bar = tqdm(
        total=round(end, 1),
        unit="s sim",
        desc="simulating",
        mininterval=0.5,
        delay=1.0,
        file=sys.stderr,
        bar_format=(
            "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s sim [{elapsed}{postfix}]"
        ),
    )
    time_left = TimeLeft(model)
    start = time.perf_counter()

    def update(t: float) -> None:
        bar.set_postfix_str(time_left.text(t, time.perf_counter() - start), refresh=False)
        bar.update(round(t, 1) - bar.n)

    try:
        yield update, None
    finally:
        bar.close()


def _fmt_time(seconds: float | None) -> str:
    if seconds is None:
        return "not in file"
    h, rem = divmod(int(round(seconds)), 3600)
    m, s = divmod(rem, 60)
    return (f"{h}h {m:02d}m {s:02d}s" if h else f"{m}m {s:02d}s") + f" ({seconds:.0f} s)"


def _cmd_inspect(args: argparse.Namespace) -> int:
    import numpy as np

    from .elements import place_elements
    from .gcode import read_gcode_report

    params = _parameters(args)
    toolpath, r = read_gcode_report(args.gcode, params)
    el = place_elements(toolpath)
    ext = toolpath.extruding
    length = toolpath.move_length
    mm = 1e3
    print(f"file: {args.gcode}")
    print(
        f"lines: {r.lines}, moves: {r.moves} ({r.extrusion_moves} extruding, {r.arcs} arcs "
        f"split into chords), flavor: {r.flavor or 'not stated'}"
    )
    lo, hi = r.extents_mm
    print(
        f"extrusion extents (mm): x {lo[0]:.2f}..{hi[0]:.2f}, y {lo[1]:.2f}..{hi[1]:.2f}, "
        f"z {lo[2]:.2f}..{hi[2]:.2f}"
    )
    kind = " (sequential: Z goes down between objects)" if r.sequential else ""
    kind += " (spiral vase: Z rises while extruding)" if r.spiral else ""
    heights = toolpath.layer_height * mm
    print(f"layers: {toolpath.n_layers}{kind}, heights {heights.min():.3f}..{heights.max():.3f} mm")
    if args.layers or toolpath.n_layers <= 12:
        z_top = np.cumsum(heights)
        counts = np.bincount(el.layer, minlength=toolpath.n_layers + 1)[1:]
        lay_len = np.bincount(
            toolpath.layer[ext], weights=length[ext], minlength=toolpath.n_layers + 1
        )[1:]
        for i in range(toolpath.n_layers):
            print(
                f"  layer {i + 1:4d}: z {z_top[i]:8.3f} mm, height {heights[i]:.3f} mm, "
                f"{lay_len[i] * mm:9.1f} mm extruded, {counts[i]:6d} elements"
            )
    vol = toolpath.volume.sum() * 1e9
    if r.volumetric:
        fil = "E is volume (UltiGCode)"
    else:
        fil = f"filament {r.filament_diameter:g} mm ({r.filament_diameter_source})"
    print(f"extrusion: {length[ext].sum() * mm:.1f} mm of path, {vol:.1f} mm^3 ({fil})")
    print(f"elements: {len(el)} at layer-height spacing")
    print(
        f"print time: by feed rate {_fmt_time(r.time_feedrate)}, with acceleration "
        f"{_fmt_time(r.time_acceleration)}, slicer estimate {_fmt_time(r.header_time)}"
    )
    feed = toolpath.feed_rate[ext] * mm
    if len(feed):
        pct = np.percentile(feed, [5, 50, 95])
        print(f"extrusion feed rate: 5%/50%/95% = {pct[0]:.0f}/{pct[1]:.0f}/{pct[2]:.0f} mm/s")
    nozzle = ", ".join(f"{t:g}" for t in dict.fromkeys(r.nozzle_temperatures)) or "none"
    bed = ", ".join(f"{t:g}" for t in dict.fromkeys(r.plate_temperatures)) or "none"
    print(f"temperatures (C): nozzle {nozzle}; bed {bed}")
    print(f"fan: {r.fan_commands} M106/M107 commands, at most {r.fan_max * 100:.0f}%")
    used = ", ".join(f"{k} x{v}" for k, v in sorted(r.commands.items()))
    print(f"commands: {used}")
    ignored = ", ".join(f"{k} x{v}" for k, v in sorted(r.ignored.items())) or "none"
    print(f"ignored: {ignored}")
    for w in r.warnings:
        print(f"warning: {w}")
    return 0


_STAT_COLUMNS = ("count", "mean", "median", "p5")


def _cmd_bonds(args: argparse.Namespace) -> int:
    from .bonds import bond_summary
    from .dataset import open_result

    if args.weakest < 0:
        raise GcodeDemError("--weakest must not be negative")
    with open_result(args.result) as ds:
        _say_if_partial(args.result, ds)
        if "contact_bond_time" not in ds:
            raise GcodeDemError(f"{args.result}: no bond results (written by an older gcode-dem?)")
        if ds.attrs.get("track_bonds", 1) in (0, "false", False):
            raise GcodeDemError(f"{args.result}: simulated with track_bonds=false")
        s = bond_summary(ds, weakest=args.weakest)
    thr = s["threshold_K"]
    head = (
        f"{'':<14} {'count':>7} | {'bond time (s): mean':>19} {'median':>8} {'5th pct':>8} "
        f"| {'healing: mean':>13} {'median':>7} {'5th pct':>7}"
    )

    def row(label: str, st: dict) -> str:
        b, h = st["bond_time"], st["healing"]
        return (
            f"{label:<14} {b['count']:>7} | {b['mean']:>19.3f} {b['median']:>8.3f} "
            f"{b['p5']:>8.3f} | {h['mean']:>13.3f} {h['median']:>7.3f} {h['p5']:>7.3f}"
        )

    print(f"bonds of {args.result}: time above {thr:.2f} K and degree of healing per contact")
    print(head)
    for kind, st in s["by_kind"].items():
        print(row(kind, st))
    print("\nby layer (of the later element)")
    print(head)
    for layer, st in s["by_layer"].items():
        print(row(f"layer {layer}", st))
    if s["weakest"]:
        print(f"\nweakest {len(s['weakest'])} contacts (least healed, then shortest bond time)")
        print(
            f"{'contact':>8} {'kind':<13} {'layer':>5} {'x (mm)':>8} {'y (mm)':>8} "
            f"{'z (mm)':>7} {'bond time (s)':>13} {'healing':>7} {'peak (K)':>8}"
        )
        for w in s["weakest"]:
            print(
                f"{w['contact']:>8} {w['kind']:<13} {w['layer']:>5} {w['x'] * 1e3:>8.2f} "
                f"{w['y'] * 1e3:>8.2f} {w['z'] * 1e3:>7.2f} {w['bond_time']:>13.3f} "
                f"{w['healing']:>7.3f} {w['peak']:>8.1f}"
            )
    if args.csv:
        _write_bonds_csv(Path(args.csv), s)
        print(f"\n-> {args.csv}")
    return 0


def _write_bonds_csv(path: Path, s: dict) -> None:
    import csv

    from .atomic import atomic_path
    from .errors import OutputError

    stats = [f"{q}_{c}" for q in ("bond_time_s", "healing") for c in _STAT_COLUMNS]
    columns = ["table", "key", *stats, "kind", "layer", "x_m", "y_m", "z_m", "peak_K"]
    try:
        with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
            out = csv.writer(f)
            out.writerow(columns)
            for table, groups in (("kind", s["by_kind"]), ("layer", s["by_layer"])):
                for key, st in groups.items():
                    values = [st[q][c] for q in ("bond_time", "healing") for c in _STAT_COLUMNS]
                    out.writerow([table, key, *values, "", "", "", "", "", ""])
            for w in s["weakest"]:
                blank = [""] * len(stats)
                blank[stats.index("bond_time_s_mean")] = w["bond_time"]
                blank[stats.index("healing_mean")] = w["healing"]
                out.writerow(
                    [
                        "weakest",
                        w["contact"],
                        *blank,
                        w["kind"],
                        w["layer"],
                        w["x"],
                        w["y"],
                        w["z"],
                        w["peak"],
                    ]
                )
    except GcodeDemError:
        raise
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None


def _say_if_partial(path: str, ds) -> None:  # noqa: ANN001 - an xarray Dataset
    if int(ds.attrs.get("complete", 1)) == 0:
        reached, end = ds.attrs["simulated_time"], ds.attrs["end_time"]
        print(
            f"gcode-dem: {path} is a partial result: the run has not ended; frames up to its "
            f"last checkpoint, t = {reached:.1f} of {end:.1f} s (go on with --resume)",
            file=sys.stderr,
        )


def _cmd_plot(args: argparse.Namespace) -> int:
    from .dataset import open_result
    from .plotting import plot_result

    with open_result(args.result) as ds:
        kind = ds.attrs.get("gcode_dem_result")
        if kind == "sweep":
            from .plotting import plot_sweep

            paths = plot_sweep(ds, Path(args.output), args.summary, args.kind)
        elif kind == "calibration":
            from .plotting import plot_calibration

            paths = plot_calibration(ds, Path(args.output))
        elif kind == "optimization":
            from .plotting import plot_optimization

            paths = plot_optimization(ds, Path(args.output))
        elif args.summary:
            raise GcodeDemError(f"{args.result}: --summary is for a sweep's result")
        else:
            _say_if_partial(args.result, ds)
            paths = plot_result(ds, Path(args.output))
    print(f"wrote {len(paths)} figures to {args.output}: " + ", ".join(p.name for p in paths))
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .export import Result, export

    with Result(args.result) as r:
        _say_if_partial(args.result, r.ds)
        options = {"quantity": args.quantity, "time": args.time, "points": args.points}
        paths = export(r, args.output, **options, every=args.every, copy=args.copy)
        sizes = f"{r.n_elements} elements, {r.n_contacts} contacts, {len(r.times)} frames"
    print(f"wrote {', '.join(map(str, paths))} ({sizes})")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from .export import Result
    from .view import Budget, view

    budget = Budget(max_points=args.max_points, max_frames=args.max_frames)
    with Result(args.result) as r:
        _say_if_partial(args.result, r.ds)
        shown = view(r, args.output, budget)
    every = f", every {shown['every']}th" if shown["every"] > 1 else ""
    print(
        f"wrote {args.output}: {shown['elements_shown']} of {shown['elements']} elements"
        f"{every}, {shown['frames_shown']} of {shown['frames']} frames"
    )
    return 0


def _part_source(args: argparse.Namespace, params: Parameters):  # noqa: ANN202 - a Toolpath
    from .toolpath import paper_dataset, rectangle

    given = [args.gcode is not None, args.dataset is not None, args.layers is not None]
    if sum(given) != 1:
        raise GcodeDemError(f"{args.command} needs one part: PART.gcode, --dataset N or --layers L")
    if args.dataset is not None:
        return paper_dataset(args.dataset, params)
    if args.layers is not None:
        if args.rows is None or args.columns is None:
            raise GcodeDemError("--layers needs --rows and --columns")
        return rectangle(args.layers, args.rows, args.columns, params)
    from .gcode import read_gcode

    return read_gcode(args.gcode, params)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .dataset import save
    from .sweep import Plan, iter_failed, parse_vary, read_table, sweep

    if bool(args.vary) == bool(args.table):
        raise GcodeDemError("sweep needs --vary NAME=VALUES (repeatable) or --table RUNS.csv")
    plan = read_table(args.table) if args.table else Plan(axes=tuple(map(parse_vary, args.vary)))
    if args.workers is not None and args.workers < 1:
        raise GcodeDemError("--workers must be at least 1")
    if args.scheduler and args.workers:
        raise GcodeDemError("--workers is for the local cluster, not with --scheduler")
    params = _parameters(args)
    toolpath = _part_source(args, params)
    _check_writable(Path(args.output))  # (before the runs, not after them)
    client = _connect(args.scheduler) if args.scheduler else None
    start = time.perf_counter()
    try:
        window = sweep(
            toolpath,
            plan,
            params,
            client=client,
            healed=args.healed,
            keep_runs=args.keep_runs,
            workers=args.workers,
            progress=not args.quiet,
        )
    finally:
        if client is not None:
            client.close()
    save(window, args.output)
    wall = time.perf_counter() - start
    a = window.attrs
    print(
        f"sweep of {toolpath.source}: {a['runs']} runs over {', '.join(plan.names)}, "
        f"{a['failed_runs']} failed, wall {wall:.1f} s -> {args.output}"
    )
    for combo, error in iter_failed(window):
        print(f"failed: {combo}: {error}")
    return 0


def _check_writable(path: Path) -> None:
    import os

    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise GcodeDemError(f"{path}: directory {directory} does not exist")
    if path.is_dir():
        raise GcodeDemError(f"{path}: is a directory")
    if not os.access(directory, os.W_OK):
        raise GcodeDemError(f"{path}: cannot write in {directory}")


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .calibration import calibrate, parse_bounds, read_measurements, rms

    fit = [n.strip() for n in args.fit.split(",") if n.strip()]
    bounds = parse_bounds(args.bounds)
    if args.max_evaluations < 1:
        raise GcodeDemError("--max-evaluations must be at least 1")
    output = Path(args.output)
    report = Path(args.report) if args.report else output.with_suffix(".nc")
    for path in (output, report):
        _check_writable(path)
    params = _parameters(args)
    probes = read_measurements(args.measured)
    toolpath = _part_source(args, params)
    counter = (
        None
        if not sys.stderr.isatty()
        else (lambda n: print(f"\rsimulation {n}", end="", file=sys.stderr, flush=True))
    )
    result = calibrate(
        toolpath,
        probes,
        fit,
        params,
        bounds=bounds,
        max_evaluations=args.max_evaluations,
        progress=counter,
    )
    if counter:
        print(file=sys.stderr)
    result.to_toml(output)
    from .dataset import save

    save(result.to_dataset(), report)
    print(
        f"calibration of {toolpath.source} to {args.measured}: {len(probes)} probes, "
        f"{result.evaluations} simulations, wall {result.wall_time:.1f} s ({result.message})"
    )
    print(f"{'parameter':<32} {'start':>12} {'fitted':>12} {'95% interval':>27}")
    for name, x0, x, (lo, hi) in zip(
        result.names, result.initial, result.values, result.interval, strict=True
    ):
        print(f"{name:<32} {x0:>12.6g} {x:>12.6g}   [{lo:>11.6g}, {hi:>11.6g}]")
    print(f"{'probe':<36} {'samples':>7} {'RMS before (K)':>15} {'after (K)':>10}")

    for p, before, after in zip(probes, result.before, result.fitted, strict=True):
        print(
            f"{p.label:<36} {len(p.time):>7} {rms(before - p.temperature):>15.3f} "
            f"{rms(after - p.temperature):>10.3f}"
        )
    print(f"-> {output} (use with --config), {report} (gcode-dem plot)")
    return 0


def _cmd_optimize(args: argparse.Namespace) -> int:
    from .optimize import Goal, optimize, parse_fraction, parse_layers, parse_levers

    output = Path(args.output)
    if output.exists() and Path(args.gcode).exists() and output.samefile(args.gcode):
        raise GcodeDemError(f"{output}: is the input file; write the rewritten file elsewhere")
    for path in (output, *([Path(args.report)] if args.report else [])):
        _check_writable(path)
    features = tuple(f.strip() for f in args.features.split(",")) if args.features else None
    goal = Goal(
        min_healing=args.min_healing,
        max_cover_temperature=args.max_temperature_at_cover,
        cover_percentile=args.cover_percentile,
        levers=parse_levers(args.levers),
        min_speed=args.min_speed * 1e-3,
        max_speed=args.max_speed * 1e-3,
        layers=parse_layers(args.layers),
        features=features,
        priority=args.priority,
        max_time_increase=parse_fraction(args.max_time_increase)
        if args.max_time_increase
        else None,
        max_simulations=args.max_simulations,
    )
    params = _parameters(args)
    say = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    result = optimize(
        args.gcode,
        output,
        goal=goal,
        params=params,
        report=args.report,
        verify=not args.no_check,
        progress=say,
    )
    print(result.summary())
    print(f"-> {output}" + (f", {args.report} (gcode-dem plot)" if args.report else ""))
    if not result.met:  # (written all the same: the closest plan; scripts can tell)
        print(
            f"gcode-dem: {len(result.unfixed())} layer(s) cannot meet the bounds with these "
            f"levers; {output} is the closest plan found",
            file=sys.stderr,
        )
        return EXIT_UNMET
    return 0


def _connect(address: str):  # noqa: ANN202 - a dask.distributed Client
    try:
        from dask.distributed import Client
    except ImportError:
        raise GcodeDemError(
            "sweeps need dask.distributed: pip install 'gcode-dem[sweep]'"
        ) from None
    try:
        return Client(address, timeout="5s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise GcodeDemError(f"--scheduler {address}: cannot connect ({exc})") from None


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handlers = {
        "rectangle": _cmd_rectangle,
        "simulate": _cmd_simulate,
        "inspect": _cmd_inspect,
        "bonds": _cmd_bonds,
        "plot": _cmd_plot,
        "export": _cmd_export,
        "view": _cmd_view,
        "sweep": _cmd_sweep,
        "calibrate": _cmd_calibrate,
        "optimize": _cmd_optimize,
    }
    from .checkpoint import Interrupted

    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001, ANN202
        print(f"gcode-dem: warning: {message}", file=sys.stderr)

    warnings.showwarning = show
    try:
        return handlers[args.command](args)
    except GcodeDemError as exc:
        print(f"gcode-dem: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Interrupted as exc:
        words = list(sys.argv[1:] if argv is None else argv)
        again = shlex.join(["gcode-dem", *words, *([] if "--resume" in words else ["--resume"])])
        print(
            f"gcode-dem: interrupted ({exc}); checkpoint written to {exc.directory}; "
            f"go on with: {again}",
            file=sys.stderr,
        )
        return exc.exit_status
    except KeyboardInterrupt:
        print("gcode-dem: interrupted; no output written", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
