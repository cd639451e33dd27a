//! `viewer FILE.mcap`: opens a recording of a run in a window; `--screenshot OUT.png` renders
//! it headlessly on the CPU instead (no display, no GPU).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use viewer::{Headless, RecordingSource, ViewerApp, ViewerSource};

#[derive(Parser)]
#[command(
    about = "The edgeslam2 viewer: a recording of a run (map, trajectory against ground truth, frame, latency, events)"
)]
struct Args {
    /// The recording (`mobile run` writes OUT/run.mcap).
    file: PathBuf,
    /// Render one frame headlessly with the CPU renderer into this PNG and exit.
    #[arg(long)]
    screenshot: Option<PathBuf>,
    /// Screenshot size in pixels, WIDTHxHEIGHT.
    #[arg(long, default_value = "1280x800")]
    size: String,
    /// Time shown in the screenshot (seconds; default: the end of the recording).
    #[arg(long)]
    time: Option<f64>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let source = RecordingSource::open(&args.file)?;
    for warning in &source.data().warnings {
        eprintln!("warning: {warning}");
    }
    let mut app = ViewerApp::new(Box::new(source));
    if let Some(t) = args.time {
        app.set_time(t);
    }
    if let Some(out) = &args.screenshot {
        let (width, height) = parse_size(&args.size)?;
        let mut headless = Headless::new(width, height, 1.0);
        // The first pass lays out and loads textures; the second is the picture.
        headless.frame(|ui| app.ui(ui));
        let (canvas, _) = headless.frame(|ui| app.ui(ui));
        canvas
            .to_image()
            .save(out)
            .with_context(|| format!("writing {}", out.display()))?;
        println!("wrote {}", out.display());
        return Ok(());
    }
    open_window(app)
}

#[cfg(not(feature = "window"))]
fn open_window(_app: ViewerApp) -> Result<()> {
    bail!(
        "this viewer was built without its window: cargo run --release --bin viewer --features window -- FILE.mcap (or --screenshot OUT.png)"
    )
}

#[cfg(feature = "window")]
fn open_window(app: ViewerApp) -> Result<()> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1280.0, 800.0])
            .with_title("edgeslam2 viewer"),
        ..Default::default()
    };
    eframe::run_native(
        "edgeslam2 viewer",
        options,
        Box::new(move |_creation| Ok(Box::new(app))),
    )
    .map_err(|e| {
        anyhow::anyhow!("the viewer window failed: {e} (no display? try --screenshot OUT.png)")
    })
}

fn parse_size(size: &str) -> Result<(usize, usize)> {
    let Some((w, h)) = size.split_once('x') else {
        bail!("--size {size}: expected WIDTHxHEIGHT");
    };
    let (w, h): (usize, usize) = (w.parse()?, h.parse()?);
    if !(64..=8192).contains(&w) || !(64..=8192).contains(&h) {
        bail!("--size {size}: each side must be 64..8192 pixels");
    }
    Ok((w, h))
}
