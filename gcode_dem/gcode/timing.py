"""How long moves take: by feed rate, or with trapezoidal speed profiles; and the slicer's
own estimate from the file's header."""

from __future__ import annotations

import re

import numpy as np


def trapezoid_times(seg, length, feed, accel, jerk) -> np.ndarray:
    """Move times with trapezoidal speed profiles (mm, mm/s, mm/s^2).

    Junction speed between two moves: the slower move's speed scaled by how straight the
    junction is, at least the jerk speed; a first approximation of a firmware planner.
    """
    sx, sy, sz = seg[:, 0], seg[:, 1], seg[:, 2]
    dot = sx[:-1] * sx[1:] + sy[:-1] * sy[1:] + sz[:-1] * sz[1:]
    norm = length[:-1] * length[1:]
    cos = np.divide(dot, norm, out=np.zeros_like(dot), where=norm > 0)
    v_pair = np.minimum(feed[:-1], feed[1:])
    v_junction = np.maximum(np.minimum(v_pair, jerk), v_pair * np.clip(cos, 0.0, 1.0))
    v_in = np.concatenate([[0.0], v_junction])
    v_out = np.concatenate([v_junction, [0.0]])
    v_in = np.minimum(v_in, feed)
    v_out = np.minimum(v_out, feed)
    a = np.maximum(accel, 1e-9)
    d_acc = (feed**2 - v_in**2) / (2 * a)
    d_dec = (feed**2 - v_out**2) / (2 * a)
    cruise = length - d_acc - d_dec
    t_full = (feed - v_in) / a + (feed - v_out) / a + np.maximum(cruise, 0) / feed
    v_peak = np.sqrt(np.maximum((2 * a * length + v_in**2 + v_out**2) / 2, 0.0))
    v_peak = np.maximum(v_peak, np.maximum(v_in, v_out))
    t_short = np.maximum(v_peak - v_in, 0) / a + np.maximum(v_peak - v_out, 0) / a
    t = np.where(cruise >= 0, t_full, t_short)
    return np.where(length > 0, t, 0.0)


def header_time(settings: dict[str, str]) -> float | None:
    if "prusa_time" in settings:
        return parse_duration(settings["prusa_time"])
    if "cura_time" in settings:
        return float(settings["cura_time"])
    if "kiss_time" in settings:
        return float(settings["kiss_time"]) * 60
    return None


def parse_duration(text: str) -> float | None:
    """'1d 2h 3m 4s' -> seconds."""
    units = {"d": 86400, "h": 3600, "m": 60, "s": 1}
    parts = re.findall(r"([0-9.]+)\s*([dhms])", text)
    if not parts:
        return None
    return sum(float(v) * units[u] for v, u in parts)
