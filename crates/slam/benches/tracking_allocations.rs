//! `cargo bench -p slam --bench tracking_allocations [-- SPEC[@FEATURES] ...]`: heap allocations
//! the tracking thread makes per frame (issue 23: no allocation on the hot path in steady
//! state), counted by a global allocator that tallies only the calling thread; local mapping
//! runs on its own thread (concurrent mode) and is not counted. Prints, per kind of frame
//! (`StageTimings::kind`), the allocations and bytes per frame (median / max), on the synthetic
//! warehouse loop by default. Frames are decoded before tracking each one, outside the count.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;

use features::GrayView;
use slam::{MappingMode, Slam, SlamSettings};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
    static BYTES: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; the counters are const-initialised thread-locals
// (no allocation of their own) and `try_with` copes with threads being torn down.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        let _ = BYTES.try_with(|c| c.set(c.get() + layout.size() as u64));
        // SAFETY: the caller's layout, passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        let _ = BYTES.try_with(|c| c.set(c.get() + new_size as u64));
        // SAFETY: as for `dealloc`, and `new_size` is the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counters() -> (u64, u64) {
    (ALLOCATIONS.with(Cell::get), BYTES.with(Cell::get))
}

fn median_max(v: &mut [u64]) -> (u64, u64) {
    v.sort_unstable();
    (v[v.len() / 2], v[v.len() - 1])
}

fn open(spec: &str) -> Result<dataset::Sequence, String> {
    synth::open_sequence(spec, &dataset::SpecOptions::default()).map_err(|e| e.to_string())
}

fn main() {
    let specs: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let specs = if specs.is_empty() {
        vec!["synthetic:warehouse-loop?frames=300".to_string()]
    } else {
        specs
    };
    for arg in specs {
        let (spec, features) = match arg.rsplit_once('@') {
            Some((s, n)) => (s.to_string(), n.parse::<usize>().ok()),
            None => (arg.clone(), None),
        };
        let sequence = match open(&spec) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("SKIPPED {spec}: {e}");
                continue;
            }
        };
        let mut tracker =
            tracker::TrackerSettings::new(sequence.camera, sequence.frame_rate_hz.unwrap_or(30.0));
        tracker.background_init = true;
        if let Some(n) = features {
            tracker.orb.n_features = n;
        }
        let settings = SlamSettings {
            tracker,
            mapping: local_ba::LocalMappingSettings::default(),
            mode: MappingMode::Concurrent,
        };
        let mut slam = match Slam::new(settings) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("{spec}: {e}");
                continue;
            }
        };
        let mut by_kind: BTreeMap<&'static str, (Vec<u64>, Vec<u64>)> = BTreeMap::new();
        for index in 0..sequence.len() {
            let Ok(frame) = sequence.frame(index) else {
                continue;
            };
            let Ok(view) = GrayView::from_image(&frame.image) else {
                continue;
            };
            let (a0, b0) = counters();
            let Ok(result) = slam.track(index, frame.timestamp, view) else {
                continue;
            };
            let (a1, b1) = counters();
            let entry = by_kind
                .entry(result.timings.kind(result.keyframe.is_some()))
                .or_default();
            entry.0.push(a1 - a0);
            entry.1.push(b1 - b0);
        }
        let _ = slam.finish();
        println!(
            "{spec}{}: tracking-thread allocations per frame",
            features.map_or(String::new(), |n| format!(" ({n} features)"))
        );
        println!("| kind | frames | allocations median / max | kB median / max |");
        println!("|---|---|---|---|");
        for (kind, (mut counts, mut bytes)) in by_kind {
            let n = counts.len();
            let (cm, cx) = median_max(&mut counts);
            let (bm, bx) = median_max(&mut bytes);
            println!(
                "| {kind} | {n} | {cm} / {cx} | {:.0} / {:.0} |",
                bm as f64 / 1e3,
                bx as f64 / 1e3
            );
        }
    }
}
