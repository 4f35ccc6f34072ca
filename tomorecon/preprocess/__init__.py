"""Camera image preprocessing before reconstruction."""

from tomorecon.preprocess.background import preprocess
from tomorecon.preprocess.chain import (
    MINIMUM_MODES,
    NORMALISE_MODES,
    PREPROCESS_KEYS,
    FittedPreprocess,
    PreprocessConfig,
    parse_subtract_minimum,
    sliding_window,
)

__all__ = ["MINIMUM_MODES", "NORMALISE_MODES", "PREPROCESS_KEYS", "FittedPreprocess",
           "PreprocessConfig", "parse_subtract_minimum", "preprocess", "sliding_window"]
