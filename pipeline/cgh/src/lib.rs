//! holorig-cgh
