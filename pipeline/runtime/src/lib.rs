//! holorig-pipeline
