//! `viewer_feed`: any bytes as a live viewer feed's traffic (`holorig_wire::feed`), split into
//! messages at newlines as the Unix stream feed splits them, each read as a plain message and as
//! an authenticated one under a fixed key, through both sequence rules. Errors are fine; a
//! panic is not, nor a position taken that the one viewer-position rule refuses.
#![no_main]

use holorig_core::viewer::check_viewer_position;
use holorig_wire::feed::{FeedKey, Order, parse};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

fn key() -> &'static FeedKey {
    static KEY: OnceLock<FeedKey> = OnceLock::new();
    KEY.get_or_init(|| FeedKey::new(&[0x42; 32]))
}

fuzz_target!(|data: &[u8]| {
    let (mut plain, mut strict) = (Order::plain(), Order::strict());
    let t0 = Instant::now();
    for (i, msg) in data.split(|b| *b == b'\n').enumerate() {
        let now = t0 + Duration::from_millis(400 * i as u64);
        for (got, order) in [(parse(msg), &mut plain), (key().parse(msg), &mut strict)] {
            if let Ok(u) = got {
                assert!(check_viewer_position(u.position_m.to_array()).is_ok(), "{u:?}");
                let _ = order.take(u.seq, now);
            }
        }
        // A message signed by the key is taken by it, whatever the body says.
        if let Ok(body) = std::str::from_utf8(msg) {
            let signed = key().sign(body.trim());
            if let Ok(u) = key().parse(signed.as_bytes()) {
                assert!(u.seq.is_some());
            }
        }
    }
});
