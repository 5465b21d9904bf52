//! A rig of up to nine Azure Kinects on one wired sync chain: each device's role and delays,
//! the checks, and the start order (subordinates before the master, which triggers them).
//! Pure planning plus [`start_all`] over any `RgbdSource`.
//!
//! Subordinate delays are staggered by [`DELAY_STEP_US`]: a depth camera's laser pulses for
//! about 125 us of each frame, and two overlapping lasers corrupt each other's depth.

use crate::config::{ConfigError, DeviceConfig, SyncRole};

/// Most devices on one sync chain.
pub const MAX_DEVICES: usize = 9;

/// Step between subordinates' delays off the master, microseconds (longer than one depth
/// exposure, so no two lasers overlap).
pub const DELAY_STEP_US: u32 = 160;

/// One device of a rig as a rig file names it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RigMember {
    /// Serial number.
    pub serial: String,
    /// Role on the sync cable.
    pub role: SyncRole,
}

/// Why a rig is not valid.
#[derive(Clone, Debug, thiserror::Error, PartialEq, Eq)]
pub enum RigError {
    /// No devices.
    #[error("a rig needs at least one device")]
    Empty,
    /// More than [`MAX_DEVICES`].
    #[error("{0} devices: a sync chain takes at most {MAX_DEVICES}")]
    TooMany(usize),
    /// Wired sync needs exactly one master.
    #[error("wired sync needs exactly one master, the rig has {0}")]
    Masters(usize),
    /// Standalone devices mixed with a sync chain.
    #[error("{0} is standalone in a wired-sync rig: give every device a role on the chain")]
    Standalone(String),
    /// A serial appears twice.
    #[error("serial {0} appears twice")]
    Duplicate(String),
    /// A device's resulting configuration breaks a rule (a delay beyond the frame period).
    #[error("device {serial}: {source}")]
    Config {
        /// Serial of the device.
        serial: String,
        /// The rule.
        source: ConfigError,
    },
}

/// The configuration of every device, and the order to start them in.
#[derive(Clone, Debug, PartialEq)]
pub struct RigPlan {
    /// Serial and configuration per device, in the rig's (camera index) order.
    pub devices: Vec<(String, DeviceConfig)>,
    /// Camera indices in start order: subordinates, then the master.
    pub start_order: Vec<usize>,
}

impl RigPlan {
    /// Per-camera offset of its depth timestamps from the master's trigger, microseconds (a
    /// grouper adds each device's clock offset, learned or measured, to these).
    pub fn trigger_offsets_us(&self) -> Vec<i64> {
        self.devices
            .iter()
            .map(|(_, c)| c.trigger_offset_us())
            .collect()
    }
}

/// Plan a rig: every device gets `base` with its role; the k-th subordinate (in rig order)
/// is delayed `k * DELAY_STEP_US` off the master; everything is validated.
pub fn plan(members: &[RigMember], base: &DeviceConfig) -> Result<RigPlan, RigError> {
    if members.is_empty() {
        return Err(RigError::Empty);
    }
    if members.len() > MAX_DEVICES {
        return Err(RigError::TooMany(members.len()));
    }
    for (i, m) in members.iter().enumerate() {
        if members[..i].iter().any(|o| o.serial == m.serial) {
            return Err(RigError::Duplicate(m.serial.clone()));
        }
    }
    let count = |r| members.iter().filter(|m| m.role == r).count();
    let synced = count(SyncRole::Master) + count(SyncRole::Subordinate) > 0;
    if synced {
        if count(SyncRole::Master) != 1 {
            return Err(RigError::Masters(count(SyncRole::Master)));
        }
        if let Some(m) = members.iter().find(|m| m.role == SyncRole::Standalone) {
            return Err(RigError::Standalone(m.serial.clone()));
        }
    }
    let mut subordinate = 0u32;
    let mut devices = Vec::with_capacity(members.len());
    for m in members {
        let mut c = *base;
        c.sync = m.role;
        c.subordinate_delay_off_master_us = 0;
        if m.role == SyncRole::Subordinate {
            subordinate += 1;
            c.subordinate_delay_off_master_us = subordinate * DELAY_STEP_US;
        }
        c.validate().map_err(|source| RigError::Config {
            serial: m.serial.clone(),
            source,
        })?;
        devices.push((m.serial.clone(), c));
    }
    Ok(RigPlan {
        devices,
        start_order: start_order(&members.iter().map(|m| m.role).collect::<Vec<_>>()),
    })
}

/// Start order for these roles: subordinates (and standalone devices) first, the master last,
/// because a subordinate that starts after the master misses its first triggers.
pub fn start_order(roles: &[SyncRole]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..roles.len())
        .filter(|&i| roles[i] != SyncRole::Master)
        .collect();
    order.extend((0..roles.len()).filter(|&i| roles[i] == SyncRole::Master));
    order
}

/// The members of a wired-sync chain of `serials` (rig order): one device alone streams
/// standalone; of several, the one at `master` drives the chain and the others are its
/// subordinates (`None`, or an index past the end: no master, which [`plan`] refuses).
pub fn chain(serials: &[String], master: Option<usize>) -> Vec<RigMember> {
    serials
        .iter()
        .enumerate()
        .map(|(k, serial)| RigMember {
            serial: serial.clone(),
            role: if serials.len() == 1 {
                SyncRole::Standalone
            } else if Some(k) == master {
                SyncRole::Master
            } else {
                SyncRole::Subordinate
            },
        })
        .collect()
}

// Starting in order is not Azure Kinect specific: the pipeline uses the same function.
pub use holorig_core::source::start_all;

#[cfg(test)]
mod tests {
    use super::*;

    fn members(roles: &[SyncRole]) -> Vec<RigMember> {
        roles
            .iter()
            .enumerate()
            .map(|(i, &role)| RigMember {
                serial: format!("{:012}", i + 1),
                role,
            })
            .collect()
    }

    #[test]
    fn subordinates_are_staggered_by_160_us_and_start_before_the_master() {
        use SyncRole::*;
        let roles = [Subordinate, Subordinate, Master, Subordinate, Subordinate];
        let p = plan(&members(&roles), &DeviceConfig::default()).unwrap();
        let delays: Vec<u32> = p
            .devices
            .iter()
            .map(|(_, c)| c.subordinate_delay_off_master_us)
            .collect();
        assert_eq!(delays, [160, 320, 0, 480, 640]);
        assert_eq!(p.start_order, [0, 1, 3, 4, 2]);
        assert_eq!(p.devices[2].1.sync, Master);
        assert_eq!(p.trigger_offsets_us(), [160, 320, 0, 480, 640]);
        // Nine devices fit at 30 fps; ten do not fit a chain.
        let mut nine = vec![Master];
        nine.extend([Subordinate; 8]);
        assert!(plan(&members(&nine), &DeviceConfig::default()).is_ok());
        nine.push(Subordinate);
        assert_eq!(
            plan(&members(&nine), &DeviceConfig::default()),
            Err(RigError::TooMany(10))
        );
    }

    #[test]
    fn bad_rigs_are_refused_with_the_rule_they_break() {
        use SyncRole::*;
        let base = DeviceConfig::default();
        assert_eq!(plan(&[], &base), Err(RigError::Empty));
        assert_eq!(
            plan(&members(&[Subordinate, Subordinate]), &base),
            Err(RigError::Masters(0))
        );
        assert_eq!(
            plan(&members(&[Master, Master]), &base),
            Err(RigError::Masters(2))
        );
        assert!(matches!(
            plan(&members(&[Master, Standalone]), &base),
            Err(RigError::Standalone(_))
        ));
        let mut dup = members(&[Master, Subordinate]);
        dup[1].serial = dup[0].serial.clone();
        assert!(matches!(plan(&dup, &base), Err(RigError::Duplicate(_))));
        // A colour delay near a full period at 30 fps breaks the per-device rule.
        let mut late = base;
        late.depth_delay_off_color_us = 40_000;
        assert!(matches!(
            plan(&members(&[Master, Subordinate]), &late),
            Err(RigError::Config { .. })
        ));
        // All standalone: no chain, no delays.
        let p = plan(&members(&[Standalone, Standalone]), &base).unwrap();
        assert!(
            p.devices
                .iter()
                .all(|(_, c)| c.subordinate_delay_off_master_us == 0)
        );
    }
}
