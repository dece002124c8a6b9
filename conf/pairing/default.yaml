# Image <-> vibration pairing (SPEC §2), the defaults of tcp.core.schema.PairingConfig:
#   window: wheels       wheels: any wheel in the ROI interval | origin: the thesis-literal robot origin
#   combine: none        none: two samples per frame (left, right) | concat | max: one sample per frame
#   min_speed: 0.05      m/s, >= 0; slower frames produce no sample (counted)
#   max_imu_gap: 0.05    s, > 0; a window with a larger IMU gap produces no sample (counted)
defaults:
  - /schema/pairing@_here_
