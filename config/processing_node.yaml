# processing_node parameters (politof_node/ros/processing_node.py lists them all); the
# estimator's own settings stay in processing.yaml and the calibration in calibration.yaml.
method: polarimetric          # or a baseline: cross, parallel, conventional, ... (politof methods)
robust: {}                    # robust methods' options, e.g. {regularization: box} (RobustSettings)
angle_tolerance_deg: 1.0      # angles within this of 0 / 90 deg (mod 180) are parallel / cross
any_angle: true               # frames at any other angle (stage moves, sweeps) and parallel
                              # frames: descattered as the cross frame they stand for
polarized_smoothing_px: 5     # box smoothing of the state's polarized part [px] (0: none)
                              # (fit_window_s, refit_every_s, max_state_age_s: the launch files)
max_pair_gap_s: 60.0          # parallel and cross frames further apart are not paired [s]
publish_without_state: false  # plain cross depth before the first parallel frame
state_lag_s: 1.0              # a new state (computed in the background) is used for frames
                              # stamped this long after its pair; 0: in line [s]
expected_rate_hz: 0.0         # depth rate the diagnostics check against (0: no check)
max_latency_s: 0.05           # diagnostics WARN above this p99 stamp-to-publish time [s]
queue_size: 4                 # subscriber queue [messages]
publish_thread: false         # send the outputs of frame n while computing frame n + 1
gil_switch_interval_s: 0.001  # sys.setswitchinterval: the worker yields the interpreter sooner [s]
fast_receive: true            # one socket read per large message (politof_node.ros.socket_patch)
freeze_gc_after_frames: 30    # then gc.collect() + gc.freeze() once (0: never)
timing_log: ''                # a CSV line per published frame: its timeline (bench/bench_ros.py)
