"""Compiled and batched simulation of interconnected systems.

`control.input_output_response` on an `InterconnectedSystem` goes, on every
right-hand-side call, through python-control's per-block wrappers (array
conversions, parameter merging, a connection matrix product per block).
:func:`compile_system` resolves the wiring once, from the system's own
connection maps, into index gathers, and evaluates each block once per call in
dependency order (the order of
:class:`~iictrl.backends.ordered.OrderedInterconnectedSystem`), calling the
block's own update and output functions directly.

The result, a :class:`CompiledSystem`, serves two paths:

* a single deterministic run: ``simulate(compiled, ...)`` (any
  `scipy.integrate` method, the same guards and results as
  :func:`~iictrl.simulation.simulate`);
* a **batch** of N cases (parameter sets, initial states, noise
  realizations) integrated together by :func:`simulate_batch`, a
  fixed-step RK4 with zero-order-hold inputs, vectorized over the cases.

Blocks declare batch support with :func:`~iictrl.backends.ordered.set_batch`
(every iictrl block does; `StateSpace` blocks need nothing). A block without
the declaration is evaluated case by case in the batch path: slower, still
correct.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import control as ct

import logging
import time
import warnings

import numpy as np
from numpy.typing import ArrayLike

from .core import _CASE_ERRORS, CompiledSystem, _slice_param
from .._limits import check_batch_memory, rk4_steps
from .._progress import Progress, progress_mode
from ..errors import NonFiniteSignalError, SlowPathWarning
from .fused import FusedSystem, numba_available

__all__ = ["CompiledSystem", "compile_system", "simulate_batch",
           "BatchResult", "BACKENDS", "for_backend"]

#: Simulation backends of the studies (:func:`for_backend`).
BACKENDS = ("interconnect", "numpy", "numba", "auto")

_log = logging.getLogger("iictrl")

def compile_system(sys: ct.InterconnectedSystem, backend: str = "numpy",
                   ahead_of_time: bool = False) -> CompiledSystem:
    """Compile an interconnected system for fast and batched simulation.

    Parameters
    ----------
    sys : InterconnectedSystem
        Typically from :func:`~iictrl.wiring.closed_loop`; any nonlinear
        python-control interconnection of `NonlinearIOSystem` and
        `StateSpace` blocks without algebraic loops works.
    backend : {'numpy', 'numba', 'auto'}, optional
        'numpy' (default): the blocks' own Python functions, called
        directly. 'numba': single runs go through one generated,
        numba-compiled function (:mod:`iictrl.backends.fused`; needs the extra
        ``iictrl[fast]`` and a kernel for every block, which every iictrl
        block has); batches are unchanged. 'auto': 'numba' when numba is
        installed and the loop compiles on it, else 'numpy', the reason
        logged on the ``iictrl`` logger (as the campaigns and the command
        line decide).
    ahead_of_time : bool, optional
        Backend 'numba' only: single runs (``iictrl.simulate`` with
        ``method='RK45'``) and evaluations go through an extension module
        compiled ahead of time (:mod:`iictrl.backends.aot`; extra
        ``iictrl[aot]`` and a C compiler). Its first build takes about
        40 s for the AHV loop; later processes import it from the cache
        without starting numba's compiler. The results are those of the default
        just-in-time path, bit for bit. Default False.

    Returns
    -------
    CompiledSystem
        A :class:`~iictrl.backends.fused.FusedSystem` for backend 'numba'.

    Examples
    --------
    >>> import numpy as np, iictrl
    >>> from iictrl.studies.mds import mds_closed_loop
    >>> loop = mds_closed_loop('sigma')
    >>> fast = iictrl.compile_system(loop)
    >>> fast.safe_blocks          # every block is batch-capable
    []
    >>> x0 = iictrl.initial_state(loop)
    >>> bool(np.allclose(fast.dynamics(0.0, x0, [1.0, 0.0]),
    ...                  loop.dynamics(0.0, x0, [1.0, 0.0])))
    True
    """
    if backend not in ("numpy", "numba", "auto"):
        raise ValueError(f"backend must be 'numpy', 'numba' or 'auto', got "
                         f"{backend!r}")
    if ahead_of_time not in (True, False):
        raise ValueError(f"ahead_of_time must be True or False, got "
                         f"{ahead_of_time!r}")
    if ahead_of_time and backend != "numba":
        raise ValueError(f"ahead_of_time=True needs backend='numba', got "
                         f"backend={backend!r}")
    if backend == "auto":
        if not numba_available():
            _log.info("backend='auto': numba is not installed (extra "
                      "iictrl[fast]); the numpy backend is used")
            return CompiledSystem(sys)
        try:
            return FusedSystem(sys)
        except ValueError as exc:
            # a block without a numba kernel (e.g. a scheduled fault): the
            # numpy compiled path runs the same equations
            _log.info("backend='auto': %s; the numpy backend is used", exc)
            return CompiledSystem(sys)
    if backend == "numba":
        return FusedSystem(sys, ahead_of_time=ahead_of_time)
    return CompiledSystem(sys)


def for_backend(sys, backend="interconnect"):
    """The system to hand to :func:`~iictrl.simulation.simulate` for a
    backend.

    Parameters
    ----------
    sys : InterconnectedSystem
    backend : {'interconnect', 'numpy', 'numba', 'auto'} or None
        'interconnect' (or None): `sys` itself, evaluated by
        python-control's machinery in iictrl's one-pass order; 'numpy' and
        'numba': :func:`compile_system` with that backend; 'auto': 'numba'
        when numba is installed (extra ``iictrl[fast]``) and every block
        has a kernel, else 'numpy'.

    Returns
    -------
    InterconnectedSystem or CompiledSystem
    """
    if backend is None or backend == "interconnect":
        return sys
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS} or None, got "
                         f"{backend!r}")
    return compile_system(sys, backend=backend)


class BatchResult:
    """Outcome of :func:`simulate_batch`.

    Attributes
    ----------
    time : ndarray
        Output times [s].
    states, outputs, inputs : ndarray
        Shapes (N, nstates, nt), (N, len(output_labels), nt),
        (N, ninputs, nt); after a case failed, its samples are NaN.
        Inputs that every case shares are a read-only view of one row.
    output_labels : list of str
        The recorded outputs.
    status : list of str
        Per case: ``'ok'`` or ``'failed'``.
    errors : list
        Per case: None or the exception that stopped it (with its time).
    failed_at : ndarray
        Per case: time of the failure [s] (NaN if none).
    elapsed : float
        Wall time [s].
    """

    def __init__(self, sys, T, X, Y, U, status, errors, failed_at, elapsed,
                 output_labels=None):
        self._sys = sys
        self.output_labels = list(output_labels or sys.output_labels)
        self.time = T
        self.states, self.outputs, self.inputs = X, Y, U
        self.status, self.errors = status, errors
        self.failed_at = failed_at
        self.elapsed = elapsed

    def __len__(self):
        return len(self.status)

    def response(self, k):
        """Case `k` as a `control.TimeResponseData` with the signal names
        (samples up to its failure only, for a failed case)."""
        n = len(self.time)
        if self.status[k] != "ok":
            n = int(np.searchsorted(self.time, self.failed_at[k],
                                    side="right"))
            n = max(n, 1)
        s = self._sys
        have_x = self.states.shape[-1] == len(self.time)
        return ct.TimeResponseData(
            self.time[:n], self.outputs[k][:, :n],
            self.states[k][:, :n] if have_x else None,
            self.inputs[k][:, :n], issiso=False,
            output_labels=self.output_labels,
            state_labels=s.state_labels if have_x else None,
            input_labels=s.input_labels, sysname=s.name, return_x=have_x,
            title=f"Batch case {k} of {s.name} ({self.status[k]})")

    def responses(self):
        """Every case as `TimeResponseData` (see :meth:`response`)."""
        return [self.response(k) for k in range(len(self))]

    def to_dict(self):
        """The batch as a mapping of arrays, by signal name.

        Returns
        -------
        dict
            ``time`` (nt,) [s]; ``status`` (list of N str) and
            ``failed_at`` (N,) [s]; ``outputs``, ``states`` and ``inputs``:
            ``{signal name: array (N, nt)}`` in the system's units (views
            of the batch's arrays; ``states`` is empty when the states
            were not recorded). A failed case's samples after its failure
            are NaN.
        """
        have_x = self.states.shape[-1] == len(self.time)
        s = self._sys
        return {
            "time": self.time, "status": list(self.status),
            "failed_at": self.failed_at,
            "outputs": {n: self.outputs[:, i]
                        for i, n in enumerate(self.output_labels)},
            "states": ({n: self.states[:, i]
                        for i, n in enumerate(s.state_labels)}
                       if have_x else {}),
            "inputs": {n: self.inputs[:, i]
                       for i, n in enumerate(s.input_labels)}}


def _per_case(arr, shape_one, n, what):
    """Broadcast a shared value or a per-case stack to (n, *shape_one)."""
    arr = np.asarray(arr, float)
    if arr.shape == tuple(shape_one):
        return np.broadcast_to(arr, (n,) + tuple(shape_one))
    if arr.shape == (n,) + tuple(shape_one):
        return arr
    raise ValueError(f"{what} must have shape {tuple(shape_one)} (shared) "
                     f"or {(n,) + tuple(shape_one)} (per case), got "
                     f"{arr.shape}")


#: Largest |λ|·dt accepted for the fixed-step RK4 (its stability region
#: reaches 2.79 on the negative real axis and 2.83 on the imaginary one).
RK4_STABILITY = 2.5


def _check_rk4_step(cs, dt):
    """Refuse an RK4 step that the linear blocks make unstable (a fast
    pole with ``|λ|``·dt above :data:`RK4_STABILITY` blows the run up
    numerically, which would be reported as a diverged case)."""
    for b in cs.blocks:
        if b.kind != "ss" or not b.A.size:
            continue
        fastest = float(np.max(np.abs(np.linalg.eigvals(b.A))))
        if fastest * dt > RK4_STABILITY:
            raise ValueError(
                f"dt = {dt:g} s is too long for the fixed-step RK4: block "
                f"'{b.name}' has a pole of magnitude {fastest:.4g} 1/s, "
                f"which needs dt <= {RK4_STABILITY / fastest:.3g} s")


def simulate_batch(sys: ct.InterconnectedSystem | CompiledSystem,
                   T: ArrayLike, U: Mapping | ArrayLike | None = None,
                   X0: Mapping | ArrayLike | None = None,
                   n: int | None = None, params: Mapping | None = None,
                   dt: float | None = None, record_states: bool = True,
                   outputs: Sequence[str] | None = None,
                   threads: int | None = None,
                   lockstep: bool | None = None,
                   progress: bool | None = None) -> BatchResult:
    """Simulate N cases of one system together (fixed-step RK4, ZOH inputs).

    Parameters
    ----------
    sys : CompiledSystem or InterconnectedSystem
        Compiled on the fly if needed.
    T : array_like
        Output times [s], increasing; inputs are held over [T_k, T_k+1).
    U : float, array_like, dict or None, optional
        Inputs: as :func:`~iictrl.simulation.input_array` (shared by all
        cases), or an array of shape (N, ninputs, len(T)), or a dict whose
        values are scalars, arrays over T, or arrays of shape (N, len(T));
        an input left out must have a declared default.
    X0 : array_like, optional
        (nstates,) shared or (N, nstates) per case (default the system's
        :func:`~iictrl.wiring.initial_state`).
    n : int, optional
        Number of cases N (default from the shapes of U, X0).
    params : dict, optional
        ``{block name: {param: value}}``; values of batch-capable blocks
        may be per-case arrays (see :meth:`CompiledSystem.set_params`).
    dt : float, optional
        RK4 step [s]; each output interval is split into
        ceil((T_k+1 − T_k)/dt) equal steps (default: one step per
        interval). A step too long for the fastest pole of a linear block
        (``|λ|``·dt > :data:`RK4_STABILITY`) is refused with ValueError.
    record_states : bool, optional
        Keep the state trajectories (default True).
    outputs : sequence of str, optional
        Record only these outputs (default all): memory is N × len(T) ×
        8 bytes per recorded signal.
    threads : int, optional
        For a loop compiled with ``backend='numba'``, whose cases run in
        compiled code: threads to split them over (default one per CPU).
    lockstep : bool, optional
        For a loop compiled with ``backend='numba'``: integrate the cases
        of each thread's slice together, in slices of at most
        :data:`~iictrl.backends.fused.LOCKSTEP_MAX_CASES`, each stage of
        all of them in one call whose arrays hold the cases on their last
        axis (each traced kernel's straight-line code runs in a loop over
        the cases; a kernel called as written runs over rows), rather
        than one case after another. That function is generated for a
        slice width, the next power of two from 8 up to the limit (a
        shorter slice is padded with copies of its first case), so that
        its loops over the cases vectorize. Each case's numbers are the
        same either way. ``None`` (default): in lockstep when each thread has
        at least :data:`~iictrl.backends.fused.LOCKSTEP_MIN_CASES` cases
        (fewer do not pay for a lockstep call's fixed cost) and the loop
        allows it, that is when its kernels are traced or compile for
        rows over cases, and the only parameters that differ between
        cases are the named parameters of blocks' kernels (a plant's
        coefficients, as a campaign's draws); otherwise case by case,
        with a log message on the ``iictrl`` logger saying why when the
        loop does not allow it. ``True``: in lockstep or raise ValueError
        saying why not; ``False``: case by case. The lockstep form is
        generated and compiled at the first use of its width (measured
        with an empty cache on a 2-core machine, 2026-12-18: 23 s for
        the AHV loop) and cached like the single-case one. Ignored on the numpy
        backend, which always evaluates the cases together.
    progress : bool, optional
        Report progress: ``True`` a bar on stderr (tqdm's when installed,
        else a plain one); ``False`` nothing; ``None`` (default) a line
        on the ``iictrl`` logger every 10 s, so that only a long call
        says anything. The numpy path counts output samples, the numba
        path finished cases (a thread's slice at a time).

    Returns
    -------
    BatchResult
        A failed case (a guard raised for it: non-finite signal, vanishing
        ĝ, ...) stops alone: its error and time are recorded, its
        trajectory is kept up to the failure, and the others go on.
    """
    from ..simulation import complete_inputs, input_array
    from ..wiring import initial_state
    t0 = time.perf_counter()
    cs = sys if isinstance(sys, CompiledSystem) else compile_system(sys)
    T = np.asarray(T, float)
    if cs.safe_blocks:
        warnings.warn(
            f"simulate_batch: block(s) {cs.safe_blocks} declare no batch "
            f"evaluation and run case by case, in Python, at every "
            f"right-hand side (a batch can then be slower than its cases "
            f"run one after another); make them with iictrl.fast_nlsys, "
            f"or declare iictrl.set_batch", SlowPathWarning, stacklevel=2)
    if T.ndim != 1 or len(T) < 2 or not (np.diff(T) > 0).all():
        raise ValueError("T must be a 1-D array of at least 2 strictly "
                         "increasing time points")
    if dt is not None and not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be > 0 [s], got {dt!r}")
    if threads is not None and not (isinstance(threads, (int, np.integer))
                                    and threads >= 1):
        raise ValueError(f"threads must be an integer >= 1, got "
                         f"{threads!r}")
    if lockstep not in (None, True, False):
        raise ValueError(f"lockstep must be None, True or False, got "
                         f"{lockstep!r}")
    _check_rk4_step(cs, dt if dt is not None else float(np.max(np.diff(T))))
    # RK4 steps per output interval (refused beyond the bound, before
    # anything is allocated); both batch paths march by them
    steps = rk4_steps(T, dt)
    nt = len(T)
    # --- number of cases and per-case arrays
    sizes = set()
    if n is not None:
        if not (isinstance(n, (int, np.integer)) and n >= 1):
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        sizes.add(int(n))
    Uin = {} if U is None else U
    if isinstance(Uin, dict):
        for key, val in Uin.items():
            a = np.asarray(val)
            if a.ndim == 2:
                sizes.add(a.shape[0])
    else:
        a = np.asarray(U)
        if a.ndim == 3:
            sizes.add(a.shape[0])
    if X0 is not None and np.ndim(X0) == 2:
        sizes.add(np.shape(X0)[0])
    if len(sizes) > 1:
        raise ValueError(f"inconsistent number of cases in n, U and X0: "
                         f"{sorted(sizes)}")
    N = sizes.pop() if sizes else 1
    if isinstance(Uin, dict):
        Uin = complete_inputs(cs, Uin)
        # inputs the same for every case are held once (a campaign's
        # references: 48 MB less for 500 AHV cases over 150 s)
        shared = not any(np.ndim(v) == 2 for v in Uin.values())
        Uarr = np.zeros((1 if shared else N, cs.ninputs, nt))
        for key, val in Uin.items():
            a = np.asarray(val, float)
            if a.ndim > 2 or (a.ndim == 2 and a.shape != (N, nt)) or (
                    a.ndim == 1 and a.shape != (nt,)):
                raise ValueError(f"U[{key!r}] must be a scalar, an array of "
                                 f"shape ({nt},) or ({N}, {nt}) (cases x "
                                 f"time), got shape {a.shape}")
            j = cs.input_labels.index(key)
            Uarr[:, j, :] = a if a.ndim == 2 else np.broadcast_to(a, (nt,))
    else:
        a = np.asarray(Uin, float)
        Uarr = a if a.ndim == 3 else np.broadcast_to(
            input_array(cs, T, Uin), (N, cs.ninputs, nt))
        if Uarr.shape != (N, cs.ninputs, nt):
            raise ValueError(f"U must have shape ({N}, {cs.ninputs}, {nt}), "
                             f"got {Uarr.shape}")
    if not np.isfinite(Uarr).all():
        # (k = 0 for inputs shared by the cases: the first case's)
        k, j, i = np.argwhere(~np.isfinite(Uarr))[0]
        raise NonFiniteSignalError(
            f"simulate_batch: input '{cs.input_labels[j]}' of case {k} is "
            f"not finite at t = {T[i]:.6g} s", t=float(T[i]), block=cs.name,
            signal=cs.input_labels[j])
    # (N, ninputs, nt); a view of one row when the cases share it
    Uarr = np.broadcast_to(Uarr, (N, cs.ninputs, nt))
    x0 = initial_state(cs.system) if X0 is None else X0
    X = np.array(_per_case(x0, (cs.nstates,), N, "X0"), float).T.copy()
    if not np.isfinite(X).all():
        raise ValueError("X0 must be finite")
    if outputs is None:
        rows = np.arange(cs.noutputs)
    else:
        unknown = [o for o in outputs if o not in cs.output_labels]
        if unknown:
            raise ValueError(f"outputs: unknown signal(s) {unknown}; outputs "
                             f"are {cs.output_labels}")
        rows = np.array([cs.output_labels.index(o) for o in outputs], int)
    check_batch_memory(N, nt, len(rows) + (cs.nstates if record_states
                                           else 0))
    if progress not in (None, True, False):
        raise ValueError(f"progress must be None, True or False, got "
                         f"{progress!r}")
    report = Progress(N if isinstance(cs, FusedSystem) else nt - 1,
                      "log" if progress is None else progress_mode(progress),
                      unit="case" if isinstance(cs, FusedSystem)
                      else "sample", label="simulate_batch", final=False)
    saved = cs._params
    # (the fused form keeps its build; the batch's values, per case or
    # shared, go into each case's parameter vector)
    CompiledSystem.set_params(cs, params)
    # a list of N numbers is an array over the cases
    batch_params = {b: {k: _per_case_list(v, N) for k, v in vals.items()}
                    for b, vals in cs._params.items()}
    cs._params = batch_params
    try:
        if isinstance(cs, FusedSystem):
            Xs, Ys, status, errors, failed_at = cs._simulate_batch(
                T, Uarr, X, N, steps, record_states, batch_params, rows,
                threads, lockstep, report)
            return BatchResult(cs, T, Xs, Ys, np.asarray(Uarr), status,
                               errors, failed_at, time.perf_counter() - t0,
                               [cs.output_labels[r] for r in rows])
        return _simulate_batch(cs, T, Uarr, X, N, steps, record_states,
                               batch_params, t0, rows, report)
    finally:
        cs._params = saved
        report.close()


def _per_case_list(value, n):
    """A list or tuple of n numbers as an array over the cases; any other
    value unchanged."""
    if not isinstance(value, (list, tuple)) or len(value) != n:
        return value
    try:
        return np.asarray(value, float)
    except (TypeError, ValueError):
        return value


def _simulate_batch(cs, T, Uarr, X, N, steps, record_states, batch_params,
                    t0, rows, report=None):
    """The numpy batch path of :func:`simulate_batch` (a
    :class:`_BatchRun`; `steps`: RK4 steps per output interval; `report`
    a Progress counting output samples)."""
    run = _BatchRun(cs, T, Uarr, N, record_states, batch_params, rows)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        # overflow and NaN are caught per case by the guards
        run.march(X, steps, report)
    Xs = run.Xs if run.Xs is not None else np.full((N, cs.nstates, 1),
                                                   np.nan)
    return BatchResult(cs, T, Xs, run.Ys, np.asarray(Uarr), run.status,
                       run.errors, run.failed_at, time.perf_counter() - t0,
                       [cs.output_labels[r] for r in rows])


class _BatchRun:
    """One numpy batch run (internal): the live cases, their records, and
    the rule that a case whose evaluation fails stops alone (found by
    bisection), with its error and time."""

    def __init__(self, cs, T, Uarr, N, record_states, batch_params, rows):
        nt = len(T)
        self.cs, self.T, self.Uarr, self.N = cs, T, Uarr, N
        self.rows = rows
        self.batch_params = batch_params
        self.Xs = np.full((N, cs.nstates, nt), np.nan) if record_states \
            else None
        self.Ys = np.full((N, len(rows), nt), np.nan)
        self.status = ["ok"] * N
        self.errors = [None] * N
        self.failed_at = np.full(N, np.nan)
        self._cache = {}

    # -- parameters of a subset of the cases
    def case_params(self, idx):
        """The cases `idx` of array-valued (per-case) parameters."""
        return {b: {k: _slice_param(v, idx, self.N) for k, v in vals.items()}
                for b, vals in self.batch_params.items()}

    def params_for(self, idx):
        key = (len(idx), idx.tobytes())
        if key not in self._cache:
            self._cache.clear()
            self._cache[key] = self.case_params(idx) if len(idx) != self.N \
                else self.batch_params
        return self._cache[key]

    # -- evaluation with per-case failures
    def evaluate(self, fun, t, Xa, Ua, idx):
        """fun over the live cases; cases whose evaluation raises are
        returned as ``[(position, error)]`` (the rest are not evaluated
        again here)."""
        cs = self.cs
        try:
            return fun(t, Xa, Ua), None
        except _CASE_ERRORS as exc:
            if len(idx) == 1:
                return None, [(0, exc)]
            first_exc = exc
        # isolate the failing cases by bisection: about 2 log2(N)
        # sub-batch evaluations per failing case
        bad = []

        def search(pos):
            cs._params = self.case_params(idx[pos])
            try:
                fun(t, Xa[:, pos], Ua[:, pos])
                return
            except _CASE_ERRORS as exc:
                if len(pos) == 1:
                    bad.append((int(pos[0]), exc))
                    return
            half = len(pos) // 2
            search(pos[:half])
            search(pos[half:])
        search(np.arange(len(idx)))
        bad.sort(key=lambda item: item[0])
        cs._params = self.params_for(idx)
        if not bad:           # the batch failed but no case alone: rethrow
            raise first_exc
        return None, bad

    def kill(self, bad, t, idx):
        """Record the failed cases; the mask of the cases that go on."""
        for k, exc in bad:
            c = int(idx[k])
            self.status[c] = "failed"
            self.errors[c] = exc
            self.failed_at[c] = t
        keep = np.ones(len(idx), bool)
        keep[[k for k, _ in bad]] = False
        return keep

    def finite_check(self, Xa, t, idx):
        ok = np.isfinite(Xa).all(axis=0)
        if ok.all():
            return None
        bad = []
        for k in np.flatnonzero(~ok):
            j = int(np.flatnonzero(~np.isfinite(Xa[:, k]))[0])
            blk, st = self.cs.signal_owner(j)
            bad.append((int(k), NonFiniteSignalError(
                f"simulate_batch: state '{st}' of block '{blk}' is not "
                f"finite at t = {t:.6g} s (case {int(idx[k])})", t=float(t),
                block=blk, signal=st)))
        return bad

    def record(self, i, t, Xa, idx):
        """Outputs (and states) of the live cases at sample i."""
        Ua = self.Uarr[idx, :, i].T
        while len(idx):
            self.cs._params = self.params_for(idx)
            Y, bad = self.evaluate(self.cs._out, t, Xa, Ua, idx)
            if bad is None:
                self.Ys[idx, :, i] = Y[self.rows].T
                if self.Xs is not None:
                    self.Xs[idx, :, i] = Xa.T
                return Xa, idx
            keep = self.kill(bad, t, idx)
            Xa, idx, Ua = Xa[:, keep], idx[keep], Ua[:, keep]
        return Xa, idx

    # -- the time loop
    def march(self, X, steps, report=None):
        """March the live cases through T, `steps` RK4 steps per output
        interval (each interval reported to `report`, a Progress)."""
        T = self.T
        Xa, alive = self.record(0, T[0], X, np.arange(self.N))
        for i in range(len(T) - 1):
            if not len(alive):
                break
            span = T[i + 1] - T[i]
            m = int(steps[i])
            h = span / m
            for s in range(m):
                Xa, alive = self._step(T[i] + s * h, h, i, Xa, alive)
                if not len(alive):
                    break
            if len(alive):
                Xa, alive = self.record(i + 1, T[i + 1], Xa, alive)
            if report is not None:
                report.update(i + 1)
        return Xa, alive

    def _step(self, t, h, i, Xa, alive):
        """One RK4 step of the live cases (those that fail in it stop)."""
        while True:
            Ua = self.Uarr[alive, :, i].T
            self.cs._params = self.params_for(alive)
            step, bad = _rk4(self.cs._rhs, t, Xa, Ua, h, self.evaluate,
                             alive)
            if bad is None:
                bad = self.finite_check(step, t + h, alive)
                if bad is None:
                    return step, alive
            keep = self.kill(bad, t, alive)
            Xa, alive = Xa[:, keep], alive[keep]
            if not len(alive):
                return Xa, alive


def _rk4(f, t, X, U, h, evaluate, idx):
    k1, bad = evaluate(f, t, X, U, idx)
    if bad is not None:
        return None, bad
    k2, bad = evaluate(f, t + h / 2, X + (h / 2) * k1, U, idx)
    if bad is not None:
        return None, bad
    k3, bad = evaluate(f, t + h / 2, X + (h / 2) * k2, U, idx)
    if bad is not None:
        return None, bad
    k4, bad = evaluate(f, t + h, X + h * k3, U, idx)
    if bad is not None:
        return None, bad
    return X + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4), None
