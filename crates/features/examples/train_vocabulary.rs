//! Trains a vocabulary from image files and saves it in the compact format.
//!
//! ```text
//! cargo run --release -p features --example train_vocabulary -- \
//!     [--k 10] [--depth 5] [--features 1000] [--seed N] --out voc.bin IMAGE...
//! ```

use features::bow::{Vocabulary, VocabularyConfig};
use features::{GrayImage, OrbConfig, OrbExtractor};

fn main() {
    if let Err(e) = run() {
        eprintln!("train_vocabulary: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut config = VocabularyConfig::default();
    let mut n_features = 1000usize;
    let mut out = None;
    let mut images = Vec::new();
    let mut i = 0;
    while i < args.len() {
        let value = |i: usize| {
            args.get(i + 1)
                .ok_or_else(|| format!("{} needs a value", args[i]))
        };
        let num = |i: usize| -> Result<u64, String> {
            let v = value(i)?;
            v.parse()
                .map_err(|_| format!("{}: {v:?} is not a number", args[i]))
        };
        match args[i].as_str() {
            "--k" => config.branching = num(i)? as usize,
            "--depth" => config.depth = num(i)? as usize,
            "--features" => n_features = num(i)? as usize,
            "--seed" => config.seed = num(i)?,
            "--out" => out = Some(value(i)?.clone()),
            path => {
                images.push(path.to_string());
                i += 1;
                continue;
            }
        }
        i += 2;
    }
    let out = out.ok_or("--out FILE is required")?;
    let mut extractor = OrbExtractor::new(OrbConfig {
        n_features,
        ..OrbConfig::default()
    })
    .map_err(|e| e.to_string())?;
    let mut sets = Vec::new();
    for path in &images {
        let img = image::open(path)
            .map_err(|e| format!("{path}: {e}"))?
            .to_luma8();
        let (w, h) = img.dimensions();
        let img = GrayImage::from_vec(img.into_raw(), w as usize, h as usize)
            .map_err(|e| e.to_string())?;
        sets.push(
            extractor
                .extract(img.view(), None)
                .map_err(|e| e.to_string())?
                .descriptors,
        );
    }
    let voc = Vocabulary::train(&sets, &config).map_err(|e| e.to_string())?;
    voc.save(&out).map_err(|e| e.to_string())?;
    println!(
        "{} words (k = {}, L = {}) from {} images -> {out}",
        voc.len(),
        voc.branching(),
        voc.depth(),
        sets.len()
    );
    Ok(())
}
