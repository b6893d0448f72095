"""When things happen: saved frames, the paper's six instants, the plate temperature, the
convection coefficient in time, and the energy balance of a run."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..parameters import Parameters

#: Times closer than this are one event, s.
EVENT_RESOLUTION = 1e-9

INSTANT_NAMES: tuple[str, ...] = (
    "print midpoint",
    "print end",
    "1/4 of cooling",
    "1/2 of cooling",
    "3/4 of cooling",
    "end",
)


class FrameSink(Protocol):
    """Receives saved frames in time order."""

    def write(self, time: float, temperature: np.ndarray, plate_temperature: float) -> None:
        """``temperature`` has shape (n,), K, NaN for elements not yet deposited."""


@dataclass(frozen=True)
class Schedule:
    """When things happen, s from the first deposition."""

    print_end: float
    end: float
    output_times: np.ndarray
    instants: np.ndarray  # shape (6,), see INSTANT_NAMES


@dataclass(frozen=True)
class EnergyBalance:
    """Energies relative to ambient, J."""

    deposited: float
    stored: float
    lost_to_air: float
    from_plate: float

    @property
    def relative_error(self) -> float:
        residual = self.stored + self.lost_to_air - self.from_plate - self.deposited
        return abs(residual) / abs(self.deposited) if self.deposited else 0.0


def merge_times(times: np.ndarray) -> np.ndarray:
    """Sorted unique times, those closer than :data:`EVENT_RESOLUTION` merged."""
    times = np.sort(times)  # (equal times are merged below, as close ones are)
    keep = np.concatenate([[True], np.diff(times) > EVENT_RESOLUTION])
    return times[keep]


def make_schedule(deposition_time: np.ndarray, params: Parameters) -> Schedule:
    """Saved frames and the paper's six instants.

    Parameters
    ----------
    deposition_time : ndarray, shape (n,)
        Sorted, s from the first deposition.
    params : Parameters
        ``output_interval_printing``, ``output_interval_cooling``, ``cooldown``.

    The six instants are the print midpoint (deposition of element ``ceil(n/2)``, as the
    paper's 750th of 1500), the print end, 1/4, 1/2 and 3/4 of the cooldown, and the end.
    """
    n = len(deposition_time)
    print_end = float(deposition_time[-1])
    end = print_end + params.cooldown_duration()
    midpoint = float(deposition_time[(n + 1) // 2 - 1])
    cool = end - print_end
    quarters = [print_end + cool / 4, print_end + cool / 2, print_end + 3 * cool / 4]
    instants = np.array([midpoint, print_end, *quarters, end])
    printing = np.arange(0.0, print_end, params.output_interval_printing)
    cooling = print_end + np.arange(0.0, cool, params.output_interval_cooling)
    times = np.concatenate([printing, cooling, instants])
    return Schedule(print_end, end, merge_times(times), instants)


def plate_temperature(t: np.ndarray | float, print_end: float, params: Parameters) -> np.ndarray:
    """Plate temperature at times ``t`` (s from first deposition), K.

    Held at ``plate_temperature`` while printing; afterwards it moves towards ambient at
    ``plate_cooling_rate`` and stays there.
    """
    t = np.asarray(t, dtype=float)
    gap = params.plate_temperature - params.ambient_temperature
    elapsed = np.clip(t - print_end, 0.0, None)
    change = np.minimum(params.plate_cooling_rate * elapsed, abs(gap))
    return params.plate_temperature - math.copysign(1.0, gap) * change


def plate_temperature_at(t: float, print_end: float, params: Parameters) -> float:
    """:func:`plate_temperature` at one time, in Python floats (the same arithmetic, a
    twentieth of the time: the multirate steps ask for it five times a macro step)."""
    gap = params.plate_temperature - params.ambient_temperature
    elapsed = t - print_end
    if not elapsed > 0.0:
        elapsed = 0.0
    change, limit = params.plate_cooling_rate * elapsed, abs(gap)
    if not (change != change or change < limit):  # (np.minimum: NaN wins)
        change = limit
    return params.plate_temperature - math.copysign(1.0, gap) * change


def convection_at(convection: tuple[np.ndarray, np.ndarray], t: float) -> float:
    """The convection coefficient in force at ``t`` of a piecewise-constant schedule
    ``(times, coefficients)``, W/(m^2 K)."""
    times, values = convection
    return float(values[max(int(np.searchsorted(times, t + EVENT_RESOLUTION, "right")) - 1, 0)])


def hard_times(
    schedule: Schedule, params: Parameters, convection: tuple[np.ndarray, np.ndarray] | None
) -> np.ndarray:
    """Times no step may cross, s: the print end, the end, the plate reaching ambient and
    the convection coefficient's changes (sorted, merged)."""
    hard = [[schedule.print_end, schedule.end]]
    cooling_done = schedule.print_end + params.plate_cooling_duration()
    if cooling_done < schedule.end:
        hard.append([cooling_done])
    if convection is not None:
        times = np.asarray(convection[0], float)
        hard.append(times[(times > 0) & (times < schedule.end)])
    return merge_times(np.concatenate(hard))
