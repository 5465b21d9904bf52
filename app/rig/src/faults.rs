//! Fault drills: the cameras and SLM outputs `[[faults]]` names wrapped with the sim's fault
//! injectors, through the same traits the real devices implement.

use crate::Result;
use crate::assemble::{at, viewer_name};
use holorig_config::Rig;
use holorig_config::rig::{FaultKind, FaultSpec, GarbageKind};
use holorig_core::source::RgbdSource;
use holorig_pipeline::ViewerSink;
use holorig_sim::faults::{Fault, FaultyOutput, FaultySource, Garbage, OutputFault, Trigger};
use std::time::Duration;

/// Wrap the cameras and SLM outputs `[[faults]]` names with [`FaultySource`] and
/// [`FaultyOutput`], each with its entries' schedule (a camera's in file order); the others
/// are left as they are. Returns one line per armed fault, for the log.
pub fn inject_faults(
    rig: &Rig,
    sources: &mut Vec<Box<dyn RgbdSource>>,
    outputs: &mut Vec<ViewerSink>,
) -> Result<Vec<String>> {
    let mut cameras: Vec<Vec<(Trigger, Fault)>> = vec![Vec::new(); sources.len()];
    let mut slms: Vec<Vec<(u64, OutputFault)>> = vec![Vec::new(); outputs.len()];
    let mut lines = Vec::with_capacity(rig.faults.len());
    for (i, f) in rig.faults.iter().enumerate() {
        // On a split rig each host drills its own parts: the cameras are the fusion host's,
        // an SLM is the host's that shows it.
        let elsewhere = match (f.camera, f.slm) {
            (Some(_), _) => sources.is_empty(),
            (None, Some(k)) => matches!(outputs.get(k), Some(ViewerSink::Remote)),
            _ => false,
        };
        if elsewhere {
            continue;
        }
        let key = |k: &str| format!("faults[{i}].{k}");
        // Validation guarantees the keys each kind needs; the `?`s only guard that.
        let seconds = || {
            f.duration_s
                .map(Duration::from_secs_f64)
                .ok_or_else(|| at(rig, &key("duration_s"), "needed"))
        };
        let (target, fired) = match (f.camera, f.slm) {
            (Some(k), _) => {
                let schedule = cameras.get_mut(k).ok_or_else(|| {
                    at(
                        rig,
                        &key("camera"),
                        format!("{k}: the rig has {} cameras", sources.len()),
                    )
                })?;
                let trigger = match (f.at_capture, f.after_s) {
                    (Some(n), _) => Trigger::AtCapture(n),
                    (None, Some(t)) => Trigger::After(Duration::from_secs_f64(t)),
                    (None, None) => return Err(at(rig, &key("at_capture"), "needed")),
                };
                let fault = match f.fault {
                    FaultKind::Stop => Fault::Stop,
                    FaultKind::Stall => Fault::Stall(seconds()?),
                    FaultKind::Disappear => Fault::Disappear(seconds()?),
                    FaultKind::Panic => Fault::Panic,
                    FaultKind::TimestampJump => Fault::TimestampJump(
                        f.jump_us
                            .ok_or_else(|| at(rig, &key("jump_us"), "needed"))?,
                    ),
                    FaultKind::Garbage => Fault::Garbage(
                        match f
                            .garbage
                            .ok_or_else(|| at(rig, &key("garbage"), "needed"))?
                        {
                            GarbageKind::WrongSize => Garbage::WrongSize,
                            GarbageKind::RandomDepth => Garbage::RandomDepth,
                            GarbageKind::EmptyColor => Garbage::EmptyColor,
                            GarbageKind::ZeroTimestamp => Garbage::ZeroTimestamp,
                            GarbageKind::BackwardTimestamp => Garbage::BackwardTimestamp,
                        },
                    ),
                    FaultKind::Block | FaultKind::Error => {
                        return Err(at(rig, &key("fault"), "an SLM fault"));
                    }
                };
                schedule.push((trigger, fault));
                (format!("camera {k}"), describe_trigger(f))
            }
            (None, Some(k)) => {
                let n = outputs.len();
                let schedule = slms
                    .get_mut(k)
                    .ok_or_else(|| at(rig, &key("slm"), format!("{k}: the rig has {n} SLMs")))?;
                let fault = match f.fault {
                    FaultKind::Block => OutputFault::Block(seconds()?),
                    FaultKind::Error => OutputFault::Error,
                    FaultKind::Panic => OutputFault::Panic,
                    _ => return Err(at(rig, &key("fault"), "a camera fault")),
                };
                schedule.push((f.at_frame.unwrap_or(0), fault));
                (
                    format!("SLM {k} ({})", viewer_name(rig, k)),
                    describe_trigger(f),
                )
            }
            (None, None) => return Err(at(rig, &format!("faults[{i}]"), "names no device")),
        };
        lines.push(format!(
            "faults[{i}]: {target}: {} {fired}",
            describe_fault(f)
        ));
    }
    *sources = std::mem::take(sources)
        .into_iter()
        .zip(cameras)
        .map(|(s, schedule)| -> Box<dyn RgbdSource> {
            if schedule.is_empty() {
                s
            } else {
                Box::new(FaultySource::new(s, schedule))
            }
        })
        .collect();
    // A drilled SLM is fed host frames ([`crate::slm_sinks`]), so every schedule finds its
    // output here.
    *outputs = std::mem::take(outputs)
        .into_iter()
        .zip(slms)
        .map(|(o, schedule)| {
            if schedule.is_empty() {
                o
            } else {
                o.map_host(|o| Box::new(FaultyOutput::new(o, schedule)))
            }
        })
        .collect();
    Ok(lines)
}

/// What a fault entry does, for the log: `stall for 1.5 s`.
fn describe_fault(f: &FaultSpec) -> String {
    let d = f.duration_s.unwrap_or_default();
    match f.fault {
        FaultKind::Stall | FaultKind::Disappear | FaultKind::Block => {
            format!("{} for {d} s", f.fault.name())
        }
        FaultKind::Garbage => format!("garbage ({:?})", f.garbage),
        FaultKind::TimestampJump => format!("timestamp jump of {} us", f.jump_us.unwrap_or(0)),
        k => k.name().to_string(),
    }
}

/// When a fault entry fires, for the log: `after 100 captures`.
fn describe_trigger(f: &FaultSpec) -> String {
    match (f.at_capture, f.after_s, f.at_frame) {
        (Some(n), _, _) => format!("after {n} captures"),
        (_, Some(t), _) => format!("{t} s after the camera started"),
        (_, _, Some(n)) => format!("at frame {n}"),
        _ => String::new(),
    }
}
