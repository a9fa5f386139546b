"""Benchmarks of the compiled and batched paths (issue 6), side by side.

Measured in one run, medians of --repeat:

1. Fig. 5 single run (AHV, 150 s, RK45 rtol 1e-7, atol 1e-9):
   ``control.input_output_response`` on iictrl's loop against
   ``iictrl.simulate`` on the compiled loop (numpy backend, and the numba
   backend of :mod:`iictrl.backends.fused`), with the same solver and
   tolerances.
   The numpy backend takes the same steps; the table gives the largest
   output difference relative to each signal's range, and each path's
   error against a reference run at 1000x tighter tolerances (equal
   accuracy). The numba build is timed from warm caches and, in a fresh
   process, from empty ones. Then, in fresh processes (medians of
   --repeat): the build and first run from numba's on-disk cache, and from
   the ahead-of-time module (``compile_system(..., ahead_of_time=True)``,
   :mod:`iictrl.backends.aot`), whose run is checked equal to the
   just-in-time run.
2. Fig. 3 noise run (MDS, one seed, --fig3-horizon seconds, Δ held over
   1 ms): ``iictrl.simulate(hold='zoh')`` on the loop and on the compiled
   loop, the batched RK4 path for one case, and the hand-written
   monolithic right-hand side (the floor, from ``bench_mds_fig3.py``);
   also the numba backend.
3. Throughput on the Fig. 5 manoeuvre with ±40 % ΔC draws. The sequential
   baseline is ``input_output_response``, measured on --sequential runs and
   scaled to one case. Against it, one batch of --batch cases through
   ``simulate_batch``, RK4 at 0.01 s. Cases whose loop is lost stop early
   in both.
   The numba backend runs the Fig. 5 run in compiled code (RK45 of
   :mod:`iictrl.backends.integrators`), shown beside scipy stepping the same
   compiled right-hand side; the throughput part adds a numba batch of
   --numba-batch cases on one thread, in lockstep and case by case.
4. Optionally (--campaign-n N [N ...]), the wall time of N-case campaigns
   with local processes (--workers), numpy batches against numba batches:
   ``run_campaign`` in this process, and the whole command in a new one
   (start-up included), with its peak memory.
5. A user's block (``iictrl.fast_nlsys``) against iictrl's block of the
   same equations (the MDS plant in the Fig. 2 loop): µs per right-hand
   side inside the compiled RK45 (--user-horizon seconds).

Usage::

    python benchmarks/run.py [--repeat 3] [--sequential 5] [--batch 1000]
                             [--campaign-n 8 1000] [--json FILE]
"""

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import warnings

import numpy as np
import control as ct

import iictrl
from iictrl.studies.campaign import _RECORDED, _setup, draw_uncertainty, \
    run_campaign
from iictrl.backends.compiled import compile_system, simulate_batch
from iictrl.backends.fused import FusedSystem
from iictrl.simulation import input_array
from iictrl.studies import ahv as study
from iictrl.studies.mds import MDSSettings, mds_closed_loop, mds_noise

sys.path.insert(0, os.path.dirname(__file__))
from bench_mds_fig3 import _monolithic_rhs, _timed  # noqa: E402

warnings.simplefilter("ignore")


def _median(fn, repeat):
    """Median wall time of `repeat` calls, and the last result."""
    med, _, out = _timed(fn, repeat)
    return med, out


def _rel(a, b):
    rng = np.ptp(b, axis=1)[:, None]
    return float(np.max(np.abs(a - b) / np.where(rng > 0, rng, 1.0)))


# a fresh process: the seconds of compile_system(backend='numba') and of
# the first Fig. 5 run after it (the loop and its inputs are made before
# the clock starts; numba is not imported until compile_system)
_FRESH = """
import sys, time, warnings
warnings.simplefilter("ignore")
import numpy as np, iictrl
from iictrl.backends.compiled import compile_system
from iictrl.studies import ahv as study
s = study.AHVSettings()
sys_ = study.ahv_closed_loop("sigma", s)
x0, _ = study.ahv_initial_state(sys_, s)
T = np.arange(0, s.horizon + 1e-9, 0.05)
U = {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh}
assert "numba" not in sys.modules
t0 = time.perf_counter()
fast = compile_system(sys_, backend="numba",
                      ahead_of_time=sys.argv[1] == "aot")
t1 = time.perf_counter()
iictrl.simulate(fast, T, U, x0, rtol=s.rtol, atol=s.atol)
print(t1 - t0, time.perf_counter() - t1)
"""


def _fresh(form, env=None):
    """(build, first run) seconds of the fused Fig. 5 loop in a fresh
    process: `form` 'jit' (numba's on-disk cache) or 'aot' (the
    ahead-of-time module)."""
    import subprocess
    out = subprocess.run([sys.executable, "-c", _FRESH, form], env=env,
                         capture_output=True, text=True, check=True)
    build, run = map(float, out.stdout.split()[-2:])
    return build, run


def _cold(form):
    """(build, first run) seconds of the fused Fig. 5 loop with empty
    numba and iictrl caches (a fresh process; the first run compiles the
    just-in-time integrator)."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp, IICTRL_CACHE_DIR=tmp)
        return _fresh(form, env)


def _fresh_medians(form, repeat):
    """Medians over `repeat` fresh processes with warm caches: build, first
    run, and the two together."""
    runs = [_fresh(form) for _ in range(repeat)]
    return tuple(statistics.median(v) for v in
                 ([b for b, _ in runs], [r for _, r in runs],
                  [b + r for b, r in runs]))


def fig5_single(repeat):
    s = study.AHVSettings()
    sys_ = study.ahv_closed_loop("sigma", s)
    x0, _ = study.ahv_initial_state(sys_, s)
    T = np.arange(0, s.horizon + 1e-9, 0.05)
    U = {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh}
    Uarr = input_array(sys_, T, U)
    cs = compile_system(sys_)
    t0 = time.perf_counter()
    fused = compile_system(sys_, backend="numba")
    warm_build = time.perf_counter() - t0
    t_io, r_io = _median(lambda: ct.input_output_response(
        sys_, T, Uarr, x0, solve_ivp_kwargs=dict(rtol=s.rtol,
                                                 atol=s.atol)), repeat)
    t_c, r_c = _median(lambda: iictrl.simulate(cs, T, U, x0, rtol=s.rtol,
                                               atol=s.atol), repeat)
    t_f, r_f = _median(lambda: iictrl.simulate(fused, T, U, x0, rtol=s.rtol,
                                               atol=s.atol), repeat)
    # the same fused right-hand side stepped by scipy's RK45 (the numba
    # backend before the compiled integrator)
    compiled_run = FusedSystem._run_rk45
    FusedSystem._run_rk45 = None
    try:
        t_fs, r_fs = _median(lambda: iictrl.simulate(
            fused, T, U, x0, rtol=s.rtol, atol=s.atol), repeat)
    finally:
        FusedSystem._run_rk45 = compiled_run
    stats = fused._run_rk45(T, Uarr, np.full((fused.nstates, len(T)),
                                             np.nan), "linear", s.rtol,
                            s.atol, np.inf, x0=x0)
    # accuracy: each run against a reference 1000x tighter (numba path)
    ref = iictrl.simulate(fused, T, U, x0, rtol=s.rtol * 1e-3,
                          atol=s.atol * 1e-3)
    # the ahead-of-time module (built here if the cache lacks it)
    aot = compile_system(sys_, backend="numba", ahead_of_time=True)
    t_a, r_a = _median(lambda: iictrl.simulate(aot, T, U, x0, rtol=s.rtol,
                                               atol=s.atol), repeat)
    fresh = {form: _fresh_medians(form, repeat) for form in ("jit", "aot")}
    cold = {form: _cold(form) for form in ("jit", "aot")}
    return {"input_output_response_s": t_io, "compiled_s": t_c,
            "numba_s": t_f, "numba_scipy_stepping_s": t_fs,
            "numba_rhs_calls": stats["nfev"],
            "numba_us_per_rhs": 1e6 * t_f / stats["nfev"],
            "speedup_numba_scipy_stepping": t_io / t_fs,
            "numba_build_cached_s": warm_build,
            "numba_build_cold_s": cold["jit"][0],
            "numba_first_run_cold_s": cold["jit"][1],
            "aot_build_cold_s": cold["aot"][0],
            "aot_s": t_a,
            "aot_equals_numba": bool(np.array_equal(r_a.states, r_f.states)),
            "fresh_process": {
                form: {"build_s": b, "first_run_s": r, "total_s": tot,
                       "speedup": t_io / tot}
                for form, (b, r, tot) in fresh.items()},
            "speedup": t_io / t_c, "speedup_numba": t_io / t_f,
            "speedup_numba_incl_cached_build": t_io / (t_f + warm_build),
            # the cold first run is the run itself (and the integrator's
            # compilation)
            "speedup_numba_incl_cold_build": t_io / (
                cold["jit"][0] + cold["jit"][1]),
            "max_rel_difference": _rel(r_c.outputs, r_io.outputs),
            "max_rel_difference_numba": _rel(r_f.outputs, r_io.outputs),
            "max_rel_difference_numba_vs_scipy_stepping": _rel(
                r_f.outputs, r_fs.outputs),
            "error_vs_reference": {
                "input_output_response": _rel(r_io.outputs, ref.outputs),
                "compiled": _rel(r_c.outputs, ref.outputs),
                "numba": _rel(r_f.outputs, ref.outputs)}}


def fig3_noise(repeat, horizon):
    import scipy.integrate as si
    from iictrl.simulation import _integrate
    S = MDSSettings()
    T, D = mds_noise(0, S, horizon=horizon)
    U = {"r": S.reference, "Delta": D}
    sys_ = mds_closed_loop("sigma", S)
    cs = compile_system(sys_)
    x0 = iictrl.initial_state(sys_)
    out = {}
    out["simulate_zoh_s"], r0 = _median(lambda: iictrl.simulate(
        sys_, T, U, hold="zoh", rtol=S.rtol, atol=S.atol), repeat)
    out["compiled_zoh_s"], r1 = _median(lambda: iictrl.simulate(
        cs, T, U, hold="zoh", rtol=S.rtol, atol=S.atol), repeat)
    fused = compile_system(sys_, backend="numba")
    out["numba_zoh_s"], r3 = _median(lambda: iictrl.simulate(
        fused, T, U, hold="zoh", rtol=S.rtol, atol=S.atol), repeat)
    out["batch_rk4_one_case_s"], r2 = _median(lambda: simulate_batch(
        cs, T, U, x0, dt=2.5e-4), repeat)
    rhs = _monolithic_rhs(None)

    def mono():
        X = np.empty((len(x0), len(T)))
        X[:, 0] = x0
        h = None
        for k in range(len(T) - 1):
            fun = lambda t, x, d=D[k]: rhs(t, x, d)  # noqa: E731
            seg, h = _integrate(fun, T[k:k + 2], X[:, k], si.RK45, S.rtol,
                                S.atol, np.inf, "mono", first_step=h,
                                return_step=True)
            X[:, k + 1] = seg[:, -1]
        return X
    out["monolithic_zoh_s"], _ = _median(mono, repeat)
    out["compiled_vs_simulate"] = out["simulate_zoh_s"] / out[
        "compiled_zoh_s"]
    out["compiled_vs_monolithic"] = out["compiled_zoh_s"] / out[
        "monolithic_zoh_s"]
    out["numba_vs_simulate"] = out["simulate_zoh_s"] / out["numba_zoh_s"]
    out["numba_vs_monolithic"] = out["numba_zoh_s"] / out[
        "monolithic_zoh_s"]
    out["max_rel_difference_compiled"] = _rel(r1.outputs, r0.outputs)
    out["max_rel_difference_numba"] = _rel(r3.outputs, r0.outputs)
    out["max_rel_difference_rk4"] = _rel(r2.outputs[0], r0.outputs)
    out["horizon_s"] = horizon
    return out


def throughput(sequential, batch, numba_batch=16):
    s, sys_, cs, x0, T, _, base = _setup("ahv-fig5", 150.0)
    U = {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh}
    Uarr = input_array(sys_, T, U)
    times, ok = [], 0
    for c in range(sequential):
        p = base.with_uncertainty(draw_uncertainty(0, c))
        t0 = time.perf_counter()
        try:
            ct.input_output_response(sys_, T, Uarr, x0, params={"ahv": p},
                                     solve_ivp_kwargs=dict(rtol=s.rtol,
                                                           atol=s.atol))
            ok += 1
        except iictrl.IictrlError:
            pass
        times.append(time.perf_counter() - t0)
    draws = [draw_uncertainty(0, c) for c in range(batch)]
    t0 = time.perf_counter()
    res = simulate_batch(cs, T, U, x0, n=batch, dt=0.01,
                         record_states=False, outputs=_RECORDED, params={
                             "ahv": {"ahv": base.with_uncertainty_batch(
                                 draws)}})
    t_batch = time.perf_counter() - t0
    fused = compile_system(sys_, backend="numba")
    nb = min(batch, numba_batch)
    kw = dict(n=nb, dt=0.01, record_states=False, outputs=_RECORDED,
              threads=1, params={"ahv": {"ahv": base.with_uncertainty_batch(
                  draws[:nb])}})
    simulate_batch(fused, T[:3], U, x0, lockstep=True, **kw)  # build
    numba = {}
    for name, lockstep in (("lockstep", True), ("case_by_case", False)):
        t0 = time.perf_counter()
        numba[name] = simulate_batch(fused, T, U, x0, lockstep=lockstep,
                                     **kw)
        numba[name + "_wall_s"] = time.perf_counter() - t0
    res_nb = numba["lockstep"]
    t_nb = numba["lockstep_wall_s"]
    per_seq = float(np.mean(times))
    per_batch = t_batch / batch
    return {"sequential_runs": sequential, "sequential_ok": ok,
            "sequential_per_case_s": per_seq,
            "sequential_median_s": statistics.median(times),
            "batch_cases": batch,
            "batch_ok": res.status.count("ok"),
            "batch_wall_s": t_batch, "batch_per_case_s": per_batch,
            "throughput_ratio": per_seq / per_batch,
            "numba_batch_cases": nb, "numba_batch_wall_s": t_nb,
            "numba_batch_ok": res_nb.status.count("ok"),
            "numba_batch_per_case_s": t_nb / nb,
            "numba_case_by_case_per_case_s": numba["case_by_case_wall_s"] / nb,
            "numba_lockstep_speedup": numba["case_by_case_wall_s"] / t_nb,
            "numba_lockstep_identical": bool(np.array_equal(
                res_nb.outputs, numba["case_by_case"].outputs,
                equal_nan=True)),
            "numba_batch_statuses_equal": res_nb.status == res.status[:nb]}


#: Runs ``python ARGS...`` (argv after -c) and prints the largest resident
#: set of it and its children [KiB].
_PEAK = ("import resource, subprocess, sys; "
         "subprocess.run([sys.executable] + sys.argv[1:], check=True, "
         "stdout=subprocess.DEVNULL); "
         "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")


def campaign(n, workers):
    """The campaign on both batch paths, side by side: the wall time of
    run_campaign, and of the whole command ``iictrl -q montecarlo`` in a
    new process (start-up and imports included), with the peak resident
    memory of that process tree."""
    import subprocess
    out = {"cases": n, "workers": workers}
    for backend in ("numpy", "numba"):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = run_campaign(os.path.join(tmp, "c.sqlite"), n=n, seed=0,
                               workers=workers, progress=False,
                               backend=backend)
            wall = time.perf_counter() - t0
            # in a wrapper process of its own, whose children are only the
            # command and its workers: their largest resident set [KiB]
            t0 = time.perf_counter()
            peak = subprocess.run(
                [sys.executable, "-c", _PEAK, "-m", "iictrl", "-q",
                 "montecarlo", "--backend", backend, "--n", str(n),
                 "--workers", str(workers), "--store",
                 os.path.join(tmp, "cli.sqlite")], check=True,
                capture_output=True, text=True).stdout.split()[-1]
            cli = time.perf_counter() - t0
        out[backend] = {"wall_s": wall, "status": res["status"],
                        "command_wall_s": cli,
                        "command_peak_rss_mb": int(peak) / 1024}
    out["numpy_over_numba"] = out["numpy"]["wall_s"] / out["numba"]["wall_s"]
    return out


def _user_msd(t, x, u, p):
    """The MDS plant of eq. (30) as a user would write it for
    iictrl.fast_nlsys."""
    return np.array([x[1], (u[0] + p.d - p.k_p * x[0] - p.k_v * x[1]
                            + u[1]) / p.m])


def _user_msd_out(t, x, u, p, out=None):
    """The same, writing into the buffer the numba backend passes."""
    dx = np.empty(2) if out is None else out
    dx[0] = x[1]
    dx[1] = (u[0] + p.d - p.k_p * x[0] - p.k_v * x[1] + u[1]) / p.m
    return dx


def user_block(horizon):
    """Per right-hand-side call inside the compiled integrator: the Fig. 2
    loop with iictrl's MDS plant against the same loop with the plant
    written by a user (iictrl.fast_nlsys, parameters by name), returning
    a new array and writing into ``out``."""
    import dataclasses
    S = dataclasses.replace(MDSSettings(), horizon=horizon)
    own = mds_closed_loop("sigma", S)
    plant = next(b for b in own.syslist if b.name == "mds")
    loops = [("iictrl_block", own)]
    for name, fun in (("user_block", _user_msd),
                      ("user_block_out", _user_msd_out)):
        user = iictrl.fast_nlsys(
            fun, None, states=list(plant.state_labels),
            inputs=list(plant.input_labels), name="mds",
            params={k: plant.params[k] for k in ("m", "k_p", "k_v", "d")})
        loops.append((name, iictrl.closed_loop(
            [user if b.name == "mds" else b for b in own.syslist],
            aliases={"mds.u": "u_c"}, inputs=["r", "Delta"],
            defaults={"Delta": 0.0})))
    T = np.linspace(0, horizon, int(horizon * 10) + 1)
    out = {}
    for name, loop in loops:
        fused = compile_system(loop, backend="numba")
        Uarr = input_array(loop, T, {"r": S.reference, "Delta": 0.0})
        x0 = iictrl.initial_state(loop)

        def run():
            X = np.full((fused.nstates, len(T)), np.nan)
            return fused._run_rk45(T, Uarr, X, "linear", S.rtol, S.atol,
                                   np.inf, x0=x0)
        t, stats = _median(run, 5)
        out[name] = {"run_s": t, "rhs_calls": stats["nfev"],
                     "us_per_rhs": 1e6 * t / stats["nfev"]}
    for name in ("user_block", "user_block_out"):
        out[f"ratio_{name}_over_iictrl"] = (
            out[name]["us_per_rhs"] / out["iictrl_block"]["us_per_rhs"])
    out["ratio_user_over_iictrl"] = out["ratio_user_block_over_iictrl"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sequential", type=int, default=5)
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--fig3-horizon", type=float, default=3.0)
    ap.add_argument("--campaign-n", type=int, nargs="*", default=[],
                    help="campaign sizes to time (e.g. 8 1000)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--numba-batch", type=int, default=64,
                    help="cases of the numba batch in the throughput part")
    ap.add_argument("--user-horizon", type=float, default=300.0)
    ap.add_argument("--skip", default="", help="comma list of parts to "
                    "skip: fig5,fig3,throughput,user")
    ap.add_argument("--json", default=None, metavar="FILE")
    args = ap.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    out = {"repeat": args.repeat, "machine_cpus": os.cpu_count()}
    if "fig5" not in skip:
        out["fig5_single"] = fig5_single(args.repeat)
        f = out["fig5_single"]
        print(f"Fig. 5 single run: input_output_response "
              f"{f['input_output_response_s']:.2f} s, compiled "
              f"{f['compiled_s']:.2f} s, speed-up {f['speedup']:.2f}x "
              f"(max output difference {f['max_rel_difference']:.1e} of "
              f"range)", flush=True)
        e = f["error_vs_reference"]
        print(f"  numba backend, scipy stepping: "
              f"{f['numba_scipy_stepping_s']:.2f} s "
              f"({f['speedup_numba_scipy_stepping']:.1f}x); compiled RK45: "
              f"{f['numba_rhs_calls']} right-hand sides at "
              f"{f['numba_us_per_rhs']:.2f} µs, outputs within "
              f"{f['max_rel_difference_numba_vs_scipy_stepping']:.1e} of "
              f"range of scipy stepping", flush=True)
        print(f"  numba backend {f['numba_s']:.2f} s: "
              f"{f['speedup_numba']:.1f}x"
              f" ({f['speedup_numba_incl_cached_build']:.1f}x with the cached"
              f" build of {f['numba_build_cached_s']:.2f} s, "
              f"{f['speedup_numba_incl_cold_build']:.1f}x with a cold build "
              f"of {f['numba_build_cold_s']:.1f} s and first run of "
              f"{f['numba_first_run_cold_s']:.1f} s); error against a 1000x "
              f"tighter reference: input_output_response "
              f"{e['input_output_response']:.1e}, compiled "
              f"{e['compiled']:.1e}, numba {e['numba']:.1e} of range",
              flush=True)
        for form, label in (("jit", "numba's on-disk cache"),
                            ("aot", "the ahead-of-time module")):
            fp = f["fresh_process"][form]
            print(f"  a fresh process, {label}: build {fp['build_s']:.3f} s "
                  f"+ first run {fp['first_run_s']:.3f} s = "
                  f"{fp['total_s']:.3f} s: {fp['speedup']:.1f}x "
                  f"input_output_response", flush=True)
        print(f"  ahead-of-time run {f['aot_s']:.3f} s, states equal to the "
              f"numba run's: {f['aot_equals_numba']}; its cold build "
              f"{f['aot_build_cold_s']:.1f} s", flush=True)
    if "fig3" not in skip:
        out["fig3_noise"] = f = fig3_noise(args.repeat, args.fig3_horizon)
        print(f"Fig. 3 noise run ({f['horizon_s']:g} s): simulate "
              f"{f['simulate_zoh_s']:.2f} s, compiled "
              f"{f['compiled_zoh_s']:.2f} s "
              f"({f['compiled_vs_simulate']:.2f}x), numba "
              f"{f['numba_zoh_s']:.2f} s ({f['numba_vs_simulate']:.2f}x), "
              f"batch RK4 one case "
              f"{f['batch_rk4_one_case_s']:.2f} s, monolithic floor "
              f"{f['monolithic_zoh_s']:.2f} s (compiled/monolithic "
              f"{f['compiled_vs_monolithic']:.2f})", flush=True)
    if "throughput" not in skip:
        out["throughput"] = f = throughput(args.sequential, args.batch,
                                           args.numba_batch)
        print(f"Throughput, Fig. 5 with ±40 % ΔC: sequential "
              f"input_output_response {f['sequential_per_case_s']:.2f} s per "
              f"case ({f['sequential_runs']} runs, {f['sequential_ok']} "
              f"kept the loop); batch of {f['batch_cases']} in "
              f"{f['batch_wall_s']:.1f} s = {f['batch_per_case_s']:.3f} s "
              f"per case; ratio {f['throughput_ratio']:.0f}x; numba batch "
              f"of {f['numba_batch_cases']} on one thread in lockstep "
              f"{f['numba_batch_wall_s']:.1f} s = "
              f"{f['numba_batch_per_case_s']:.3f} s per case, case by case "
              f"{f['numba_case_by_case_per_case_s']:.3f} s per case "
              f"({f['numba_lockstep_speedup']:.2f}x; identical: "
              f"{f['numba_lockstep_identical']})", flush=True)
    for n in args.campaign_n:
        out.setdefault("campaign", []).append(campaign(n, args.workers))
        f = out["campaign"][-1]
        print(f"Campaign of {f['cases']} cases, {f['workers']} workers: "
              f"numpy batches {f['numpy']['wall_s']:.1f} s wall, numba "
              f"batches {f['numba']['wall_s']:.1f} s "
              f"({f['numpy_over_numba']:.1f}x); the whole command "
              f"(start-up included): numpy "
              f"{f['numpy']['command_wall_s']:.1f} s, numba "
              f"{f['numba']['command_wall_s']:.1f} s, peak memory "
              f"{f['numba']['command_peak_rss_mb']:.0f} MB", flush=True)
    if "user" not in skip:
        out["user_block"] = f = user_block(args.user_horizon)
        print(f"User block (fast_nlsys) against iictrl's block, Fig. 2 "
              f"loop, compiled RK45: {f['user_block']['us_per_rhs']:.2f} "
              f"(returning an array; "
              f"{f['user_block_out']['us_per_rhs']:.2f} writing into out) "
              f"against {f['iictrl_block']['us_per_rhs']:.2f} µs per "
              f"right-hand side ({f['ratio_user_over_iictrl']:.2f}x, "
              f"{f['ratio_user_block_out_over_iictrl']:.2f}x)", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return out


if __name__ == "__main__":
    main()
