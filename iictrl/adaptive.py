"""The I&I adaptive law with σ-modification (paper §3.1), one step at a time.

For step i with regressor Φ_i, compensated error x̄_i and gains (k_i, r_i,
σ_i, θ0_i), the paper's law (9), (16), (24), read as in paper-notes, is::

    β_i      = r_i Φ_i x̄_i
    dθ̂_i/dt = r_i Φ_i [k_i x̄_i + ĝ_{i−1} x̄_{i−1} − ĝ_i x̄_{i+1}]
               − r_i σ_i (θ̂_i + β_i − θ0_i)

and the estimate of θ_i is θ̂_i + β_i. r_i and σ_i are diagonal (stored as
vectors); σ_i = 0 gives the pure I&I law.
"""

import warnings
from dataclasses import dataclass

import numpy as np

from . import _validate as v

__all__ = ["StepGains", "TheoremAssumptionWarning", "ii_beta",
           "ii_theta_hat_rate"]


class TheoremAssumptionWarning(UserWarning):
    """A design choice violates an assumption of the paper's Theorem 1."""


def ii_beta(r, Phi, xbar):
    """Algebraic part of the I&I estimate, β_i = r_i Φ_i x̄_i.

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


def ii_theta_hat_rate(r, Phi, coupling, sigma, theta_est, theta_c):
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
    return r * Phi * coupling - r * sigma * (theta_est - theta_c)


@dataclass(frozen=True)
class StepGains:
    """Design constants of one backstepping step.

    Parameters
    ----------
    k : float
        Error-feedback gain k_i [1/s], > 0. Theorem 1 asks k_i > 1; a
        smaller value gives a :class:`TheoremAssumptionWarning`.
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
    g_min : float, optional
        Guard on the estimated control effectiveness: the run stops with
        :class:`~iictrl.errors.VanishingEffectivenessError` when
        |ĝ_i| < g_min [unit of ĝ_i], > 0 (default 1e-6).
    """

    k: float
    r: object = None
    sigma: object = 0.0
    theta_c: object = None
    theta_hat0: object = None
    g_min: float = 1e-6

    def __post_init__(self):
        k = v.real_scalar(self.k, "k", low=0, low_open=True)
        if k <= 1.0:
            warnings.warn(f"k = {k} <= 1: Theorem 1 (uniform ultimate "
                          f"boundedness) asks k_j > 1", TheoremAssumptionWarning,
                          stacklevel=3)
        v.real_scalar(self.g_min, "g_min", low=0, low_open=True)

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
