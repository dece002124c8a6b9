"""Per-sample update cost of the incremental exact GP on one core (issue 32, item 2): an update must cost at
most 20 ms at a budget of 2,000 samples.

    .venv/bin/python benchmarks/bench_incremental.py [--budgets 500,1000,2000] [--updates 100] [--d 16]
                                                     [--block 10] [--refactor-repeats 5] [--cpu 0]

Pinned to one core (``taskset``; numpy's BLAS and torch with one thread). The hyperparameters are an
``ExactGPRegressor()`` fitted once on 300 samples (16-d features, as the texture descriptors'; a smooth
function plus noise); every :class:`~tcp.gp.incremental.IncrementalGP` starts from them with no sample
(``keep_samples=False``) and is filled in blocks to ``budget - updates`` samples, untimed. Then, per budget:

``add``
    ``--updates`` single-sample :meth:`~tcp.gp.incremental.IncrementalGP.add` calls below the budget (n
    from ``budget - updates`` to ``budget``): the bordered Cholesky step and ``alpha``.
``add+evict oldest`` / ``add+evict redundant``
    ``--updates`` single-sample adds at the budget, each removing one sample by the policy (the oldest: always
    the first row, so the whole trailing block is updated; the redundant: wherever ``diag(K^{-1})`` peaks).
``block of k``
    ``--block`` samples per add at the budget (oldest), the time per sample.
``refactor``
    the baseline, measured in the same run: ``ExactGPRegressor.from_state(inc.get_state())`` at n = budget,
    the batch GP refactorised from scratch on the same samples (``--refactor-repeats`` times).
``predict 1 point`` / ``predict 1 point, batch GP``
    :meth:`~tcp.gp.incremental.IncrementalGP.predict` of one point (a triangular solve with the factor) against
    the batch GP's (a triangular product with its cached ``L^{-1}``), at n = budget.

Each cell is the median and the 95th percentile of the per-call wall times. On a shared machine they carry
its load (printed before and after).
"""

from __future__ import annotations

from common import cpu_name, pin_to_one_core  # noqa: E402  (standard library only: before numpy)

pin_to_one_core(__file__)

import argparse  # noqa: E402
import os  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

GOAL_MS, GOAL_BUDGET = 20.0, 2000


def synthetic(n, d, seed):
    """``X (n, d)`` standard normal, ``y`` a smooth function of a few features plus Gaussian noise (sd 0.2)."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    y = np.sin(X[:, 0]) + 0.5 * X[:, 1] - 0.3 * np.cos(X[:, 2] * X[:, 3]) + 0.2 * rng.normal(size=n)
    return X, y


def timed(fn, calls):
    """Wall seconds of ``fn(i)`` for i in range(calls)."""
    out = []
    for i in range(calls):
        t = time.perf_counter()
        fn(i)
        out.append(time.perf_counter() - t)
    return np.array(out)


def filled(state, budget, policy, X, y, n):
    from tcp.gp.incremental import IncrementalGP

    inc = IncrementalGP.from_state(state, budget=budget, policy=policy, keep_samples=False)
    for start in range(0, n, 250):
        inc.add(X[start : min(start + 250, n)], y[start : min(start + 250, n)])
    return inc


def measure(state, budget, args):
    """The per-call times (seconds) of every row at one budget."""
    from tcp.gp.exact import ExactGPRegressor

    u, k = args.updates, args.block
    X, y = synthetic(budget + (u + 1) * max(k, 1) + u, args.d, seed=budget)
    out = {}
    inc = filled(state, budget, "oldest", X, y, budget - u)
    out["add"] = timed(
        lambda i: inc.add(X[budget - u + i : budget - u + i + 1], y[budget - u + i : budget - u + i + 1]), u
    )
    assert inc.n == budget
    base = budget
    out["add+evict oldest"] = timed(lambda i: inc.add(X[base + i : base + i + 1], y[base + i : base + i + 1]), u)
    base += u
    out[f"block of {k}, per sample"] = timed(
        lambda i: inc.add(X[base + i * k : base + (i + 1) * k], y[base + i * k : base + (i + 1) * k]), u // 4
    ) / max(k, 1)
    assert inc.n == budget
    red = filled(state, budget, "redundant", X, y, budget)
    out["add+evict redundant"] = timed(lambda i: red.add(X[base + i : base + i + 1], y[base + i : base + i + 1]), u)
    snapshot = inc.get_state()
    out["refactor"] = timed(lambda i: ExactGPRegressor.from_state(snapshot), args.refactor_repeats)
    batch = ExactGPRegressor.from_state(snapshot)
    out["predict 1 point"] = timed(lambda i: inc.predict(X[i : i + 1]), u)
    out["predict 1 point, batch GP"] = timed(lambda i: batch.predict(X[i : i + 1]), u)
    return out


def fmt(seconds):
    return f"{seconds * 1e3:.2f} ms" if seconds < 10 else f"{seconds:.1f} s"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budgets", default="500,1000,2000")
    ap.add_argument("--updates", type=int, default=100, help="timed updates per row")
    ap.add_argument("--d", type=int, default=16, help="features")
    ap.add_argument("--block", type=int, default=10, help="samples per add in the block row")
    ap.add_argument("--refactor-repeats", type=int, default=5)
    ap.add_argument("--cpu", default="0", help="the core taskset pins to (read before argparse)")
    ap.add_argument("--no-pin", action="store_true")
    args = ap.parse_args(argv)
    budgets = [int(b) for b in args.budgets.split(",")]

    from tcp.gp.exact import ExactGPRegressor

    load0 = os.getloadavg()
    X0, y0 = synthetic(300, args.d, seed=0)
    reg = ExactGPRegressor().fit(X0, y0)
    state = reg.get_state()
    results = {b: measure(state, b, args) for b in budgets}
    load1 = os.getloadavg()

    info = reg.info()
    print(
        f"tcp incremental exact GP: update cost per sample, d = {args.d}, RBF (outputscale {info['outputscale']:.3g}, "
        f"lengthscale {info['lengthscale']:.3g}, noise {info['noise']:.3g}, standardised), {args.updates} timed updates a row"
    )
    print(
        f"cpu: {cpu_name()}, affinity {sorted(os.sched_getaffinity(0))} of {os.cpu_count()} cores; threads: "
        f"OMP={os.environ.get('OMP_NUM_THREADS')}, OPENBLAS={os.environ.get('OPENBLAS_NUM_THREADS')}, "
        f"torch={torch.get_num_threads()}"
    )
    print(
        f"load average (1, 5, 15 min): before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}"
    )
    print()
    rows = list(next(iter(results.values())))
    print("| update | " + " | ".join(f"budget {b}: median / p95" for b in budgets) + " |")
    print("|---|" + "---|" * len(budgets))
    for row in rows:
        cells = [f"{fmt(np.median(results[b][row]))} / {fmt(np.percentile(results[b][row], 95))}" for b in budgets]
        print(f"| {row} | " + " | ".join(cells) + " |")
    ratio = [np.median(results[b]["refactor"]) / np.median(results[b]["add+evict oldest"]) for b in budgets]
    print("| refactor / add+evict oldest (medians) | " + " | ".join(f"{r:.0f}x" for r in ratio) + " |")
    print()
    if GOAL_BUDGET in results:
        worst = max(np.median(v) for k, v in results[GOAL_BUDGET].items() if k.startswith(("add", "block")))
        verdict = "met" if worst * 1e3 <= GOAL_MS else "NOT met"
        print(
            f"goal (issue 32): an update <= {GOAL_MS:g} ms at budget {GOAL_BUDGET} on one core: {verdict} (worst median {fmt(worst)})"
        )


if __name__ == "__main__":
    main()
