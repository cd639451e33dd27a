//! Counting bytes on the wire, per direction and per message kind.

use std::collections::BTreeMap;
use std::sync::Mutex;

use serde::{Deserialize, Serialize};

/// Bytes per megabyte: MB here is the SI megabyte, 10⁶ bytes (as network rates are quoted).
pub const BYTES_PER_MB: f64 = 1e6;

/// Direction of a message, seen from the mobile device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// Mobile → edge.
    Up,
    /// Edge → mobile.
    Down,
}

/// Bytes and message counts of one message kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct KindTotals {
    pub up_bytes: u64,
    pub down_bytes: u64,
    pub up_messages: u64,
    pub down_messages: u64,
}

impl KindTotals {
    pub fn bytes(&self, direction: Direction) -> u64 {
        match direction {
            Direction::Up => self.up_bytes,
            Direction::Down => self.down_bytes,
        }
    }

    pub fn messages(&self, direction: Direction) -> u64 {
        match direction {
            Direction::Up => self.up_messages,
            Direction::Down => self.down_messages,
        }
    }
}

/// Mean rates over a run, MB/s with MB = 10⁶ bytes.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct BandwidthSummary {
    #[serde(deserialize_with = "crate::report::nan_if_null")]
    pub up_mb_s: f64,
    #[serde(deserialize_with = "crate::report::nan_if_null")]
    pub down_mb_s: f64,
    #[serde(deserialize_with = "crate::report::nan_if_null")]
    pub total_mb_s: f64,
}

/// A thread-safe byte counter: share it (`Arc<BandwidthCounter>` or `&`) between the threads
/// that send and receive. One mutex guards the table, so totals and per-kind figures always
/// agree; a record costs one uncontended lock and a map lookup.
#[derive(Debug, Default)]
pub struct BandwidthCounter {
    kinds: Mutex<BTreeMap<String, KindTotals>>,
}

impl BandwidthCounter {
    pub fn new() -> Self {
        Self::default()
    }

    fn table(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, KindTotals>> {
        // A panic elsewhere cannot leave a half-written entry (each update is two additions
        // to plain integers), so a poisoned lock still holds valid counts.
        self.kinds
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Counts one message of `bytes` bytes.
    pub fn record(&self, direction: Direction, kind: &str, bytes: u64) {
        let mut table = self.table();
        let totals = match table.get_mut(kind) {
            Some(totals) => totals,
            None => table.entry(kind.to_owned()).or_default(),
        };
        match direction {
            Direction::Up => {
                totals.up_bytes = totals.up_bytes.saturating_add(bytes);
                totals.up_messages += 1;
            }
            Direction::Down => {
                totals.down_bytes = totals.down_bytes.saturating_add(bytes);
                totals.down_messages += 1;
            }
        }
    }

    /// A copy of the per-kind table, sorted by kind.
    pub fn per_kind(&self) -> BTreeMap<String, KindTotals> {
        self.table().clone()
    }

    pub fn total_bytes(&self, direction: Direction) -> u64 {
        self.table().values().map(|t| t.bytes(direction)).sum()
    }

    pub fn total_messages(&self, direction: Direction) -> u64 {
        self.table().values().map(|t| t.messages(direction)).sum()
    }

    /// Mean rate in MB/s (10⁶ bytes per second) over `seconds`; NaN unless `seconds` is finite
    /// and positive.
    pub fn mb_per_s(&self, direction: Direction, seconds: f64) -> f64 {
        rate(self.total_bytes(direction), seconds)
    }

    pub fn summary(&self, seconds: f64) -> BandwidthSummary {
        let (up, down) = {
            let table = self.table();
            (
                table.values().map(|t| t.up_bytes).sum::<u64>(),
                table.values().map(|t| t.down_bytes).sum::<u64>(),
            )
        };
        BandwidthSummary {
            up_mb_s: rate(up, seconds),
            down_mb_s: rate(down, seconds),
            total_mb_s: rate(up.saturating_add(down), seconds),
        }
    }
}

fn rate(bytes: u64, seconds: f64) -> f64 {
    if seconds.is_finite() && seconds > 0.0 {
        bytes as f64 / BYTES_PER_MB / seconds
    } else {
        f64::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn counts_per_direction_and_kind() {
        let counter = BandwidthCounter::new();
        counter.record(Direction::Up, "keyframe", 1_500_000);
        counter.record(Direction::Up, "keyframe", 500_000);
        counter.record(Direction::Up, "loop_candidate", 1_000);
        counter.record(Direction::Down, "map_correction", 3_000_000);
        assert_eq!(counter.total_bytes(Direction::Up), 2_001_000);
        assert_eq!(counter.total_bytes(Direction::Down), 3_000_000);
        assert_eq!(counter.total_messages(Direction::Up), 3);
        let kinds = counter.per_kind();
        assert_eq!(kinds.len(), 3);
        assert_eq!(kinds["keyframe"].up_bytes, 2_000_000);
        assert_eq!(kinds["keyframe"].up_messages, 2);
        assert_eq!(kinds["keyframe"].down_bytes, 0);
        assert_eq!(kinds["map_correction"].messages(Direction::Down), 1);
        assert!((counter.mb_per_s(Direction::Up, 2.0) - 1.0005).abs() < 1e-12);
        let s = counter.summary(4.0);
        assert!((s.up_mb_s - 0.50025).abs() < 1e-12);
        assert!((s.down_mb_s - 0.75).abs() < 1e-12);
        assert!((s.total_mb_s - 1.25025).abs() < 1e-12);
        assert!(counter.summary(0.0).total_mb_s.is_nan());
        assert!(counter.mb_per_s(Direction::Down, f64::NAN).is_nan());
    }

    #[test]
    fn concurrent_records_are_all_counted() {
        let counter = Arc::new(BandwidthCounter::new());
        let threads: Vec<_> = (0..4)
            .map(|t| {
                let counter = Arc::clone(&counter);
                std::thread::spawn(move || {
                    for i in 0..10_000u64 {
                        let direction = if i % 2 == 0 {
                            Direction::Up
                        } else {
                            Direction::Down
                        };
                        counter.record(direction, if t % 2 == 0 { "a" } else { "b" }, i % 7);
                    }
                })
            })
            .collect();
        for t in threads {
            t.join().unwrap();
        }
        let expected_up: u64 = (0..10_000u64).filter(|i| i % 2 == 0).map(|i| i % 7).sum();
        assert_eq!(counter.total_bytes(Direction::Up), 4 * expected_up);
        assert_eq!(
            counter.total_messages(Direction::Up) + counter.total_messages(Direction::Down),
            40_000
        );
        assert_eq!(counter.per_kind()["a"].up_messages, 10_000);
    }
}
