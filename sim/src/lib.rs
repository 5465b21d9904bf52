//! holorig-sim
