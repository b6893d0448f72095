"""The search: whole-print simulations, each layer's levers moved by a local model of how
its metrics answer them (docs/optimize.md, "How it searches").

How hot layer ``l`` is when ``l + 1`` covers it, and how well ``l + 1`` heals onto it,
depend mostly on ``l``'s own time (from its first extrusion to the next layer's), its fan,
the nozzle of ``l`` (cover) or ``l + 1`` (healing), and the times of ``l - 1`` and
``l + 1``. So every layer has two small linear models in those five quantities (times as
``ln(t / t_sliced)``), whose slopes start from a physical prior scaled by the layer's own
baseline and are refitted, by ridge regression towards the prior, to every simulation so
far. After each simulation every layer's levers move at once, from the bottom up, to where
its models meet both bounds (a Jacobi iteration: the next simulation shows what the
neighbours' moves did): full fan first when too hot, then a longer time by a dwell; a
shorter time of the layer below, then a hotter nozzle, when healed too little.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .goal import SPEED_MARGIN_HEALING, SPEED_MARGIN_K, Goal
from .layers import LayerMetrics
from .plan import LayerClock, Plan

#: Largest move of a layer's time (in its logarithm) and nozzle per simulation.
MAX_LOG_STEP = math.log(3.0)
#: Largest move per simulation of a layer that meets its bounds.
MAX_OPTIONAL_STEP = math.log(1.5)
MAX_NOZZLE_STEP = 20.0
#: Smallest change of a nozzle temperature worth writing, K.
MIN_NOZZLE_STEP = 1.0
#: A layer that missed a bound by less than 3 steps aims up to a step further inside it
#: next time, at most the cap: (step, cap) in K for the cover, in healing for the healing.
INTEGRAL = ((1.0, 5.0), (0.01, 0.05))
#: With priority "speed": done when a simulation within the bounds shortened the print
#: by less than this fraction of the best so far.
CONVERGED_TIME = 0.01
#: Simulations without getting closer to the bounds after which the search stops.
STALE_TRIALS = 4
#: Scales of a violation when none can be avoided: the closest plan weighs these equal.
VIOLATION_K = 10.0
VIOLATION_HEALING = 0.1


@dataclass
class Trial:
    """One simulated plan."""

    plan: Plan | None  # (None: the written file's check)
    metrics: LayerMetrics
    wall: float


@dataclass
class Verdict:
    """Which layers miss which bound (within the layers the optimizer may change)."""

    cover: np.ndarray  # (n,) bool, too hot when covered
    healing: np.ndarray  # (n,) bool, healed too little
    excess_K: np.ndarray  # (n,) K above the cover bound (0 if below)
    deficit: np.ndarray  # (n,) below the healing bound (0 if above)

    @property
    def ok(self) -> bool:
        return not (self.cover.any() or self.healing.any())

    def score(self) -> float:
        return float(np.sum(self.excess_K / VIOLATION_K) + np.sum(self.deficit / VIOLATION_HEALING))


@dataclass
class Search:
    """The iteration (see the module docstring)."""

    goal: Goal
    clock: LayerClock
    evaluate: Callable[[Plan], Trial]
    bounds: tuple[float, float]  # (min healing, max cover temperature K)
    window: tuple[float, float]  # nozzle, K
    ambient: float
    trials: list[Trial] = field(default_factory=list)
    limits: dict[tuple[int, str], list[str]] = field(default_factory=dict)
    progress: Callable[[str], None] | None = None
    #: how much further inside each bound each layer aims (see ``_add``): (K, healing)
    extra: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))

    def run(self, budget: int) -> Trial:
        """Simulate the baseline, then improve the plan for up to ``budget`` simulations
        in all; returns the best trial (meeting the bounds in the shortest print, or else
        the closest)."""
        n = len(self.clock.fixed)
        self.first, self.last = self.goal.layer_range(n)
        self.extra = (np.zeros(n), np.zeros(n))
        self._add(self.evaluate(Plan.unchanged(n)))
        best, stale = math.inf, 0
        while len(self.trials) < budget:
            plan = self._next_plan()  # (once per simulation: _done judges it too)
            if self._done(plan):
                break
            score = self.verdict(self.trials[-1].metrics).score()
            best, stale = (score, 0) if score < best - 1e-3 else (best, stale + 1)
            if score > 0 and stale >= STALE_TRIALS:  # (no plan meets the bounds: the closest)
                break
            if _same(plan, self.trials[-1].plan):
                break
            self._add(self.evaluate(plan))
        return self.best()

    def _add(self, trial: Trial) -> None:
        self.trials.append(trial)
        # a layer that missed a bound aims that much further inside it from now on (the
        # neighbours' moves its model does not see: integral action)
        if len(self.trials) > 1:  # (only near a bound: far from it the model leads)
            v = self.verdict(trial.metrics)
            for extra, miss, (step, cap) in zip(
                self.extra, (v.excess_K, v.deficit), INTEGRAL, strict=True
            ):
                near = (miss > 0) & (miss < 3 * step)
                extra[near] = np.minimum(extra[near] + np.minimum(miss[near], step), cap)
        if self.progress is not None:
            v = self.verdict(trial.metrics)
            self.progress(
                f"simulation {len(self.trials)}: print {trial.metrics.print_time:.0f} s, "
                f"{int(v.cover.sum())} layer(s) too hot at cover, {int(v.healing.sum())} "
                f"healed too little ({trial.wall:.1f} s)"
            )

    # ------------------------------------------------------------------ judging
    def in_range(self, n: int) -> np.ndarray:
        layer = np.arange(1, n + 1)
        return (layer >= self.first) & (layer <= self.last)

    def verdict(self, m: LayerMetrics, margin: tuple[float, float] = (0.0, 0.0)) -> Verdict:
        h_min, c_max = self.bounds
        h_t, c_t = min(h_min + margin[0], 1.0), c_max - margin[1]
        ok = self.in_range(m.n_layers)
        excess = np.where(ok, np.nan_to_num(m.cover_temperature - c_t, nan=0.0), 0.0)
        deficit = np.where(ok, np.nan_to_num(h_t - m.healing_p5, nan=0.0), 0.0)
        excess, deficit = np.maximum(excess, 0.0), np.maximum(deficit, 0.0)
        # (a tolerance for the rounding of what is written)
        return Verdict(excess > 1e-6, deficit > 1e-9, excess, deficit)

    def best(self) -> Trial:
        def key(t: Trial) -> tuple:
            v = self.verdict(t.metrics)
            half = self.verdict(t.metrics, tuple(x / 2 for x in self.goal.margins()))
            quality = self.goal.priority == "quality"
            return (not v.ok, v.score(), quality and not half.ok, t.metrics.print_time)

        return min(self.trials, key=key)

    def _done(self, proposed: Plan) -> bool:
        """Whether the latest simulation ends the search (``proposed``: the plan that
        would follow it)."""
        m = self.trials[-1].metrics
        aim = tuple(x / 2 for x in self.goal.margins())
        if not self.verdict(m).ok:
            return False
        if self.goal.priority == "quality" and self.verdict(m, aim).ok:
            return True
        # (within the bounds, not yet by the margin aimed at, or not yet as fast as can
        # be: done when the print got no shorter, or the next plan would hardly differ)
        times = [t.metrics.print_time for t in self.trials if self.verdict(t.metrics).ok]
        if self.goal.priority == "speed" and len(times) >= 2:
            if times[-1] >= (1.0 - CONVERGED_TIME) * min(times[:-1]):
                return True
        return _same(proposed, self.trials[-1].plan, tolerance=0.05)

    # ------------------------------------------------------------------ the step
    def _next_plan(self) -> Plan:
        base, now = self.trials[0].metrics, self.trials[-1].metrics
        plan = self.trials[-1].plan
        n = now.n_layers
        levers = self.goal.levers
        base_time = self.clock.base
        lg_now = np.log(now.layer_time / base.layer_time)
        shortest, longest = self.clock.reach()
        lg_lo = np.log(shortest / base_time) if "speed" in levers else np.zeros(n)
        lg_hi = np.full(n, np.inf) if "dwell" in levers else np.log(longest / base_time)
        if "speed" not in levers:
            lg_hi = np.full(n, np.inf) if "dwell" in levers else np.zeros(n)
        lg, fan, nozzle = lg_now * 0.0, plan.fan.copy(), plan.nozzle.copy()
        v = self.verdict(now)
        fine = ~(v.cover | v.healing)
        dn = now.nozzle - base.nozzle
        ok = self.in_range(n)
        self.limits = {}
        for k in range(n):
            if not ok[k] and not (k + 1 < n and ok[k + 1]):
                continue
            nxt = k + 1 < n and ok[k + 1]
            # (a layer outside the range keeps its time and fan; the nozzle of the next
            # one may still heal onto it)
            d = _Decision(
                self,
                k,
                lg_now=lg_now[k],
                reach=(lg_lo[k], lg_hi[k]) if ok[k] else (0.0, 0.0),
                cover=now.cover_temperature[k] if ok[k] else np.nan,
                healing=now.healing_p5[k + 1] if nxt else np.nan,
                fan=now.fan[k] if ok[k] and "fan" in levers else None,
                dn=dn[k + 1] if nxt else 0.0,
                dn_top=self.window[1] - base.nozzle[k + 1] if nxt and "nozzle" in levers else 0.0,
                below=lg[k - 1] - lg_now[k - 1] if k > 0 else 0.0,
            )
            lg[k], fan_k, dn_next = d.decide()
            # (a layer within its bounds moves in smaller steps, to be faster or nearer the
            # file: the local model is not worth a long jump, and its neighbours feel it)
            step = MAX_OPTIONAL_STEP if fine[k] else MAX_LOG_STEP
            lg[k] = float(np.clip(lg[k], lg_now[k] - step, lg_now[k] + step))
            if fan_k is not None:
                fan[k] = fan_k
            if nxt:
                # (whole degrees, as a slicer writes them)
                nozzle[k + 1] = np.round(base.nozzle[k + 1] + dn_next - 273.15) + 273.15
                if nozzle[k + 1] < base.nozzle[k + 1] + MIN_NOZZLE_STEP:
                    nozzle[k + 1] = np.nan
        lg = self._within_time_budget(lg, base)
        speed, dwell = self._levers_for(lg, base_time)
        return Plan(speed, dwell, fan, nozzle)

    def why(self, layer: int, bound: str, reason: str) -> None:
        """Note that ``layer`` cannot meet ``bound`` ("cover", "healing") for ``reason``."""
        reasons = self.limits.setdefault((layer, bound), [])
        if reason not in reasons:
            reasons.append(reason)

    def _within_time_budget(self, lg: np.ndarray, base: LayerMetrics) -> np.ndarray:
        cap = self.goal.max_time_increase
        if cap is None:
            return lg
        base_time = self.clock.base
        allowed = (1.0 + cap) * base_time.sum()
        if (base_time * np.exp(lg)).sum() <= allowed:
            return lg
        lo, hi = 0.0, 1.0
        for _ in range(40):
            kappa = 0.5 * (lo + hi)
            trial = np.where(lg > 0, lg * kappa, lg)
            lo, hi = (kappa, hi) if (base_time * np.exp(trial)).sum() <= allowed else (lo, kappa)
        for k in np.flatnonzero(lg > 0):
            self.why(k + 1, "cover", "--max-time-increase reached")
        return np.where(lg > 0, lg * lo, lg)

    def _levers_for(self, lg: np.ndarray, base_time: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Feed factor and dwell per layer for layer times ``base_time * exp(lg)``: faster
        by feed rates; slower by a dwell, or by feed rates without the dwell lever (a
        dwell delays the cover of all the layer's elements alike, its last laid and
        hottest too, which slowing the layer alone does not)."""
        target = base_time * np.exp(lg)
        n = len(lg)
        levers = self.goal.levers
        speed = np.ones(n)
        if "speed" in levers:
            factor = self.clock.factor_for(target)
            slower_by_feed = (lg > 0) & ("dwell" not in levers)
            speed = np.where((lg < 0) | slower_by_feed, factor, 1.0)
            speed = np.where(np.abs(lg) < 1e-3, 1.0, speed)
        reached = self.clock.time(speed)
        dwell = np.maximum(target - reached, 0.0) if "dwell" in levers else np.zeros(n)
        dwell = np.where(dwell >= 0.05, np.round(dwell, 3), 0.0)
        dwell[-1] = 0.0  # (nothing covers the last layer)
        return speed, dwell


class _Decision:
    """One layer's levers for the next simulation: its time (log of the factor on its
    baseline time), its fan and the nozzle of the layer above, to meet the aim with a
    margin, else the bounds, else as close to both as its levers reach."""

    def __init__(self, search: Search, k: int, **now: float):  # noqa: ANN003
        self.s, self.k = search, k
        self.lg_now, self.reach = now["lg_now"], now["reach"]
        self.c_now, self.h_now, self.fan_now = now["cover"], now["healing"], now["fan"]
        self.dn, self.dn_top = now["dn"], max(now["dn_top"], 0.0)
        trials, base = search.trials, search.trials[0].metrics
        self.cover = _Model.cover(trials, k, base, search.ambient).slope
        n = base.n_layers
        self.heal = _Model.healing(trials, k, base).slope if k + 1 < n else None
        # (the layer below moves too, decided just before: its effect on this one)
        self.c_now += self.cover[3] * now["below"]
        if self.heal is not None:
            self.h_now += self.heal[3] * now["below"]

    def decide(self) -> tuple[float, float | None, float]:
        """(log time factor, fan or None, nozzle offset of the layer above, K)."""
        goal, k = self.s.goal, self.k
        h_min, c_max = self.s.bounds
        extra_c, extra_h = self.s.extra[0][k], self.s.extra[1][min(k + 1, len(self.s.extra[1]) - 1)]
        for margin in (goal.margins(), (SPEED_MARGIN_HEALING, SPEED_MARGIN_K)):
            h_t = min(h_min + margin[0] + extra_h, 1.0)
            c_t = c_max - margin[1] - extra_c
            choice = self._meet(h_t, c_t)
            if choice is not None:
                return choice
        h_t = min(h_min + SPEED_MARGIN_HEALING + extra_h, 1.0)
        return self._closest(h_t, c_max - SPEED_MARGIN_K - extra_c)

    def _fan(self, c_t: float) -> tuple[float | None, float, float]:
        """Full fan first (free of time) if the layer is too hot: (fan, cover, healing)."""
        c, h = self.c_now, self.h_now
        if self.fan_now is not None and np.isfinite(c) and c > c_t and self.fan_now < 0.999:
            gain = 1.0 - self.fan_now
            h = h + self.heal[1] * gain if self.heal is not None else h
            return 1.0, c + self.cover[1] * gain, h
        return None, c, h

    def _window(self, c: float, h: float, h_t: float, c_t: float, dn: float) -> tuple[float, float]:
        """Log time factors meeting the cover bound (low) and the healing bound (high)."""
        low = self.lg_now + (c - c_t) / -self.cover[0] if np.isfinite(c) else -np.inf
        high = np.inf
        if self.heal is not None and np.isfinite(h):
            high = self.lg_now + (h + self.heal[2] * (dn - self.dn) - h_t) / -self.heal[0]
        return low, high

    def _meet(self, h_t: float, c_t: float) -> tuple[float, float | None, float] | None:
        fan, c, h = self._fan(c_t)
        lo_lever, hi_lever = self.reach
        low, high = self._window(c, h, h_t, c_t, self.dn)
        lo, hi = max(low, lo_lever), min(high, hi_lever)
        if lo <= hi:
            lg = lo if self.s.goal.priority == "speed" else float(np.clip(0.0, lo, hi))
            dn = self.dn
            if dn > 0.05:  # (raised before: no more than needed now)
                spare = h + self.heal[0] * (lg - self.lg_now) - h_t
                dn = max(0.0, dn - spare / self.heal[2])
            return lg, fan, dn
        # the time that meets the cover bound, and the nozzle above raised to heal onto it
        if low > hi_lever or self.heal is None:
            return None
        lg = float(np.clip(low, lo_lever, hi_lever))
        short = h_t - (h + self.heal[0] * (lg - self.lg_now))
        dn = self.dn + short / self.heal[2]
        if dn > self.dn_top + 1e-9:
            return None
        return lg, fan, float(min(max(dn, 0.0), self.dn + MAX_NOZZLE_STEP))

    def _closest(self, h_t: float, c_t: float) -> tuple[float, float | None, float]:
        """No lever setting meets both: the nozzle at its top, the time where the two
        violations (in units of VIOLATION_K and VIOLATION_HEALING) are equal."""
        fan, c, h = self._fan(c_t)
        lo_lever, hi_lever = self.reach
        dn = min(self.dn_top, self.dn + MAX_NOZZLE_STEP)
        layer = self.k + 1
        if self.heal is not None and np.isfinite(h):
            h = h + self.heal[2] * (dn - self.dn)
            a, b = self.cover[0] / VIOLATION_K, self.heal[0] / VIOLATION_HEALING
            excess = (c - c_t) / VIOLATION_K if np.isfinite(c) else -np.inf
            deficit = (h_t - h) / VIOLATION_HEALING
            step = (deficit - excess) / (a + b) if np.isfinite(excess) else -np.inf
            lg = float(np.clip(self.lg_now + step, lo_lever, hi_lever))
        else:
            low, _ = self._window(c, h, h_t, c_t, dn)
            lg = float(np.clip(low, lo_lever, hi_lever))
        self._explain(layer, lg, c, h, h_t, c_t, dn, fan)
        return lg, fan, dn

    def _explain(self, layer, lg, c, h, h_t, c_t, dn, fan) -> None:  # noqa: ANN001
        levers, s = self.s.goal.levers, self.s
        lo_lever, hi_lever = self.reach
        if np.isfinite(c) and c + self.cover[0] * (lg - self.lg_now) > c_t:
            if lg >= hi_lever - 1e-9:
                # (only without the dwell lever is a layer's time bounded above)
                s.why(layer, "cover", "dwell lever off")
                s.why(
                    layer,
                    "cover",
                    "speed at --min-speed" if "speed" in levers else "speed lever off",
                )
            else:
                s.why(layer, "cover", "kept short to heal the layer above")
            full = fan is not None or (self.fan_now is not None and self.fan_now >= 0.999)
            if full or "fan" not in levers:
                s.why(layer, "cover", "fan at 100 %" if "fan" in levers else "fan lever off")
        if self.heal is not None and h + self.heal[0] * (lg - self.lg_now) < h_t:
            up = layer + 1
            if "nozzle" not in levers:
                s.why(up, "healing", "nozzle lever off")
            elif dn >= self.dn_top - 1e-6:
                s.why(up, "healing", "nozzle at the material's maximum")
            if lo_lever == hi_lever == 0.0:
                s.why(up, "healing", f"layer {layer} outside --layers")
            elif lg <= lo_lever + 1e-9:
                s.why(
                    up,
                    "healing",
                    f"layer {layer} at --max-speed"
                    if "speed" in levers
                    else f"layer {layer} cannot speed up (speed lever off)",
                )
            else:
                s.why(up, "healing", f"layer {layer} kept slow by its cover bound")


class _Model:
    """A layer's linear model of one metric: slopes on (ln time, fan, nozzle K)."""

    def __init__(self, slope: np.ndarray):
        self.slope = slope

    @classmethod
    def cover(cls, trials: list[Trial], k: int, base: LayerMetrics, ambient: float) -> _Model:
        hot = max(
            float(np.nan_to_num(base.cover_temperature[k], nan=ambient + 50.0)) - ambient, 5.0
        )
        prior = np.array([-0.5 * hot, -0.3 * hot, 0.25, -0.25 * hot, -0.25 * hot])
        x, y = _history(trials, base, k, k, lambda m: m.cover_temperature[k])
        return cls(_fit(x, y, prior, noise=2.0, signs=(-1, -1, 1, -1, -1)))

    @classmethod
    def healing(cls, trials: list[Trial], k: int, base: LayerMetrics) -> _Model:
        h0 = float(np.nan_to_num(base.healing_p5[k + 1], nan=0.5))
        h = max(h0, 0.2)
        prior = np.array([-0.5 * h, -0.2, 0.01, -0.25 * h, -0.25 * h])
        x, y = _history(trials, base, k, k + 1, lambda m: m.healing_p5[k + 1])
        keep = y < 0.999  # (fully healed says nothing of a slope)
        return cls(_fit(x[keep], y[keep], prior, noise=0.02, signs=(-1, -1, 1, -1, -1)))


def _history(trials, base, k, k_nozzle, value) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    def lg(m: LayerMetrics, j: int) -> float:
        return math.log(m.layer_time[j] / base.layer_time[j]) if j >= 0 else 0.0

    x = np.array(
        [
            [
                lg(t.metrics, k),
                t.metrics.fan[k],
                t.metrics.nozzle[k_nozzle] - base.nozzle[k_nozzle],
                lg(t.metrics, k - 1),
                lg(t.metrics, k + 1) if k + 1 < base.n_layers else 0.0,
            ]
            for t in trials
        ]
    )
    y = np.array([value(t.metrics) for t in trials], float)
    ok = np.isfinite(y) & np.isfinite(x).all(axis=1)
    return x[ok], y[ok]


def _fit(x: np.ndarray, y: np.ndarray, prior: np.ndarray, noise: float, signs) -> np.ndarray:  # noqa: ANN001
    """Slopes by ridge regression towards ``prior`` (scale: the prior itself), through
    the latest point; each kept on its physical side."""
    if len(y) < 2:
        return prior
    dx, dy = x[:-1] - x[-1], y[:-1] - y[-1]
    # (the latest simulations weigh most: the response is not linear far from them)
    w = 0.5 ** np.arange(len(dy), 0, -1)[:, None] * 2.0
    scale = np.abs(prior)
    A = (w * dx).T @ dx / noise**2 + np.diag(1.0 / scale**2)
    rhs = (w * dx).T @ dy / noise**2 + prior / scale**2
    slope = np.linalg.solve(A, rhs)
    signs = np.asarray(signs, float)
    return np.where(slope * signs > 0.05 * scale, slope, 0.05 * scale * signs)


def _same(a: Plan, b: Plan, tolerance: float = 1e-3) -> bool:
    def close(u: np.ndarray, v: np.ndarray, tol: float) -> bool:
        both_nan = np.isnan(u) & np.isnan(v)
        return bool(np.all(both_nan | (np.abs(u - v) <= tol)))

    return (
        close(np.log(a.speed), np.log(b.speed), tolerance)
        and close(a.dwell, b.dwell, 0.05 + tolerance * np.abs(b.dwell))
        and close(a.fan, b.fan, 1e-3)
        and close(a.nozzle, b.nozzle, 0.5)
    )
