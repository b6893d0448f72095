"""A plan of levers per layer, and how it is written into the file.

A :class:`Plan` holds, per layer, the factor on its extrusion feed rates, the dwell after
it, and the fan and nozzle settings in force while it prints (NaN: the file's).
:class:`Source` is the file being optimized: its bytes, lines, toolpath and where each
layer starts; :meth:`Source.edits` turns a plan into the :class:`~gcode_dem.gcode.rewrite.Edits`
that write it, and :class:`LayerClock` says how long a layer takes at a feed factor.
"""

from __future__ import annotations

import dataclasses
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import GcodeDemError
from ..gcode import read_gcode, read_gcode_report
from ..gcode import rewrite as rw
from ..gcode.codes import code_of
from ..gcode.modal import OTHER_FAN_INDEX, _ffill
from ..parameters import Parameters
from ..toolpath import Toolpath
from .layers import Spans, layer_times, spans_of

MM = 1e-3
_FAN_ON, _FAN_OFF = code_of("M106"), code_of("M107")
_MOVES = tuple(code_of(w) for w in ("G0", "G1", "G2", "G3"))


@dataclass(frozen=True)
class Plan:
    """Levers per layer, shape (n_layers,) each, layer ``l`` at index ``l - 1``."""

    speed: np.ndarray  # factor on the layer's extrusion feed rates (1: as sliced)
    dwell: np.ndarray  # s, a G4 after the layer, before the next one starts
    fan: np.ndarray  # 0..1 while the layer prints; NaN: the file's
    nozzle: np.ndarray  # K while the layer prints; NaN: the file's

    @classmethod
    def unchanged(cls, n: int) -> Plan:
        return cls(np.ones(n), np.zeros(n), np.full(n, np.nan), np.full(n, np.nan))

    def replace(self, **changes: np.ndarray) -> Plan:
        return dataclasses.replace(self, **changes)

    def changed(self) -> np.ndarray:
        """Layers the plan changes, (n_layers,) bool."""
        return (
            (self.speed != 1.0)
            | (self.dwell > 0)
            | np.isfinite(self.fan)
            | np.isfinite(self.nozzle)
        )

    def describe(self, layer: int) -> str:
        """``"speed x0.62, dwell 4.1 s, fan 100 %, nozzle 225 C"`` for ``layer`` (1-based)."""
        k = layer - 1
        parts = []
        if self.speed[k] != 1.0:
            parts.append(f"speed x{self.speed[k]:.3g}")
        if self.dwell[k] > 0:
            parts.append(f"dwell {self.dwell[k]:.1f} s after")
        if np.isfinite(self.fan[k]):
            parts.append(f"fan {100 * self.fan[k]:.0f} %")
        if np.isfinite(self.nozzle[k]):
            parts.append(f"nozzle {self.nozzle[k] - 273.15:.0f} C")
        return ", ".join(parts) or "unchanged"


class LayerClock:
    """How long each layer's span takes at a factor on its extrusion feed rates (the
    feed-rate timing of :class:`~gcode_dem.toolpath.Toolpath`): the feed rates scaled
    move by move within [min_speed, max_speed], never past the sliced ones' side."""

    def __init__(self, toolpath: Toolpath, spans: Spans, scaled: np.ndarray, limits: tuple):
        self.min_speed, self.max_speed = limits
        length = toolpath.move_length
        moving = scaled & (length > 0)
        self.layer = np.repeat(np.arange(spans.n_layers), spans.stop - spans.first)
        self.moves = np.concatenate(
            [np.arange(a, b) for a, b in zip(spans.first, spans.stop, strict=True)]
        )
        keep = moving[self.moves]
        self.layer, self.moves = self.layer[keep], self.moves[keep]
        self.length = length[self.moves]
        self.feed = toolpath.feed_rate[self.moves]
        span_time = layer_times(toolpath, spans)
        motion = np.bincount(self.layer, self.length / self.feed, spans.n_layers)
        self.fixed = span_time - motion  # travels, dwells, unscaled features
        self.base = span_time

    def feeds(self, factor: np.ndarray) -> np.ndarray:
        """New feed rate of each scaled move at per-layer ``factor``, m/s."""
        f, s = self.feed, factor[self.layer]
        faster = np.maximum(f, np.minimum(f * s, self.max_speed))
        slower = np.minimum(f, np.maximum(f * s, self.min_speed))
        return np.where(s > 1, faster, np.where(s < 1, slower, f))

    def time(self, factor: np.ndarray) -> np.ndarray:
        """Each layer's span time at ``factor``, s."""
        motion = np.bincount(self.layer, self.length / self.feeds(factor), len(self.fixed))
        return self.fixed + motion

    def factor_for(self, target: np.ndarray) -> np.ndarray:
        """The factor per layer whose span time is nearest ``target`` (bisection in the
        factor's logarithm; the bounds when out of reach)."""
        n = len(target)
        lo, hi = np.full(n, np.log(1e-3)), np.full(n, np.log(1e3))
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            slow = self.time(np.exp(mid)) > target
            lo, hi = np.where(slow, mid, lo), np.where(slow, hi, mid)
        factor = np.exp(0.5 * (lo + hi))
        # (a factor past the last move's limit changes nothing more: take the limit's)
        limit_hi = np.full(n, 1.0)
        limit_lo = np.full(n, 1.0)
        np.maximum.at(limit_hi, self.layer, self.max_speed / self.feed)
        np.minimum.at(limit_lo, self.layer, self.min_speed / self.feed)
        return np.clip(factor, np.minimum(limit_lo, 1.0), np.maximum(limit_hi, 1.0))

    def reach(self) -> tuple[np.ndarray, np.ndarray]:
        """(shortest, longest) span time of each layer with the speed lever alone, s."""
        n = len(self.fixed)
        return self.time(np.full(n, 1e6)), self.time(np.full(n, 1e-6))


class Source:
    """The G-code file being optimized."""

    def __init__(self, path: str | Path, params: Parameters):
        from ..gcode.source import load

        self.buf, self.name = load(path)
        self.params = params
        self.toolpath, report = read_gcode_report(
            self._stream(self.buf), params, acceleration_time=params.timing == "acceleration"
        )
        # (what the reader takes each fan and nozzle command to set, by line)
        self.events = {
            "fan": _events(report.fan_events),
            "nozzle": _events(report.nozzle_events),
        }
        self.lines = rw.scan(self.buf, self.name)
        # the file's fan style (0-255 or 0-1) from its part-fan commands
        L = self.lines
        on = (L.code == _FAN_ON) & ~(L.P >= OTHER_FAN_INDEX)
        S = L.S[on][np.isfinite(L.S[on])]
        self.fan_fractions = bool(len(S) and np.all(S <= 1.0) and np.any((S > 0) & (S < 1)))
        self.spans = spans_of(self.toolpath)
        sp = self.spans
        if np.any(sp.first[1:] <= sp.last[:-1]):
            k = int(np.argmax(sp.first[1:] <= sp.last[:-1])) + 2
            raise GcodeDemError(
                f"{self.name}: layer {k} starts before the one below ends (objects printed "
                "one after another?): the optimizer changes whole layers printed in order"
            )
        self.n_layers = sp.n_layers
        self.starts = self._layer_starts()

    def _stream(self, buf: bytes) -> io.BytesIO:
        stream = io.BytesIO(buf)
        stream.name = self.name
        return stream

    def read(self, buf: bytes) -> Toolpath:
        return read_gcode(self._stream(buf), self.params)

    # -------------------------------------------------------------- where layers start
    def _layer_starts(self) -> np.ndarray:
        """(n_layers + 1,) line before which each layer's commands go (and, at index n,
        the line after the last layer): after the previous layer's last extrusion and its
        retraction, before the nozzle moves on (after that move if it lifts the nozzle)."""
        tp, sp = self.toolpath, self.spans
        line, length = tp.line, tp.move_length
        dz = np.diff(tp.vertices[:, 2])
        out = np.empty(self.n_layers + 1, np.int64)
        out[0] = line[sp.first[0]]
        for j in range(1, self.n_layers + 1):
            a = sp.last[j - 1] + 1
            b = sp.first[j] if j < self.n_layers else tp.n_moves
            moving = np.flatnonzero((length[a:b] > 0) & (line[a:b] >= 0))
            if len(moving):
                k = a + moving[0]
                out[j] = line[k] + 1 if dz[k] > 0 else line[k]
            else:
                out[j] = line[b] if j < self.n_layers else self.lines.n_lines
        return out

    # -------------------------------------------------------------- writing a plan
    def edits(self, plan: Plan, clock: LayerClock, header: list[str]) -> rw.Edits:
        edits = rw.Edits(header=list(header))
        self._feed_edits(plan, clock, edits)
        for j in range(1, self.n_layers):
            if plan.dwell[j - 1] > 0:
                edits.insert(int(self.starts[j]), f"G4 P{round(plan.dwell[j - 1] * 1e3)}")
        self._modal_edits(edits, plan.fan, "fan", self._fan_command)
        self._modal_edits(edits, plan.nozzle, "nozzle", self._nozzle_command)
        return edits

    def write(self, plan: Plan, clock: LayerClock, header: list[str]) -> bytes:
        return rw.apply(self.buf, self.lines, self.edits(plan, clock, header))

    def _feed_edits(self, plan: Plan, clock: LayerClock, edits: rw.Edits) -> None:
        """F words for the moves whose feed rate changes, and for the moves after them
        that would otherwise go on at a changed rate."""
        tp, L = self.toolpath, self.lines
        new = tp.feed_rate.copy()
        new[clock.moves] = clock.feeds(plan.speed)
        ratio_of_line = np.ones(L.n_lines)
        has = tp.line >= 0
        ratio_of_line[tp.line[has]] = new[has] / tp.feed_rate[has]
        move_lines = np.flatnonzero(np.isin(L.code, _MOVES))
        F = L.F[move_lines]
        # in force as the file writes it (mm/min in its units); before any F word, the
        # reader's default
        default = self.params.extruder_speed / MM * 60.0
        in_force = _ffill(F, default)
        ratio = ratio_of_line[move_lines]
        wanted = np.where(ratio != 1.0, np.round(in_force * ratio, 1), in_force)
        own = np.isfinite(F)
        # a line of an F word alone ('G1 F2400') takes the rate of the move after it
        alone = np.flatnonzero(own[:-1] & ~L.axes[move_lines[:-1]] & ~own[1:])
        wanted[alone] = wanted[alone + 1]
        before = np.concatenate([[default], wanted[:-1]])
        needs = np.where(own, F != wanted, wanted != before)
        for ln, value in zip(move_lines[needs].tolist(), wanted[needs].tolist(), strict=True):
            edits.feed[ln] = value

    def _modal_edits(self, edits, wanted, kind, command) -> None:  # noqa: ANN001
        """Fan or nozzle: a command at each layer start where the setting in force must
        change (to a layer's override, or back to the file's), and the layer's own
        commands of that kind set to its override."""
        if not np.isfinite(wanted).any():
            return
        L = self.lines
        ev_lines, ev_values = self.events[kind]
        starts = self.starts

        def in_force(line: int) -> float:
            k = np.searchsorted(ev_lines, line, side="left") - 1
            return float(ev_values[k]) if k >= 0 else np.nan

        before = np.nan
        for j in range(self.n_layers + 1):
            file_value = in_force(int(starts[j]))
            override = wanted[j] if j < self.n_layers else np.nan
            state = before if j > 0 and np.isfinite(wanted[j - 1]) else file_value
            target = override if np.isfinite(override) else file_value
            if np.isfinite(target) and not _close(target, state):
                edits.insert(int(starts[j]), command(target))
            if j < self.n_layers and np.isfinite(override):
                a, b = np.searchsorted(ev_lines, starts[j : j + 2])
                for ln in ev_lines[a:b].tolist():
                    if L.code[ln] == _FAN_OFF:
                        if override > 0:
                            edits.insert(ln + 1, command(override))
                    else:
                        edits.s_value[ln] = self._s_value(override, kind)
                before = override

    def _s_value(self, value: float, kind: str) -> float:
        if kind == "fan":
            return round(value, 2) if self.fan_fractions else round(value * 255, 2)
        return round(value - 273.15, 1)

    def _fan_command(self, value: float) -> str:
        return f"M106 S{rw.format_number(self._s_value(value, 'fan'), 2)}"

    def _nozzle_command(self, value: float) -> str:
        return f"M104 S{rw.format_number(self._s_value(value, 'nozzle'))}"


def _events(events: list[tuple[int, float]]) -> tuple[np.ndarray, np.ndarray]:
    """(lines, values) of a reader's events."""
    return (
        np.array([e[0] for e in events], np.int64),
        np.array([e[1] for e in events], float),
    )


def _close(a: float, b: float) -> bool:
    return bool(np.isfinite(a) and np.isfinite(b) and abs(a - b) < 1e-6)
