"""Fuzz suite (issue 12): seeded, structure-aware mutations of every input tcp reads.

Each class mutates *values*, not syntax, of a valid base input (a tiny run log written by
:class:`tcp.data.runlog.RunLogWriter`, a tiny model, a ROS 1 bag of the run log, an HTTP request body), so that
most cases get past the first parser (YAML, CSV, JPEG, npz/JSON, bag container and messages, JSON body) and
reach the code beyond it: the run-log checks, pairing, the motion target, the image stages, model loading and
prediction. Every case must end in success or in a :class:`tcp.core.errors.TcpError` whose message names the file
(or the request); any other exception fails the class. "Past the first parser" is measured, not assumed: a
spy wraps the first parser as the code calls it (``yaml.safe_load`` in ``read_runlog``, ``read_csv`` of the
mutated file, ``read_image``, ``read_model_document``, the bag reader ``_read_streams``, MLflow's request
parser) and records that it returned. At least half the cases of each class must get past it, but for the
``header`` class, whose images declare sizes their data do not hold and are meant to stop at the header. Every case
runs with the CWD, ``HOME`` and ``TCP_CACHE_DIR`` in a temporary folder, and the repository tree and the
session cache are the same before and after each class.

Run ``pytest -s tests/test_fuzz.py`` to see the per-class counts; ``TCP_FUZZ_SEED=<n>`` draws another set of cases.
"""

from __future__ import annotations

import base64
import csv
import json
import os
import shutil
import traceback
import types
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

import tcp.data.rosbag.reader as bag_reader
import tcp.data.runlog as runlog
import tcp.online.predictor as predict
from tcp.core.errors import FrameError, InputError, TcpError
from tcp.data.rosbag.sidefile import SIDE_FILE, side_file_path
from tcp.data.rosbag.topics import _typestore
from tcp.data.rosbag.writer import MessageFactory, bag_messages, write_rosbag1

pytestmark = pytest.mark.slow  # the fuzz suite: hundreds of mutated inputs through the readers, each in its own folder

REPO = Path(__file__).resolve().parents[1]
N_FRAMES = 4
FRAME_T = (1.5, 2.0, 2.5, 3.0)  # s; the robot drives at SPEED from t = 1 s to the end, DURATION
SPEED = 0.5  # m/s
DURATION = 6.0  # s: the last frame's pairing window (about 0.9 m ahead of it) is reached
MIN_PAST_PARSER = 0.5
MIN_PAST_PARSER_OF = {"header": 0.0}  # declared sizes: refused by the header check, before any decoding

# value mutations: NaN, inf, negative and wrong-type values
YAML_VALUES = [
    float("nan"),
    float("inf"),
    float("-inf"),
    -1,
    -1e300,
    0,
    1e300,
    "abc",
    "",
    None,
    True,
    [1, 2],
    {"a": 1},
    [],
    2**70,
]
CSV_VALUES = [
    "nan",
    "NaN",
    "inf",
    "-inf",
    "-1",
    "-1e300",
    "1e300",
    "0",
    "abc",
    "",
    "0x10",
    "1_000",
    " 3 ",
    "True",
    "1e-320",
    "9" * 30,
]


# ---- base inputs, built once -----------------------------------------------------------------------


def _texture(rng, h=1080, w=1920):
    """A ground-like RGB texture: smoothed noise, so JPEG has real scan data."""
    small = rng.integers(0, 255, (h // 8, w // 8, 3), dtype=np.uint8)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(img.astype(np.int16) + rng.integers(-20, 20, (h, w, 3)), 0, 255).astype(np.uint8)


def write_base_run(root):
    """A 4-frame run log (JPEG, thesis camera, wheels) whose every frame pairs with the IMU."""
    from tcp.robot.camera import thesis_calibration
    from tcp.robot.geometry import RobotGeometry

    rng = np.random.default_rng(12)
    robot = RobotGeometry()
    w = runlog.RunLogWriter(root, "fuzz", thesis_calibration(), robot, image_format="jpg", jpeg_quality=90)
    for t in FRAME_T:
        w.add_frame(t, _texture(rng))
    t = np.round(np.arange(0.0, DURATION, 0.01), 6)
    w.set_imu(t, 1.0 + 0.05 * rng.standard_normal(t.size), unit="g")
    tw = np.round(np.arange(0.0, DURATION, 0.05), 6)
    omega = np.where(tw >= 1.0, SPEED / robot.wheel_radius, 0.0)
    w.set_wheels(tw, omega, omega * (1 + 0.01 * np.sin(tw)))
    return w.close()


def train_tiny_model(path, stages, stage_cfgs, regressor_cfg, pairing_cfg, calibration, robot):
    """A gated model fitted on synthetic features of the descriptor's size, saved as tcp.experiment saves it."""
    from tcp.model.gated import GatedModel

    rng = np.random.default_rng(3)
    d = stages["descriptor"].dim
    X = rng.normal(size=(36, d))
    label = np.r_[np.zeros(18, bool), np.ones(18, bool)]
    y = np.where(label, 2.0 + np.sin(X[:, 0]), 1.0 + 0.3 * X[:, 1]) + 0.05 * rng.normal(size=36)
    model = GatedModel(stages["regressor"], min_class_samples=4, gated=True).fit(X, y, label)
    meta = {
        "stages": stage_cfgs,
        "regressor": regressor_cfg,
        "tnud_enabled": True,
        "calibration": calibration.to_dict(),
        "robot": robot.to_dict(),
        "feature_names": [f"f{i}" for i in range(d)],
        "combine": pairing_cfg["combine"],
    }
    return model.save(path, meta=meta)


@pytest.fixture(scope="module")
def module_cache(tmp_path_factory):
    """The cache in effect for this module (its base inputs' bag frames and feature entries are built there):
    private to the module, so that the check that no case writes into it sees only what this module did,
    also when other tests run beside it (pytest-xdist) and use the run's shared cache."""
    d = tmp_path_factory.mktemp("fuzz-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TCP_CACHE_DIR", str(d))
        yield d


@pytest.fixture(scope="module")
def base(tmp_path_factory, module_cache):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tcp.core import plugins
    from tcp.cli import conf_dir
    from tcp.experiment import STAGE_KINDS, build_stages

    d = tmp_path_factory.mktemp("fuzz-base")
    plugins.register_stages(conf_dir())
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=sim_small", "regressor.max_iter=25"])
    stages = build_stages(cfg)
    stage_cfgs = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in STAGE_KINDS}
    pairing_cfg = OmegaConf.to_container(cfg.pairing, resolve=True)
    run_path = write_base_run(d / "run")
    run = runlog.read_runlog(run_path)
    model_path = train_tiny_model(
        d / "model.npz",
        stages,
        stage_cfgs,
        OmegaConf.to_container(cfg.regressor, resolve=True),
        pairing_cfg,
        run.calibration,
        run.robot,
    )
    predictor = predict.Predictor.load(model_path)
    bag_path = write_rosbag1(run, d / "bag" / "run")
    ts = _typestore("rosbag1")
    raw = [
        (ns, key, typename, ts.serialize_ros1(msg, typename))
        for ns, key, typename, msg in bag_messages(run, MessageFactory(ts))
    ]
    b = {
        "dir": d,
        "stages": stages,
        "pairing": pairing_cfg,
        "run": run_path,
        "model": model_path,
        "predictor": predictor,
        "bag": bag_path,
        "bag_raw": raw,
        "typestore": ts,
        "image": run.image_path(0).read_bytes(),
    }
    # the base inputs themselves succeed and reach every later stage
    paired = downstream(run, b, images=True)
    assert paired == N_FRAMES, f"the base run log pairs {paired} of {N_FRAMES} frames"
    assert downstream(bag_reader.read_rosbag(bag_path, {"cache_dir": str(d / "bag-cache")}), b) == N_FRAMES
    assert len(predictor.predict_file(run.image_path(0)).mean) == 2
    return b


def downstream(run, b, images=False) -> int:
    """What training does with a run after reading it, short of fitting: pairing (as ``process_run`` calls it),
    the motion target of every paired window, the frame poses of ``tcp predict``, and with ``images`` the image
    stages of the first paired frame (a FrameError is a counted skip there). Returns the number of paired frames."""
    from tcp.data.perframe import process_image
    from tcp.data.pairing import pair_frames

    st, pc = b["stages"], b["pairing"]
    z_near, z_far = st["roi"].ground_interval(run.calibration)
    pr = pair_frames(
        run.frame_t,
        run.imu_t,
        run.odom_t,
        run.odom_s,
        z_near,
        z_far,
        run.robot.wheelbase,
        window=pc.get("window", "wheels"),
        min_speed=pc.get("min_speed", 0.05),
        max_imu_gap=pc.get("max_imu_gap", 0.05),
    )
    ok = np.flatnonzero(pr.ok)
    for i in ok:
        st["motion"](run.imu_az[pr.start[i] : pr.stop[i]], run.imu_rate)
    predict._frame_poses(run)
    if images and ok.size:
        image = run.load_image(int(ok[0]))
        if image.shape[:2] == (run.calibration.height, run.calibration.width):
            try:
                process_image(image, run.calibration, run.robot, st["roi"], st["tnud"], st["descriptor"])
            except FrameError:
                pass
    return int(ok.size)


# ---- the harness ------------------------------------------------------------------------------------


@dataclass
class Tally:
    name: str
    cases: int = 0
    past_parser: int = 0
    succeeded: int = 0
    tcp_error: int = 0
    parser_400: int = 0
    failures: list = field(default_factory=list)

    def row(self) -> str:
        return (
            f"| {self.name:<10} | {self.cases:>5} | {self.past_parser:>11} | {self.succeeded:>9} | {self.tcp_error:>8} |"
            f" {self.parser_400:>10} | {len(self.failures):>5} |"
        )


HEADER = (
    "| class      | cases | past parser | succeeded | TcpError | MLflow 400 | other |\n"
    "|------------|-------|-------------|-----------|----------|------------|-------|"
)
TALLIES: dict = {}


class Probe:
    """Records that the first parser returned (set by the spies)."""

    passed = False


def spy(probe, fn, accept=lambda *a, **k: True):
    def wrapper(*args, **kwargs):
        out = fn(*args, **kwargs)
        if accept(*args, **kwargs):
            probe.passed = True
        return out

    return wrapper


def tree_listing(root: Path) -> dict:
    """{relative path: (size, mtime_ns)} of every file under ``root`` (no .git, caches of Python or pytest, and no
    ``coverage/``: under ``make coverage`` every process of the other workers writes its data file there)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = [n for n in dirnames if n not in (".git", "__pycache__", ".pytest_cache", "coverage")]
        for n in filenames:
            p = Path(dirpath) / n
            try:
                st = p.stat()
            except FileNotFoundError:
                continue
            out[str(p.relative_to(root))] = (st.st_size, st.st_mtime_ns)
    return out


def run_cases(name, cases, tmp_path, monkeypatch, module_cache, names_source):
    """Run ``cases`` [(id, fn(work, probe))]: each in a fresh folder under ``tmp_path`` with the CWD, HOME and
    TCP_CACHE_DIR there. ``names_source(case_id, work, message)`` says whether an error message names its input."""
    from mlflow.exceptions import MlflowException

    tally = Tally(name)
    before = (tree_listing(REPO), tree_listing(module_cache))
    for cid, fn in cases:
        work = tmp_path / f"c{tally.cases:03d}"
        work.mkdir()
        monkeypatch.chdir(work)
        monkeypatch.setenv("HOME", str(work))
        monkeypatch.setenv("TCP_CACHE_DIR", str(work / "cache"))
        probe = Probe()
        tally.cases += 1
        try:
            fn(work, probe)
            tally.succeeded += 1
        except TcpError as e:
            tally.tcp_error += 1
            if not names_source(cid, work, str(e)):
                tally.failures.append(f"{cid}: {type(e).__name__} does not name its input: {e}")
        except MlflowException as e:  # only MLflow's own request parser (the first parser) may answer so
            if probe.passed:
                tally.failures.append(f"{cid}: MlflowException after the request was parsed: {e.message[:300]}")
            else:
                tally.parser_400 += 1
        except Exception as e:  # noqa: BLE001 - the point: nothing else may escape
            tb = traceback.extract_tb(e.__traceback__)[-1]
            tally.failures.append(
                f"{cid}: {type(e).__name__}: {str(e)[:300]} (at {Path(tb.filename).name}:{tb.lineno} {tb.name})"
            )
        tally.past_parser += probe.passed
        shutil.rmtree(work, ignore_errors=True)
    after = (tree_listing(REPO), tree_listing(module_cache))
    TALLIES[name] = tally
    print(f"\n{HEADER}\n{tally.row()}")
    assert after[0] == before[0], (
        f"{name}: files changed in the repository: {sorted(set(after[0].items()) ^ set(before[0].items()))[:10]}"
    )
    assert after[1] == before[1], f"{name}: files changed in the cache in effect before the cases ran"
    assert not tally.failures, (
        f"{name}: {len(tally.failures)} of {tally.cases} cases raised what they must not:\n"
        + "\n".join(tally.failures[:20])
    )
    assert tally.past_parser >= MIN_PAST_PARSER_OF.get(name, MIN_PAST_PARSER) * tally.cases, (
        f"{name}: only {tally.past_parser} of {tally.cases} cases got past the first parser"
    )
    return tally


def rng_for(name):
    """The class's seeded generator; ``TCP_FUZZ_SEED`` (default 0) draws another fixed set of cases."""
    return np.random.default_rng([zlib.crc32(f"tcp-fuzz/{name}".encode()), int(os.environ.get("TCP_FUZZ_SEED", "0"))])


def names_file(fname):
    return lambda cid, work, msg: fname in msg


# ---- run.yaml ----------------------------------------------------------------------------------------


def yaml_leaves(d, prefix=()):
    """Paths (tuples of keys/indices) to every value of a nested YAML/JSON document, lists included."""
    out = []
    items = d.items() if isinstance(d, dict) else enumerate(d)
    for k, v in items:
        p = (*prefix, k)
        out.append(p)
        if isinstance(v, (dict, list)):
            out.extend(yaml_leaves(v, p))
    return out


def set_path(d, path, value):
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value


def yaml_cases(base, n=48):
    meta = yaml.safe_load((base["run"] / "run.yaml").read_text())
    leaves = [p for p in yaml_leaves({k: meta[k] for k in ("camera", "robot", "frames", "imu", "odometry")})]
    rng = rng_for("yaml")
    cases = []
    for _ in range(n):
        path = leaves[rng.integers(len(leaves))]
        value = YAML_VALUES[rng.integers(len(YAML_VALUES))]

        def case(work, probe, path=path, value=value):
            root = work / "run"
            shutil.copytree(base["run"], root)
            m = yaml.safe_load((root / "run.yaml").read_text())
            set_path(m, path, value)
            (root / "run.yaml").write_text(yaml.safe_dump(m, sort_keys=False))
            probe_yaml = types.SimpleNamespace(
                safe_load=spy(probe, yaml.safe_load), YAMLError=yaml.YAMLError, safe_dump=yaml.safe_dump
            )
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(runlog, "yaml", probe_yaml)
                run = runlog.read_runlog(root)
            downstream(run, base, images=True)

        cases.append((f"run.yaml {'.'.join(map(str, path))}={value!r}", case))
    return cases


def names_yaml(cid, work, msg):
    """run.yaml, or (a file field set to a name) the missing file it names."""
    value = cid.split("=", 1)[1]
    return "run.yaml" in msg or (
        path_field(cid) and value.startswith("'") and str(work / "run" / value.strip("'")) in msg
    )


def path_field(cid):
    return cid.split("=", 1)[0].endswith(".file")


# ---- CSV fields, timestamps, rows -------------------------------------------------------------------------

CSV_FILES = ("frames.csv", "imu.csv", "wheels.csv")


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


def write_rows(path, rows):
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(rows)


def csv_case(base, fname, edit, load_images=False):
    """A case that copies the base run, edits the rows of ``fname`` (header first) and reads it on."""

    def case(work, probe):
        root = work / "run"
        shutil.copytree(base["run"], root)
        rows = read_rows(root / fname)
        write_rows(root / fname, edit(rows))
        real = runlog.read_csv
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(runlog, "read_csv", spy(probe, real, lambda p, *a, **k: Path(p).name == fname))
            run = runlog.read_runlog(root)
        downstream(run, base)
        if load_images:
            for i in range(run.frame_id.size):
                run.load_image(i)

    return case


def csv_field_cases(base, n=48):
    rng = rng_for("csv")
    cases = []
    for _ in range(n):
        fname = CSV_FILES[rng.integers(len(CSV_FILES))]
        rows = read_rows(base["run"] / fname)
        r, c = 1 + int(rng.integers(len(rows) - 1)), int(rng.integers(len(rows[0])))
        column = rows[0][c]
        if column == "file":
            value = ["../run.yaml", "images/none.jpg", "images", "", "imu.csv", "images/000001.jpg"][rng.integers(6)]
        else:
            value = CSV_VALUES[rng.integers(len(CSV_VALUES))]

        def edit(rows, r=r, c=c, value=value):
            rows[r][c] = value
            return rows

        cases.append(
            (f"{fname} row {r + 1} {column}={value!r}", csv_case(base, fname, edit, load_images=column == "file"))
        )
    return cases


def timestamp_cases(base, n=40):
    rng = rng_for("timestamps")
    cases = []
    kinds = ("swap", "duplicate", "back", "reverse_block", "shift_all", "scale", "jitter", "first_last")
    for j in range(n):
        fname = CSV_FILES[j % 3]
        kind = kinds[rng.integers(len(kinds))]
        rows = read_rows(base["run"] / fname)
        c = rows[0].index("t")
        n_data = len(rows) - 1
        i = 2 + int(rng.integers(n_data - 2))  # a data row with one before it
        k = int(rng.integers(2, 6))
        shift = float(rng.choice([-1000.0, -3.0, 0.7, 1e6]))

        def edit(rows, kind=kind, i=i, k=k, c=c, shift=shift):
            t = [row[c] for row in rows[1:]]
            ti = i - 1
            if kind == "swap":
                t[ti - 1], t[ti] = t[ti], t[ti - 1]
            elif kind == "duplicate":
                t[ti] = t[ti - 1]
            elif kind == "back":
                t[ti] = repr(float(t[ti - 1]) - 0.001)
            elif kind == "reverse_block":
                t[ti - 1 : ti - 1 + k] = t[ti - 1 : ti - 1 + k][::-1]
            elif kind == "shift_all":
                t = [repr(float(x) + shift) for x in t]
            elif kind == "scale":
                t = [repr(float(x) * abs(shift) / 1000.0) for x in t]
            elif kind == "jitter":
                t = [repr(float(x) + 1e-9 * ((q % 3) - 1)) for q, x in enumerate(t)]
            else:  # the last time before the first
                t[-1] = repr(float(t[0]) - 1.0)
            for row, x in zip(rows[1:], t):
                row[c] = x
            return rows

        cases.append((f"{fname} t {kind} at row {i + 1}", csv_case(base, fname, edit)))
    return cases


def row_cases(base, n=40):
    rng = rng_for("rows")
    cases = []
    kinds = (
        "drop_one",
        "drop_block",
        "duplicate_one",
        "keep_one",
        "keep_two",
        "drop_all",
        "shuffle",
        "extra_column",
        "blank_lines",
    )
    for j in range(n):
        fname = CSV_FILES[j % 3]
        kind = kinds[rng.integers(len(kinds))]
        n_data = len(read_rows(base["run"] / fname)) - 1
        i = 1 + int(rng.integers(n_data))
        seed = int(rng.integers(1 << 31))

        def edit(rows, kind=kind, i=i, seed=seed):
            head, data = rows[0], rows[1:]
            ti = i - 1
            if kind == "drop_one":
                del data[ti]
            elif kind == "drop_block":
                del data[ti : ti + 10]
            elif kind == "duplicate_one":
                data.insert(ti, list(data[ti]))
            elif kind == "keep_one":
                data = data[ti : ti + 1]
            elif kind == "keep_two":
                data = data[ti : ti + 2] if ti + 2 <= len(data) else data[-2:]
            elif kind == "drop_all":
                data = []
            elif kind == "shuffle":
                order = np.random.default_rng(seed).permutation(len(data))
                data = [data[q] for q in order]
            elif kind == "extra_column":
                head = [*head, "extra"]
                data = [[*row, "1.5"] for row in data]
            else:
                data = [x for row in data for x in (row, [])]
            return [head, *data]

        cases.append(
            (f"{fname} rows {kind} at row {i + 1}", csv_case(base, fname, edit, load_images=fname == "frames.csv"))
        )
    return cases


# ---- JPEG scan data ---------------------------------------------------------------------------------------


def jpeg_scan_range(data: bytes) -> tuple[int, int]:
    """(start, end) of the entropy-coded scan: after the SOS segment, before EOI."""
    sos = data.index(b"\xff\xda")
    length = int.from_bytes(data[sos + 2 : sos + 4], "big")
    end = data.rindex(b"\xff\xd9")
    return sos + 2 + length, end


def image_case(base, mutated: bytes):
    """A case: ``mutated`` written as a frame's image and predicted, the image reader spied on."""

    def case(work, probe):
        path = work / "000000.jpg"
        path.write_bytes(mutated)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(runlog, "read_image", spy(probe, runlog.read_image))
            base["predictor"].predict_file(path, frame_id=0)

    return case


def jpeg_cases(base, n=40):
    rng = rng_for("jpeg")
    data = base["image"]
    start, end = jpeg_scan_range(data)
    cases = []
    kinds = (
        "flip",
        "flip",
        "flip_many",
        "zero_block",
        "copy_block",
        "truncate_scan",
        "truncate_scan",
        "truncate_header",
    )
    for _ in range(n):
        kind = kinds[rng.integers(len(kinds))]
        b = bytearray(data)
        if kind in ("flip", "flip_many"):
            for pos in rng.integers(start, end, 1 if kind == "flip" else int(rng.integers(5, 60))):
                b[pos] ^= 1 << int(rng.integers(8))
        elif kind == "zero_block":
            p = int(rng.integers(start, end - 512))
            b[p : p + 512] = bytes(512)
        elif kind == "copy_block":
            p, q = (int(x) for x in rng.integers(start, end - 2048, 2))
            b[p : p + 2048] = data[q : q + 2048]
        elif kind == "truncate_scan":
            b = b[: int(rng.integers(start + 1, end))]
        else:
            b = b[: int(rng.integers(2, start))]
        mutated = bytes(b)
        diff = np.flatnonzero(
            np.frombuffer(mutated[: len(data)], np.uint8) != np.frombuffer(data[: len(mutated)], np.uint8)
        )
        where = (
            f"{len(mutated)} of {len(data)} bytes"
            if kind.startswith("truncate")
            else f"{diff.size} bytes from {diff[0] if diff.size else '-'}"
        )

        cases.append((f"000000.jpg {kind} ({where})", image_case(base, mutated)))
    return cases


def jpeg_sof(data: bytes) -> int:
    """Offset of the first start-of-frame segment (baseline or progressive) of a JPEG file."""
    i = 2
    while i < len(data) - 4:
        marker, length = data[i + 1], int.from_bytes(data[i + 2 : i + 4], "big")
        if marker in (0xC0, 0xC1, 0xC2):
            return i
        i += 2 + length
    raise AssertionError("the base image has no start-of-frame segment")


def png_with_size(width: int, height: int) -> bytes:
    """A small valid PNG (8 x 8 gray) whose IHDR then declares ``width`` x ``height`` (its CRC recomputed)."""
    import cv2
    import zlib

    ok, buf = cv2.imencode(".png", np.zeros((8, 8), np.uint8))
    assert ok
    b = bytearray(buf.tobytes())
    b[16:24] = width.to_bytes(4, "big") + height.to_bytes(4, "big")  # IHDR data starts at byte 16
    b[29:33] = zlib.crc32(bytes(b[12:29])).to_bytes(4, "big")
    return bytes(b)


def header_cases(base, n=24):
    """Images whose header declares a size that the data does not hold (the decompression-bomb shape): the JPEG
    start-of-frame's height and width, and a PNG's IHDR, rewritten to seeded sizes from 0 to 65,535 a side."""
    rng = rng_for("header")
    data = base["image"]
    sof = jpeg_sof(data)
    sides = (0, 1, 7, 1080, 1920, 6325, 20_000, 32_000, 60_000, 65_535)
    cases = []
    for k in range(n):
        w, h = (
            int(sides[i]) if rng.random() < 0.6 else int(rng.integers(0, 65_536))
            for i in rng.integers(len(sides), size=2)
        )
        if k % 2 == 0:
            b = bytearray(data)
            b[sof + 5 : sof + 9] = h.to_bytes(2, "big") + w.to_bytes(2, "big")  # SOF: length, precision, height, width
            mutated, what = bytes(b), "JPEG SOF"
        else:
            mutated, what = png_with_size(w, h), "PNG IHDR"

        cases.append((f"000000.jpg {what} declares {w} x {h}", image_case(base, mutated)))
    return cases


# ---- the model file ----------------------------------------------------------------------------------------

JSON_VALUES = [float("nan"), float("inf"), -1, 0, -1e300, 1e300, "abc", None, True, [], {}, [1.5, "x"], 2**70]
DTYPES = (np.float32, np.int64, np.int8, np.bool_, np.complex128, np.uint8, "<U4")


def edit_array(arrays, name, op, dt):
    """Mutate the model file's array ``name`` in ``arrays`` by ``op`` (a dtype, shape or value change, or gone)."""
    a = arrays[name]
    if op == "dtype":
        arrays[name] = a.astype(dt) if np.dtype(dt).kind != "U" else a.astype(str).astype(dt)
    elif op == "transpose":
        arrays[name] = a.T if a.ndim else a
    elif op == "drop_last":
        arrays[name] = a[..., :-1] if a.ndim else a
    elif op == "add_axis":
        arrays[name] = a[None]
    elif op == "empty":
        arrays[name] = np.zeros((0,) + a.shape[1:], a.dtype)
    elif op == "scalar":
        arrays[name] = np.asarray(a.ravel()[0] if a.size else 0)
    elif op in ("nan", "inf"):
        b = a.astype(np.float64)
        if b.size:
            b.flat[int(np.random.default_rng(len(name)).integers(b.size))] = np.nan if op == "nan" else np.inf
        arrays[name] = b
    else:
        del arrays[name]


def model_cases(base, n=40):
    from tcp.model.gated import _META_KEY

    with np.load(base["model"], allow_pickle=False) as z:
        arrays0 = {k: z[k] for k in z.files}
    doc0 = json.loads(str(arrays0[_META_KEY][()]))
    leaves = yaml_leaves(doc0)
    names = [k for k in arrays0 if k != _META_KEY]
    rng = rng_for("model")
    cases = []
    for j in range(n):
        if j % 2 == 0:  # the JSON document
            path = leaves[rng.integers(len(leaves))]
            op = ["set", "set", "delete"][rng.integers(3)]
            value = JSON_VALUES[rng.integers(len(JSON_VALUES))]
            cid = f"model.npz json {'/'.join(map(str, path))} {op}" + (f" {value!r}" if op == "set" else "")

            def edit(arrays, doc, path=path, op=op, value=value):
                if op == "delete":
                    parent = doc
                    for k in path[:-1]:
                        parent = parent[k]
                    del parent[path[-1]]
                else:
                    set_path(doc, path, value)
        else:  # an array: dtype, shape, values, or gone
            name = names[rng.integers(len(names))]
            op = ["dtype", "transpose", "drop_last", "add_axis", "empty", "scalar", "nan", "inf", "remove", "dtype"][
                (j // 2) % 10
            ]
            dt = DTYPES[rng.integers(len(DTYPES))]
            cid = f"model.npz array {name} {op}" + (f" {np.dtype(dt).str}" if op == "dtype" else "")

            def edit(arrays, doc, name=name, op=op, dt=dt):
                edit_array(arrays, name, op, dt)

        def case(work, probe, edit=edit):
            arrays = dict(arrays0)
            doc = json.loads(json.dumps(doc0))
            edit(arrays, doc)
            arrays[_META_KEY] = np.array(json.dumps(doc))
            path = work / "model.npz"
            with open(path, "wb") as f:
                np.savez(f, **arrays)
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(predict, "read_model_document", spy(probe, predict.read_model_document))
                p = predict.Predictor.load(path)
            image = runlog.read_image(base["run"] / "images" / "000000.jpg")
            p(image, frame_id=0)

        cases.append((cid, case))
    return cases


# ---- model archive: .npy headers, members, the document's depth and size --------------------------------------


def npy_header(shape, descr) -> bytes:
    """The ``.npy`` magic and header (format 1.0) of an array of ``shape`` and dtype ``descr``."""
    import io

    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": descr, "fortran_order": False, "shape": tuple(shape)})
    return out.getvalue()


def write_archive(src: Path, dst: Path, members: dict, drop=()) -> Path:
    """A copy of the model file ``src`` with ``members`` (zip name -> bytes) added or replaced and ``drop`` left out."""
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", compression=zipfile.ZIP_DEFLATED) as out:
        for info in zin.infolist():
            if info.filename not in members and info.filename not in drop:
                out.writestr(info.filename, zin.read(info.filename))
        for name, data in members.items():
            out.writestr(name, data)
    return dst


def _deep_text(depth):
    """The JSON text of 1.0 nested ``depth`` deep (in lists for an odd depth, else in objects), written without
    recursion: json.dumps would recurse once a level, past the stack of a pytest-xdist worker."""
    opening, closing = ("[", "]") if depth % 2 else ('{"a": ', "}")
    return opening * depth + "1.0" + closing * depth


def archive_cases(base, n=36):
    """Mutations of the model file's container (issue 27): a member's header declaring another shape, size or dtype
    over its data, an extra member the document never names (declaring a huge array), a member gone or cut short, a
    document nested deep or declaring a huge size. Loading must succeed (an extra member is never read) or refuse
    with one TcpError naming the file; never a MemoryError, RecursionError or a traceback."""
    import zipfile

    from tcp.model.gated import _META_KEY

    with zipfile.ZipFile(base["model"]) as z:
        raw = {info.filename: z.read(info.filename) for info in z.infolist()}
    with np.load(base["model"], allow_pickle=False) as z:
        arrays0 = {k: z[k] for k in z.files}
    doc0 = json.loads(str(arrays0[_META_KEY][()]))
    names = sorted(k for k in arrays0 if k != _META_KEY)
    rng = rng_for("archive")
    ops = (
        "scale_shape",
        "huge_shape",
        "object_dtype",
        "record_dtype",
        "extra_huge",
        "extra_small",
        "truncate",
        "remove",
        "deep_document",
        "huge_document",
        "scale_shape",
        "extra_huge",
    )
    cases = []
    for j in range(n):
        op = ops[j % len(ops)]
        name = names[rng.integers(len(names))]
        a = arrays0[name]
        data = raw[f"{name}.npy"]
        body = data[len(data) - a.nbytes :] if a.nbytes else b""
        if op == "scale_shape":
            factor = int(10 ** rng.integers(1, 8))
            members, cid = (
                {f"{name}.npy": npy_header((max(a.size, 1) * factor,), a.dtype.str) + body},
                f"{name} x{factor}",
            )
        elif op == "huge_shape":
            members, cid = {f"{name}.npy": npy_header((10**7, 10**6), "<f8") + body[:64]}, f"{name} (10^7, 10^6)"
        elif op == "object_dtype":
            members, cid = {f"{name}.npy": npy_header(a.shape, "|O") + body}, f"{name} object"
        elif op == "record_dtype":
            members, cid = {f"{name}.npy": npy_header((1,), [("a", "<f8")]) + bytes(8)}, f"{name} record"
        elif op in ("extra_huge", "extra_small"):
            shape = (2**40,) if op == "extra_huge" else (3,)
            members, cid = {f"junk{j}.npy": npy_header(shape, "<f4") + bytes(12)}, f"junk{j} {shape}"
        elif op == "truncate":
            members, cid = {f"{name}.npy": data[: int(rng.integers(1, len(data)))]}, f"{name} cut"
        elif op == "remove":
            members, cid = {}, f"{name} removed"
        elif op == "deep_document":
            depth = int((10, 70, 500, 950, 5000)[rng.integers(5)])
            doc = json.loads(json.dumps(doc0))
            doc["meta"]["deep"] = "<deep>"
            text = json.dumps(doc).replace('"<deep>"', _deep_text(depth))
            members, cid = (
                {f"{_META_KEY}.npy": npy_header((), f"<U{len(text)}") + text.encode("utf-32-le")},
                f"document {depth} deep",
            )
        else:
            chars = int(10 ** rng.integers(8, 12))
            members, cid = {f"{_META_KEY}.npy": npy_header((), f"<U{chars}") + b"{}"}, f"document of {chars} chars"
        drop = (f"{name}.npy",) if op == "remove" else ()

        def case(work, probe, members=members, drop=drop):
            path = write_archive(base["model"], work / "model.npz", members, drop)
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(predict, "read_model_document", spy(probe, predict.read_model_document))
                p = predict.Predictor.load(path)
            image = runlog.read_image(base["run"] / "images" / "000000.jpg")
            p(image, frame_id=0)

        cases.append((f"model.npz archive {op} {cid}", case))
    return cases


# ---- ROS bag bytes ---------------------------------------------------------------------------------------------


def write_bag1(out: Path, raw, topics):
    """A ROS 1 bag of already serialised ``(ns, key, typename, bytes)`` messages (the container stays valid)."""
    from rosbags.rosbag1 import Writer

    with Writer(out) as writer:
        conns = {}
        for ns, key, typename, data in raw:
            if key not in conns:
                conns[key] = writer.add_connection(topics[key], typename)
            writer.write(conns[key], ns, data)


def bag_cases(base, n=30):
    ts = base["typestore"]
    raw0 = base["bag_raw"]
    side0 = side_file_path(base["bag"]).read_text()
    topics = yaml.safe_load(side0)["topics"]
    by_key = {}
    for j, (_, key, _, _) in enumerate(raw0):
        by_key.setdefault(key, []).append(j)
    rng = rng_for("bag")

    def msg_edit(fn):
        """Mutate one deserialised message, serialise it again."""

        def edit(raw, j):
            ns, key, typename, data = raw[j]
            m = ts.deserialize_ros1(data, typename)
            fn(m)
            raw[j] = (ns, key, typename, ts.serialize_ros1(m, typename))

        return edit

    def set_stamp(m, ns):
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(ns), 1_000_000_000)

    flipped = bytearray(base["image"])
    s, e = jpeg_scan_range(base["image"])
    for pos in np.random.default_rng(5).integers(s, e, 20):
        flipped[pos] ^= 0x10
    flipped = np.frombuffer(bytes(flipped), np.uint8)
    mutations = [
        ("imu", "az nan", msg_edit(lambda m: setattr(m.linear_acceleration, "z", float("nan")))),
        ("imu", "az inf", msg_edit(lambda m: setattr(m.linear_acceleration, "z", float("inf")))),
        ("imu", "az -1e300", msg_edit(lambda m: setattr(m.linear_acceleration, "z", -1e300))),
        ("odom", "position nan", msg_edit(lambda m: setattr(m.pose.pose.position, "x", float("nan")))),
        ("odom", "orientation inf", msg_edit(lambda m: setattr(m.pose.pose.orientation, "w", float("inf")))),
        ("odom", "position -1e6", msg_edit(lambda m: setattr(m.pose.pose.position, "x", -1e6))),
        ("camera_info", "K nan", msg_edit(lambda m: setattr(m, "K", np.r_[np.nan, m.K[1:]]))),
        ("camera_info", "K negative", msg_edit(lambda m: setattr(m, "K", np.r_[-1000.0, m.K[1:]]))),
        ("camera_info", "width 0", msg_edit(lambda m: setattr(m, "width", 0))),
        ("camera_info", "height huge", msg_edit(lambda m: setattr(m, "height", 2**31))),
        ("camera_info", "distortion_model", msg_edit(lambda m: setattr(m, "distortion_model", "equidistant"))),
        (
            "camera_info",
            "D wrong size",
            msg_edit(
                lambda m: (setattr(m, "distortion_model", "plumb_bob"), setattr(m, "D", np.array([0.1, 0.0, 0.0])))
            ),
        ),
        (
            "camera_info",
            "D nan",
            msg_edit(
                lambda m: (setattr(m, "distortion_model", "plumb_bob"), setattr(m, "D", np.array([np.nan, 0, 0, 0, 0])))
            ),
        ),
        ("image", "scan bytes flipped", msg_edit(lambda m: setattr(m, "data", flipped))),
        ("image", "truncated", msg_edit(lambda m: setattr(m, "data", m.data[: len(m.data) // 3]))),
        (
            "image",
            "not an image",
            msg_edit(lambda m: setattr(m, "data", np.frombuffer(b"GIF89a" + bytes(64), np.uint8))),
        ),
        ("image", "empty", msg_edit(lambda m: setattr(m, "data", np.zeros(0, np.uint8)))),
        ("image", "format", msg_edit(lambda m: setattr(m, "format", "\x00" * 5))),
    ]
    stamp_kinds = ("stamp duplicate", "stamp back", "stamp far future", "stamp zero")
    cases = []
    for j in range(n):
        if j % 3 == 2:  # raw payload bytes of one message flipped (the container still valid)
            key = ["imu", "odom", "camera_info", "image"][rng.integers(4)]
            idx = by_key[key][rng.integers(len(by_key[key]))]
            flips = [(int(rng.integers(1 << 30)), int(rng.integers(8))) for _ in range(int(rng.integers(1, 4)))]
            cid = f"bag {key} message {idx} payload bytes flipped {flips}"

            def mutate(raw, idx=idx, flips=flips):
                ns, key, typename, data = raw[idx]
                b = bytearray(data)
                for pos, bit in flips:
                    b[pos % len(b)] ^= 1 << bit
                raw[idx] = (ns, key, typename, bytes(b))
        elif j % 3 == 1:
            key = ["imu", "odom", "image", "camera_info"][rng.integers(4)]
            kind = stamp_kinds[rng.integers(len(stamp_kinds))]
            pos = 1 + int(rng.integers(len(by_key[key]) - 1))
            cid = f"bag {key} message {pos} {kind}"

            def mutate(raw, key=key, kind=kind, pos=pos):
                idx, prev = by_key[key][pos], by_key[key][pos - 1]
                prev_ns = ts.deserialize_ros1(raw[prev][3], raw[prev][2]).header
                prev_ns = int(prev_ns.stamp.sec) * 1_000_000_000 + int(prev_ns.stamp.nanosec)
                new = {
                    "stamp duplicate": prev_ns,
                    "stamp back": max(prev_ns - 5_000_000, 0),
                    "stamp far future": 10**18,
                    "stamp zero": 0,
                }[kind]
                msg_edit(lambda m: set_stamp(m, new))(raw, idx)
        else:
            key, what, fn = mutations[rng.integers(len(mutations))]
            idx = by_key[key][rng.integers(len(by_key[key]))]
            cid = f"bag {key} message {idx} {what}"

            def mutate(raw, fn=fn, idx=idx):
                fn(raw, idx)

        def case(work, probe, mutate=mutate):
            raw = list(raw0)
            mutate(raw)
            out = work / "run.bag"
            write_bag1(out, raw, topics)
            side_file_path(out).write_text(side0)
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(bag_reader, "_read_streams", spy(probe, bag_reader._read_streams))
                run = bag_reader.read_rosbag(out, {"cache_dir": str(work / "cache")})
            downstream(run, base, images=True)

        cases.append((cid, case))
    return cases


def names_bag(cid, work, msg):
    """The bag or its side file; an image that cannot be decoded is named by its frame and extracted file (the
    per-frame readers of training and ``tcp predict`` see the extracted frames only)."""
    return "run.bag" in msg or SIDE_FILE in msg or (cid.startswith("bag image") and "(frame " in msg)


# ---- HTTP request bodies -----------------------------------------------------------------------------------------


def http_cases(base, n=40):
    from mlflow.pyfunc.scoring_server import _split_data_and_params, infer_and_parse_data

    from tcp.online.serving import predict_table, signature

    good = base64.b64encode(base["image"]).decode()
    s, e = jpeg_scan_range(base["image"])
    rng = rng_for("http")
    flipped = bytearray(base["image"])
    for pos in rng.integers(s, e, 10):
        flipped[pos] ^= 0x04
    _, small = cv2.imencode(".png", np.zeros((48, 64, 3), np.uint8))
    images = {
        "good": good,
        "data-uri": "data:image/jpeg;base64," + good,
        "scan flipped": base64.b64encode(bytes(flipped)).decode(),
        "truncated jpeg": base64.b64encode(base["image"][: len(base["image"]) // 2]).decode(),
        "bad padding": good[:-3],
        "not base64": "@@@" + good[:100],
        "garbage bytes": base64.b64encode(rng.integers(0, 256, 64, dtype=np.uint8).tobytes()).decode(),
        "empty": "",
        "small png": base64.b64encode(small.tobytes()).decode(),
        "wrapped lines": "\n".join(good[i : i + 76] for i in range(0, 4000, 76)),
        "urlsafe": good.replace("+", "-").replace("/", "_"),
        "number": 5,
        "null": None,
        "list": [good[:8]],
        "object": {"a": good[:8]},
        "NaN": float("nan"),
    }
    frame_ids = [17, 0, -5, 2**62, 1.5, "7", "x", None, True, float("nan"), 1e300]
    bodies = []
    for j in range(n):
        img_kind = list(images)[rng.integers(len(images))] if j % 4 else "good"
        fid = frame_ids[rng.integers(len(frame_ids))]
        layout = [
            "split",
            "split",
            "split",
            "records",
            "no_frame_id",
            "two_rows",
            "extra_column",
            "no_image_column",
            "no_rows",
        ][rng.integers(9)]
        img = images[img_kind]
        if layout == "split":
            body = {"dataframe_split": {"columns": ["image", "frame_id"], "data": [[img, fid]]}}
        elif layout == "records":
            body = {"dataframe_records": [{"image": img, "frame_id": fid}]}
        elif layout == "no_frame_id":
            body = {"dataframe_split": {"columns": ["image"], "data": [[img]]}}
        elif layout == "two_rows":
            body = {"dataframe_split": {"columns": ["image", "frame_id"], "data": [[good, 1], [img, fid]]}}
        elif layout == "extra_column":
            body = {"dataframe_split": {"columns": ["image", "frame_id", "extra"], "data": [[img, fid, fid]]}}
        elif layout == "no_image_column":
            body = {"dataframe_split": {"columns": ["picture", "frame_id"], "data": [[img, fid]]}}
        else:
            body = {"dataframe_split": {"columns": ["image", "frame_id"], "data": []}}
        bodies.append((f"request {layout} image={img_kind} frame_id={fid!r}", json.dumps(body)))

    schema = signature().inputs
    cases = []
    for cid, text in bodies:

        def case(work, probe, text=text):
            data, _ = _split_data_and_params(text)  # what `mlflow models serve` does with a JSON body
            frame = infer_and_parse_data(data, schema)
            probe.passed = True
            predict_table(base["predictor"], frame)

        cases.append((cid, case))
    return cases


def names_request(cid, work, msg):
    return "request" in msg


# ---- the tests -------------------------------------------------------------------------------------------------

CLASSES = {
    "yaml": (yaml_cases, names_yaml),
    "csv": (csv_field_cases, lambda cid, work, msg: cid.split()[0] in msg or (" file=" in cid and "(frame " in msg)),
    "timestamps": (timestamp_cases, lambda cid, work, msg: cid.split()[0] in msg),
    "rows": (row_cases, lambda cid, work, msg: cid.split()[0] in msg),
    "jpeg": (jpeg_cases, names_file("000000.jpg")),
    "header": (header_cases, names_file("000000.jpg")),
    "model": (model_cases, names_file("model.npz")),
    "archive": (archive_cases, names_file("model.npz")),
    "bag": (bag_cases, names_bag),
    "http": (http_cases, names_request),
}


@pytest.mark.parametrize("name", list(CLASSES))
def test_fuzz_class(name, base, tmp_path, monkeypatch, module_cache):
    make, names_source = CLASSES[name]
    cases = make(base)
    assert len({cid for cid, _ in cases}) >= 0.5 * len(cases), f"{name}: the seeded cases repeat too often"
    run_cases(name, cases, tmp_path, monkeypatch, module_cache, names_source)


def test_fuzz_counts_table():
    """All classes ran (in this session) and the suite has a few hundred cases: print the table for the README."""
    missing = [c for c in CLASSES if c not in TALLIES]
    if missing:
        pytest.skip(f"classes not run in this session: {missing}")
    print("\n" + HEADER)
    for t in TALLIES.values():
        print(t.row())
    total = sum(t.cases for t in TALLIES.values())
    print(
        f"| total      | {total:>5} | {sum(t.past_parser for t in TALLIES.values()):>11} |"
        f" {sum(t.succeeded for t in TALLIES.values()):>9} | {sum(t.tcp_error for t in TALLIES.values()):>8} |"
        f" {sum(t.parser_400 for t in TALLIES.values()):>10} | {sum(len(t.failures) for t in TALLIES.values()):>5} |"
    )
    assert total >= 300


# ---- what the fuzzing found, as fixed cases ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "path, value, match",
    [
        (("camera", "K", 1, 1), 0, r"field 'camera\.K' must be an intrinsic matrix"),
        (("camera", "K", 2, 2), 2.0, r"field 'camera\.K' must be an intrinsic matrix"),
        (("camera", "C", 1), 0.0, r"fields 'camera\.R', 'camera\.C': the bottom image row does not see the ground"),
        (("imu", "file"), 0, r"field 'imu\.file' must be a file name relative to the run folder, got 0"),
        (("frames", "file"), "../frames.csv", r"field 'frames\.file' must be a file name relative to the run folder"),
        (("odometry", "file"), "", r"field 'odometry\.file' must be a file name"),
        (("frames", "time_offset"), float("nan"), r"field 'frames\.time_offset' must be a finite number"),
        (("frames", "time_offset"), "abc", r"field 'frames\.time_offset' must be a finite number"),
    ],
)
def test_found_run_yaml_values(base, tmp_path, path, value, match):
    root = tmp_path / "run"
    shutil.copytree(base["run"], root)
    m = yaml.safe_load((root / "run.yaml").read_text())
    set_path(m, path, value)
    (root / "run.yaml").write_text(yaml.safe_dump(m))
    with pytest.raises(InputError, match=rf"run\.yaml: {match}"):
        runlog.read_runlog(root)


@pytest.mark.parametrize("value", ["/etc/hostname", "../run/images/000000.jpg", "images/../../x.jpg"])
def test_found_frame_files_outside_the_run(base, tmp_path, value):
    root = tmp_path / "run"
    shutil.copytree(base["run"], root)
    rows = read_rows(root / "frames.csv")
    rows[2][rows[0].index("file")] = value
    write_rows(root / "frames.csv", rows)
    with pytest.raises(InputError, match=r"frames\.csv: row 3, column 'file': .* is not a path inside the run folder"):
        runlog.read_runlog(root)


@pytest.mark.parametrize(
    "name, edit, match",
    [
        ("uniform/X_train", lambda a: np.asarray(a.ravel()[0]), r"'X_train' must have shape \(n, d\)"),
        ("uniform/y_train", lambda a: a[:0], r"'y_train' must have shape \(18,\)"),
        ("pooled/x_std", lambda a: np.zeros_like(a), r"'x_std' and 'y_std' must be > 0"),
        (
            "pooled/params/likelihood.noise_covar.raw_noise",
            lambda a: np.asarray(a.ravel()[0]),
            r"does not rebuild its posterior: .*size mismatch",
        ),
    ],
)
def test_found_model_arrays(base, tmp_path, name, edit, match):
    from tcp.model.gated import _META_KEY

    with np.load(base["model"], allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    assert _META_KEY in arrays
    arrays[name] = edit(arrays[name])
    path = tmp_path / "model.npz"
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(InputError, match=rf"model\.npz: cannot read the model .*{match}"):
        predict.Predictor.load(path)


def test_found_side_file_time_base(base, tmp_path):
    out = tmp_path / "run.bag"
    shutil.copy(base["bag"], out)
    side = yaml.safe_load(side_file_path(base["bag"]).read_text())
    side["time_base_ns"] = "abc"
    side_file_path(out).write_text(yaml.safe_dump(side))
    with pytest.raises(InputError, match=rf"{SIDE_FILE}: field 'time_base_ns' must be an integer"):
        bag_reader.read_rosbag(out, {"cache_dir": str(tmp_path / "cache")})


def test_found_model_robot_that_puts_the_rois_outside_the_image(base, tmp_path):
    """A model whose robot (or camera) places the ROIs outside the image fails on loading, naming the file, instead of
    a FrameError for every frame."""
    from tcp.model.gated import _META_KEY

    with np.load(base["model"], allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    doc = json.loads(str(arrays[_META_KEY][()]))
    doc["meta"]["robot"]["track_inner_half"] = 3.0
    arrays[_META_KEY] = np.array(json.dumps(doc))
    path = tmp_path / "model.npz"
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(
        InputError,
        match=r"model\.npz: the camera calibration and robot geometry place the ROIs outside the "
        r"1920 x 1080 image",
    ):
        predict.Predictor.load(path)
