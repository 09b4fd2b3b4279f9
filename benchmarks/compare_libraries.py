"""smasense's filters side by side with the exact Kalman filter, filterpy and `particles`.

Run:  pip install -e '.[bench]'          # filterpy, a benchmark-only dependency
      python benchmarks/compare_libraries.py [--skip-particles] [--seeds 200] [--json]

1. Linear-Gaussian model: smasense's EKF and UKF against the exact Kalman filter (means,
   covariances, log-likelihood; they must agree to 1e-9).
2. Nonlinear toy model (a pendulum observed through sin θ): smasense's EKF and UKF against
   filterpy's ExtendedKalmanFilter and UnscentedKalmanFilter with the same Jacobians and
   sigma points. filterpy predicts the measurement from the propagated sigma points;
   smasense's UKF does the same with ``redraw=False``. Its default redraws them around the
   predicted moments, so that the process noise enters the measurement prediction: only
   that variant is the exact Kalman filter on a linear model (section 1), and the table
   reports how far it is from filterpy's on the nonlinear one.
3. Particle filter log-likelihood on the linear-Gaussian model against the Kalman value,
   over ``--seeds`` seeds: the difference of the mean from the Kalman value, in standard
   errors.
4. Bootstrap PF on the `particles` library's Gordon et al. (1993) model (its
   ``Gordon_etal`` defaults), the same data for both: the mean log-likelihood of each over
   ``--seeds`` seeds, their difference in standard errors, and the time per step.
   ``particles`` pins numpy below 2, so it runs in an environment of its own that this
   script creates once under ``benchmarks/.envs/particles`` (needs pip access to PyPI).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
import venv
from pathlib import Path

import numpy as np

from smasense.estimators.gaussian import ekf_filter, kalman_filter, ukf_filter
from smasense.estimators.particle import BootstrapFilter
from smasense.estimators.toymodels import M0, P0, A, H, Q, R, simulate_linear

HERE = Path(__file__).resolve().parent
PARTICLES_ENV = HERE / ".envs" / "particles"
PARTICLES_REQUIREMENTS = ["particles==0.4", "numpy<2", "scipy<1.14"]

# -- 1, 3: linear-Gaussian (smasense.estimators.toymodels) -----------------------------
def compare_linear(ys) -> dict:
    km, kp, kll = kalman_filter(A, Q, H, R, M0, P0, ys)
    out = {}
    em, ep, ell = ekf_filter(lambda x, u: A @ x, lambda x: H @ x, Q, R, M0, P0, ys,
                             fd_steps=[1e-3, 1e-3])
    um, up, ull = ukf_filter(lambda x, u: A @ x, lambda x: H @ x, Q, R, M0, P0, ys)
    for name, (m, p, ll) in {"ekf": (em, ep, ell), "ukf": (um, up, ull)}.items():
        out[name] = {"max_mean_diff": float(np.max(np.abs(m - km))),
                     "max_cov_diff": float(np.max(np.abs(p - kp))),
                     "loglik_diff": float(abs(ll - kll))}
    return out


def linear_particle_logliks(ys, seeds: int, n_particles: int) -> tuple[list[float], float]:
    chol_p0, chol_q = np.linalg.cholesky(P0), np.linalg.cholesky(Q)

    def transition(x, t, rng):
        return x @ A.T + rng.standard_normal(x.shape) @ chol_q.T

    def initial(rng, n):  # the first measurement is of x_1 = A x_0 + w
        return transition(M0 + rng.standard_normal((n, 2)) @ chol_p0.T, 0, rng)

    def loglik(x, y, t):
        r = y[0] - x @ H[0]
        return -0.5 * (r * r / R[0, 0] + math.log(2 * math.pi * R[0, 0]))

    lls = []
    t0 = time.perf_counter()
    for seed in range(seeds):
        pf = BootstrapFilter(initial, transition, loglik, ys, n_particles=n_particles,
                             seed=seed)
        for _ in pf:
            pass
        lls.append(pf.total_loglik)
    per_step = (time.perf_counter() - t0) / (seeds * len(ys))
    return lls, per_step


# -- 2: nonlinear toy (pendulum) --------------------------------------------------------
DT, G = 0.05, 9.81
QP = np.diag([1e-4, 4e-3])
RP = np.array([[0.02]])
MP0 = np.array([1.2, 0.0])
PP0 = np.diag([0.1, 0.1])


def f_pend(x, u=None):
    return np.array([x[0] + DT * x[1], x[1] - DT * G * math.sin(x[0])])


def jf_pend(x, u=None):
    return np.array([[1.0, DT], [-DT * G * math.cos(x[0]), 1.0]])


def h_pend(x):
    return np.array([math.sin(x[0])])


def jh_pend(x):
    return np.array([[math.cos(x[0]), 0.0]])


def pendulum_data(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = MP0 + rng.multivariate_normal(np.zeros(2), PP0)
    ys = []
    for _ in range(n):
        x = f_pend(x) + rng.multivariate_normal(np.zeros(2), QP)
        ys.append(h_pend(x) + rng.normal(0.0, math.sqrt(RP[0, 0]), 1))
    return np.array(ys)


def filterpy_runs(ys):
    from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints
    from filterpy.kalman import UnscentedKalmanFilter as UKF

    class PendulumEKF(ExtendedKalmanFilter):
        def predict_x(self, u=0):
            self.x = f_pend(self.x)

    ekf = PendulumEKF(dim_x=2, dim_z=1)
    ekf.x, ekf.P, ekf.Q, ekf.R = MP0.copy(), PP0.copy(), QP.copy(), RP.copy()
    e_means, e_ll = [], 0.0
    t0 = time.perf_counter()
    for y in ys:
        ekf.F = jf_pend(ekf.x)
        ekf.predict()
        ekf.update(y, jh_pend, h_pend)
        e_ll += float(ekf.log_likelihood)
        e_means.append(ekf.x.copy())
    e_time = (time.perf_counter() - t0) / len(ys)

    points = MerweScaledSigmaPoints(2, alpha=1.0, beta=2.0, kappa=1.0)
    ukf = UKF(dim_x=2, dim_z=1, dt=DT, hx=h_pend, fx=lambda x, dt: f_pend(x), points=points)
    ukf.x, ukf.P, ukf.Q, ukf.R = MP0.copy(), PP0.copy(), QP.copy(), RP.copy()
    u_means, u_ll = [], 0.0
    t0 = time.perf_counter()
    for y in ys:
        ukf.predict()
        ukf.update(y)
        u_ll += float(ukf.log_likelihood)
        u_means.append(ukf.x.copy())
    u_time = (time.perf_counter() - t0) / len(ys)
    return (np.array(e_means), e_ll, e_time), (np.array(u_means), u_ll, u_time)


def compare_filterpy(ys) -> dict:
    try:
        (fe_m, fe_ll, fe_t), (fu_m, fu_ll, fu_t) = filterpy_runs(ys)
    except ImportError:
        return {"skipped": "filterpy not installed: pip install -e '.[bench]'"}
    t0 = time.perf_counter()
    em, _, ell = ekf_filter(f_pend, h_pend, QP, RP, MP0, PP0, ys, jac_f=jf_pend, jac_h=jh_pend)
    e_t = (time.perf_counter() - t0) / len(ys)
    t0 = time.perf_counter()
    um, _, ull = ukf_filter(f_pend, h_pend, QP, RP, MP0, PP0, ys, redraw=False)
    u_t = (time.perf_counter() - t0) / len(ys)
    rm, _, rll = ukf_filter(f_pend, h_pend, QP, RP, MP0, PP0, ys, redraw=True)
    return {
        "ekf": {"max_mean_diff": float(np.max(np.abs(em - fe_m))),
                "loglik_diff": float(abs(ell - fe_ll)),
                "us_per_step": e_t * 1e6, "filterpy_us_per_step": fe_t * 1e6},
        "ukf": {"max_mean_diff": float(np.max(np.abs(um - fu_m))),
                "loglik_diff": float(abs(ull - fu_ll)),
                "us_per_step": u_t * 1e6, "filterpy_us_per_step": fu_t * 1e6},
        "ukf_redraw_vs_filterpy": {"max_mean_diff": float(np.max(np.abs(rm - fu_m))),
                                   "loglik_diff": float(abs(rll - fu_ll))},
    }


# -- 4: the Gordon et al. model against `particles` -------------------------------------
GORDON = {"a": 0.05, "b": 0.5, "c": 25.0, "d": 8.0, "e": 1.2, "sigmaX": 3.162278}


def gordon_data(n: int, seed: int) -> np.ndarray:
    g = GORDON
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 2.0)
    ys = []
    for t in range(n):
        if t > 0:
            x = (g["b"] * x + g["c"] * x / (1 + x * x) + g["d"] * math.cos(g["e"] * (t - 1))
                 + g["sigmaX"] * rng.standard_normal())
        ys.append(g["a"] * x * x + rng.standard_normal())
    return np.array(ys)


def gordon_smasense(ys, seeds: int, n_particles: int) -> tuple[list[float], float]:
    g = GORDON

    def initial(rng, n):
        return rng.normal(0.0, 2.0, (n, 1))

    def transition(x, t, rng):
        return (g["b"] * x + g["c"] * x / (1 + x * x) + g["d"] * math.cos(g["e"] * (t - 1))
                + g["sigmaX"] * rng.standard_normal(x.shape))

    def loglik(x, y, t):
        r = y - g["a"] * x[:, 0] ** 2
        return -0.5 * (r * r + math.log(2 * math.pi))

    lls = []
    t0 = time.perf_counter()
    for seed in range(seeds):
        pf = BootstrapFilter(initial, transition, loglik, ys, n_particles=n_particles,
                             resampling="systematic", ess_threshold=0.5, seed=seed)
        for _ in pf:
            pass
        lls.append(pf.total_loglik)
    return lls, (time.perf_counter() - t0) / (seeds * len(ys))


PARTICLES_SCRIPT = """
import json, sys, time
import numpy as np
import particles
from particles import state_space_models as ssm
spec = json.load(open(sys.argv[1]))
data = [np.array([y]) for y in spec["ys"]]
model = ssm.Gordon_etal()
lls = []
t0 = time.perf_counter()
for seed in range(spec["seeds"]):
    np.random.seed(seed)
    pf = particles.SMC(fk=ssm.Bootstrap(ssm=model, data=data), N=spec["N"],
                       resampling="systematic", ESSrmin=0.5)
    pf.run()
    lls.append(float(pf.logLt))
per_step = (time.perf_counter() - t0) / (spec["seeds"] * len(data))
from importlib.metadata import version
print(json.dumps({"lls": lls, "per_step": per_step, "version": version("particles"),
                  "numpy": np.__version__}))
"""


def particles_python() -> Path:
    """The interpreter of the separate environment for `particles` (created once)."""
    py = PARTICLES_ENV / "bin" / "python"
    if not py.exists():
        print(f"creating {PARTICLES_ENV} for particles (numpy < 2) ...", file=sys.stderr)
        venv.EnvBuilder(with_pip=True, clear=True).create(PARTICLES_ENV)
        subprocess.run([str(py), "-m", "pip", "install", "--quiet", *PARTICLES_REQUIREMENTS],
                       check=True)
    return py


def gordon_particles(ys, seeds: int, n_particles: int) -> dict:
    py = particles_python()
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "spec.json"
        spec.write_text(json.dumps({"ys": ys.tolist(), "seeds": seeds, "N": n_particles}))
        script = Path(tmp) / "run_particles.py"
        script.write_text(PARTICLES_SCRIPT)
        done = subprocess.run([str(py), str(script), str(spec)], check=True,
                              capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def mean_se(values) -> tuple[float, float]:
    v = np.asarray(values, float)
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(v.size))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--skip-particles", action="store_true",
                    help="do not create/run the separate `particles` environment")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    report: dict = {}

    ys = simulate_linear(args.steps, seed=3)
    report["linear_vs_kalman"] = compare_linear(ys)
    _, _, kll = kalman_filter(A, Q, H, R, M0, P0, ys)
    lls, per_step = linear_particle_logliks(ys, args.seeds, args.particles)
    m, se = mean_se(lls)
    # log of an unbiased likelihood estimate is biased by about -Var/2 (Jensen)
    bias = -0.5 * float(np.var(lls, ddof=1))
    report["pf_vs_kalman"] = {"kalman_loglik": kll, "pf_mean_loglik": m, "pf_se": se,
                              "expected_bias": bias, "z": (m - kll - bias) / se,
                              "us_per_step": per_step * 1e6}
    report["nonlinear_vs_filterpy"] = compare_filterpy(pendulum_data(args.steps, seed=5))

    yg = gordon_data(args.steps, seed=7)
    lls, per_step = gordon_smasense(yg, args.seeds, args.particles)
    ours = mean_se(lls)
    gordon = {"smasense_mean_loglik": ours[0], "smasense_se": ours[1],
              "smasense_us_per_step": per_step * 1e6, "particles_count": args.particles}
    if args.skip_particles:
        gordon["particles"] = "skipped"
    else:
        theirs = gordon_particles(yg, args.seeds, args.particles)
        tm = mean_se(theirs["lls"])
        gordon.update({"particles_mean_loglik": tm[0], "particles_se": tm[1],
                       "particles_us_per_step": theirs["per_step"] * 1e6,
                       "particles_version": theirs["version"],
                       "z": (ours[0] - tm[0]) / math.hypot(ours[1], tm[1])})
    report["gordon_vs_particles"] = gordon

    if args.json:
        print(json.dumps(report))
        return
    lin = report["linear_vs_kalman"]
    print("1. linear-Gaussian, against the exact Kalman filter (must be < 1e-9):")
    for k, v in lin.items():
        print(f"   {k}: max |mean diff| {v['max_mean_diff']:.1e}, max |cov diff| "
              f"{v['max_cov_diff']:.1e}, |loglik diff| {v['loglik_diff']:.1e}")
    fp = report["nonlinear_vs_filterpy"]
    print("2. nonlinear pendulum, against filterpy:")
    if "skipped" in fp:
        print(f"   skipped: {fp['skipped']}")
    else:
        for k in ("ekf", "ukf"):
            v = fp[k]
            print(f"   {k}: max |mean diff| {v['max_mean_diff']:.1e}, |loglik diff| "
                  f"{v['loglik_diff']:.1e}; {v['us_per_step']:.0f} us/step (filterpy "
                  f"{v['filterpy_us_per_step']:.0f})")
        v = fp["ukf_redraw_vs_filterpy"]
        print(f"   ukf with redrawn points (smasense default) vs filterpy: max |mean diff| "
              f"{v['max_mean_diff']:.1e}, |loglik diff| {v['loglik_diff']:.1e}")
    pk = report["pf_vs_kalman"]
    print(f"3. PF log-likelihood, linear-Gaussian, N = {args.particles}, {args.seeds} seeds: "
          f"{pk['pf_mean_loglik']:.3f} ± {pk['pf_se']:.3f} vs Kalman {pk['kalman_loglik']:.3f}"
          f" (expected Jensen bias -Var/2 = {pk['expected_bias']:.3f}; difference after it "
          f"{pk['z']:+.2f} standard errors)")
    g = report["gordon_vs_particles"]
    print(f"4. Gordon et al. model, N = {args.particles}, {args.seeds} seeds, {args.steps} steps:"
          f" smasense {g['smasense_mean_loglik']:.3f} ± {g['smasense_se']:.3f} "
          f"({g['smasense_us_per_step']:.0f} us/step)")
    if g.get("particles") == "skipped":
        print("   particles: skipped")
    else:
        print(f"   particles {g['particles_version']}: {g['particles_mean_loglik']:.3f} ± "
              f"{g['particles_se']:.3f} ({g['particles_us_per_step']:.0f} us/step); "
              f"difference {g['z']:+.2f} standard errors")


if __name__ == "__main__":
    main()
