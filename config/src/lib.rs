//! holorig-config
