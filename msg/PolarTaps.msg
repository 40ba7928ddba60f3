# Raw polarimetric taps of one capture at one detector-polarizer angle.
#
# Self-describing: together with the embedded camera_info and source offset, a bag of these
# messages replays through processing_node with no driver and no calibration of the optics.
#
# header.stamp     device capture time (start of the first phase frame) mapped to the host
#                  clock; header.frame_id the camera's optical frame (REP 103: x right,
#                  y down, z forward)
std_msgs/Header header

# Driver-side capture counter: increases by one per capture, survives reconnects.
uint64 seq_id

# Detector polarizer angle relative to the source polarizer [deg], 0 = parallel,
# 90 = cross (stage angle minus stage_zero_deg).  NaN in measured when the stage could not
# report it.
float64 angle_commanded_deg
float64 angle_measured_deg
# The stage turned while this capture was exposed: angle_measured_deg is then the stage's
# position reports interpolated to the middle of the exposure (angle_commanded_deg is the
# target of the move).
bool moving
# Stage reading [deg] at which the detector polarizer is parallel to the source.
float64 stage_zero_deg

# Modulation frequency [Hz] and integration time per phase frame [s].
float64 fmod_hz
float64 integration_time_s

# Place of this capture in its frequency set: a depth frame is frequency_count captures
# (2-4; 1 for a single-frequency capture) at the same polarizer state, taken one after the
# other at frequency_index 0, 1, ... (the driver's frequencies_hz in order).  A count of 0
# (a message from before these fields) means a single frequency.
uint8 frequency_index
uint8 frequency_count

# Reference phase shift theta [deg] of each entry of taps, in the order of taps (the
# sensor's capture order), in the convention I = s + a*cos(phi - theta) of docs/METHOD.md
# section 1, i.e. after the sensor's MODREF is applied: the MLX75027's reset order
# (0, 180, 90, 270) programmed with MODREF = 1 is published as [0, 180, 270, 90].
float64[] phase_shifts_deg
# The programmed Px_PHASE_SHIFT values [deg], for the record.
float64[] programmed_shifts_deg

# Sensor output mode of the taps: "raw_a", "raw_b", "a_plus_b", "a_minus_b".
string output_mode

# Sensor die temperature [deg C] (NaN if unknown).
float32 temperature_c

# Tap value [DN] at or above which a tap is saturated (full well or ADC top code).
float32 saturation_dn

# Source position in the optical frame [m] (needed to turn path length into range).
geometry_msgs/Vector3 source_offset

# Intrinsics and distortion of the frames below (camera_info_manager YAML contents).
sensor_msgs/CameraInfo camera_info

# The phase frames (one per entry of phase_shifts_deg, four for a 4-phase capture) and the
# ambient frame (illumination off, same integration), each mono16 or 16UC1, little-endian,
# lossless raw DN.  The ambient image is the *sum* of ambient_count illumination-off frames
# (the sensor takes one per phase), so that it stays an exact integer: the ambient level is
# ambient / ambient_count [DN].
sensor_msgs/Image[] taps
sensor_msgs/Image ambient
uint32 ambient_count
# Stamp of the ambient frame (it may be older than the taps: in continuous mode one ambient
# frame serves the cross frames until the next one is taken).
time ambient_stamp
