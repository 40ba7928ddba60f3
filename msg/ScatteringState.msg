# The scattering state of the medium estimated from one parallel + cross pair
# (docs/METHOD.md sections 3-6): what every following cross frame is descattered with.
#
# header.stamp     stamp of the cross frame of the pair; header.frame_id its optical frame
std_msgs/Header header

# Decay rate of the polarized backscatter sigma and of the intensity sigma_i = alpha*sigma,
# per radian of path phase [1/rad] (NaN when no pixel gave a solution).
float64 sigma
float64 sigma_i
# Decay rate sigma per metre of round-trip path [1/m] (sigma / (c / (2 pi fmod))).
float64 sigma_per_m
# Constants used: sigma_i/sigma ratio and the amplitude/offset ratio of target light in the
# amplitude root (the calibration's k0; the robust estimator's k0_in_fog when it has one).
float64 alpha
float64 k0
# Fraction of pixels that gave a sigma estimate [0, 1].
float64 valid_fraction
# Mean polarized backscatter amplitude |z_p - z_x| over unsaturated pixels [DN].
float64 backscatter_energy_dn
# Modulation frequency of the pair [Hz].
float64 fmod_hz
# 'exact' or 'mean' (the estimator's phase model).
string phase_model
# 'camera' or 'fog_start': where the backscatter's degree of polarization decays from.
string dop_origin
# The robust estimator's options the state was estimated with, as a YAML mapping (empty: the
# plain estimator).
string robust_options
# True when sigma is finite and positive (descattering active).
bool valid
# Stamps and capture sequence ids of the two frames of the pair.
time parallel_stamp
time cross_stamp
uint64 parallel_seq_id
uint64 cross_seq_id
