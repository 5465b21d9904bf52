//! What a re-read of the rig file (SIGHUP) changes: viewer positions, the log level and the
//! status line apply live; every other section names itself as needing a restart.

use holorig_config::Rig;
use holorig_config::rig::LogLevel;

/// The tracing level of a rig file's level.
pub fn level(l: LogLevel) -> tracing::Level {
    match l {
        LogLevel::Error => tracing::Level::ERROR,
        LogLevel::Warn => tracing::Level::WARN,
        LogLevel::Info => tracing::Level::INFO,
        LogLevel::Debug => tracing::Level::DEBUG,
        LogLevel::Trace => tracing::Level::TRACE,
    }
}

/// What a SIGHUP changed: applied live, or needing a restart.
#[derive(Debug, Default, PartialEq)]
pub struct Reload {
    /// Changes applied to the running pipeline, one line each.
    pub applied: Vec<String>,
    /// Sections that changed but only take effect after a restart.
    pub restart: Vec<&'static str>,
}

/// The restart entry of a live viewer's changed start position.
const LIVE_START: &str = "viewers.position_m of live viewers (their start)";

/// Compare the running rig with `new`: viewer start positions (when the viewers are the same
/// otherwise), `logging.level` and `metrics.status_line` apply live; every other change names
/// its section as needing a restart. `applied` lists the live changes (log level ones as
/// `log level LEVEL`).
pub fn diff_rig(old: &Rig, new: &Rig) -> Reload {
    let mut r = Reload::default();
    let same_viewers = old.viewers.len() == new.viewers.len()
        && old
            .viewers
            .iter()
            .zip(&new.viewers)
            .all(|(a, b)| a.name == b.name && a.live == b.live);
    if same_viewers {
        for (k, (a, b)) in old.viewers.iter().zip(&new.viewers).enumerate() {
            if a.position_m != b.position_m
                && let Some(p) = b.position_m
            {
                // A live viewer's feed moves it; its position_m is where it starts.
                if b.live.is_some() {
                    if !r.restart.contains(&LIVE_START) {
                        r.restart.push(LIVE_START);
                    }
                } else {
                    r.applied.push(format!("viewer {k} moved to {p:?} m"));
                }
            }
        }
    } else {
        r.restart.push("viewers");
    }
    if old.logging.level != new.logging.level {
        r.applied.push(format!(
            "log level {}",
            level(new.logging.level).as_str().to_ascii_lowercase()
        ));
    }
    if old.metrics.status_line != new.metrics.status_line {
        r.applied.push(format!(
            "status line {}",
            if new.metrics.status_line { "on" } else { "off" }
        ));
    }
    let sections: [(&'static str, bool); 12] = [
        ("source", old.source != new.source),
        ("cameras", old.cameras != new.cameras),
        ("extrinsics", old.extrinsics != new.extrinsics),
        ("fusion", old.fusion != new.fusion),
        ("hologram", old.hologram != new.hologram),
        ("cgh", old.cgh != new.cgh),
        ("slms", old.slms != new.slms),
        ("pipeline", old.pipeline != new.pipeline),
        (
            "logging.journald",
            old.logging.journald != new.logging.journald,
        ),
        (
            "metrics",
            (old.metrics.enabled, old.metrics.listen) != (new.metrics.enabled, new.metrics.listen),
        ),
        ("control", old.control != new.control),
        ("faults", old.faults != new.faults),
    ];
    r.restart.extend(
        sections
            .iter()
            .filter(|(_, changed)| *changed)
            .map(|(s, _)| *s),
    );
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn rig(text: &str) -> Rig {
        Rig::parse(text, Path::new("test.toml")).expect("a valid rig file")
    }

    #[test]
    fn reload_applies_viewer_moves_level_and_status_and_names_the_rest() {
        let base = crate::DEFAULT_RIG;
        let old = rig(base);
        let new = rig(&base
            .replace(
                "position_m = [1.0, 0.0, 1.0]",
                "position_m = [0.0, 1.0, 1.2]",
            )
            .replace("voxel_m = 0.005", "voxel_m = 0.004")
            .replace("level = \"warn\"", "level = \"debug\"")
            .replace("status_line = true", "status_line = false")
            .replace("queue_depth = 2", "queue_depth = 3"));
        let r = diff_rig(&old, &new);
        assert_eq!(
            r.applied,
            vec![
                "viewer 1 moved to [0.0, 1.0, 1.2] m",
                "log level debug",
                "status line off"
            ]
        );
        assert_eq!(r.restart, vec!["fusion", "pipeline"]);
        // A viewer fewer (and its SLM): the viewers need a restart, nothing moves.
        // (Whole-line headers: the comments name the sections too.)
        let cut = base.rfind("\n[[viewers]]\n").unwrap() + 1;
        let slm = base.rfind("\n[[slms]]\n").unwrap() + 1;
        let fewer = format!(
            "{}{}",
            &base[..cut],
            &base[base.find("# One SLM").unwrap()..slm]
        );
        let r = diff_rig(&old, &rig(&fewer));
        assert!(r.applied.is_empty(), "{r:?}");
        assert_eq!(r.restart, vec!["viewers", "slms"]);
        assert_eq!(diff_rig(&old, &rig(base)), Reload::default());
        // A live viewer's new start position waits for a restart (its feed moves it).
        let live = base.replace(
            "position_m = [1.0, 0.0, 1.0]",
            "position_m = [1.0, 0.0, 1.0]\nlive = \"udp://127.0.0.1:9300\"",
        );
        let moved = live.replace(
            "position_m = [1.0, 0.0, 1.0]",
            "position_m = [0.0, 1.0, 1.2]",
        );
        let r = diff_rig(&rig(&live), &rig(&moved));
        assert!(r.applied.is_empty(), "{r:?}");
        assert_eq!(r.restart, vec![LIVE_START]);
    }
}
