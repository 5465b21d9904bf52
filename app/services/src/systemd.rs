//! Running under systemd: sd_notify (through the `sd-notify` crate, no libsystemd), the
//! watchdog's timing, journald logging, and the
//! signals that stop (SIGTERM, SIGINT) or reload (SIGHUP) `holorig run`.

use holorig_config::rig::Journald;
use std::io;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Tell systemd about the service's state (sd_notify over `$NOTIFY_SOCKET`; nothing when
/// unset). A failure is logged, never fatal: the service runs on without its manager's news.
pub fn notify(states: &[sd_notify::NotifyState<'_>]) {
    if let Err(e) = sd_notify::notify(states) {
        tracing::warn!("sd_notify: {e}");
    }
}

/// The watchdog interval systemd asks for (`$WATCHDOG_USEC`, for this process when
/// `$WATCHDOG_PID` names it); `None` without a watchdog.
pub fn watchdog_interval() -> Option<Duration> {
    sd_notify::watchdog_enabled().filter(|d| !d.is_zero())
}

/// When to pet the watchdog: every half interval, and only when the fusion made progress since
/// the last pet, so that a stalled pipeline lets systemd restart the service.
#[derive(Debug)]
pub struct Watchdog {
    period: Duration,
    last_pet: Instant,
    last_progress: u64,
}

impl Watchdog {
    /// A watchdog with systemd's `interval`, started at `now` with the progress counter at
    /// `progress` (e.g. capture sets fused).
    pub fn new(interval: Duration, now: Instant, progress: u64) -> Self {
        Self {
            period: interval / 2,
            last_pet: now,
            last_progress: progress,
        }
    }

    /// Whether to send WATCHDOG=1 now, with the progress counter at `progress`. Half an
    /// interval without progress skips the pet; the next progress pets again.
    pub fn due(&mut self, now: Instant, progress: u64) -> bool {
        if now.duration_since(self.last_pet) < self.period || progress == self.last_progress {
            return false;
        }
        self.last_pet = now;
        self.last_progress = progress;
        true
    }
}

/// The signals `holorig run` acts on, as flags the run loop polls.
pub struct Signals {
    /// SIGTERM or SIGINT arrived: stop cleanly.
    pub stop: Arc<AtomicBool>,
    /// SIGHUP arrived: re-read the configuration (the loop clears it).
    pub reload: Arc<AtomicBool>,
}

impl Signals {
    /// Install the handlers (they only set flags: nothing else is async-signal-safe).
    pub fn install() -> io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let reload = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
            signal_hook::flag::register(sig, Arc::clone(&stop))?;
        }
        signal_hook::flag::register(signal_hook::consts::SIGHUP, Arc::clone(&reload))?;
        Ok(Self { stop, reload })
    }

    /// True once a stop was asked for.
    pub fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    /// True (once) when a reload was asked for since the last call.
    pub fn take_reload(&self) -> bool {
        self.reload.swap(false, Ordering::AcqRel)
    }
}

/// A log level's name (error, warn, info, debug, trace, any case).
pub fn parse_level(name: &str) -> Option<tracing::Level> {
    match name.trim().to_ascii_lowercase().as_str() {
        "error" => Some(tracing::Level::ERROR),
        "warn" => Some(tracing::Level::WARN),
        "info" => Some(tracing::Level::INFO),
        "debug" => Some(tracing::Level::DEBUG),
        "trace" => Some(tracing::Level::TRACE),
        _ => None,
    }
}

/// The level `HOLORIG_LOG` sets, when it is set and not empty (an unknown name: warn).
pub fn env_level() -> Option<tracing::Level> {
    let v = std::env::var("HOLORIG_LOG").ok()?;
    (!v.trim().is_empty()).then(|| parse_level(&v).unwrap_or(tracing::Level::WARN))
}

type LevelHandle = tracing_subscriber::reload::Handle<
    tracing_subscriber::filter::LevelFilter,
    tracing_subscriber::Registry,
>;

/// The installed logger's level, changeable while running (`holorig run`'s SIGHUP).
pub struct LogControl {
    handle: LevelHandle,
    /// `HOLORIG_LOG`'s level, which wins over the rig file's.
    env: Option<tracing::Level>,
    /// Whether the logs go to journald.
    pub journald: bool,
}

impl LogControl {
    /// Set the rig file's level: in force unless `HOLORIG_LOG` is set. Returns what happened,
    /// for the log.
    pub fn set_file_level(&self, level: tracing::Level) -> Result<String, String> {
        let name = level.as_str().to_ascii_lowercase();
        if let Some(env) = self.env {
            return Ok(format!(
                "log level {name} in the file, HOLORIG_LOG={} stays in force",
                env.as_str().to_ascii_lowercase()
            ));
        }
        self.handle
            .reload(tracing_subscriber::filter::LevelFilter::from_level(level))
            .map_err(|e| format!("log level {name}: {e}"))?;
        Ok(format!("log level {name}"))
    }
}

/// Log at `HOLORIG_LOG`'s level (warn without it), journald as [`Journald::Auto`].
pub fn init_logging() {
    // Auto never fails, and a second logger cannot be installed: nothing to report.
    let _ = init_logging_with(tracing::Level::WARN, Journald::Auto);
}

/// Log at `level` (`HOLORIG_LOG` wins over it): to journald with structured fields (every event
/// field a journal field, plus PRIORITY, CODE_FILE, CODE_LINE, SYSLOG_IDENTIFIER=holorig) as
/// `journal` says, to stderr otherwise. The level can be changed later through the returned
/// control.
pub fn init_logging_with(level: tracing::Level, journal: Journald) -> Result<LogControl, String> {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let env = env_level();
    let filter = tracing_subscriber::filter::LevelFilter::from_level(env.unwrap_or(level));
    let (filter, handle) = tracing_subscriber::reload::Layer::new(filter);
    let journald = match journal {
        Journald::Off => None,
        Journald::Auto => {
            std::env::var_os("JOURNAL_STREAM").and_then(|_| tracing_journald::layer().ok())
        }
        Journald::On => Some(
            tracing_journald::layer()
                .map_err(|e| format!("journald = \"on\", but the journal does not answer: {e}"))?,
        ),
    }
    .map(|l| l.with_syslog_identifier("holorig".into()));
    let to_journal = journald.is_some();
    let stderr = journald.is_none().then(|| {
        tracing_subscriber::fmt::layer()
            .with_writer(std::io::stderr)
            .with_target(false)
    });
    tracing_subscriber::registry()
        .with(filter)
        .with(journald)
        .with(stderr)
        .try_init()
        .map_err(|e| format!("installing the logger: {e}"))?;
    Ok(LogControl {
        handle,
        env,
        journald: to_journal,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn watchdog_pets_only_on_progress_and_at_half_interval() {
        let t0 = Instant::now();
        let s = Duration::from_secs(1);
        let mut w = Watchdog::new(4 * s, t0, 0);
        assert!(!w.due(t0 + s, 5), "before half the interval");
        assert!(w.due(t0 + 2 * s, 5), "half the interval, progress");
        assert!(!w.due(t0 + 4 * s, 5), "stalled: no pet");
        assert!(!w.due(t0 + 9 * s, 5), "still stalled");
        assert!(w.due(t0 + 10 * s, 6), "progress again");
        assert!(!w.due(t0 + 11 * s, 7), "too soon after the last pet");
    }
}
