"""Command-filtered backstepping with the I&I σ-modified adaptive law.

A plant in parametric strict-feedback form (paper eq. (1), Assumption 2) is
described step by step with :class:`StrictFeedbackStep`::

    ẋ_i = f0_i(s) + θ_i1ᵀ φ_i1(s) + (θ_i2ᵀ φ_i2(s)) x_{i+1} + Δ_i

where s are measured signals, f0_i a known drift, x_{n+1} the plant input.
:func:`ii_controller` turns the description and per-step
:class:`~iictrl.adaptive.StepGains` into the controller of §3.1 as one
`NonlinearIOSystem`. Step i (paper-notes, "the design, read consistently";
x̄_0 = x̄_{n+1} = ξ_{n+1} = 0, ĝ_0 = 0)::

    x̃_i        = x_i − x_ic,   x̄_i = x̃_i − ξ_i
    x_{i+1,cd} = [−k_i x̃_i − f0_i − (θ̂_i1+β_i1)ᵀφ_i1 + ẋ_ic − ĝ_{i−1} x̄_{i−1}] / ĝ_i
    ξ̇_i        = −k_i ξ_i + ĝ_i (x_{i+1,c} − x_{i+1,cd} + ξ_{i+1})
    β_i        = r_i Φ_i x̄_i,  Φ_i = [φ_i1; φ_i2 x_{i+1}]
    dθ̂_i/dt    = r_i Φ_i [k_i x̄_i + ĝ_{i−1} x̄_{i−1} − ĝ_i x̄_{i+1}]
                 − r_i σ_i (θ̂_i + β_i − θ0_i)

with ĝ_i = (θ̂_i2 + β_i2)ᵀ φ_i2. Known entries of θ_i are used at their
value and get no state. The desired commands x_{i+1,cd} (and u_cd) leave
the block; constrained command filters (:func:`~iictrl.filters.
command_filter`) return x_{i+1,c}, ẋ_{i+1,c} (and u_c) to it.
"""

from dataclasses import dataclass, field
from typing import Callable, Mapping, Optional, Sequence

import numpy as np
import control as ct

from . import _validate as v
from .adaptive import ResolvedLaw, StepGains, adaptive_rate, ii_beta
from .errors import NonFiniteSignalError, VanishingEffectivenessError
from ._ordered import set_batch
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
        ``phi1(s) -> array_like`` of length ``len(theta1)``, where `s` maps
        signal names to their current values. None means a vector of ones.
    theta2 : sequence of str
        Names of the entries of θ_i2 (control-effectiveness parameters);
        at least one, since g_i ≠ 0 (Assumption 2).
    phi2 : callable, optional
        ``phi2(s) -> array_like`` of length ``len(theta2)``; None means ones.
    known : mapping, optional
        ``{name: value}`` for entries of θ_i1/θ_i2 that are known: they are
        used at that value and not adapted.
    drift : callable, optional
        ``drift(s) -> float``, the known part f0_i of ẋ_i (for example
        −g sin γ in the AHV velocity loop). None means 0.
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
        (:mod:`iictrl.compiled`); otherwise that path evaluates it case by
        case. Default: True when every callable is made by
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


def step_signal_names(model, reference=("x_d", "x_d_dot")):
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
        self._cache_key = None
        self._cache = None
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
        return self._evaluate(t, x, u)["_dx"]

    def output(self, t, x, u, params):
        """Outputs [x_{2,cd}, …, u_cd, estimates, x̄_i, ĝ_i]."""
        return self._evaluate(t, x, u)["_y"]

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
        res = self._evaluate(t, np.asarray(x, float), np.asarray(u, float))
        return res["_steps"]

    # -- batch evaluation (compiled path) ----------------------------------
    def batch_update(self, t, X, U, params=None):
        """State derivatives for a batch: X (nstates, N), U (ninputs, N)."""
        return self._evaluate_batch(t, X, U)[0]

    def batch_output(self, t, X, U, params=None):
        """Outputs for a batch: (noutputs, N)."""
        return self._evaluate_batch(t, X, U)[1]

    def _evaluate_batch(self, t, X, U):
        """The law of :meth:`_evaluate` for N cases at once (same
        formulas, elementwise over the last axis).

        Raises VanishingEffectivenessError / NonFiniteSignalError if any
        case fails; the compiled path then finds the failing cases by
        bisecting the batch.
        """
        key = (t, X.tobytes(), U.tobytes())
        cache = self.__dict__.get("_batch_cache")
        if cache is not None and cache[0] == key:
            return cache[1]
        n = X.shape[1]
        if not np.isfinite(U).all():
            j = int(np.flatnonzero(~np.isfinite(U).all(axis=1))[0])
            raise NonFiniteSignalError(
                f"controller '{self.name}': input '{self.inputs[j]}' is not "
                f"finite at t = {t:.6g} s", t=t, block=self.name,
                signal=self.inputs[j])
        sig = {name: U[j] for j, name in enumerate(self.measured)}
        per = []
        for st in self.steps:
            spec = st.spec
            xi = X[st.i_xi]
            xtilde = U[st.i_state] - U[st.i_cmd]
            xbar = xtilde - xi
            phi1 = _regressor_batch(spec.phi1, sig, st.p1, n, st, "phi1", t)
            phi2 = _regressor_batch(spec.phi2, sig, st.p2, n, st, "phi2", t)
            Phi = np.concatenate([phi1, phi2 * U[st.i_next_state]])
            Phi_est = Phi[st.mask]
            beta = ii_beta(st.r[:, None], Phi_est, xbar) if not st.ce else \
                np.zeros_like(Phi_est)
            theta_est = X[st.sl_theta] + beta
            if self.freeze == "estimates":
                theta_est = np.repeat(np.asarray(self.frozen_estimates[
                    st.index], float)[:, None], n, axis=1)
            theta = np.repeat(st.theta_fixed[:, None], n, axis=1)
            theta[st.mask] = theta_est
            ghat = _rowdot(theta[st.p1:], phi2)
            drift = 0.0 if spec.drift is None else spec.drift(sig)
            fhat = drift + _rowdot(theta[:st.p1], phi1)
            bad = ~(np.abs(ghat) >= st.g_min)
            if bad.any():
                c = int(np.flatnonzero(bad)[0])
                raise VanishingEffectivenessError(
                    f"controller '{self.name}', {st.label}: estimated "
                    f"control effectiveness ĝ = {ghat[c]:.3g} has |ĝ| < "
                    f"g_min = {st.g_min:.3g} at t = {t:.6g} s (batch case "
                    f"{c}); the control law divides by ĝ, so the run is "
                    f"stopped", t=t, block=self.name,
                    signal=f"ghat_{spec.state}", step=st.index + 1,
                    value=float(ghat[c]), g_min=st.g_min)
            per.append((st, xtilde, xbar, xi, Phi_est, theta_est, ghat, fhat,
                        U[st.i_cmd_dot], U[st.i_next_cmd]))
        m = len(per)
        dX = np.empty((len(self.states), n))
        desired_all, xbars, ghats = [], [], []
        zero = np.zeros(n)
        for i, (st, xtilde, xbar, xi, Phi_est, theta_est, ghat, fhat,
                cdot, ncmd) in enumerate(per):
            g_prev = per[i - 1][6] if i > 0 else zero
            xbar_prev = per[i - 1][2] if i > 0 else zero
            xbar_next = per[i + 1][2] if i < m - 1 else zero
            xi_next = per[i + 1][3] if i < m - 1 else zero
            desired = (-st.k * xtilde - fhat + cdot - g_prev * xbar_prev) \
                / ghat
            xi_dot = -st.k * xi + ghat * (ncmd - desired + xi_next)
            coupling = st.k * xbar + g_prev * xbar_prev - ghat * xbar_next
            th_dot = adaptive_rate(st.law, st.r[:, None], st.sigma[:, None],
                                   st.theta_c[:, None], Phi_est, coupling,
                                   xbar, theta_est, X[st.sl_theta])
            if self.freeze is not None:
                th_dot = np.zeros_like(th_dot)
            dX[st.sl_theta] = th_dot
            dX[st.i_xi] = xi_dot
            desired_all.append(desired)
            xbars.append(xbar)
            ghats.append(ghat)
        Y = np.concatenate([np.array(desired_all)]
                           + [q[5] for q in per]
                           + [np.array(xbars), np.array(ghats)])
        if not (np.isfinite(dX).all() and np.isfinite(Y).all()):
            names = list(self.states) + list(self.outputs)
            rows = np.concatenate([np.isfinite(dX).all(axis=1),
                                   np.isfinite(Y).all(axis=1)])
            bad = names[int(np.flatnonzero(~rows)[0])]
            raise NonFiniteSignalError(
                f"controller '{self.name}': '{bad}' is not finite at "
                f"t = {t:.6g} s", t=t, block=self.name, signal=bad)
        res = (dX, Y)
        self.__dict__["_batch_cache"] = (key, res)
        return res

    def _evaluate(self, t, x, u):
        key = (t, x.tobytes(), u.tobytes())
        if key == self._cache_key:
            return self._cache
        if not np.isfinite(u).all():
            bad = self.inputs[int(np.flatnonzero(~np.isfinite(u))[0])]
            raise NonFiniteSignalError(
                f"controller '{self.name}': input '{bad}' is not finite at "
                f"t = {t:.6g} s", t=t, block=self.name, signal=bad)
        sig = dict(zip(self.measured, u[:self.nmeas].tolist()))
        per = []
        for st in self.steps:
            spec = st.spec
            xi = x[st.i_xi]
            xtilde = u[st.i_state] - u[st.i_cmd]
            xbar = xtilde - xi
            phi1 = _regressor(spec.phi1, sig, st.p1, st, "phi1", t)
            phi2 = _regressor(spec.phi2, sig, st.p2, st, "phi2", t)
            Phi = np.concatenate([phi1, phi2 * u[st.i_next_state]])
            theta = st.theta_fixed.copy()
            Phi_est = Phi[st.mask]
            beta = ii_beta(st.r, Phi_est, xbar) if not st.ce else \
                np.zeros_like(Phi_est)
            theta_est = x[st.sl_theta] + beta
            if self.freeze == "estimates":
                theta_est = self.frozen_estimates[st.index]
            theta[st.mask] = theta_est
            ghat = float(theta[st.p1:] @ phi2)
            drift = 0.0 if spec.drift is None else float(spec.drift(sig))
            fhat = drift + float(theta[:st.p1] @ phi1)
            if not abs(ghat) >= st.g_min:     # also catches NaN
                raise VanishingEffectivenessError(
                    f"controller '{self.name}', {st.label}: estimated control "
                    f"effectiveness ĝ = {ghat:.3g} has |ĝ| < g_min = "
                    f"{st.g_min:.3g} at t = {t:.6g} s; the control law "
                    f"divides by ĝ, so the run is stopped (raise g_min's "
                    f"margin, retune r/σ, or set the σ-centre θ0 near the "
                    f"nominal value)", t=t, block=self.name,
                    signal=f"ghat_{spec.state}", step=st.index + 1,
                    value=ghat, g_min=st.g_min)
            per.append(dict(xtilde=xtilde, xbar=xbar, xi=xi, Phi=Phi,
                            beta=beta, theta_est=theta_est, theta=theta,
                            ghat=ghat, fhat=fhat, drift=drift,
                            command_dot=u[st.i_cmd_dot],
                            next_command=u[st.i_next_cmd]))
        n = len(per)
        dx = np.empty(len(self.states))
        for i, (st, q) in enumerate(zip(self.steps, per)):
            g_prev = per[i - 1]["ghat"] if i > 0 else 0.0
            xbar_prev = per[i - 1]["xbar"] if i > 0 else 0.0
            xbar_next = per[i + 1]["xbar"] if i < n - 1 else 0.0
            xi_next = per[i + 1]["xi"] if i < n - 1 else 0.0
            desired = (-st.k * q["xtilde"] - q["fhat"] + q["command_dot"]
                       - g_prev * xbar_prev) / q["ghat"]
            xi_dot = -st.k * q["xi"] + q["ghat"] * (
                q["next_command"] - desired + xi_next)
            coupling = st.k * q["xbar"] + g_prev * xbar_prev \
                - q["ghat"] * xbar_next
            th_dot = adaptive_rate(st.law, st.r, st.sigma, st.theta_c,
                                   q["Phi"][st.mask], coupling, q["xbar"],
                                   q["theta_est"], x[st.sl_theta])
            if self.freeze is not None:
                th_dot = np.zeros_like(th_dot)
            q.update(desired=desired, xi_dot=xi_dot, coupling=coupling,
                     theta_hat_dot=th_dot)
            dx[st.sl_theta] = th_dot
            dx[st.i_xi] = xi_dot
        y = np.concatenate(
            [[q["desired"] for q in per]]
            + [q["theta_est"] for q in per]
            + [[q["xbar"] for q in per], [q["ghat"] for q in per]])
        if not (np.isfinite(dx).all() and np.isfinite(y).all()):
            names = list(self.states) + list(self.outputs)
            vals = np.concatenate([dx, y])
            bad = names[int(np.flatnonzero(~np.isfinite(vals))[0])]
            raise NonFiniteSignalError(
                f"controller '{self.name}': '{bad}' is not finite at "
                f"t = {t:.6g} s", t=t, block=self.name, signal=bad)
        res = {"_dx": dx, "_y": y, "_steps": per}
        self._cache_key, self._cache = key, res
        return res


def _rowdot(a, b):
    """Σ_k a[k] b[k] over the rows of (k, N) arrays, accumulated row by
    row: the same order of additions for every N, so a case gives
    bit-identical results alone and in a batch (einsum and sum choose
    their summation order by shape)."""
    acc = np.zeros(a.shape[1])
    for k in range(a.shape[0]):
        acc = acc + a[k] * b[k]
    return acc


def _regressor_batch(fun, sig, size, n, st, which, t):
    """Evaluate a regressor over a batch: shape (size, n)."""
    if fun is None:
        return np.ones((size, n))
    val = np.asarray(fun(sig), dtype=float)
    if val.ndim == 1:                 # a regressor constant over the cases
        val = val[:, None]
    if val.ndim != 2 or val.shape[0] != size or val.shape[1] not in (1, n):
        raise ValueError(
            f"{st.label}: {which} must return an array of shape ({size}, "
            f"{n}) for a batch of {n} cases (one row per entry of "
            f"{'theta1' if which == 'phi1' else 'theta2'}), returned shape "
            f"{val.shape} at t = {t:.6g} s; is the model really "
            f"vectorized?")
    return val if val.shape[1] == n else np.broadcast_to(val, (size, n))


def _regressor(fun, sig, size, st, which, t):
    """Evaluate a regressor and check its length."""
    if fun is None:
        return np.ones(size)
    val = np.asarray(fun(sig), dtype=float).reshape(-1)
    if val.shape[0] != size:
        raise ValueError(
            f"{st.label}: {which} must return {size} values (one per entry "
            f"of {'theta1' if which == 'phi1' else 'theta2'}), returned "
            f"{val.shape[0]} at t = {t:.6g} s")
    return val


def ii_controller(model, gains, reference=("x_d", "x_d_dot"), name="ctrl"):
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
    sys = ct.nlsys(law.update, law.output, inputs=list(law.inputs),
                   outputs=list(law.outputs), states=list(law.states),
                   name=name)
    if model.vectorized:
        set_batch(sys, (law.batch_update, law.batch_output))
    return sys


def find_law(sys):
    """The :class:`IIController` behind a block, or None for other blocks."""
    law = getattr(getattr(sys, "updfcn", None), "__self__", None)
    return law if isinstance(law, IIController) else None


def controller_law(sys):
    """The :class:`IIController` behind a block made by :func:`ii_controller`."""
    law = find_law(sys)
    if law is None:
        raise TypeError(f"{getattr(sys, 'name', sys)!r} was not made by "
                        f"iictrl.ii_controller")
    return law
