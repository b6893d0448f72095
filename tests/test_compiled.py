"""The compiled fast set (numba): the same arithmetic as numpy's, so the same results, and
numba loaded only for parts big enough for it."""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys

import numpy as np
import pytest

import gcode_dem as gd
from gcode_dem.records import ContactRecord, FollowedRows
from gcode_dem.stepping import compiled
from gcode_dem.stepping.kernels import trbdf2_step

NEVER, ALWAYS = 10**12, 0

RESULTS = (
    "temperature",
    "time_above_tg",
    "last_below_tg_time",
    "reheat_peak_temperature",
    "contact_peak_temperature",
    "contact_bond_time",
    "contact_time_to_last_below",
    "contact_healing",
)


def _both(tp: gd.Toolpath, method: str = "multirate", **kw: object) -> tuple:
    runs = [
        gd.simulate(tp, gd.Parameters(method=method, compiled_min_elements=limit, **kw))
        for limit in (NEVER, ALWAYS)
    ]
    return tuple(runs)


def _assert_same(a, b, names=RESULTS) -> None:  # noqa: ANN001
    for name in names:
        x, y = np.asarray(a[name].values), np.asarray(b[name].values)
        assert np.array_equal(np.isnan(x), np.isnan(y)), name
        assert np.allclose(x, y, rtol=0, atol=1e-9, equal_nan=True), name


@pytest.fixture
def counted(monkeypatch):
    """How many fast-set record steps the compiled loop left to the records' own code."""
    calls = {"steps": 0, "left": 0}
    inner = compiled._steps

    def steps(i_start, m, *args):  # noqa: ANN001, ANN202
        stop = inner(i_start, m, *args)
        calls["steps"] += 1
        calls["left"] += stop < m
        return stop

    monkeypatch.setattr(compiled, "_steps", steps)
    return calls


@pytest.fixture
def passes(monkeypatch):
    """Why each call of the compiled fast-set pass returned (done, or an activation or a
    record step left to the records' own code)."""
    codes = {compiled._DONE: 0, compiled._ACTIVATE: 0, compiled._RECORD: 0}
    inner = compiled._fast_run

    def fast_run(*args):  # noqa: ANN002, ANN202
        code = inner(*args)
        codes[code] += 1
        return code

    monkeypatch.setattr(compiled, "_fast_run", fast_run)
    return codes


@pytest.fixture
def brought_back(monkeypatch):
    """How many times the records' own code brought contacts back on a reheat, by run."""
    counts: list[int] = []
    inner = ContactRecord.prepare

    def prepare(self, t0, before, after, risen):  # noqa: ANN001, ANN202
        followed = int(self._followed.sum())
        out = inner(self, t0, before, after, risen)
        counts[-1] += int(self._followed.sum()) > followed
        return out

    monkeypatch.setattr(ContactRecord, "prepare", prepare)
    return counts


def test_compiled_fast_set_gives_numpys_results(passes, brought_back):
    """Six layers: later layers reheat earlier elements above Tg, which brings their
    contacts back (in the compiled loop too, the rows having room), the rebuilds of the
    followed rows left to the records' own code, and the rest compiled, a macro step's
    fast set in one pass."""
    tp = gd.rectangle(6, 9, 9)
    runs = []
    for limit in (NEVER, ALWAYS):
        brought_back.append(0)
        runs.append(gd.simulate(tp, gd.Parameters(method="multirate", compiled_min_elements=limit)))
    a, b = runs
    _assert_same(a, b)
    assert brought_back[0] > 0 and brought_back[1] == 0, brought_back
    done, left = passes[compiled._DONE], passes[compiled._RECORD]
    assert done > 10 and 0 < left
    for ds in (a, b):
        assert ds.attrs["energy_balance_relative_error"] < 1e-10
    assert a.attrs["energy_balance_relative_error"] == pytest.approx(
        b.attrs["energy_balance_relative_error"], abs=1e-12
    )


def test_compiled_fast_set_leaves_activations_to_the_records(passes):
    """Macro steps of 0.6 s hold more depositions than the sub-record takes between two
    prunings of its followed rows: those activations are the records' own code."""
    a, b = _both(gd.rectangle(6, 8, 8), multirate_step=0.6)
    _assert_same(a, b)
    assert 0 < passes[compiled._ACTIVATE] < passes[compiled._DONE] + passes[compiled._RECORD]


@pytest.mark.parametrize("method", ["heun+trbdf2", "rk3+trbdf2"])
def test_compiled_explicit_method_gives_numpys_results(counted, method):
    """Heun's (or the third-order) steps of the whole deposited part and the records."""
    a, b = _both(gd.paper_dataset(1), method)
    _assert_same(a, b)
    assert counted["steps"] > 1000
    assert abs(a.attrs["energy_balance_relative_error"]) < 1e-10


@pytest.mark.parametrize(
    "kw",
    [
        {"track_bonds": False},  # the element record alone
        {"bond_temperature": 350.0},  # another threshold: the records' own code
        {"healing_model": "arrhenius"},
    ],
    ids=["no-bonds", "threshold", "arrhenius"],
)
def test_compiled_fast_set_variants(kw):
    a, b = _both(gd.rectangle(3, 6, 6), **kw)
    names = RESULTS if kw.get("track_bonds", True) else RESULTS[:4]
    _assert_same(a, b, names)


def test_numba_is_loaded_only_for_big_parts():
    code = (
        "import sys, gcode_dem as gd\n"
        "gd.simulate(gd.rectangle(2, 3, 5), gd.Parameters(method='multirate'))\n"
        "assert 'numba' not in sys.modules, 'numba loaded for a small part'\n"
        "gd.simulate(gd.rectangle(2, 3, 5),"
        " gd.Parameters(method='multirate', compiled_min_elements=10))\n"
        "assert 'numba' in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("copy_of", [lambda r: pickle.loads(pickle.dumps(r)), copy.deepcopy])
def test_followed_rows_copied_keep_their_block(copy_of):
    """The compiled loop writes the followed contacts' float state through one block; a
    checkpoint's copy must keep the dict's rows views of it."""
    names = ContactRecord._STATE
    rows = FollowedRows(names, np.zeros((5, 2), np.int64), np.ones((5, 2)))
    rows.reset(np.arange(3), {n: np.arange(3.0) + 10 * i for i, n in enumerate(names)})
    again = copy_of(rows)
    floats = [n for n in names if n != "_above"]
    for i, name in enumerate(floats):
        assert np.shares_memory(again.arr[name], again.block)
        again.block[i, 0] = -1.0
        assert again.arr[name][0] == -1.0
    # (the values kept, past the first row just set)
    assert np.array_equal(again.arr["_tif"][1:3], np.arange(1.0, 3.0) + 10 * names.index("_tif"))


def test_without_numba_the_numpy_path_with_a_warning():
    """numba is a dependency, but a platform without it still runs (numpy, warned)."""
    code = (
        "import sys, warnings\n"
        "sys.modules['numba'] = None  # import numba raises ImportError\n"
        "import gcode_dem as gd\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    ds = gd.simulate(gd.rectangle(2, 3, 5),"
        " gd.Parameters(method='multirate', compiled_min_elements=0))\n"
        "assert any('numba not usable' in str(w.message) for w in caught), caught\n"
        "assert ds.attrs['energy_balance_relative_error'] < 1e-10\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_compiled_depositions_change_the_state_as_its_own_code():
    """multirate's depositions of a macro step, compiled, against State.deposit at each
    event, events of one and of several elements: the same arrays, the same heat."""
    from gcode_dem.stepping.events import EVENT_RESOLUTION
    from gcode_dem.stepping.state import State

    model = gd.build_model(gd.rectangle(3, 5, 6))
    problem = model.problem
    dep = problem.deposition_time
    times = np.concatenate([dep[:20], dep[24:60:4]])  # then four elements an event
    states = [State(problem), State(problem)]
    local = np.arange(problem.n)
    ends, at_event = [], []
    for td in times:
        b = int(np.searchsorted(dep, td + EVENT_RESOLUTION, side="right"))
        ends.append(states[0].deposit(b))
        st = states[0]
        at_event.append((st.diag[ends[-1]], st.hA[ends[-1]] * st.n_open[ends[-1]]))
    flat = compiled.deposit_events(states[1], local, times, dep)
    times_out, lo, hi, ptr, changed, diag, air = flat
    for name in ("T", "w", "gp", "n_open", "diag", "na"):
        assert np.array_equal(getattr(states[0], name), getattr(states[1], name)), name
    assert states[1].deposited == pytest.approx(states[0].deposited, rel=1e-15)
    assert np.array_equal(changed, np.concatenate(ends))
    assert np.array_equal(diag, np.concatenate([d for d, _ in at_event]))
    assert np.array_equal(air, np.concatenate([a for _, a in at_event]))
    assert np.array_equal(ptr, np.concatenate([[0], np.cumsum([len(e) for e in ends])]))
    assert hi[-1] == states[0].na and (hi[:-1] == lo[1:]).all() and (hi - lo)[-1] == 4


@pytest.mark.parametrize("index", [np.int32, np.int64])
def test_compiled_csr_product_is_scipys_to_the_bit(index):
    """The big parts' CSR products compiled (two entries a pass): scipy's kernel's sums
    from what ``out`` holds, on all rows and on leading ones only, rows of every length
    (corner, edge and inner elements, one without contacts)."""
    import scipy.sparse as sp
    from scipy.sparse._sparsetools import csr_matvec

    K = gd.build_model(gd.rectangle(3, 5, 6)).network.conductance_matrix()
    A = sp.csr_array(sp.block_diag([-0.5 * K, sp.csr_array((1, 1))]))  # (the last row empty)
    n = A.shape[0]
    lengths = np.diff(A.indptr)
    assert 0 in lengths and len(set(lengths[lengths > 0] % 2)) == 2  # (odd and even)
    indptr, indices = A.indptr.astype(index), A.indices.astype(index)
    rng = np.random.default_rng(5)
    x = 300.0 + 200.0 * rng.random(n)
    for rows in (n, n // 3, 1, 0):
        start = rng.random(rows) * 1e3
        want, got = start.copy(), start.copy()
        csr_matvec(rows, n, indptr[: rows + 1], indices, A.data, x, want)
        compiled.csr_matvec(rows, n, indptr[: rows + 1], indices, A.data, x, got)
        assert np.array_equal(want, got), rows
        assert rows <= 1 or not np.array_equal(want, start)


@pytest.mark.parametrize("held", [False, True])
def test_compiled_conjugate_gradients_are_numpys_to_the_bit(held):
    """The slow solves' element-wise passes fused into compiled loops and their products
    compiled: the same iterates, so the same solution to the bit, and that solution solves
    the system."""
    import scipy.sparse as sp

    from gcode_dem.stepping.kernels import NUMPY_LOOPS, jacobi_cg, product_adder

    net = gd.build_model(gd.rectangle(4, 6, 7)).network
    K = net.conductance_matrix()
    n = K.shape[0]
    coef = net.capacity / 0.05 + 0.5 * (np.asarray(K.sum(axis=1)).ravel() + 1e-3)
    rng = np.random.default_rng(3)
    b, x0 = 1e-2 * rng.random(n) + coef * 400.0, np.full(n, 390.0)
    rows = np.arange(0, n, 7) if held else np.zeros(0, np.int64)
    b[rows], x0[rows] = 0.0, 0.0
    got = [
        jacobi_cg(
            product_adder(-0.5 * K, loops.matvec),
            coef,
            b,
            x0,
            np.zeros(n),
            1e-12,
            rows,
            loops=loops,
        )
        for loops in (NUMPY_LOOPS, compiled.COMPILED_LOOPS)
    ]
    assert compiled.COMPILED_LOOPS.matvec is compiled.csr_matvec
    assert np.array_equal(got[0], got[1])
    free = np.setdiff1d(np.arange(n), rows)
    A = (sp.diags_array(coef) - 0.5 * K).tocsr()[free][:, free]
    assert np.allclose(A @ got[1][free], b[free], rtol=1e-9, atol=0)
    assert np.all(got[1][rows] == 0.0)


def test_compiled_local_rows_are_numpys_to_the_bit():
    """The slow solves' rows around the fast set (multirate.rings_around: the rows within so
    many contacts by graph distance) and their first pass (kernels.LocalRows), compiled:
    numpy's rows, and the same solution to the bit."""
    import scipy.sparse.csgraph as csgraph

    from gcode_dem.stepping.kernels import NUMPY_LOOPS, LocalRows, jacobi_cg, product_adder
    from gcode_dem.stepping.multirate import rings_around

    K = gd.build_model(gd.rectangle(6, 10, 12)).problem.conductance_matrix
    n = K.shape[0]
    na, held = 650, np.arange(560, 600)  # (rows from na on: not yet deposited)
    in_set = np.zeros(n, bool)
    got = [f(K, held, 3, na, in_set) for f in (rings_around, compiled.rings_around)]
    assert not in_set.any()
    for a, b in zip(got[0], got[1], strict=True):
        assert np.array_equal(a, b)
    graph = K[:na][:, :na]
    dist = csgraph.shortest_path(graph, unweighted=True, indices=held).min(axis=0)
    assert np.array_equal(got[0][0], np.flatnonzero((dist >= 1) & (dist <= 3)))
    assert np.array_equal(got[0][1], np.flatnonzero((dist >= 1) & (dist <= 4)))
    coef = 0.5 * np.asarray(K.sum(axis=1)).ravel()[:na] + 2e-3
    rng = np.random.default_rng(4)
    b, x0 = coef * (400.0 + rng.random(na)), np.full(na, 399.0)
    b[held] = 0.0
    rows, touched = got[0]
    x = [
        jacobi_cg(
            product_adder(-0.5 * K, loops.matvec),
            coef,
            b,
            x0,
            np.zeros(n),
            1e-10,
            held,
            loops=loops,
            local=LocalRows(-0.5 * K, rows, touched, np.zeros(n)),
        )  # fmt: skip
        for loops in (NUMPY_LOOPS, compiled.COMPILED_LOOPS)
    ]
    assert np.array_equal(x[0], x[1])


@pytest.mark.parametrize("sources", [False, True])
def test_compiled_trbdf2_passes_are_numpys_to_the_bit(sources):
    """A TR-BDF2 step with the compiled element-wise passes: the numpy step's results to
    the bit, with and without the slow set's sources, guesses and booking weights."""
    from gcode_dem.stepping.kernels import NUMPY_LOOPS, ImplicitSystem, cached_solver

    model = gd.build_model(gd.rectangle(3, 5, 6))
    net = model.network
    K, n = net.conductance_matrix(), net.n
    diag = np.asarray(K.sum(axis=1)).ravel() + net.plate_conductance + net.face_convection
    rng = np.random.default_rng(5)
    T = 330.0 + 150.0 * rng.random(n)
    flux0 = K @ T - diag * T + net.face_convection * 300.0 + net.plate_conductance * 333.0
    extra = (rng.standard_normal(n), rng.standard_normal(n)) if sources else None
    guess = (T + 0.1, T - 0.2) if sources else None
    weight = (rng.random(n) > 0.2).astype(float) if sources else None
    got = []
    for loops in (NUMPY_LOOPS, compiled.COMPILED_LOOPS):
        cache: dict = {}

        def solve(h, b, x0, loops=loops, cache=cache):  # noqa: ANN001, ANN202
            return cached_solver(cache, K, diag, net.capacity, h, False, loops)(b, x0)

        system = ImplicitSystem(
            net.capacity, net.face_convection, net.plate_conductance, 300.0, solve, weight, loops
        )
        got.append(trbdf2_step(system, T, 0.3, (333.0, 332.9, 332.8), flux0, extra, guess))
    for a, b in zip(*got, strict=True):
        assert np.array_equal(a, b)
    assert np.all(np.isfinite(got[1][1])) and got[1][2] != 0.0


@pytest.mark.parametrize(
    ("window", "rings"), [((30, 60, 75), 3), ((30, 30, 75), 2), ((0, 5, 9), 6), ((70, 80, 85), 1)]
)
def test_compiled_fast_set_build_is_numpys(window, rings):
    """The fast set's elements and rows built in compiled code: numpy's arrays, and the
    set is what its definition says (the window, and the older elements within ``rings``
    contacts of the ringed ones, through older ones)."""
    import scipy.sparse.csgraph as csgraph

    from gcode_dem.stepping import multirate as mr

    K = gd.build_model(gd.rectangle(4, 5, 6)).network.conductance_matrix()
    n = K.shape[0]
    first_recent, first_ringed, n_next = window
    na0 = n_next - 3
    in_set, local = np.zeros(n, bool), np.full(n, -1, np.int64)
    args = (K, first_recent, first_ringed, n_next, rings, na0, in_set, local)
    want = mr.fast_set_rows(*args)
    local[:] = -1
    got = compiled.fast_set_rows(*args, np.empty(n, np.int64))
    assert np.array_equal(got[0], want[0])
    for a, b in zip(got[1] + got[2], want[1] + want[2], strict=True):
        assert np.array_equal(a, b)
    assert not in_set.any() and np.array_equal(local[got[0]], np.arange(len(got[0])))
    # the definition: hops through older elements only
    old = np.arange(n) < first_ringed
    sub = K.tocsr()[old][:, old] if first_ringed else None
    hops = np.full(n, np.inf)
    ringed = np.arange(first_ringed, n_next)
    first_hop = np.unique(K[ringed].indices)
    first_hop = first_hop[first_hop < first_ringed]
    if len(first_hop):
        d = csgraph.shortest_path(sub, unweighted=True, indices=first_hop).min(axis=0)
        hops[:first_ringed] = d + 1
    expect = np.union1d(np.flatnonzero(hops <= rings), np.arange(first_recent, n_next))
    assert np.array_equal(got[0], expect)


def _arrays(record: ContactRecord) -> dict:
    """A contact record's arrays and its followed rows' (the rows in use only)."""
    scratch = ("_local", "_by_first", "_first_ptr")  # (take's, not carried by a copy)
    out = {k: v for k, v in vars(record).items() if isinstance(v, np.ndarray)}
    out = {k: v for k, v in out.items() if k not in scratch}
    rows = record._rows
    out["k"] = np.array(-1 if rows.k is None else rows.k)
    k = rows.k or 0
    out |= {f"rows.{name}": v[:k] for name, v in rows.arr.items()}
    out |= {"rows.row_of": rows.row_of, "rows.p": rows._p_indices[: 2 * k]}
    return out


def _assert_bitwise(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].dtype == b[name].dtype, name
        assert np.array_equal(a[name], b[name], equal_nan=a[name].dtype.kind == "f"), name


def test_compiled_take_put_and_rebuild_are_numpys_to_the_bit(monkeypatch):
    """At every macro step of a run whose later layers reheat earlier ones (contacts coming
    back, rows rebuilt and appended to): the sub-record the compiled take makes, what the
    compiled put leaves in the record and the followed rows a compiled rebuild makes (of
    the record and of the sub-records) are numpy's, array by array."""
    take, put, rebuild = ContactRecord.take, ContactRecord.put, ContactRecord._rebuild
    seen = {"take": 0, "put": 0, "rows": 0, "left": 0, "rebuild": 0, "dropped": 0}

    def checked_rebuild(self, temperature):  # noqa: ANN001, ANN202
        if self.kernels is None:
            return rebuild(self, temperature)
        mine = copy.deepcopy(self)  # (without the kernels: numpy's rebuild)
        assert mine.kernels is None
        rebuild(mine, temperature)
        followed = int(self._followed.sum())
        rebuild(self, temperature)
        _assert_bitwise(_arrays(self), _arrays(mine))
        assert self._h0 == mine._h0 and self._dirty is mine._dirty is False
        seen["rebuild"] += 1
        seen["dropped"] += int(self._followed.sum()) < followed

    def checked_take(self, elements, n_local):  # noqa: ANN001, ANN202
        sub = take(self, elements, n_local)
        if self.kernels is not None:
            kernels, self.kernels = self.kernels, None  # (numpy's take)
            theirs = take(self, elements, n_local)
            self.kernels = kernels
            _assert_bitwise(_arrays(sub), _arrays(theirs))
            seen["take"] += 1
        return sub

    def checked_put(self, sub):  # noqa: ANN001, ANN202
        if self.kernels is not None:
            sub._flush()  # (what put does first; then: contacts the sub-record left)
            rows = self._rows
            left = (rows.row_of[sub._ids] >= 0) & ~sub._followed
            seen["left"] += rows.k is not None and bool(left.any())
            mine, theirs = copy.deepcopy((self, sub))  # (without the kernels: numpy's put)
            assert mine.kernels is None
            put(mine, theirs)
            put(self, sub)
            _assert_bitwise(_arrays(self), _arrays(mine))
            seen["put"] += 1
            seen["rows"] += self._rows.k is not None
        else:
            put(self, sub)

    monkeypatch.setattr(ContactRecord, "take", checked_take)
    monkeypatch.setattr(ContactRecord, "put", checked_put)
    monkeypatch.setattr(ContactRecord, "_rebuild", checked_rebuild)
    gd.simulate(gd.rectangle(7, 10, 12), gd.Parameters(method="multirate", compiled_min_elements=0))
    assert seen["take"] == seen["put"] > 30 and seen["rows"] > 20 and seen["left"] > 0, seen
    assert seen["rebuild"] > seen["take"] and seen["dropped"] > 0, seen


def test_compiled_macro_step_passes_are_numpys_to_the_bit():
    """The macro step's whole-part passes (the slow set's quadratic through its TR-BDF2
    values, a trajectory at a time, the fast set's prediction) as numpy's."""
    from gcode_dem.stepping import multirate as mr

    rng = np.random.default_rng(3)
    n, k, h = 5_000, 4_000, 0.245
    x0, x_mid, x_end, prev = (400.0 + 50.0 * rng.random(n) for _ in range(4))
    prev[rng.random(n) < 0.1] = 0.0  # (not yet deposited at the last step's start)
    for mine, theirs in zip(
        compiled.quadratic_through(x0, x_mid, x_end, h),
        mr.quadratic_through(x0, x_mid, x_end, h),
        strict=True,
    ):
        assert np.array_equal(mine, theirs)
    a, b = mr.quadratic_through(x0[:k], x_mid[:k], x_end[:k], h)
    assert np.array_equal(
        compiled.along(x0, x_mid, x_end, 0.3 * h), mr.along(x0, x_mid, x_end, 0.3 * h)
    )

    class Owner:  # what _Multirate._prediction reads
        compiled, prev_T, prev_t = None, prev, 10.0
        params = gd.Parameters(method="multirate")
        prev_quad = (a, b, h, rng.random(k) < 0.7)

    owner = Owner()
    for quad in (Owner.prev_quad, None):
        owner.prev_quad, owner.compiled = quad, None
        theirs = mr._Multirate._prediction(owner, x0, 10.25)
        owner.compiled = compiled.CompiledHeun
        mine = mr._Multirate._prediction(owner, x0, 10.25)
        assert all(np.array_equal(u, v) for u, v in zip(mine, theirs, strict=True))
        assert bool(np.any(theirs[1] != 0.0)) is (quad is not None)
