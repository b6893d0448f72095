"""Rewrite a G-code file for strong bonds: feed rates, dwells, fan and nozzle per layer.

>>> result = gd.optimize("part.gcode", "part_opt.gcode", min_healing=0.8)  # doctest: +SKIP

Every layer must heal onto the one below (5th percentile of its interlayer healing at
least ``min_healing``) and be no hotter than ``max_cover_temperature`` when the next one
covers it. The search (:mod:`.search`) simulates the whole print, moves every layer's
levers by a local model of how its metrics answer them, and simulates again; the file it
writes (:mod:`.plan`, :mod:`gcode_dem.gcode.rewrite`) differs from the input only in F
words, inserted or changed G4/M106/M104 lines and a comment header, and is read back and
simulated once more to check it meets the bounds. docs/optimize.md says how and why.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import GcodeDemError
from ..parameters import Parameters
from .goal import LEVERS, Goal, parse_fraction, parse_layers, parse_levers
from .layers import LayerMetrics, layer_metrics
from .plan import LayerClock, Plan, Source
from .search import Search, Trial, Verdict

if TYPE_CHECKING:
    import xarray as xr

__all__ = [
    "LEVERS",
    "Goal",
    "Optimized",
    "Plan",
    "optimize",
    "parse_fraction",
    "parse_layers",
    "parse_levers",
]


@dataclass
class Optimized:
    """What :func:`optimize` did: the plan, each layer's metrics before and after, whether
    the written file was checked, which layers could not be fixed by which lever."""

    source: str
    output: Path | None
    goal: Goal
    bounds: tuple[float, float]  # (min healing, max cover temperature K)
    plan: Plan
    before: LayerMetrics
    after: LayerMetrics
    verdict_before: Verdict
    verdict_after: Verdict
    verified: bool | None  # the written file re-simulated meets the bounds (None: not run)
    simulations: int
    wall_time: float
    limits: dict[tuple[int, str], list[str]]  # (layer, bound) -> levers that ran out
    layer_range: tuple[int, int]

    @property
    def met(self) -> bool:
        return self.verdict_after.ok

    def unfixed(self) -> dict[int, list[str]]:
        """Layer -> what it misses and the levers that ran out."""
        out: dict[int, list[str]] = {}
        v = self.verdict_after
        for k in np.flatnonzero(v.cover | v.healing):
            layer = int(k) + 1
            what = []
            if v.cover[k]:
                what.append(f"{self.after.cover_temperature[k] - 273.15:.1f} C at cover")
            if v.healing[k]:
                what.append(f"healing p5 {self.after.healing_p5[k]:.3f}")
            reasons = []
            if v.cover[k]:
                reasons += self.limits.get((layer, "cover"), [])
            if v.healing[k]:
                reasons += self.limits.get((layer, "healing"), [])
            out[layer] = what + reasons
        return out

    def summary(self) -> str:
        """The report as text (what the CLI prints)."""
        from .report import summary

        return summary(self)

    def to_dataset(self) -> xr.Dataset:
        from .report import to_dataset

        return to_dataset(self)


def optimize(
    source: str | Path,
    output: str | Path | None = None,
    *,
    goal: Goal | None = None,
    params: Parameters | None = None,
    report: str | Path | None = None,
    verify: bool = True,
    progress: Any = None,
    **options: Any,
) -> Optimized:
    """Optimize a G-code file's per-layer feed rates, dwells, fan and nozzle.

    Parameters
    ----------
    source : path
        The sliced G-code file.
    output : path, optional
        Where to write the rewritten file (written only once complete); None: nothing
        written (the plan and its metrics are returned).
    goal : Goal, optional
        Bounds, levers and limits; or give its fields as keywords (``min_healing=0.8``,
        ``max_cover_temperature=363.15``, ``levers=("speed", "dwell")``, ``min_speed``
        and ``max_speed`` in m/s, ``layers=(2, -1)``, ``priority="speed"``,
        ``max_time_increase=0.2``, ``features=("Solid infill",)``, ``max_simulations``).
    params : Parameters, optional
        Material and model (Table 1 by default); its material sets the default cover
        bound and the nozzle window.
    report : path, optional
        Also save the per-layer report as NetCDF (``gcode-dem plot`` draws it).
    verify : bool
        Read the written file back and simulate it once more (counted in the budget).
    progress : callable, optional
        Called with a line of text after each simulation.
    """
    if goal is None:
        goal = Goal(**_goal_options(options))
    elif options:
        raise GcodeDemError("give either goal= or its fields as keywords, not both")
    params = dataclasses.replace(params or Parameters(), track_bonds=True)
    if "nozzle" in goal.levers and not params.deposition_temperature_from_file:
        raise GcodeDemError(
            "the nozzle lever needs the file's temperatures: deposition_temperature_from_file "
            "is off (a deposition temperature given with --set turns it off); drop it or "
            "leave 'nozzle' out of --levers"
        )
    start = time.perf_counter()
    src = Source(source, params)
    first, last = goal.layer_range(src.n_layers)
    bounds = (
        goal.min_healing,
        goal.max_cover_temperature or params.max_cover_temperature,
    )
    clock = _clock(src, goal)
    evaluate = _Evaluator(src, clock, params, goal.cover_percentile)
    search = Search(
        goal,
        clock,
        evaluate,
        bounds,
        (params.nozzle_temperature_min, params.nozzle_temperature_max),
        params.ambient_temperature,
        progress=progress,
    )
    budget = goal.max_simulations - (1 if verify and output is not None else 0)
    best = search.run(max(budget, 1))
    result = Optimized(
        source=src.name,
        output=Path(output) if output is not None else None,
        goal=goal,
        bounds=bounds,
        plan=best.plan,
        before=search.trials[0].metrics,
        after=best.metrics,
        verdict_before=search.verdict(search.trials[0].metrics),
        verdict_after=search.verdict(best.metrics),
        verified=None,
        simulations=len(search.trials),
        wall_time=0.0,
        limits=search.limits,
        layer_range=(first, last),
    )
    if output is not None:
        from ..atomic import atomic_path
        from .report import header

        data = src.write(best.plan, clock, header(result))
        with atomic_path(Path(output)) as tmp:
            tmp.write_bytes(data)
        if verify:
            check = evaluate.file(Path(output))
            result.simulations += 1
            result.verified = search.verdict(check.metrics).ok
            result.after = check.metrics
            result.verdict_after = search.verdict(check.metrics)
            if progress is not None:
                progress(f"check: {output} re-read and simulated ({check.wall:.1f} s)")
    result.wall_time = time.perf_counter() - start
    if report is not None:
        from ..dataset import save

        save(result.to_dataset(), Path(report))
    return result


def _goal_options(options: dict[str, Any]) -> dict[str, Any]:
    known = {f.name for f in dataclasses.fields(Goal)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise GcodeDemError(
            f"optimize() got an unknown option {unknown[0]!r} "
            f"(the options: {', '.join(sorted(known))})"
        )
    out = dict(options)
    for name in ("levers", "features"):
        if isinstance(out.get(name), list):
            out[name] = tuple(out[name])
    if isinstance(out.get("layers"), list):
        out["layers"] = tuple(out["layers"])
    return out


def _clock(src: Source, goal: Goal) -> LayerClock:
    tp = src.toolpath
    scaled = tp.extruding.copy()
    if goal.features is not None:
        names = tp.feature_names
        unknown = [f for f in goal.features if f not in names]
        if unknown:
            known = ", ".join(names) if names else "none: the file has no ;TYPE: tags"
            raise GcodeDemError(
                f"{src.name}: no feature {unknown[0]!r} in the file (its features: {known})"
            )
        codes = [names.index(f) for f in goal.features]
        scaled &= np.isin(tp.feature, codes)
    return LayerClock(tp, src.spans, scaled, (goal.min_speed, goal.max_speed))


class _Evaluator:
    """Writes a plan, reads it back, simulates it (no frames kept): a :class:`Trial`."""

    def __init__(self, src: Source, clock: LayerClock, params: Parameters, percentile: float):
        self.src, self.clock, self.params, self.percentile = src, clock, params, percentile

    def __call__(self, plan: Plan) -> Trial:
        start = time.perf_counter()
        buf = self.src.write(plan, self.clock, [])
        return self._simulate(plan, self.src.read(buf), start)

    def file(self, path: Path) -> Trial:
        from ..gcode import read_gcode

        start = time.perf_counter()
        toolpath = read_gcode(path, self.params)
        return self._simulate(None, toolpath, start)

    def _simulate(self, plan, toolpath, start) -> Trial:  # noqa: ANN001
        from ..contacts import KINDS
        from ..simulation import build_model, run_without_frames

        model = build_model(toolpath, self.params)
        _, _, cv = run_without_frames(model)
        c = model.contacts
        contacts = {
            "first": c.first.astype(np.int64),
            "second": c.second.astype(np.int64),
            "interlayer": c.kind == KINDS.index("interlayer"),
            "healing": cv["contact_healing"][0],
            "cover_temperature": cv["contact_cover_temperature"][0],
        }
        metrics = layer_metrics(
            toolpath,
            model.elements.layer,
            model.deposition_temperature,
            contacts,
            self.percentile,
        )
        return Trial(plan, metrics, time.perf_counter() - start)
