"""The run-log format: round trip and clear errors on bad input (file, field or row named)."""

import numpy as np
import pytest
import yaml

from tcp.data.runlog import RunLogWriter, integrate_wheel_odometry, read_runlog
from tcp.core.errors import InputError
from tcp.robot.camera import thesis_calibration
from tcp.robot.geometry import RobotGeometry


def write_small_log(root, n=3):
    w = RunLogWriter(root, "unit", thesis_calibration(), RobotGeometry(), image_format="png")
    rng = np.random.default_rng(0)
    for i in range(n):
        w.add_frame(1.0 + i, rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8))
    t = np.arange(0, 5, 0.01)
    w.set_imu(t, 1.0 + 0.01 * rng.standard_normal(t.size), unit="g")
    tw = np.arange(0, 5, 0.1)
    w.set_wheels(tw, np.full(tw.size, 0.2 / 0.105), np.full(tw.size, 0.2 / 0.105))
    return w.close()


def test_round_trip(tmp_path):
    root = write_small_log(tmp_path / "run")
    assert not (tmp_path / "run.partial").exists()
    run = read_runlog(root)
    assert run.frame_id.tolist() == [0, 1, 2]
    assert run.imu_rate == pytest.approx(100.0)
    assert run.odom_z[-1] == pytest.approx(0.2 * 4.9, rel=1e-7)  # wheel speeds are stored with 9 significant digits
    assert run.load_image(0).shape == (1080, 1920, 3)
    assert np.allclose(run.calibration.K, thesis_calibration().K)


def test_wheel_odometry_turns_right_when_left_wheel_is_faster():
    t = np.linspace(0, 10, 1001)
    r = RobotGeometry()
    z, x, heading, s = integrate_wheel_odometry(t, np.full(t.size, 2.0), np.full(t.size, 1.8), r)
    assert heading[-1] == pytest.approx(r.wheel_radius / r.track_width * 0.2 * 10)
    assert x[-1] > 0 and s[-1] == pytest.approx(0.5 * r.wheel_radius * 3.8 * 10)


def edit_yaml(root, fn):
    p = root / "run.yaml"
    d = yaml.safe_load(p.read_text())
    fn(d)
    p.write_text(yaml.safe_dump(d))


def test_missing_calibration_field_names_it(tmp_path):
    root = write_small_log(tmp_path / "run")
    edit_yaml(root, lambda d: d["camera"].pop("K"))
    with pytest.raises(InputError, match=r"run\.yaml.*missing field 'camera\.K'"):
        read_runlog(root)


def test_malformed_calibration_field_names_it(tmp_path):
    root = write_small_log(tmp_path / "run")
    edit_yaml(root, lambda d: d["camera"].__setitem__("R", [[1, 0], [0, 1]]))
    with pytest.raises(InputError, match=r"'camera\.R' must be finite numbers of shape \(3, 3\)"):
        read_runlog(root)


def test_non_monotonic_imu_names_file_and_row(tmp_path):
    root = write_small_log(tmp_path / "run")
    lines = (root / "imu.csv").read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]  # file lines 11 and 12 swap: line 12 goes back in time
    (root / "imu.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"imu\.csv: row 12, column 't'.*not after"):
        read_runlog(root)


def test_nan_imu_value_names_row(tmp_path):
    root = write_small_log(tmp_path / "run")
    lines = (root / "imu.csv").read_text().splitlines()
    lines[5] = lines[5].split(",")[0] + ",nan"
    (root / "imu.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"imu\.csv: row 6, column 'az': non-finite"):
        read_runlog(root)


def test_corrupt_image_names_file_and_frame(tmp_path):
    root = write_small_log(tmp_path / "run")
    (root / "images" / "000001.png").write_bytes(b"\x89PNG not really")
    run = read_runlog(root)
    with pytest.raises(InputError, match=r"000001\.png \(frame 1\): cannot decode image"):
        run.load_image(1)


def test_not_a_run_log(tmp_path):
    with pytest.raises(InputError, match="run.yaml not found"):
        read_runlog(tmp_path)
