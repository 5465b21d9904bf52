//! What the pipeline tests' configurations share.

use glam::DVec3;
use holorig_fusion::FusionConfig;
use holorig_pipeline::PipelineConfig;
use holorig_pipeline::group::GroupingConfig;
use holorig_pipeline::viewer::{HologramConfig, ViewerConfig};
use std::time::Duration;

/// A small pipeline: `grouping`, at most `point_budget` fused points, `hologram` for every
/// viewer at `viewers` (metres, up +Z), two-deep links, 50 ms capture timeouts, one fusion
/// and one CGH helper thread, the CPU engines, no idle slot.
pub fn config(
    grouping: GroupingConfig,
    point_budget: usize,
    hologram: HologramConfig,
    viewers: &[DVec3],
) -> PipelineConfig {
    PipelineConfig {
        grouping,
        fusion: FusionConfig {
            point_budget,
            ..FusionConfig::default()
        },
        backgrounds: Vec::new(),
        depth_corrections: Vec::new(),
        hologram,
        viewers: viewers
            .iter()
            .map(|&position_m| ViewerConfig {
                position_m,
                up: DVec3::Z,
            })
            .collect(),
        idle_slots: 0,
        queue_depth: 2,
        capture_timeout: Duration::from_millis(50),
        cgh_helper_threads: 1,
        fusion_threads: 1,
        start_order: Vec::new(),
        engines: std::sync::Arc::new(holorig_cgh::CpuEngines),
    }
}
