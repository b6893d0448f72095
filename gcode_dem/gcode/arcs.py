"""Arcs (G2/G3, I/J or R form) into chords no farther than a tolerance from the arc."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .source import GcodeError


def expand_arcs(
    mv: dict,
    arc_words: list[tuple[np.ndarray, ...]],
    tol_mm: float,
    error: Callable[[str, int], GcodeError],
) -> dict:
    """Replace each G2/G3 move by chords within ``tol_mm`` of the arc (``arc_words``: the
    arcs' lines and I, J, R words, :attr:`~gcode_dem.gcode.modal.Walk.arc_words`)."""
    arc = mv["arc"]
    a_idx = np.flatnonzero(arc)
    s, e = mv["start"][a_idx], mv["end"][a_idx]
    cw = mv["cw"][a_idx]
    a_line, a_scale = mv["line"][a_idx], mv["scale"][a_idx]
    lines, ii, jj, rr = (np.concatenate(w) for w in zip(*arc_words, strict=True))
    at = np.searchsorted(lines, a_line)
    i_ = np.nan_to_num(ii[at]) * a_scale
    j_ = np.nan_to_num(jj[at]) * a_scale
    r_ = rr[at] * a_scale
    # centre from I/J, or from R (positive: the shorter arc)
    centre = s[:, :2] + np.stack([i_, j_], axis=1)
    use_r = ~np.isnan(r_) & (i_ == 0) & (j_ == 0)
    if use_r.any():
        d = e[use_r, :2] - s[use_r, :2]
        q = np.linalg.norm(d, axis=1)
        r = r_[use_r]
        if np.any(q > 2 * np.abs(r) + 1e-9) or np.any(q == 0):
            k = int(a_idx[use_r][np.argmax((q > 2 * np.abs(r) + 1e-9) | (q == 0))])
            raise error("arc radius too small for its end points", int(mv["line"][k]))
        h = np.sqrt(np.maximum(r**2 - (q / 2) ** 2, 0.0))
        mid = s[use_r, :2] + d / 2
        perp = np.stack([-d[:, 1], d[:, 0]], axis=1) / q[:, None]
        # G2 (cw) with R > 0 turns right: centre to the right of the chord
        side = np.where(cw[use_r], -1.0, 1.0) * np.sign(r)
        centre[use_r] = mid + (side * h)[:, None] * perp
    rs = np.linalg.norm(s[:, :2] - centre, axis=1)
    a0 = np.arctan2(s[:, 1] - centre[:, 1], s[:, 0] - centre[:, 0])
    a1 = np.arctan2(e[:, 1] - centre[:, 1], e[:, 0] - centre[:, 0])
    sweep = a1 - a0
    sweep = np.where(cw, -np.mod(-sweep, 2 * np.pi), np.mod(sweep, 2 * np.pi))
    full = np.isclose(np.abs(sweep), 0.0, atol=1e-12) & (~use_r)
    sweep = np.where(full, np.where(cw, -2 * np.pi, 2 * np.pi), sweep)
    with np.errstate(invalid="ignore", divide="ignore"):
        step = 2 * np.arccos(np.clip(1 - tol_mm / np.maximum(rs, 1e-12), -1.0, 1.0))
    n_chords = np.maximum(1, np.ceil(np.abs(sweep) / np.where(step > 0, step, np.pi))).astype(
        np.int64
    )
    n_chords = np.minimum(n_chords, 10000)

    counts = np.ones(len(arc), np.int64)
    counts[a_idx] = n_chords
    out = {k: np.repeat(v, counts, axis=0) for k, v in mv.items()}
    # positions of the chord end points
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rep_arc = np.repeat(np.arange(len(a_idx)), n_chords)
    k_in = np.arange(len(rep_arc)) - np.repeat(
        np.concatenate([[0], np.cumsum(n_chords)[:-1]]), n_chords
    )
    frac_end = (k_in + 1) / n_chords[rep_arc]
    frac_start = k_in / n_chords[rep_arc]
    ang_e = a0[rep_arc] + sweep[rep_arc] * frac_end
    ang_s = a0[rep_arc] + sweep[rep_arc] * frac_start
    c = centre[rep_arc]
    r = rs[rep_arc]
    z0, z1 = s[rep_arc, 2], e[rep_arc, 2]
    pe = np.stack(
        [c[:, 0] + r * np.cos(ang_e), c[:, 1] + r * np.sin(ang_e), z0 + (z1 - z0) * frac_end],
        axis=1,
    )
    ps = np.stack(
        [c[:, 0] + r * np.cos(ang_s), c[:, 1] + r * np.sin(ang_s), z0 + (z1 - z0) * frac_start],
        axis=1,
    )
    last = frac_end == 1.0
    pe[last] = e[rep_arc[last]]  # land exactly on the commanded end point
    ps[k_in == 0] = s[rep_arc[k_in == 0]]
    rows = first[a_idx][rep_arc] + k_in
    out["start"][rows] = ps
    out["end"][rows] = pe
    out["de"][rows] = mv["de"][a_idx][rep_arc] / n_chords[rep_arc]
    out["arc"][:] = False
    return out
