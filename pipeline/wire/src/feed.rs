//! A live viewer-position feed's messages, as a head tracker sends them.
//!
//! One message is one UDP datagram, or one line (ending in `\n`; `\r\n` too) on a Unix
//! stream, of at most [`MAX_MESSAGE_BYTES`] bytes, UTF-8.
//!
//! # Plain messages (loopback UDP, Unix sockets)
//!
//! * three numbers, the position in world metres, separated by white space or commas:
//!   `0.8 -0.1 1.2`, or
//! * a JSON object `{"position_m": [x, y, z], "seq": N}` with the position in world metres and
//!   an optional sequence number `seq` (an integer, 0 to 2^64-1), which must grow from message to
//!   message: a message whose `seq` is not above the last one taken is late or out of order and
//!   dropped, unless the last one taken is [`RESTART_AFTER`] old or older (a tracker that
//!   restarted and counts from 0 again). No other fields are allowed.
//!
//! # Authenticated messages (a feed with a key: required beyond loopback)
//!
//! `BODY MAC`: the body is `SEQ X Y Z` (the sequence number, then the position in world metres)
//! or the JSON form with its `seq`; then one space and the body's HMAC-SHA256 under the feed's
//! key, 64 hex digits. What a tracker sends, from a shell:
//!
//! ```text
//! body="42 0.8 -0.1 1.2"
//! mac=$(printf %s "$body" | openssl dgst -sha256 -mac HMAC -macopt hexkey:$KEY -r | cut -d' ' -f1)
//! printf '%s %s' "$body" "$mac" > /dev/udp/RIG/9300
//! ```
//!
//! The sequence number must grow for as long as holorig runs, a restarted tracker included
//! (microseconds of its clock since the Unix epoch do): one not above the last taken is a
//! replay or late and dropped. A message without a MAC, with a wrong one, or without a sequence
//! number is dropped.
//!
//! Either way, a position must pass [`check_viewer_position`] (finite, within 100 m).

use glam::DVec3;
use hmac::{Hmac, Mac};
use holorig_core::viewer::{PositionError, check_viewer_position};
use sha2::Sha256;
use std::time::{Duration, Instant};

/// Longest message, bytes (a position is a few dozen).
pub const MAX_MESSAGE_BYTES: usize = 1024;
/// A sequence number that went back is taken as a restarted tracker when the last message
/// taken is this old (plain feeds only).
pub const RESTART_AFTER: Duration = Duration::from_secs(1);
/// Hex digits of a message's MAC.
pub const MAC_HEX_DIGITS: usize = 64;

/// One position update as sent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Update {
    /// The viewer's position, world metres (checked by [`check_viewer_position`]).
    pub position_m: DVec3,
    /// The sender's sequence number, if it sent one.
    pub seq: Option<u64>,
}

/// Why a message was dropped.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Rejected {
    /// Nothing but white space.
    #[error("empty message")]
    Empty,
    /// Longer than [`MAX_MESSAGE_BYTES`].
    #[error("longer than {MAX_MESSAGE_BYTES} bytes")]
    TooLong,
    /// Not UTF-8.
    #[error("not UTF-8 text (byte {0})")]
    NotUtf8(usize),
    /// A JSON message that is not `{"position_m": [x, y, z], "seq": N}`.
    #[error("not JSON {{\"position_m\": [x, y, z], \"seq\": N}}: {0}")]
    Json(String),
    /// A text message with the wrong number of fields.
    #[error("{got} fields: expected {want}")]
    FieldCount {
        /// Fields sent.
        got: usize,
        /// What the form wants, e.g. `three numbers "x y z", world metres`.
        want: &'static str,
    },
    /// A text field that is not a number.
    #[error("field {index} {text:?} is not a number")]
    NotANumber {
        /// The field, from 0.
        index: usize,
        /// The field as sent (its first 32 characters).
        text: String,
    },
    /// A position that is not a viewer's.
    #[error("position: {0}")]
    Position(PositionError),
    /// A sequence number not above the last one taken.
    #[error("seq {seq} is not above the last taken, {last}: a replay, late or out of order")]
    Stale {
        /// The message's.
        seq: u64,
        /// The last taken.
        last: u64,
    },
    /// An authenticated feed's message without a sequence number.
    #[error("no sequence number: an authenticated feed's message is \"SEQ X Y Z MAC\"")]
    NoSeq,
    /// An authenticated feed's message whose MAC is missing or wrong.
    #[error("not authenticated: {0}")]
    Unauthenticated(&'static str),
}

/// The JSON form.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonMessage {
    position_m: [f64; 3],
    #[serde(default)]
    seq: Option<u64>,
}

fn text(msg: &[u8]) -> Result<&str, Rejected> {
    if msg.len() > MAX_MESSAGE_BYTES {
        return Err(Rejected::TooLong);
    }
    let text = std::str::from_utf8(msg).map_err(|e| Rejected::NotUtf8(e.valid_up_to()))?;
    let text = text.trim();
    if text.is_empty() {
        return Err(Rejected::Empty);
    }
    Ok(text)
}

/// `n` numeric fields of a text body, split at white space or commas.
fn numbers<const N: usize>(text: &str, want: &'static str) -> Result<[f64; N], Rejected> {
    let fields = || {
        text.split(|c: char| c.is_whitespace() || c == ',')
            .filter(|f| !f.is_empty())
    };
    let got = fields().count();
    if got != N {
        return Err(Rejected::FieldCount { got, want });
    }
    let mut out = [0.0; N];
    for (index, (f, x)) in fields().zip(&mut out).enumerate() {
        *x = f.parse().map_err(|_| Rejected::NotANumber {
            index,
            text: f.chars().take(32).collect(),
        })?;
    }
    Ok(out)
}

fn update(xyz: [f64; 3], seq: Option<u64>) -> Result<Update, Rejected> {
    check_viewer_position(xyz).map_err(Rejected::Position)?;
    Ok(Update {
        position_m: DVec3::from_array(xyz),
        seq,
    })
}

fn json(text: &str) -> Result<Update, Rejected> {
    let m: JsonMessage = serde_json::from_str(text).map_err(|e| Rejected::Json(e.to_string()))?;
    update(m.position_m, m.seq)
}

/// Parse one plain message (a datagram or a line without its newline); see the module docs.
/// Allocates nothing unless the message is bad.
pub fn parse(msg: &[u8]) -> Result<Update, Rejected> {
    let text = text(msg)?;
    if text.starts_with('{') {
        return json(text);
    }
    let xyz = numbers::<3>(text, "three numbers \"x y z\", world metres")?;
    update(xyz, None)
}

/// A feed's key: authenticated messages are checked with it.
#[derive(Clone)]
pub struct FeedKey(Hmac<Sha256>);

impl std::fmt::Debug for FeedKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never the key itself.
        f.write_str("FeedKey(..)")
    }
}

impl FeedKey {
    /// A key from its bytes (any length; the rig file asks for 16 or more).
    pub fn new(key: &[u8]) -> Self {
        // HMAC takes keys of any length: the error cannot happen.
        Self(Hmac::<Sha256>::new_from_slice(key).unwrap_or_else(|_| unreachable!()))
    }

    /// The message a tracker sends for `body` (`SEQ X Y Z`, or the JSON form): the body, a
    /// space, its MAC in hex.
    pub fn sign(&self, body: &str) -> String {
        let mut mac = self.0.clone();
        mac.update(body.as_bytes());
        let tag = mac.finalize().into_bytes();
        let mut out = String::with_capacity(body.len() + 1 + MAC_HEX_DIGITS);
        out.push_str(body);
        out.push(' ');
        for b in tag {
            out.push(char::from(HEX[usize::from(b >> 4)]));
            out.push(char::from(HEX[usize::from(b & 15)]));
        }
        out
    }

    /// Parse one authenticated message: the MAC checked (in constant time), then the body,
    /// which must carry a sequence number. Allocates nothing unless the message is bad.
    pub fn parse(&self, msg: &[u8]) -> Result<Update, Rejected> {
        let text = text(msg)?;
        let Some((body, tag)) = text.rsplit_once(' ') else {
            return Err(Rejected::Unauthenticated(
                "no MAC: the message must end in a space and 64 hex digits",
            ));
        };
        let mut bytes = [0u8; MAC_HEX_DIGITS / 2];
        if tag.len() != MAC_HEX_DIGITS || !hex_into(tag, &mut bytes) {
            return Err(Rejected::Unauthenticated(
                "no MAC: the message must end in a space and 64 hex digits",
            ));
        }
        let mut mac = self.0.clone();
        mac.update(body.as_bytes());
        if mac.verify_slice(&bytes).is_err() {
            return Err(Rejected::Unauthenticated(
                "wrong MAC: another key, or the message was changed",
            ));
        }
        let body = body.trim_end();
        let u = if body.starts_with('{') {
            json(body)?
        } else {
            let [seq, x, y, z] = numbers::<4>(body, "\"SEQ X Y Z\" before the MAC")?;
            // The sequence number as sent: an integer, not a float's approximation.
            let first = body
                .split(|c: char| c.is_whitespace() || c == ',')
                .find(|f| !f.is_empty())
                .unwrap_or("");
            let seq = first.parse::<u64>().map_err(|_| Rejected::NotANumber {
                index: 0,
                text: format!("{seq} (not a whole number)"),
            })?;
            update([x, y, z], Some(seq))?
        };
        if u.seq.is_none() {
            return Err(Rejected::NoSeq);
        }
        Ok(u)
    }
}

const HEX: &[u8; 16] = b"0123456789abcdef";

/// `text`'s hex digits into `out` (exactly filled); false when not hex.
fn hex_into(text: &str, out: &mut [u8]) -> bool {
    let digit = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
    let b = text.as_bytes();
    if b.len() != 2 * out.len() {
        return false;
    }
    for (o, pair) in out.iter_mut().zip(b.chunks_exact(2)) {
        match (digit(pair[0]), digit(pair[1])) {
            (Some(h), Some(l)) => *o = h << 4 | l,
            _ => return false,
        }
    }
    true
}

/// The sequence rule of one feed.
#[derive(Debug, Default)]
pub struct Order {
    /// The last sequence number taken and when.
    last: Option<(u64, Instant)>,
    /// Authenticated: the number must grow for the whole run (no restart allowance, which a
    /// replay would use).
    strict: bool,
}

impl Order {
    /// The rule of a plain feed (growing, or a restart after [`RESTART_AFTER`]).
    pub fn plain() -> Self {
        Self::default()
    }

    /// The rule of an authenticated feed: growing, always.
    pub fn strict() -> Self {
        Self {
            last: None,
            strict: true,
        }
    }

    /// Take `seq` (received at `now`), or say why not.
    pub fn take(&mut self, seq: Option<u64>, now: Instant) -> Result<(), Rejected> {
        let Some(seq) = seq else {
            return if self.strict {
                Err(Rejected::NoSeq)
            } else {
                Ok(())
            };
        };
        if let Some((last, at)) = self.last
            && seq <= last
            && (self.strict || now.saturating_duration_since(at) < RESTART_AFTER)
        {
            return Err(Rejected::Stale { seq, last });
        }
        self.last = Some((seq, now));
        Ok(())
    }
}

#[cfg(test)]
mod tests;
