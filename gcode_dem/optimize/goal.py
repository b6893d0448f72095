"""What the optimizer is asked for: the bounds, the levers it may pull and how far."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from ..errors import ParameterError
from ..parameters import HOT, Check, param, up_to

#: The levers, in the order the optimizer reaches for them.
LEVERS = ("speed", "fan", "nozzle", "dwell")
PRIORITIES = ("quality", "speed")
#: With ``priority = "quality"`` the optimizer aims this far inside the bounds.
QUALITY_MARGIN_HEALING = 0.05
QUALITY_MARGIN_K = 5.0
#: With ``priority = "speed"``: just inside them (for the rounding of what is written).
SPEED_MARGIN_HEALING = 0.005
SPEED_MARGIN_K = 0.5


@dataclass(frozen=True)
class Goal:
    """The bounds every layer must meet, the levers and their limits (SI units)."""

    min_healing: float = param(0.8, "1", Check(low=0.0, high=1.0))
    """Lowest 5th percentile of each layer's interlayer healing (its bonds to the layer
    below)."""
    max_cover_temperature: float | None = param(None, "K", up_to(HOT, optional=True))
    """Highest temperature of a layer's elements when the next layer covers them, K
    (``cover_percentile`` of them); None: the material's ``max_cover_temperature``."""
    cover_percentile: float = param(95.0, "1", Check(low=50.0, high=100.0))
    """Which percentile of a layer's cover temperatures the bound holds for (100: every
    element; 95 spares the few a layer's start lands on straight after they were laid)."""
    levers: tuple[str, ...] = param(LEVERS, "1", Check("levers"))
    min_speed: float = param(0.02, "m s-1", up_to(10.0))
    """Slowest extrusion feed rate the optimizer writes, m/s."""
    max_speed: float = param(0.3, "m s-1", up_to(10.0))
    """Fastest extrusion feed rate the optimizer writes, m/s."""
    layers: tuple[int, int] = param((2, -1), "1", Check("layers"))
    """First and last layer (1-based, inclusive; negative: from the top, -1 the last) the
    optimizer may change and holds to the bounds; by default all but the first, whose
    speed is the slicer's choice for adhesion."""
    features: tuple[str, ...] | None = param(None, "1", Check("features", optional=True))
    """Slicer features (``;TYPE:`` names) whose feed rates the speed lever scales; None:
    all."""
    priority: str = param("quality", "1", Check("choice", choices=PRIORITIES))
    """``"quality"``: layers within the bounds by less than a margin (0.05 of healing,
    5 K) are moved inside it, the others left as sliced; ``"speed"``: the shortest
    print, every layer as fast as the bounds allow (just inside them)."""
    max_time_increase: float | None = param(None, "1", up_to(100.0, False, optional=True))
    """Largest increase of the print time, as a fraction (0.2: 20 %); None: no limit."""
    max_simulations: int = param(20, "1", Check("integer", low=2.0, high=1000.0))
    """Simulations the search may run, the baseline and the final check included."""

    def __post_init__(self) -> None:
        for f in fields(self):
            kind = f.metadata["check"].kind
            value = getattr(self, f.name)
            if kind in _OWN_CHECKS:
                _OWN_CHECKS[kind](f.name, value)
            else:
                f.metadata["check"](f.name, value, f.metadata["unit"])
        if self.min_speed > self.max_speed:
            raise ParameterError(
                "min_speed",
                f"{self.min_speed * 1e3:g} mm/s is above max_speed {self.max_speed * 1e3:g} mm/s",
            )

    def margins(self) -> tuple[float, float]:
        """(healing, K) the search aims inside the bounds."""
        if self.priority == "quality":
            return QUALITY_MARGIN_HEALING, QUALITY_MARGIN_K
        return SPEED_MARGIN_HEALING, SPEED_MARGIN_K

    def layer_range(self, n_layers: int) -> tuple[int, int]:
        """(first, last) layer the optimizer may change, 1-based inclusive."""
        first, last = (v if v > 0 else n_layers + 1 + v for v in self.layers)
        if not 1 <= first <= last <= n_layers:
            raise ParameterError(
                "layers",
                f"{self.layers[0]}:{self.layers[1]} is no range of this part's layers "
                f"1..{n_layers}",
            )
        return first, last


def _check_levers(name: str, value: Any) -> None:
    if not isinstance(value, tuple) or not value or not all(isinstance(v, str) for v in value):
        raise ParameterError(name, f"must be a list of levers among {', '.join(LEVERS)}")
    unknown = [v for v in value if v not in LEVERS]
    if unknown:
        raise ParameterError(
            name, f"unknown lever {unknown[0]!r} (the levers are: {', '.join(LEVERS)})"
        )


def _check_layers(name: str, value: Any) -> None:
    ok = (
        isinstance(value, tuple)
        and len(value) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v != 0 for v in value)
    )
    if not ok:
        raise ParameterError(name, f"must be two layer numbers FIRST:LAST, got {value!r}")


def _check_features(name: str, value: Any) -> None:
    if value is None:
        return
    if not isinstance(value, tuple) or not value or not all(isinstance(v, str) for v in value):
        raise ParameterError(name, "must be a list of feature names (;TYPE: tags)")


_OWN_CHECKS = {"levers": _check_levers, "layers": _check_layers, "features": _check_features}


def parse_levers(text: str) -> tuple[str, ...]:
    """``"speed,fan"`` -> ``("speed", "fan")``."""
    return tuple(v.strip() for v in text.split(",") if v.strip())


def parse_layers(text: str) -> tuple[int, int]:
    """``"2:-1"`` -> ``(2, -1)``; ``"5"`` -> ``(5, 5)``."""
    parts = text.split(":")
    try:
        values = [int(p) for p in parts] if len(parts) <= 2 and all(parts) else None
    except ValueError:
        values = None
    if not values:
        raise ParameterError("layers", f"expected FIRST:LAST (e.g. 2:-1), got {text!r}")
    return (values[0], values[-1])


def parse_fraction(text: str) -> float:
    """``"20%"`` -> 0.2, ``"0.2"`` -> 0.2."""
    t = text.strip()
    try:
        value = float(t[:-1]) / 100.0 if t.endswith("%") else float(t)
    except ValueError:
        raise ParameterError(
            "max_time_increase", f"expected a percentage such as 20%, got {text!r}"
        ) from None
    if not math.isfinite(value):
        raise ParameterError("max_time_increase", f"must be finite, got {text!r}")
    return value
