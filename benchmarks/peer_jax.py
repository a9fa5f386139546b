"""Peer benchmark: the Fig. 3 noise ensemble in JAX (diffrax, and a hand-
written RK4 in ``lax.scan``) against iictrl's batched paths.

The loop is the mass-damper-spring study's (σ-modification, Gaussian Δ
sampled every 1 ms and held), written by hand in ``jax.numpy`` below, as a
user of JAX would write it; the ensemble runs over seeds with ``vmap``, on
one core (``XLA_FLAGS`` below), RK4 with the study's 0.25 ms step over the
horizon. iictrl runs the same ensemble with ``simulate_batch`` on the loop
of :func:`iictrl.studies.mds.mds_closed_loop`, on the numba backend (its
compiled RK4: the default, which integrates each thread's cases in
lockstep from 16 cases a thread, and ``lockstep=False``, one case after
another; threads over cases) and on the numpy backend. Every path
reports the median over seeds of the RMS tracking error x1 − x_d for
t >= 5 s, so that the accuracy is compared beside the time.

The noise lookup differs in one detail: iictrl's RK4 and the ``lax.scan``
RK4 hold the sample of interval k over all stages of the steps in it;
diffrax evaluates the vector field at times only, so the last stage of the
last step of an interval (at its end) reads the next sample.

Needs the benchmark-only extra ``pip install -e '.[peer]'`` (jax, diffrax);
never a dependency of the package. Usage::

    python benchmarks/peer_jax.py [--seeds 20 200] [--horizon 30] [--json]
"""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1"
                      " --xla_cpu_multi_thread_eigen=false "
                      "intra_op_parallelism_threads=1")

import argparse            # noqa: E402
import json                # noqa: E402
import time                # noqa: E402

import numpy as np         # noqa: E402

import iictrl              # noqa: E402
from iictrl.studies.mds import (MDSSettings, mds_closed_loop,  # noqa: E402
                                mds_noise)

S = MDSSettings()
DT = 2.5e-4                # the study's RK4 step [s]
SETTLE = 5.0               # the metric starts here [s]


def _jax_rhs(jnp):
    """The whole loop's right-hand side, by hand (state order of
    mds_closed_loop: x_d, ẋ_d, θ̂ (4), ξ1, ξ2, x2_c, ẋ2_c, u_c, u̇_c, x1,
    x2)."""
    w0, z0, k1, k2 = S.prefilter_omega, S.prefilter_zeta, S.k1, S.k2
    r, sigma = jnp.array(S.r), jnp.array(S.sigma)
    theta_c = jnp.array(S.theta_c)
    wx, zx, lx, rx = S.x2_omega, S.x2_zeta, S.x2_limit, S.x2_rate
    wu, zu, lu, ru = S.u_omega, S.u_zeta, S.u_limit, S.u_rate
    m, kp, kv, d, ref = S.m, S.k_p, S.k_v, S.d, S.reference

    def rhs(s, Delta):
        xd, xd_dot = s[0], s[1]
        th = s[2:6]
        xi1, xi2, x2c, x2c_dot, uc, uc_dot, x1, x2 = s[6:14]
        xt1 = x1 - xd
        xb1 = xt1 - xi1
        x2cd = -k1 * xt1 + xd_dot
        xt2 = x2 - x2c
        xb2 = xt2 - xi2
        Phi = jnp.array([-x1, -x2, 1.0, uc])
        est = th + r * Phi * xb2
        g2 = est[3]
        ucd = (-k2 * xt2 - est[0] * Phi[0] - est[1] * Phi[1] - est[2]
               + x2c_dot - xb1) / g2
        th_dot = r * Phi * (k2 * xb2 + xb1) - r * sigma * (est - theta_c)
        rate_x = jnp.clip(wx / (2 * zx) * (jnp.clip(x2cd, -lx, lx) - x2c),
                          -rx, rx)
        rate_u = jnp.clip(wu / (2 * zu) * (jnp.clip(ucd, -lu, lu) - uc),
                          -ru, ru)
        return jnp.concatenate([
            jnp.array([xd_dot, w0 ** 2 * (ref - xd) - 2 * z0 * w0 * xd_dot]),
            th_dot,
            jnp.array([-k1 * xi1 + (x2c - x2cd + xi2),
                       -k2 * xi2 + g2 * (uc - ucd),
                       x2c_dot, 2 * zx * wx * (rate_x - x2c_dot),
                       uc_dot, 2 * zu * wu * (rate_u - uc_dot),
                       x2, (uc + d - kp * x1 - kv * x2 + Delta) / m])])
    return rhs


def _rms(t, x1, xd):
    keep = t >= SETTLE
    return float(np.sqrt(np.mean((x1[keep] - xd[keep]) ** 2)))


def _timed_jax(run, D):
    """Wall time of the second call (the first compiles for this shape)."""
    run(D).block_until_ready()
    t0 = time.perf_counter()
    out = np.asarray(run(D).block_until_ready())
    return time.perf_counter() - t0, out


def jax_scan(D, x0, T):
    """Hand-written RK4 in lax.scan (4 steps per noise sample), vmapped."""
    import jax
    import jax.numpy as jnp
    jax.config.update("jax_enable_x64", True)
    rhs = _jax_rhs(jnp)
    sub = int(round(S.noise_dt / DT))

    def one(Dc):
        def interval(s, d):
            def step(_, s):
                k1 = rhs(s, d)
                k2 = rhs(s + DT / 2 * k1, d)
                k3 = rhs(s + DT / 2 * k2, d)
                k4 = rhs(s + DT * k3, d)
                return s + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            s = jax.lax.fori_loop(0, sub, step, s)
            return s, jnp.array([s[12], s[0]])
        _, out = jax.lax.scan(interval, jnp.asarray(x0), Dc[:-1])
        return out
    wall, out = _timed_jax(jax.jit(jax.vmap(one)), jnp.asarray(D))
    rms = [_rms(T[1:], o[:, 0], o[:, 1]) for o in out]
    return wall, rms


def jax_diffrax(D, x0, T):
    """diffrax.diffeqsolve, classic RK4 as a Butcher tableau, constant
    0.25 ms steps, saved on the 1 ms grid, vmapped over the seeds."""
    import jax
    import jax.numpy as jnp
    import diffrax
    jax.config.update("jax_enable_x64", True)
    rhs = _jax_rhs(jnp)

    class RK4(diffrax.AbstractERK):
        tableau = diffrax.ButcherTableau(
            c=np.array([0.5, 0.5, 1.0]),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.zeros(4),
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]),
                     np.array([0.0, 0.0, 1.0])))
        interpolation_cls = \
            diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms):
            return 4

    n = len(T)

    def field(t, s, Dc):
        k = jnp.clip(jnp.floor(t / S.noise_dt).astype(int), 0, n - 1)
        return rhs(s, Dc[k])

    def one(Dc):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(field), RK4(), T[0], T[-1], DT, jnp.asarray(x0),
            args=Dc, saveat=diffrax.SaveAt(ts=jnp.asarray(T)),
            stepsize_controller=diffrax.ConstantStepSize(),
            max_steps=int(round((T[-1] - T[0]) / DT)) + 8)
        return jnp.stack([sol.ys[:, 12], sol.ys[:, 0]], axis=1)
    wall, out = _timed_jax(jax.jit(jax.vmap(one)), jnp.asarray(D))
    rms = [_rms(T, o[:, 0], o[:, 1]) for o in out]
    return wall, rms


def iictrl_batch(D, x0, T, backend, threads, lockstep=None):
    sys_ = mds_closed_loop("sigma", S)
    cs = iictrl.compile_system(sys_, backend=backend)
    kw = ({"threads": threads, "lockstep": lockstep} if backend == "numba"
          else {})
    iictrl.simulate_batch(cs, T[:41], {"r": S.reference,
                                       "Delta": D[:, :41]},
                          x0, dt=DT, record_states=False,
                          outputs=["x1", "x_d"], **kw)     # builds, compiles
    t0 = time.perf_counter()
    res = iictrl.simulate_batch(cs, T, {"r": S.reference, "Delta": D}, x0,
                                dt=DT, record_states=False,
                                outputs=["x1", "x_d"], **kw)
    wall = time.perf_counter() - t0
    i1, id_ = res.output_labels.index("x1"), res.output_labels.index("x_d")
    rms = [_rms(T, res.outputs[c, i1], res.outputs[c, id_])
           for c in range(len(D))]
    return wall, rms


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[20, 200])
    ap.add_argument("--horizon", type=float, default=S.horizon)
    ap.add_argument("--numpy-max", type=int, default=20,
                    help="largest ensemble also run on the numpy backend")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    x0 = iictrl.initial_state(mds_closed_loop("sigma", S))
    report = {"horizon_s": args.horizon, "dt_s": DT, "ensembles": []}
    for n in args.seeds:
        T, _ = mds_noise(0, S, horizon=args.horizon)
        D = np.stack([mds_noise(seed, S, horizon=args.horizon)[1]
                      for seed in range(n)])
        row = {"seeds": n}
        paths = [("jax_lax_scan_rk4", lambda: jax_scan(D, x0, T)),
                 ("diffrax_rk4", lambda: jax_diffrax(D, x0, T)),
                 ("iictrl_numba_1_thread",
                  lambda: iictrl_batch(D, x0, T, "numba", 1)),
                 ("iictrl_numba_1_thread_case_by_case",
                  lambda: iictrl_batch(D, x0, T, "numba", 1, False)),
                 ("iictrl_numba_2_threads",
                  lambda: iictrl_batch(D, x0, T, "numba", 2))]
        if n <= args.numpy_max:
            paths.append(("iictrl_numpy",
                          lambda: iictrl_batch(D, x0, T, "numpy", None)))
        for name, fn in paths:
            wall, rms = fn()
            row[name] = {"wall_s": wall, "per_case_s": wall / n,
                         "median_rms_error_m": float(np.median(rms))}
        base = row["diffrax_rk4"]["per_case_s"]
        for name, _ in paths:
            row[name]["vs_diffrax"] = row[name]["per_case_s"] / base
        report["ensembles"].append(row)
        if not args.json:
            print(f"{n} seeds, {args.horizon:g} s, RK4 at {DT * 1e3:g} ms:")
            for name, _ in paths:
                r = row[name]
                print(f"  {name:35s} {r['per_case_s']:8.4f} s/case  "
                      f"{r['vs_diffrax']:6.2f}x diffrax  median RMS "
                      f"{r['median_rms_error_m']:.7g} m")
    if args.json:
        print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
