//! A device's streaming configuration in typed form, and the SDK's rules on it checked before
//! any call (so a bad rig file fails with the rule broken, not with `k4a_device_start_cameras
//! failed`). Pure: no SDK needed.

pub use holorig_k4a_calibration::{ColorFormat, ColorResolution, DepthMode, SyncRole};

/// Frame rate of both cameras.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Fps {
    /// 5 frames per second.
    Fps5,
    /// 15 frames per second.
    Fps15,
    /// 30 frames per second.
    #[default]
    Fps30,
}

impl Fps {
    /// Frames per second.
    pub fn hz(self) -> u32 {
        match self {
            Self::Fps5 => 5,
            Self::Fps15 => 15,
            Self::Fps30 => 30,
        }
    }

    /// Frame period, microseconds.
    pub fn period_us(self) -> u32 {
        1_000_000 / self.hz()
    }

    /// From frames per second (5, 15 or 30).
    pub fn from_hz(hz: u32) -> Option<Self> {
        match hz {
            5 => Some(Self::Fps5),
            15 => Some(Self::Fps15),
            30 => Some(Self::Fps30),
            _ => None,
        }
    }
}

/// The colour camera's format and resolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct ColorConfig {
    /// Pixel format.
    pub format: ColorFormat,
    /// Resolution.
    pub resolution: ColorResolution,
}

/// How one device streams (the SDK's `k4a_device_configuration_t`, typed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DeviceConfig {
    /// Depth mode; `None` turns the depth camera off.
    pub depth: Option<DepthMode>,
    /// Colour camera; `None` turns it off.
    pub color: Option<ColorConfig>,
    /// Frame rate.
    pub fps: Fps,
    /// Wired sync role.
    pub sync: SyncRole,
    /// Depth capture delay after the colour capture, microseconds (negative: depth first);
    /// within one frame period.
    pub depth_delay_off_color_us: i32,
    /// A subordinate's capture delay after the master's, microseconds (0 unless subordinate).
    pub subordinate_delay_off_master_us: u32,
    /// Deliver only captures with both images.
    pub synchronized_images_only: bool,
    /// Keep the front streaming LED off.
    pub disable_streaming_indicator: bool,
}

impl Default for DeviceConfig {
    /// NFOV unbinned depth, 720p BGRA colour, 30 fps, standalone, both images required.
    fn default() -> Self {
        Self {
            depth: Some(DepthMode::NfovUnbinned),
            color: Some(ColorConfig::default()),
            fps: Fps::Fps30,
            sync: SyncRole::Standalone,
            depth_delay_off_color_us: 0,
            subordinate_delay_off_master_us: 0,
            synchronized_images_only: true,
            disable_streaming_indicator: false,
        }
    }
}

/// A rule of the SDK that a configuration breaks.
#[derive(Clone, Debug, thiserror::Error, PartialEq, Eq)]
pub enum ConfigError {
    /// Both cameras are off.
    #[error("both cameras are off: enable depth or colour")]
    NothingEnabled,
    /// The frame rate is too high for a mode.
    #[error("{mode} does not run at 30 fps (use 15 or 5)")]
    FpsTooHigh {
        /// The mode (the SDK's name).
        mode: &'static str,
    },
    /// NV12 and YUY2 exist at 720p only.
    #[error("colour format {format:?} is only available at 720p, not {resolution:?}")]
    FormatResolution {
        /// The format.
        format: ColorFormat,
        /// The resolution asked for.
        resolution: ColorResolution,
    },
    /// A delay is not within one frame period.
    #[error("{field} = {value_us} us is not within one frame period ({period_us} us at {fps} fps)")]
    DelayTooLong {
        /// Which delay.
        field: &'static str,
        /// Its value, microseconds.
        value_us: i64,
        /// The frame period, microseconds.
        period_us: u32,
        /// Frames per second.
        fps: u32,
    },
    /// Only a subordinate has a delay off the master.
    #[error("subordinate_delay_off_master = {0} us on a device that is not a subordinate")]
    DelayWithoutSubordinate(u32),
    /// The master's colour camera drives the sync signal.
    #[error("a wired-sync master needs its colour camera on")]
    MasterWithoutColor,
    /// Synchronised images need both cameras.
    #[error("synchronized_images_only needs both the depth and the colour camera on")]
    SynchronizedNeedsBoth,
}

impl DeviceConfig {
    /// Check the SDK's rules (the ones `k4a_device_start_cameras` enforces).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.depth.is_none() && self.color.is_none() {
            return Err(ConfigError::NothingEnabled);
        }
        if self.fps == Fps::Fps30 {
            if self.depth == Some(DepthMode::WfovUnbinned) {
                return Err(ConfigError::FpsTooHigh {
                    mode: DepthMode::WfovUnbinned.sdk_name(),
                });
            }
            if let Some(c) = self.color
                && c.resolution == ColorResolution::R3072p
            {
                return Err(ConfigError::FpsTooHigh {
                    mode: ColorResolution::R3072p.sdk_name(),
                });
            }
        }
        if let Some(c) = self.color
            && matches!(c.format, ColorFormat::Nv12 | ColorFormat::Yuy2)
            && c.resolution != ColorResolution::R720p
        {
            return Err(ConfigError::FormatResolution {
                format: c.format,
                resolution: c.resolution,
            });
        }
        let period = self.fps.period_us();
        let too_long = |field, value_us: i64| ConfigError::DelayTooLong {
            field,
            value_us,
            period_us: period,
            fps: self.fps.hz(),
        };
        if self.depth_delay_off_color_us.unsigned_abs() >= period {
            return Err(too_long(
                "depth_delay_off_color",
                self.depth_delay_off_color_us as i64,
            ));
        }
        if self.subordinate_delay_off_master_us != 0 && self.sync != SyncRole::Subordinate {
            return Err(ConfigError::DelayWithoutSubordinate(
                self.subordinate_delay_off_master_us,
            ));
        }
        if self.subordinate_delay_off_master_us >= period {
            return Err(too_long(
                "subordinate_delay_off_master",
                self.subordinate_delay_off_master_us as i64,
            ));
        }
        if self.sync == SyncRole::Master && self.color.is_none() {
            return Err(ConfigError::MasterWithoutColor);
        }
        if self.synchronized_images_only && (self.depth.is_none() || self.color.is_none()) {
            return Err(ConfigError::SynchronizedNeedsBoth);
        }
        Ok(())
    }

    /// Offset of the depth frame's timestamp from the rig's trigger, microseconds: what a
    /// grouper subtracts besides the device's clock offset.
    pub fn trigger_offset_us(&self) -> i64 {
        self.subordinate_delay_off_master_us as i64 + self.depth_delay_off_color_us as i64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_is_valid_and_each_sdk_rule_is_enforced() {
        let ok = DeviceConfig::default();
        assert_eq!(ok.validate(), Ok(()));
        let with = |f: &dyn Fn(&mut DeviceConfig)| {
            let mut c = ok;
            f(&mut c);
            c.validate()
        };
        assert_eq!(
            with(&|c| {
                c.depth = None;
                c.color = None
            }),
            Err(ConfigError::NothingEnabled)
        );
        assert!(matches!(
            with(&|c| c.depth = Some(DepthMode::WfovUnbinned)),
            Err(ConfigError::FpsTooHigh { .. })
        ));
        assert_eq!(
            with(&|c| {
                c.depth = Some(DepthMode::WfovUnbinned);
                c.fps = Fps::Fps15
            }),
            Ok(())
        );
        assert!(matches!(
            with(&|c| c.color = Some(ColorConfig {
                format: ColorFormat::Bgra32,
                resolution: ColorResolution::R3072p
            })),
            Err(ConfigError::FpsTooHigh { .. })
        ));
        assert!(matches!(
            with(&|c| c.color = Some(ColorConfig {
                format: ColorFormat::Yuy2,
                resolution: ColorResolution::R1080p
            })),
            Err(ConfigError::FormatResolution { .. })
        ));
        assert!(matches!(
            with(&|c| c.depth_delay_off_color_us = -33_333),
            Err(ConfigError::DelayTooLong { .. })
        ));
        assert_eq!(with(&|c| c.depth_delay_off_color_us = -33_332), Ok(()));
        assert_eq!(
            with(&|c| c.subordinate_delay_off_master_us = 160),
            Err(ConfigError::DelayWithoutSubordinate(160))
        );
        assert_eq!(
            with(&|c| {
                c.sync = SyncRole::Subordinate;
                c.subordinate_delay_off_master_us = 160
            }),
            Ok(())
        );
        assert!(matches!(
            with(&|c| {
                c.sync = SyncRole::Subordinate;
                c.fps = Fps::Fps5;
                c.subordinate_delay_off_master_us = 200_000
            }),
            Err(ConfigError::DelayTooLong {
                period_us: 200_000,
                ..
            })
        ));
        assert_eq!(
            with(&|c| {
                c.sync = SyncRole::Master;
                c.color = None;
                c.synchronized_images_only = false
            }),
            Err(ConfigError::MasterWithoutColor)
        );
        assert_eq!(
            with(&|c| c.color = None),
            Err(ConfigError::SynchronizedNeedsBoth)
        );
    }

    #[test]
    fn fps_periods_and_parsing() {
        assert_eq!(Fps::Fps30.period_us(), 33_333);
        assert_eq!(Fps::from_hz(15), Some(Fps::Fps15));
        assert_eq!(Fps::from_hz(60), None);
    }
}
