"""BorealTC-style CSV runs: real IMU and wheel-speed logs without images (SPEC §10).

A data folder holds one folder per terrain class (``ASPHALT``, ``SNOW``, ...), each with run pairs::

    imu_NN.csv   time,wx,wy,wz,ax,ay,az   seconds; rad/s; m/s^2 (az vertical, about +9.6 at rest); 100 Hz
    pro_NN.csv   time,curL,curR,velL,velR seconds; A; left/right wheel speed in m/s; about 6.5 Hz

Both files of a run share one clock. ``velL``/``velR`` are *linear* wheel (track) speeds in m/s, as the
data set's README states (not wheel angular rates in rad/s): the Husky's values stay within about
+-0.8 m/s (its top speed is 1 m/s), integer multiples of 1/127 m/s, and are used as given (no wheel
radius). A pivot turn (``velL = -velR``) has mean speed 0: it counts as standing still.

What this module does, in order (data flows one way):

1. :func:`read_run` reads and validates the two files of a run: only the columns it needs
   (``time``, ``az``; ``time``, ``velL``, ``velR``), ``az`` converted to g. Non-finite values and
   duplicate timestamps raise :class:`~tcp.core.errors.InputError` naming the file, row, column and time, or,
   with ``bad_rows="skip"``, drop the rows and count them. Times that go backwards always raise. IMU
   gaps longer than ``max_imu_gap`` are recorded (and their segments dropped) or, with
   ``gaps="error"``, raise.
2. :func:`odometry_distance`: the speed ``|(velL + velR) / 2|`` (the signed mean wheel speed is
   interpolated linearly to the IMU times, then its absolute value taken, so reversing counts as travel
   and a sign change passes through 0) and its trapezoidal integral, the path distance, at every IMU
   sample inside the odometry's time span.
3. :func:`segment_by_distance`: consecutive segments of ``segment_length`` metres of travel (0.25 m);
   each is kept or dropped with a reason (:data:`SKIP_REASONS`): its mean absolute speed below
   ``min_speed`` (0.05 m/s; the robot stood still during it), an IMU or odometry gap inside it, fewer
   than 2 IMU samples, or the run ending before the segment's distance is complete.
4. :func:`motion_stats` applies motion features (:mod:`tcp.stages.motion`) to ``az`` of every kept
   segment and summarises them per run, per class and per class and speed bin (:func:`speed_bin_rows`):
   medians over segments and counts, plus what was dropped and why. ``tcp motion-stats``
   (:func:`tcp.data.borealtc.command.main`) prints it.

A segment's speed (``Segments.speed``) is its distance over its time from the wheel speeds (the change of
the odometry distance over the change of time between its first and last IMU sample,
:func:`tcp.data.pairing.window_speed`, as the pairing of images computes it): the speed a sample of the
segment would carry. The speed bins (``--speed-bins``, :data:`DEFAULT_SPEED_BINS`) show how the motion
features change with the driving speed on real data.

The modules, in the order of that flow:

* :mod:`tcp.data.borealtc.runs`: finding, reading and validating runs (:class:`BorealRun`) and their odometry;
* :mod:`tcp.data.borealtc.segments`: distance segments and why one is dropped (:data:`SKIP_REASONS`);
* :mod:`tcp.data.borealtc.stats`: the motion features per run, class and speed bin, and their tables;
* :mod:`tcp.data.borealtc.command`: ``tcp motion-stats``, the command line.
"""
