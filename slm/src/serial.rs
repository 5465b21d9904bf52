//! SLM control over a serial line: wavelength, LUT, gamma, status.
//!
//! [`SlmControl`] is what the rest of holorig uses; [`LineControl`] implements it with a
//! line-based ASCII protocol over a [`serialport::SerialPort`]:
//!
//! | command (host to SLM) | reply |
//! | --- | --- |
//! | `WL <nm>` | `OK WL` |
//! | `LUT <512 hex digits: levels 0..255>` | `OK LUT` |
//! | `GAMMA <g, 3 decimals>` | `OK GAMMA` |
//! | `STATUS?` | `OK STATUS? key=value key=value ...` |
//!
//! Lines end in `\n` (a `\r` before it is ignored); a refused command is answered
//! `ERR <keyword> <message>`. A reply names its command's keyword, so a late reply to an earlier
//! command (one that was retried after a timeout) is recognised and skipped instead of being taken
//! for the answer to the next one. A command with no reply within the timeout, or a reply that is
//! not `OK`/`ERR`, is sent again, up to the configured number of tries; a device `ERR` is final.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

/// Why a serial SLM command failed.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    /// The port does not exist.
    #[error("SLM serial port {path}: no such port")]
    Missing {
        /// The port path.
        path: String,
    },
    /// Another process holds the port.
    #[error("SLM serial port {path}: busy (opened or locked by another process): {message}")]
    Busy {
        /// The port path.
        path: String,
        /// What the system said.
        message: String,
    },
    /// Opening or using the port failed otherwise.
    #[error("SLM serial port {path}: {message}")]
    Port {
        /// The port path.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// No valid reply within the timeout, on every try.
    #[error(
        "SLM serial port {path}: no valid reply to '{command}' after {tries} tries of {timeout_ms} ms (last: {last})"
    )]
    Timeout {
        /// The port path.
        path: String,
        /// The command's keyword.
        command: String,
        /// How many times it was sent.
        tries: u32,
        /// Timeout per try, milliseconds.
        timeout_ms: u64,
        /// What the last try got: nothing, or the garbled line.
        last: String,
    },
    /// The SLM refused the command.
    #[error("SLM serial port {path}: '{command}' refused: {message}")]
    Device {
        /// The port path.
        path: String,
        /// The command's keyword.
        command: String,
        /// The device's message.
        message: String,
    },
    /// A parameter the protocol cannot carry.
    #[error("SLM serial: {0}")]
    Argument(String),
}

/// What the SLM reports on `STATUS?`: its `key=value` pairs in order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SlmStatus {
    /// The pairs as reported.
    pub fields: Vec<(String, String)>,
}

impl SlmStatus {
    /// The value of `key`, if reported.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.fields
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// Control of an SLM's driver electronics.
pub trait SlmControl: Send {
    /// Select the wavelength the SLM's phase calibration is for, nanometres.
    fn set_wavelength_nm(&mut self, nm: u32) -> Result<(), SerialError>;
    /// Load the grey-level LUT (phase level to drive level, 256 entries).
    fn load_lut(&mut self, lut: &[u8; 256]) -> Result<(), SerialError>;
    /// Set the drive gamma (positive, finite).
    fn set_gamma(&mut self, gamma: f64) -> Result<(), SerialError>;
    /// Query the status.
    fn status(&mut self) -> Result<SlmStatus, SerialError>;
}

/// How [`LineControl`] talks.
#[derive(Clone, Debug, PartialEq)]
pub struct LineSettings {
    /// Baud rate (ignored by pseudo-terminals).
    pub baud: u32,
    /// Time to wait for each reply.
    pub timeout: Duration,
    /// Sends per command before giving up (at least 1).
    pub tries: u32,
}

impl Default for LineSettings {
    fn default() -> Self {
        Self {
            baud: 115_200,
            timeout: Duration::from_millis(500),
            tries: 3,
        }
    }
}

/// The line protocol of the module docs over a serial port.
pub struct LineControl {
    path: String,
    port: Box<dyn serialport::SerialPort>,
    settings: LineSettings,
    /// The command being sent, reused.
    out: String,
    /// The reply being read, reused.
    line: Vec<u8>,
    sends: u64,
}

/// How one try ended.
enum Try {
    Ok(String),
    Refused(String),
    Invalid(String),
}

impl LineControl {
    /// Open `path` (exclusively: a port another process has open or locked is [`SerialError::Busy`]).
    pub fn open(path: &str, settings: LineSettings) -> Result<Self, SerialError> {
        let port = serialport::new(path, settings.baud)
            .timeout(settings.timeout)
            .open()
            .map_err(|e| match e.kind() {
                serialport::ErrorKind::Io(std::io::ErrorKind::NotFound) => SerialError::Missing {
                    path: path.to_string(),
                },
                // serialport reports a TIOCEXCL or flock refusal as NoDevice.
                serialport::ErrorKind::NoDevice => SerialError::Busy {
                    path: path.to_string(),
                    message: e.description,
                },
                _ => SerialError::Port {
                    path: path.to_string(),
                    message: e.description,
                },
            })?;
        Self::new(path, port, settings)
    }

    /// Talk over an already open port (`path` names it in errors).
    pub fn new(
        path: &str,
        port: Box<dyn serialport::SerialPort>,
        settings: LineSettings,
    ) -> Result<Self, SerialError> {
        if settings.tries == 0 || settings.timeout.is_zero() {
            return Err(SerialError::Argument(format!(
                "{} tries of {:?} each: need at least one try and a timeout",
                settings.tries, settings.timeout
            )));
        }
        Ok(Self {
            path: path.to_string(),
            port,
            settings,
            out: String::with_capacity(600),
            line: Vec::with_capacity(600),
            sends: 0,
        })
    }

    /// Commands sent so far, retries included.
    pub fn sends(&self) -> u64 {
        self.sends
    }

    fn port_error(&self, what: &str, e: impl std::fmt::Display) -> SerialError {
        SerialError::Port {
            path: self.path.clone(),
            message: format!("{what}: {e}"),
        }
    }

    /// Send `self.out` (without newline) and wait for its reply; the `OK` payload on success.
    fn command(&mut self) -> Result<String, SerialError> {
        let keyword_len = self.out.find(' ').unwrap_or(self.out.len());
        self.out.push('\n');
        let mut last = String::from("no reply");
        for _ in 0..self.settings.tries {
            // Whatever is waiting is stale (a late reply to an earlier try).
            self.port
                .clear(serialport::ClearBuffer::Input)
                .map_err(|e| self.port_error("clearing input", e))?;
            let sent = self
                .port
                .write_all(self.out.as_bytes())
                .and_then(|()| self.port.flush());
            sent.map_err(|e| self.port_error("writing", e))?;
            self.sends += 1;
            match self.reply(keyword_len)? {
                Try::Ok(payload) => return Ok(payload),
                Try::Refused(message) => {
                    return Err(SerialError::Device {
                        path: self.path.clone(),
                        command: self.out[..keyword_len].to_string(),
                        message,
                    });
                }
                Try::Invalid(what) => last = what,
            }
        }
        Err(SerialError::Timeout {
            path: self.path.clone(),
            command: self.out[..keyword_len].to_string(),
            tries: self.settings.tries,
            timeout_ms: self.settings.timeout.as_millis() as u64,
            last,
        })
    }

    /// Read lines until one answers the command of `self.out[..keyword_len]`, or the timeout.
    fn reply(&mut self, keyword_len: usize) -> Result<Try, SerialError> {
        let deadline = Instant::now() + self.settings.timeout;
        self.line.clear();
        let mut byte = [0u8; 1];
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(Try::Invalid("no reply".into()));
            }
            self.port
                .set_timeout(left)
                .map_err(|e| self.port_error("setting the timeout", e))?;
            match self.port.read(&mut byte) {
                Ok(0) => return Err(self.port_error("reading", "the port was closed")),
                Ok(_) if byte[0] != b'\n' => {
                    // A line longer than any reply is garbage: keep only its start for the error.
                    if self.line.len() < 1024 {
                        self.line.push(byte[0]);
                    }
                    continue;
                }
                Ok(_) => {}
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    return Ok(Try::Invalid(if self.line.is_empty() {
                        "no reply".into()
                    } else {
                        format!("unterminated '{}'", String::from_utf8_lossy(&self.line))
                    }));
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.port_error("reading", e)),
            }
            let keyword = &self.out[..keyword_len];
            let text = String::from_utf8_lossy(&self.line);
            let text = text.trim_end_matches('\r');
            let (status, rest) = text.split_once(' ').unwrap_or((text, ""));
            let (word, payload) = rest.split_once(' ').unwrap_or((rest, ""));
            let outcome = match status {
                "OK" | "ERR" if word != keyword => None,
                "OK" => Some(Try::Ok(payload.to_string())),
                "ERR" => Some(Try::Refused(payload.to_string())),
                _ => Some(Try::Invalid(format!("garbled '{text}'"))),
            };
            match outcome {
                Some(t) => return Ok(t),
                // Answers another command: stale, read on.
                None => self.line.clear(),
            }
        }
    }
}

impl SlmControl for LineControl {
    fn set_wavelength_nm(&mut self, nm: u32) -> Result<(), SerialError> {
        use std::fmt::Write as _;
        self.out.clear();
        let _ = write!(self.out, "WL {nm}");
        self.command().map(drop)
    }

    fn load_lut(&mut self, lut: &[u8; 256]) -> Result<(), SerialError> {
        use std::fmt::Write as _;
        self.out.clear();
        self.out.push_str("LUT ");
        for level in lut {
            let _ = write!(self.out, "{level:02X}");
        }
        self.command().map(drop)
    }

    fn set_gamma(&mut self, gamma: f64) -> Result<(), SerialError> {
        use std::fmt::Write as _;
        if !(gamma.is_finite() && gamma > 0.0) {
            return Err(SerialError::Argument(format!(
                "gamma {gamma} (must be positive and finite)"
            )));
        }
        self.out.clear();
        let _ = write!(self.out, "GAMMA {gamma:.3}");
        self.command().map(drop)
    }

    fn status(&mut self) -> Result<SlmStatus, SerialError> {
        self.out.clear();
        self.out.push_str("STATUS?");
        let payload = self.command()?;
        let mut fields = Vec::new();
        for pair in payload.split_whitespace() {
            let Some((k, v)) = pair.split_once('=') else {
                return Err(SerialError::Device {
                    path: self.path.clone(),
                    command: "STATUS?".into(),
                    message: format!("status field '{pair}' is not key=value"),
                });
            };
            fields.push((k.to_string(), v.to_string()));
        }
        Ok(SlmStatus { fields })
    }
}

/// A [`crate::window::LaserSwitch`] that tells the SLM's controller each sub-frame's wavelength
/// (`WL <nm>`), so it switches its phase calibration (and, on drivers that have one, the laser
/// output) in step with a colour-sequential window.
pub struct ControlSwitch<C: SlmControl> {
    /// The controller.
    pub control: C,
    /// Name of the output in errors.
    pub output: String,
}

impl<C: SlmControl> crate::window::LaserSwitch for ControlSwitch<C> {
    fn select(
        &mut self,
        _index: usize,
        wavelength_m: f64,
    ) -> Result<(), holorig_core::slm::SlmError> {
        let nm = (wavelength_m * 1e9).round();
        if !(nm.is_finite() && nm >= 1.0 && nm <= u32::MAX as f64) {
            return Err(holorig_core::slm::SlmError::Io {
                output: self.output.clone(),
                message: format!("wavelength {wavelength_m} m cannot be sent in nanometres"),
            });
        }
        self.control
            .set_wavelength_nm(nm as u32)
            .map_err(|e| holorig_core::slm::SlmError::Io {
                output: self.output.clone(),
                message: e.to_string(),
            })
    }
}
