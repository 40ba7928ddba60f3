"""Pixel flags (uint8 bit field) shared by every method and published by the nodes."""

SATURATED = 1        #: a raw tap at or above the saturation level
LOW_AMPLITUDE = 2    #: cross phasor amplitude below min_amplitude_dn
NO_SIGMA = 4         #: the state has no sigma (no polarized backscatter measurable)
NO_BACKSCATTER = 8   #: r < 0 in the amplitude root: measured contrast above k0, A = 0
PHASE_RANGE = 16     #: depth outside [min_depth_m, max_depth_m]
MEDIUM_ONLY = 32     #: (baselines) the pixel is taken to see only the medium: no depth
NO_MODEL = 64        #: (baselines) the method's model has no solution at the pixel
#: confidence below the min_confidence setting (set after the method, for every method)
LOW_CONFIDENCE = 128
#: flags that make depth NaN (the others are kept as information)
INVALID = SATURATED | LOW_AMPLITUDE | PHASE_RANGE | LOW_CONFIDENCE

FLAG_NAMES = {SATURATED: "saturated", LOW_AMPLITUDE: "low_amplitude", NO_SIGMA: "no_sigma",
              NO_BACKSCATTER: "no_backscatter", PHASE_RANGE: "phase_range",
              MEDIUM_ONLY: "medium_only", NO_MODEL: "no_model", LOW_CONFIDENCE: "low_confidence"}
