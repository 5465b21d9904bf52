//! holorig-slm
