//! Timing and data exchange for `scripts/features_vs_opencv.py` (which runs OpenCV in-process
//! and this binary on the same images in the same run).
//!
//! ```text
//! bench_cli extract [--repeat R] [--features N] [--levels L] [--parallel] [--order before|after]
//!                   [--fixed] [--out DIR] IMAGE...       -> JSON timings; DIR/<i>.kp, DIR/<i>.desc
//! bench_cli describe IMAGE KEYPOINTS.f32 OUT                 -> OUT: N x (1 valid byte + 32)
//! bench_cli knn [--repeat R] [--parallel] A.desc B.desc      -> JSON timing of k=2 brute force
//! bench_cli match --ratio F A.desc B.desc OUT                -> OUT: u32 pairs (query, train)
//! ```
//! Keypoint files are little-endian f32 rows `x y size angle octave [response]`; descriptor files
//! are raw 32-byte rows.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow_like::{Context, Result, bail};
use features::matching::{MatchConfig, knn2, knn2_parallel, match_descriptors};
use features::{DescribeOrder, GrayImage, KeyPoint, OrbConfig, OrbExtractor};

/// A minimal anyhow substitute (the crate keeps its dev-dependencies small).
mod anyhow_like {
    pub type Result<T> = std::result::Result<T, String>;
    pub trait Context<T> {
        fn context(self, what: impl std::fmt::Display) -> Result<T>;
    }
    impl<T, E: std::fmt::Display> Context<T> for std::result::Result<T, E> {
        fn context(self, what: impl std::fmt::Display) -> Result<T> {
            self.map_err(|e| format!("{what}: {e}"))
        }
    }
    macro_rules! bail {
        ($($t:tt)*) => { return Err(format!($($t)*)) };
    }
    pub(crate) use bail;
}

fn load_gray(path: &Path) -> Result<GrayImage> {
    let img = image::open(path)
        .context(format!("reading {}", path.display()))?
        .to_luma8();
    let (w, h) = img.dimensions();
    GrayImage::from_vec(img.into_raw(), w as usize, h as usize).context(path.display())
}

fn read_descriptors(path: &Path) -> Result<Vec<[u8; 32]>> {
    let bytes = std::fs::read(path).context(format!("reading {}", path.display()))?;
    if bytes.len() % 32 != 0 {
        bail!(
            "{}: {} bytes is not a whole number of 32-byte descriptors",
            path.display(),
            bytes.len()
        );
    }
    Ok(bytes
        .chunks_exact(32)
        .map(|c| c.try_into().unwrap_or([0; 32]))
        .collect())
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return f64::NAN;
    }
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * p).round() as usize]
}

struct Args {
    flags: Vec<(String, Option<String>)>,
    positional: Vec<String>,
}

fn parse(args: &[String], valued: &[&str]) -> Result<Args> {
    let mut flags = Vec::new();
    let mut positional = Vec::new();
    let mut i = 0;
    while i < args.len() {
        let a = &args[i];
        if let Some(name) = a.strip_prefix("--") {
            if valued.contains(&name) {
                let v = args.get(i + 1).cloned();
                if v.is_none() {
                    bail!("--{name} needs a value");
                }
                flags.push((name.to_string(), v));
                i += 2;
                continue;
            }
            flags.push((name.to_string(), None));
        } else {
            positional.push(a.clone());
        }
        i += 1;
    }
    Ok(Args { flags, positional })
}

impl Args {
    fn has(&self, name: &str) -> bool {
        self.flags.iter().any(|(n, _)| n == name)
    }
    fn value<T: std::str::FromStr>(&self, name: &str, default: T) -> Result<T> {
        match self
            .flags
            .iter()
            .find(|(n, _)| n == name)
            .and_then(|(_, v)| v.as_ref())
        {
            Some(v) => v
                .parse()
                .map_err(|_| format!("--{name}: cannot parse {v:?}")),
            None => Ok(default),
        }
    }
}

fn extract(args: &Args) -> Result<()> {
    let repeat: usize = args.value("repeat", 20)?;
    let mut config = OrbConfig {
        n_features: args.value("features", 1000)?,
        n_levels: args.value("levels", 8)?,
        parallel_levels: args.has("parallel"),
        spread_cell_size: args.value("spread-cell", features::orb::DEFAULT_SPREAD_CELL_SIZE)?,
        ..OrbConfig::default()
    };
    if args.has("fixed") {
        config.adaptive = None;
    }
    if args.has("no-fallback") {
        config.min_fast_threshold = config.fast_threshold;
    }
    config.describe_order = match args.value("order", "before".to_string())?.as_str() {
        "before" => DescribeOrder::BeforeFilter,
        "after" => DescribeOrder::AfterFilter,
        other => bail!("--order: {other:?} is not before|after"),
    };
    let out_dir: Option<PathBuf> = args
        .value::<String>("out", String::new())
        .map(|s| (!s.is_empty()).then(|| s.into()))?;
    let mut extractor = OrbExtractor::new(config).map_err(|e| e.to_string())?;
    let mut per_image = Vec::new();
    let mut counts = Vec::new();
    let mut all = Vec::new();
    for (i, path) in args.positional.iter().enumerate() {
        let img = load_gray(Path::new(path))?;
        let run = |ex: &mut OrbExtractor| ex.extract(img.view(), None);
        let f = run(&mut extractor).map_err(|e| e.to_string())?; // warm-up
        let mut times = Vec::with_capacity(repeat);
        for _ in 0..repeat {
            let t = Instant::now();
            let f = run(&mut extractor).map_err(|e| e.to_string())?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(&f);
        }
        all.extend_from_slice(&times);
        per_image.push(median(&mut times));
        counts.push(f.len());
        if let Some(dir) = &out_dir {
            std::fs::create_dir_all(dir).context(dir.display())?;
            let mut kp = Vec::with_capacity(f.len() * 24);
            for k in &f.keypoints {
                for v in [k.x, k.y, k.size, k.angle, k.octave as f32, k.response] {
                    kp.extend_from_slice(&v.to_le_bytes());
                }
            }
            std::fs::write(dir.join(format!("{i}.kp")), kp).context("writing keypoints")?;
            std::fs::write(dir.join(format!("{i}.desc")), f.descriptors.concat())
                .context("writing descriptors")?;
        }
    }
    let json = serde_json::json!({
        "per_image_ms": per_image,
        "median_ms": median(&mut per_image.clone()),
        "p95_ms": percentile(&mut all, 0.95),
        "n_features": counts,
    });
    println!("{json}");
    Ok(())
}

fn describe(args: &Args) -> Result<()> {
    let [image, kps, out] = args.positional.as_slice() else {
        bail!("describe IMAGE KEYPOINTS.f32 OUT");
    };
    let img = load_gray(Path::new(image))?;
    let raw = std::fs::read(kps).context(kps)?;
    if raw.len() % 20 != 0 {
        bail!("{kps}: not a whole number of 5-float rows");
    }
    let f: Vec<f32> = raw
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let keypoints: Vec<KeyPoint> = f
        .chunks_exact(5)
        .map(|r| KeyPoint {
            x: r[0],
            y: r[1],
            size: r[2],
            angle: r[3],
            octave: r[4] as u8,
            response: 0.0,
        })
        .collect();
    let mut extractor = OrbExtractor::new(OrbConfig::default()).map_err(|e| e.to_string())?;
    let descs = extractor.describe_keypoints(img.view(), &keypoints);
    let mut bytes = Vec::with_capacity(descs.len() * 33);
    for d in descs {
        match d {
            Some(d) => {
                bytes.push(1);
                bytes.extend_from_slice(&d);
            }
            None => bytes.extend_from_slice(&[0u8; 33]),
        }
    }
    std::fs::write(out, bytes).context(out)?;
    Ok(())
}

fn knn(args: &Args) -> Result<()> {
    let [a, b] = args.positional.as_slice() else {
        bail!("knn A.desc B.desc");
    };
    let (a, b) = (
        read_descriptors(Path::new(a))?,
        read_descriptors(Path::new(b))?,
    );
    let repeat: usize = args.value("repeat", 30)?;
    let parallel = args.has("parallel");
    let run = || {
        if parallel {
            knn2_parallel(&a, &b)
        } else {
            knn2(&a, &b)
        }
    };
    std::hint::black_box(run());
    let mut times: Vec<f64> = (0..repeat)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(run());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    println!(
        "{}",
        serde_json::json!({ "median_ms": median(&mut times), "n_query": a.len(), "n_train": b.len() })
    );
    Ok(())
}

fn matches(args: &Args) -> Result<()> {
    let [a, b, out] = args.positional.as_slice() else {
        bail!("match --ratio F A.desc B.desc OUT");
    };
    let (a, b) = (
        read_descriptors(Path::new(a))?,
        read_descriptors(Path::new(b))?,
    );
    let config = MatchConfig {
        ratio: args.value("ratio", 0.8)?,
        cross_check: args.has("cross-check"),
        ..MatchConfig::default()
    };
    let m = match_descriptors(&a, &b, &config);
    let mut bytes = Vec::with_capacity(m.len() * 8);
    for x in m {
        bytes.extend_from_slice(&x.query.to_le_bytes());
        bytes.extend_from_slice(&x.train.to_le_bytes());
    }
    std::fs::write(out, bytes).context(out)?;
    Ok(())
}

fn main() {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let result = match argv.first().map(String::as_str) {
        Some("extract") => parse(
            &argv[1..],
            &[
                "repeat",
                "features",
                "levels",
                "order",
                "out",
                "spread-cell",
            ],
        )
        .and_then(|a| extract(&a)),
        Some("describe") => parse(&argv[1..], &[]).and_then(|a| describe(&a)),
        Some("knn") => parse(&argv[1..], &["repeat"]).and_then(|a| knn(&a)),
        Some("match") => parse(&argv[1..], &["ratio"]).and_then(|a| matches(&a)),
        _ => Err("usage: bench_cli extract|describe|knn|match ... (see the source header)".into()),
    };
    if let Err(e) = result {
        eprintln!("bench_cli: {e}");
        std::process::exit(1);
    }
}
