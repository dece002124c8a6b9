"""Calibration: lens distortion is optional (none by default), serialises, and projects as OpenCV does."""

import dataclasses

import cv2
import numpy as np
import pytest

from tcp.core.errors import InputError
from tcp.robot.camera import Calibration, thesis_calibration

DIST = [-0.12, 0.05, 0.0008, -0.0006, -0.01]


def test_no_distortion_by_default_and_old_files_load():
    cal = thesis_calibration()
    assert cal.distortion.size == 0 and not cal.has_distortion
    d = cal.to_dict()
    del d["distortion"]  # a calibration serialised before the field existed
    for value in (None, []):
        old = Calibration.from_dict(d if value is None else {**d, "distortion": value})
        assert old.distortion.size == 0 and not old.has_distortion
    assert not Calibration.from_dict({**d, "distortion": [0, 0, 0, 0, 0]}).has_distortion


def test_distortion_round_trips_through_the_dict():
    cal = dataclasses.replace(thesis_calibration(), distortion=np.array(DIST))
    back = Calibration.from_dict(cal.to_dict())
    np.testing.assert_array_equal(back.distortion, DIST)
    assert back.has_distortion


@pytest.mark.parametrize("bad", [[0.1, 0.2, 0.3], [0.1, "x", 0, 0], [np.nan, 0, 0, 0, 0]])
def test_bad_distortion_names_the_field(bad):
    d = {**thesis_calibration().to_dict(), "distortion": bad}
    with pytest.raises(InputError, match=r"run.yaml: field 'camera.distortion' must be"):
        Calibration.from_dict(d, source="run.yaml")


def test_project_is_cv2_project_points():
    cal = thesis_calibration()
    cal_d = dataclasses.replace(cal, distortion=np.array(DIST))
    P = np.array([[0.2, 0.0, 0.5], [-0.3, 0.0, 1.2], [0.0, -0.1, 2.0]])
    Pc = cal.world_to_camera(P)
    want, _ = cv2.projectPoints(Pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cal.K, np.array(DIST))
    np.testing.assert_allclose(cal_d.project(P), want.reshape(-1, 2), rtol=0, atol=1e-9)
    # undistort_pixels inverts the distortion: the ideal pixels are the pinhole projection
    np.testing.assert_allclose(cal_d.undistort_pixels(cal_d.project(P)), cal.project(P), rtol=0, atol=1e-6)
    assert np.all(np.isnan(cal_d.project([[0.0, 0.0, -1.0]])))  # behind the camera
