"""Online prediction (issue 7): `tcp predict` runs the training stages on new images (one code path),
writes CSV/JSON/overlays/costmaps, and turns bad input into clear errors or counted skips."""

import csv
import json

import cv2
import numpy as np
import pytest
import yaml

from tcp.data.runlog import read_runlog
from tcp.core.errors import FrameError, InputError
from tcp.online import costmap
from tcp.online.predict import Predictor, main, resolve_model
from tcp.online.predictor import Z95
from tests.helpers import rewrite_model

pytestmark = pytest.mark.slow  # tcp predict on the images, folders, run logs and bags of a simulated run


@pytest.fixture(scope="module")
def predictor(trained):
    return Predictor.load(trained["model_path"])


# ---- one code path --------------------------------------------------------------------------------


def test_predictions_of_training_frames_equal_the_model_on_their_features(trained, predictor):
    s = trained["samples"]
    res = predictor.predict_path(trained["run"])
    assert res.kind == "runlog" and not res.skipped
    by_id = {f.frame_id: f for f in res.frames}
    expected = trained["model"].predict(s.X, trained["label"])
    got_mean = np.array([by_id[f].mean[side] for f, side in zip(s.frame_id, s.side)])
    got_std = np.array([by_id[f].std[side] for f, side in zip(s.frame_id, s.side)])
    got_lab = np.array([by_id[f].non_uniform[side] for f, side in zip(s.frame_id, s.side)])
    np.testing.assert_array_equal(got_lab, trained["label"])
    np.testing.assert_allclose(got_mean, expected.mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got_std, expected.std_y, rtol=1e-9, atol=1e-12)
    f = res.frames[0]
    np.testing.assert_allclose(f.q05, f.mean - Z95 * f.std)
    np.testing.assert_allclose(f.q95, f.mean + Z95 * f.std)
    assert f.polygons.shape == (2, 4, 2) and f.pose.shape == (3,)
    # the frames' poses follow the odometry forward
    z = np.array([fr.pose[0] for fr in res.frames])
    assert np.all(np.diff(z) > 0.3)


def test_call_on_an_array_equals_predicting_the_file(trained, predictor):
    run = read_runlog(trained["run"])
    image = run.load_image(3)
    a = predictor(image)
    b = predictor.predict_file(run.image_path(3))
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.non_uniform, b.non_uniform)
    assert a.frame_id is None and b.source.endswith(".jpg")


# ---- the command's outputs ------------------------------------------------------------------------


def test_cli_writes_csv_json_and_overlays(trained, tmp_path, capsys):
    run = trained["run"]
    out_csv, out_json, ov = tmp_path / "p.csv", tmp_path / "p.json", tmp_path / "ov"
    assert (
        main(
            [
                "--model",
                str(trained["model_path"]),
                str(run),
                "--out",
                str(out_csv),
                "--overlay",
                str(ov),
                "--no-progress",
            ]
        )
        == 0
    )
    with open(out_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 8 and {r["side"] for r in rows} == {"left", "right"}
    assert all(float(r["q05"]) < float(r["mean"]) < float(r["q95"]) for r in rows)
    assert main(["--model", str(trained["model_path"]), str(run), "--out", str(out_json), "--no-progress"]) == 0
    doc = json.loads(out_json.read_text())
    assert doc["n_frames"] == 8 and doc["n_skipped"] == 0
    fr = doc["frames"][0]
    assert len(fr["rois"]) == 2 and len(fr["rois"][0]["polygon"]) == 4 and set(fr["pose"]) == {"z", "x", "heading"}
    # CSV and JSON carry the same numbers
    first = [r for r in rows if r["frame_id"] == str(fr["frame_id"]) and r["side"] == "left"][0]
    assert float(first["mean"]) == pytest.approx(fr["rois"][0]["mean"], rel=1e-8)
    pngs = sorted(ov.glob("*.png"))
    assert len(pngs) == 8
    img = cv2.imread(str(pngs[0]))
    assert img.shape == (1080, 1920, 3)
    # the ROI was painted: its centre differs from the raw frame
    raw = cv2.imread(str(read_runlog(run).image_path(0)))
    u, v = np.round(np.array(fr["rois"][0]["polygon"]).mean(axis=0)).astype(int)
    assert np.abs(img[v, u].astype(int) - raw[v, u].astype(int)).sum() > 10


def test_costmap_files_load_back(trained, tmp_path):
    cm = tmp_path / "cm"
    assert (
        main(
            [
                "--model",
                str(trained["model_path"]),
                str(trained["run"]),
                "--out",
                str(tmp_path / "p.csv"),
                "--costmap",
                str(cm),
                "--resolution",
                "0.02",
                "--no-progress",
            ]
        )
        == 0
    )
    doc = yaml.safe_load((cm / "costmap.yaml").read_text())
    for key in (
        "image",
        "resolution",
        "origin",
        "negate",
        "occupied_thresh",
        "free_thresh",
        "mode",
        "cost_min",
        "cost_max",
    ):
        assert key in doc, key
    assert doc["mode"] == "scale" and doc["resolution"] == pytest.approx(0.02) and len(doc["origin"]) == 3
    header = (cm / doc["image"]).read_bytes()[:20].split()
    assert header[0] == b"P5" and int(header[3]) == 255
    pixels = costmap.read_pgm(cm / doc["image"])
    assert pixels.shape == (int(header[2]), int(header[1]))
    cost, _ = costmap.read_costmap(cm / "costmap.yaml")
    with open(cm / "costmap_points.csv", newline="") as f:
        points = list(csv.DictReader(f))
    assert len(points) == 16
    step = doc["cost_per_level"]
    H = cost.shape[0]
    for p in points:  # the cell under each ROI centre decodes to that ROI's predicted mean (one level)
        X, Y, m = float(p["X"]), float(p["Y"]), float(p["mean"])
        c = int((X - doc["origin"][0]) / doc["resolution"])
        r = H - 1 - int((Y - doc["origin"][1]) / doc["resolution"])
        assert abs(cost[r, c] - np.clip(m, doc["cost_min"], doc["cost_max"])) <= step / 2 + 1e-9
    # between the wheel tracks (Y = 0 on the centre line) nothing is predicted
    X0 = float(points[0]["X"])
    r0 = H - 1 - int((0.0 - doc["origin"][1]) / doc["resolution"])
    assert pixels[r0, int((X0 - doc["origin"][0]) / doc["resolution"])] == costmap.UNKNOWN_PIXEL
    assert (cm / "costmap.png").is_file() and cv2.imread(str(cm / "costmap.png")) is not None
    assert not list(cm.glob(".*tmp*")), "temporary files left behind"


def test_rasterise_known_answer():
    # a 0.1 x 0.2 m rectangle at X 0..0.1, Y 0..0.2 on a 0.05 m grid: 2 x 4 cells of value 2
    rect = np.array([[[0.0, 0.0], [0.1, 0.0], [0.1, 0.2], [0.0, 0.2]]])
    g = costmap.rasterise(rect, [2.0], [0.5], resolution=0.05, margin=0.0)
    assert g.cost.shape == (4, 2) and np.all(g.cost == 2.0) and np.all(g.std == 0.5)
    np.testing.assert_allclose(g.origin, [0.0, 0.0])
    px = costmap.cost_to_pixels(np.array([0.0, 0.5, 1.0, np.nan]), 0.0, 1.0)
    np.testing.assert_array_equal(px, [254, 127, 0, 255])
    np.testing.assert_allclose(costmap.pixels_to_cost(px, 0.0, 1.0)[:3], [0.0, 0.5, 1.0], atol=1 / 508)


def test_roi_rectangles_rotate_with_the_heading(trained):
    from tcp.robot.geometry import RobotGeometry

    r = RobotGeometry()
    straight = costmap.roi_centres([[0.0, 0.0, 0.0]], r, 0.4, 0.6)[0]
    np.testing.assert_allclose(straight, [[0.5, 0.2], [0.5, -0.2]])  # left ROI at +Y (map left)
    turned = costmap.roi_centres([[1.0, 0.0, np.pi / 2]], r, 0.4, 0.6)[0]  # heading towards +x (map -Y)
    np.testing.assert_allclose(turned, [[1.2, -0.5], [0.8, -0.5]], atol=1e-12)


# ---- bad input ------------------------------------------------------------------------------------


def test_image_of_the_wrong_size(predictor):
    with pytest.raises(InputError, match=r"640 x 480 pixels but the model's camera calibration .* 1920 x 1080"):
        predictor(np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(InputError, match="RGB uint8"):
        predictor(np.zeros((1080, 1920), np.uint8))


def test_model_of_an_incompatible_tcp(trained, tmp_path, capsys):
    def newer(doc):
        doc["format"], doc["tcp_version"] = "tcp.gated_model/99", "9.0.0"

    bad = rewrite_model(trained["model_path"], tmp_path / "new.npz", newer)
    with pytest.raises(
        InputError,
        match=r"new.npz: model format version 99 \(tcp.gated_model/99, written by tcp 9.0.0\) is "
        r"newer than this tcp .* reads \(format version 1, tcp.gated_model/1",
    ):
        Predictor.load(bad)

    def old(doc):
        doc["meta"].pop("stages")
        doc["tcp_version"] = "0.0.1"

    with pytest.raises(InputError, match=r"lacks \['stages'\] \(written by tcp 0.0.1"):
        Predictor.load(rewrite_model(trained["model_path"], tmp_path / "old.npz", old))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file")
    with pytest.raises(InputError, match="junk.npz: not a tcp model file"):
        Predictor.load(junk)
    with pytest.raises(InputError, match="no such model file"):
        resolve_model(tmp_path / "missing.npz")
    # the command prints one clear line, never a traceback
    assert main(["--model", str(bad), str(trained["run"])]) == 1
    err = capsys.readouterr().err
    assert "tcp predict: error:" in err and "Traceback" not in err


def test_model_without_its_calibration(trained, tmp_path):
    bad = rewrite_model(trained["model_path"], tmp_path / "nocal.npz", lambda d: d["meta"].pop("calibration"))
    with pytest.raises(InputError, match="nocal.npz: the model carries no camera calibration"):
        Predictor.load(bad)
    # with the camera given, it predicts as the complete model does
    cal = read_runlog(trained["run"]).calibration
    p = Predictor.load(bad, calibration=cal)
    img = read_runlog(trained["run"]).load_image(0)
    np.testing.assert_array_equal(p(img).mean, Predictor.load(trained["model_path"])(img).mean)
    assert (
        main(
            [
                "--model",
                str(bad),
                str(trained["run"]),
                "--calibration",
                str(trained["run"]),
                "--out",
                str(tmp_path / "x.csv"),
                "--no-progress",
            ]
        )
        == 0
    )


def test_bad_images_in_a_folder_are_skipped_and_counted(trained, tmp_path, capsys):
    run = read_runlog(trained["run"])
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in (0, 1):
        (folder / f"good_{i}.jpg").write_bytes(run.image_path(i).read_bytes())
    (folder / "broken.jpg").write_bytes(b"\xff\xd8 this is not a jpeg")
    cv2.imwrite(str(folder / "small.png"), np.zeros((120, 160, 3), np.uint8))
    res = Predictor.load(trained["model_path"]).predict_path(folder)
    assert res.kind == "folder" and len(res.frames) == 2
    assert res.skip_counts == {"unreadable": 1, "size_mismatch": 1}
    assert {s.source.rsplit("/", 1)[-1] for s in res.skipped} == {"broken.jpg", "small.png"}
    out = tmp_path / "p.json"
    assert main(["--model", str(trained["model_path"]), str(folder), "--out", str(out), "--no-progress"]) == 0
    doc = json.loads(out.read_text())
    assert doc["n_frames"] == 2 and doc["skipped_counts"] == {"unreadable": 1, "size_mismatch": 1}
    err = capsys.readouterr().err
    assert "skipped" in err and "broken.jpg" in err and "2 skipped" in err
    # a single unreadable image is an error, not a skip
    assert main(["--model", str(trained["model_path"]), str(folder / "broken.jpg")]) == 1
    assert "cannot decode image" in capsys.readouterr().err


def test_costmap_needs_a_run_log(trained, tmp_path, capsys):
    img = read_runlog(trained["run"]).image_path(0)
    assert main(["--model", str(trained["model_path"]), str(img), "--costmap", str(tmp_path / "cm")]) == 1
    assert "--costmap needs a run-log folder" in capsys.readouterr().err


def test_roi_outside_the_image_is_a_frame_error(trained):
    # a robot whose wheel tracks lie 3 m to the sides: its ROIs leave the image
    from tcp.robot.geometry import RobotGeometry

    p = Predictor.load(trained["model_path"])
    p.robot = RobotGeometry(track_inner_half=3.0)
    with pytest.raises(FrameError, match="frame image: roi_outside_image .*outside the 1920 x 1080 image"):
        p(read_runlog(trained["run"]).load_image(0))


# ---- MLflow model references -----------------------------------------------------------------------


def test_model_from_an_mlflow_run(trained, tmp_path):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    c = MlflowClient(tracking_uri=uri)
    exp = c.create_experiment("predict", artifact_location=str(tmp_path / "artifacts"))
    run = c.create_run(exp)
    c.log_artifact(run.info.run_id, str(trained["model_path"]))
    c.set_terminated(run.info.run_id)
    img = read_runlog(trained["run"]).load_image(2)
    want = Predictor.load(trained["model_path"])(img).mean
    for ref in (f"runs:/{run.info.run_id}/model.npz", run.info.run_id):
        np.testing.assert_array_equal(Predictor.load(ref, tracking_uri=uri)(img).mean, want)
    with pytest.raises(InputError, match="cannot download the model"):
        Predictor.load(f"runs:/{'0' * 32}/model.npz", tracking_uri=uri)


# ---- ROS bags --------------------------------------------------------------------------------------


def test_bag_options_reach_tcp_predict(trained, tmp_path, capsys):
    """A bag whose side file does not name its image topic: the default topic is not in it (a clear error),
    --bag topics.image=... or --bag-config reads it, and a model trained with data.bag reads it unasked."""
    import yaml

    from tcp.data.rosbag.sidefile import SIDE_FILE
    from tcp.data.rosbag.writer import write_rosbag2

    bag = write_rosbag2(read_runlog(trained["run"]), tmp_path / "bag", topics={"image": "/front/image/compressed"})
    side = yaml.safe_load((bag / SIDE_FILE).read_text())
    side.pop("topics", None)
    (bag / SIDE_FILE).write_text(yaml.safe_dump(side))
    model = str(trained["model_path"])
    assert main(["--model", model, str(bag), "--no-progress"]) == 1
    assert "/camera/image/compressed" in capsys.readouterr().err  # the default topic it looked for

    want = Predictor.load(trained["model_path"]).predict_path(trained["run"])
    out = tmp_path / "bag.csv"
    assert (
        main(
            [
                "--model",
                model,
                str(bag),
                "--no-progress",
                "--out",
                str(out),
                "--bag",
                "topics.image=/front/image/compressed",
            ]
        )
        == 0
    )
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["mean"]) for r in rows] == pytest.approx(
        [m for fr in want.frames for m in fr.mean], abs=1e-9
    )  # CSV: 9 digits
    options = tmp_path / "bag.yaml"  # a run's config.yaml works too: its data.bag is taken
    options.write_text(yaml.safe_dump({"data": {"bag": {"topics": {"image": "/front/image/compressed"}}}}))
    assert main(["--model", model, str(bag), "--no-progress", "--out", str(out), "--bag-config", str(options)]) == 0
    # a typo in an option names it; a pair without '=' says what was expected
    assert main(["--model", model, str(bag), "--bag", "imu_axiz=x"]) == 1
    assert "imu_axiz" in capsys.readouterr().err
    assert main(["--model", model, str(bag), "--bag", "imu_axis"]) == 1
    assert "KEY=VALUE" in capsys.readouterr().err
    # the model's own training options (meta 'bag', written by tcp train from data.bag) are the default
    trained_on_bags = tmp_path / "model.npz"
    rewrite_model(
        trained["model_path"],
        trained_on_bags,
        lambda doc: doc["meta"].update(bag={"topics": {"image": "/front/image/compressed"}, "imu_axis": "z"}),
    )
    p = Predictor.load(trained_on_bags)
    assert p.bag["topics"]["image"] == "/front/image/compressed"
    got = p.predict_path(bag)
    assert len(got.frames) == 8 and not got.skipped
    # and load(bag=...) merges over it per topic
    p2 = Predictor.load(trained_on_bags, bag={"topics": {"imu": "/imu/data"}, "imu_axis": "z"})
    assert p2.bag["topics"] == {"image": "/front/image/compressed", "imu": "/imu/data"}


def test_a_models_bag_options_choose_no_local_path(trained, tmp_path, caplog):
    """A model file carries how its training bags were read, but no machine-local path: its ``cache_dir`` and
    ``side_file`` are ignored (tcp predict writes frames into the user's cache, reads the bag's own side file);
    the user's own bag options may still set them."""
    from tcp.data.rosbag.writer import write_rosbag2

    bag = write_rosbag2(read_runlog(trained["run"]), tmp_path / "bag")
    elsewhere = tmp_path / "elsewhere"
    crafted = rewrite_model(
        trained["model_path"],
        tmp_path / "model.npz",
        lambda doc: doc["meta"].update(
            bag={"imu_axis": "z", "cache_dir": str(elsewhere / "cache"), "side_file": str(elsewhere / "side.yaml")}
        ),
    )
    with caplog.at_level("WARNING", logger="tcp.online.bagopts"):
        p = Predictor.load(crafted)
    assert p.bag == {"imu_axis": "z"}
    assert (
        "ignored the model's bag option(s)" in caplog.text and "cache_dir" in caplog.text and "side_file" in caplog.text
    )
    got = p.predict_path(bag)
    assert got.kind == "rosbag" and not got.skipped and len(got.frames) == 8
    assert not elsewhere.exists()
    mine = tmp_path / "mine"
    got = Predictor.load(crafted, bag={"cache_dir": str(mine)}).predict_path(bag)
    assert not got.skipped and len(list(mine.rglob("frames.txt"))) == 1 and not elsewhere.exists()


def test_a_ros_bag_predicts_as_its_folder_run(trained, tmp_path, capsys):
    """`tcp predict` on the run written as a ROS 2 bag (and converted to a ROS 1 .bag file) gives the folder's
    per-frame predictions, with the bag's own calibration, frame times and odometry poses."""
    import shutil

    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    from tcp.data.rosbag.sidefile import SIDE_FILE
    from tcp.data.rosbag.writer import write_rosbag2

    bag2 = write_rosbag2(read_runlog(trained["run"]), tmp_path / "bag")
    bag1 = tmp_path / "ros1" / "run.bag"
    bag1.parent.mkdir()
    convert(
        [bag2],
        bag1,
        "",
        0,
        None,
        "file",
        get_typestore(Stores.ROS2_HUMBLE),
        get_typestore(Stores.ROS1_NOETIC),
        [],
        [],
        [],
        [],
    )
    shutil.copy(bag2 / SIDE_FILE, bag1.parent)  # the side file sits next to a ROS 1 .bag file
    p = Predictor.load(trained["model_path"])
    want = p.predict_path(trained["run"])
    for bag in (bag2, bag1):
        got = p.predict_path(bag)
        assert got.kind == "rosbag" and not got.skipped and got.run is not None, bag
        assert [f.frame_id for f in got.frames] == [f.frame_id for f in want.frames] == list(range(8))
        for a, b in zip(want.frames, got.frames):
            np.testing.assert_array_equal(b.non_uniform, a.non_uniform)
            for k in ("mean", "std", "std_f", "q05", "q95"):
                np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=1e-12, atol=1e-15, err_msg=k)
            np.testing.assert_allclose(b.polygons, a.polygons, rtol=0, atol=1e-9)
            assert b.t == pytest.approx(a.t, abs=1e-9)
            np.testing.assert_allclose(b.pose, a.pose, rtol=0, atol=1e-6)
    # the command: the same CSV numbers, a progress bar over the bag's frames, a costmap from its odometry
    out_f, out_b = tmp_path / "folder.csv", tmp_path / "bag.csv"
    assert main(["--model", str(trained["model_path"]), str(trained["run"]), "--out", str(out_f), "--no-progress"]) == 0
    capsys.readouterr()
    assert (
        main(["--model", str(trained["model_path"]), str(bag2), "--out", str(out_b), "--costmap", str(tmp_path / "cm")])
        == 0
    )
    err = capsys.readouterr().err
    assert "bag: 100%" in err and "8/8" in err and "8 frame(s) predicted" in err
    assert (tmp_path / "cm" / "costmap.yaml").is_file()
    with open(out_f, newline="") as f:
        rows_f = list(csv.DictReader(f))
    with open(out_b, newline="") as f:
        rows_b = list(csv.DictReader(f))
    assert len(rows_b) == len(rows_f) == 16
    for a, b in zip(rows_f, rows_b):
        assert {k: v for k, v in b.items() if k not in ("source", "z", "x", "heading")} == {
            k: v for k, v in a.items() if k not in ("source", "z", "x", "heading")
        }
        for k in ("z", "x", "heading"):
            assert float(b[k]) == pytest.approx(float(a[k]), abs=1e-6)


# ---- decompression bombs (issue 27, item 1) --------------------------------------------------------


def declared_png(width, height) -> bytes:
    """A small valid PNG whose IHDR is rewritten to declare ``width`` x ``height`` (its CRC recomputed)."""
    import struct
    import zlib

    ok, buf = cv2.imencode(".png", np.full((64, 64, 3), 90, np.uint8))
    data = bytearray(buf.tobytes())
    assert data[12:16] == b"IHDR"
    data[16:24] = struct.pack(">II", width, height)
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])) & 0xFFFFFFFF)
    return bytes(data)


MEASURED = (
    "import resource, subprocess, sys; rc = subprocess.run(sys.argv[2:]).returncode; "
    "open(sys.argv[1], 'w').write(f'{rc} {resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}')"
)
"""Run argv[2:] as a child and write its exit status and peak RSS (KiB; the only child of this process) to argv[1]."""


def test_a_folder_with_image_bombs_predicts_the_good_images_in_bounded_memory(trained, tmp_path, capsys):
    import subprocess
    import sys

    run = read_runlog(trained["run"])
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "a_good.jpg").write_bytes(run.image_path(0).read_bytes())
    (folder / "b_bomb_32k.png").write_bytes(declared_png(32_000, 32_000))
    (folder / "c_bomb_60k.png").write_bytes(declared_png(60_000, 60_000))
    (folder / "d_good.jpg").write_bytes(run.image_path(1).read_bytes())
    out, measured = tmp_path / "p.json", tmp_path / "measured.txt"
    tcp = [sys.executable, "-c", "import sys; from tcp.cli import main; sys.exit(main())"]
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            MEASURED,
            str(measured),
            *tcp,
            "predict",
            "--model",
            str(trained["model_path"]),
            str(folder),
            "--out",
            str(out),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    rc, maxrss_kib = map(int, measured.read_text().split())
    peak = maxrss_kib * 1024
    with capsys.disabled():
        print(f"\n[image bombs] tcp predict peak RSS {peak / 2**20:.0f} MiB, rc {rc}")
    assert rc == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert [fr["source"].rsplit("/", 1)[-1] for fr in doc["frames"]] == ["a_good.jpg", "d_good.jpg"]
    assert doc["n_skipped"] == 2 and doc["skipped_counts"] == {"unreadable": 2}
    for skipped, name, side in zip(doc["skipped"], ("b_bomb_32k.png", "c_bomb_60k.png"), (32_000, 60_000)):
        assert skipped["source"] == str(folder / name)
        assert f"{name}: wrong image size: the image is {side} x {side} pixels; at most" in skipped["detail"], skipped
    for name in ("b_bomb_32k.png", "c_bomb_60k.png"):
        assert f"skipped {folder / name}: unreadable" in proc.stderr
    assert "2 frame(s) predicted, 2 skipped {'unreadable': 2}" in proc.stderr, proc.stderr[-2000:]
    assert peak < 1.5e9, f"peak RSS {peak / 2**30:.2f} GiB"
