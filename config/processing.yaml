# Estimator options (politof process/evaluate, processing node).
phase_model: mean        # 'exact' phasor model or the paper's 'mean' phase model (measured best: docs/ESTIMATOR.md)
sigma_solver: table      # 'table' (monotone inversion) or 'adam' (the paper's reference solver)
min_amplitude_dn: 4.0    # cross phasor amplitude below this: invalid pixel
min_pdi_amplitude_dn: 2.0  # |z_d| below this: the pixel gives no sigma
min_depth_m: 0.05        # valid depth range along the optical axis [m]
max_depth_m: 1.8
dehaze_P: null           # instant dehazing: null = estimate from medium-only pixels
dehaze_A_inf: null
gain_dn_per_e: 0.0106    # tap noise model for the confidence image (datasheet conversion gain)
read_noise_dn: 0.88      # 83 e- dark noise x 0.0106 DN/e-
confidence_tolerance_m: 0.01  # depth standard deviation at which confidence is 0.5
min_confidence: 0.0      # confidence below which a pixel gets no depth, flag low_confidence (0: off)
backscatter_smoothing_px: 3   # radius [px] of the average of A (0: per pixel, the paper)
dop_origin: fog_start    # DoP of backscatter decays from the fog start ('camera': the paper's eq. 8)
baselines: {}             # options of the baselines by name (docs/BASELINES.md)
# multi-frequency depth (methods range, cross-mf; docs/RANGE.md)
frequencies_hz: [80.0e+6, 60.0e+6, 50.0e+6]  # the set of one depth frame: 15 m unambiguous (gcd 10 MHz)
unwrap_min_margin: 13.8  # chi2 of the runner-up minus the best's, at least (2 ln 1000): else ambiguous
unwrap_max_chi2: 13.8    # chi2 of the best wrap hypothesis, at most (99.9 % point, 2 dof): else ambiguous
unwrap_backscatter_error: 1.0  # share of the removed backscatter amplitude counted as phase noise
nearfield_backscatter_error: 0.01  # the same with the near-field model of an open scene (calibration nearfield, fog_end null)
