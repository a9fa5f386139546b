"""Worst-case search over a campaign's parameter box.

A random campaign estimates how often a design holds; it can miss the
adverse corners of the box. :func:`worst_case` searches the box of a
:class:`~iictrl.montecarlo.Campaign` (every uncertain parameter a
:class:`~iictrl.uncertainty.Uniform` range) for the case that minimizes
an objective, a robustness margin (:class:`Margin`: a bound minus a
metric, negative when the bound is violated, `lost` when the loop is
lost):

1. the vertices of the box (every one when there are at most
   `vertices`, else that many, drawn from the seed) and the
   single-parameter extremes (each parameter at either bound, the others
   at the centre; those that are vertices are not run twice);
2. scipy's differential evolution (``vectorized=True``, deferred
   updating) on the rest of the budget: each generation is one batch of
   the campaign machinery (a lockstep batch on the numba backend).

Falsification tools for cyber-physical systems (S-TaLiRo, Ψ-TaLiRo)
simulate one candidate at a time; here a generation is one batch. Every
evaluation is a row of an SQLite store like a campaign's
(:class:`~iictrl.store.CampaignStore`): the search is deterministic for
its seed, so ``resume=True`` replays it, taking the stored evaluations
instead of simulating them again, and goes on where it stopped.
"""

import copy
import math
import os

import numpy as np

__all__ = ["Margin", "worst_case"]


class Margin:
    """A robustness margin from campaign metrics; negative when a bound is
    violated.

    ``Margin(name, bound)``: ``bound − metrics[name]`` [the metric's
    unit]. ``Margin({name: bound, ...})``: the smallest relative margin
    ``(bound − metrics[name]) / bound`` [-] over the pairs (every bound
    > 0), so that bounds in different units weigh alike.

    Parameters
    ----------
    name : str or mapping
        A metric of the campaign (for example ``'q_err_max_last'`` of
        ``Tracking('q', 'x_d')``), or ``{metric: bound}``.
    bound : float, optional
        Its bound, finite (with a name).
    """

    def __init__(self, name, bound=None):
        if isinstance(name, dict):
            if bound is not None or not name:
                raise ValueError("give Margin({metric: bound, ...}) or "
                                 "Margin(metric, bound)")
            pairs = {str(k): float(v) for k, v in name.items()}
            bad = {k: v for k, v in pairs.items()
                   if not (math.isfinite(v) and v > 0)}
            if bad:
                raise ValueError(f"bounds must be finite and > 0 for a "
                                 f"relative margin, got {bad}")
            self.pairs, self.relative = pairs, True
            return
        if not isinstance(name, str) or not name:
            raise TypeError(f"name must be a metric name, got {name!r}")
        bound = float(bound) if bound is not None else math.nan
        if not math.isfinite(bound):
            raise ValueError(f"bound must be finite, got {bound!r}")
        self.pairs, self.relative = {name: bound}, False

    def __call__(self, metrics):
        if not self.relative:
            (name, bound), = self.pairs.items()
            return bound - float(metrics[name])
        return min((b - float(metrics[n])) / b for n, b in self.pairs.items())

    def __repr__(self):
        if not self.relative:
            (name, bound), = self.pairs.items()
            return f"Margin({name!r}, {bound!r})"
        return f"Margin({self.pairs!r})"


def _first_points(lo, hi, vertices, rng):
    """The vertices (all, or `vertices` of them drawn) and the
    single-parameter extremes, in a fixed order."""
    d = len(lo)
    mid = (lo + hi) / 2
    if 2 ** d <= vertices:
        corners = [[(hi if (k >> j) & 1 else lo)[j] for j in range(d)]
                   for k in range(2 ** d)]
    else:
        bits = rng.integers(0, 2, size=(vertices, d))
        corners = [np.where(b == 1, hi, lo).tolist() for b in bits]
    extremes = []
    for j in range(d):
        for end in (lo, hi):
            p = mid.copy()
            p[j] = end[j]
            extremes.append(p.tolist())
    corners = [list(map(float, c)) for c in corners]
    # (in one dimension the extremes are the vertices)
    return corners, [e for e in extremes if e not in corners]


class _Evaluator:
    """Runs points as campaign cases into the store (or takes them from
    it on a resume) and gives their objective values."""

    def __init__(self, st, campaign, names, objective, lost, infeasible,
                 seed, backend, threads, budget, report):
        self.st, self.campaign, self.names = st, campaign, names
        self.objective, self.lost, self.infeasible = (objective, lost,
                                                      infeasible)
        self.seed, self.backend, self.threads = seed, backend, threads
        self.budget, self.report = budget, report
        self.stored = {r["case"]: r for r in st.rows()}
        self.rows, self.values = [], []         # in evaluation order

    def value(self, row):
        if row["status"] == "ok":
            v = float(self.objective(row["metrics"]))
            return v if math.isfinite(v) else self.lost
        if row["status"] == "infeasible":
            return self.infeasible
        return self.lost                     # diverged (or failed)

    def __call__(self, points):
        points = [list(map(float, p)) for p in points]
        first = len(self.rows)
        cases = list(range(first, first + len(points)))
        if cases and cases[-1] >= self.budget:
            raise RuntimeError("the search asked for more evaluations than "
                               "its budget")
        draws = {c: dict(zip(self.names, p)) for c, p in zip(cases, points)}
        todo = []
        for c in cases:
            old = self.stored.get(c)
            if old is None or old["status"] == "failed":
                todo.append(c)
            elif old["draw"] != draws[c]:
                from .store import StoreError
                raise StoreError(f"the store's case {c} was the draw "
                                 f"{old['draw']}, the search now asks for "
                                 f"{draws[c]}: it is another search")
        if todo:
            runner = copy.copy(self.campaign)
            runner.draw = lambda seed, case: draws[case]
            new = runner.run_cases(self.seed, todo, self.backend,
                                   self.threads)
            self.st.write(new)
            self.stored.update({r["case"]: r for r in new})
        rows = [self.stored[c] for c in cases]
        values = [self.value(r) for r in rows]
        self.rows += rows
        self.values += values
        self.report.update(len(self.rows))
        return np.array(values)


def worst_case(store: str | os.PathLike, campaign, objective, budget: int,
               seed: int = 0, *, vertices: int = 64,
               popsize: int | None = None, resume: bool = False,
               lost: float = -1e3, infeasible: float = 1e3,
               backend: str = "auto", threads: int | None = None,
               progress: bool | None = None, keep: int = 10) -> dict:
    """Search a campaign's box for its worst case.

    Parameters
    ----------
    store : str
        SQLite file of the evaluations (a campaign store).
    campaign : Campaign
        Its box (:meth:`~iictrl.montecarlo.Campaign.box`: the Uniform
        ranges of its uncertainty; an AHV scenario's ΔC box) is searched;
        its loop, inputs, horizon, step, metrics and feasibility test are
        those of every evaluation.
    objective : Margin or callable
        ``objective(metrics) -> float`` of an evaluation's metrics, to be
        minimized: negative means the bound is violated.
    budget : int
        Evaluations in all (>= the first points; vertices and extremes
        come first, the optimizer has the rest).
    seed : int, optional
        Seed of the vertex draw (when there are more than `vertices`) and
        of the optimizer.
    vertices : int, optional
        At most this many vertices (default 64: every vertex of a box of
        up to 6 parameters).
    popsize : int, optional
        Population of a generation (default 15 per parameter, at least
        10, at most the rest of the budget; rounded down to a multiple of
        the number of parameters, as scipy makes it). Below 5 there is no
        optimizer phase.
    resume : bool, optional
        Continue the search of an existing store (the same campaign,
        seed and options): stored evaluations are taken, not run again.
    lost : float, optional
        Objective of a case that is neither ``ok`` nor ``infeasible`` (a
        guard stopped it, a metric's verdict lost it, an actuator left its
        limits), default -1000 [the objective's unit].
    infeasible : float, optional
        Objective of an infeasible case (default +1000: never the worst).
    backend : {'auto', 'numpy', 'numba'}, optional
        The batch path of the evaluations.
    threads : int, optional
        Threads of a numba batch.
    progress : bool, optional
        As :func:`~iictrl.montecarlo.run_campaign`.
    keep : int, optional
        How many of the worst cases to return (default 10).

    Returns
    -------
    dict
        ``worst``: the `keep` lowest objective values, each with its
        ``case``, ``draw``, ``status``, ``reason``, ``objective`` and
        ``metrics``; ``history``: the objective of every evaluation in
        order, ``status`` of each, ``best``: the running minimum;
        ``evaluations`` and
        ``phases`` (``vertices``, ``extremes``, ``optimizer``
        evaluations); ``lost`` (neither ok nor infeasible) and
        ``infeasible`` counts; ``box``
        ``{name: [low, high]}``.

    Raises
    ------
    ValueError
        A bad argument (named), or a campaign without a Uniform box.
    iictrl.store.StoreError
        The store holds another search, or is not a store.
    """
    from scipy.optimize import differential_evolution

    from ._progress import Progress, progress_mode
    from .montecarlo import (Campaign, _check_resume, _stored_state,
                             check_execution)
    from .store import CampaignStore
    if not isinstance(campaign, Campaign):
        raise TypeError(f"campaign must be an iictrl.Campaign, got "
                        f"{type(campaign).__name__}")
    if not callable(objective):
        raise TypeError(f"objective must be a Margin or a function of the "
                        f"metrics, got {objective!r}")
    names, lo, hi = campaign.box()
    check_execution(seed, 1, None, None, None, False, backend)
    vertices, keep = _integer(vertices, "vertices", 1), _integer(keep,
                                                                 "keep", 1)
    if not (math.isfinite(lost) and math.isfinite(infeasible)
            and lost < infeasible):
        raise ValueError(f"lost and infeasible must be finite with lost < "
                         f"infeasible, got {lost!r}, {infeasible!r}")
    rng = np.random.default_rng([int(seed), 7])
    corners, extremes = _first_points(lo, hi, vertices, rng)
    first = len(corners) + len(extremes)
    budget = _integer(budget, "budget", first,
                      f" (the {len(corners)} vertices and {len(extremes)} "
                      f"extremes come first)")
    per, pop, generations = _population(popsize, len(names), budget - first)
    _check_resume(store, resume)
    backend = campaign.pick_backend(backend)
    meta = campaign.meta(budget, int(seed), backend)
    meta["search"] = {"objective": repr(objective), "vertices": vertices,
                      "popsize": pop, "lost": lost, "infeasible": infeasible,
                      "method": "vertices, extremes, differential evolution"}
    # a non-empty store needs resume; another search's is refused here
    _stored_state(store, meta, budget, resume, campaign.rules)
    campaign.check_step(backend)
    report = Progress(first + pop * generations, progress_mode(progress),
                      unit="case", label="worst case")
    with CampaignStore(store, meta, rules=campaign.rules) as st:
        ev = _Evaluator(st, campaign, names, objective, lost, infeasible,
                        int(seed), backend, threads, budget, report)
        try:
            ev(corners)
            ev(extremes)
            if generations:
                # one call per generation: the (d, S) population at once;
                # maxiter counts the generations after the first
                differential_evolution(
                    lambda X: ev(np.atleast_2d(X).T.tolist()
                                 if np.ndim(X) == 2 else [X]),
                    list(zip(lo, hi)), maxiter=generations - 1,
                    popsize=per, init="latinhypercube",
                    seed=np.random.default_rng([int(seed), 8]),
                    vectorized=True, updating="deferred", polish=False,
                    tol=0.0, atol=0.0)
        finally:
            report.close()
    return _result(ev.rows, np.array(ev.values), names, lo, hi,
                   len(corners), len(extremes), keep)


def _integer(value, label, low, why=""):
    """`value` as an int >= `low` (ValueError naming `label` otherwise)."""
    if isinstance(value, bool) or not (isinstance(value, (int, np.integer))
                                       and value >= low):
        raise ValueError(f"{label} must be an integer >= {low}{why}, got "
                         f"{value!r}")
    return int(value)


def _population(popsize, d, rest):
    """``(per, pop, generations)`` of the optimizer phase: scipy's
    population is `per` times the dimension `d` (`pop` evaluations a
    generation), as many generations as the `rest` of the budget holds
    (none below a population of 5)."""
    pop = _integer(max(10, 15 * d) if popsize is None else popsize,
                   "popsize", 5)
    per = max(1, min(pop, rest) // d)
    pop = per * d
    return per, pop, (rest // pop if pop >= 5 else 0)


def _result(rows, values, names, lo, hi, n_corners, n_extremes, keep):
    """The dict :func:`worst_case` returns, from its evaluations."""
    order = np.argsort(values, kind="stable")[:keep]
    worst = [dict(case=rows[k]["case"], draw=rows[k]["draw"],
                  status=rows[k]["status"], reason=rows[k]["reason"],
                  objective=float(values[k]), metrics=rows[k]["metrics"])
             for k in order]
    return {"worst": worst, "history": values.tolist(),
            "status": [r["status"] for r in rows],
            "best": np.minimum.accumulate(values).tolist(),
            "evaluations": len(rows),
            "phases": {"vertices": n_corners, "extremes": n_extremes,
                       "optimizer": len(rows) - n_corners - n_extremes},
            "lost": int(sum(r["status"] not in ("ok", "infeasible")
                            for r in rows)),
            "infeasible": int(sum(r["status"] == "infeasible"
                                  for r in rows)),
            "box": {n: [float(a), float(b)] for n, a, b in zip(names, lo,
                                                               hi)}}
