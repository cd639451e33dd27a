//! Renders a few frames of a synthetic sequence to PNG files, to look at.
//!
//! `cargo run --release -p synth --example preview -- warehouse-loop /tmp/preview 0 100 200`

use std::path::PathBuf;
use std::time::Instant;

use synth::{SyntheticSequence, SyntheticSpec};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let spec: SyntheticSpec = args
        .next()
        .unwrap_or_else(|| "warehouse-loop".into())
        .parse()?;
    let dir = PathBuf::from(args.next().unwrap_or_else(|| "/tmp/synth-preview".into()));
    let mut frames: Vec<usize> = args.map(|a| a.parse()).collect::<Result<_, _>>()?;
    std::fs::create_dir_all(&dir)?;
    let start = Instant::now();
    let sequence = SyntheticSequence::new(&spec)?;
    println!(
        "{}: {} frames, path {:.1} m, built in {:.2} s",
        sequence.name(),
        sequence.len(),
        sequence.path_length(),
        start.elapsed().as_secs_f64()
    );
    if frames.is_empty() {
        frames = (0..sequence.len())
            .step_by((sequence.len() / 6).max(1))
            .collect();
    }
    for index in frames {
        let start = Instant::now();
        let image = sequence.render(index.min(sequence.len() - 1));
        let elapsed = start.elapsed().as_secs_f64() * 1e3;
        let path = dir.join(format!(
            "{}-{index:05}.png",
            spec.to_string().replace(['?', '&', '='], "_")
        ));
        image.save(&path)?;
        println!("frame {index}: {elapsed:.1} ms -> {}", path.display());
    }
    Ok(())
}
