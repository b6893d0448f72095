"""What every element and every contact goes through, at the stepper's step resolution.

The stepping methods call :meth:`ElementRecord.step` after every step, or every second of
Heun's (``kernels.RECORD_STRIDE``: crossings are interpolated within a step; on the
quadratic through the step's middle value where a stepper gives one, as multirate does for
its macro steps), and the records never look at saved frames: time above the glass
transition, the last fall below it and reheat peaks per element; through
:class:`ContactRecord`, per contact the peak interface temperature, the time above the
bonding threshold and the reptation integral (:mod:`gcode_dem.bonds` has the physics of
healing).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .bonds import HealingRate, log_mean
from .network import grouped, segment_positions, unique_sorted

if TYPE_CHECKING:
    from .parameters import Parameters

try:  # scipy's own CSR kernel: the public product spends more in dispatch than in work
    from scipy.sparse._sparsetools import csr_matvec as _csr_matvec
except ImportError:  # pragma: no cover - other scipy layouts
    import scipy.sparse as _sp

    def _csr_matvec(rows, cols, indptr, indices, data, x, out):  # noqa: ANN001
        out += _sp.csr_array((data, indices, indptr), shape=(rows, cols)) @ x


#: A rise smaller than this above an element's running minimum is round-off, not reheating, K.
REHEAT_TOLERANCE = 1e-6
#: Finished contacts leave the followed set at every this many depositions, and at every
#: this many write-backs of a sub-record (multirate's macro steps; at 16 the 125,000-element
#: block's rebuilds took 2.3 s more, the results the same: docs/performance.md).
PRUNE_EVERY = 64
PRUNE_EVERY_PUTS = 64
#: Slack on the time a healing span is due, s (the steps' ends are sums of steps).
_DUE_SLACK = 1e-9


def quadratic_crossings(
    b: np.ndarray, m: np.ndarray, a: np.ndarray, thr: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Crossings of ``thr`` within a step by the quadratic through ``b, m, a`` (the values
    at its start, middle and end): the fraction of the step at or above it, the kind of
    the last crossing (0 none, 1 down, 2 up) and where in the step, and whether it went up
    at all. (A chord puts a shallow dip's crossings too close together, or misses the dip:
    bond times too long where an interface hovers at the threshold.)"""
    f0, f1, fm = b - thr, a - thr, m - thr
    c2 = 2.0 * (f1 + f0 - 2.0 * fm)
    c1 = f1 - f0 - c2
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = c1 * c1 - 4.0 * c2 * f0
        sq = np.sqrt(np.maximum(disc, 0.0))
        qq = -0.5 * (c1 + np.copysign(sq, c1))
        r1 = np.where(c2 != 0.0, qq / c2, -f0 / c1)
        r2 = np.where(c2 != 0.0, f0 / qq, np.nan)
    real = (disc >= 0.0) | (c2 == 0.0)
    r1 = np.where(real & (r1 > 0.0) & (r1 < 1.0), r1, 1.0)
    r2 = np.where(real & (r2 > 0.0) & (r2 < 1.0), r2, 1.0)
    u1, u2 = np.minimum(r1, r2), np.maximum(r1, r2)

    def above(u: np.ndarray) -> np.ndarray:
        return f0 + u * (c1 + u * c2) >= 0.0

    s0, s1, s2 = above(0.5 * u1), above(0.5 * (u1 + u2)), above(0.5 * (u2 + 1.0))
    frac = u1 * s0 + (u2 - u1) * s1 + (1.0 - u2) * s2
    # the crossings in order: at the start or the end where an end is at the threshold
    # exactly (the chord's too), and at the roots
    first, last = f0 >= 0.0, f1 >= 0.0
    end_seg = np.where(u1 >= 1.0, s0, np.where(u2 >= 1.0, s1, s2))
    at0, at1, at2, at3 = (
        first != s0,
        (u1 < 1.0) & (s0 != s1),
        (u2 < 1.0) & (s1 != s2),
        end_seg != last,
    )
    kind = np.where(at3, np.where(last, 2, 1), np.where(at2, np.where(s1, 1, 2), 0))
    kind = np.where(
        at3 | at2, kind, np.where(at1, np.where(s0, 1, 2), np.where(at0, np.where(first, 1, 2), 0))
    )
    where = np.where(at3, 1.0, np.where(at2, u2, np.where(at1, u1, 0.0)))
    went_up = (at0 & ~first) | (at1 & ~s0) | (at2 & ~s1) | (at3 & last)
    return frac, kind, where, went_up


def _may_cross(b: np.ndarray, m: np.ndarray, a: np.ndarray, thr: float) -> np.ndarray:
    """Whether the quadratic through ``b, m, a`` has an extremum inside the step on the
    other side of ``thr`` from its start (a crossing that the ends do not show)."""
    f0, f1, fm = b - thr, a - thr, m - thr
    c2 = 2.0 * (f1 + f0 - 2.0 * fm)
    c1 = f1 - f0 - c2
    with np.errstate(divide="ignore", invalid="ignore"):  # (c2 = 0: no extremum)
        u = -c1 / (2.0 * c2)
        ext = f0 + u * (c1 + u * c2)
    inside = (c2 != 0.0) & (u > 0.0) & (u < 1.0)
    return inside & ((ext >= 0.0) != (f0 >= 0.0))


def _time_above_on_quadratic(
    time_above: np.ndarray,
    dt: float,
    values: tuple[np.ndarray, np.ndarray, np.ndarray],
    was: np.ndarray,
    now: np.ndarray,
    thr: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Add a step's time at or above ``thr`` to ``time_above`` (the quadratic through
    ``values``, start, middle and end, where it may cross; ``was`` elsewhere); returns the
    rows where it may and their :func:`quadratic_crossings` (kind, where, went up)."""
    b, m, a = values
    cand = np.flatnonzero((was != now) | _may_cross(b, m, a, thr))
    still = ~was
    still[cand] = False
    time_above += np.where(still, 0.0, dt)
    frac, kind, where, went_up = quadratic_crossings(b[cand], m[cand], a[cand], thr)
    time_above[cand] += (frac - 1.0) * dt
    return cand, kind, where, went_up


class ElementRecord:
    """What every element goes through, kept at step resolution (never from frames).

    Attributes
    ----------
    time_above_tg : ndarray, shape (n,)
        Time spent at or above the glass transition temperature, s (crossings
        interpolated within their step).
    last_below_tg : ndarray, shape (n,)
        Time of the last crossing below it, s from the first deposition; NaN if still above
        at the end.
    reheat_peak : ndarray, shape (n,)
        Highest temperature reached after having cooled, i.e. when later deposits reheat
        the element, K; NaN if it never warmed up again. Followed while printing and for
        as long as anything is above Tg (later rises cannot weld anything).
    """

    def __init__(self, n: int, tg: float, tolerance: float, contacts: ContactRecord | None = None):
        self.tg = tg
        self.tolerance = tolerance
        self.contacts = contacts
        self.time_above_tg = np.zeros(n)
        self.last_below_tg = np.full(n, np.nan)
        self.reheat_peak = np.full(n, np.nan)
        self._above = np.zeros(n, bool)
        self._running_min = np.full(n, np.inf)
        self.tracking_tg = True
        # compiled versions of step and activate (stepping.compiled.RECORD_KERNELS, set by
        # a stepper that loads them): kernels.step(self, t0, dt, before, after) and
        # kernels.activate(self, new, temperature, time) -> bool, False: the code below;
        # the contact record's own kernels (the same, set with these) take, put and
        # rebuild through take_contacts, put_contacts and rebuild_rows
        self.kernels: Any = None

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["kernels"] = None  # (set again by the stepper that resumes)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.kernels = None  # (a record pickled before there were kernels has none)

    _ARRAYS = ("time_above_tg", "last_below_tg", "reheat_peak", "_above", "_running_min")

    def take(self, index: np.ndarray) -> ElementRecord:
        """A record of the elements ``index`` (sorted) alone, and of the contacts between
        them, renumbered as positions in ``index`` (a copy; see :meth:`put`)."""
        sub = ElementRecord.__new__(ElementRecord)
        sub.tg, sub.tolerance, sub.tracking_tg = self.tg, self.tolerance, self.tracking_tg
        sub.kernels = self.kernels
        for name in self._ARRAYS:
            setattr(sub, name, getattr(self, name)[index])
        sub.contacts = None if self.contacts is None else self.contacts.take(index, len(index))
        return sub

    def put(self, index: np.ndarray, sub: ElementRecord) -> None:
        """Write back what ``sub = self.take(index)`` went through."""
        for name in self._ARRAYS:
            getattr(self, name)[index] = getattr(sub, name)
        if self.contacts is not None and sub.contacts is not None:
            self.contacts.put(sub.contacts)

    def activate(self, new: slice, temperature: np.ndarray, time: float = math.nan) -> None:
        """Elements ``new`` were deposited at ``time`` (their contacts form then)."""
        if self.kernels is not None and self.kernels.activate(self, new, temperature, time):
            return
        self._above[new] = temperature[new] >= self.tg
        self._running_min[new] = temperature[new]
        if self.contacts is not None:
            self.contacts.activate(new, temperature, time)

    def step(
        self,
        t0: float,
        dt: float,
        before: np.ndarray,
        after: np.ndarray,
        printing: bool,
        mid: np.ndarray | None = None,
    ) -> None:
        """Account one step from ``before`` (at ``t0``) to ``after`` (at ``t0 + dt``).

        ``before`` and ``after`` may cover only the first elements (those deposited).
        ``mid``: the temperatures at ``t0 + dt/2`` where the step is long (multirate's
        macro steps): crossings are then located on the quadratic through the three
        (:func:`quadratic_crossings`), else on the chord.
        """
        if self.kernels is not None and self.kernels.step(self, t0, dt, before, after, mid):
            return
        crossed_up = self._step_elements(t0, dt, before, after, printing, mid)
        if self.contacts is not None:
            # the contacts need the elements that rose above their threshold: the same
            # crossings as Tg's when the thresholds agree
            same = crossed_up is not None and self.contacts.threshold == self.tg
            self.contacts.step(t0, dt, before, after, crossed_up if same else None, mid)

    def _step_elements(
        self,
        t0: float,
        dt: float,
        before: np.ndarray,
        after: np.ndarray,
        printing: bool,
        mid: np.ndarray | None = None,
    ) -> np.ndarray | None:
        """The element record's step; returns the elements that rose above Tg (None when
        Tg is no longer followed)."""
        if not (printing or self.tracking_tg):
            return None
        na = len(after)
        low = self._running_min[:na]
        np.minimum(low, after, out=low)
        rising = after > low + self.tolerance
        np.fmax(self.reheat_peak[:na], after, out=self.reheat_peak[:na], where=rising)
        if not self.tracking_tg:
            return None
        prev = self._above[:na]
        above_time = self.time_above_tg[:na]
        now = after >= self.tg
        if mid is not None:
            up = self._quadratic_step(t0, dt, before, mid, after, prev, now)
            prev[:] = now
            return up
        np.add(above_time, dt, out=above_time, where=prev)
        changed = np.flatnonzero(prev != now)
        up = changed[:0]
        if len(changed):
            b, a = before[changed], after[changed]
            frac = np.clip((b - self.tg) / (b - a), 0.0, 1.0)  # when within the step
            down = prev[changed]
            self.time_above_tg[changed] += np.where(down, -(1 - frac), 1 - frac) * dt
            fell = changed[down]
            self.last_below_tg[fell] = t0 + frac[down] * dt
            up = changed[~down]
            self.last_below_tg[up] = np.nan
        prev[:] = now
        return up

    def _quadratic_step(self, t0, dt, before, mid, after, prev, now) -> np.ndarray:  # noqa: ANN001
        """Time above Tg and its crossings on the quadratic through ``before, mid,
        after``; returns the elements that rose above Tg (from end to end)."""
        n = len(after)
        values = (before[:n], mid[:n], after)
        cand, kind, where, _ = _time_above_on_quadratic(
            self.time_above_tg[:n], dt, values, prev, now, self.tg
        )
        fell = kind == 1
        self.last_below_tg[cand[fell]] = t0 + where[fell] * dt
        self.last_below_tg[cand[kind == 2]] = np.nan
        return np.flatnonzero(~prev & now)

    def maybe_stop(self, temperature: np.ndarray, plate: float, ambient: float) -> None:
        """Stop following Tg once nothing is, or can again get, above it."""
        if (
            self.tracking_tg
            and not self._above.any()
            and (self.contacts is None or not self.contacts.any_above())
            and max(float(temperature.max(initial=-np.inf)), plate, ambient) < self.tg
        ):
            self.tracking_tg = False


class FollowedRows:
    """Storage of the followed contacts: their state compact in rows ``0 .. k-1`` of
    arrays with room to grow (``k`` None while the state lives in the owner's full arrays),
    and the CSR rows of their interface temperatures, ``(first, w), (second, 1 - w)``."""

    def __init__(self, names: tuple[str, ...], pair_elements: np.ndarray, pair_weights: np.ndarray):
        self.names = names
        self.pair_elements, self.pair_weights = pair_elements, pair_weights
        self.row_of = np.full(len(pair_elements), -1, np.int64)  # contact -> row, -1: none
        self.k: int | None = None
        self.arr: dict[str, np.ndarray] = {}
        self.block = np.zeros((0, 0))
        self.capacity = 0
        self._p_indices = np.zeros(0, np.int64)
        self._p_data = np.zeros(0)
        self._p_indptr = np.zeros(1, np.int64)

    def __setstate__(self, state: dict) -> None:
        # (a pickle or deep copy holds the float rows apart from their block: views of a
        # block again, built here, so a checkpoint written without one loads too)
        self.__dict__.update(state)
        floats = [name for name in self.names if name != "_above"]
        self.block = np.zeros((len(floats), self.capacity if self.arr else 0))
        if self.arr:
            for row, name in zip(self.block, floats, strict=True):
                row[:] = self.arr[name]
                self.arr[name] = row

    def flush(self, owner: object) -> bool:
        """Write the compact state back into ``owner``'s full arrays (attributes of the
        same names); returns whether there was any."""
        if self.k is None:
            return False
        k, idx = self.k, self.arr["idx"][: self.k]
        for name in self.names:
            getattr(owner, name)[idx] = self.arr[name][:k]
        self.row_of[idx] = -1
        self.k = None
        return True

    def read(self, ids: np.ndarray, owner: object) -> dict[str, np.ndarray]:
        """The current state of contacts ``ids``: from their rows where they have one,
        else from ``owner``'s full arrays."""
        state = {name: getattr(owner, name)[ids] for name in self.names}
        if self.k is not None:
            rows = self.row_of[ids]
            have = rows >= 0
            for name in self.names:
                state[name][have] = self.arr[name][rows[have]]
        return state

    def write(self, ids: np.ndarray, state: dict[str, np.ndarray]) -> np.ndarray:
        """Write ``state`` of contacts ``ids`` into the rows of those that have one;
        returns which had (all False while the rows are not in use)."""
        if self.k is None:
            return np.zeros(len(ids), bool)
        rows = self.row_of[ids]
        have = rows >= 0
        for name in self.names:
            self.arr[name][rows[have]] = state[name][have]
        return have

    def reset(
        self, ids: np.ndarray, state: dict[str, np.ndarray] | object, put_rows: Any = None
    ) -> None:
        """Rows for contacts ``ids`` alone, with ``state`` (as :meth:`_put_rows` takes it;
        ``put_rows``: the same, compiled)."""
        if self.k is not None:
            self.row_of[self.arr["idx"][: self.k]] = -1
        need = max(2 * len(ids), 1024)
        self.k = None
        # the arrays kept where they are large enough (fresh ones cost their page faults
        # at every rebuild) and not more than 4x so
        if not (self.arr and need // 2 <= self.capacity <= 4 * need):
            self.arr = {}
            self._allocate(need)
        (put_rows or FollowedRows._put_rows)(self, 0, ids, state)
        self.k = len(ids)

    def append(self, ids: np.ndarray, state: dict[str, np.ndarray]) -> None:
        """Contacts ``ids`` with ``state`` after the last row."""
        k = self.k or 0
        if k + len(ids) > self.capacity:
            self._allocate(max(2 * (k + len(ids)), 1024))
        self._put_rows(k, ids, state)
        self.k = k + len(ids)

    def interface(self, after: np.ndarray) -> np.ndarray:
        """Interface temperatures of the rows from element temperatures ``after``."""
        k = self.k or 0
        out = np.zeros(k)
        _csr_matvec(k, len(after), self._p_indptr, self._p_indices, self._p_data, after, out)
        return out

    def _allocate(self, capacity: int) -> None:
        """Arrays of ``capacity`` rows, keeping the first ``k`` (if any)."""
        k = self.k or 0
        old, old_indices, old_data = self.arr, self._p_indices, self._p_data
        # the float fields are rows of one block (what a compiled loop takes in one argument)
        floats = [name for name in self.names if name != "_above"]
        self.block = np.zeros((len(floats), capacity))
        self.arr = {"idx": np.zeros(capacity, np.int64), "_above": np.zeros(capacity, bool)}
        self.arr.update(zip(floats, self.block, strict=True))
        self._p_indices = np.zeros(2 * capacity, np.int64)
        self._p_data = np.zeros(2 * capacity)
        self._p_indptr = np.arange(0, 2 * capacity + 1, 2, dtype=np.int64)
        if old and k:
            for name, values in old.items():
                self.arr[name][:k] = values[:k]
            self._p_indices[: 2 * k] = old_indices[: 2 * k]
            self._p_data[: 2 * k] = old_data[: 2 * k]
        self.capacity = capacity

    def _put_rows(self, at: int, ids: np.ndarray, state: dict[str, np.ndarray] | object) -> None:
        """Rows ``at ..`` for contacts ``ids``, their state from ``state`` (a dict of
        arrays for ``ids``) or gathered from the full arrays of ``state`` (an owner)."""
        k = len(ids)
        rows = slice(at, at + k)
        a = self.arr
        a["idx"][rows] = ids
        self.row_of[ids] = np.arange(at, at + k)
        for name in self.names:
            if isinstance(state, dict):
                a[name][rows] = state[name]
            else:
                np.take(getattr(state, name), ids, out=a[name][rows], mode="clip")
        # (np.take into the rows, unbuffered: ids are valid contacts; a third of the time
        # of indexing and copying)
        p = slice(2 * at, 2 * (at + k))
        pairs = (self._p_indices[p].reshape(k, 2), self._p_data[p].reshape(k, 2))
        np.take(self.pair_elements, ids, axis=0, out=pairs[0], mode="clip")
        np.take(self.pair_weights, ids, axis=0, out=pairs[1], mode="clip")


#: What a followed row keeps of the last step.
_FRESH = ("_tif", "_rate_prev", "_log_rate_prev", "_t_heal")
#: Per-contact arrays outside the followed rows' state that a sub-record carries.
_KEPT = ("formed_time", "cover_temperature", "last_below", "ever_above", "_followed")


class ContactRecord:
    """What every contact goes through, at the stepper's step resolution.

    Attributes (all shape (m,), in the order of the contacts)
    ----------------------------------------------------------
    formed_time : s from the first deposition (deposition of the later element); NaN if never.
    cover_temperature : temperature of the earlier element when the later one was laid
        on or beside it, K; NaN if never.
    peak : highest interface temperature, K.
    time_above : time the interface spent at or above the threshold, s.
    last_below : time of its last crossing below the threshold, s; NaN if still above or
        never above.
    ever_above : whether it was ever at or above the threshold.
    integral : integral of dt / t_rep over the time above the threshold (healing^4).

    Only the *followed* contacts are computed at each step: new ones join at their
    formation; every :data:`PRUNE_EVERY` depositions those whose interface and both elements
    are below the threshold leave, and a contact comes back as soon as one of its elements
    rises above it again (a reheat by a later deposit). Their state is kept in compact
    arrays with room to grow, so a step is a dozen array operations on the followed
    contacts and one sparse product for their interface temperatures.

    ``heal_span`` (s, 0 by default: every step) lets the rows above the threshold at both
    ends of a step leave their healing integral for later: each row's integral is taken to
    ``_t_heal``, at the rate's logarithmic mean from there, at the first step ending
    ``heal_span`` after the last such step, or sooner where the row is or was below the
    threshold in a step (where the rate starts or stops); :meth:`results` takes what is
    left. Multirate's whole record, whose rows change over seconds, uses it.
    """

    _STATE = (
        "peak",
        "time_above",
        "integral",
        "_above",
        "_rate_prev",
        "_log_rate_prev",
        "_tif",
        "_t_heal",
    )

    def __init__(
        self,
        first: np.ndarray,
        second: np.ndarray,
        weight: np.ndarray,
        params: Parameters,
        n_elements: int | None = None,
    ):
        self.first = np.asarray(first, np.int64)
        self.second = np.asarray(second, np.int64)
        self.weight = np.asarray(weight, float)
        self.threshold = params.bond_threshold()
        self.rate = HealingRate(params, self.threshold)
        m = len(self.first)
        n = int(max(self.first.max(initial=-1), self.second.max(initial=-1)) + 1)
        self._setup(max(n, n_elements or 0), m)

    def _setup(self, n: int, m: int, state: bool = True, index: tuple | None = None) -> None:
        """Indexes of ``n`` elements' ``m`` contacts (or ``index``, the same computed by
        compiled code); with ``state``, their state as new (:meth:`take` sets it itself)."""
        if index is None:
            pair_elements = np.stack([self.first, self.second], axis=1)
            pair_weights = np.stack([self.weight, 1.0 - self.weight], axis=1)
            # contacts by their later element (formation) and by either element (reheats)
            self._by_second, self._second_ptr = grouped(self.second, n)
            order, self._element_ptr = grouped(np.concatenate([self.first, self.second]), n)
            self._of_element = np.where(order < m, order, order - m)
        else:
            pair_elements, pair_weights, self._by_second, self._second_ptr = index[:4]
            self._of_element, self._element_ptr = index[4:]
        if state:
            self.formed_time = np.full(m, np.nan)
            self.cover_temperature = np.full(m, np.nan)
            self.peak = np.full(m, np.nan)
            self.time_above = np.zeros(m)
            self.last_below = np.full(m, np.nan)
            self.ever_above = np.zeros(m, bool)
            self.integral = np.zeros(m)
            self._above = np.zeros(m, bool)
            self._rate_prev = np.zeros(m)
            self._log_rate_prev = np.full(m, -np.inf)
            self._tif = np.full(m, np.nan)
            self._t_heal = np.zeros(m)
            self._followed = np.zeros(m, bool)
            self._hot_elements = np.zeros(n, bool)
        self._rows = FollowedRows(self._STATE, pair_elements, pair_weights)
        # (ElementRecord.kernels, set with it: what takes, puts and rebuilds compiled)
        self.kernels: Any = None
        self._local: np.ndarray | None = None  # take's scratch (element -> position)
        self._h0 = 0  # rows from _h0 on may still be healing
        self.heal_span = 0.0
        self._heal_next = -math.inf  # (the end time from which the next span is due)
        self._t_end = math.nan  # (the end of the last step)
        self._dirty = True
        self._activations = 0
        self._puts = 0

    def __getstate__(self) -> dict:
        # take's index and scratch are rebuilt on first use: not carried into checkpoints
        state = self.__dict__.copy()
        state["_local"] = None
        state.pop("_by_first", None)
        state.pop("_first_ptr", None)
        state["kernels"] = None  # (set again by the stepper that resumes)
        return state

    # ------------------------------------------------------------------ the followed set
    def _contacts_of(self, elements: np.ndarray) -> np.ndarray:
        return self._of_element[segment_positions(self._element_ptr, elements)[0]]

    def _flush(self) -> None:
        """Compact state back into the full arrays."""
        if self._rows.flush(self):
            self._dirty = True

    def _rebuild(self, temperature: np.ndarray) -> None:
        """New followed set: drop contacts now cold at both ends and the interface
        (``kernels.rebuild_rows``, if any, does it compiled)."""
        self._flush()
        rebuild = getattr(getattr(self, "kernels", None), "rebuild_rows", None)
        if rebuild is not None:
            self._h0 = rebuild(self, temperature)
            self._dirty = False
            return
        idx = np.flatnonzero(self._followed)
        T, thr = temperature, self.threshold
        na = len(T)
        keep = self._above[idx]
        fa, fb = self.first[idx], self.second[idx]
        inside = (fa < na) & (fb < na)
        keep = keep | (
            inside & ((T[np.minimum(fa, na - 1)] >= thr) | (T[np.minimum(fb, na - 1)] >= thr))
        )
        self._followed[idx[~keep]] = False
        idx = idx[keep]
        # fully healed contacts first: the rows still healing are then one slice, and the
        # ones appended later (new contacts) extend it
        healing = self.integral[idx] < 1.0
        idx = idx[np.argsort(healing, kind="stable")]
        self._h0 = len(idx) - int(healing.sum())
        self._rows.reset(idx, self)
        self._dirty = False

    def activate(self, new: slice, temperature: np.ndarray, time: float) -> None:
        """Elements ``new`` were deposited at ``time``: their contacts to earlier ones form."""
        T, thr = temperature, self.threshold
        self._hot_elements[new] = T[new] >= thr
        lo, hi = self._second_ptr[new.start], self._second_ptr[new.stop]
        ids = self._by_second[lo:hi]
        if not len(ids):
            return
        fa, fb, w = self.first[ids], self.second[ids], self.weight[ids]
        tif = T[fb] + w * (T[fa] - T[fb])
        above = tif >= thr
        log_rate, rate = self.rate.with_log(tif)
        state = {
            "peak": tif,
            "time_above": self.time_above[ids],
            "integral": self.integral[ids],
            "_above": above,
            "_rate_prev": rate,
            "_log_rate_prev": log_rate,
            "_tif": tif,
            "_t_heal": np.full(len(ids), time),
        }
        self.formed_time[ids] = time
        self.cover_temperature[ids] = T[fa]
        self.ever_above[ids] |= above
        self._followed[ids] = True
        self._activations += 1
        if self._dirty or self._rows.k is None or self._activations % PRUNE_EVERY == 0:
            for name, values in state.items():
                getattr(self, name)[ids] = values
            self._dirty = True
            return
        # append to the compact set (finished contacts are dropped every PRUNE_EVERY)
        self._rows.append(ids, state)

    def any_above(self) -> bool:
        self._flush()
        return bool(self._above.any())

    # ------------------------------------------------------------------ steps
    def step(
        self,
        t0: float,
        dt: float,
        before: np.ndarray,
        after: np.ndarray,
        risen: np.ndarray | None = None,
        mid: np.ndarray | None = None,
    ) -> None:
        """Account one step from ``before`` (at ``t0``) to ``after`` (at ``t0 + dt``).

        ``before`` and ``after`` hold element temperatures indexed like the contacts' ends
        (they may stop after the last deposited element); each followed contact keeps its
        interface temperature of the last step, ``before`` gives it to the contacts that
        come back. ``risen``: the elements that rose above the threshold in this step, if
        the caller knows them; ``mid``: the element temperatures at ``t0 + dt/2``, as
        :meth:`ElementRecord.step` takes them.
        """
        if risen is None:
            hot = after >= self.threshold
            known = self._hot_elements[: len(after)]
            risen = np.flatnonzero(hot > known)
            known[:] = hot
        heal = self.heal_due(t0 + dt)
        if self.prepare(t0, before, after, risen):
            self._step_rows(t0, dt, after, mid, heal)

    def heal_due(self, t_end: float) -> bool:
        """Whether the step ending at ``t_end`` takes every healing row's integral (see
        ``heal_span``); notes the step's end."""
        self._t_end = t_end
        if t_end < self._heal_next - _DUE_SLACK:
            return False
        self._heal_next = t_end + self.heal_span
        return True

    def prepare(self, t0: float, before: np.ndarray, after: np.ndarray, risen: np.ndarray) -> int:
        """The first part of a :meth:`step` from ``t0``: the contacts of the elements
        ``risen`` above the threshold come back, and the followed rows are rebuilt if they
        must be; returns how many rows the step then updates."""
        # reheats: an element rising above the threshold brings its contacts back
        if len(risen):
            back = self._contacts_of(risen)
            back = unique_sorted(back[~np.isnan(self.formed_time[back]) & ~self._followed[back]])
            if len(back):
                # their interface temperature of the step's start, as if they had been
                # followed all along (what they kept is from when they left)
                fa, fb = self.first[back], self.second[back]
                tif = before[fb] + self.weight[back] * (before[fa] - before[fb])
                self._tif[back] = tif
                self._log_rate_prev[back], self._rate_prev[back] = self.rate.with_log(tif)
                self._t_heal[back] = t0
                self._followed[back] = True
                if self._rows.k is None or self._dirty:
                    self._dirty = True
                else:  # after the last row, as new contacts are (no rebuild for them)
                    self._rows.append(
                        back, {name: getattr(self, name)[back] for name in self._STATE}
                    )
        if self._dirty:
            self._rebuild(after)
        return self._rows.k or 0

    def _step_rows(
        self,
        t0: float,
        dt: float,
        after: np.ndarray,
        mid: np.ndarray | None = None,
        heal: bool = True,
    ) -> None:
        """The rest of a :meth:`step`: the followed rows' interface temperatures, peaks,
        crossings, time above and healing (of every healing row with ``heal``, else of
        those below the threshold at an end of the step)."""
        thr, k = self.threshold, self._rows.k or 0
        a = self._rows.arr
        t_b = a["_tif"][:k]
        t_a = self._rows.interface(after)
        peak = a["peak"][:k]
        np.fmax(peak, t_a, out=peak)
        was = a["_above"][:k]
        now = t_a >= thr
        if mid is not None:
            self._quadratic_rows(t0, dt, t_b, self._rows.interface(mid), t_a, was, now)
        else:
            self._chord_rows(t0, dt, t_b, t_a, was, now)
        # healing: the rate's mean over the step taken as exponential (bonds.log_mean);
        # the fully healed (integral >= 1) rows come before _h0 from the next set change on
        if self._h0 < k:
            rows = slice(self._h0, k)
            if not heal:  # (where the rate starts or stops, at once)
                rows = self._h0 + np.flatnonzero(~(was[rows] & now[rows]))
            self._heal_rows(rows, t_a[rows], t0 + dt)
        was[:] = now
        t_b[:] = t_a

    def _heal_rows(self, rows: slice | np.ndarray, t_a: np.ndarray, t_end: float) -> None:
        """The integral of followed ``rows`` (interface temperatures ``t_a``) to ``t_end``."""
        a = self._rows.arr
        since = (a[name][rows] for name in ("_t_heal", "_rate_prev", "_log_rate_prev"))
        gain, r, log_r = _healing_since(self.rate, t_a, t_end, *since)
        a["integral"][rows] += gain
        a["_rate_prev"][rows], a["_log_rate_prev"][rows] = r, log_r
        a["_t_heal"][rows] = t_end

    def _quadratic_rows(self, t0, dt, t_b, t_m, t_a, was, now) -> None:  # noqa: ANN001
        """Time above and crossings of the rows on the quadratic of their interface."""
        a = self._rows.arr
        cand, kind, where, went_up = _time_above_on_quadratic(
            a["time_above"][: len(t_a)], dt, (t_b, t_m, t_a), was, now, self.threshold
        )
        ids = a["idx"][cand]
        fell = kind == 1
        self.last_below[ids[fell]] = t0 + where[fell] * dt
        self.last_below[ids[kind == 2]] = np.nan
        self.ever_above[ids[went_up]] = True

    def _chord_rows(self, t0, dt, t_b, t_a, was, now) -> None:  # noqa: ANN001
        """Time above and crossings of the rows on the chord of the step."""
        thr, time_above = self.threshold, self._rows.arr["time_above"][: len(t_a)]
        a = self._rows.arr
        np.add(time_above, dt, out=time_above, where=was)
        flips = now != was
        if flips.any():
            # crossings: the part of the step above, interpolated
            changed = np.flatnonzero(flips)
            b, af = t_b[changed], t_a[changed]
            cross = np.clip((b - thr) / (b - af), 0.0, 1.0)
            down = was[changed]
            time_above[changed] += np.where(down, cross - 1.0, 1.0 - cross) * dt
            ids = a["idx"][changed]
            self.last_below[ids[down]] = t0 + cross[down] * dt
            self.last_below[ids[~down]] = np.nan
            self.ever_above[ids[~down]] = True

    # ------------------------------------------------------------------ subsets
    def take(self, elements: np.ndarray, n_local: int) -> ContactRecord:
        """A record of the contacts between ``elements`` alone, their ends renumbered as
        positions in ``elements`` (sorted); see :meth:`put`. The followed rows stay as
        they are (no rebuild follows). ``kernels.take_contacts``, if any, computes the
        arrays of :meth:`_take_arrays` (compiled)."""
        if self._local is None:  # (built once, on the record that is taken from)
            self._local = np.full(len(self._element_ptr), -1, np.int64)
            self._by_first, self._first_ptr = grouped(self.first, len(self._element_ptr) - 1)
        kernels = getattr(self, "kernels", None)
        arrays = getattr(kernels, "take_contacts", None) or ContactRecord._take_arrays
        cand, ends, index, state, kept = arrays(self, elements)
        sub = ContactRecord.__new__(ContactRecord)
        sub.first, sub.second, sub.weight = ends
        sub.threshold, sub.rate = self.threshold, self.rate
        sub._setup(n_local, len(cand), state=False, index=index)
        sub.kernels = kernels
        for name, values in (state | kept).items():
            setattr(sub, name, values)
        sub._hot_elements = self._hot_elements[elements]
        sub._ids = cand
        sub._elements = elements
        return sub

    def _take_arrays(self, elements: np.ndarray) -> tuple:
        """:meth:`take`'s contacts ``cand`` among ``elements``, ``(first, second, weight)``
        of them in the sub-record, its indexes (None: :meth:`_setup` computes them) and
        their state and kept arrays by name."""
        local = self._local
        assert local is not None
        local[elements] = np.arange(len(elements))
        # each contact once: by its first element, then kept if the second is taken too
        cand = self._by_first[segment_positions(self._first_ptr, elements)[0]]
        cand = np.sort(cand[local[self.second[cand]] >= 0])
        ends = (local[self.first[cand]], local[self.second[cand]], self.weight[cand])
        local[elements] = -1
        kept = {name: getattr(self, name)[cand] for name in _KEPT}
        return cand, ends, None, self._rows.read(cand, self), kept

    def put(self, sub: ContactRecord) -> None:
        """Write back what ``sub = self.take(...)`` went through: into the full arrays, and
        into the followed rows for the contacts that have one; contacts the sub-record
        follows and the rows do not join them. ``kernels.put_contacts``, if any, does
        :meth:`_put_arrays` (compiled)."""
        sub._flush()
        ids, rows = sub._ids, self._rows
        kernels = getattr(self, "kernels", None)
        have = (getattr(kernels, "put_contacts", None) or ContactRecord._put_arrays)(self, sub)
        self._hot_elements[sub._elements] = sub._hot_elements
        self._puts += 1
        if rows.k is None or self._dirty or self._puts % PRUNE_EVERY_PUTS == 0:
            self._dirty = True  # (and finished contacts leave at the rebuild)
            return
        join = ~have & sub._followed
        if join.any():
            rows.append(ids[join], {name: getattr(sub, name)[join] for name in self._STATE})

    def _put_arrays(self, sub: ContactRecord) -> np.ndarray:
        """:meth:`put`'s writes of ``sub`` (flushed): its state and kept arrays into the
        full arrays and its state into the rows of the contacts that have one; returns
        which had."""
        ids, rows = sub._ids, self._rows
        if rows.k is not None:
            # a contact the sub-record left (cold at both ends) keeps what it went through
            # there, but its interface temperature (and rate) of the last step are the
            # rows' here, stepped to the end just before; their contacts stay followed
            # (a reheat would otherwise give them a second row)
            at = rows.row_of[ids]
            left = np.flatnonzero((at >= 0) & ~sub._followed)
            for name in _FRESH:
                getattr(sub, name)[left] = rows.arr[name][at[left]]
            sub._followed[left] = True
        for name in (*self._STATE, *_KEPT):
            getattr(self, name)[ids] = getattr(sub, name)
        return rows.write(ids, {name: getattr(sub, name) for name in self._STATE})

    # ------------------------------------------------------------------ results
    def results(self) -> dict[str, np.ndarray]:
        """Per-contact results, shape (m,) each (see the module docstring)."""
        self._flush()
        self._dirty = True
        formed = ~np.isnan(self.formed_time)
        healing = np.minimum(1.0, self._integral_to_end() ** 0.25)
        to_last = np.where(self.ever_above, self.last_below - self.formed_time, 0.0)
        to_last = np.where(self._above, np.nan, to_last)
        return {
            "peak": self.peak,
            "time_above": np.where(formed, self.time_above, np.nan),
            "time_to_last_below": np.where(formed, to_last, np.nan),
            "healing": np.where(formed, healing, np.nan),
            "cover_temperature": self.cover_temperature,
        }

    def _integral_to_end(self) -> np.ndarray:
        """The integral with what ``heal_span`` left of it to the last step's end (the
        state itself unchanged: a run goes on as it would have)."""
        ids = np.flatnonzero(self._followed & self._above & (self._t_heal < self._t_end))
        if not len(ids):
            return self.integral
        since = (self._t_heal[ids], self._rate_prev[ids], self._log_rate_prev[ids])
        out = self.integral.copy()
        out[ids] += _healing_since(self.rate, self._tif[ids], self._t_end, *since)[0]
        return out


def _healing_since(
    rate: HealingRate,
    t_if: np.ndarray,
    t_end: float,
    t_heal: np.ndarray,
    rate_prev: np.ndarray,
    log_rate_prev: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The healing integral's gain from ``t_heal`` to ``t_end`` (the rate's logarithmic
    mean from ``rate_prev`` to its value at the interface temperatures ``t_if``), and that
    rate with its log."""
    log_r, r = rate.with_log(t_if)
    return (t_end - t_heal) * log_mean(rate_prev, r, log_rate_prev, log_r), r, log_r
