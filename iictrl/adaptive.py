"""The I&I adaptive law with σ-modification (paper §3.1), one step at a time.

For step i with regressor Φ_i, compensated error x̄_i and gains (k_i, r_i,
σ_i, θ0_i), the paper's law (9), (16), (24), read as in docs/method.md,
is::

    β_i      = r_i Φ_i x̄_i
    dθ̂_i/dt = r_i Φ_i [k_i x̄_i + ĝ_{i−1} x̄_{i−1} − ĝ_i x̄_{i+1}]
               − r_i σ_i (θ̂_i + β_i − θ0_i)

and the estimate of θ_i is θ̂_i + β_i. r_i and σ_i are diagonal (stored as
vectors); σ_i = 0 gives the pure I&I law.

Robust modifications (options of this one law, :class:`StepGains`
``modification``; d = θ̂_i + β_i − θ0_i is the estimate's distance from the
centre, e = x̄_i the step's compensated error, g = r_i Φ_i [k_i x̄_i + …]
the I&I gradient term)::

    σ-modification (paper; Ioannou & Kokotović 1983)   −r σ d
    switching σ (Ioannou & Kokotović 1983, per entry)  −r σ s(d) d,
        s(d_j) = min(max(|d_j|/M0_j − 1, 0), 1)
    e-modification (Narendra & Annaswamy 1987)         −r σ |e| d
    dead zone (Peterson & Narendra 1982, continuous)
                                    g · min(max(|e|/e0 − 1, 0), 1)
    smooth projection (Pomet & Praly 1992; Lavretsky & Wise 2013), on θ̂
        per entry, c = (lo + hi)/2, ρ = (hi − lo)/2,
        f = ((1 + ε)(θ̂_j − c)² − ρ²)/(ε ρ²):
        rate_j ← rate_j (1 − f) if f > 0 and rate_j (θ̂_j − c) > 0

The baseline certainty-equivalence law (``estimator='lyapunov'``) has
β = 0 and g = r_i Φ_i x̄_i, with the same modifications.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from . import _validate as v

__all__ = ["StepGains", "TheoremAssumptionWarning", "ii_beta",
           "ii_theta_hat_rate", "SwitchingSigma", "EModification",
           "DeadZone", "Projection", "adaptive_rate", "ESTIMATORS"]

#: The estimators: the paper's I&I law and the certainty-equivalence
#: (Lyapunov) baseline.
ESTIMATORS = ("ii", "lyapunov")


class TheoremAssumptionWarning(UserWarning):
    """A design choice leaves the paper's Theorem 1: σ = 0 on an estimated
    parameter of the I&I law (no ultimate bound; see
    :class:`StepGains`, Notes)."""


def ii_beta(r: ArrayLike, Phi: ArrayLike, xbar: ArrayLike) -> np.ndarray:
    """Algebraic part of the I&I estimate, β_i = r_i Φ_i x̄_i.

    Elementwise: scalars or arrays (entries, or entries × cases).

    Parameters
    ----------
    r : ndarray
        Diagonal of the adaptation gain r_i [unit of θ per unit of Φ·x̄].
    Phi : ndarray
        Regressor Φ_i (entries of the estimated parameters only).
    xbar : float
        Compensated tracking error x̄_i [unit of x_i].

    Returns
    -------
    ndarray
        β_i, same shape as `Phi`.
    """
    return r * Phi * xbar


def ii_theta_hat_rate(r: ArrayLike, Phi: ArrayLike, coupling: ArrayLike,
                      sigma: ArrayLike, theta_est: ArrayLike,
                      theta_c: ArrayLike) -> np.ndarray:
    """Integrator rate dθ̂_i/dt of the σ-modified I&I law.

    Parameters
    ----------
    r : ndarray
        Diagonal of r_i.
    Phi : ndarray
        Regressor Φ_i of the estimated parameters.
    coupling : float
        k_i x̄_i + ĝ_{i−1} x̄_{i−1} − ĝ_i x̄_{i+1} [unit of ẋ_i].
    sigma : ndarray
        Diagonal of σ_i [1/s per unit r], >= 0.
    theta_est : ndarray
        Current estimate θ̂_i + β_i.
    theta_c : ndarray
        σ-centre θ0_i (the paper uses 0).

    Returns
    -------
    ndarray
        dθ̂_i/dt [unit of θ per second].
    """
    return modified_rate(r * Phi * coupling, theta_est - theta_c, 0.0, r,
                         sigma, LEAK_SIGMA, 1.0, 0, 0.0, 0, 0.0, 1.0, 1.0)


# -- the modifications, entry by entry ---------------------------------------
# These few functions are the one definition of the law's modifications:
# adaptive_rate below and the controller's law
# (iictrl.backstepping.ii_law, on every backend) call them. They are
# elementwise (floats, or arrays over entries and cases) and written in
# the numpy subset numba compiles.

#: Leakage kinds of :func:`modified_rate`.
LEAK_SIGMA, LEAK_SWITCHING, LEAK_E = 0, 1, 2


def dead_zone_factor(xbar, e0):
    """min(max(``|x̄|``/e0 − 1, 0), 1): 0 inside the dead zone ``|x̄|`` <= e0, 1
    from 2 e0 on [dimensionless]."""
    return np.minimum(np.maximum(np.abs(xbar) / e0 - 1.0, 0.0), 1.0)


def leakage(kind, r, sigma, d, M0, xbar):
    """The leakage term subtracted from the gradient [unit of θ/s]:
    r σ d (σ-modification), r σ s(d) d with s(d) = min(max(``|d|``/M0 − 1,
    0), 1) (switching σ), or r σ ``|x̄|`` d (e-modification); d = θ̂ + β − θ0."""
    if kind == LEAK_SIGMA:
        return r * sigma * d
    if kind == LEAK_SWITCHING:
        return r * sigma * np.minimum(np.maximum(np.abs(d) / M0 - 1.0, 0.0),
                                      1.0) * d
    return r * sigma * np.abs(xbar) * d


def projected(rate, off, rho, eps):
    """Smooth projection of a rate [unit of θ/s]: rate (1 − f) where f =
    ((1 + ε) off² − ρ²)/(ε ρ²) > 0 and the rate points outward (rate·off
    > 0), the rate unchanged elsewhere; off = θ̂ − c."""
    f = ((1.0 + eps) * off * off - rho * rho) / (eps * rho * rho)
    # rate (1 − f) where selected, rate (1 − 0) = rate elsewhere (a
    # product, not np.where, which numba types as an array for floats)
    return rate * (1.0 - ((f > 0.0) & (rate * off > 0.0)) * f)


def modified_rate(grad, d, xbar, r, sigma, leak, M0, dz, e0, proj, off,
                  rho, eps):
    """dθ̂/dt of one entry with the step's modifications [unit of θ/s].

    Parameters
    ----------
    grad : float or ndarray
        The gradient term r Φ·(coupling) (I&I) or r Φ x̄ (certainty
        equivalence).
    d : float or ndarray
        θ̂ + β − θ0, the estimate's distance from the σ-centre.
    xbar : float or ndarray
        x̄_i.
    r, sigma, M0 : float
        Gain, leakage rate and switching radius of the entry.
    leak : int
        LEAK_SIGMA, LEAK_SWITCHING or LEAK_E.
    dz : int
        1 for the dead zone of threshold `e0` (> 0) on the gradient term,
        0 for none. A flag, as `proj` is, so that whether the dead zone
        applies is structure, not a branch on a value: the law then traces
        into straight-line code (:mod:`iictrl.backends.trace`).
    e0 : float
        Dead-zone threshold (read only with `dz`).
    proj : int
        1 for the smooth projection with centre offset `off` = θ̂ − c,
        radius `rho` and boundary layer `eps`, 0 for none.
    """
    if dz:
        grad = grad * dead_zone_factor(xbar, e0)
    rate = grad - leakage(leak, r, sigma, d, M0, xbar)
    if proj:
        rate = projected(rate, off, rho, eps)
    return rate


@dataclass(frozen=True)
class SwitchingSigma:
    """Switching σ: leakage only when an estimate leaves a ball.

    −r σ s(d) d with s(d_j) = min(max(``|d_j|``/M0_j − 1, 0), 1): no leakage
    while ``|θ̂_j + β_j − θ0_j|`` <= M0_j, the full σ beyond 2 M0_j, continuous
    in between (Ioannou & Kokotović 1983; per entry here, because the
    parameters of one step have very different scales). σ is
    StepGains.sigma.

    Parameters
    ----------
    M0 : float or array_like
        Radius per estimated entry [unit of the parameter], > 0.
    """

    M0: object


@dataclass(frozen=True)
class EModification:
    """e-modification: leakage scaled by the tracking error, −r σ ``|x̄_i|`` d
    (Narendra & Annaswamy 1987). σ is StepGains.sigma [1/s per unit r per
    unit of x̄_i]."""


@dataclass(frozen=True)
class DeadZone:
    """Continuous dead zone on the gradient term: g · min(max(``|x̄_i|``/e0 −
    1, 0), 1), so no adaptation while ``|x̄_i|`` <= e0 and the full rate from
    2 e0 on (after Peterson & Narendra 1982).

    Parameters
    ----------
    e0 : float
        Threshold of the compensated error [unit of x_i], > 0.
    """

    e0: float


@dataclass(frozen=True)
class Projection:
    """Smooth parameter projection of the integrator θ̂ onto [lower, upper].

    Per entry, with c = (lower + upper)/2, ρ = (upper − lower)/2 and
    f = ((1 + ε)(θ̂_j − c)² − ρ²)/(ε ρ²) (0 at ``|θ̂_j − c|`` = ρ/√(1+ε), 1 at
    the bound): rate_j ← rate_j (1 − f) when f > 0 and the rate points
    outward (Pomet & Praly 1992; Lavretsky & Wise 2013). θ̂_j then stays
    in [lower, upper] if it starts there. Bounds that exclude 0 with the
    right sign keep the control-effectiveness entries θ_i2 — and so ĝ_i
    when φ_i2 is sign-definite — away from zero; note that the estimate
    θ̂ + β can leave the box by ``|β|`` = ``|rΦx̄|``.

    Parameters
    ----------
    lower, upper : float or array_like
        Bounds per estimated entry [unit of the parameter], lower < upper.
    eps : float, optional
        Width of the boundary layer (fraction), > 0 (default 0.1).
    """

    lower: object
    upper: object
    eps: float = 0.1


def _mods(modification):
    mods = modification if isinstance(modification, (tuple, list)) else (
        () if modification is None else (modification,))
    kinds = {}
    for m in mods:
        if not isinstance(m, (SwitchingSigma, EModification, DeadZone,
                              Projection)):
            raise TypeError(f"modification: each must be a SwitchingSigma, "
                            f"EModification, DeadZone or Projection, got "
                            f"{type(m).__name__}")
        kind = "leak" if isinstance(m, (SwitchingSigma, EModification)) \
            else type(m).__name__
        if kind in kinds:
            raise ValueError(f"modification: at most one of each kind "
                             f"(one leakage: SwitchingSigma or EModification;"
                             f" one DeadZone; one Projection), got "
                             f"{[type(x).__name__ for x in mods]}")
        kinds[kind] = m
    return kinds


class ResolvedLaw:
    """The resolved modifications of one step (internal; see
    :func:`adaptive_rate`)."""

    def __init__(self, modification, estimator, names, label):
        if estimator not in ESTIMATORS:
            raise ValueError(f"{label}: estimator must be one of "
                             f"{ESTIMATORS}, got {estimator!r}")
        self.estimator = estimator
        kinds = _mods(modification)
        n = len(names)
        leak = kinds.get("leak")
        self.leak = "sigma"
        self.M0 = None
        if isinstance(leak, SwitchingSigma):
            self.leak = "switching"
            self.M0 = v.positive(leak.M0, f"{label}: SwitchingSigma.M0") * \
                np.ones(n)
        elif isinstance(leak, EModification):
            self.leak = "e"
        dz = kinds.get("DeadZone")
        self.e0 = None if dz is None else float(
            v.positive(dz.e0, f"{label}: DeadZone.e0"))
        pr = kinds.get("Projection")
        self.proj = None
        if pr is not None:
            lo = v.as_real_array(pr.lower, f"{label}: Projection.lower") * \
                np.ones(n)
            hi = v.as_real_array(pr.upper, f"{label}: Projection.upper") * \
                np.ones(n)
            if lo.shape != (n,) or hi.shape != (n,):
                raise ValueError(f"{label}: Projection bounds must have "
                                 f"{n} entries (one per estimated "
                                 f"parameter)")
            if not np.all(lo < hi):
                raise ValueError(f"{label}: Projection needs lower < upper "
                                 f"for every entry, got {lo} and {hi}")
            eps = float(v.positive(pr.eps, f"{label}: Projection.eps"))
            self.proj = ((lo + hi) / 2, (hi - lo) / 2, eps)
        self.leak_code = {"sigma": LEAK_SIGMA, "switching": LEAK_SWITCHING,
                          "e": LEAK_E}[self.leak]
        self.default = (self.leak == "sigma" and self.e0 is None
                        and self.proj is None and estimator == "ii")


def adaptive_rate(law, r, sigma, theta_c, Phi, coupling, xbar, theta_est,
                  theta_hat):
    """dθ̂_i/dt with the step's modifications (module docstring).

    Shapes: vectors (k,) and scalars for one case, or (k, N) and (N,) for
    a batch (per-entry constants are then passed as (k, 1) columns).

    Parameters
    ----------
    law : ResolvedLaw
    r, sigma, theta_c : ndarray
        Diagonal of r_i, σ_i, the σ-centre θ0_i.
    Phi : ndarray
        Regressor of the estimated entries.
    coupling : float or ndarray
        k_i x̄_i + ĝ_{i−1} x̄_{i−1} − ĝ_i x̄_{i+1} (I&I) [unit of ẋ_i].
    xbar : float or ndarray
        x̄_i [unit of x_i].
    theta_est, theta_hat : ndarray
        θ̂_i + β_i and θ̂_i.
    """
    grad = r * Phi * (coupling if law.estimator == "ii" else xbar)
    batch = np.ndim(theta_hat) == 2        # per-entry constants as columns
    M0 = 1.0 if law.M0 is None else (law.M0[:, None] if batch else law.M0)
    c, rho, eps = (0.0, 1.0, 1.0) if law.proj is None else law.proj
    if law.proj is not None and batch:
        c, rho = c[:, None], rho[:, None]
    return modified_rate(grad, theta_est - theta_c, xbar, r, sigma,
                         law.leak_code, M0, int(law.e0 is not None),
                         law.e0 or 0.0, int(law.proj is not None),
                         theta_hat - c, rho, eps)


@dataclass(frozen=True)
class StepGains:
    """Design constants of one backstepping step.

    Parameters
    ----------
    k : float
        Error-feedback gain k_i [1/s], > 0. Any k_i > 0 keeps Theorem 1
        (Notes); the paper's k_i > 1 comes from its unweighted bounds.
    r : float, array_like or None
        Adaptation gain r_i: a scalar (times I), the vector of its diagonal,
        or a diagonal matrix, over the step's estimated parameters in model
        order (θ_i1 entries, then θ_i2 entries, known ones skipped). Must be
        positive definite. May be None when the step estimates nothing.
    sigma : float or array_like, optional
        σ_i per estimated parameter, >= 0 (default 0: pure I&I law).
    theta_c : mapping, array_like or None, optional
        σ-centre θ0_i, by parameter name or in estimated-parameter order
        (default 0, as in the paper).
    theta_hat0 : mapping, array_like or None, optional
        Initial estimates θ̂_i(0), by name or in order (default 0).
    modification : object or tuple, optional
        Robust modifications (module docstring): one leakage
        (:class:`SwitchingSigma` or :class:`EModification`; default the
        paper's σ-modification, with `sigma`), and optionally a
        :class:`DeadZone` and a :class:`Projection`.
    estimator : {'ii', 'lyapunov'}, optional
        The paper's I&I law (default) or the certainty-equivalence
        baseline: β = 0 and dθ̂/dt = r Φ x̄_i (plus the modifications).
    g_min : float, optional
        Guard on the estimated control effectiveness: the run stops with
        :class:`~iictrl.errors.VanishingEffectivenessError` when
        ``|ĝ_i|`` < g_min [unit of ĝ_i], > 0 (default 1e-6).

    Notes
    -----
    What Theorem 1 (uniform ultimate boundedness) requires, re-derived.
    Along the error dynamics (26), with z_j = θ̃_jᵀΦ_j and ``|Δ_j|`` <= η_j,
    the derivative of W = ½Σ x̄_j² + ½Σ k_j⁻¹ θ̃_jᵀ r_j⁻¹ θ̃_j is at most
    Σ [−k_j x̄_j² − z_j x̄_j − k_j⁻¹ z_j² + x̄_jΔ_j + k_j⁻¹ z_jΔ_j]
    − Σ k_j⁻¹ σ_j θ̃_jᵀ(θ̂_j + β_j − θ0_j) (the couplings ĝ x̄_i x̄_{i+1}
    cancel). The paper bounds x̄_jΔ_j <= ½x̄_j² + ½η_j², which costs ½x̄_j²
    against k_j x̄_j² and so asks k_j > 1; that number compares a gain in
    1/s with 1, so it changes with the time unit. The weighted bounds
    −z x̄ <= (k/2)x̄² + z²/(2k), x̄Δ <= (k/4)x̄² + η²/k and
    k⁻¹zΔ <= z²/(4k) + η²/k leave

        Ẇ <= −Σ (k_j/4) x̄_j² − ½Σ k_j⁻¹ σ_j ‖θ̃_j‖² + M,
        M = ½Σ k_j⁻¹ σ_j ‖θ_j − θ0_j‖² + 2Σ k_j⁻¹ η_j²,

    so Ẇ <= −αW + M with α = min_j(k_j/2, min_l σ_jl r_jl) for every
    k_j > 0: the ultimate bound W0 = M/α needs σ > 0 on every estimated
    parameter (a zero σ, the pure I&I law, gives α = 0 and a
    :class:`TheoremAssumptionWarning`), and it grows as k_j → 0.

    The theorem does not cover: the term r_iΦ̇_i x̄_i of dβ_i/dt, which
    the error dynamics (10), (17), (25) leave out (along simulated runs
    the inequality fails briefly, under 1 % of the time in the tests); the
    division by ĝ_i, which it assumes never vanishes (the run stops at
    ``|ĝ_i|`` < g_min); and the filters' limits (it bounds the compensated
    errors x̄_i, not x̃_i, while a limit is active).
    """

    k: float
    r: object = None
    sigma: object = 0.0
    theta_c: object = None
    theta_hat0: object = None
    g_min: float = 1e-6
    modification: object = None
    estimator: str = "ii"

    def __post_init__(self):
        v.real_scalar(self.k, "k", low=0, low_open=True)
        if self.r is not None and self.estimator == "ii" and not isinstance(
                self.sigma, (str, bytes)):
            try:
                zero = bool(np.any(np.asarray(self.sigma, float) == 0))
            except (TypeError, ValueError):
                zero = False                # resolve() names the error
            if zero:
                warnings.warn(
                    "sigma = 0 on an estimated parameter: outside Theorem 1, "
                    "whose ultimate bound needs sigma_l > 0 on every "
                    "estimated parameter (alpha = min(k_j/2, sigma_l r_l); "
                    "any k_j > 0 is enough). The theorem does not cover the "
                    "r Phi_dot xbar term the error dynamics drop, nor "
                    "ghat_i -> 0 (the run stops at |ghat_i| < g_min)",
                    TheoremAssumptionWarning, stacklevel=3)
        v.real_scalar(self.g_min, "g_min", low=0, low_open=True)
        _mods(self.modification)           # type and combination checks
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got "
                             f"{self.estimator!r}")

    def resolve(self, names, step_label):
        """Return validated arrays ``(r, sigma, theta_c, theta_hat0)``.

        Parameters
        ----------
        names : sequence of str
            Names of the step's estimated parameters, in order.
        step_label : str
            Used in error messages (for example ``'step 2 (x2)'``).
        """
        n = len(names)
        if n == 0:
            empty = np.zeros(0)
            return empty, empty, empty, empty
        if self.r is None:
            raise ValueError(f"{step_label}: r must be given (positive "
                             f"definite diagonal, {n} entries) because the "
                             f"step estimates {list(names)}")
        r = v.positive_diagonal(self.r, f"{step_label}: r", n)
        sigma = v.nonnegative(self.sigma, f"{step_label}: sigma", shape=(n,))
        theta_c = _by_name(self.theta_c, names, f"{step_label}: theta_c")
        theta_hat0 = _by_name(self.theta_hat0, names,
                              f"{step_label}: theta_hat0")
        return r, sigma, theta_c, theta_hat0


def _by_name(value, names, label):
    """Vector over `names` from None (zeros), a mapping, or an array."""
    n = len(names)
    if value is None:
        return np.zeros(n)
    if isinstance(value, dict):
        unknown = set(value) - set(names)
        if unknown:
            raise ValueError(f"{label}: unknown parameter name(s) "
                             f"{sorted(unknown)}; allowed {list(names)}")
        return np.array([v.real_scalar(value.get(p, 0.0), f"{label}[{p}]")
                         for p in names])
    return v.as_real_array(value, label, shape=(n,))
