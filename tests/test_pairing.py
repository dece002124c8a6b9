"""Pairing (SPEC §2): which acceleration belongs to which frame."""

import numpy as np
import pytest

from tcp.data.pairing import SKIP_NOT_COVERED, SKIP_NOT_MOVING, motion_window, pair_frames

Z_NEAR, Z_FAR, WHEELBASE, SPEED = 0.439, 0.689, 0.27, 0.2


def straight_run(n_frames=8, fs=100.0, bump_frame=4, pulse=0.5):
    """Robot at constant speed; frames every 0.5 m; a 10 mm bump in the middle of frame `bump_frame`'s ROI.

    The accelerometer sees a short pulse each time a wheel axle crosses the bump (front axle when the
    origin is b/2 before it, rear axle b/2 after it).
    """
    frame_s = 0.5 * (np.arange(n_frames) + 1)
    frame_t = frame_s / SPEED
    t_end = frame_t[-1] + 6.0
    imu_t = np.arange(0, t_end, 1 / fs)
    odom_t = np.arange(0, t_end, 0.05)
    odom_s = SPEED * odom_t
    bump = frame_s[bump_frame] + 0.5 * (Z_NEAR + Z_FAR)
    az = np.ones_like(imu_t)
    for origin_at in (bump - WHEELBASE / 2, bump + WHEELBASE / 2):
        t_cross = origin_at / SPEED
        az[np.abs(imu_t - t_cross) < 0.05] += pulse
    return frame_t, imu_t, az, odom_t, odom_s


def amplitudes(pr, az):
    return np.array([az[a:b].max() - az[a:b].min() if a >= 0 else np.nan for a, b in zip(pr.start, pr.stop)])


def test_bump_lands_in_its_frame_only_with_wheels_window():
    frame_t, imu_t, az, odom_t, odom_s = straight_run()
    pr = pair_frames(frame_t, imu_t, odom_t, odom_s, Z_NEAR, Z_FAR, WHEELBASE, window="wheels")
    amp = amplitudes(pr, az)
    hit = np.flatnonzero(amp > 0.25)
    assert hit.tolist() == [4], amp


def test_origin_window_misses_the_bump():
    frame_t, imu_t, az, odom_t, odom_s = straight_run()
    pr = pair_frames(frame_t, imu_t, odom_t, odom_s, Z_NEAR, Z_FAR, WHEELBASE, window="origin")
    amp = amplitudes(pr, az)
    assert np.nanmax(amp) < 0.25, amp  # the front axle crosses before the window opens, the rear after it closes


def test_window_lengths():
    lo, hi = motion_window(np.array([0.0]), Z_NEAR, Z_FAR, WHEELBASE, "wheels")
    assert hi[0] - lo[0] == pytest.approx(0.25 + 0.27)
    lo, hi = motion_window(np.array([1.0]), Z_NEAR, Z_FAR, WHEELBASE, "origin")
    assert (lo[0], hi[0]) == pytest.approx((1.439, 1.689))
    with pytest.raises(ValueError, match="pairing.window must be one of"):
        motion_window(np.array([0.0]), Z_NEAR, Z_FAR, WHEELBASE, "front")


def test_segment_length_matches_travel_time():
    frame_t, imu_t, az, odom_t, odom_s = straight_run()
    pr = pair_frames(frame_t, imu_t, odom_t, odom_s, Z_NEAR, Z_FAR, WHEELBASE, window="origin")
    n = pr.stop[pr.ok] - pr.start[pr.ok]
    # 0.25 m at 0.2 m/s and 100 Hz: 125 samples (the thesis's figure), +-1 for the inclusive ends
    assert np.all(np.abs(n - 125) <= 1), n


def test_skips_are_counted_with_reasons():
    frame_t, imu_t, az, odom_t, odom_s = straight_run(n_frames=6)
    # the robot stands still until t = 4 s: frames before that are "not moving"
    odom_s = np.where(odom_t < 4.0, 0.0, SPEED * (odom_t - 4.0))
    frame_t = np.array([1.0, 2.0, 6.0, 8.0])
    imu_cut = imu_t < 11.5  # the IMU stops early: the last frame's window is not covered
    pr = pair_frames(frame_t, imu_t[imu_cut], odom_t, odom_s, Z_NEAR, Z_FAR, WHEELBASE)
    assert pr.reason.tolist()[:2] == [SKIP_NOT_MOVING, SKIP_NOT_MOVING]
    assert pr.reason[2] == ""
    assert pr.reason[3] == SKIP_NOT_COVERED
    assert pr.skipped == {SKIP_NOT_MOVING: 2, SKIP_NOT_COVERED: 1}
    assert pr.start[0] == -1 and pr.start[2] >= 0


def test_imu_gaps_are_the_gaps_the_pairing_skips():
    from tcp.data.pairing import SKIP_IMU_GAP, imu_gaps

    frame_t, imu_t, az, odom_t, odom_s = straight_run()
    lo, hi = motion_window(np.interp(frame_t, odom_t, odom_s), Z_NEAR, Z_FAR, WHEELBASE)
    t_mid = 0.5 * (lo[2] + hi[2]) / SPEED  # inside frame 2's window only
    keep = np.abs(imu_t - t_mid) > 0.04  # removes 8 or 9 samples: a gap of 0.08-0.09 s
    gaps = imu_gaps(imu_t[keep], 0.05)
    assert gaps.shape == (1, 2) and 0.08 <= gaps[0, 1] - gaps[0, 0] < 0.095
    assert gaps[0, 0] < t_mid < gaps[0, 1]
    assert imu_gaps(imu_t[keep], 0.1).shape == (0, 2)
    pr = pair_frames(frame_t, imu_t[keep], odom_t, odom_s, Z_NEAR, Z_FAR, WHEELBASE, max_imu_gap=0.05)
    assert pr.skipped == {SKIP_IMU_GAP: 1} and pr.reason[2] == SKIP_IMU_GAP
    with pytest.raises(ValueError, match="max_imu_gap must be a number > 0"):
        imu_gaps(imu_t, 0.0)


def test_window_speed_is_the_time_average_of_a_varying_speed():
    # v(t) = 0.3 + 0.1 sin(t): s(t) = 0.3 t + 0.1 (1 - cos t), in closed form; a window's mean speed is
    # (s(t_hi) - s(t_lo)) / (t_hi - t_lo), whatever the speed did inside it
    t = np.arange(0.0, 60.0, 0.01)
    s = 0.3 * t + 0.1 * (1.0 - np.cos(t))
    frame_t = np.arange(2.0, 50.0, 1.7)
    pr = pair_frames(frame_t, t, t, s, z_near=0.4, z_far=0.9, wheelbase=0.4)
    assert pr.ok.all()
    lo, hi = motion_window(pr.frame_s, 0.4, 0.9, 0.4)
    t_lo, t_hi = np.interp(lo, s, t), np.interp(hi, s, t)
    truth = np.array([0.3 + 0.1 * (np.cos(a) - np.cos(b)) / (b - a) for a, b in zip(t_lo, t_hi)])
    np.testing.assert_allclose(pr.speed, truth, rtol=1e-4)
    assert np.ptp(pr.speed) > 0.1  # the speed varies between windows: not one constant


def test_window_speed_is_nan_for_skipped_frames():
    t = np.arange(0.0, 20.0, 0.01)
    s = np.where(t < 5.0, 0.0, 0.2 * (t - 5.0))  # at rest for 5 s
    pr = pair_frames(np.array([1.0, 8.0]), t, t, s, z_near=0.4, z_far=0.9, wheelbase=0.4)
    assert pr.reason[0] == SKIP_NOT_MOVING and np.isnan(pr.speed[0])
    assert pr.ok[1] and abs(pr.speed[1] - 0.2) < 1e-6
