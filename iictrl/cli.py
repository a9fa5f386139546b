"""The ``iictrl`` command line."""

import argparse
import gc
import os
import sys

from ._files import make_folder, output_folder, replacing, save_figure

__all__ = ["main"]


def _along(text):
    """argparse type of ``--along T0:T1:DT`` (0 <= T0 < T1, DT > 0 [s])
    or ``fig5`` (the AHV manoeuvre, every 0.5 s)."""
    if text == "fig5":
        return text
    parts = text.split(":")
    try:
        t0, t1, dt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be T0:T1:DT (numbers, s) or fig5, got {text!r}") from None
    if not (0 <= t0 < t1 < float("inf") and 0 < dt <= t1 - t0):
        raise argparse.ArgumentTypeError(
            f"needs 0 <= T0 < T1 and 0 < DT <= T1 - T0, got {text!r}")
    return t0, t1, dt


def _positive_float(text):
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}")
    if not val > 0 or val == float("inf"):
        raise argparse.ArgumentTypeError(f"must be > 0 and finite, got "
                                         f"{text}")
    return val


#: Largest integer option (seeds, counts): what SQLite and numpy's seed
#: sequences hold as one 64-bit word.
MAX_INT_OPTION = 2 ** 63 - 1


def _int_at_least(low):
    """argparse type: an integer in [`low`, :data:`MAX_INT_OPTION`]."""
    def parse(text):
        digits = text.strip().lstrip("+-")
        if digits.isdigit() and len(digits) > 19:
            raise argparse.ArgumentTypeError(
                f"must be an integer in [{low}, 2**63 - 1], got a "
                f"{len(digits)}-digit number")
        try:
            val = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}")
        if not low <= val <= MAX_INT_OPTION:
            raise argparse.ArgumentTypeError(
                f"must be an integer in [{low}, 2**63 - 1], got {val}")
        return val
    return parse


def _operating_point(text):
    """argparse type of ``margins --at``: a name or a time [s] >= 0."""
    if text in ("settled", "trim", "equilibrium"):
        return text
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be settled, trim, equilibrium or a time [s], got "
            f"{text!r}")
    if not (val >= 0 and val != float("inf")):
        raise argparse.ArgumentTypeError(f"a time must be >= 0 and finite "
                                         f"[s], got {text}")
    return val


_seed = _int_at_least(0)
_count = _int_at_least(1)


#: Help of ``--design`` (``iictrl.studies.ahv.DESIGNS``).
DESIGN_HELP = ("AHV design: default (AHVSettings(): the redesign, with "
               "the speed and converter integrals, the alpha and "
               "throttle protections and per-entry adaptation) or paper "
               "(AHVSettings.paper(): the paper's structure as written, "
               "the gains the paper does not state taken from the "
               "default). The history designs (coupled-throttle, "
               "uniform-kappa, previous, margins, slow-gamma, "
               "slow-lift-slope, slow-thrust) are still accepted, with a "
               "warning, until 0.3")


def _design_name(text):
    """``--design``: a name of DESIGNS, or of HISTORY_DESIGNS with a
    warning on stderr."""
    from .studies.ahv import DESIGNS, HISTORY_DESIGNS
    if text in DESIGNS:
        return text
    if text in HISTORY_DESIGNS:
        print(f"iictrl: warning: --design {text} is kept as history and "
              f"leaves the option list in 0.3 (AHVSettings methods stay)",
              file=sys.stderr)
        return text
    raise argparse.ArgumentTypeError(
        f"invalid choice: {text!r} (choose from "
        f"{', '.join(map(repr, DESIGNS))})")


def build_parser():
    """The argument parser of ``iictrl``: one sub-parser per command."""
    from . import __version__
    parser = argparse.ArgumentParser(
        prog="iictrl",
        description="I&I adaptive control with σ-modification: reproduce "
                    "the paper's studies.")
    parser.add_argument("--version", action="version",
                        version=f"%(prog)s {__version__}")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bar or log lines on stderr "
                             "(results and errors are still printed)")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_reproduce, _add_trim, _add_margins, _add_montecarlo,
                _add_compare, _add_faults, _add_worstcase):
        add(sub)
    return parser


def _add_reproduce(sub):
    """The ``iictrl reproduce`` sub-parser."""
    from .studies.reproduce import FIGURES
    from .backends.compiled import BACKENDS
    rep = sub.add_parser(
        "reproduce", help="run a figure of the paper and write PNG, CSV "
                          "and JSON files")
    rep.add_argument("figure", choices=list(FIGURES) + ["all"],
                     help="fig2: MDS, Δ = 0; fig3: MDS, Gaussian Δ; fig5: "
                          "AHV, hard-case ΔC; fig6: AHV, ΔC + process "
                          "noise; all")
    rep.add_argument("--out", required=True, help="output folder")
    rep.add_argument("--seed", type=_seed, default=0,
                     help="noise seed (default 0)")
    rep.add_argument("--horizon", type=_positive_float, default=None,
                     help="simulated time [s] (default: the study's, 30 s "
                          "MDS, 150 s AHV; a shorter run skips the AHV "
                          "600 s hold check)")
    rep.add_argument("--backend", choices=list(BACKENDS), default="auto",
                     help="simulation backend: auto (default: numba when "
                          "installed, iictrl[fast]; else numpy), numba, "
                          "numpy (compiled), interconnect (python-control's "
                          "system)")
    rep.add_argument("--design", type=_design_name, default="default",
                     metavar="{default,paper}",
                     help=DESIGN_HELP + ". AHV figures only; a design "
                          "other than the default writes fig5_<design>.* "
                          "(fig5_paper.png, ...)")


def _add_trim(sub):
    """The ``iictrl trim`` sub-parser."""
    tr = sub.add_parser(
        "trim", help="trim an AHV model in level flight, linearize, and "
                     "print trim values, poles and zeros")
    tr.add_argument("--model", choices=["rigid", "flexible"], default="rigid",
                    help="rigid control-oriented model or flexible truth "
                         "model (ILLUSTRATIVE flexible data)")
    tr.add_argument("--V", type=_positive_float, default=7846.4,
                    help="airspeed [ft/s] (default 7846.4)")
    tr.add_argument("--h", type=_positive_float, default=85000.0,
                    help="altitude [ft] (default 85000)")
    tr.add_argument("--uncertainty", choices=["none", "paper"],
                    default="none", help="paper: ΔC_L = ΔC_T = -0.4, "
                                         "ΔC_D = ΔC_M = +0.4")
    tr.add_argument("--params", default=None,
                    help="coefficient file (.json or .toml) replacing the "
                         "defaults")
    tr.add_argument("--json", action="store_true",
                    help="print JSON (angles in rad)")


def _add_margins(sub):
    """The ``iictrl margins`` sub-parser."""
    mg = sub.add_parser(
        "margins", help="frozen-parameter loop margins at the actuator "
                        "inputs (gain, phase, delay, disk; MIMO disk)")
    mg.add_argument("--system", choices=["ahv", "mds"], default="ahv")
    mg.add_argument("--case", choices=["nominal", "paper"],
                    default="nominal",
                    help="AHV uncertainty case (MDS: ignored)")
    mg.add_argument("--freeze", choices=["integrators", "estimates", "none"],
                    default="integrators",
                    help="integrators: hold dθ̂/dt = 0 (β stays); "
                         "estimates: hold θ̂ + β; none: the adaptive loop "
                         "itself, linearized")
    mg.add_argument("--law", choices=["sigma", "pure"], default="sigma")
    mg.add_argument("--at", type=_operating_point, default=None,
                    help="operating point. AHV: settled (after 300 s of "
                         "level flight, the default) or trim (the nominal "
                         "trim, estimates at the nominal θ). --loop: a "
                         "time T [s] (the state of a run from the loop's "
                         "initial state to T) or equilibrium (the default: "
                         "refined from the initial state, inputs held)")
    _add_loop_options(mg, "--system", "")
    mg.add_argument("--cut", action="append", default=None,
                    metavar="BLOCK.INPUT",
                    help="with --loop: break the loop at this block input "
                         "(repeatable: one SISO loop each)")
    mg.add_argument("--plant", choices=["flexible", "rigid"],
                    default="flexible",
                    help="AHV truth model (flexible data ILLUSTRATIVE)")
    mg.add_argument("--design", type=_design_name, default="default",
                    metavar="{default,paper}", help=DESIGN_HELP)
    mg.add_argument("--json", action="store_true",
                    help="print JSON (infinite margins as \"inf\")")
    mg.add_argument("--along", type=_along, default=None,
                    metavar="T0:T1:DT|fig5",
                    help="the margins frozen at instants of a run, with "
                         "the worst of each and when (instead of --at). "
                         "--loop: every DT [s] from T0 to T1 of a run from "
                         "the initial state (inputs held); --system ahv: "
                         "fig5 (every 0.5 s of the Fig. 5 manoeuvre and "
                         "its end) or T0:T1:DT within it")
    mg.add_argument("--plot", default=None, metavar="DIR",
                    help="save Bode and Nyquist plots with margins marked "
                         "(MIMO: μ and σ̄ of ½(S − T) with the disk margin)")


def _add_loop_options(parser, instead, where):
    """``--loop`` and ``--input`` of a command that takes a user's loop
    `instead` of one of the paper's."""
    parser.add_argument(
        "--loop", default=None, metavar="FILE.py:FUNCTION|FILE.toml",
        help=f"your own loop instead of {instead}: FUNCTION() in FILE.py "
             f"(or package.module:FUNCTION) returns an iictrl.closed_loop; "
             f"or a design file FILE.toml (iictrl.Design: gains, settings "
             f"and the function that builds the loop from them). THIS RUNS "
             f"THAT FILE'S CODE{where}; only the path you name is loaded")
    parser.add_argument(
        "--input", action="append", default=None, metavar="NAME=VALUE",
        help="with --loop: a loop input held at VALUE (its unit); inputs "
             "with a declared default may be left out")


def _add_montecarlo(sub):
    """The ``iictrl montecarlo`` sub-parser."""
    from .studies.campaign import SCENARIOS
    from .studies.laws import LAWS
    mc = sub.add_parser(
        "montecarlo", help="Monte Carlo campaign into an SQLite store, "
                           "resumable: an AHV scenario (ΔC uniform ±40 %% "
                           "per coefficient) or your own loop (--loop)",
        epilog="exit codes: 0 the campaign is stored and at least one case "
               "kept the loop; 2 bad input or an unusable store (one line "
               "on stderr, nothing computed); 3 every case is stored but "
               "none kept the loop, or some are recorded as failed (worker "
               "error or timeout: run again with --resume); 130/143 "
               "interrupted by SIGINT/SIGTERM (finished chunks are kept: "
               "resume with --resume)")
    mc.add_argument("--scenario", choices=sorted(SCENARIOS), default=None,
                    help="the Fig. 5 manoeuvre (ahv-fig5, the default "
                         "without --loop), with the Fig. 6 noise, or with "
                         "a fault (ahv-<fault>, see iictrl faults)")
    _add_loop_options(mc, "--scenario", " (here and in every worker)")
    mc.add_argument("--box", action="append", default=None,
                    metavar="BLOCK.PARAM=LO:HI",
                    help="with --loop: the block parameter uniform in "
                         "[LO, HI] (its unit; repeatable)")
    mc.add_argument("--track", action="append", default=None,
                    metavar="OUTPUT:REFERENCE",
                    help="with --loop: tracking metrics of OUTPUT against "
                         "REFERENCE (loop outputs; repeatable)")
    mc.add_argument("--tol", type=_positive_float, default=None,
                    help="with --track: the summary gives per pair the "
                         "share of cases whose max |error| over the last "
                         "fifth of the horizon is <= TOL (the output's "
                         "unit)")
    mc.add_argument("--law", choices=list(LAWS), default=None,
                    help="adaptive law of both AHV controllers (default "
                         "ii-sigma, the paper's)")
    mc.add_argument("--n", type=_count, default=None,
                    help="cases (required, except for ahv-corners and "
                         "ahv-vertices, whose cases are fixed)")
    mc.add_argument("--start", choices=["truth-trim", "nominal-trim"],
                    default=None,
                    help="AHV: truth-trim (default): each case starts "
                         "trimmed for its own ΔC, the estimates at nominal; "
                         "nominal-trim: every case at the nominal trim "
                         "(the paper's study)")
    mc.add_argument("--design", type=_design_name, default=None,
                    metavar="{default,paper}", help=DESIGN_HELP)
    mc.add_argument("--backend", choices=["auto", "numpy", "numba"],
                    default="auto",
                    help="batch path: numba (compiled code, the cases of a "
                         "thread in lockstep; needs iictrl[fast]) or numpy "
                         "(vectorized over the cases of a chunk); auto "
                         "(default): the backend an existing store records, "
                         "else numba when installed and the "
                         "loop compiles on it, else numpy. Recorded in the "
                         "store")
    mc.add_argument("--seed", type=_seed, default=0)
    mc.add_argument("--store", required=True, help="SQLite file")
    mc.add_argument("--workers", type=_count, default=None,
                    help="local worker processes, or the workers of the "
                         "dask LocalCluster (default and maximum: the CPU "
                         "count)")
    mc.add_argument("--oversubscribe", action="store_true",
                    help="allow more --workers than CPUs")
    mc.add_argument("--executor", choices=["process", "dask"],
                    default="process")
    mc.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="dask scheduler address (default: a LocalCluster)")
    mc.add_argument("--chunk", type=_count, default=None,
                    help="cases per batch (default n/workers, 8..512)")
    mc.add_argument("--horizon", type=_positive_float, default=None,
                    help="simulated time [s]: AHV > 60 (default 150); "
                         "--loop default 10")
    mc.add_argument("--dt", type=_positive_float, default=0.01,
                    help="RK4 step [s] (default 0.01); AHV at most 0.05 "
                         "(ahv-input-delay needs 0.002: its delay has a "
                         "pole near 1000 1/s)")
    mc.add_argument("--resume", action="store_true",
                    help="continue a store of the same campaign (cases "
                         "recorded as failed, a worker error or a timeout, "
                         "run again)")
    mc.add_argument("--timeout", type=_positive_float, default=None,
                    help="wall-clock limit per chunk [s]; a chunk over it "
                         "is recorded as failed and the campaign goes on")
    mc.add_argument("--json", action="store_true", help="print the summary "
                                                         "as JSON")


def _add_compare(sub):
    """The ``iictrl compare`` sub-parser."""
    cp = sub.add_parser(
        "compare", help="compare adaptive laws (σ-modification, switching "
                        "σ, e-modification, dead zone, projection, "
                        "Lyapunov baseline): MDS noise and bounded "
                        "disturbance, AHV Monte Carlo")
    cp.add_argument("--study", choices=["mds", "ahv"], default="mds",
                    help="mds: Fig. 3 noise over seeds and a long bounded-"
                         "disturbance run; ahv: Monte Carlo over ΔC per law")
    cp.add_argument("--case", choices=["noise", "disturbance", "all"],
                    default="all", help="MDS comparisons to run (default "
                                        "all)")
    cp.add_argument("--seeds", type=_count, default=20,
                    help="MDS noise seeds, >= 2 (default 20)")
    cp.add_argument("--horizon", type=_positive_float, default=None,
                    help="simulated time [s]: MDS noise runs (default 30) "
                         "or AHV cases (> 60, default 150)")
    cp.add_argument("--disturbance-horizon", type=_positive_float,
                    default=3000.0, help="MDS bounded-disturbance run [s] "
                                         "(default 3000)")
    cp.add_argument("--n", type=_count, default=200,
                    help="AHV cases per law (default 200)")
    cp.add_argument("--dt", type=_positive_float, default=0.01,
                    help="AHV: RK4 step of the campaigns [s], at most 0.05 "
                         "(default 0.01)")
    cp.add_argument("--seed", type=_seed, default=0,
                    help="AHV campaign seed (default 0)")
    cp.add_argument("--scenario", choices=["ahv-fig6", "ahv-fig5"],
                    default="ahv-fig6", help="AHV: with the Fig. 6 noise "
                                             "(default) or without")
    cp.add_argument("--store-dir", default=None, metavar="DIR",
                    help="AHV: keep the per-law SQLite stores here")
    cp.add_argument("--resume", action="store_true",
                    help="AHV: continue the stores in --store-dir")
    cp.add_argument("--workers", type=_count, default=None,
                    help="local worker processes (default: CPU count)")
    cp.add_argument("--json", action="store_true")
    cp.add_argument("--out", default=None, metavar="DIR",
                    help="write compare_<study>.json and the plots here")


def _add_faults(sub):
    """The ``iictrl faults`` sub-parser."""
    from .studies.laws import LAWS
    from .studies.faults import FAULTS
    fl = sub.add_parser(
        "faults", help="fly the Fig. 5 manoeuvre with each fault (elevator "
                       "loss, halved rate limits, input delay, sensor "
                       "noise, thrust loss, stuck elevator) and tabulate")
    fl.add_argument("--fault", choices=sorted(FAULTS) + ["all"],
                    action="append", default=None,
                    help="a fault (repeatable; default all)")
    fl.add_argument("--law", choices=list(LAWS), action="append",
                    default=None, help="a law (repeatable; default "
                                       "ii-sigma and ii-pure)")
    fl.add_argument("--horizon", type=_positive_float, default=None,
                    help="simulated time [s], > 60 (default 150)")
    fl.add_argument("--json", action="store_true")
    fl.add_argument("--out", default=None, metavar="DIR",
                    help="write faults.json here")


def _faults(args):
    import json
    from .studies.faults import FAULTS, fault_table
    from .margins import jsonable
    output_folder(args.out, "--out")
    if args.horizon is not None and not args.horizon > 60:
        raise ValueError(f"--horizon must be > 60 s (the metrics use the "
                         f"last 60 s), got {args.horizon:g}")
    faults = list(FAULTS) if not args.fault or "all" in args.fault else \
        list(dict.fromkeys(args.fault))
    laws = list(dict.fromkeys(args.law or ["ii-sigma", "ii-pure"]))
    rows = fault_table(faults, laws, horizon=args.horizon)
    if args.out:
        make_folder(args.out, "--out")
        with replacing(os.path.join(args.out, "faults.json")) as fh:
            json.dump(jsonable(rows), fh, indent=2, allow_nan=False)
    if args.json:
        print(json.dumps(jsonable(rows), indent=2, allow_nan=False))
        return
    print(f"{'fault':20s} {'law':10s} {'status':9s} {'tracks':6s} "
          f"{'|dV| last':>9s} {'|dh| last':>9s} {'RMS dV':>8s} {'RMS dh':>8s}"
          f" {'α max':>6s} {'δe pp':>6s}")
    for r in rows:
        if r["status"] == "lost":
            print(f"{r['fault']:20s} {r['law']:10s} lost at t = "
                  f"{r['t_fail']:.3g} s: {r['reason'][:90]}")
            continue
        print(f"{r['fault']:20s} {r['law']:10s} {r['status']:9s} "
              f"{str(r['tracks']):6s} {r['V_err_max_last']:9.3g} "
              f"{r['h_err_max_last']:9.3g} {r['V_err_rms']:8.3g} "
              f"{r['h_err_rms']:8.3g} {r['alpha_max_deg']:6.2f} "
              f"{r['delta_e_late_pp_deg']:6.2f}")


def _compare(args):
    import json
    from .studies import compare as C
    from .margins import jsonable
    if args.seeds < 2:
        raise ValueError(f"--seeds must be >= 2, got {args.seeds}")
    if args.resume and not args.store_dir:
        raise ValueError("--resume needs --store-dir")
    output_folder(args.out, "--out")
    output_folder(args.store_dir, "--store-dir")
    out = {"study": args.study}
    if args.study == "mds":
        if args.case in ("noise", "all"):
            out["noise"] = C.compare_mds(seeds=args.seeds,
                                         horizon=args.horizon or 30.0)
        if args.case in ("disturbance", "all"):
            out["disturbance"] = C.compare_mds_disturbance(
                workers=args.workers, horizon=args.disturbance_horizon)
    else:
        horizon = args.horizon or 150.0
        if not horizon > 60:
            raise ValueError(f"--horizon must be > 60 s for the AHV, got "
                             f"{horizon:g}")
        out["montecarlo"] = C.compare_ahv(
            n=args.n, seed=args.seed, scenario=args.scenario,
            horizon=horizon, store_dir=args.store_dir, workers=args.workers,
            resume=args.resume, progress=False if args.quiet else None,
            dt=args.dt)
    if args.out:
        make_folder(args.out, "--out")
        with replacing(os.path.join(args.out,
                                    f"compare_{args.study}.json")) as fh:
            json.dump(jsonable(out), fh, indent=2, allow_nan=False)
        _compare_plots(out, args.out)
    if args.json:
        print(json.dumps(jsonable(out), indent=2, allow_nan=False))
        return
    for line in C.format_comparison(out):
        print(line)


def _compare_plots(out, folder):
    import os
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .plotting import plot_disturbance_estimates, plot_law_montecarlo
    figs = {}
    if "disturbance" in out:
        figs["compare_mds_disturbance.png"] = plot_disturbance_estimates(
            out["disturbance"])
    if "montecarlo" in out:
        figs["compare_ahv_montecarlo.png"] = plot_law_montecarlo(
            out["montecarlo"])
    for name, fig in figs.items():
        save_figure(fig, os.path.join(folder, name), dpi=100)
        plt.close(fig)


def _dask_executor(args, check):
    """The dask client (and the LocalCluster it owns, or None for a
    --scheduler) of ``montecarlo --executor dask``, started only after
    `check` (every argument) has passed; the local cluster's workers are
    capped at the CPU count as the process pool's are."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ValueError("--executor dask needs the optional extra: pip "
                         "install 'iictrl[dask]'")
    from .montecarlo import _check_resume
    check(None if args.scheduler is None else "remote")
    _check_resume(args.store, args.resume)
    if args.scheduler:
        return Client(args.scheduler), None
    cluster = LocalCluster(n_workers=args.workers or (os.cpu_count() or 1),
                           threads_per_worker=1, processes=True,
                           dashboard_address=None)
    return Client(cluster), cluster


_AHV_OPTIONS = ("scenario", "law", "start", "design")
_LOOP_OPTIONS = ("box", "input", "track", "tol")


def _montecarlo(args):
    import json
    from .margins import jsonable
    if args.scheduler and args.executor != "dask":
        raise ValueError("--scheduler needs --executor dask")
    if args.loop is not None:
        given = [f"--{o}" for o in _AHV_OPTIONS
                 if getattr(args, o) is not None]
        if given:
            raise ValueError(f"{given} are options of the AHV scenarios, "
                             f"not of --loop")
        campaign, run, check = _user_campaign(args)
    else:
        given = [f"--{o}" for o in _LOOP_OPTIONS
                 if getattr(args, o) is not None]
        if given:
            raise ValueError(f"{given} need --loop")
        run, check = _ahv_campaign(args)
    executor, cluster = _dask_executor(args, check) \
        if args.executor == "dask" else (None, None)
    try:
        out = run(executor)
    finally:
        if executor is not None:
            executor.close()
        if cluster is not None:
            cluster.close()
    status = out["status"]
    code = 3 if status.get("failed") or not status.get("ok") else 0
    if code:
        print("exit 3: " + (
            "some cases are recorded as failed (worker error or timeout); "
            "run again with --resume" if status.get("failed") else
            "no case kept the loop"), file=sys.stderr)
    if args.json:
        print(json.dumps(jsonable(out), indent=2, allow_nan=False))
        return code
    if args.loop is not None:
        _print_loop_campaign(args, out)
    else:
        _print_ahv_campaign(args, out)
    return code


def _ahv_campaign(args):
    """``montecarlo --scenario``: its run and its argument check."""
    from .studies.campaign import FIXED_CASES, _check_campaign, run_campaign
    scenario = args.scenario or "ahv-fig5"
    law, start = args.law or "ii-sigma", args.start or "truth-trim"
    design = args.design or "default"
    horizon = 150.0 if args.horizon is None else args.horizon
    args.scenario, args.start, args.design = scenario, start, design
    if args.n is None and scenario not in FIXED_CASES:
        raise ValueError(f"--n is required for --scenario {scenario}")

    def check(executor):
        _check_campaign(scenario, args.n, args.seed, args.workers, executor,
                        args.chunk, horizon, 0.4, args.dt,  # run_campaign's
                        law, args.timeout, args.oversubscribe,  # spread
                        start, design, args.backend)

    def run(executor):
        return run_campaign(args.store, scenario, args.n, args.seed,
                            workers=args.workers, executor=executor,
                            chunk=args.chunk, resume=args.resume,
                            horizon=horizon, timeout=args.timeout,
                            law=law, oversubscribe=args.oversubscribe,
                            start=start, dt=args.dt, design=design,
                            backend=args.backend,
                            progress=False if args.quiet else None)
    return run, check


def _tracking(item, tol):
    """A ``--track OUTPUT:REFERENCE`` item as a Tracking metric."""
    from .metrics import Tracking
    out, sep, ref = item.partition(":")
    if not sep or not out or not ref or ":" in ref:
        raise ValueError(f"--track must be OUTPUT:REFERENCE, got {item!r}")
    return Tracking(out, ref, tol=tol)


def _loop_campaign(args, metrics):
    """The campaign of ``--loop`` (its builder, ``--box``, the ``--input``
    values given, ``--horizon`` (default 10 s), ``--dt``) with `metrics`
    (``montecarlo`` and ``worstcase``)."""
    from ._userload import UserLoop, held_inputs, parse_box
    from .montecarlo import Campaign
    build = UserLoop(args.loop)
    loop = build()
    u = held_inputs(loop, args.input)
    given = {item.partition("=")[0] for item in args.input or []}
    return Campaign(
        build, parse_box(args.box),
        inputs={n: float(v) for n, v in zip(loop.input_labels, u)
                if n in given},
        horizon=10.0 if args.horizon is None else args.horizon,
        dt=args.dt, metrics=list(metrics),
        name=args.loop.rpartition(":")[2])


def _user_campaign(args):
    """``montecarlo --loop``: the campaign, its run and its check."""
    from .metrics import TimeAtLimits
    from .montecarlo import check_execution, run_campaign
    if args.n is None:
        raise ValueError("--n is required with --loop")
    if args.tol is not None and not args.track:
        raise ValueError("--tol needs at least one --track OUTPUT:REFERENCE")
    campaign = _loop_campaign(args, [*(_tracking(item, args.tol)
                                       for item in args.track or []),
                                     TimeAtLimits()])
    args.campaign = campaign

    def check(executor):
        check_execution(args.seed, args.workers, executor, args.chunk,
                        args.timeout, args.oversubscribe, args.backend)

    def run(executor):
        return run_campaign(args.store, campaign, args.n, args.seed,
                            workers=args.workers, executor=executor,
                            chunk=args.chunk, resume=args.resume,
                            timeout=args.timeout,
                            oversubscribe=args.oversubscribe,
                            backend=args.backend,
                            progress=False if args.quiet else None)
    return campaign, run, check


def _print_percentiles(out, width=26):
    print(f"{'metric (ok cases)':{width}s} {'p5':>10s} {'p50':>10s} "
          f"{'p95':>10s} {'max':>10s}")
    for m, p in out["percentiles"].items():
        print(f"{m:{width}s} " + " ".join(f"{p[k]:10.4g}" for k in
                                          ("p5", "p50", "p95", "max")))


def _print_loop_campaign(args, out):
    meta = out["meta"]
    print(f"campaign {meta['campaign']} ({args.loop}), {out['cases']} cases "
          f"(seed {args.seed}, {meta['backend']} backend) in {args.store}; "
          f"ran {out['ran']} now in {out['wall_time']:.1f} s")
    print("status: " + ", ".join(f"{k} {v}" for k, v in
                                 sorted(out["status"].items())))
    print(f"success rate {out['success_rate']:.3f} over the "
          f"{out['feasible']} simulated cases")
    for pair, t in out["tracking"].items():
        share = "no --tol" if t["tol"] is None else (
            f"share within {t['tol']:g}: {t['share']:.3f}")
        print(f"tracking {pair}: last {t['window']:g} s, {share}")
    _print_percentiles(out, 30)
    for f in out["failed"][:5]:
        print(f"{f['status']}: case {f['case']}: {f['reason'][:100]}")


def _print_ahv_campaign(args, out):
    print(f"campaign {args.scenario} ({args.design} design) from the "
          f"{args.start}, "
          f"{out['cases']} cases (seed {args.seed}) in {args.store}; ran "
          f"{out['ran']} now in {out['wall_time']:.1f} s")
    print("status: " + ", ".join(f"{k} {v}" for k, v in
                                 sorted(out["status"].items())))
    print(f"over the {out['feasible']} feasible cases ({out['infeasible']} "
          f"cannot trim within the actuator limits): success rate "
          f"{out['success_rate']:.3f}, tracking rate (Fig. 5 bounds) "
          f"{out['tracking_rate']:.3f}, no sustained δe oscillation "
          f"{out['steady_rate']:.3f}")
    _print_percentiles(out)
    for w in out["worst"]:
        print(f"worst: case {w['case']}: last-30-s |dh| "
              f"{w['metrics']['h_err_max_last']:.3g} ft")
    for f in out["failed"][:5]:
        print(f"{f['status']}: case {f['case']}: {f['reason'][:100]}")


def _user_margins(args):
    """``iictrl margins --loop``: a user's loop, broken at each --cut."""
    import json
    from ._userload import build_loop, held_inputs, operating_point
    from .margins import _db, cut_loop_transfers, jsonable, loop_margins
    if not args.cut:
        raise ValueError("--loop needs at least one --cut BLOCK.INPUT")
    loop = build_loop(args.loop)
    if args.along is not None:
        return _user_margins_along(args, loop)
    x_op, u_op, res, point = operating_point(
        loop, held_inputs(loop, args.input), args.at)
    loops = cut_loop_transfers(loop, args.cut, x_op, u_op, args.freeze)
    margins = {cut: loop_margins(L) for cut, L in loops.items()}
    report = {"loop": args.loop, "freeze": args.freeze,
              "operating_point": point, "operating_point_residual": res,
              "margins": margins}
    if args.plot:
        _save_margin_plots(args.plot, loops, margins, lambda cut: (
            f"{args.loop} broken at {cut}, {args.freeze} frozen, {point}"))
    if args.json:
        print(json.dumps(jsonable(report), indent=2, allow_nan=False))
        return 0
    print(f"{args.loop}: frozen-loop margins ({args.freeze} frozen) at "
          f"the {point}")
    for cut, m in margins.items():
        print(f"  {cut}: GM {m['gain_margin_dB']:.3g} dB (lower "
              f"{_db(m['gain_margin_lower']):.3g} dB, upper "
              f"{_db(m['gain_margin_upper']):.3g} dB), PM "
              f"{m['phase_margin']:.3g} deg, DM {m['delay_margin']:.3g} s, "
              f"disk α {m['disk_margin']:.3g}; closed loop "
              f"{'stable' if m['closed_loop_stable'] else 'UNSTABLE'}")
    return 0


def _ahv_margins_along(args):
    """``iictrl margins --system ahv --along fig5|T0:T1:DT``."""
    import dataclasses

    import numpy as np
    from .studies import ahv as study
    if args.system != "ahv":
        raise ValueError("--along needs --system ahv or --loop")
    if args.at is not None:
        raise ValueError("--along and --at exclude each other")
    s = dataclasses.replace(study.design_settings(args.design),
                            uncertainty={} if args.case == "nominal"
                            else "paper")
    if args.along == "fig5":
        times, horizon = None, None
    else:
        t0, t1, dt = args.along
        times, horizon = list(np.arange(t0, t1 + dt / 2, dt)), t1
    out = study.ahv_margins_along(args.law, s, args.freeze, times=times,
                                  horizon=horizon, plant=args.plant)
    return _report_along(
        args, out, {"system": "ahv", "case": args.case,
                    "design": args.design},
        f"AHV Fig. 5 manoeuvre, case {args.case}, design {args.design}, "
        f"{args.freeze} frozen; ILLUSTRATIVE flexible data",
        f"ahv (case {args.case}, design {args.design})")


def _report_along(args, out, head, title, what):
    """A :func:`margins_along` result as ``--plot`` (margins_along.png in
    the folder), ``--json`` (`head` and the result) or the worst of each
    loop on stdout (`what` names the run)."""
    import json
    from .margins import jsonable
    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        from .plotting import plot_margins_along
        make_folder(args.plot, "--plot")
        save_figure(plot_margins_along(out, title=title),
                    os.path.join(args.plot, "margins_along.png"), dpi=100)
    if args.json:
        print(json.dumps(jsonable({**head, **out}), indent=2,
                         allow_nan=False))
        return 0
    print(f"{what}: frozen-loop margins ({args.freeze} frozen) at "
          f"{len(out['times'])} instants"
          + (f", {len(out['skipped'])} loop-instants skipped (no linear "
             f"loop there: a limit active)" if out["skipped"] else ""))
    for name, w in out["worst"].items():
        cells = [f"{k} {v['value']:.4g} at {v['t']:g} s"
                 for k, v in w.items() if k != "closed_loop_stable"]
        st = w["closed_loop_stable"]
        print(f"  {name}: worst " + ", ".join(cells) + "; frozen closed "
              "loop " + ("stable throughout" if st["value"] else
                         f"UNSTABLE at {st['t']:g} s"))
    return 0


def _user_margins_along(args, loop):
    """``iictrl margins --loop --along T0:T1:DT``."""

    import numpy as np
    from ._userload import held_inputs
    from .margins import cut_loop_transfers, margins_along
    from .simulation import simulate
    from .wiring import initial_state
    if args.at is not None:
        raise ValueError("--along and --at exclude each other")
    if args.along == "fig5":
        raise ValueError("--along fig5 is the AHV manoeuvre (--system "
                         "ahv); with --loop give T0:T1:DT")
    t0, t1, dt = args.along
    u = held_inputs(loop, args.input)
    T = np.linspace(0.0, t1, max(2, int(round(t1 / min(dt, 0.01))) + 1))
    resp = simulate(loop, T, dict(zip(loop.input_labels, u)),
                    initial_state(loop))
    times = np.arange(t0, t1 + dt / 2, dt)
    out = margins_along(resp, times, lambda x, u_: cut_loop_transfers(
        loop, args.cut, x, u_, args.freeze))
    return _report_along(
        args, out, {"loop": args.loop, "freeze": args.freeze,
                    "along": {"from": t0, "to": t1, "every": dt}},
        f"{args.loop}, {args.freeze} frozen",
        f"{args.loop} from {t0:g} to {t1:g} s")


def _save_margin_plots(folder, loops, margins, title, note=""):
    """A Bode/Nyquist figure per loop, ``margins_<name>.png`` in `folder`
    (`title`: the figure's title for a loop's name)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .plotting import plot_loop_margins
    make_folder(folder, "--plot")
    for name, L in loops.items():
        fig = plot_loop_margins(L, margins[name], title=title(name),
                                note=note)
        save_figure(fig, os.path.join(folder, f"margins_{name}.png"),
                    dpi=100)
        plt.close(fig)


def _margins_report(args):
    import json
    import warnings
    from .adaptive import TheoremAssumptionWarning
    from .margins import jsonable, loop_margins, margins_table
    warnings.simplefilter("ignore", TheoremAssumptionWarning)
    output_folder(args.plot, "--plot")
    if args.loop is not None:
        return _user_margins(args)
    if args.cut or args.input:
        raise ValueError("--cut and --input need --loop")
    if args.along is not None:
        return _ahv_margins_along(args)
    if args.at is None:
        args.at = "settled"
    if args.at not in ("settled", "trim"):
        raise ValueError(f"--at for --system must be settled or trim, got "
                         f"{args.at!r}")
    if args.system == "mds":
        from .studies import mds as study
        sys_, x_op, u_op, res = study.mds_operating_point(args.law)
        loops = {"u": study.mds_loop_transfer(sys_, x_op, u_op,
                                              args.freeze)}
        point = (f"end of the Fig. 2 run (t = 30 s, residual {res:.2g})")
        note = ""
    else:
        import dataclasses
        from .studies import ahv as study
        s = dataclasses.replace(study.design_settings(args.design),
                                uncertainty={} if args.case == "nominal"
                                else "paper")
        sys_, x_op, u_op, res = study.ahv_operating_point(
            args.law, s, plant=args.plant, at=args.at)
        loops = study.ahv_loop_transfers(sys_, x_op, u_op, args.freeze)
        point = ("level flight at V0, h0 after 300 s" if args.at ==
                 "settled" else "nominal trim, estimates at nominal θ") + \
            f" (residual {res:.2g})"
        note = "truth model with ILLUSTRATIVE flexible data" if \
            args.plant == "flexible" else "rigid truth model"
    margins = {name: loop_margins(L) for name, L in loops.items()}
    report = {"system": args.system, "case": args.case, "law": args.law,
              "design": args.design,
              "freeze": args.freeze, "operating_point": point,
              "operating_point_residual": res, "margins": margins}
    if args.plot:
        _save_margin_plots(args.plot, loops, margins, lambda name: (
            f"{args.system} loop broken at {name}, {args.freeze} frozen, "
            f"law {args.law}, case {args.case}"
            + (f", design {args.design}" if args.system == "ahv" else "")),
            note=note)
    if args.json:
        print(json.dumps(jsonable(report), indent=2, allow_nan=False))
        return
    design = f", design {args.design}" if args.system == "ahv" else ""
    print(f"{args.system} frozen-loop margins ({args.freeze} frozen, law "
          f"{args.law}, case {args.case}{design}); operating point: "
          f"{point}")
    keys = [("gain_margin_dB", "GM [dB]"), ("phase_margin", "PM [deg]"),
            ("delay_margin", "DM [s]"), ("disk_margin", "disk α"),
            ("disk_gain_margin_dB", "disk GM [dB]"),
            ("disk_phase_margin", "disk PM [deg]"),
            ("disk_margin_full", "coupled α"),
            ("closed_loop_max_real_pole", "max Re cl")]
    print(f"{'loop':8s} " + " ".join(f"{h:>13s}" for _, h in keys))
    for row in margins_table(margins):
        cells = [f"{row[k]:13.4g}" for k, _ in keys]
        print(f"{row['loop']:8s} " + " ".join(
            c if c.strip() != "nan" else f"{'-':>13s}" for c in cells))


def _trim_report(args):
    import math
    from .plants.ahv_openloop import linearize_trim, open_loop_analysis
    from .plants.ahv import ahv_flexible, ahv_rigid, calibrate_flexible
    from .plants.ahv_params import AHVParameters
    from .plants.ahv_trim import trim
    base = AHVParameters.load(args.params) if args.params is not None \
        else AHVParameters()
    if args.model == "flexible":
        base = calibrate_flexible(base)
    p = base.with_uncertainty("paper") if args.uncertainty == "paper" \
        else base
    sys = (ahv_flexible if args.model == "flexible" else ahv_rigid)(p)
    res = trim(sys, args.V, args.h)
    lin = linearize_trim(sys, res)
    ana = open_loop_analysis(lin)

    def cplx(z):
        return [z.real, z.imag]
    report = {
        "model": args.model, "uncertainty": args.uncertainty,
        "V": args.V, "h": args.h,
        "flexible_data": "illustrative" if args.model == "flexible"
        else None,
        "trim": {**{k: v for k, v in res.states.items()
                    if k in ("alpha",) or k.startswith("eta")},
                 "phi": res.inputs["phi"], "delta_e": res.inputs["delta_e"]},
        "residual": res.residual,
        "poles": [dict(re=m["eigenvalue"].real, im=m["eigenvalue"].imag,
                       mode=m["mode"], stability=m["stability"])
                  for m in ana["modes"]],
        "zeros": {k: [cplx(z) for z in v] for k, v in ana["zeros"].items()},
        "unstable_real_poles": ana["unstable_real_poles"],
        "rhp_zeros_h_delta_e": [z.real for z in ana["rhp_zeros_h_delta_e"]],
    }
    if args.json:
        import json
        print(json.dumps(report, indent=2))
        return
    t = report["trim"]
    print(f"AHV {args.model} model, uncertainty {args.uncertainty}, level "
          f"flight at V = {args.V:g} ft/s, h = {args.h:g} ft"
          + (" (flexible data ILLUSTRATIVE)" if args.model == "flexible"
             else ""))
    print(f"  alpha   = {t['alpha']:.6f} rad ({math.degrees(t['alpha']):.4f}"
          f" deg)")
    print(f"  delta_e = {t['delta_e']:.6f} rad "
          f"({math.degrees(t['delta_e']):.4f} deg)")
    print(f"  phi     = {t['phi']:.6f}")
    for k in ("eta1", "eta2", "eta3"):
        if k in t:
            print(f"  {k}    = {t[k]:.6f}")
    print(f"  scaled residual = {res.residual:.3g}")
    print("open-loop poles [1/s]:")
    for m in ana["modes"]:
        lam = m["eigenvalue"]
        print(f"  {lam.real:+.6g} {lam.imag:+.6g}j  {m['mode']} "
              f"({m['stability']})")
    print("zeros of h/delta_e [1/s]: " + ", ".join(
        f"{z.real:+.6g}{z.imag:+.4g}j" for z in ana["zeros"]["h/delta_e"]))


def _reproduce(args):
    from .studies.reproduce import FIGURES, reproduce_ahv, reproduce_mds
    output_folder(args.out, "--out")
    figs = FIGURES if args.figure == "all" else (args.figure,)
    for fig in figs:
        if fig in ("fig2", "fig3"):
            reproduce_mds(fig, args.out, seed=args.seed,
                          horizon=args.horizon, backend=args.backend)
        else:
            reproduce_ahv(fig, args.out, seed=args.seed,
                          horizon=args.horizon, backend=args.backend,
                          design=args.design)
    print(f"wrote {', '.join(figs)} to {args.out}")


def _setup_logging(quiet):
    """The ``iictrl`` logger's lines (a study's progress, a campaign's
    periodic line) on stderr, unless `quiet`."""
    import logging
    log = logging.getLogger("iictrl")
    for h in [h for h in log.handlers if getattr(h, "_iictrl_cli", False)]:
        log.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    handler._iictrl_cli = True
    log.addHandler(handler)
    log.setLevel(logging.WARNING if quiet else logging.INFO)
    log.propagate = False


def _add_worstcase(sub):
    """The ``iictrl worstcase`` sub-parser."""
    from .montecarlo import CAMPAIGN_BACKENDS
    wc = sub.add_parser(
        "worstcase", help="search the parameter box of your own loop "
                          "(--loop) or an AHV scenario's ΔC box (--scenario) "
                          "for its worst case (vertices and single-parameter "
                          "extremes, then differential evolution, one "
                          "batch per generation), every evaluation in an "
                          "SQLite store, resumable",
        epilog="the objective (negative: violated; -1000: the loop lost) is, "
               "with --loop, TOL minus the final-window max |OUTPUT - "
               "REFERENCE| of --track; with --scenario, the smaller of "
               "(1 - max|V - V_ref|)/1 and (10 - max|h - h_ref|)/10 over "
               "the last 30 s. exit codes: 0 no violation found; 1 a case "
               "below the bound (or lost) was found; 2 bad input")
    from .studies.campaign import FIXED_CASES, SCENARIOS
    from .studies.laws import LAWS
    _add_loop_options(wc, "an AHV scenario", " (in every evaluation)")
    wc.add_argument("--scenario", default=None,
                    choices=[s for s in SCENARIOS if s not in FIXED_CASES],
                    help="an AHV scenario instead of --loop: the ΔC box "
                         "±--spread over every coefficient, the objective "
                         "the smallest relative margin to the Fig. 5 "
                         "bounds over the last 30 s (|V - V_ref| <= 1 "
                         "ft/s, |h - h_ref| <= 10 ft)")
    wc.add_argument("--spread", type=_positive_float, default=0.4,
                    help="AHV: the ΔC half-width [-] (default 0.4)")
    wc.add_argument("--law", choices=list(LAWS), default="ii-sigma")
    wc.add_argument("--start", choices=["truth-trim", "nominal-trim"],
                    default="truth-trim")
    wc.add_argument("--design", type=_design_name, default="default",
                    metavar="{default,paper}", help=DESIGN_HELP)
    wc.add_argument("--box", action="append", default=None,
                    metavar="BLOCK.PARAM=LO:HI",
                    help="with --loop: a block parameter searched in "
                         "[LO, HI] (repeatable)")
    wc.add_argument("--track", default=None, metavar="OUTPUT:REFERENCE",
                    help="with --loop: the tracking pair of the objective")
    wc.add_argument("--tol", type=_positive_float, default=None,
                    help="with --loop: the bound on its final-window max "
                         "|error| [the output's unit]")
    wc.add_argument("--budget", type=_int_at_least(1), required=True,
                    help="evaluations in all")
    wc.add_argument("--seed", type=_int_at_least(0), default=0)
    wc.add_argument("--horizon", type=_positive_float, default=None,
                    help="simulated time per evaluation [s] (default 10; "
                         "AHV 150)")
    wc.add_argument("--dt", type=_positive_float, default=0.01,
                    help="RK4 step [s] (default 0.01)")
    wc.add_argument("--vertices", type=_int_at_least(1), default=64,
                    help="at most this many vertices of the box first "
                         "(default 64: all of up to 6 parameters, else "
                         "drawn from the seed)")
    wc.add_argument("--popsize", type=_int_at_least(5), default=None,
                    help="population of a generation (default 15 per "
                         "parameter)")
    wc.add_argument("--store", required=True, help="SQLite file")
    wc.add_argument("--resume", action="store_true",
                    help="continue the search of --store")
    wc.add_argument("--backend", choices=list(CAMPAIGN_BACKENDS),
                    default="auto", help="the batch path of the "
                                         "evaluations (default auto)")
    wc.add_argument("--json", action="store_true")
    wc.add_argument("--plot", default=None, metavar="FILE.png",
                    help="the search's progress (objective per evaluation "
                         "and the running worst)")


def _worstcase(args):
    from .worstcase import Margin
    if (args.loop is None) == (args.scenario is None):
        raise ValueError("give one of --loop and --scenario")
    if args.scenario is not None:
        return _ahv_worstcase(args)
    if not (args.box and args.track and args.tol):
        raise ValueError("--loop needs --box, --track and --tol")
    track = _tracking(args.track, args.tol)
    return _run_worstcase(args, _loop_campaign(args, [track]),
                          Margin(f"{track.output}_err_max_last", args.tol))


def _ahv_worstcase(args):
    """``iictrl worstcase --scenario ahv-*``."""
    from .studies.campaign import AHVCampaign, _check_campaign
    from .worstcase import Margin
    horizon = 150.0 if args.horizon is None else args.horizon
    _check_campaign(args.scenario, args.budget, args.seed, 1, None, None,
                    horizon, args.spread, 0.01, args.law, None, False,
                    args.start, args.design, args.backend)
    campaign = AHVCampaign(args.scenario, horizon, args.spread, 0.01,
                           args.law, args.start, args.design)
    return _run_worstcase(args, campaign, Margin(
        {"V_err_max_last": 1.0, "h_err_max_last": 10.0}),
        about={"scenario": args.scenario, "design": args.design,
               "start": args.start, "law": args.law})


def _run_worstcase(args, campaign, objective, about=None):
    """Run the search; `about` (scenario, design, ...) goes into the JSON
    and the plot's title."""
    import json
    from .margins import jsonable
    from .worstcase import worst_case
    res = worst_case(args.store, campaign, objective, args.budget,
                     args.seed, vertices=args.vertices,
                     popsize=args.popsize, resume=args.resume,
                     backend=args.backend,
                     progress=False if args.quiet else None)
    res = {**(about or {}), **res}
    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        from .plotting import plot_worst_case
        title = ", ".join(f"{v} {k}" if k == "design" else str(v)
                          for k, v in (about or {}).items()
                          if k in ("scenario", "design", "start"))
        save_figure(plot_worst_case(res, title=title), args.plot, dpi=120)
    if args.json:
        print(json.dumps(jsonable(res), indent=1))
    else:
        w = res["worst"][0]
        print(f"{res['evaluations']} evaluations ({res['phases']}); "
              f"{res['lost']} lost, {res['infeasible']} infeasible")
        print(f"worst margin {w['objective']:.6g} ({w['status']}) at "
              f"{w['draw']}")
    return 1 if res["worst"][0]["objective"] < 0 else 0


def main(argv=None):
    """Entry point of the ``iictrl`` console script.

    Bad input (a malformed option, a missing, unreadable or corrupt file,
    a store of another campaign, an output path that is not a folder)
    gives one line on stderr, ``iictrl <command>: error: ...``, and exit
    code 2, with nothing written; argparse's own errors also exit with 2.
    Ctrl-C gives one line and exit code 130, at any point (while the
    package is imported too: see ``iictrl/__init__.py``).
    """
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("iictrl: interrupted", file=sys.stderr)
        return 130


def _main(argv):
    from .montecarlo import CampaignInterrupted
    from .plants.ahv_trim import TrimError
    parser = build_parser()
    args = parser.parse_args(argv)
    if argv is None:
        # the program itself (not a call from Python): the objects made so
        # far, mostly the imports of python-control, scipy and numba, live
        # to the end, so the garbage collector need not walk them, neither
        # during the run nor at exit, nor in forked workers (measured: the
        # 8-case montecarlo command 3.1 -> 2.7 s, of which 0.4 s was the
        # collection at exit of the command and of its worker)
        gc.freeze()
    _setup_logging(args.quiet)
    run = {"reproduce": _reproduce, "margins": _margins_report,
           "compare": _compare, "montecarlo": _montecarlo,
           "trim": _trim_report, "faults": _faults,
           "worstcase": _worstcase}[args.command]
    import warnings
    from .adaptive import TheoremAssumptionWarning
    try:
        with warnings.catch_warnings():
            # the pure laws the commands compare have σ = 0 on purpose
            # (docs/adaptive-laws.md); the warning is for users' own designs
            warnings.simplefilter("ignore", TheoremAssumptionWarning)
            # --design warned about a history design already
            warnings.filterwarnings("ignore", "design .* is kept as history",
                                    FutureWarning)
            return run(args) or 0
    except CampaignInterrupted as exc:
        print(f"iictrl {args.command}: {exc}", file=sys.stderr)
        return 128 + int(exc.signum)
    except KeyboardInterrupt:
        print(f"iictrl {args.command}: interrupted", file=sys.stderr)
        return 130
    except (TrimError, ValueError, TypeError, OSError) as exc:
        print(f"iictrl {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
