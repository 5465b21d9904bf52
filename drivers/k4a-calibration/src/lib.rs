//! holorig-k4a-calibration
