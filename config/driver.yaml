# driver_node parameters (politof_node/ros/driver_node.py lists them all).  The launch files
# set the device URLs, camera name, mode and angles; these are the remaining defaults.
frequencies_hz: [80000000.0, 60000000.0, 50000000.0]  # frequency set of a depth frame [Hz]:
                             # 2-4 captured in turn at each polarizer state (15 m unambiguous)
fmod_hz: 0.0                 # > 0: a single modulation frequency [Hz] instead of the set
integration_time_us: 300.0   # integration time per phase [us]
sensor_frame_rate_hz: 30.0   # sensor frame rate [Hz]; continuous mode streams at this rate
output_mode: raw_a           # raw_a or raw_b: the estimator needs the offset (not A-B)
parallel_every_s: 5.0        # continuous mode: parallel-frame refresh period [s]
settle_s: 0.05               # wait after a stage move before capturing [s] (the mount rings)
angle_tolerance_deg: 0.2     # measured polarizer angle further than this from the command: error
home_on_start: true          # home the stage when it is opened (absolute angles need it)
polarizer_zero_deg: 0.0      # stage reading at which the polarizers are parallel
                             # (politof calibrate polarizer-zero measures it)
min_angle_deg: -180.0        # services refuse polarizer angles outside this range [deg]
max_angle_deg: 360.0
stage_velocity_deg_s: 10.0   # K10CR1 maximum: 10 deg/s (a 90 deg switch takes ~10 s)
source_offset_m: []          # light source in the optical frame [m]; [] = light_offset_m
                             # of the calibration file (calibration_file, default the package's)
saturation_dn: 1696.0        # a full pixel: 160 ke- full well x 0.0106 DN/e- [DS p.17]
allow_register_writes: false # write_register service refuses unless true
reconnect_interval_s: 1.0    # pause between attempts to reopen a lost device [s]
stream_without_stage: true   # continuous/sweep: stream at the last angle while the stage is lost
expected_rate_hz: 0.0        # diagnostics rate check; 0 = sensor rate in continuous/sweep mode
publish_tf: true             # static <camera>_link -> <camera>_optical_frame
