"""Command-filtered backstepping with the I&I σ-modified adaptive law.

A plant in parametric strict-feedback form (paper eq. (1), Assumption 2) is
described step by step with :class:`StrictFeedbackStep`::

    ẋ_i = f0_i(s) + θ_i1ᵀ φ_i1(s) + (θ_i2ᵀ φ_i2(s)) x_{i+1} + Δ_i

where s are measured signals, f0_i a known drift, x_{n+1} the plant input.
:func:`ii_controller` turns the description and per-step
:class:`~iictrl.adaptive.StepGains` into the controller of §3.1 as one
`NonlinearIOSystem`. Step i (the reading of docs/method.md;
x̄_0 = x̄_{n+1} = ξ_{n+1} = 0, ĝ_0 = 0)::

    x̃_i        = x_i − x_ic,   x̄_i = x̃_i − ξ_i
    x_{i+1,cd} = [−k_i x̃_i − f0_i − (θ̂_i1+β_i1)ᵀφ_i1 + ẋ_ic
                  − ĝ_{i−1} x̄_{i−1}] / ĝ_i
    ξ̇_i        = −k_i ξ_i + ĝ_i (x_{i+1,c} − x_{i+1,cd} + ξ_{i+1})
    β_i        = r_i Φ_i x̄_i,  Φ_i = [φ_i1; φ_i2 x_{i+1}]
    dθ̂_i/dt    = r_i Φ_i [k_i x̄_i + ĝ_{i−1} x̄_{i−1} − ĝ_i x̄_{i+1}]
                 − r_i σ_i (θ̂_i + β_i − θ0_i)

with ĝ_i = (θ̂_i2 + β_i2)ᵀ φ_i2. Known entries of θ_i are used at their
value and get no state. The desired commands x_{i+1,cd} (and u_cd) leave
the block; constrained command filters
(:func:`~iictrl.filters.command_filter`) return x_{i+1,c}, ẋ_{i+1,c} (and
u_c) to it.
"""

from __future__ import annotations

import control as ct

from dataclasses import dataclass, field
from typing import Callable, Mapping, Optional, Sequence

import numpy as np

from . import _validate as v
from .adaptive import ResolvedLaw, StepGains, ii_beta, modified_rate
from .errors import NonFiniteSignalError, VanishingEffectivenessError
from .backends.elementwise import rows
from .backends.ordered import Block
from .filters import filter_output_names

__all__ = ["StrictFeedbackStep", "StrictFeedbackModel", "ii_controller",
           "IIController", "step_signal_names", "controller_law"]


@dataclass(frozen=True)
class StrictFeedbackStep:
    """One step ẋ_i = f0_i + θ_i1ᵀφ_i1 + (θ_i2ᵀφ_i2) x_{i+1} of eq. (1).

    Parameters
    ----------
    state : str
        Name of the measured signal x_i.
    theta1 : sequence of str, optional
        Names of the entries of θ_i1 (drift parameters); may be empty.
    phi1 : callable, optional
        The regressor φ_i1, of length ``len(theta1)``: one made by
        :func:`~iictrl.fastsys.regressor` (the form for every backend,
        written once: "Regressors" in the own-plant tutorial), or a plain
        ``phi1(s)`` with `s` a mapping of signal names to values (the
        python and numpy paths; the numba backend needs a kernel, which
        the regressor form has). None means a vector of ones.
    theta2 : sequence of str
        Names of the entries of θ_i2 (control-effectiveness parameters);
        at least one, since g_i ≠ 0 (Assumption 2).
    phi2 : callable, optional
        The regressor φ_i2, of length ``len(theta2)``, in the form of
        `phi1`; None means ones.
    known : mapping, optional
        ``{name: value}`` for entries of θ_i1/θ_i2 that are known: they are
        used at that value and not adapted.
    drift : callable, optional
        The known part f0_i of ẋ_i (for example −g sin γ in the AHV
        velocity loop), a float, in the form of `phi1`. None means 0.
    signals : sequence of str, optional
        Further measured signals the callables read from `s` (the states of
        all steps and the applied input are always there).
    """

    state: str
    theta1: Sequence[str] = ()
    phi1: Optional[Callable] = None
    theta2: Sequence[str] = ()
    phi2: Optional[Callable] = None
    known: Mapping[str, float] = field(default_factory=dict)
    drift: Optional[Callable] = None
    signals: Sequence[str] = ()

    def __post_init__(self):
        if not isinstance(self.state, str) or not self.state:
            raise TypeError(f"state must be a non-empty string, got "
                            f"{self.state!r}")
        label = f"step '{self.state}'"
        object.__setattr__(self, "theta1",
                           v.signal_names(self.theta1, f"{label}: theta1"))
        object.__setattr__(self, "theta2",
                           v.signal_names(self.theta2, f"{label}: theta2"))
        if not self.theta2:
            raise ValueError(f"{label}: theta2 must name at least one "
                             f"parameter (g_i = θ_i2ᵀφ_i2 must not be 0)")
        both = self.theta1 + self.theta2
        if len(set(both)) != len(both):
            raise ValueError(f"{label}: theta1 and theta2 share a name: "
                             f"{both}")
        known = dict(self.known)
        extra = set(known) - set(both)
        if extra:
            raise ValueError(f"{label}: known names {sorted(extra)} are not "
                             f"in theta1 or theta2 {list(both)}")
        known = {p: v.real_scalar(val, f"{label}: known[{p!r}]")
                 for p, val in known.items()}
        object.__setattr__(self, "known", known)
        for attr in ("phi1", "phi2", "drift"):
            fun = getattr(self, attr)
            if fun is not None and not callable(fun):
                raise TypeError(f"{label}: {attr} must be callable or None, "
                                f"got {fun!r}")
        object.__setattr__(self, "signals",
                           v.signal_names(self.signals, f"{label}: signals"))

    @classmethod
    def integrator(cls, state: str, gain: float = 1.0,
                   name: str | None = None) -> "StrictFeedbackStep":
        """A step ẋ_i = g·x_{i+1} with a known gain g and no drift.

        The kinematic steps of a mechanical plant (an angle whose rate is
        the next state, q̇ = w) have this form: nothing is estimated.

        Parameters
        ----------
        state : str
            Name of the measured signal x_i.
        gain : float, optional
            The known g (default 1; its unit is x_i's per x_{i+1}'s per
            second).
        name : str, optional
            Name of the gain parameter (default ``'g_<state>'``).

        Examples
        --------
        >>> step = StrictFeedbackStep.integrator("q")
        >>> step.theta2, step.known
        (('g_q',), {'g_q': 1.0})
        """
        p = f"g_{state}" if name is None else name
        return cls(state, theta2=(p,), known={p: gain})

    @property
    def parameters(self):
        """Names of θ_i = [θ_i1; θ_i2], in order."""
        return self.theta1 + self.theta2

    @property
    def estimated(self):
        """Names of the entries of θ_i that are adapted, in order."""
        return tuple(p for p in self.parameters if p not in self.known)


@dataclass(frozen=True)
class StrictFeedbackModel:
    """An n-step parametric strict-feedback plant, eq. (1).

    Parameters
    ----------
    steps : sequence of StrictFeedbackStep
        Steps 1..n; step i's x_{i+1} is step i+1's state, step n's is the
        plant input.
    input : str
        Base name of the plant input u. The controller outputs
        ``input + '_cd'`` and reads the filtered command ``input + '_c'``.
    applied : str, optional
        Name of the measured applied input used in Φ_n (default
        ``input + '_c'``, i.e. u = u_c; name an actuator output here when
        there are actuator dynamics).
    vectorized : bool, optional
        True if every regressor and drift callable also accepts signal
        values that are arrays of shape (N,) (one per case) and then
        returns arrays of shape (k, N) (regressors) or (N,) (drifts):
        plain numpy expressions do, constants must be broadcast (e.g.
        ``np.ones_like(x)`` instead of ``1.0`` in a list). The controller
        then declares batch support to the compiled simulation path
        (:mod:`iictrl.backends.compiled`); otherwise that path evaluates it
        case by case. Default: True when every callable is made by
        :func:`iictrl.regressor` (which handles batches itself), else
        False.
    """

    steps: Sequence[StrictFeedbackStep]
    input: str
    applied: Optional[str] = None
    vectorized: Optional[bool] = None

    def __post_init__(self):
        steps = tuple(self.steps)
        if not steps:
            raise ValueError("steps must contain at least one "
                             "StrictFeedbackStep")
        for j, st in enumerate(steps):
            if not isinstance(st, StrictFeedbackStep):
                raise TypeError(f"steps[{j}] must be a StrictFeedbackStep, "
                                f"got {type(st).__name__}")
        v.signal_names([st.state for st in steps], "steps (state names)")
        if self.vectorized is None:
            funs = [f for st in steps for f in (st.phi1, st.phi2, st.drift)
                    if f is not None]
            object.__setattr__(self, "vectorized", all(
                getattr(f, "batch_safe", False) for f in funs))
        names = [p for st in steps for p in st.parameters]
        if len(set(names)) != len(names):
            dup = sorted({p for p in names if names.count(p) > 1})
            raise ValueError(f"parameter names must be unique across steps; "
                             f"repeated: {dup}")
        if not isinstance(self.input, str) or not self.input:
            raise TypeError(f"input must be a non-empty string, got "
                            f"{self.input!r}")
        applied = self.applied or self.input + "_c"
        if not isinstance(applied, str):
            raise TypeError(f"applied must be a string, got {applied!r}")
        object.__setattr__(self, "steps", steps)
        object.__setattr__(self, "applied", applied)


def step_signal_names(model: StrictFeedbackModel,
                      reference: Sequence[str] = ("x_d", "x_d_dot")
                      ) -> list[dict]:
    """Names of the command signals of each step.

    Returns
    -------
    list of dict
        Per step: ``state``, ``command``, ``command_dot`` (x_ic, ẋ_ic),
        ``desired`` (x_{i+1,cd} output), ``next_command`` (x_{i+1,c}, used
        in ξ̇_i) and ``next_state`` (x_{i+1}, used in Φ_i).
    """
    reference = v.signal_names(reference, "reference", count=2)
    steps = model.steps
    out = []
    command = reference
    for i, st in enumerate(steps):
        last = i == len(steps) - 1
        desired = (model.input if last else steps[i + 1].state) + "_cd"
        next_cmd = filter_output_names(desired)
        out.append(dict(state=st.state, command=command[0],
                        command_dot=command[1], desired=desired,
                        next_command=next_cmd[0],
                        next_state=model.applied if last
                        else steps[i + 1].state))
        command = next_cmd
    return out


class _Step:
    """Resolved, array-form data of one step (internal)."""

    def __init__(self, index, spec, gains, names):
        self.index = index
        self.spec = spec
        self.names = names
        label = f"step {index + 1} ({spec.state})"
        self.label = label
        self.p1 = len(spec.theta1)
        self.p2 = len(spec.theta2)
        self.k = float(gains.k)
        self.g_min = float(gains.g_min)
        params = spec.parameters
        self.estimated = spec.estimated
        self.mask = np.array([p not in spec.known for p in params])
        self.theta_fixed = np.array([spec.known.get(p, 0.0) for p in params])
        (self.r, self.sigma, self.theta_c,
         self.theta_hat0) = gains.resolve(self.estimated, label)
        self.nest = len(self.estimated)
        self.law = ResolvedLaw(gains.modification, gains.estimator,
                               self.estimated, label)
        self.ce = gains.estimator == "lyapunov"     # no β


class IIController:
    """Right-hand side and outputs of the I&I backstepping controller.

    Built by :func:`ii_controller`; the `NonlinearIOSystem` it returns
    calls :meth:`update` and :meth:`output`. :meth:`evaluate` gives every
    intermediate quantity, for analysis and tests.

    Attributes
    ----------
    model : StrictFeedbackModel
        The plant description it was built from.
    gains : tuple of StepGains
        Its design, one per step, as given (for example to derive another
        law's gains with :func:`~iictrl.law_comparison.law_gains`).
    """

    def __init__(self, model, gains, reference, name):
        self.model = model
        self.name = name
        self.signal_map = step_signal_names(model, reference)
        steps = model.steps
        if len(gains) != len(steps):
            raise ValueError(f"gains must have one StepGains per step "
                             f"({len(steps)}), got {len(gains)}")
        for j, g in enumerate(gains):
            if not isinstance(g, StepGains):
                raise TypeError(f"gains[{j}] must be a StepGains, got "
                                f"{type(g).__name__}")
        self.gains = tuple(gains)
        self.steps = [_Step(i, st, g, self.signal_map[i])
                      for i, (st, g) in enumerate(zip(steps, gains))]

        # Inputs: measured signals first, then commands and their rates.
        measured = [st.state for st in steps]
        for st in steps:
            measured += [s for s in st.signals if s not in measured]
        if model.applied not in measured:
            measured.append(model.applied)
        commands = []
        for m in self.signal_map:
            commands += [m["command"], m["command_dot"]]
        commands.append(self.signal_map[-1]["next_command"])
        inputs = measured + [c for c in commands if c not in measured]
        self.inputs = v.signal_names(inputs, "controller inputs")
        self.measured = tuple(measured)
        self.nmeas = len(measured)
        idx = {s: j for j, s in enumerate(self.inputs)}
        for st, m in zip(self.steps, self.signal_map):
            st.i_state = idx[m["state"]]
            st.i_cmd = idx[m["command"]]
            st.i_cmd_dot = idx[m["command_dot"]]
            st.i_next_cmd = idx[m["next_command"]]
            st.i_next_state = idx[m["next_state"]]

        # States: integrators θ̂ of every step, then ξ of every step.
        states, offset = [], 0
        for st in self.steps:
            st.sl_theta = slice(offset, offset + st.nest)
            offset += st.nest
            states += [f"thetahat_{p}" for p in st.estimated]
        for st in self.steps:
            st.i_xi = offset
            offset += 1
            states.append(f"xi_{st.spec.state}")
        self.states = v.signal_names(states, "controller states")

        outputs = [m["desired"] for m in self.signal_map]
        outputs += [f"est_{p}" for st in self.steps for p in st.estimated]
        outputs += [f"xbar_{st.spec.state}" for st in self.steps]
        outputs += [f"ghat_{st.spec.state}" for st in self.steps]
        self.outputs = v.signal_names(outputs, "controller outputs")
        self.freeze = None           # None, 'integrators' or 'estimates'
        self.frozen_estimates = None

    # -- python-control callbacks -------------------------------------------
    def initial_state(self):
        """Default initial state ``{state name: value}`` (θ̂(0), ξ(0) = 0)."""
        x0 = {}
        for st in self.steps:
            for p, val in zip(st.estimated, st.theta_hat0):
                x0[f"thetahat_{p}"] = float(val)
            x0[f"xi_{st.spec.state}"] = 0.0
        return x0

    def update(self, t, x, u, params):
        """State derivative [dθ̂_1, …, dθ̂_n, ξ̇_1, …, ξ̇_n]."""
        return self._evaluate(t, x, u)[0]

    def output(self, t, x, u, params):
        """Outputs [x_{2,cd}, …, u_cd, estimates, x̄_i, ĝ_i]."""
        return self._evaluate(t, x, u)[1]

    # -- the design ---------------------------------------------------------
    def evaluate(self, t, x, u):
        """Every intermediate quantity of the control law, per step.

        Parameters
        ----------
        t : float
            Time [s].
        x : array_like
            Controller state, ordered as the block's states.
        u : array_like
            Controller input, ordered as the block's inputs.

        Returns
        -------
        list of dict
            Per step: ``xtilde``, ``xbar``, ``xi``, ``Phi`` (all entries of
            θ_i), ``beta`` and ``theta_est`` (θ̂ + β, estimated entries),
            ``theta`` (full estimate incl. known entries), ``ghat``,
            ``fhat`` (f0 + estimated drift), ``desired``, ``xi_dot``,
            ``theta_hat_dot``, ``coupling``.
        """
        x, u = np.asarray(x, float), np.asarray(u, float)
        dx, y, tr = self._evaluate(t, x, u, trace=True)
        return self._steps_from_trace(x, u, dx, y, tr)

    # -- the law on arrays ---------------------------------------------------
    def batch_update(self, t, X, U, params=None):
        """State derivatives for a batch: X (nstates, N), U (ninputs, N)."""
        return self._evaluate_batch(t, X, U)[0]

    def batch_output(self, t, X, U, params=None):
        """Outputs for a batch: (noutputs, N)."""
        return self._evaluate_batch(t, X, U)[1]

    def layout(self):
        """Integer layout and float constants of this law for
        :func:`ii_law` (see its docstring): ``(lay, p)``, int64 and float
        vectors, rebuilt when the freezing changes."""
        return self._layouts()[0]

    def _layouts(self):
        """``((lay, p), (lay, p) as lists)``, cached per freezing: the
        numpy paths index the lists (Python ints and floats are cheaper to
        index and combine than numpy scalars), numba the arrays."""
        frozen = self.frozen_estimates
        key = (self.freeze, None if frozen is None else
               tuple(np.asarray(f, float).tobytes() for f in frozen))
        cached = self.__dict__.get("_layout")
        if cached is None or cached[0] != key:
            lay, p = _layout(self)
            cached = (key, ((lay, p), (lay.tolist(), p.tolist())))
            self.__dict__["_layout"] = cached
        return cached[1]

    def _regressors(self, sig, n, t):
        """φ_1, φ_2 of every step stacked, and the drifts: (Σp1, n),
        (Σp2, n), (nsteps, n), or 1-D for one case (n None)."""
        cols = () if n is None else (n,)
        phi1 = [_regressor_batch(st.spec.phi1, sig, st.p1, n, st, "phi1", t)
                for st in self.steps]
        phi2 = [_regressor_batch(st.spec.phi2, sig, st.p2, n, st, "phi2", t)
                for st in self.steps]
        drift = np.zeros((len(self.steps),) + cols)
        for i, st in enumerate(self.steps):
            if st.spec.drift is not None:
                drift[i] = st.spec.drift(sig)
        empty = np.zeros((0,) + cols)
        return (np.concatenate(phi1 + [empty]),
                np.concatenate(phi2 + [empty]), drift)

    def _evaluate_batch(self, t, X, U, trace=False):
        """The law for N cases at once: X (nstates, N), U (ninputs, N) ->
        (dX, Y), from :func:`ii_law`, the one definition every backend
        runs; with 1-D X and U, one case (:meth:`_evaluate`).

        Raises VanishingEffectivenessError or NonFiniteSignalError naming
        the step, signal and (in a batch) the first failing case.
        """
        key = (t, X.ndim, X.tobytes(), U.tobytes(), trace, self.freeze,
               id(self.frozen_estimates))
        cache = self.__dict__.get("_batch_cache")
        if cache is not None and cache[0] == key:
            return cache[1]
        n = X.shape[1] if X.ndim == 2 else None
        by_input = U.reshape(len(U), -1)
        if not np.isfinite(by_input).all():
            j = int(np.flatnonzero(~np.isfinite(by_input).all(axis=1))[0])
            raise NonFiniteSignalError(
                f"controller '{self.name}': input '{self.inputs[j]}' is not "
                f"finite at t = {t:.6g} s", t=t, block=self.name,
                signal=self.inputs[j])
        if n is None:       # one case: the regressors get floats
            sig = dict(zip(self.measured, U[:self.nmeas].tolist()))
        else:
            sig = {name: U[j] for j, name in enumerate(self.measured)}
        phi1, phi2, drift = self._regressors(sig, n, t)
        lay, p = self._layouts()[1]
        tr = np.empty((self._trace_rows if trace else 0,) + X.shape[1:])
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            dX, Y, nbad = ii_law(t, X, U, p, lay, phi1, phi2, drift, tr)
        if np.any(nbad):
            self._vanishing(t, Y.reshape(len(Y), -1), n)
        if not (np.isfinite(dX).all() and np.isfinite(Y).all()):
            names = list(self.states) + list(self.outputs)
            good = np.concatenate([
                np.isfinite(dX.reshape(len(dX), -1)).all(axis=1),
                np.isfinite(Y.reshape(len(Y), -1)).all(axis=1)])
            bad = names[int(np.flatnonzero(~good)[0])]
            raise NonFiniteSignalError(
                f"controller '{self.name}': '{bad}' is not finite at "
                f"t = {t:.6g} s", t=t, block=self.name, signal=bad)
        res = (dX, Y, tr) if trace else (dX, Y)
        self.__dict__["_batch_cache"] = (key, res)
        return res

    def _vanishing(self, t, Y, n):
        """Raise the error of the first step and case with |ĝ| < g_min."""
        ns, nest = len(self.steps), sum(st.nest for st in self.steps)
        for st in self.steps:
            ghat = Y[2 * ns + nest + st.index]
            bad = ~(np.abs(ghat) >= st.g_min)          # also catches NaN
            if not bad.any():
                continue
            c = int(np.flatnonzero(bad)[0])
            where = "" if n is None else f" (batch case {c})"
            raise VanishingEffectivenessError(
                f"controller '{self.name}', {st.label}: estimated control "
                f"effectiveness ĝ = {ghat[c]:.3g} has |ĝ| < g_min = "
                f"{st.g_min:.3g} at t = {t:.6g} s{where}; the control law "
                f"divides by ĝ, so the run is stopped (raise g_min's "
                f"margin, retune r/σ, or set the σ-centre θ0 near the "
                f"nominal value)", t=t, block=self.name,
                signal=f"ghat_{st.spec.state}", step=st.index + 1,
                value=float(ghat[c]), g_min=st.g_min)

    def _evaluate(self, t, x, u, trace=False):
        """One case (1-D x, u): :func:`ii_law` on floats, which gives the
        same numbers as that case in a batch (the law only adds,
        multiplies, divides and compares)."""
        return self._evaluate_batch(t, x, u, trace)

    @property
    def _trace_rows(self):
        return sum(3 + 2 * (st.p1 + st.p2) + st.nest for st in self.steps)

    def _steps_from_trace(self, x, u, dx, y, tr):
        """The per-step dicts of :meth:`evaluate` from the law's trace."""
        ns, nest = len(self.steps), sum(st.nest for st in self.steps)
        out, at, est = [], 3 * ns, ns
        for st in self.steps:
            i, m = st.index, st.p1 + st.p2
            Phi, beta = tr[at:at + m], tr[at + m:at + m + st.nest]
            theta = tr[at + m + st.nest:at + 2 * m + st.nest]
            at += 2 * m + st.nest
            theta_est = y[est:est + st.nest]
            est += st.nest
            out.append(dict(
                xtilde=tr[3 * i], xbar=y[ns + nest + i], xi=x[st.i_xi],
                Phi=Phi, beta=beta, theta_est=theta_est, theta=theta,
                ghat=y[2 * ns + nest + i], fhat=tr[3 * i + 1],
                coupling=tr[3 * i + 2], desired=y[i],
                command_dot=u[st.i_cmd_dot], next_command=u[st.i_next_cmd],
                xi_dot=dx[st.i_xi], theta_hat_dot=dx[st.sl_theta]))
        return out


def _layout(law):
    """(lay, p) of an :class:`IIController` for :func:`ii_law`."""
    freeze = {None: 0, "integrators": 1, "estimates": 2}[law.freeze]
    ns = len(law.steps)
    head = [ns, freeze, len(law.states), len(law.outputs)]
    steps, masks, floats = [], [], []
    mask_off = 4 + STEP_INTS * ns
    p_off = o1 = o2 = 0
    for st in law.steps:
        lw, nest = st.law, st.nest
        steps.append([st.i_xi, st.i_state, st.i_cmd, st.i_cmd_dot,
                      st.i_next_cmd, st.i_next_state, st.sl_theta.start,
                      nest, st.p1, st.p2, o1, o2, mask_off, int(st.ce),
                      lw.leak_code, int(lw.e0 is not None),
                      int(lw.proj is not None), p_off])
        masks.append(np.flatnonzero(st.mask))
        mask_off += nest
        o1 += st.p1
        o2 += st.p2
        zeros = np.zeros(nest)
        c, rho, eps = lw.proj if lw.proj is not None else (zeros, zeros, 0.0)
        frozen = zeros if law.freeze != "estimates" else np.asarray(
            law.frozen_estimates[st.index], float).reshape(nest)
        block = np.concatenate([
            [st.k, st.g_min, lw.e0 or 0.0, eps], st.r, st.sigma, st.theta_c,
            lw.M0 if lw.M0 is not None else zeros, c, rho, frozen,
            st.theta_fixed])
        floats.append(block)
        p_off += block.size
    lay = np.concatenate([np.array(head)] + [np.array(s) for s in steps]
                         + masks).astype(np.int64)
    return lay, np.concatenate(floats + [np.zeros(0)])


# -- the law, written once ----------------------------------------------------
#: Integers per step in a layout of :func:`ii_law`.
STEP_INTS = 18
#: Floats per step before the per-entry vectors: k, g_min, e0, eps.
STEP_FLOATS = 4


def _work_sizes(lay):
    """(estimated entries of all steps, largest p1 + p2 of a step) of a
    layout of :func:`ii_law`."""
    nest_total = 0
    width = 0
    for i in range(lay[0]):
        q = 4 + STEP_INTS * i
        nest_total += lay[q + 7]
        width = max(width, lay[q + 8] + lay[q + 9])
    return nest_total, width


def ii_work_rows(lay):
    """Rows of scratch :func:`ii_law` uses for a layout `lay`."""
    nest_total, width = _work_sizes(lay)
    return 4 * int(lay[0]) + 2 * nest_total + 2 * width


def ii_law(t, x, u, p, lay, phi1, phi2, drift, trace, out_dx=None,
           out_y=None, work=None):
    """The I&I (or certainty-equivalence) backstepping law of every step,
    with its modifications: the one definition, which every backend runs.

    Written elementwise over cases in the numpy subset numba compiles:
    the numpy paths call it with arrays whose last axis runs over cases
    (x (nstates, N), u (ninputs, N), φ (entries, N)); the numba backend
    compiles it and calls it with one case's 1-D arrays.

    Parameters
    ----------
    t : float
        Time [s] (unused; python-control's signature).
    x, u : ndarray
        Controller states [θ̂ of every step, then ξ of every step] and
        inputs, in the block's order.
    p : ndarray
        Float constants, per step at its offset p_off: k, g_min, e0, eps,
        then r, σ, θ0, M0, projection centre, projection radius, frozen
        estimate (nest entries each), θ_fixed (p1 + p2 entries).
    lay : ndarray of int64
        [nsteps, freeze (0 none, 1 integrators, 2 estimates), nstates,
        noutputs, then STEP_INTS per step: i_xi, i_state, i_cmd,
        i_cmd_dot, i_next_cmd, i_next_state, th_off, nest, p1, p2,
        phi1_off, phi2_off, mask_off (into lay: the indices of the
        estimated entries of θ_i), ce (1: certainty equivalence, β = 0),
        leak (LEAK_*), dead zone (0/1), projection (0/1), p_off].
    phi1, phi2, drift : ndarray
        φ_i1, φ_i2 of every step (stacked) and f0_i per step.
    trace : ndarray
        Rows for the intermediate quantities of
        :meth:`IIController.evaluate` (per step x̃, f̂, coupling; then per
        step Φ (all entries), β, θ (all entries)), or zero rows for none.
    out_dx, out_y : ndarray, optional
        Buffers for the results (new arrays when None).
    work : ndarray, optional
        Scratch rows, at least :func:`ii_work_rows` of them (a new array
        when None); with the three buffers given, nothing is allocated
        (the compiled right-hand side passes slices of its signal vector).

    Returns
    -------
    dx, y : ndarray
        State derivative and outputs [x_{i+1,cd} per step, θ̂ + β, x̄_i,
        ĝ_i].
    nbad : int or ndarray of int
        How many steps have |ĝ_i| < g_min (or NaN), per case: the caller
        stops the run with an error when it is not 0 (the law then
        divided by ĝ_i).
    """
    ns, freeze, nx, ny = lay[0], lay[1], lay[2], lay[3]
    dx = rows(x, nx, out_dx)
    y = rows(x, ny, out_y)
    # a count per case: an int, or ints shaped like a row of u (the
    # comparison is False for NaN too)
    nbad = 0 * (np.abs(u[0]) < -1.0)
    nest_total, width = _work_sizes(lay)
    w = rows(x, 4 * ns + 2 * nest_total + 2 * width, work)
    xbar = w[0:ns]
    xtilde = w[ns:2 * ns]
    ghat = w[2 * ns:3 * ns]
    fhat = w[3 * ns:4 * ns]
    o = 4 * ns
    Phi_est = w[o:o + nest_total]
    theta_est = w[o + nest_total:o + 2 * nest_total]
    o += 2 * nest_total
    Phi = w[o:o + width]            # of one step at a time
    theta = w[o + width:o + 2 * width]
    tracing = trace.shape[0] > 0
    at = 3 * ns                    # next free row of the trace
    est = 0
    for i in range(ns):
        q = 4 + STEP_INTS * i
        i_xi, i_state, i_cmd = lay[q], lay[q + 1], lay[q + 2]
        i_next_state, th_off, nest = lay[q + 5], lay[q + 6], lay[q + 7]
        p1, p2, o1, o2 = lay[q + 8], lay[q + 9], lay[q + 10], lay[q + 11]
        mask_off, ce, po = lay[q + 12], lay[q + 13], lay[q + 17]
        base = po + STEP_FLOATS
        xtilde[i] = u[i_state] - u[i_cmd]
        xbar[i] = xtilde[i] - x[i_xi]
        # Φ_i = [φ_i1; φ_i2 x_{i+1}] and θ_i (known entries at their value)
        for e in range(p1 + p2):
            Phi[e] = phi1[o1 + e] if e < p1 else phi2[o2 + e - p1] * \
                u[i_next_state]
            theta[e] = p[base + 7 * nest + e]
        for j in range(nest):
            e = lay[mask_off + j]
            beta = 0.0 * xbar[i] if ce else ii_beta(p[base + j], Phi[e],
                                                        xbar[i])
            th = x[th_off + j] + beta
            if freeze == 2:
                th = p[base + 6 * nest + j] + 0.0 * xbar[i]
            theta[e] = th
            Phi_est[est + j] = Phi[e]
            theta_est[est + j] = th
            if tracing:
                trace[at + p1 + p2 + j] = beta + 0.0 * xbar[i]
        g = 0.0 * xbar[i]
        for j in range(p2):
            g = g + theta[p1 + j] * phi2[o2 + j]
        f = drift[i] + 0.0 * xbar[i]
        for j in range(p1):
            f = f + theta[j] * phi1[o1 + j]
        ghat[i] = g
        fhat[i] = f
        nbad = nbad + (1 - (np.abs(g) >= p[po + 1]))   # NaN counts too
        if tracing:
            for e in range(p1 + p2):
                trace[at + e] = Phi[e]
                trace[at + p1 + p2 + nest + e] = theta[e]
            at += 2 * (p1 + p2) + nest
        est += nest
    est = 0
    for i in range(ns):
        q = 4 + STEP_INTS * i
        i_xi, i_cmd_dot, i_next_cmd = lay[q], lay[q + 3], lay[q + 4]
        th_off, nest, ce = lay[q + 6], lay[q + 7], lay[q + 13]
        leak, dz, proj, po = lay[q + 14], lay[q + 15], lay[q + 16], \
            lay[q + 17]
        k, e0, eps = p[po], p[po + 2], p[po + 3]
        base = po + STEP_FLOATS
        g_prev = ghat[i - 1] if i > 0 else 0.0 * xbar[i]
        xbar_prev = xbar[i - 1] if i > 0 else 0.0 * xbar[i]
        xbar_next = xbar[i + 1] if i < ns - 1 else 0.0 * xbar[i]
        xi_next = x[lay[q + STEP_INTS]] if i < ns - 1 else 0.0 * xbar[i]
        xi = x[i_xi]
        desired = (-k * xtilde[i] - fhat[i] + u[i_cmd_dot]
                   - g_prev * xbar_prev) / ghat[i]
        dx[i_xi] = -k * xi + ghat[i] * (u[i_next_cmd] - desired + xi_next)
        coupling = k * xbar[i] + g_prev * xbar_prev - ghat[i] * xbar_next
        for j in range(nest):
            r = p[base + j]
            grad = r * Phi_est[est + j] * (xbar[i] if ce else coupling)
            rate = modified_rate(
                grad, theta_est[est + j] - p[base + 2 * nest + j], xbar[i],
                r, p[base + nest + j], leak, p[base + 3 * nest + j], dz, e0,
                proj,
                x[th_off + j] - p[base + 4 * nest + j],
                p[base + 5 * nest + j], eps)
            dx[th_off + j] = rate if freeze == 0 else 0.0 * rate
        y[i] = desired
        if tracing:
            trace[3 * i] = xtilde[i]
            trace[3 * i + 1] = fhat[i]
            trace[3 * i + 2] = coupling
        est += nest
    for j in range(nest_total):
        y[ns + j] = theta_est[j]
    for i in range(ns):
        y[ns + nest_total + i] = xbar[i]
        y[2 * ns + nest_total + i] = ghat[i]
    return dx, y, nbad


def _regressor_batch(fun, sig, size, n, st, which, t):
    """Evaluate a regressor: shape (size, n) over a batch, (size,) for one
    case (n None)."""
    if fun is None:
        return np.ones((size,) if n is None else (size, n))
    val = np.asarray(fun(sig), dtype=float)
    theta = 'theta1' if which == 'phi1' else 'theta2'
    if n is None:
        if val.size != size:
            raise ValueError(
                f"{st.label}: {which} must return {size} values (one per "
                f"entry of {theta}), returned {val.size} at t = {t:.6g} s")
        return val.reshape(size)
    if val.ndim == 1 and val.size == size:     # constant over the cases
        return np.broadcast_to(val[:, None], (size, n))
    if val.ndim != 2 or val.shape[0] != size or val.shape[1] not in (1, n):
        raise ValueError(
            f"{st.label}: {which} must return an array of shape ({size}, "
            f"{n}) for a batch of {n} cases (one row per entry of {theta}), "
            f"returned shape {val.shape} at t = {t:.6g} s; is the model "
            f"really vectorized?")
    return val if val.shape[1] == n else np.broadcast_to(val, (size, n))


def ii_controller(model: StrictFeedbackModel, gains: Sequence[StepGains],
                  reference: Sequence[str] = ("x_d", "x_d_dot"),
                  name: str = "ctrl") -> ct.NonlinearIOSystem:
    """Create the I&I σ-modification backstepping controller block.

    Parameters
    ----------
    model : StrictFeedbackModel
        The plant description (regressors, known/unknown parameters).
    gains : sequence of StepGains
        One per step: k_i, r_i, σ_i, σ-centre θ0_i, θ̂_i(0), guard g_min.
    reference : (str, str), optional
        Names of the reference x_1c and its rate ẋ_1c (default
        ``('x_d', 'x_d_dot')``, the outputs of
        :func:`~iictrl.filters.reference_prefilter`).
    name : str, optional
        System name (default ``'ctrl'``).

    Returns
    -------
    NonlinearIOSystem
        The controller. Its ``updfcn.__self__`` is the :class:`IIController`
        (use :func:`controller_law` to get it).

    Notes
    -----
    ======== ==============================================================
    Inputs   step states x_i and extra measured signals (`signals` of the
             steps), the applied input, the reference pair, the filtered
             commands ``<x_i>_c``, ``<x_i>_c_dot`` (i >= 2) and
             ``<input>_c``; units those of the signals
    Outputs  desired commands ``<x_{i+1}>_cd`` and ``<input>_cd``;
             estimates ``est_<p>`` (θ̂ + β); ``xbar_<x_i>`` (x̄_i, unit of
             x_i); ``ghat_<x_i>`` (ĝ_i, unit of ẋ_i per unit of x_{i+1})
    States   ``thetahat_<p>`` (θ̂, unit of p), ``xi_<x_i>`` (ξ_i, unit x_i)
    Params   none: gains are fixed at construction
    ======== ==============================================================

    The outputs have direct feedthrough from the inputs; the blocks that
    feed the controller (plant, filters, prefilter) have none, so no
    algebraic loop forms.

    Examples
    --------
    The mass-damper-spring controller of the paper (§4.1):

    >>> import iictrl
    >>> model = iictrl.mds_strict_feedback_model()
    >>> gains = [iictrl.StepGains(k=10),
    ...          iictrl.StepGains(k=5, r=[0.1, 0.1, 0.1, 0.01],
    ...                           sigma=[2, 2, 2, 0.1],
    ...                           theta_hat0=[1, 1, 1, 2])]
    >>> ctrl = iictrl.ii_controller(model, gains)
    >>> ctrl.output_labels[:2]
    ['x2_cd', 'u_cd']
    """
    if not isinstance(model, StrictFeedbackModel):
        raise TypeError(f"model must be a StrictFeedbackModel, got "
                        f"{type(model).__name__}")
    if isinstance(gains, StepGains):
        gains = [gains]
    law = IIController(model, list(gains), reference, name)
    return Block(law.update, law.output, inputs=list(law.inputs),
                 outputs=list(law.outputs), states=list(law.states),
                 name=name, batch=(law.batch_update, law.batch_output)
                 if model.vectorized else None)


def find_law(sys):
    """The :class:`IIController` behind a block, or None for other blocks."""
    law = getattr(getattr(sys, "updfcn", None), "__self__", None)
    return law if isinstance(law, IIController) else None


def controller_law(sys: ct.NonlinearIOSystem) -> IIController:
    """The :class:`IIController` behind a block made by
    :func:`ii_controller`."""
    law = find_law(sys)
    if law is None:
        raise TypeError(f"{getattr(sys, 'name', sys)!r} was not made by "
                        f"iictrl.ii_controller")
    return law
