"""The figures a person looks at (issue 3): contact sheet and acceleration trace, on a tiny simulated run."""

import dataclasses
import shutil

import cv2
import numpy as np
import pytest

from tcp.data.pairing import pair_frames
from tcp.data.runlog import read_runlog
from tcp.data.truth import read_truth, roi_ground_truth
from tcp.reporting import figures
from tcp.sim import sim_small_config, simulate_dataset
from tcp.stages.roi import WheelTrackRoi

pytestmark = pytest.mark.slow  # contact sheets and traces drawn from simulated runs, through the figure cache


@pytest.fixture(scope="module")
def sim_runs(tmp_path_factory):
    cfg = dataclasses.replace(sim_small_config(), frames_per_run=8, n_runs=1)
    from tcp.core.cachekey import cache_root

    return simulate_dataset(
        cfg, cache_root() / "sim" / "test-figures", progress=False, workers=1
    )  # as the cache holds them


def read_png(path):
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path} is not a readable image"
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def truth_has_artifact(run, roi):
    z_near, z_far = roi.ground_interval(run.calibration)
    r = run.robot
    xb = [
        [-(r.track_inner_half + r.wheel_width), -r.track_inner_half],
        [r.track_inner_half, r.track_inner_half + r.wheel_width],
    ]
    return roi_ground_truth(read_truth(run.root), run.frame_id, z_near, z_far, xb)


def test_contact_sheet_draws_the_roi_trapezoids_where_the_roi_stage_projects_them(sim_runs, tmp_path):
    roi = WheelTrackRoi()
    run = read_runlog(sim_runs[0])
    sheet = figures.contact_sheet(sim_runs, tmp_path / "sheet.png", per_type=3, roi_stage=roi, thumb_width=320)
    img = read_png(sheet.path)
    assert img.shape == (sheet.height, sheet.width, 3)
    assert sheet.width == 2 * 12 + 3 * 320 + 2 * 8
    assert (sheet.thumb_width, sheet.thumb_height) == (320, 180)
    gt = truth_has_artifact(run, roi)
    types = set(gt["terrain"][:, 0].tolist())
    assert {c.terrain for c in sheet.cells} == types  # one row per terrain type at the ROI centre
    assert 0 < len(sheet.cells) <= 3 * len(types)
    pos = {int(f): i for i, f in enumerate(run.frame_id)}
    poly = roi.polygons(run.calibration, run.robot)
    for cell in sheet.cells:
        i = pos[cell.frame_id]
        assert cell.has_artifact == tuple(bool(h) for h in gt["has_artifact"][i])
        assert cell.terrain == gt["terrain"][i, 0]
        for side in range(2):
            want = figures.COLOUR_ARTIFACT if gt["has_artifact"][i, side] else figures.COLOUR_CLEAR
            for u, v in poly[side]:  # every projected corner, scaled into the thumbnail, is outlined
                x, y = int(round(u * cell.scale)) + cell.x0, int(round(v * cell.scale)) + cell.y0
                np.testing.assert_array_equal(
                    img[y, x], want, err_msg=f"frame {cell.frame_id} side {side} corner ({u:.0f}, {v:.0f})"
                )
        # away from the outlines the thumbnail is the frame, shrunk with INTER_AREA
        thumb = cv2.resize(run.load_image(i), (sheet.thumb_width, sheet.thumb_height), interpolation=cv2.INTER_AREA)
        y, x = 20, sheet.thumb_width // 2
        np.testing.assert_array_equal(img[cell.y0 + y, cell.x0 + x], thumb[y, x])
    # both kinds of frame are shown when both exist
    shown = np.array([any(c.has_artifact) for c in sheet.cells])
    if gt["has_artifact"].any(axis=1).any() and (~gt["has_artifact"].any(axis=1)).any():
        assert shown.any() and (~shown).any()


def test_contact_sheet_without_truth_has_one_row_all(sim_runs, tmp_path):
    run_dir = tmp_path / "real_run"
    shutil.copytree(sim_runs[0], run_dir)
    shutil.rmtree(run_dir / "truth")
    sheet = figures.contact_sheet([run_dir], tmp_path / "sheet.png", per_type=2, thumb_width=160)
    assert [c.terrain for c in sheet.cells] == ["all", "all"]
    assert [c.frame_id for c in sheet.cells] == [0, 7]  # spread over the run
    img = read_png(sheet.path)
    poly = WheelTrackRoi().polygons(read_runlog(run_dir).calibration, read_runlog(run_dir).robot)
    c = sheet.cells[1]
    u, v = poly[1, 2]
    np.testing.assert_array_equal(
        img[int(round(v * c.scale)) + c.y0, int(round(u * c.scale)) + c.x0], figures.COLOUR_UNKNOWN
    )


def test_contact_sheet_rejects_bad_arguments(sim_runs, tmp_path):
    with pytest.raises(ValueError, match="per_type must be an integer >= 1"):
        figures.contact_sheet(sim_runs, tmp_path / "x.png", per_type=0)
    with pytest.raises(ValueError, match="run_paths is empty"):
        figures.contact_sheet([], tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_select_frames_balances_artifacts_and_spreads_known_answer():
    terrain = np.array(["a"] * 6 + ["b"] * 3, dtype=object)
    has = np.array([1, 0, 0, 1, 0, 0, 0, 0, 0], bool)
    rows = figures.select_frames(terrain, has, per_type=4, order=["b"])
    assert list(rows) == ["b", "a"]
    np.testing.assert_array_equal(rows["a"], [0, 3, 1, 5])  # both with an artifact, then two clear ones spread out
    np.testing.assert_array_equal(rows["b"], [6, 7, 8])  # no artifact frames: the clear ones fill the row


def test_trace_segments_are_the_training_pairing(sim_runs):
    run = read_runlog(sim_runs[0])
    roi = WheelTrackRoi()
    seg = figures.trace_segments(run, roi, window="origin")
    z_near, z_far = roi.ground_interval(run.calibration)
    pr = pair_frames(
        run.frame_t, run.imu_t, run.odom_t, run.odom_s, z_near, z_far, run.robot.wheelbase, window="origin"
    )
    np.testing.assert_array_equal(seg["frame_id"], run.frame_id[pr.ok])
    np.testing.assert_array_equal(seg["start"], pr.start[pr.ok])
    np.testing.assert_array_equal(seg["stop"], pr.stop[pr.ok])
    # origin window: the segment lasts the ROI length at the simulated speed
    np.testing.assert_allclose(seg["t1"] - seg["t0"], roi.length / 0.2, atol=0.03)
    np.testing.assert_array_equal(seg["has_artifact"], truth_has_artifact(run, roi)["has_artifact"][pr.ok])
    with pytest.raises(ValueError, match=r"window must be one of \['wheels', 'origin'\]"):
        figures.trace_segments(run, roi, window="axle")


def test_acceleration_trace_png(sim_runs, tmp_path):
    out = figures.acceleration_trace(sim_runs[0], tmp_path / "trace.png", max_seconds=10)
    img = read_png(out)
    assert img.shape == (550, 1000, 3)  # figsize (10, 5.5) at 100 dpi for a short trace
    assert (img < 50).all(axis=2).sum() > 1000  # the black trace is drawn
    out = figures.acceleration_trace(sim_runs[0], tmp_path / "trace_s.png", x_axis="distance")
    assert read_png(out).shape[0] == 550
    with pytest.raises(ValueError, match="x_axis must be one of"):
        figures.acceleration_trace(sim_runs[0], tmp_path / "bad.png", x_axis="frames")
    assert not (tmp_path / "bad.png").exists()


def test_write_data_figures_writes_next_to_simulated_data_once(sim_runs, tmp_path):
    out = figures.write_data_figures(sim_runs, tmp_path / "out", per_type=2)
    assert [p.name for p in out] == [figures.CONTACT_SHEET, figures.ACCELERATION_TRACE]
    beside = sim_runs[0].parent
    for p in out:
        assert p.is_file() and read_png(p).size
        assert (beside / p.name).read_bytes() == p.read_bytes()
    (beside / figures.CONTACT_SHEET).write_bytes(b"kept")  # an existing figure next to the data is not rewritten
    figures.write_data_figures(sim_runs, tmp_path / "out2", per_type=2)
    assert (beside / figures.CONTACT_SHEET).read_bytes() == b"kept"
    assert not list(beside.glob("*.tmp*"))
    # a non-simulated log (no truth) is left untouched
    real = tmp_path / "logs" / "run_a"
    shutil.copytree(sim_runs[0], real)
    shutil.rmtree(real / "truth")
    figures.write_data_figures([real], tmp_path / "out3", per_type=1)
    assert sorted(p.name for p in (tmp_path / "logs").iterdir()) == ["run_a"]
    assert (tmp_path / "out3" / figures.CONTACT_SHEET).is_file()


def test_pca_project_matches_scikit_learn_up_to_sign(tmp_path):
    from sklearn.decomposition import PCA

    from tcp.reporting.report import pca_project, plot_texture_pca

    rng = np.random.default_rng(0)
    X = rng.normal(size=(300, 6)) @ rng.normal(size=(6, 6)) * [1, 10, 100, 1, 1, 1]
    X = np.column_stack([X, np.full(300, 3.0)])  # a constant column is left out
    scores, explained = pca_project(X, 2)
    Z = X[:, :6]
    Z = (Z - Z.mean(0)) / Z.std(0)
    ref = PCA(n_components=2).fit(Z)
    ref_scores = ref.transform(Z)
    for j in range(2):
        sign = np.sign(scores[:, j] @ ref_scores[:, j])
        np.testing.assert_allclose(sign * scores[:, j], ref_scores[:, j], atol=1e-9)
    np.testing.assert_allclose(explained, ref.explained_variance_ratio_, rtol=1e-9)
    out = plot_texture_pca(X, np.where(X[:, 0] > 0, "gravel", "grass"), tmp_path / "pca.png")
    assert out.is_file() and out.stat().st_size > 1000
    with pytest.raises(ValueError, match="constant"):
        pca_project(np.ones((5, 3)))


def test_data_figures_are_reused_by_key_from_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TCP_CACHE_DIR", str(tmp_path / "cache"))
    runs = simulate_dataset(
        dataclasses.replace(sim_small_config(), frames_per_run=6), tmp_path / "sim", progress=False, workers=1
    )
    calls = []
    real = figures.contact_sheet
    monkeypatch.setattr(figures, "contact_sheet", lambda *a, **k: calls.append(1) or real(*a, **k))
    first = figures.write_data_figures(runs, tmp_path / "a", cache_key="k1")
    second = figures.write_data_figures(runs, tmp_path / "b", cache_key="k1")
    assert len(calls) == 1, "the second call with the same key must copy, not draw"
    for f, g in zip(first, second):
        assert f.name == g.name and f.read_bytes() == g.read_bytes()
    figures.write_data_figures(runs, tmp_path / "c", cache_key="k2")
    assert len(calls) == 2, "another key draws again"
    assert sorted(p.name for p in (tmp_path / "sim").iterdir()) == ["run_000"]  # nothing beside a user's data
    keyed = sorted(p.name for p in (tmp_path / "cache" / "figures").iterdir())
    assert len(keyed) == 2 and keyed[0].startswith("k1-") and keyed[1].startswith("k2-")
    (runs[0] / "truth" / "terrain.csv").write_text((runs[0] / "truth" / "terrain.csv").read_text() + "\n")
    figures.write_data_figures(runs, tmp_path / "d", cache_key="k1")
    assert len(calls) == 3, "other data (its truth changed) draws again"


def test_a_change_of_the_figures_code_draws_them_again_and_refreshes_the_copies(tmp_path, monkeypatch):
    from tcp.core import cachekey
    from tcp.core.cachekey import cache_root

    monkeypatch.setenv("TCP_CACHE_DIR", str(tmp_path / "cache"))
    runs = simulate_dataset(
        dataclasses.replace(sim_small_config(), frames_per_run=6),
        cache_root() / "sim" / "entry",
        progress=False,
        workers=1,
    )
    beside = runs[0].parent
    calls = []
    real = figures.contact_sheet

    def drawn(*a, **k):  # the drawing of an edited figures.py: other bytes
        calls.append(1)
        out = real(*a, **k)
        if len(calls) > 1:
            out.path.write_bytes(b"redrawn")
        return out

    monkeypatch.setattr(figures, "contact_sheet", drawn)
    figures.write_data_figures(runs, tmp_path / "a", cache_key="k1")
    assert (
        len(calls) == 1
        and (beside / figures.CONTACT_SHEET).read_bytes() == (tmp_path / "a" / figures.CONTACT_SHEET).read_bytes()
    )
    real_digest = cachekey._file_code_digest
    monkeypatch.setattr(
        cachekey,
        "_file_code_digest",  # figures.py edited
        lambda path, name=None: ("edited" if path.name == "figures.py" else "") + real_digest(path, name),
    )
    figures.write_data_figures(runs, tmp_path / "b", cache_key="k1")
    assert len(calls) == 2, "edited figure code must draw again, not copy the old figures"
    assert (tmp_path / "b" / figures.CONTACT_SHEET).read_bytes() == b"redrawn"
    assert (beside / figures.CONTACT_SHEET).read_bytes() == b"redrawn", "the copy next to the data is refreshed"
    figures.write_data_figures(runs, tmp_path / "c", cache_key="k1")
    assert len(calls) == 2 and (tmp_path / "c" / figures.CONTACT_SHEET).read_bytes() == b"redrawn"
    # a figure beside the data that someone else changed is kept when the key changes; tcp's own is refreshed
    (beside / figures.ACCELERATION_TRACE).write_bytes(b"mine")
    sheet_before = (beside / figures.CONTACT_SHEET).stat().st_ino
    figures.write_data_figures(runs, tmp_path / "d", cache_key="k2")
    assert len(calls) == 3
    assert (beside / figures.ACCELERATION_TRACE).read_bytes() == b"mine"
    assert (beside / figures.CONTACT_SHEET).stat().st_ino != sheet_before  # rewritten (atomically: a new file)
    assert sorted(p.name for p in beside.iterdir()) == sorted(
        [figures.COPIES_MANIFEST, figures.ACCELERATION_TRACE, figures.CONTACT_SHEET, "run_000"]
    )
