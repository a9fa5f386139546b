"""The adaptive laws of the registry, on any strict-feedback design.

Every law is the same controller with another option of the one adaptive
law (:class:`~iictrl.adaptive.StepGains` ``modification`` and
``estimator``): :func:`law_gains` turns a design's gains (the paper's
σ-law) into those of another law, step by step, and
:func:`compare_laws` runs the same campaign (same draws, inputs, horizon
and metrics) for each law of a design of your own.

======================  ====================================================
``ii-sigma``            the paper: I&I with σ-modification (the gains as
                        given)
``ii-pure``             I&I, σ = 0
``ii-switching``        I&I, switching σ: no leakage while every estimate
                        is within M0_j = `ball` · ``|θ0_j|`` of its centre
``ii-emod``             I&I, e-modification with σ_e = σ / e_ref (its
                        leakage equals the σ-law's at ``|x̄_i|`` = e_ref)
``ii-deadzone``         I&I with σ and a dead zone e0 = `dead_zone` · e_ref
``ii-projection``       I&I with σ and projection of θ̂_j onto
                        θ0_j ± `box` · ``|θ0_j|``
``lyap-sigma``          certainty-equivalence (Lyapunov) law with σ
``lyap-pure``           certainty-equivalence law, σ = 0
======================  ====================================================

e_ref is, per step, the size of the compensated error x̄_i that the
design treats as small [unit of x_i] (`e_ref`); θ0_j is the σ-centre
``theta_c``. The paper's studies use their own values of these
(:mod:`iictrl.studies.laws`): the mass-damper-spring study, for one, a
projection box of its own instead of θ0 ± 60 %.
"""

import dataclasses
import math
import os
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from .adaptive import (DeadZone, EModification, Projection, StepGains,
                       SwitchingSigma, TheoremAssumptionWarning)

__all__ = ["LAWS", "law_gains", "compare_laws"]

#: The names of the laws (module table).
LAWS = ("ii-sigma", "ii-pure", "ii-switching", "ii-emod", "ii-deadzone",
        "ii-projection", "lyap-sigma", "lyap-pure")


def _per_step(value, n, name):
    vals = np.broadcast_to(np.asarray(value, float), (n,)) \
        if np.ndim(value) == 0 else np.asarray(value, float)
    if vals.shape != (n,) or not (np.isfinite(vals).all()
                                  and (vals > 0).all()):
        raise ValueError(f"{name} must be one finite value > 0 or one per "
                         f"step ({n}), got {value!r}")
    return vals


def law_gains(name: str, model, gains: Sequence[StepGains], *,
              e_ref: float | Sequence[float] = 1.0, ball: float = 0.4,
              dead_zone: float = 0.1,
              box: float = 0.6) -> list[StepGains]:
    """The gains of law `name` for a design given with the σ-law's gains.

    Parameters
    ----------
    name : str
        A law of :data:`LAWS`.
    model : StrictFeedbackModel
        The design's model (it names each step's estimated parameters).
    gains : sequence of StepGains
        The design, one per step: k, r, σ, θ0 (``theta_c``), θ̂(0).
    e_ref : float or sequence of float, optional
        Per step (or one for all), the compensated error the design
        treats as small [unit of x_i], > 0 (default 1): e-modification's
        σ_e = σ / e_ref and the dead zone e0 = `dead_zone` · e_ref.
    ball : float, optional
        Switching σ's radius M0_j = ball · ``|θ0_j|`` [-], > 0 (default
        0.4: no leakage within ±40 % of the centre).
    dead_zone : float, optional
        The dead zone's e0 in units of e_ref [-], > 0 (default 0.1).
    box : float, optional
        Projection onto θ0_j ± box · ``|θ0_j|`` [-], 0 < box < 1 (default
        0.6; below 1 every entry keeps the sign of its centre, so does an
        effectiveness estimate ĝ_i with a sign-definite φ_i2).

    Returns
    -------
    list of StepGains
        The same k, r, θ0 and θ̂(0); σ, ``modification`` and ``estimator``
        as the law has them. Steps that estimate nothing are unchanged.

    Raises
    ------
    ValueError
        An unknown law or a bad option; switching σ or projection where a
        centre θ0_j is 0 (their size is relative to ``|θ0_j|``: give that
        entry a centre, or use another law).
    """
    if name not in LAWS:
        raise ValueError(f"law must be one of {LAWS}, got {name!r}")
    steps = list(model.steps)
    gains = list(gains)
    if len(gains) != len(steps):
        raise ValueError(f"gains must have one StepGains per step "
                         f"({len(steps)}), got {len(gains)}")
    e_ref = _per_step(e_ref, len(steps), "e_ref")
    for opt, val, hi in (("ball", ball, math.inf),
                         ("dead_zone", dead_zone, math.inf),
                         ("box", box, 1.0)):
        if not (isinstance(val, (int, float)) and 0 < val < hi):
            raise ValueError(f"{opt} must be a number in (0, {hi:g}), got "
                             f"{val!r}")
    out = []
    for i, (step, g) in enumerate(zip(steps, gains)):
        names = step.estimated
        if not names or name == "ii-sigma":
            out.append(g)
            continue
        label = f"step {i + 1} ({step.state})"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", TheoremAssumptionWarning)
            r, sigma, theta_c, _ = g.resolve(names, label)
        size = np.abs(theta_c)
        if name in ("ii-switching", "ii-projection") and (size == 0).any():
            zero = [n for n, s in zip(names, size) if s == 0]
            raise ValueError(f"{name}: {label} has theta_c = 0 for {zero}; "
                             f"its size is relative to |theta_c|")
        change = {}
        if name.endswith("-pure"):
            change["sigma"] = np.zeros(len(names))
        if name.startswith("lyap"):
            change["estimator"] = "lyapunov"
        if name == "ii-switching":
            change["modification"] = SwitchingSigma(ball * size)
        elif name == "ii-emod":
            change["modification"] = EModification()
            change["sigma"] = sigma / e_ref[i]
        elif name == "ii-deadzone":
            change["modification"] = DeadZone(float(dead_zone * e_ref[i]))
        elif name == "ii-projection":
            change["modification"] = Projection(theta_c - box * size,
                                                theta_c + box * size)
        with warnings.catch_warnings():
            # the pure laws are outside Theorem 1 by design: said once,
            # by compare_laws, not per step
            warnings.simplefilter("ignore", TheoremAssumptionWarning)
            out.append(dataclasses.replace(g, **change))
    return out


class _LawLoop:
    """The builder of one law's loop (picklable: the campaign's workers
    build it)."""

    def __init__(self, build, gains):
        self.build, self.gains = build, gains

    def __call__(self):
        return self.build(self.gains)


def compare_laws(build: Callable, model, gains: Sequence[StepGains],
                 laws: Sequence[str] = LAWS, *, uncertainty=None,
                 inputs: Mapping | None = None, horizon: float = 10.0,
                 dt: float = 1e-3, metrics=(), n: int = 1, seed: int = 0,
                 store_dir: str | os.PathLike | None = None,
                 workers: int | None = None, backend: str = "auto",
                 progress: bool | None = False,
                 **law_options) -> dict:
    """Run the same campaign for each law on a design of your own.

    Parameters
    ----------
    build : callable
        ``build(gains) -> loop``: your loop
        (:func:`~iictrl.wiring.closed_loop`) with these gains, one
        StepGains per step of `model`. A module-level function (the
        workers build the loop by pickle).
    model : StrictFeedbackModel
        The design's model.
    gains : sequence of StepGains
        The design (the σ-law's gains, ``ii-sigma``).
    laws : sequence of str, optional
        From :data:`LAWS` (default all).
    uncertainty, inputs, horizon, dt, metrics
        The campaign, as :class:`~iictrl.montecarlo.Campaign` takes them
        (`horizon` and `dt` in s); the same for every law.
    n : int, optional
        Cases per law (default 1: one run, the nominal plant unless
        `uncertainty` draws it).
    seed : int, optional
        Campaign seed: every law sees the same draws and noise.
    store_dir : path, optional
        Where the stores go, one ``<law>.sqlite`` per law (default a new
        temporary folder, removed at the end).
    workers, backend, progress
        As :func:`~iictrl.montecarlo.run_campaign`.
    **law_options
        `e_ref`, `ball`, `dead_zone`, `box` of :func:`law_gains`.

    Returns
    -------
    dict
        ``{law: summary}``, each :func:`~iictrl.montecarlo.summarize` of
        its store (status counts, tracking shares, percentiles, worst
        cases), in the order of `laws`.
    """
    from .montecarlo import Campaign, run_campaign
    laws = list(laws)
    unknown = [law for law in laws if law not in LAWS]
    if unknown or not laws:
        raise ValueError(f"laws must be names of {LAWS}, got {laws!r}")
    if len(set(laws)) != len(laws):
        raise ValueError(f"laws: a law given twice in {laws}")
    law_sets = {law: law_gains(law, model, gains, **law_options)
                for law in laws}
    if any(law.endswith("-pure") for law in laws):
        warnings.warn("the pure laws (sigma = 0) are outside Theorem 1: "
                      "their runs are compared, not covered by its bound",
                      TheoremAssumptionWarning, stacklevel=2)
    own = store_dir is None
    folder = tempfile.mkdtemp(prefix="iictrl-laws-") if own \
        else os.fspath(store_dir)
    out = {}
    try:
        for law in laws:
            camp = Campaign(_LawLoop(build, law_sets[law]), uncertainty,
                            inputs=inputs, horizon=horizon, dt=dt,
                            metrics=metrics, name=law)
            out[law] = run_campaign(os.path.join(folder, f"{law}.sqlite"),
                                    camp, n, seed=seed, workers=workers,
                                    progress=progress, backend=backend)
    finally:
        if own:
            import shutil
            shutil.rmtree(folder, ignore_errors=True)
    return out
