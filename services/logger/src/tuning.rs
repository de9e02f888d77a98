//! `tuning` of the summary: every accepted parameter change of the run and the tracking
//! indices (eqs 31–33) over each stretch of ticks between changes, so "before / after" is one
//! glance. Fed the rows in tick order and the changes as they arrive; bounded state.
//!
//! A change's answer reaches the logger a little after its tick's row may have been joined
//! (lockstep wakes the logger every 1024 ticks), so the tracking errors of the newest
//! [`HOLD_TICKS`] rows are held back before they are counted into their stretch: a change
//! whose tick is still among them lands exactly; one that arrives later than that (never
//! seen) starts its stretch at the first row not yet counted, and says so (`late`).
use std::collections::VecDeque;

use hil_interfaces::TuneAck;
use serde::{Deserialize, Serialize};

use crate::stats::{Tracking, TrackingIndices};

/// Rows whose tracking error waits for a late change's answer before it is counted.
pub const HOLD_TICKS: usize = 16_384;

/// One key of a change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyChange {
    /// Scenario key (`controller.circ.k1`).
    pub key: String,
    /// Value before.
    pub old: f64,
    /// Value from the change's tick on.
    pub new: f64,
}

/// One accepted change: all its keys hold from `tick`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChangeSummary {
    /// The first tick computed with the new values.
    pub tick: u64,
    /// Who asked (`tune/<request id>`, as in params.csv).
    pub who: String,
    /// The keys.
    pub keys: Vec<KeyChange>,
}

/// The tracking indices over ticks `from_tick ..= to_tick` (the whole stretch, not the
/// summary's end window).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stretch {
    /// First tick.
    pub from_tick: u64,
    /// Last tick.
    pub to_tick: u64,
    /// The indices (`null` without a tracking error in the stretch).
    pub indices: Option<TrackingIndices>,
    /// The change opening it reached the logger after its rows were counted: the stretch
    /// starts later than the change.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub late: bool,
}

/// `tuning` of `summary.json` (absent for a run never tuned).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuningSummary {
    /// The changes in tick order.
    pub changes: Vec<ChangeSummary>,
    /// The stretches between them: the first from tick 0, one more per change.
    pub stretches: Vec<Stretch>,
}

/// The streaming accumulator of [`TuningSummary`].
#[derive(Debug)]
pub struct Tuning {
    changes: Vec<ChangeSummary>,
    /// (first tick, accumulator, late) per stretch, in tick order.
    stretches: Vec<(u64, Tracking, bool)>,
    held: VecDeque<(u64, Option<f64>)>,
    hold: usize,
    counted_to: Option<u64>,
    last_tick: Option<u64>,
}

impl Default for Tuning {
    fn default() -> Self {
        Self::holding(HOLD_TICKS)
    }
}

impl Tuning {
    /// An accumulator that holds the newest `hold` rows back.
    pub fn holding(hold: usize) -> Self {
        Self {
            changes: Vec::new(),
            stretches: vec![(0, Tracking::default(), false)],
            held: VecDeque::with_capacity(hold + 1),
            hold,
            counted_to: None,
            last_tick: None,
        }
    }

    /// The next row's tick and tracking error (rows in tick order).
    pub fn add_row(&mut self, tick: u64, z1_m: Option<f64>) {
        self.last_tick = Some(tick);
        self.held.push_back((tick, z1_m));
        if self.held.len() > self.hold {
            let (t, z) = self.held.pop_front().expect("non-empty");
            self.count(t, z);
        }
    }

    fn count(&mut self, tick: u64, z1_m: Option<f64>) {
        self.counted_to = Some(tick);
        if let Some(z) = z1_m {
            let i = self.stretches.partition_point(|s| s.0 <= tick).saturating_sub(1);
            self.stretches[i].1.push(z);
        }
    }

    /// An accepted change (a refusal is ignored).
    pub fn add_change(&mut self, ack: &TuneAck) {
        if ack.accepted != 1 {
            return;
        }
        let keys = ack.changes().map(|(k, old, new)| KeyChange { key: k.to_string(), old, new }).collect();
        self.add_keys(ack.effective_tick, format!("tune/{}", ack.request_id), keys);
    }

    /// The changes of a `params.csv` (a summary rebuilt from the files on disk).
    pub fn add_recorded(&mut self, changes: &[crate::params::ParamChange]) {
        for c in changes {
            let key = KeyChange { key: c.key.clone(), old: c.old, new: c.new };
            match self.changes.iter_mut().find(|x| x.tick == c.tick && x.who == c.who) {
                Some(x) => x.keys.push(key),
                None => self.add_keys(c.tick, c.who.clone(), vec![key]),
            }
        }
    }

    fn add_keys(&mut self, tick: u64, who: String, keys: Vec<KeyChange>) {
        let at = self.changes.partition_point(|c| c.tick <= tick);
        self.changes.insert(at, ChangeSummary { tick, who, keys });
        if tick == 0 {
            return;
        }
        // rows counted already: the stretch opens at the first one not counted
        let first_open = self.counted_to.map_or(0, |t| t + 1);
        let (from, late) = if tick < first_open { (first_open, true) } else { (tick, false) };
        let i = self.stretches.partition_point(|s| s.0 <= from);
        if self.stretches[i - 1].0 != from {
            self.stretches.insert(i, (from, Tracking::default(), late));
        }
    }

    /// The summary's `tuning`, `None` for a run never tuned.
    pub fn finish(mut self) -> Option<TuningSummary> {
        if self.changes.is_empty() {
            return None;
        }
        while let Some((t, z)) = self.held.pop_front() {
            self.count(t, z);
        }
        let last = self.last_tick;
        let n = self.stretches.len();
        let stretches = (0..n)
            .filter_map(|i| {
                let (from, acc, late) = &self.stretches[i];
                let to = self.stretches.get(i + 1).map_or(last?, |s| s.0.saturating_sub(1));
                (*from <= to).then(|| Stretch { from_tick: *from, to_tick: to, indices: acc.indices(), late: *late })
            })
            .collect();
        Some(TuningSummary { changes: self.changes, stretches })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hil_interfaces::tune_key;

    fn ack(tick: u64, id: u64, key: &str, old: f64, new: f64) -> TuneAck {
        let mut a = TuneAck { accepted: 1, effective_tick: tick, request_id: id, count: 1, ..TuneAck::default() };
        (a.keys[0], a.old[0], a.new[0]) = (tune_key(key), old, new);
        a
    }

    #[test]
    fn stretches_split_at_each_change_even_when_its_answer_comes_late() {
        let z = |k: u64| {
            Some(if k < 100 {
                2e-3
            } else if k < 250 {
                1e-3
            } else {
                -0.5e-3
            })
        };
        let mut t = Tuning::holding(10);
        for k in 0..120 {
            t.add_row(k, z(k));
        }
        // the answer of the change at tick 100 arrives after row 119: too late for the 10
        // rows held, so its stretch opens at 110
        t.add_change(&ack(100, 7, "controller.circ.k1", 1.0, 2.0));
        for k in 120..400 {
            t.add_row(k, z(k));
            if k == 255 {
                t.add_change(&ack(250, 8, "controller.circ.k2", 3.0, 4.0));
            }
        }
        t.add_row(400, None);
        let s = t.finish().unwrap();
        assert_eq!(s.changes.iter().map(|c| c.tick).collect::<Vec<_>>(), [100, 250]);
        assert_eq!(s.changes[0].who, "tune/7");
        assert_eq!(s.changes[1].keys, [KeyChange { key: "controller.circ.k2".into(), old: 3.0, new: 4.0 }]);
        let spans: Vec<(u64, u64)> = s.stretches.iter().map(|s| (s.from_tick, s.to_tick)).collect();
        // the second came 5 ticks late, within the rows held: on its tick
        assert_eq!(spans, [(0, 109), (110, 249), (250, 400)]);
        assert!(s.stretches[1].late && !s.stretches[2].late);
        let ix = |i: usize| s.stretches[i].indices.unwrap();
        assert_eq!((ix(1).me_mm, ix(1).samples), (1.0, 140));
        assert_eq!(ix(0).samples, 110);
        assert_eq!((ix(2).me_mm, ix(2).samples), (0.5, 150));
        assert!((ix(2).mu_mm - 0.5).abs() < 1e-12 && ix(2).sigma_mm < 1e-9);
        assert!(Tuning::default().finish().is_none(), "no change, no tuning");
    }

    #[test]
    fn a_change_answered_in_time_lands_on_its_tick_and_a_refusal_is_ignored() {
        let mut t = Tuning::holding(20);
        t.add_change(&ack(0, 1, "controller.circ.k1", 1.0, 1.5));
        t.add_change(&TuneAck::refused(2, "no"));
        for k in 0..50 {
            t.add_row(k, Some(k as f64 * 1e-6));
            if k == 40 {
                t.add_change(&ack(30, 3, "controller.circ.k1", 1.5, 2.0));
            }
        }
        let s = t.finish().unwrap();
        assert_eq!(s.changes.len(), 2);
        let spans: Vec<(u64, u64, bool)> = s.stretches.iter().map(|s| (s.from_tick, s.to_tick, s.late)).collect();
        assert_eq!(spans, [(0, 29, false), (30, 49, false)]);
        assert_eq!(s.stretches[1].indices.unwrap().me_mm, 49e-3);
    }
}
