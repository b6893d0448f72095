"""Bonds: how long each contact stays hot enough to weld, and how far it heals.

Each contact's *interface temperature* is the mean of its two elements' temperatures
weighted by their conductances to the interface (the plain mean for equal elements). From
the moment the later element is deposited ("formation") the stepper follows, at its step
resolution (every step; every second of Heun's explicit ones):

* the peak interface temperature (while the interface or one of its elements is above the
  bonding threshold; at formation it always is, the new element being at the nozzle's
  temperature);
* the time above the bonding threshold ``T_b`` (``bond_temperature``, the glass transition
  by default), crossings interpolated within the step;
* the time from formation until the interface last falls below ``T_b``;
* the degree of healing of a non-isothermal reptation model (Wool & O'Connor 1981; Yang &
  Pitchumani 2002): ``D = min(1, (integral of dt / t_rep(T))^(1/4))`` over the time above
  ``T_b``, ``t_rep`` following a WLF or an Arrhenius law (:func:`reptation_time`).

This module holds the physics (:func:`reptation_time`, :class:`HealingRate`) and the
summary of a result (:func:`bond_summary`); what each contact goes through is followed by
:class:`gcode_dem.records.ContactRecord`. Defaults for PLA and their sources: docs/model.md.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .parameters import Parameters

#: Statistics reported per contact kind and per layer by :func:`bond_summary`.
SUMMARY_STATS: tuple[str, ...] = ("count", "mean", "median", "p5")


def reptation_time(temperature: np.ndarray | float, params: Parameters) -> np.ndarray:
    """Reptation time ``t_rep(T)``, s.

    ``"wlf"``: ``t_ref a(T) / a(T_ref)`` with ``log10 a(T) = -C1 (T - Tg) / (C2 + T - Tg)``;
    ``"arrhenius"``: ``t_ref exp(E / R (1/T - 1/T_ref))``. Infinite where the law does not
    hold (WLF at or below ``Tg - C2``).
    """
    T = np.asarray(temperature, dtype=float)
    t_ref, T_ref = params.reptation_time, params.reptation_reference_temperature
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if params.healing_model == "arrhenius":
            gas = 8.314462618  # J/(mol K), CODATA 2018 (exact)
            out = t_ref * np.exp(params.healing_activation_energy / gas * (1 / T - 1 / T_ref))
        else:
            tg, c1, c2 = params.glass_transition_temperature, params.wlf_c1, params.wlf_c2
            log_a = -c1 * (T - tg) / (c2 + T - tg)
            log_ref = -c1 * (T_ref - tg) / (c2 + T_ref - tg)
            out = np.where(T - tg > -c2, t_ref * 10.0 ** (log_a - log_ref), np.inf)
    return out


class HealingRate:
    """``1 / t_rep(T)`` above the threshold, 0 below, in as few array operations as can be."""

    def __init__(self, params: Parameters, threshold: float):
        self.threshold = threshold
        self.model = params.healing_model
        t_ref, T_ref = params.reptation_time, params.reptation_reference_temperature
        if self.model == "arrhenius":
            b = params.healing_activation_energy / 8.314462618
            self.a, self.b = b / T_ref - math.log(t_ref), b  # rate = exp(a - b / T)
        else:
            tg, c1, c2 = params.glass_transition_temperature, params.wlf_c1, params.wlf_c2
            ln10 = math.log(10.0)
            # rate = exp(A - B / (T - tg + c2)), from log10 a = -c1 + c1 c2 / (T - tg + c2)
            log_ref = -c1 * (T_ref - tg) / (c2 + T_ref - tg)
            self.a = ln10 * (c1 + log_ref) - math.log(t_ref)
            self.b = ln10 * c1 * c2
            self.shift = c2 - tg
        # no healing below the threshold (nor where WLF does not hold, at or below Tg - C2)
        floor = -math.inf if self.model == "arrhenius" else np.nextafter(tg - c2, math.inf)
        self.lowest = max(threshold, floor)

    def __call__(self, T: np.ndarray) -> np.ndarray:
        return self.with_log(T)[1]

    def with_log(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``ln(rate)`` (-inf below the threshold) and the rate ``1 / t_rep``, 1/s."""
        # (temperatures are above ambient, so both denominators are positive)
        # (below the threshold the rate is 0: clamped there first, WLF's pole at Tg - C2
        # cannot overflow)
        u = np.maximum(T, self.lowest)
        if self.model != "arrhenius":
            u += self.shift
        np.divide(-self.b, u, out=u)
        u += self.a
        u[~(T >= self.lowest)] = -np.inf  # (NaN too)
        return u, np.exp(u)


def log_mean(r0: np.ndarray, r1: np.ndarray, log_r0: np.ndarray, log_r1: np.ndarray) -> np.ndarray:
    """Mean over a step of a rate going from ``r0`` to ``r1`` exponentially (their logs as
    :meth:`HealingRate.with_log` gives them: -inf below the threshold).

    The healing rate is exponential in the temperature to a good approximation, and the
    temperature linear within a step: this mean is then exact where the trapezoidal rule
    overestimates a rate that changes by a large factor within the step (a fresh
    interface's). Where an end is below the threshold (rate 0) or the rate is constant: the
    trapezoid.
    """
    with np.errstate(invalid="ignore", over="ignore"):  # (-inf - -inf: below at both ends)
        du = log_r1 - log_r0
        mean = np.expm1(du)
        mean /= du
        mean *= r0
    # (du = 0: 0/0; an end at the rate's underflow or the WLF pole: inf * 0)
    trap = ~(np.isfinite(du) & np.isfinite(mean))
    if trap.any():
        mean[trap] = 0.5 * (r0[trap] + r1[trap])
    return mean


def _stats(values: np.ndarray) -> dict[str, float]:
    v = values[np.isfinite(values)]
    if not len(v):
        return {"count": 0, "mean": math.nan, "median": math.nan, "p5": math.nan}
    return {
        "count": len(v),
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "p5": float(np.percentile(v, 5)),
    }


def bond_summary(ds: Any, weakest: int = 10) -> dict[str, Any]:
    """Bond statistics of a result: per contact kind, per layer, and the weakest contacts.

    Parameters
    ----------
    ds : xarray.Dataset
        A result of :func:`gcode_dem.simulate` (or :func:`gcode_dem.open_result`).
    weakest : int
        How many of the least healed contacts to list.

    Returns
    -------
    dict
        ``"threshold_K"``; ``"by_kind"``: ``{kind: {"bond_time": stats, "healing": stats}}``
        with stats ``count, mean, median, p5`` (bond time in s); ``"by_layer"``: the same
        keyed by the layer of the later element; ``"weakest"``: a list of dicts (contact,
        kind, layer, x, y, z of the interface in m, bond time, healing, peak).
    """
    kind = np.asarray(ds["contact_kind"].values).astype(str)
    bond_time = np.asarray(ds["contact_bond_time"].values, float)
    healing = np.asarray(ds["contact_healing"].values, float)
    first = np.asarray(ds["contact_first"].values, np.int64)
    second = np.asarray(ds["contact_second"].values, np.int64)
    layer = np.asarray(ds["layer"].values)[second]
    out: dict[str, Any] = {"threshold_K": float(ds.attrs.get("bond_threshold", math.nan))}
    out["by_kind"] = {
        k: {"bond_time": _stats(bond_time[kind == k]), "healing": _stats(healing[kind == k])}
        for k in sorted(set(kind), key=lambda s: _KIND_ORDER.get(s, 9))
    }
    out["by_layer"] = {
        int(L): {
            "bond_time": _stats(bond_time[layer == L]),
            "healing": _stats(healing[layer == L]),
        }
        for L in np.unique(layer)
    }
    formed = np.isfinite(healing)
    order = np.lexsort((bond_time, healing))  # least healed first, then shortest
    order = order[formed[order]][:weakest]
    xyz = [np.asarray(ds[c].values, float) for c in ("x", "y", "z")]
    out["weakest"] = [
        {
            "contact": int(c),
            "kind": str(kind[c]),
            "layer": int(layer[c]),
            **{
                name: float(0.5 * (coord[first[c]] + coord[second[c]]))
                for name, coord in zip(("x", "y", "z"), xyz, strict=True)
            },
            "bond_time": float(bond_time[c]),
            "healing": float(healing[c]),
            "peak": float(ds["contact_peak_temperature"].values[c]),
        }
        for c in order
    ]
    return out


_KIND_ORDER = {"intrafilament": 0, "intralayer": 1, "interlayer": 2}
