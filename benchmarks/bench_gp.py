"""Benchmark: tcp's exact GP against scikit-learn's, fairly (several data families, seeds and thread counts); or
the single table of scikit-learn vs tcp exact vs tcp SVGP (``--table``).

The default (issue 16): every data family of :data:`FAMILIES` (a GP-prior draw whose length scale is tcp's
old start, three families not drawn from any GP -- a smooth function of a few features, latent factors
behind correlated features, a step with heavy-tailed noise -- and the default run's own SFTA features and
targets), ``--seeds`` each, standardised once; tcp's ``ExactGPRegressor()`` and scikit-learn's
``GaussianProcessRegressor(ConstantKernel(1, (1e-5, 1e5)) * RBF(1, (1e-5, 1e5)) + WhiteKernel(1, (1e-6, 1e5)),
normalize_y=False)`` fit the same arrays under the same thread limits (threadpoolctl and
``torch.set_num_threads``), at each of ``--threads``. The two optimisers stop differently, so besides the
time to stop each run records its trajectory (the time and LML at the end of every evaluation: tcp's
``_trace``, scikit-learn's objective wrapped) and the tables give the time to reach within ``--tol`` of the
best LML any run found on that data set (both LMLs total, of the same standardised targets). Two
same-start columns put both methods at tcp's start and at scikit-learn's (1, 1, 1). The LAPACK floor is
SciPy's ``dpotrf`` + ``dpotri`` alone at the same n, measured in the same run before every data set;
"tcp/floor" is tcp's median seconds per evaluation over it. scikit-learn with ``--restarts`` random restarts
gives the reference optimum tcp's LML is compared with ("tcp-restarts": the worst seed).

    .venv/bin/python benchmarks/bench_gp.py                                # n = 1500, 5 families x 5 seeds, 1 and 2 threads
    .venv/bin/python benchmarks/bench_gp.py --n 2300 --families sfta --restarts 0
    .venv/bin/python benchmarks/bench_gp.py --table                        # n = 2300, d = 16: fit, accuracy, latency, memory
    .venv/bin/python benchmarks/bench_gp.py --table --n 100000 --methods svgp
    .venv/bin/python benchmarks/bench_gp.py --speed --seeds 0,1,2 --threads 1   # the speed kernel's fit cost
    .venv/bin/python benchmarks/bench_gp.py --speed --seeds 0,1,2 --threads 1 --baseline-rev de4f133

``--speed`` (issues 17, 28) prints one table: the speed-aware exact GP's fit against the isotropic fast path
(:func:`speed_main`); ``--baseline-rev REV`` adds the speed-kernel fits of an older commit, timed in the
same run.

``--table`` prints one table: fit time, log marginal likelihood (the SVGP row shows n x its ELBO, a lower
bound), test RMSE, NLPD, 95 % interval coverage, warm predict latency (median) for 1 and 258 points, and
the peak resident memory added while fitting (sampled from /proc/self/status every 5 ms). Its data are a
draw from a GP prior with an RBF covariance (random Fourier features, so any n is cheap), features of the
texture descriptors' dimension, plus Gaussian noise; everything is standardised once on the training split
and every method gets the same arrays. Above ``--exact-fit-max`` training samples the exact GP's
hyperparameters are fitted on a random subset of that size and its posterior uses all n (row ``tcp
exact*``); scikit-learn is skipped there.
"""

from __future__ import annotations

import argparse
import math
import threading
import time

import numpy as np

from tcp.model.metrics import coverage, nlpd, rmse


def gp_prior_draw(n, d=16, lengthscale=None, noise_std=0.5, features=2000, seed=0):
    """``X (n, d)`` standard normal, ``y = f(X) + noise`` with ``f`` an RBF-GP prior draw (random Fourier
    features: ``f = sqrt(2 / F) sum_j w_j cos(omega_j . x / lambda + b_j)``, unit signal variance)."""
    rng = np.random.default_rng(seed)
    lengthscale = math.sqrt(d) if lengthscale is None else lengthscale
    omega = rng.normal(size=(d, features)) / lengthscale
    b = rng.uniform(0, 2 * np.pi, size=features)
    w = rng.normal(size=features)
    X = rng.normal(size=(n, d))
    f = np.empty(n)
    for i in range(0, n, 20000):
        f[i : i + 20000] = np.sqrt(2.0 / features) * np.cos(X[i : i + 20000] @ omega + b) @ w
    return X, f + noise_std * rng.normal(size=n)


class PeakRss:
    """Peak resident set size above the level at entry, MB, sampled by a thread every 5 ms."""

    @staticmethod
    def rss():
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
        return float("nan")

    def __enter__(self):
        self.base = self.peak = self.rss()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()
        return self

    def _poll(self):
        while not self._stop.wait(0.005):
            self.peak = max(self.peak, self.rss())

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self.rss())
        self.delta = self.peak - self.base


class SklearnGP:
    def __init__(self):
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

        kernel = ConstantKernel(1.0, (1e-5, 1e5)) * RBF(1.0, (1e-5, 1e5)) + WhiteKernel(0.1, (1e-6, 1e5))
        self.gp = GaussianProcessRegressor(kernel, alpha=0.0, normalize_y=False, random_state=0)

    def fit(self, X, y):
        self.gp.fit(X, y)
        self.lml = float(self.gp.log_marginal_likelihood_value_)
        return self

    def predict(self, X):
        mean, std = self.gp.predict(X, return_std=True)
        return mean, std


class TcpExact:
    def __init__(self, fit_max):
        from tcp.gp import exact  # imported here, like scikit-learn's: not part of the fit time

        self.fit_max = fit_max
        self.module = exact

    def fit(self, X, y):
        ExactGPRegressor = self.module.ExactGPRegressor
        reg = ExactGPRegressor()
        if X.shape[0] <= self.fit_max:
            self.reg = reg.fit(X, y)
            self.lml = self.reg.info()["lml"]
            return self
        # hyperparameters from a subset, the posterior from all n (keep the subset's standardisation)
        idx = np.random.default_rng(1).choice(X.shape[0], self.fit_max, replace=False)
        state = reg.fit(X[idx], y[idx]).get_state()
        state.update(X_train=X, y_train=y, info={})
        self.reg = ExactGPRegressor.from_state(state)
        self.lml = float("nan")
        return self

    def predict(self, X):
        p = self.reg.predict(X)
        return p.mean, p.std_y


class TcpSvgp:
    def __init__(self, epochs, num_inducing, batch_size):
        from tcp.gp import svgp  # imported here, like scikit-learn's: not part of the fit time

        self.kw = {"epochs": epochs, "num_inducing": num_inducing, "batch_size": batch_size}
        self.module = svgp

    def fit(self, X, y):
        SvgpRegressor = self.module.SvgpRegressor
        kw = dict(self.kw)
        if kw["epochs"] is None:  # about 400 optimiser steps, at least 3 epochs
            kw["epochs"] = max(3, math.ceil(400 / math.ceil(X.shape[0] / kw["batch_size"])))
        self.reg = SvgpRegressor(**kw).fit(X, y)
        self.lml = self.reg.info()["elbo_per_sample"] * X.shape[0]
        self.epochs = kw["epochs"]
        return self

    def predict(self, X):
        p = self.reg.predict(X)
        return p.mean, p.std_y


def median_seconds(f, repeats):
    f()  # warm
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def table_main(args, ap):

    X, y = gp_prior_draw(args.n + args.n_test, args.d, seed=args.seed)
    X_tr, y_tr, X_te, y_te = X[: args.n], y[: args.n], X[args.n :], y[args.n :]
    mu, sd = X_tr.mean(0), X_tr.std(0)
    X_tr, X_te = (X_tr - mu) / sd, (X_te - mu) / sd
    ym, ys = y_tr.mean(), y_tr.std()
    y_tr, y_te = (y_tr - ym) / ys, (y_te - ym) / ys

    makers = {
        "sklearn": ("scikit-learn", SklearnGP),
        "exact": ("tcp exact" + ("*" if args.n > args.exact_fit_max else ""), lambda: TcpExact(args.exact_fit_max)),
        "svgp": ("tcp SVGP", lambda: TcpSvgp(args.svgp_epochs, args.svgp_inducing, args.svgp_batch)),
    }
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in makers]
    if unknown:
        ap.error(f"unknown method(s) {unknown}; allowed: {list(makers)}")
    if "sklearn" in methods and args.n > args.exact_fit_max:
        print(f"(scikit-learn skipped: n = {args.n} > --exact-fit-max = {args.exact_fit_max})")
        methods.remove("sklearn")

    rows = {}
    for key in methods:
        label, make = makers[key]
        print(f"fitting {label} on n = {args.n}, d = {args.d} ...", flush=True)
        est = make()
        with PeakRss() as mem:
            t = time.perf_counter()
            est.fit(X_tr, y_tr)
            fit_s = time.perf_counter() - t
        mean, std = est.predict(X_te)
        rows[key] = {
            "label": label,
            "est": est,
            "fit_s": fit_s,
            "lml": est.lml,
            "rmse": rmse(y_te, mean),
            "nlpd": nlpd(y_te, mean, std),
            "cov95": coverage(y_te, mean, std, 0.95),
            "mem": mem.delta,
            "t1": [],
            "t258": [],
        }
    # warm latencies, interleaved across methods so that the machine's load hits them alike
    x1, x258 = X_te[:1], X_te[:258]
    for _ in range(args.latency_repeats):
        for r in rows.values():
            t = time.perf_counter()
            r["est"].predict(x1)
            r["t1"].append(time.perf_counter() - t)
    for _ in range(max(5, args.latency_repeats // 5)):
        for r in rows.values():
            t = time.perf_counter()
            r["est"].predict(x258)
            r["t258"].append(time.perf_counter() - t)

    head = (
        f"{'method':<14}{'fit s':>9}{'LML':>12}{'RMSE':>9}{'NLPD':>9}{'cov95':>8}"
        f"{'pred 1 ms':>11}{'pred 258 ms':>13}{'peak MB':>9}"
    )
    print(
        f"\nn = {args.n}, d = {args.d}, {args.n_test} test points, standardised GP-prior draw (noise var "
        f"{0.25 / (y.std() ** 2):.3f} of total after standardising)"
    )
    print(head)
    print("-" * len(head))
    for key, r in rows.items():
        lml = f"{r['lml']:.2f}" + ("^" if key == "svgp" else "")
        print(
            f"{r['label']:<14}{r['fit_s']:>9.2f}{lml:>12}{r['rmse']:>9.4f}{r['nlpd']:>9.4f}{r['cov95']:>8.3f}"
            f"{1e3 * np.median(r['t1']):>11.3f}{1e3 * np.median(r['t258']):>13.2f}{r['mem']:>9.0f}"
        )
    notes = ["^ SVGP: n x ELBO per sample (a lower bound on the LML)"]
    if "svgp" in rows:
        info = rows["svgp"]["est"].reg.info()
        notes.append(
            f"SVGP: {info['num_inducing']} inducing points, {rows['svgp']['est'].epochs} epochs, "
            f"{info['steps']} steps, batch {args.svgp_batch}"
        )
    if "sklearn" in rows and "exact" in rows:
        s, e = rows["sklearn"], rows["exact"]
        notes.append(
            f"tcp exact / scikit-learn: fit time {e['fit_s'] / s['fit_s']:.3f}, "
            f"predict-1 {np.median(e['t1']) / np.median(s['t1']):.3f}, "
            f"predict-258 {np.median(e['t258']) / np.median(s['t258']):.3f}; "
            f"LML difference {e['lml'] - s['lml']:+.4f}"
        )
    if "svgp" in rows and "exact" in rows:
        notes.append(f"SVGP RMSE / exact RMSE: {rows['svgp']['rmse'] / rows['exact']['rmse']:.4f}")
    if args.n > args.exact_fit_max and "exact" in rows:
        notes.append(f"* exact: hyperparameters fitted on {args.exact_fit_max} of the samples, posterior on all n")
    print("\n".join(notes))
    return rows


# -- the speed kernel's fit cost (issue 17) ---------------------------------------------------------------


def speed_data(n, d=16, seed=0):
    """``X (n, d + 1)``: a GP-prior draw's ``d`` features (:func:`gp_prior_draw`, no noise) and a speed column
    uniform in 0.1-0.4 m/s; ``y = f(x) v / 0.25 + e``, ``e ~ N(0, 0.5^2)``: roughness that scales with speed
    (x0.4 to x1.6), as the texture-times-speed kernel assumes."""
    X, f = gp_prior_draw(n, d, noise_std=0.0, seed=seed)
    rng = np.random.default_rng([seed, 17])
    v = rng.uniform(0.1, 0.4, n)
    return np.column_stack([X, v]), f * v / 0.25 + 0.5 * rng.normal(size=n)


SPEED_CASES = {
    "iso, texture only": (False, False, False),
    "iso, speed as a column": (False, False, True),
    "speed kernel, iso": (True, False, True),
    "speed kernel, ARD": (True, True, True),
}
"""``--speed``'s fits: name -> (speed_input, ARD texture RBF, the speed column in X)."""
BASELINE_CASES = ("speed kernel, iso", "speed kernel, ARD")
"""The fits ``--baseline-rev`` also times at the older commit."""
WORKER_MARK = "SPEED-WORKER-JSON "
"""The line a ``--speed-worker`` subprocess prints its results on."""


def speed_fit(case, X_tr, y_tr, X_te, y_te, d: int) -> dict:
    """One timed fit of ``SPEED_CASES[case]`` with whichever ``tcp`` is imported (this tree's, or a
    baseline commit's in a ``--speed-worker``): seconds, evaluations, LML, test RMSE, speed hyperparameters."""
    from tcp.gp.exact import ExactGPRegressor
    from tcp.gp.kernels import RbfKernel

    speed, ard, with_v = SPEED_CASES[case]
    cols = slice(None) if with_v else slice(0, d)
    reg = ExactGPRegressor(kernel=RbfKernel(ard=ard), speed_input=speed)
    t = time.perf_counter()
    reg.fit(X_tr[:, cols], y_tr)
    fit_s = time.perf_counter() - t
    info = reg.info()
    return {
        "fit_s": fit_s,
        "evals": info["evaluations"],
        "lml": info["lml"],
        "rmse": rmse(y_te, reg.predict(X_te[:, cols]).mean),
        "l_v": info.get("speed_lengthscale", math.nan),
        "slope": info.get("speed_slope", math.nan),
        "converged": info["converged"],
    }


def speed_warm(cases, d: int) -> None:
    """Untimed small fits of ``cases``: imports and first calls."""
    from tcp.gp.exact import ExactGPRegressor
    from tcp.gp.kernels import RbfKernel

    X, y = speed_data(100, d, 99)
    for case in cases:
        speed, ard, with_v = SPEED_CASES[case]
        ExactGPRegressor(kernel=RbfKernel(ard=ard), speed_input=speed, max_iter=5).fit(X if with_v else X[:, :-1], y)


def speed_split(args, seed: int):
    """``--speed``'s data set of ``seed``: ``(X_tr, y_tr, X_te, y_te)``."""
    X, y = speed_data(args.n + args.n_test, args.d, seed)
    return X[: args.n], y[: args.n], X[args.n :], y[args.n :]


def speed_worker(args) -> None:
    """``--speed-worker`` (run by :func:`baseline_fits` with ``PYTHONPATH`` at a baseline commit's ``src``):
    the :data:`BASELINE_CASES` fits of ``--seeds``' one seed, printed as one JSON line after
    :data:`WORKER_MARK`, with the file the ``tcp`` package was imported from."""
    import json

    import tcp.gp.exact

    threads = int(args.threads.split(",")[0])
    seed = int(args.seeds.split(",")[0])
    with thread_limits(threads):
        speed_warm(BASELINE_CASES, args.d)
        out = {case: speed_fit(case, *speed_split(args, seed), args.d) for case in BASELINE_CASES}
    print(WORKER_MARK + json.dumps({"tcp": tcp.gp.exact.__file__, "rows": out}), flush=True)


def baseline_tree(rev: str, path: str) -> tuple[str, str]:
    """A git worktree of commit ``rev`` at ``path`` (added, detached, where ``path`` does not exist; else it
    must be checked out at that commit). Returns ``(path, full commit hash)``."""
    import os
    import subprocess
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]

    def git(*cmd, cwd=repo):
        return subprocess.run(["git", *cmd], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()

    commit = git("rev-parse", "--verify", f"{rev}^{{commit}}")
    if not os.path.exists(path):
        git("worktree", "add", "--detach", path, commit)
    head = git("rev-parse", "HEAD", cwd=path)
    if head != commit:
        raise SystemExit(
            f"--baseline-path {path} is checked out at {head[:10]}, not at --baseline-rev {rev} ({commit[:10]})"
        )
    return path, commit


def baseline_fits(args, path: str, seed: int) -> dict:
    """:func:`speed_worker` in a subprocess whose ``tcp`` is the baseline tree's (``PYTHONPATH=path/src``):
    its rows of ``seed``."""
    import json
    import os
    import subprocess
    import sys

    src = os.path.join(os.path.abspath(path), "src")
    cmd = [sys.executable, os.path.abspath(__file__), "--speed-worker", "--n", str(args.n), "--d", str(args.d)]
    cmd += ["--seeds", str(seed), "--threads", args.threads, "--n-test", str(args.n_test)]
    proc = subprocess.run(cmd, env={**os.environ, "PYTHONPATH": src}, capture_output=True, text=True)
    lines = [x for x in proc.stdout.splitlines() if x.startswith(WORKER_MARK)]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"the baseline worker failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    out = json.loads(lines[-1][len(WORKER_MARK) :])
    if not os.path.abspath(out["tcp"]).startswith(src + os.sep):
        raise SystemExit(f"the baseline worker imported tcp from {out['tcp']}, not from {src}")
    return out["rows"]


def speed_main(args) -> list[str]:
    """``--speed``: fit seconds of the speed-aware exact GP (``speed_input=True``, the blocked analytic path
    of :mod:`tcp.gp.speed_lml`) against the isotropic fast path, at ``--n`` and ``--d`` texture features + 1
    speed column, medians over ``--seeds`` data sets, at the first of ``--threads``. Rows: isotropic RBF on
    the texture columns alone (speed-blind), isotropic RBF with speed as a plain column (the isotropic fit
    the others are compared with), the speed kernel over an isotropic and over an ARD texture RBF; with
    ``--baseline-rev REV`` also the two speed-kernel fits of commit ``REV`` (a git worktree at
    ``--baseline-path``, fitted in a subprocess, seed by seed between this tree's fits). Test RMSE on
    ``--n-test`` held-out rows."""
    from common import cpu_name

    seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    threads = int(args.threads.split(",")[0])
    rows: dict[str, list] = {k: [] for k in SPEED_CASES}
    base = None
    if args.baseline_rev:
        path, commit = baseline_tree(args.baseline_rev, args.baseline_path)
        base = f"@{commit[:7]}"
        rows.update({f"{k} {base}": [] for k in BASELINE_CASES})
    with thread_limits(threads):
        speed_warm(SPEED_CASES, args.d)
        for seed in seeds:
            split = speed_split(args, seed)
            for name in SPEED_CASES:
                rows[name].append(speed_fit(name, *split, args.d))
                print(
                    f"  seed {seed} {name}: {rows[name][-1]['fit_s']:.2f} s, {rows[name][-1]['evals']} evaluations",
                    flush=True,
                )
            if base is not None:
                for name, r in baseline_fits(args, path, seed).items():
                    rows[f"{name} {base}"].append(r)
                    print(f"  seed {seed} {name} {base}: {r['fit_s']:.2f} s, {r['evals']} evaluations", flush=True)
    lines = speed_table(args, rows, seeds, threads, base)
    lines.insert(0, f"machine: {cpu_name()}")
    print("\n".join(lines))
    return lines


def speed_table(args, rows: dict, seeds, threads: int, base) -> list[str]:
    """``--speed``'s printed table (medians over the seeds) and its notes."""
    head = (
        f"{'fit':<32}{'fit s':>8}{'x iso':>7}{'evals':>7}{'ms/eval':>9}{'LML':>10}{'test RMSE':>11}"
        f"{'l_v':>10}{'slope':>9}{'conv':>6}"
    )
    lines = [
        f"n = {args.n}, d = {args.d} + 1 (speed), {args.n_test} test rows, medians over seeds {seeds}, "
        f"{threads} thread(s)",
        head,
        "-" * len(head),
    ]
    iso = float(np.median([r["fit_s"] for r in rows["iso, speed as a column"]]))
    for name, rs in rows.items():
        med = {k: float(np.median([r[k] for r in rs])) for k in ("fit_s", "evals", "lml", "rmse", "l_v", "slope")}
        per_eval = float(np.median([r["fit_s"] / r["evals"] for r in rs])) * 1e3
        conv = sum(r["converged"] for r in rs)
        lines.append(
            f"{name:<32}{med['fit_s']:>8.2f}{med['fit_s'] / iso:>7.2f}{med['evals']:>7.0f}{per_eval:>9.1f}"
            f"{med['lml']:>10.1f}{med['rmse']:>11.4f}{med['l_v']:>10.3g}{med['slope']:>9.3g}{conv:>4}/{len(rs)}"
        )
    lines.append(
        "x iso: median fit seconds over the isotropic fit with speed as a column; l_v, slope (the prior "
        "mean's) in standardised units; LML: totals, nats, of the same standardised target"
    )
    if base is not None:
        for name in BASELINE_CASES:
            new, old = rows[name], rows[f"{name} {base}"]
            gaps = [(a["lml"] - b["lml"]) / args.n for a, b in zip(new, old)]
            speedup = float(np.median([b["fit_s"] / a["fit_s"] for a, b in zip(new, old)]))
            lines.append(
                f"{name}: LML of this tree less {base}'s, per point, same data and start: {min(gaps):+.1e} to "
                f"{max(gaps):+.1e}; median fit-time ratio {base} / this tree {speedup:.2f}"
            )
    return lines


# -- the fair comparison (issue 16) ---------------------------------------------------------------------

FAMILIES = ("gp_prior", "smooth", "latent", "step", "sfta")
"""The data families of the fair comparison, in the order of its tables."""


def family_data(family: str, n: int, d: int = 16, seed: int = 0, sfta=None):
    """``(X, y)`` of one data family, each column of ``X`` and ``y`` standardised (mean 0, standard deviation 1).

    ``gp_prior``: :func:`gp_prior_draw` (length scale sqrt(d): tcp's old start). ``smooth``: a smooth
    nonlinear function of three of the ``d`` standard-normal features, Gaussian noise (sd 0.3).
    ``latent``: three latent factors behind ``d`` correlated features (``X = Z A + 0.5 E``), the target a
    nonlinear function of the factors plus noise (sd 0.3). ``step``: a step in one feature plus a slope
    in another, Student-t noise with 3 degrees of freedom (scale 0.3). ``sfta``: ``n`` rows drawn without
    replacement (seeded) from ``sfta = (X, y)``, the default run's SFTA features and targets
    (:func:`default_run_samples`); all of them where it has fewer.
    """
    rng = np.random.default_rng(seed)
    if family == "gp_prior":
        X, y = gp_prior_draw(n, d, seed=seed)
    elif family == "smooth":
        X = rng.normal(size=(n, d))
        y = np.sin(2.0 * X[:, 0]) + 0.5 * X[:, 1] ** 2 + np.tanh(X[:, 2]) + 0.3 * rng.normal(size=n)
    elif family == "latent":
        Z = rng.normal(size=(n, 3))
        X = Z @ rng.normal(size=(3, d)) + 0.5 * rng.normal(size=(n, d))
        y = np.sin(Z[:, 0]) + 0.5 * Z[:, 1] * Z[:, 2] + Z[:, 2] + 0.3 * rng.normal(size=n)
    elif family == "step":
        X = rng.normal(size=(n, d))
        y = (X[:, 0] > 0).astype(float) + 0.3 * X[:, 1] + 0.3 * rng.standard_t(3, size=n)
    elif family == "sfta":
        if sfta is None:
            raise ValueError("family 'sfta' needs the default run's samples (sfta=(X, y))")
        X_all, y_all = sfta
        rows = rng.choice(len(y_all), size=min(n, len(y_all)), replace=False)
        X, y = X_all[rows], y_all[rows]
    else:
        raise ValueError(f"unknown data family {family!r}; allowed: {list(FAMILIES)}")
    sd = X.std(0)
    X = (X - X.mean(0)) / np.where(sd > 0, sd, 1.0)
    return X, (y - y.mean()) / y.std()


def default_run_samples():
    """``(X, y)`` of every sample of the default experiment (``tcp train`` with no overrides): its SFTA
    features and targets, by tcp's own sample build from the composed default config
    (:func:`common.default_samples`)."""
    from common import default_samples

    samples = default_samples()[0]
    return np.asarray(samples.X, dtype=np.float64), np.asarray(samples.y, dtype=np.float64)


def sklearn_kernel(outputscale=1.0, lengthscale=1.0, noise=1.0):
    """The issue's scikit-learn kernel, ``ConstantKernel(1, (1e-5, 1e5)) * RBF(1, (1e-5, 1e5)) +
    WhiteKernel(1, (1e-6, 1e5))``, started at the given values (clipped into the bounds)."""
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    clip = lambda v, lo: float(min(max(v, lo), 1e5))  # noqa: E731
    return ConstantKernel(clip(outputscale, 1e-5), (1e-5, 1e5)) * RBF(
        clip(lengthscale, 1e-5), (1e-5, 1e5)
    ) + WhiteKernel(clip(noise, 1e-6), (1e-6, 1e5))


SKLEARN_START = {"outputscale": 1.0, "lengthscale": 1.0, "noise": 1.0}


def traced_sklearn(start=None, restarts=0):
    """A scikit-learn ``GaussianProcessRegressor`` (:func:`sklearn_kernel` from ``start``, ``alpha=0``,
    ``normalize_y=False``) whose fit records ``(time.perf_counter(), lml)`` after every evaluation of its
    objective in ``trace``."""
    from sklearn.gaussian_process import GaussianProcessRegressor

    class Traced(GaussianProcessRegressor):
        def fit(self, X, y):
            self.trace = []
            return super().fit(X, y)

        def _constrained_optimization(self, obj_func, initial_theta, bounds):
            def traced(theta, eval_gradient=True):
                out = obj_func(theta, eval_gradient)
                self.trace.append((time.perf_counter(), -float(out[0] if eval_gradient else out)))
                return out

            return super()._constrained_optimization(traced, initial_theta, bounds)

    kernel = sklearn_kernel(**(start or SKLEARN_START))
    return Traced(kernel, alpha=0.0, normalize_y=False, n_restarts_optimizer=restarts, random_state=0)


def traced_tcp(start=None):
    """tcp's ``ExactGPRegressor()`` (the default config), from its own start or from ``start`` (outputscale,
    lengthscale, noise); ``start_used`` holds the start it took (its values once set)."""
    import torch

    from tcp.gp.exact import ExactGPRegressor

    class Traced(ExactGPRegressor):
        def _start(self, Xs, ys, model, likelihood):
            return dict(start) if start is not None else super()._start(Xs, ys, model, likelihood)

        def _set_hypers(self, model, likelihood, s):
            super()._set_hypers(model, likelihood, s)
            if not hasattr(self, "start_used"):
                ck = model.covar_module
                with torch.no_grad():
                    self.start_used = {
                        "outputscale": float(ck.outputscale),
                        "noise": float(likelihood.noise),
                        "lengthscale": float(ck.base_kernel.lengthscale),
                    }

    return Traced()


def timed_fit(est, X, y) -> dict:
    """Fit ``est`` (:func:`traced_sklearn` or :func:`traced_tcp`) and summarise its run: ``stop`` (wall
    seconds of ``fit``), ``lml`` (total LML at the end), ``evals``, ``per_eval`` (median seconds between
    successive evaluations), ``trace`` (seconds since the fit began, LML) and ``start``."""
    t0 = time.perf_counter()
    est.fit(X, y)
    stop = time.perf_counter() - t0
    if hasattr(est, "log_marginal_likelihood_value_"):
        lml, raw = float(est.log_marginal_likelihood_value_), est.trace
    else:
        lml, raw = float(est.info()["lml"]), est._trace
    times = np.array([t for t, _ in raw])
    return {
        "stop": stop,
        "lml": lml,
        "evals": len(raw),
        "per_eval": float(np.median(np.diff(times))) if len(raw) > 1 else math.nan,
        "trace": [(t - t0, v) for t, v in raw],
        "start": getattr(est, "start_used", None),
    }


def time_to_reach(trace, target: float) -> float:
    """Seconds from the fit's start to the end of its first evaluation with LML >= ``target`` (inf: never)."""
    return next((t for t, v in trace if v >= target), math.inf)


def lapack_floor(n: int, repeats: int = 5) -> float:
    """Median seconds of SciPy's LAPACK ``dpotrf`` + ``dpotri`` (in place, Fortran order) on an n x n RBF
    kernel matrix, the copy into the buffer outside the timing: the LAPACK part of one evaluation."""
    from scipy.linalg import lapack

    X = np.random.default_rng(0).normal(size=(n, 16))
    sq = (X * X).sum(1)
    K = np.exp(-np.maximum(sq[:, None] + sq[None, :] - 2 * X @ X.T, 0) / 32.0) + 0.1 * np.eye(n)
    buf = np.empty_like(K, order="F")
    times = []
    for _ in range(repeats + 1):
        buf[...] = K
        t = time.perf_counter()
        c, info = lapack.dpotrf(buf, lower=1, overwrite_a=1, clean=0)
        _, info2 = lapack.dpotri(c, lower=1, overwrite_c=1)
        times.append(time.perf_counter() - t)
        if info or info2:
            raise RuntimeError(f"potrf/potri failed (info {info}, {info2})")
    return float(np.median(times[1:]))


def thread_limits(threads: int):
    """BLAS/LAPACK and OpenMP (threadpoolctl) and torch's intra-op threads, all at ``threads``."""
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(threads)
    return threadpool_limits(limits=threads)


def fastest_fit(make, X, y, repeats: int = 1) -> dict:
    """:func:`timed_fit` of ``make()`` ``repeats`` times on the same arrays; the run that stopped first (each
    run is deterministic, so the repeats differ only in what else the machine did meanwhile)."""
    return min((timed_fit(make(), X, y) for _ in range(max(1, repeats))), key=lambda r: r["stop"])


def fair_case(X, y, threads, restarts: int, floors: dict, repeats: int = 1) -> dict:
    """Every run of one data set: at each thread count, tcp and scikit-learn from their own starts and
    each from the other's start, and the LAPACK floor; then (at the last thread count)
    scikit-learn with ``restarts`` restarts, the reference optimum. Each timed fit is the fastest of
    ``repeats`` (:func:`fastest_fit`). Returns the runs and ``best`` (the
    highest LML any run reached, restarts included)."""
    n = len(y)
    out = {"runs": {}, "restarts_lml": math.nan}
    for t in threads:
        with thread_limits(t):
            floors.setdefault((n, t), []).append(lapack_floor(n, repeats=3))
            tcp_own = fastest_fit(traced_tcp, X, y, repeats)
            sk_own = fastest_fit(traced_sklearn, X, y, repeats)
            sk_tcp_start = fastest_fit(lambda start=tcp_own["start"]: traced_sklearn(start), X, y, repeats)
            tcp_sk_start = fastest_fit(lambda: traced_tcp(SKLEARN_START), X, y, repeats)
        out["runs"][t] = {"tcp": tcp_own, "sk": sk_own, "sk@tcp": sk_tcp_start, "tcp@sk": tcp_sk_start}
    if restarts:
        with thread_limits(threads[-1]):
            out["restarts_lml"] = timed_fit(traced_sklearn(restarts=restarts), X, y)["lml"]
    values = [
        v for runs in out["runs"].values() for r in runs.values() for v in [r["lml"], *(x for _, x in r["trace"])]
    ]
    out["best"] = max([v for v in values if math.isfinite(v)] + ([out["restarts_lml"]] if restarts else []))
    return out


def _median_worst(values, worst=max):
    values = [v for v in values if not math.isnan(v)]
    return (float(np.median(values)), float(worst(values))) if values else (math.nan, math.nan)


def _table_head(title: str, columns: str) -> list[str]:
    """A printed table's title, column header and rule."""
    return [title, columns, "-" * len(columns)]


def fair_tables(results: dict, threads, floors: dict, tol: float) -> list[str]:
    """The printed tables: per thread count, per family, medians over the seeds and the worst seed of each
    ratio (tcp / scikit-learn: lower is better for tcp)."""
    lines = []
    for t in threads:
        threads_text = f"{t} thread{'s' if t > 1 else ''}"
        lines += _table_head(
            f"\n{threads_text}: seconds to reach within {tol} of the best LML (-> {tol}) and to stop; "
            "median over seeds [worst seed]",
            f"{'family':<9}{'n':>5}{'sk ->':>8}{'tcp ->':>8}{'ratio ->':>16}{'sk stop':>9}{'tcp stop':>9}"
            f"{'ratio stop':>16}{'@tcp start':>16}{'@sk start':>16}",
        )
        for fam, cases in results.items():
            rows = [c["runs"][t] for c in cases]
            target = [c["best"] - tol for c in cases]
            reach = {
                k: [time_to_reach(r[k]["trace"], b) for r, b in zip(rows, target)]
                for k in ("tcp", "sk", "sk@tcp", "tcp@sk")
            }
            ratio = [a / b for a, b in zip(reach["tcp"], reach["sk"])]
            stop = [r["tcp"]["stop"] / r["sk"]["stop"] for r in rows]
            same_tcp = [a / b for a, b in zip(reach["tcp"], reach["sk@tcp"])]
            same_sk = [a / b for a, b in zip(reach["tcp@sk"], reach["sk"])]
            cell = lambda v: f"{v[0]:.3f} [{v[1]:.3f}]"  # noqa: E731
            lines.append(
                f"{fam:<9}{int(np.median([c['n'] for c in cases])):>5}"
                f"{np.median(reach['sk']):>8.2f}{np.median(reach['tcp']):>8.2f}{cell(_median_worst(ratio)):>16}"
                f"{np.median([r['sk']['stop'] for r in rows]):>9.2f}{np.median([r['tcp']['stop'] for r in rows]):>9.2f}"
                f"{cell(_median_worst(stop)):>16}{cell(_median_worst(same_tcp)):>16}{cell(_median_worst(same_sk)):>16}"
            )
        lines += [""] + _table_head(
            f"{threads_text}: evaluations, seconds per evaluation, the LAPACK floor "
            "(potrf + potri) and the LML; median over seeds [worst seed]",
            f"{'family':<9}{'sk evals':>9}{'tcp evals':>10}{'sk s/eval':>10}{'tcp s/eval':>11}"
            f"{'floor s':>9}{'tcp/floor':>16}{'sk/floor':>9}{'best-tcp LML':>13}{'tcp-restarts':>13}",
        )
        for fam, cases in results.items():
            rows = [c["runs"][t] for c in cases]
            n = int(np.median([c["n"] for c in cases]))
            floor = float(np.median(floors[(n, t)]))
            tcp_floor = [r["tcp"]["per_eval"] / floor for r in rows]
            gap = [c["best"] - r["tcp"]["lml"] for c, r in zip(cases, rows)]
            vs_restarts = [r["tcp"]["lml"] - c["restarts_lml"] for c, r in zip(cases, rows)]
            lines.append(
                f"{fam:<9}{np.median([r['sk']['evals'] for r in rows]):>9.0f}{np.median([r['tcp']['evals'] for r in rows]):>10.0f}"
                f"{np.median([r['sk']['per_eval'] for r in rows]):>10.3f}{np.median([r['tcp']['per_eval'] for r in rows]):>11.3f}"
                f"{floor:>9.3f}{f'{np.median(tcp_floor):.2f} [{max(tcp_floor):.2f}]':>16}"
                f"{np.median([r['sk']['per_eval'] for r in rows]) / floor:>9.2f}"
                f"{max(gap):>13.4f}{min(vs_restarts):>13.4f}"
            )
    return lines


def fair_main(args) -> dict:
    import os
    import warnings

    from common import cpu_name

    families = [f.strip() for f in args.families.split(",") if f.strip()]
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise SystemExit(f"unknown famil{'ies' if len(unknown) > 1 else 'y'} {unknown}; allowed: {list(FAMILIES)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    threads = [int(t) for t in args.threads.split(",")]
    # every library whose threads are limited, loaded before any limit (threadpoolctl limits loaded ones only)
    import scipy.linalg.lapack  # noqa: F401
    import scipy.optimize  # noqa: F401
    import sklearn.gaussian_process  # noqa: F401
    import torch  # noqa: F401

    import tcp.gp.exact  # noqa: F401

    load0 = os.getloadavg()
    print(
        f"machine: {cpu_name()}, {os.cpu_count()} cores; load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}",
        flush=True,
    )
    sfta = default_run_samples() if "sfta" in families else None
    if sfta is not None:
        print(f"default run: {sfta[0].shape[0]} samples x {sfta[0].shape[1]} SFTA features", flush=True)
    results, floors = {}, {}
    warnings.filterwarnings("ignore", module="sklearn")  # ConvergenceWarning at a bound: reported as LML
    X, y = family_data("smooth", 300, args.d, 10**6)
    for t in threads:  # warm-up, untimed: first calls, imports inside the fits, the allocator
        with thread_limits(t):
            timed_fit(traced_tcp(), X, y)
            timed_fit(traced_sklearn(), X, y)
    t_all = time.perf_counter()
    for fam in families:
        results[fam] = []
        for seed in seeds:
            X, y = family_data(fam, args.n, args.d, seed, sfta)
            case = fair_case(X, y, threads, args.restarts, floors, args.repeats)
            case.update(n=len(y), seed=seed)
            results[fam].append(case)
            r = case["runs"][threads[-1]]
            print(
                f"  {fam} seed {seed}: n = {len(y)}, best LML {case['best']:.3f}; tcp {r['tcp']['lml']:.3f} in "
                f"{r['tcp']['stop']:.2f} s ({r['tcp']['evals']} evals), scikit-learn {r['sk']['lml']:.3f} in "
                f"{r['sk']['stop']:.2f} s ({r['sk']['evals']}); load {os.getloadavg()[0]:.2f}",
                flush=True,
            )
    for line in fair_tables(results, threads, floors, args.tol):
        print(line)
    load1 = os.getloadavg()
    print(
        f"\nseeds {seeds}, d = {args.d} (sfta: 16); reference: scikit-learn with {args.restarts} restarts "
        f"(at {threads[-1]} thread{'s' if threads[-1] > 1 else ''}); '@tcp start': tcp / scikit-learn both from tcp's "
        f"start, '@sk start': both from scikit-learn's (1, 1, 1); ratios are tcp / scikit-learn of the seconds to "
        f"reach within {args.tol} of the best LML; each timed fit the fastest of {args.repeats}. {time.perf_counter() - t_all:.0f} s in all; "
        f"load average after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}"
    )
    if args.json:
        import json

        from tcp.core.io import atomic_path

        with atomic_path(args.json) as tmp:
            with open(tmp, "w") as f:
                json.dump(
                    {
                        "machine": cpu_name(),
                        "load_before": load0,
                        "load_after": load1,
                        "args": vars(args),
                        "floors": {f"{n},{t}": v for (n, t), v in floors.items()},
                        "results": results,
                    },
                    f,
                )
    return results


def optimum_main(args) -> list[str]:
    """``--optimum-only``: per family and seed, tcp's LML (its own start) against the best of scikit-learn
    with ``--restarts`` random restarts, at the last of ``--threads``; nothing timed. The issue's bound:
    tcp >= restarts - 0.1 on every family and seed."""
    import warnings

    from common import cpu_name

    families = [f.strip() for f in args.families.split(",") if f.strip()]
    seeds = [int(s) for s in args.seeds.split(",")]
    threads = int(args.threads.split(",")[-1])
    warnings.filterwarnings("ignore", module="sklearn")
    sfta = default_run_samples() if "sfta" in families else None
    print(
        f"machine: {cpu_name()}; tcp's LML against scikit-learn with {args.restarts} restarts, n = {args.n}, "
        f"{threads} thread{'s' if threads > 1 else ''}",
        flush=True,
    )
    lines = [f"{'family':<9}{'seed':>5}{'tcp LML':>12}{'sk best LML':>13}{'tcp - sk':>10}"]
    lines.append("-" * len(lines[-1]))
    print("\n".join(lines), flush=True)
    worst = math.inf
    with thread_limits(threads):
        for fam in families:
            for seed in seeds:
                X, y = family_data(fam, args.n, args.d, seed, sfta)
                tcp_lml = timed_fit(traced_tcp(), X, y)["lml"]
                sk_lml = timed_fit(traced_sklearn(restarts=args.restarts), X, y)["lml"]
                worst = min(worst, tcp_lml - sk_lml)
                lines.append(f"{fam:<9}{seed:>5}{tcp_lml:>12.3f}{sk_lml:>13.3f}{tcp_lml - sk_lml:>10.4f}")
                print(lines[-1], flush=True)
    print(f"worst tcp - scikit-learn: {worst:.4f} (bound: >= -0.1)")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", action="store_true", help="the single table (scikit-learn, tcp exact, tcp SVGP)")
    ap.add_argument("--n", type=int, default=None, help="training samples (default 1500; --table: 2300)")
    ap.add_argument("--d", type=int, default=16, help="features (default 16; the sfta family has its own 16)")
    fair = ap.add_argument_group("the fair comparison (default)")
    fair.add_argument("--families", default=",".join(FAMILIES), help=f"comma-separated, of {', '.join(FAMILIES)}")
    fair.add_argument("--seeds", default="0,1,2,3,4")
    fair.add_argument("--threads", default="1,2", help="thread counts, comma-separated (default 1,2)")
    fair.add_argument("--tol", type=float, default=0.01, help="LML distance from the best that counts as reached")
    fair.add_argument(
        "--restarts", type=int, default=10, help="scikit-learn restarts of the reference optimum (0: none)"
    )
    fair.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="time each fit this many times and keep the fastest (a shared machine's interruptions)",
    )
    fair.add_argument(
        "--optimum-only",
        action="store_true",
        help="only tcp's LML against scikit-learn's best of --restarts restarts, per family and seed",
    )
    fair.add_argument("--json", default=None, help="also write every run (trajectories included) to this file")
    ap.add_argument(
        "--speed",
        action="store_true",
        help="the speed kernel's fit cost against the isotropic fast path (issue 17; --n, --d, --seeds, "
        "the first of --threads, --n-test)",
    )
    ap.add_argument(
        "--baseline-rev",
        default=None,
        help="with --speed: also time the speed-kernel fits of this commit (e.g. de4f133), in a subprocess "
        "importing tcp from a git worktree of it at --baseline-path",
    )
    ap.add_argument(
        "--baseline-path",
        default="/work/wt-gp-base",
        help="the baseline's git worktree (added, detached, where it does not exist; default /work/wt-gp-base)",
    )
    ap.add_argument("--speed-worker", action="store_true", help=argparse.SUPPRESS)
    table = ap.add_argument_group("--table")
    table.add_argument("--n-test", type=int, default=1000)
    table.add_argument("--methods", default="sklearn,exact,svgp")
    table.add_argument("--exact-fit-max", type=int, default=3000)
    table.add_argument("--svgp-epochs", type=int, default=None, help="default: about 400 steps")
    table.add_argument("--svgp-inducing", type=int, default=512)
    table.add_argument("--svgp-batch", type=int, default=1024)
    table.add_argument("--latency-repeats", type=int, default=51)
    table.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.table:
        args.n = 2300 if args.n is None else args.n
        return table_main(args, ap)
    args.n = 1500 if args.n is None else args.n
    if args.speed_worker:
        return speed_worker(args)
    if args.speed:
        return speed_main(args)
    return optimum_main(args) if args.optimum_only else fair_main(args)


if __name__ == "__main__":
    main()
