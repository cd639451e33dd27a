//! The DCT codec against JPEG on real frames: bytes, PSNR, SSIM, encode and decode time.
//!
//! `cargo run --release -p frame_codec --example table -- [--every N] [--dct Q,Q,…]
//! [--jpeg QUALITY,…] [SPEC …]`
//!
//! Without SPECs it takes the shared clips (KITTI 07, KITTI 06, ICL-NUIM kt3 noisy). Every N-th
//! frame of each is coded (default 10). Per clip it prints, for each DCT Q, the codec's row and
//! JPEG's at the quality whose mean size is nearest ("matched"), then JPEG at fixed qualities.
//! Times are per frame, one thread, mean over the frames.

use anyhow::{Context, Result, bail};
use frame_codec::{Codec, metrics};
use image::GrayImage;

struct Row {
    codec: Codec,
    note: &'static str,
    bytes: f64,
    psnr: f64,
    ssim: f64,
    encode_ms: f64,
    decode_ms: f64,
    /// DCT only: the size without the entropy stage.
    fixed_width_bytes: Option<f64>,
}

fn measure(codec: Codec, frames: &[GrayImage], note: &'static str) -> Result<Row> {
    let n = frames.len() as f64;
    let mut row = Row {
        codec,
        note,
        bytes: 0.0,
        psnr: 0.0,
        ssim: 0.0,
        encode_ms: 0.0,
        decode_ms: 0.0,
        fixed_width_bytes: None,
    };
    let mut fixed = 0.0;
    for frame in frames {
        let trip = codec.round_trip(frame).with_context(|| codec.to_string())?;
        row.bytes += trip.bytes as f64 / n;
        row.psnr += metrics::psnr(frame, &trip.decoded)? / n;
        row.ssim += metrics::ssim(frame, &trip.decoded)? / n;
        row.encode_ms += trip.encode_time.as_secs_f64() * 1e3 / n;
        row.decode_ms += trip.decode_time.as_secs_f64() * 1e3 / n;
        if let Codec::Dct { q } = codec {
            fixed += frame_codec::encode_dct(frame, q)?.fixed_width_bytes as f64 / n;
        }
    }
    if matches!(codec, Codec::Dct { .. }) {
        row.fixed_width_bytes = Some(fixed);
    }
    Ok(row)
}

fn mean_jpeg_bytes(quality: u8, frames: &[GrayImage]) -> Result<f64> {
    let mut sum = 0.0;
    for frame in frames {
        sum += frame_codec::encode_jpeg(frame, quality)?.len() as f64;
    }
    Ok(sum / frames.len() as f64)
}

/// The JPEG quality whose mean size over `frames` is nearest `target` (sizes grow with quality,
/// so a binary search for the first quality at or above the target, then the nearer neighbour).
fn matched_quality(target: f64, frames: &[GrayImage]) -> Result<u8> {
    let (mut lo, mut hi) = (1u8, 100u8);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if mean_jpeg_bytes(mid, frames)? < target {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    if lo > 1 {
        let above = (mean_jpeg_bytes(lo, frames)? - target).abs();
        let below = (mean_jpeg_bytes(lo - 1, frames)? - target).abs();
        if below < above {
            return Ok(lo - 1);
        }
    }
    Ok(lo)
}

fn list<T: std::str::FromStr>(text: &str) -> Result<Vec<T>> {
    text.split(',')
        .map(|s| s.parse().map_err(|_| anyhow::anyhow!("`{s}` in `{text}`")))
        .collect()
}

fn default_specs() -> Vec<String> {
    [
        ("kitti", "kitti-07-first160", "/sequences/07"),
        ("kitti", "kitti-06-first51", "/sequences/06"),
        ("tum", "icl-nuim-livingroom-kt3-noisy-first200", ""),
    ]
    .iter()
    .filter_map(|(kind, name, sub)| {
        dataset::shared_dataset(name).map(|dir| format!("{kind}:{}{sub}", dir.display()))
    })
    .collect()
}

fn main() -> Result<()> {
    let mut every = 10usize;
    let mut dct_q: Vec<u16> = vec![1, 2, 5, 10, 25, 50, 100, 125];
    let mut jpeg_quality: Vec<u8> = vec![5, 10, 25, 50, 75, 90];
    let mut specs = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = || args.next().with_context(|| format!("{arg} needs a value"));
        match arg.as_str() {
            "--every" => every = value()?.parse().context("--every")?,
            "--dct" => dct_q = list(&value()?)?,
            "--jpeg" => jpeg_quality = list(&value()?)?,
            s if s.starts_with("--") => bail!("unknown option {s}"),
            _ => specs.push(arg),
        }
    }
    if specs.is_empty() {
        specs = default_specs();
        if specs.is_empty() {
            bail!("no SPEC given and no shared datasets found (set EDGESLAM2_DATA)");
        }
    }
    for spec in &specs {
        let sequence = dataset::open_spec(spec, &dataset::SpecOptions::default())
            .with_context(|| format!("opening {spec}"))?;
        let frames = (0..sequence.len())
            .step_by(every.max(1))
            .map(|i| sequence.frame(i).map(|f| f.image))
            .collect::<Result<Vec<_>, _>>()?;
        let (w, h) = frames[0].dimensions();
        let raw = f64::from(w * h);
        println!(
            "\n{}: {} frames ({} of {}, every {every}), {w}x{h}, raw {raw:.0} bytes\n",
            sequence.name,
            frames.len(),
            frames.len(),
            sequence.len()
        );
        println!(
            "| codec | setting | bytes/frame | of raw | PSNR dB | SSIM | encode ms | decode ms | DCT without zstd |"
        );
        println!("|---|---|---|---|---|---|---|---|---|");
        let mut rows = Vec::new();
        for &q in &dct_q {
            let dct = measure(Codec::Dct { q }, &frames, "")?;
            let quality = matched_quality(dct.bytes, &frames)?;
            let jpeg_bytes = mean_jpeg_bytes(quality, &frames)?;
            // JPEG cannot always reach the DCT codec's size (quality 1 or 100 is as far as it goes).
            let note = match quality {
                1 if jpeg_bytes > dct.bytes * 1.05 => "smallest JPEG, larger",
                100 if jpeg_bytes < dct.bytes * 0.95 => "largest JPEG, smaller",
                _ => "matched",
            };
            rows.push(dct);
            rows.push(measure(Codec::Jpeg { quality }, &frames, note)?);
        }
        for &quality in &jpeg_quality {
            rows.push(measure(Codec::Jpeg { quality }, &frames, "fixed")?);
        }
        for r in &rows {
            let (name, setting) = match r.codec {
                Codec::Dct { q } => ("DCT", format!("Q={q}")),
                Codec::Jpeg { quality } => ("JPEG", format!("quality {quality} ({})", r.note)),
            };
            println!(
                "| {name} | {setting} | {:.0} | {:.2} % | {:.2} | {:.4} | {:.2} | {:.2} | {} |",
                r.bytes,
                100.0 * r.bytes / raw,
                r.psnr,
                r.ssim,
                r.encode_ms,
                r.decode_ms,
                r.fixed_width_bytes
                    .map_or(String::new(), |b| format!("{b:.0}")),
            );
        }
    }
    Ok(())
}
