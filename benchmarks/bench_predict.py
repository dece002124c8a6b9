"""One-frame prediction latency on one CPU core, in the form of the thesis's Table 4.5 (issue 7).

Run:  .venv/bin/python benchmarks/bench_predict.py [--model model.npz] [--image frame.jpg] [--repeats 20]

Pinned to one core (CPU affinity, 1 thread for OpenCV, torch and BLAS). Every row is the median of
``--repeats`` timed calls after ``--warmup`` untimed ones. Without ``--image`` a 1920 x 1080 JPEG frame
of the simulator is used; without ``--model`` the GPs are fitted on random 16-d features with the
thesis's training-set sizes at CD_gate 0.5 (Table 4.1: 1956 uniform, 368 non-uniform samples) — the
prediction cost depends on n and d, not on the values. The thesis's figures (MATLAB, its own machine)
are beside ours; they are not from the same hardware.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"
try:
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
except (AttributeError, OSError):  # not Linux
    pass

import argparse  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

cv2.setNumThreads(1)
torch.set_num_threads(1)

THESIS_N = {"uniform": 1956, "non_uniform": 368}  # thesis Table 4.1, CD_gate 0.5 training samples


def median_time(fn, repeats, warmup):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def fmt(seconds):
    if seconds is None:
        return "-"
    if seconds < 1e-3:
        return f"{seconds * 1e6:.0f} µs"
    return f"{seconds * 1e3:.1f} ms" if seconds < 10 else f"{seconds:.1f} s"


def sim_frame(tmp):
    import dataclasses

    from tcp.data.runlog import read_runlog
    from tcp.sim import sim_small_config, simulate_run

    run = read_runlog(simulate_run(dataclasses.replace(sim_small_config(), frames_per_run=2), 0, tmp))
    return run.image_path(1), run


def synthetic_predictor():
    """Default stages (thesis configs) and GPs of the thesis's training sizes on random features."""
    from omegaconf import OmegaConf

    from tcp.core import plugins
    from tcp.gp.exact import ExactGPRegressor
    from tcp.model.gated import GatedModel
    from tcp.online.predict import Predictor
    from tcp.robot.camera import thesis_calibration
    from tcp.robot.geometry import RobotGeometry
    from tcp.stages.descriptor import SftaConfig
    from tcp.stages.roi import WheelTrackRoiConfig
    from tcp.stages.tnud import ContrastDistanceConfig

    stages = {
        k: plugins.instantiate(OmegaConf.structured(c))
        for k, c in (("tnud", ContrastDistanceConfig), ("roi", WheelTrackRoiConfig), ("descriptor", SftaConfig))
    }
    rng = np.random.default_rng(0)
    d = stages["descriptor"].dim
    n_u, n_nu = THESIS_N["uniform"], THESIS_N["non_uniform"]
    X = rng.normal(size=(n_u + n_nu, d))
    y = X[:, 0] + 0.1 * rng.normal(size=n_u + n_nu)
    label = np.r_[np.zeros(n_u, bool), np.ones(n_nu, bool)]
    model = GatedModel(lambda: ExactGPRegressor(max_iter=5), min_class_samples=10).fit(X, y, label)
    return Predictor(model, stages, thesis_calibration(), RobotGeometry(), source="synthetic GPs (thesis sizes)")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default=None, help="a model.npz (default: GPs of the thesis's sizes on random features)")
    p.add_argument("--image", type=Path, default=None, help="a 1920 x 1080 frame (default: a simulated one)")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    a = p.parse_args(argv)

    from tcp.data.runlog import read_image
    from tcp.online.predict import Predictor
    from tcp.robot.color import srgb_to_lightness
    from tcp.stages.motion import AmplitudeConfig
    from tcp.stages.contrast import contrast_distance_map, lightness_pyramid

    with tempfile.TemporaryDirectory() as tmp:
        image_path = a.image
        if image_path is None:
            image_path, _ = sim_frame(tmp)
        image_bytes = Path(image_path).read_bytes()
        local = Path(tmp) / ("frame" + Path(image_path).suffix)
        local.write_bytes(image_bytes)
        predictor = Predictor.load(a.model) if a.model else synthetic_predictor()
        R, W = a.repeats, a.warmup
        cal, robot = predictor.calibration, predictor.robot
        tnud, roi, desc = predictor.stages["tnud"], predictor.stages["roi"], predictor.stages["descriptor"]
        image = read_image(local)
        rows = {}
        rows["decode"] = median_time(lambda: read_image(local), R, W)
        L = srgb_to_lightness(image)
        rows["lab"] = median_time(lambda: srgb_to_lightness(image), R, W)
        levels = lightness_pyramid(L, tnud.scales)
        rows["pyramid"] = median_time(lambda: lightness_pyramid(L, tnud.scales), R, W)
        maps = []
        for i, level in enumerate(levels):
            rows[f"cd{i}"] = median_time(lambda lv=level: contrast_distance_map(lv, tnud.block), R, W)
            maps.append(contrast_distance_map(level, tnud.block))
        H_, W_ = image.shape[:2]

        def fuse():
            out = maps[0].copy()
            for m in maps[1:]:
                np.maximum(out, cv2.resize(m, (W_, H_), interpolation=cv2.INTER_LINEAR), out=out)
            return out

        rows["fusion"] = median_time(fuse, R, W)
        rp = roi.extract(image, cal, robot)
        rows["roi"] = median_time(lambda: roi.extract(image, cal, robot), R, W)
        rows["tnud_stage"] = median_time(lambda: tnud(image, rp.polygons), R, W)
        rows["texture"] = median_time(lambda: desc.transform(rp.patches), R, W)
        feats = desc.transform(rp.patches)
        from omegaconf import OmegaConf

        from tcp.core import plugins

        motion = plugins.instantiate(OmegaConf.structured(AmplitudeConfig))
        seg = np.random.default_rng(0).normal(1.0, 0.05, size=100)
        rows["motion"] = median_time(lambda: motion(seg, 100.0), R, W)
        model = predictor.model
        for name in ("uniform", "non_uniform"):
            reg = model.regressor_for(name)
            rows[f"gp_{name}"] = median_time(lambda r=reg: r.predict(feats), R, W)
            rows[f"n_{name}"] = model.n_train.get(name, model.n_train.get("pooled"))
        rows["end_to_end"] = median_time(lambda: predictor.predict_file(local), R, W)

    table = [
        ("Decode JPEG (1920 x 1080)", None, rows["decode"]),
        ("sRGB -> L* (whole image)", None, rows["lab"]),
        ("L* pyramid (1, 1/2, 1/4; INTER_AREA)", None, rows["pyramid"]),
        ("Multiscale analysis - contrast distance scale 1 (1080 x 1920)", 0.880, rows["cd0"]),
        ("Multiscale analysis - contrast distance scale 2 (540 x 960)", 0.200, rows["cd1"]),
        ("Multiscale analysis - contrast distance scale 3 (270 x 480)", 0.047, rows["cd2"]),
        ("Multiscale analysis - fusion (refined contrast distance map)", 0.0022, rows["fusion"]),
        ("TNUD as run (maps over the ROI boxes only, thesis §4.2.5)", None, rows["tnud_stage"]),
        ("ROI extraction (2 perspective warps to 100 x 250)", None, rows["roi"]),
        ("Texture extraction (SFTA, both ROIs)", 0.067, rows["texture"]),
        ("Motion feature (amplitude, 1 s at 100 Hz; training only)", 47e-6, rows["motion"]),
        (
            f"Prediction for non-uniform terrains (GP mean + std, 2 ROIs, n={rows['n_non_uniform']})",
            0.100,
            rows["gp_non_uniform"],
        ),
        (f"Predictor for uniform terrains (GP mean + std, 2 ROIs, n={rows['n_uniform']})", 0.022, rows["gp_uniform"]),
        ("End to end: Predictor.predict_file (decode .. GP)", None, rows["end_to_end"]),
    ]
    cpu = (
        next(
            (
                ln.split(":", 1)[1].strip()
                for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")
            ),
            platform.processor(),
        )
        if Path("/proc/cpuinfo").exists()
        else platform.processor()
    )
    w = max(len(r[0]) for r in table)
    print(f"Computation time per frame (thesis Table 4.5), one core, median of {R} after {W} warm-up calls")
    print(
        f"CPU: {cpu}; torch {torch.__version__}, OpenCV {cv2.__version__}, numpy {np.__version__}; model: {predictor.source}"
    )
    print(f"{'Process'.ljust(w)}  {'thesis':>10}  {'tcp':>10}")
    print(f"{'-' * w}  {'-' * 10}  {'-' * 10}")
    for name, thesis, ours in table:
        print(f"{name.ljust(w)}  {fmt(thesis):>10}  {fmt(ours):>10}")
    return rows


if __name__ == "__main__":
    main()
