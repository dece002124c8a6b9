# Image <-> vibration pairing (SPEC §2).
window: wheels      # wheels: any wheel in the ROI interval | origin: the thesis-literal robot origin
combine: none       # none: two samples per frame (left, right) | concat | max: one sample per frame
min_speed: 0.05     # m/s; slower frames produce no sample (counted)
max_imu_gap: 0.05   # s; a window with a larger IMU gap produces no sample (counted)
