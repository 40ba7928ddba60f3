# Calibration of one camera + polarizers + source setup (read by politof process/evaluate and
# by the processing node).  `politof calibrate ...` measures and rewrites these values.
k0: 0.71                 # amplitude/offset ratio of unscattered light (dark-room reference)
alpha: 0.4               # sigma_i = alpha * sigma (fog-chamber decay fit)
phase_offset_rad: 0.0    # constant phase rotated out of every phasor
tap_order: [0, 1, 2, 3]  # capture tap index holding reference shift k*pi/2, k = 0..3
phase_sign: 1            # -1 if the sensor's shifts run the other way
fog_start:               # where scattering begins: plane z = value_m, or range r = value_m
  kind: plane
  value_m: 0.30
fog_end:                 # where scattering ends (the chamber's back wall); null: it runs on
  kind: plane
  value_m: 1.0
saturation_dn: null      # taps at or above this count as saturated [DN]; null: the capture's metadata (ADC bits, black level, full well), else 1690 (datasheet full well 160 ke- x 0.0106 DN/e- = 1696 DN)
gain_dn_per_e: null      # conversion gain [DN/e-] measured by `politof calibrate noise`; null: the capture's metadata, else config/processing.yaml
read_noise_dn: null      # read noise [DN rms per tap] measured by `politof calibrate noise`; null: as gain_dn_per_e
light_offset_m: [-0.04, 0.0, 0.0]  # the source's position in the camera optical frame [m]
polarizer_zero_deg: 0.0  # stage angle at which the detector polarizer is parallel to the source
wiggle_path_m: []        # residual path error table (empty: no correction)
wiggle_error_m: []
phase_by_fmod: {}        # per frequency of a set, by MHz: {phase_offset_rad, wiggle_path_m, wiggle_error_m} in place of the three above (politof calibrate phase --per-frequency)
k0_in_fog: null          # contrast of target light in fog, robust estimator's eq. (16) (null: k0; the fast simulator keeps k0)
forward_delay_coeffs_m: []  # robust estimator's forward-scatter path bias [m] = sum c_k tau^k, c_1..c_n (empty: no correction)
forward_delay_tau_max: 0.0  # optical depth tau beyond which that bias is held at its value there
nearfield: null          # near-field backscatter model of an open scene (fog_end null), docs/RANGE.md: {emission_cos_power, phase_g, phase_back_fraction, phase_g_back, polarizer_leak}; null: the closed forms
