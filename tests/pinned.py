"""Pinned results of every stepping method and path: the cases and how a result is reduced
to what is stored. ``python tests/pinned.py`` rewrites tests/data/pinned.npz, only in a commit
that changes the numbers on purpose and says why (pinned first before the restructuring of
issue 9, which left them bitwise equal; re-pinned for the multirate cases when the macro step
went from 0.5 s to 0.35 s, again for one coupling pass at 0.25 s, and for the slow solves
first guesses from the predicted trajectory: 1e-10 K, the solver's tolerance; and when the
fast set's rings went around its elements of the last ``ring_window`` only; and when the
conjugate gradients' tolerances went to 1e-8 / 1e-10 with their residual's energy put back:
up to 6e-5 K; and when the cooldown's records went to 4 pieces a step; and when a
contact a sub-record left kept its one row: two multirate bond times of the Bambu Studio
sample 0.024 / 0.035 s -> 0.0008 / 0.0003 s off Euler at 0.5 ms; and when multirate's
macro-step records located crossings on the slow elements' quadratic: the multirate cases'
bond times and times above Tg by up to 0.07 s, closer to the fine references; and when the
slow set's conjugate gradients went to 1e-7: the multirate cases' elements up to 0.6 mK,
their bond times up to 0.3 ms; and when the default below 20,000 elements went from
``heun+trbdf2`` to ``rk3+trbdf2``, third-order steps at a fifth of the stability limit:
the default cases closer to the fine references, Heun's cases added as they were; and when
they went to a fourth, no longer capped at the median deposition interval; and when
``multirate``'s fast set went to Heun's steps at a fifth of the limit: its cases by up to
0.13 K, and the cases with solves, this machine's BLAS, by up to 2e-8 K; and when the slow
solves took the rows around the fast set first (kernels.LocalRows): the multirate cases'
elements by up to 0.6 mK, bond times by up to 0.6 ms, a reheat peak of the Bambu Studio
sample by 0.06 K, an element whose rise after cooling is within ``REHEAT_TOLERANCE`` of
counting as a reheat; and when multirate's whole record took its rows' healing every
``HEAL_SPAN`` second: the multirate cases' healing by up to 8e-4, the Bambu Studio sample's
worst against Euler at 0.5 ms unchanged at 0.0026, the other cases' by rounding; and
when the cooldown's steps while tracking Tg grew past 1 s where their error allows
(``TRACKING_TOLERANCE``): the Cura cylinder's frames by up to 2.4 mK, its bond times by up
to 2.3 ms; and when multirate's macro steps went in pairs sharing one fast set, the whole
record stepped once a pair (``PAIRED_STEPS``): the multirate cases' bond times by up to
0.04 s, healing by up to 7e-4, reheat peaks by up to 27 K; against Euler at 0.5 ms the Prusa
sample's frames 0.221 -> 0.226 K off, its reheat peaks 26.75 -> 0.053 K, its bond times
0.012 -> 0.042 s, the Bambu Studio sample's healing 0.0026 as before; and when multirate's
slow step was solved together with the fast set's linear response to the slow side's
departure from its prediction (``JOINT_COUPLING``): the multirate cases' frames by up to
0.28 K, bond times by up to 0.03 s, reheat peaks by up to 6.7 K; against Euler at 0.5 ms
the Prusa sample's frames 0.226 -> 0.221 K, its bond times 0.0419 -> 0.0424 s, the
24,500-element block's frames 0.360 -> 0.182 K off Heun at a fortieth of the limit)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

import gcode_dem as gd

HERE = Path(__file__).parent
SAMPLES = HERE.parent / "samples"  # (run as a script too: not from conftest)
PINNED = HERE / "data" / "pinned.npz"
#: Elements whose every frame is stored (spread over the deposition order).
COLUMNS = 48


def _sample(name: str, **changes):
    params = dataclasses.replace(gd.Parameters(), **changes)
    return lambda: gd.simulate(SAMPLES / name, params)


def _dataset(number: int, **changes):
    params = dataclasses.replace(gd.Parameters(), **changes)
    return lambda: gd.simulate(gd.paper_dataset(number, params), params)


#: name -> run; every stepping method and path (fan, radiation, pauses) is in one of them
CASES = {
    "dataset1": _dataset(1),
    "dataset2": _dataset(2),
    "dataset3": _dataset(3),
    "dataset1_heun": _dataset(1, method="heun+trbdf2"),
    "dataset1_euler": _dataset(1, method="euler", cooldown=30.0),
    "dataset1_euler_trbdf2": _dataset(1, method="euler+trbdf2"),
    "dataset1_multirate": _dataset(1, method="multirate"),
    "dataset1_radiation": _dataset(1, radiation=True, cooldown=20.0),
    "prusa_box": _sample("prusa_box4x10x2.4_lh0.4_abs_rect100.gcode"),
    "prusa_box_multirate": _sample("prusa_box4x10x2.4_lh0.4_abs_rect100.gcode", method="multirate"),
    "cura_box": _sample("cura_box4x10x2.4_lh0.4_rel_lines100.gcode"),
    "cura_cyl": _sample("cura_cyl10x5_lh0.4_abs_lines20_fwretract.gcode"),
    "cura_cyl_heun": _sample(
        "cura_cyl10x5_lh0.4_abs_lines20_fwretract.gcode", method="heun+trbdf2"
    ),  # (compiled: 5,735 elements)
    "bambu_fan": _sample("bambustudio1.9.7_printsim_square_ring_plate_1.gcode"),
    "bambu_fan_multirate": _sample(
        "bambustudio1.9.7_printsim_square_ring_plate_1.gcode", method="multirate"
    ),
}
#: The cases without implicit solves: their arithmetic is the same on every machine.
EXPLICIT = frozenset({"dataset1_euler", "dataset1_radiation"})


def reduce(ds) -> dict[str, np.ndarray]:
    """What is pinned of a result: frame times, per-frame sum and extremes, every frame of
    ``COLUMNS`` elements, the per-element and per-contact records and the energy terms."""
    T = np.asarray(ds.temperature.values, float)
    n = T.shape[1]
    cols = np.unique(np.linspace(0, n - 1, COLUMNS).round().astype(int))
    out = {
        "time": np.asarray(ds.time.values, float),
        "sum": np.nansum(T, axis=1),
        "max": np.nanmax(np.where(np.isnan(T), -np.inf, T), axis=1),
        "columns": T[:, cols],
        "plate": np.asarray(ds.plate_temperature.values, float),
        "energy": np.array(
            [
                ds.attrs[k]
                for k in ("energy_deposited", "energy_stored", "energy_lost_to_air",
                          "energy_from_plate")
            ]
        ),
    }  # fmt: skip
    for name in ("time_above_tg", "last_below_tg_time", "reheat_peak_temperature"):
        out[name] = np.asarray(ds[name].values, float)
    for name in ("contact_peak_temperature", "contact_bond_time", "contact_healing"):
        out[name] = np.asarray(ds[name].values, float)
    return out


def main() -> None:
    arrays = {}
    for case, run in CASES.items():
        for key, value in reduce(run()).items():
            arrays[f"{case}/{key}"] = value
        print(case, "done")
    PINNED.parent.mkdir(exist_ok=True)
    np.savez_compressed(PINNED, **arrays)
    print(PINNED, PINNED.stat().st_size, "bytes")


if __name__ == "__main__":
    main()
