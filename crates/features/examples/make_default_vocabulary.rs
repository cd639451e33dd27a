//! Generates the default vocabulary shipped in `fixtures/vocabulary/` from the project's own
//! synthetic sequences (both scenes, several seeds; no third-party data).
//!
//! ```text
//! cargo run --release -p features --example make_default_vocabulary -- fixtures/vocabulary/edgeslam2-k10-l5.voc
//! ```

use features::bow::{Vocabulary, VocabularyConfig};
use features::{GrayView, OrbConfig, OrbExtractor};

/// Sequences the vocabulary is trained on. Seed 1 (every sequence's default, used by the tests)
/// is left out so that the place-recognition test runs on scenes the vocabulary never saw.
pub const TRAINING_SPECS: &[&str] = &[
    "warehouse-loop?seed=11",
    "warehouse-figure8?seed=12",
    "warehouse-drive?seed=13",
    "yard-loop?seed=14",
    "yard-figure8?seed=15",
    "yard-drive?seed=16",
];
/// Every how many frames to take one (consecutive frames add little new).
const FRAME_STEP: usize = 6;

fn main() {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "fixtures/vocabulary/edgeslam2-k10-l5.voc".into());
    let mut extractor = OrbExtractor::new(OrbConfig::default()).unwrap_or_else(|e| panic!("{e}"));
    let mut sets = Vec::new();
    for spec in TRAINING_SPECS {
        let spec: synth::SyntheticSpec = spec.parse().unwrap_or_else(|e| panic!("{spec}: {e}"));
        let seq = synth::SyntheticSequence::new(&spec).unwrap_or_else(|e| panic!("{e}"));
        let mut n = 0;
        for i in (0..seq.len()).step_by(FRAME_STEP) {
            let img = seq.render(i);
            let view = GrayView::from_image(&img).unwrap_or_else(|e| panic!("{e}"));
            sets.push(
                extractor
                    .extract(view, None)
                    .unwrap_or_else(|e| panic!("{e}"))
                    .descriptors,
            );
            n += 1;
        }
        eprintln!("{}: {n} frames", seq.name());
    }
    let config = VocabularyConfig {
        branching: 10,
        depth: 5,
        ..VocabularyConfig::default()
    };
    let voc = Vocabulary::train(&sets, &config).unwrap_or_else(|e| panic!("{e}"));
    voc.save(&out).unwrap_or_else(|e| panic!("{e}"));
    let descriptors: usize = sets.iter().map(Vec::len).sum();
    println!(
        "{} words (k = 10, L = 5) from {} frames / {descriptors} descriptors -> {out}",
        voc.len(),
        sets.len()
    );
}
