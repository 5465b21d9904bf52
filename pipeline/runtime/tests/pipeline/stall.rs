//! The progress watchdog's figure: a stage with work that finishes nothing shows as stalled,
//! a stage waiting for input never does.

use holorig_pipeline::link::Link;
use holorig_pipeline::runtime::{Runtime, Stage, StageError, Timed};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

struct Item;

impl Timed for Item {
    fn origin(&self) -> Option<Instant> {
        None
    }
}

/// Blocks in `process` until told to go on (one message per item).
struct Blocking(Receiver<()>);

impl Stage for Blocking {
    type Input = Item;
    fn process(&mut self, _: Item) -> Result<(), StageError> {
        let _ = self.0.recv();
        Ok(())
    }
}

fn stalled(rt: &Runtime) -> f64 {
    rt.reports()[0].stalled_s
}

#[test]
fn a_stage_stuck_on_an_item_shows_stalled_and_one_waiting_for_input_does_not() {
    let (go, wait) = channel();
    let link = Link::new("in", 2);
    let mut rt = Runtime::new();
    rt.spawn_stage("fuse", link.clone(), Blocking(wait))
        .expect("spawn");
    // Waiting for input for a while: not stalled.
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(stalled(&rt), 0.0, "an idle stage is not stalled");
    // An item it does not finish: stalled, for as long as it has been stuck.
    link.push(Item);
    std::thread::sleep(Duration::from_millis(400));
    let s = stalled(&rt);
    assert!((0.3..5.0).contains(&s), "stuck on an item: stalled {s} s");
    // More waiting behind it: still stalled, growing.
    link.push(Item);
    std::thread::sleep(Duration::from_millis(200));
    assert!(stalled(&rt) > s, "growing");
    // Let both through: progress, and idle again.
    go.send(()).expect("go");
    go.send(()).expect("go");
    let t0 = Instant::now();
    while rt.reports()[0].processed < 2 {
        assert!(t0.elapsed() < Duration::from_secs(10), "never processed");
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(stalled(&rt), 0.0, "moving again");
    link.close();
    rt.request_stop();
    drop(go);
    assert!(rt.join_within(Duration::from_secs(5)).stuck.is_empty());
}
