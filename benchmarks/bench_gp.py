"""Benchmark: scikit-learn vs tcp exact GP vs tcp SVGP on the same standardised data, in one run.

Prints one table: fit time, log marginal likelihood (the SVGP row shows n x its ELBO, a lower bound),
test RMSE, NLPD, 95 % interval coverage, warm predict latency (median) for 1 and 258 points, and the
peak resident memory added while fitting (sampled from /proc/self/status every 5 ms).

The data are a draw from a GP prior with an RBF covariance (random Fourier features, so any n is cheap),
features of the texture descriptors' dimension, plus Gaussian noise; everything is standardised once
on the training split and every method gets the same arrays. scikit-learn and tcp exact use the same
kernel (constant x RBF + white noise, normalize_y=False).

    .venv/bin/python benchmarks/bench_gp.py                       # n = 2300, d = 16
    .venv/bin/python benchmarks/bench_gp.py --n 10000 --methods exact,svgp
    .venv/bin/python benchmarks/bench_gp.py --n 100000 --methods svgp

Above ``--exact-fit-max`` training samples the exact GP's hyperparameters are fitted on a random
subset of that size and its posterior uses all n (row ``tcp exact*``); scikit-learn is skipped there.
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
        f[i:i + 20000] = np.sqrt(2.0 / features) * np.cos(X[i:i + 20000] @ omega + b) @ w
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2300, help="training samples (default 2300)")
    ap.add_argument("--d", type=int, default=16, help="features (default 16)")
    ap.add_argument("--n-test", type=int, default=1000)
    ap.add_argument("--methods", default="sklearn,exact,svgp")
    ap.add_argument("--exact-fit-max", type=int, default=3000)
    ap.add_argument("--svgp-epochs", type=int, default=None, help="default: about 400 steps")
    ap.add_argument("--svgp-inducing", type=int, default=512)
    ap.add_argument("--svgp-batch", type=int, default=1024)
    ap.add_argument("--latency-repeats", type=int, default=51)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    X, y = gp_prior_draw(args.n + args.n_test, args.d, seed=args.seed)
    X_tr, y_tr, X_te, y_te = X[:args.n], y[:args.n], X[args.n:], y[args.n:]
    mu, sd = X_tr.mean(0), X_tr.std(0)
    X_tr, X_te = (X_tr - mu) / sd, (X_te - mu) / sd
    ym, ys = y_tr.mean(), y_tr.std()
    y_tr, y_te = (y_tr - ym) / ys, (y_te - ym) / ys

    makers = {"sklearn": ("scikit-learn", SklearnGP),
              "exact": ("tcp exact" + ("*" if args.n > args.exact_fit_max else ""), lambda: TcpExact(args.exact_fit_max)),
              "svgp": ("tcp SVGP", lambda: TcpSvgp(args.svgp_epochs, args.svgp_inducing, args.svgp_batch))}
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
        rows[key] = {"label": label, "est": est, "fit_s": fit_s, "lml": est.lml, "rmse": rmse(y_te, mean),
                     "nlpd": nlpd(y_te, mean, std), "cov95": coverage(y_te, mean, std, 0.95), "mem": mem.delta,
                     "t1": [], "t258": []}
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

    head = (f"{'method':<14}{'fit s':>9}{'LML':>12}{'RMSE':>9}{'NLPD':>9}{'cov95':>8}"
            f"{'pred 1 ms':>11}{'pred 258 ms':>13}{'peak MB':>9}")
    print(f"\nn = {args.n}, d = {args.d}, {args.n_test} test points, standardised GP-prior draw (noise var "
          f"{0.25 / (y.std() ** 2):.3f} of total after standardising)")
    print(head)
    print("-" * len(head))
    for key, r in rows.items():
        lml = f"{r['lml']:.2f}" + ("^" if key == "svgp" else "")
        print(f"{r['label']:<14}{r['fit_s']:>9.2f}{lml:>12}{r['rmse']:>9.4f}{r['nlpd']:>9.4f}{r['cov95']:>8.3f}"
              f"{1e3 * np.median(r['t1']):>11.3f}{1e3 * np.median(r['t258']):>13.2f}{r['mem']:>9.0f}")
    notes = ["^ SVGP: n x ELBO per sample (a lower bound on the LML)"]
    if "svgp" in rows:
        info = rows["svgp"]["est"].reg.info()
        notes.append(f"SVGP: {info['num_inducing']} inducing points, {rows['svgp']['est'].epochs} epochs, "
                     f"{info['steps']} steps, batch {args.svgp_batch}")
    if "sklearn" in rows and "exact" in rows:
        s, e = rows["sklearn"], rows["exact"]
        notes.append(f"tcp exact / scikit-learn: fit time {e['fit_s'] / s['fit_s']:.3f}, "
                     f"predict-1 {np.median(e['t1']) / np.median(s['t1']):.3f}, "
                     f"predict-258 {np.median(e['t258']) / np.median(s['t258']):.3f}; "
                     f"LML difference {e['lml'] - s['lml']:+.4f}")
    if "svgp" in rows and "exact" in rows:
        notes.append(f"SVGP RMSE / exact RMSE: {rows['svgp']['rmse'] / rows['exact']['rmse']:.4f}")
    if args.n > args.exact_fit_max and "exact" in rows:
        notes.append(f"* exact: hyperparameters fitted on {args.exact_fit_max} of the samples, posterior on all n")
    print("\n".join(notes))
    return rows


if __name__ == "__main__":
    main()
