"""Per-frame cost of the image stages on one core, beside the thesis's Table 4.5 (issue 4).

    .venv/bin/python benchmarks/bench_frame.py [--frames 4] [--runs 40] [--warmup 5] [--cpu 0]

Frames: 1920 x 1080 JPEG (quality 95) frames rendered by the simulator (``tcp.sim.simulate_run`` with
``sim_small_config()``, ``--frames`` of them, into a temporary folder), or the frames of an existing
run-log folder (``--run-dir``). The stages are the default ones (``tnud=contrast_distance`` with
``roi_only``, ``roi=wheel_tracks``, ``descriptor=sfta`` thesis variant, ``motion=amplitude``).

One core: the script re-executes itself under ``taskset -c <cpu>`` when ``taskset`` exists (``--no-pin``
to skip) and runs numpy/OpenBLAS, OpenCV and torch with one thread. Every stage is warmed up, then
timed ``--runs`` times, the stages interleaved run by run (a burst of load on a shared machine hits all
stages alike); the table gives the median and the 90th percentile. The load average is printed before
and after: on a loaded machine the medians are pessimistic.

The per-scale TNUD rows split the stage's work with the same internal functions the stage calls
(level resize, the level's global mean/std, its CD map over both ROI boxes, upscaled); the "TNUD
stage" row times the stage itself, L* conversion included. Decoding is ``cv2.imdecode`` + BGR->RGB of
bytes already in memory (the file read is left out).
"""

from __future__ import annotations

import os
import sys

from common import pin_to_one_core  # noqa: E402  (standard library only: before numpy)

pin_to_one_core(__file__)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)
try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover - torch is a dependency, but the image stages do not need it
    torch = None

from tcp.data.runlog import read_runlog  # noqa: E402
from tcp.robot.color import srgb_to_lightness  # noqa: E402
from tcp.stages import contrast as C  # noqa: E402
from tcp.stages import tnud as T  # noqa: E402
from tcp.stages.descriptor import Sfta  # noqa: E402
from tcp.stages.motion import AmplitudeDistance  # noqa: E402
from tcp.stages.roi import WheelTrackRoi  # noqa: E402

# Thesis Table 4.5 (Bekhti, §4.2.5), as printed. Its TNUD rows are whole-image maps at 1080 x 1920,
# 540 x 960 and 270 x 480; "texture extraction" is SFTA (per ROI or per frame is not stated).
THESIS = {
    "tnud_s1": "880 ms",
    "tnud_s2": "200 ms",
    "tnud_s3": "47 ms",
    "tnud_all": "1,129 ms (sum)",
    "fusion": "2.2 ms",
    "sfta": "67 ms",
    "motion": "47 us",
    "pred_nonuniform": "100 ms",
    "pred_uniform": "22 ms",
}
GOAL_MS = 20.0


def simulate_frames(n_frames, out_dir):
    from tcp.sim import sim_small_config, simulate_run

    cfg = dataclasses.replace(sim_small_config(), frames_per_run=int(n_frames))
    return simulate_run(cfg, 0, out_dir)


def decode(data):
    img = cv2.imdecode(data, cv2.IMREAD_COLOR)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class Frame:
    """Everything a stage needs for one frame, precomputed once so that each stage is timed alone."""

    def __init__(self, data, run, roi, tnud):
        self.data = data
        self.image = decode(data)
        rp = roi.extract(self.image, run.calibration, run.robot)
        self.polygons, self.patches = rp.polygons, rp.patches
        self.L = srgb_to_lightness(self.image)
        self.masks = tnud._roi_masks(self.polygons, self.image.shape[:2])
        self.levels = C.lightness_pyramid(self.L, tnud.scales)
        self.stats = [C._mean_std(level) for level in self.levels]
        if any(box is None for box, _ in self.masks):
            raise SystemExit("a ROI has no pixel inside the image: this frame cannot be timed")
        self.maps = [self.scale_maps(level, stat, tnud.block) for level, stat in zip(self.levels, self.stats)]

    def scale_maps(self, level, stat, block):
        shape = self.image.shape[:2]
        return [C._level_cd_map(level, stat, shape, block, box) for box, _ in self.masks]


def tnud_scale_work(frame, i, scale, block):
    """The work of one pyramid scale as the stage does it: the level (resized from the full plane or
    from a finer level), its global mean/std, its CD map over both ROI boxes upscaled to full size."""
    level = C._next_level(frame.L, frame.levels[:i], C._scaled_size(frame.L.shape, scale))
    stat = C._mean_std(level)
    return frame.scale_maps(level, stat, block)


def fusion_and_decision(frame, tnud):
    """Max over the scales' maps, the ROI pixels, the stored top values and the label."""
    values = []
    for j, (_box, mask) in enumerate(frame.masks):
        fused = frame.maps[0][j].copy()  # the stage writes into scale 1's fresh map; here it is kept for the next run
        for maps in frame.maps[1:]:
            np.maximum(fused, maps[j], out=fused)
        values.append(fused[mask])
    n = np.array([v.size for v in values], dtype=np.int64)
    k = int(np.floor(tnud.max_pixel_gate * int(n.sum()))) + 1
    res = T.TnudResult(top_cd=np.stack([T.top_values(v, k) for v in values]), roi_pixels=n)
    return tnud.label(res)


def gp_predictor(n_train, dim, seed=0):
    """An exact GP on n_train synthetic samples (hyperparameters barely fitted: prediction cost does not
    depend on their values), to time the prediction of one frame's two samples."""
    from tcp.gp.exact import ExactGPRegressor

    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n_train, dim))
    y = np.sin(X[:, 0]) + 0.1 * rng.normal(size=n_train)
    return ExactGPRegressor(max_iter=1).fit(X, y), rng.normal(size=(2, dim))


def fmt(seconds):
    if seconds is None:
        return "-"
    if seconds < 1e-3:
        return f"{seconds * 1e6:.1f} us"
    return f"{seconds * 1e3:.2f} ms"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4, help="frames to simulate, or to use from --run-dir (default 4)")
    ap.add_argument("--run-dir", type=Path, default=None, help="use this run-log folder's frames instead")
    ap.add_argument("--runs", type=int, default=40, help="timed runs per stage (default 40)")
    ap.add_argument("--warmup", type=int, default=5, help="untimed runs per stage first (default 5)")
    ap.add_argument("--cpu", default="0", help="core to pin to with taskset (default 0)")
    ap.add_argument("--no-pin", action="store_true", help="do not re-execute under taskset")
    ap.add_argument(
        "--gp-train", type=int, default=1200, help="training samples of the GP timed for prediction (0: skip)"
    )
    args = ap.parse_args(argv)

    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="tcp-bench-") as tmp:
        if args.run_dir is None:
            t0 = time.perf_counter()
            run_dir = simulate_frames(args.frames, tmp)
            source = f"{args.frames} simulated frames (tcp.sim.simulate_run, sim_small_config), {time.perf_counter() - t0:.0f} s to render"
        else:
            run_dir = args.run_dir
            source = f"frames of {run_dir}"
        run = read_runlog(run_dir)
        n = min(len(run.frame_id), args.frames)
        roi, tnud, sfta, motion = WheelTrackRoi(), T.ContrastDistanceTnud(), Sfta(), AmplitudeDistance()
        tnud_full = T.ContrastDistanceTnud(roi_only=False)  # the thesis's whole-image maps, for comparison
        frames = [Frame(np.fromfile(run.image_path(i), dtype=np.uint8), run, roi, tnud) for i in range(n)]
    H, W = frames[0].image.shape[:2]
    # one motion segment: the robot origin over ROI length + wheelbase (pairing.window=wheels)
    z_near, z_far = roi.ground_interval(run.calibration)
    seg_len = int(round((z_far - z_near + run.robot.wheelbase) / 0.2 * run.imu_rate))
    segment = np.ascontiguousarray(run.imu_az[len(run.imu_az) // 2 : len(run.imu_az) // 2 + seg_len])
    gp = gp_predictor(args.gp_train, sfta.dim) if (args.gp_train > 0 and torch is not None) else None

    cal, robot = run.calibration, run.robot
    fs = run.imu_rate  # a property computed from the IMU clock: read once, as the dataset build does

    def pipeline(f):  # the goal: TNUD (3 scales, fusion, decision) + two ROI warps + two SFTA vectors
        rp = roi.extract(f.image, cal, robot)
        tnud.label(tnud(f.image, rp.polygons))
        return sfta.transform(rp.patches)

    def pipeline_with_decode(f):
        image = decode(f.data)
        rp = roi.extract(image, cal, robot)
        tnud.label(tnud(image, rp.polygons))
        return sfta.transform(rp.patches)

    rows = [  # key, label, thesis key, function of the frame
        ("decode", "JPEG decode (imdecode + BGR->RGB)", None, lambda f: decode(f.data)),
        ("lstar", "L* conversion (eq. 3.2-3.5, whole image)", None, lambda f: srgb_to_lightness(f.image)),
    ]
    for i, s in enumerate(tnud.scales):
        h, w = C._scaled_size((H, W), s)[::-1]
        rows.append(
            (
                f"tnud_s{i + 1}",
                f"TNUD scale {i + 1} ({w}x{h}; ROI boxes only)",
                f"tnud_s{i + 1}",
                lambda f, i=i, s=s: tnud_scale_work(f, i, s, tnud.block),
            )
        )
    rows += [
        ("fusion", "TNUD fusion (max) + decision", "fusion", lambda f: fusion_and_decision(f, tnud)),
        (
            "tnud",
            "TNUD stage (L* + 3 scales + fusion + decision)",
            None,
            lambda f: tnud.label(tnud(f.image, f.polygons)),
        ),
        (
            "tnud_full",
            "TNUD stage, whole-image maps (roi_only=false)",
            "tnud_all",
            lambda f: tnud_full.label(tnud_full(f.image, f.polygons)),
        ),
        ("roi", "ROI warps (two, + gray)", None, lambda f: roi.extract(f.image, cal, robot)),
        ("sfta", "SFTA (two patches, 16 values each)", "sfta", lambda f: sfta.transform(f.patches)),
        ("motion", "motion feature (amplitude, one segment, cold)", "motion", lambda f: motion(segment, fs)),
        (
            "motion_warm",
            "motion feature (mean of 100 back-to-back)",
            "motion",
            lambda f: [motion(segment, fs) for _ in range(100)],
        ),
    ]
    if gp is not None:
        model, Xq = gp
        rows.append(
            (
                "predict",
                f"GP prediction (2 samples, n_train={args.gp_train}, d={sfta.dim})",
                "pred_nonuniform",
                lambda f: model.predict(Xq),
            )
        )
    rows += [
        ("total", "TNUD + ROI warps + SFTA, decoding excluded", None, pipeline),
        ("total_dec", "TNUD + ROI warps + SFTA, decoding included", None, pipeline_with_decode),
    ]

    times = {key: [] for key, *_ in rows}
    cpu = {key: [] for key, *_ in rows}
    for r in range(args.warmup + args.runs):
        f = frames[r % len(frames)]
        for key, _, _, fn in rows:
            c0 = time.thread_time()
            t0 = time.perf_counter()
            fn(f)
            dt = time.perf_counter() - t0
            dc = time.thread_time() - c0
            if r >= args.warmup:
                times[key].append(dt)
                cpu[key].append(dc)
    load1 = os.getloadavg()

    for d in (times, cpu):
        d["motion_warm"] = [t / 100 for t in d["motion_warm"]]
    med = {k: float(np.median(v)) for k, v in times.items()}
    p90 = {k: float(np.percentile(v, 90)) for k, v in times.items()}
    cmed = {k: float(np.median(v)) for k, v in cpu.items()}
    print(f"tcp per-frame benchmark: {W}x{H}, {source}")
    print(
        f"cpu: {platform.processor() or platform.machine()}, affinity {sorted(os.sched_getaffinity(0))}, "
        f"threads: OMP/OPENBLAS/MKL={os.environ.get('OMP_NUM_THREADS')}, cv2={cv2.getNumThreads()}, "
        f"torch={torch.get_num_threads() if torch is not None else '-'}"
    )
    print(
        f"numpy {np.__version__}, OpenCV {cv2.__version__}, python {platform.python_version()}; "
        f"{args.runs} runs after {args.warmup} warm-up, stages interleaved"
    )
    print(
        f"load average (1, 5, 15 min): before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, "
        f"after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} on {os.cpu_count()} cores"
    )
    print()
    w = max(len(label) for _, label, _, _ in rows)
    print(f"{'stage':<{w}}  {'thesis (Table 4.5)':>18}  {'ours median':>12}  {'ours p90':>10}  {'CPU median':>10}")
    print("-" * (w + 60))
    for key, label, tkey, _ in rows:
        if key == "total":
            print("-" * (w + 60))
        thesis = THESIS.get(tkey, "-") if tkey else "-"
        if key == "predict":
            thesis = f"{THESIS['pred_nonuniform']} / {THESIS['pred_uniform']}"
        if key == "total":
            thesis = "1,196 ms (sum)"
        print(f"{label:<{w}}  {thesis:>18}  {fmt(med[key]):>12}  {fmt(p90[key]):>10}  {fmt(cmed[key]):>10}")
    parts = sum(med[k] for k in ("lstar", "fusion", "roi", "sfta")) + sum(
        med[f"tnud_s{i + 1}"] for i in range(len(tnud.scales))
    )
    print("-" * (w + 60))
    print(
        "wall-clock median and 90th percentile; CPU median: this thread's CPU time (time.thread_time), which\n"
        "leaves out the time the core spent on other processes, so it is the steadier figure on a shared machine"
    )
    print(
        f"sum of the stage medians (L* + scales + fusion + ROI + SFTA): {fmt(parts)}; "
        f"goal <= {GOAL_MS:.0f} ms per frame median: {'met' if med['total'] * 1e3 <= GOAL_MS else 'NOT met'} "
        f"({fmt(med['total'])})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
