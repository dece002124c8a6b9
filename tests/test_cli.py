"""The `tcp` command's small subcommands: plugins, simulate, and training on a simulated folder."""

import subprocess

import pytest

from tcp.data.runlog import read_runlog


def run(exe, *args, cwd=None):
    return subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_plugins_lists_every_kind_with_its_distribution(tcp_exe):
    r = run(tcp_exe, "plugins")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split()[:3] == ["kind", "name", "distribution"]
    rows = {tuple(line.split()[:3]) for line in lines[2:]}
    for kind, name in [
        ("tnud", "contrast_distance"),
        ("tnud", "none"),
        ("roi", "wheel_tracks"),
        ("descriptor", "sfta"),
        ("motion", "amplitude"),
        ("regressor", "exact_gp"),
        ("regressor/kernel", "rbf"),
        ("regressor/kernel", "matern52"),
    ]:
        assert (kind, name, "tcp") in rows, (kind, name)


def test_unknown_command_is_refused(tcp_exe):
    r = run(tcp_exe, "trian")
    assert r.returncode == 2 and "unknown command 'trian'" in r.stderr


@pytest.mark.slow
def test_simulate_writes_run_logs_that_train_reads(tcp_exe, tmp_path):
    out = tmp_path / "logs"
    r = run(tcp_exe, "simulate", "--out", str(out), "--runs", "1", "--frames", "16", "--seed", "5")
    assert r.returncode == 0, r.stderr[-3000:]
    runlog = read_runlog(out / "run_000")
    assert runlog.frame_id.size == 16 and (out / "run_000" / "truth" / "artifacts.csv").is_file()
    r = run(
        tcp_exe,
        "train",
        "data=folder",
        f"data.paths=[{out}]",
        "tracking=none",
        "progress=false",
        "split.test_fraction=0.25",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "Test RMSE, g (thesis Table 4.3)" in r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["run_000"]  # training wrote nothing into the data folder
    # the model carries how the run's bags would be read (data.bag, resolved), for tcp predict
    from tcp.online.model_file import read_model_document

    (model,) = tmp_path.rglob("model.npz")
    bag = read_model_document(model)["meta"]["bag"]
    assert bag["imu_axis"] == "z" and bag["imu_gap"] == "skip" and bag["max_imu_gap"] > 0
    assert "cache_dir" not in bag and "side_file" not in bag  # no path of this machine travels with the model


def test_bad_config_value_fails_with_its_name(tcp_exe, tmp_path):
    r = run(tcp_exe, "train", "data.preset=huge", "tracking=none", cwd=tmp_path)
    assert r.returncode != 0
    assert "data.preset='huge' is unknown; allowed: ['default', 'small', 'speed']" in r.stderr


@pytest.mark.slow
def test_simulate_rosbag2_reads_back_as_the_same_run(tcp_exe, tmp_path):
    from tcp.data.rosbag.reader import read_rosbag

    r = run(tcp_exe, "simulate", "--out", str(tmp_path / "bags"), "--runs", "1", "--frames", "8", "--format", "rosbag2")
    assert r.returncode == 0, r.stderr[-3000:]
    r = run(tcp_exe, "simulate", "--out", str(tmp_path / "logs"), "--runs", "1", "--frames", "8")
    assert r.returncode == 0, r.stderr[-3000:]
    bag, folder = read_rosbag(tmp_path / "bags" / "run_000"), read_runlog(tmp_path / "logs" / "run_000")
    assert bag.frame_id.tolist() == folder.frame_id.tolist()
    assert abs(bag.imu_az - folder.imu_az).max() < 1e-9
    assert (bag.load_image(2) == folder.load_image(2)).all()
    # a bag is a training data source like a run-log folder, and gives the same samples
    from tcp.data.sources import folder_runs

    assert folder_runs([tmp_path / "bags"]) == [tmp_path / "bags" / "run_000"]
    outs = []
    for d in ("bags", "logs"):
        r = run(
            tcp_exe,
            "train",
            "data=folder",
            f"data.paths=[{tmp_path / d}]",
            "tracking=none",
            "progress=false",
            "split.test_fraction=0.25",
            cwd=tmp_path,
        )
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
        table = r.stdout[r.stdout.index("Samples per TNUD class") : r.stdout.index("(test samples")]
        # the models and baselines; the run-log folder also carries the simulator's truth (reference, floor)
        outs.append(
            [
                line
                for line in table.splitlines()
                if line.startswith(
                    ("  TNUD", "  no TNUD", "  constant", "  per-class", "  persistence", "  training", "  prediction")
                )
            ]
        )
    assert len(outs[0]) == 7 and outs[0] == outs[1]
