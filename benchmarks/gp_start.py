"""How tcp's exact GP chooses its first start (issue 16): the candidates, measured on seeds apart from the benchmark's.

    .venv/bin/python benchmarks/gp_start.py                 # n = 1500, the five families of bench_gp.py, seeds 100-104
    .venv/bin/python benchmarks/gp_start.py --n 600 --seeds 200,201 --threads 2

Every candidate fits tcp's ``ExactGPRegressor()`` (the default config, only the first start differs) on the
same standardised arrays of :func:`bench_gp.family_data`. Per family it prints the median over the seeds of
the seconds to reach within ``--tol`` of the best LML any candidate found on that data set (the start's own
cost included: the fit's clock starts before it), the seconds to stop, the evaluations of the full data,
and the worst seed's LML below that best. The rule tcp uses (``ExactGPRegressor._start``) was chosen on
this script's default seeds, which ``bench_gp.py`` (seeds 0-4) does not use.

Candidates (``raw:<name>``: the same start, L-BFGS-B in GPyTorch's raw parameters instead of the log
hyperparameters, as tcp optimised before issue 16):

* ``sqrt_d``: output scale 1, length scale sqrt(d), noise 0.1 (tcp's start before issue 16).
* ``median``: the length scale from the median pairwise distance (of up to 1,000 rows) over sqrt(2) (on
  independent standardised features about sqrt(d); on correlated ones shorter), the rest as ``sqrt_d``.
* ``sqrt_d+nn``, ``median+nn``: the noise from the targets' nearest-neighbour differences
  (``tcp.gp.optimise._nearest_neighbour_noise``, clipped to ``_NOISE_START``), output scale 1.
* ``median+nn/split``: ``median+nn`` with the output scale 1 - noise (the standardised target's variance split).
* ``sub256``, ``sub512``: the optimum of a fit on a random subsample of 256 (512) rows from ``sqrt_d``, to
  looser tolerances.
* ``tcp``: what ``ExactGPRegressor`` does now (``sqrt_d+nn``).

Measured 2026-12-18 on the shared 2-core AMD EPYC (1 thread, load average 1.3-4.6), n = 1,500, seeds
100-104, median over the seeds of the evaluations to reach within 0.01 of the best LML:

```
candidate          gp_prior  smooth  latent  step  sfta
raw:sqrt_d               10      10      12    24    15
sqrt_d                   14      12      10    23    13
raw:sqrt_d+nn             9      12      13    22    11
sqrt_d+nn                10      10      10    13     9
median+nn                10      11      12    13     9
median+nn/split           9      11      11    12     8
raw:median+nn/split      10      12      14    20     8
```

(at n = 800, ``sub256`` reached a local optimum 33.3 nats below the best on one ``smooth`` seed).
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from bench_gp import FAMILIES, default_run_samples, family_data, thread_limits, time_to_reach
from common import cpu_name


def _median_distance(Xs, rng, m=1000):
    """Median pairwise distance among up to ``m`` random rows of ``Xs`` (torch, standardised)."""
    import torch

    rows = rng.choice(Xs.shape[0], size=min(m, Xs.shape[0]), replace=False)
    A = Xs[torch.as_tensor(rows)]
    d = torch.cdist(A, A)
    iu = torch.triu_indices(len(rows), len(rows), 1)
    return float(d[iu[0], iu[1]].median())


def _nn_noise(Xs, ys, seed):
    """tcp's nearest-neighbour noise estimate, clipped as ``ExactGPRegressor._start`` clips it."""
    from tcp.gp.optimise import _NOISE_START, _nearest_neighbour_noise

    return min(max(_nearest_neighbour_noise(Xs, ys, seed), _NOISE_START[0]), _NOISE_START[1])


def _subsample_start(Xs, ys, m, seed):
    """The optimum of ``ExactGPRegressor(max_iter=...)`` on ``m`` random rows (from ``sqrt_d``), to looser
    tolerances (a projected gradient of 1e-4, a relative loss change of 1e-7)."""
    from tcp.gp.exact import ExactGPRegressor

    class Loose(ExactGPRegressor):
        PGTOL = 1e-4
        FTOL = 1e-7

        def _start(self, Xs, ys, model, likelihood):
            return self._default_start(Xs.shape[1])

    rows = np.random.default_rng(seed).choice(Xs.shape[0], size=min(m, Xs.shape[0]), replace=False)
    info = Loose().fit(Xs.numpy()[rows], ys.numpy()[rows]).info()
    return {"outputscale": info["outputscale"], "lengthscale": info["lengthscale"], "noise": info["noise"]}


def candidate(name: str):
    """An ``ExactGPRegressor()`` whose first start is candidate ``name``'s."""
    from tcp.gp import exact

    raw = name.startswith("raw:")
    name = name[4:] if raw else name

    class Candidate(exact.ExactGPRegressor):
        _LOG_SPACE = not raw

        def _start(self, Xs, ys, model, likelihood):
            d = Xs.shape[1]
            rng = np.random.default_rng(self.seed)
            if name == "sqrt_d":
                return self._default_start(d)
            if name == "median":
                return {"outputscale": 1.0, "lengthscale": _median_distance(Xs, rng) / math.sqrt(2), "noise": 0.1}
            if name == "median+nn":
                noise = _nn_noise(Xs, ys, self.seed)
                return {"outputscale": 1.0, "lengthscale": _median_distance(Xs, rng) / math.sqrt(2), "noise": noise}
            if name == "sqrt_d+nn":
                noise = _nn_noise(Xs, ys, self.seed)
                return {"outputscale": 1.0, "lengthscale": math.sqrt(d), "noise": noise}
            if name == "median+nn/split":  # the target's variance (1) split into signal and noise
                noise = _nn_noise(Xs, ys, self.seed)
                return {
                    "outputscale": 1.0 - noise,
                    "lengthscale": _median_distance(Xs, rng) / math.sqrt(2),
                    "noise": noise,
                }
            if name.startswith("sub"):
                return _subsample_start(Xs, ys, int(name[3:]), self.seed)
            if name == "tcp":
                return super()._start(Xs, ys, model, likelihood)
            raise ValueError(f"unknown candidate {name!r}")

    return Candidate()


CANDIDATES = (
    "raw:sqrt_d",
    "sqrt_d",
    "median",
    "raw:sqrt_d+nn",
    "sqrt_d+nn",
    "median+nn",
    "median+nn/split",
    "sub256",
    "tcp",
)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1500)
    ap.add_argument("--d", type=int, default=16)
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--seeds", default="100,101,102,103,104")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--tol", type=float, default=0.01)
    ap.add_argument("--candidates", default=",".join(CANDIDATES))
    args = ap.parse_args(argv)
    families = [f for f in args.families.split(",") if f]
    seeds = [int(s) for s in args.seeds.split(",")]
    names = [c for c in args.candidates.split(",") if c]
    load0 = os.getloadavg()
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores, {args.threads} thread(s); load average {load0[0]:.2f}")
    sfta = default_run_samples() if "sfta" in families else None
    head = (
        f"{'family':<9}{'candidate':<20}{'-> s':>7}{'stop s':>8}{'-> evals [worst]':>17}{'evals':>7}{'worst gap':>11}"
    )
    lines = [head, "-" * len(head)]
    with thread_limits(args.threads):
        for fam in families:
            runs = {c: [] for c in names}
            for seed in seeds:
                X, y = family_data(fam, args.n, args.d, seed, sfta)
                for c in names:  # interleaved, so the machine's load hits every candidate alike
                    reg = candidate(c)
                    t0 = time.perf_counter()
                    reg.fit(X, y)
                    stop = time.perf_counter() - t0
                    runs[c].append(
                        {
                            "stop": stop,
                            "lml": reg.info()["lml"],
                            "evals": reg.info()["evaluations"],
                            "trace": [(t - t0, v) for t, v in reg._trace],
                        }
                    )
            for c in names:
                best = [max(runs[k][i]["lml"] for k in names) for i in range(len(seeds))]
                reach = [time_to_reach(r["trace"], b - args.tol) for r, b in zip(runs[c], best)]
                reach_evals = [
                    next((i + 1 for i, (_, v) in enumerate(r["trace"]) if v >= b - args.tol), math.inf)
                    for r, b in zip(runs[c], best)
                ]
                gap = max(b - r["lml"] for r, b in zip(runs[c], best))
                evals = f"{np.median(reach_evals):.0f} [{max(reach_evals):.0f}]"
                lines.append(
                    f"{fam:<9}{c:<20}{np.median(reach):>7.2f}{np.median([r['stop'] for r in runs[c]]):>8.2f}"
                    f"{evals:>17}{np.median([r['evals'] for r in runs[c]]):>7.0f}{gap:>11.4f}"
                )
            print("\n".join(lines[-len(names) :]), flush=True)
    load1 = os.getloadavg()
    print(
        f"\nn = {args.n}, seeds {seeds}; medians over the seeds; load average {load0[0]:.2f} before, {load1[0]:.2f} after\n"
    )
    print("\n".join(lines))


if __name__ == "__main__":
    main()
