//! `mobile`: the edgeslam2 mobile side.
//!
//! * `mobile` / `mobile run [SPEC]` — run SLAM on a sequence (default: the built-in synthetic
//!   warehouse loop), print the report, write trajectories, report.json and plots to `--out`.
//! * `mobile render SPEC --out DIR` — write a synthetic sequence in the TUM RGB-D layout.
//! * `mobile ate GT EST` — ATE/RPE of a TUM trajectory against a TUM ground truth.

mod direct_tracking;
mod multiprocess;
mod offload;
mod record;
mod sync;

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

/// The spec every command runs when given none.
pub const DEFAULT_SPEC: &str = "synthetic:warehouse-loop";

#[derive(Parser)]
#[command(
    name = "mobile",
    about = "edgeslam2 mobile side: monocular SLAM on a sequence"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Run SLAM on a sequence and report (the default command).
    Run(Box<RunArgs>),
    /// Render a synthetic sequence to a TUM RGB-D folder.
    Render {
        /// e.g. synthetic:warehouse-loop, synthetic:yard-figure8?frames=300
        spec: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// ATE (and RPE) of an estimated TUM trajectory against a TUM ground truth.
    Ate {
        ground_truth: PathBuf,
        estimate: PathBuf,
        /// sim3 (monocular), se3 or none
        #[arg(long, default_value = "sim3")]
        align: String,
        /// Write report.json and plots here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// One role of a multi-process run (started by `run --processes`).
    #[command(hide = true)]
    Role {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

#[derive(Args, Clone)]
struct RunArgs {
    /// Sequence: synthetic:<scene>-<trajectory>[?opts], tum:DIR, euroc:DIR, kitti:DIR, images:DIR,
    /// mcap:FILE (replays a recording)
    spec: Option<String>,
    /// Calibration file (images: required unless the folder has one; tum: overrides the folder's).
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Ground-truth file (kitti poses file or TUM trajectory), instead of the dataset's own.
    #[arg(long)]
    gt: Option<PathBuf>,
    /// Frame rate for image folders without timestamps.
    #[arg(long)]
    fps: Option<f64>,
    /// Only frames START..END of the sequence.
    #[arg(long, value_parser = parse_range)]
    frames: Option<std::ops::Range<usize>>,
    /// ORB features: `N` (features per frame, fixed parameters), `fixed[:N]` or
    /// `adaptive[:N]` (scale factor, levels, count and matching thresholds chosen on the first
    /// frames and held; `adaptive-orb` / `adaptive-match` adapt one part only; README
    /// "Adaptive ORB parameters").
    #[arg(long, value_name = "N|fixed[:N]|adaptive[:N]", value_parser = parse_features)]
    features: Option<FeaturesArg>,
    /// Run each two-view initialisation attempt on the tracking thread instead of a
    /// background thread (the default overlaps it with the next frame's extraction; both give
    /// the same trajectory, bit for bit).
    #[arg(long)]
    inline_init: bool,
    /// Write every local-BA window to DIR (`ba::window` format) for
    /// `BA_WINDOWS=DIR cargo bench -p ba --bench local_window`.
    #[arg(long, value_name = "DIR")]
    dump_ba_windows: Option<PathBuf>,
    /// Smallest parallax (degrees) of the two-view initialisation.
    #[arg(long)]
    init_parallax: Option<f64>,
    /// Largest standard deviation (degrees, for 1 px noise) of the initial pair's translation
    /// direction; a pair above it waits for more baseline. `off` disables the test.
    #[arg(long, value_name = "DEG|off")]
    init_max_direction_std: Option<String>,
    /// Check the initial map against a wider baseline of the next frames and re-initialise when
    /// they disagree (default `on`; `off`, or `SIGMAS,DEG,CONFIRMATIONS`: the disagreement limit in
    /// standard deviations of the wider pair's translation direction and in degrees, and how
    /// many consecutive, ever wider pairs must disagree).
    #[arg(long, value_name = "on|off|SIGMAS,DEG,CONFIRMATIONS")]
    init_check: Option<String>,
    /// Local mapping: sequential (deterministic) or concurrent (its own thread).
    #[arg(long, default_value = "sequential")]
    mode: String,
    /// Output folder.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Record the run as MCAP (Foxglove opens it; `mobile run mcap:FILE` replays it):
    /// FILE, or `off`. Default: OUT/run.mcap.
    #[arg(long, value_name = "FILE|off")]
    record: Option<String>,
    /// Keep every n-th frame's image in the recording (1: all, needed for replay; 0: none).
    #[arg(long, default_value_t = 1, value_name = "N")]
    record_images_every: usize,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// `feature` (ORB tracking with local mapping, the default) or `direct` (photometric
    /// frame-to-keyframe odometry, `crates/direct`; see README "Direct tracker").
    #[arg(long, default_value = "feature", value_parser = ["feature", "direct"])]
    tracking: String,
    /// Send every frame through a codec before tracking (the frame-offload baseline):
    /// `dct:Q` (the adaptive-ORB paper's DCT codec, quantisation step Q >= 1) or `jpeg:QUALITY`
    /// (1..=100). The encoded frames cross the emulated `--link` (default wifi) to a receiver
    /// on loopback and tracking gets what arrived; report.json gets the bytes per frame and
    /// the link's bytes and time per frame under `offload`.
    #[arg(long, value_name = "dct:Q|jpeg:QUALITY")]
    offload_frames: Option<frame_codec::Codec>,
    /// Emulate a smaller core: run under a cgroup CPU quota of FRACTION of one core (e.g.
    /// 0.25): 1 ms of CPU per period of 1/FRACTION ms. With --processes the tracker and local mapping each get it on
    /// their own core (camera and control are not limited); in-process the whole process
    /// does (start the edge separately: `--edge tcp/HOST:PORT`). Needs a cgroup CPU
    /// controller and root. See README "Constrained-core study".
    #[arg(long, value_name = "FRACTION")]
    cpu_budget: Option<runtime::cgroup::CpuBudget>,
    #[command(flatten)]
    processes: multiprocess::ProcessArgs,
    #[command(flatten)]
    sync: sync::SyncArgs,
}

/// `--features`: a mode and an optional count.
#[derive(Clone, Copy, Debug, PartialEq)]
struct FeaturesArg {
    mode: features::FeatureMode,
    count: Option<usize>,
}

fn parse_features(text: &str) -> Result<FeaturesArg, String> {
    let count = |c: &str| {
        c.parse::<usize>()
            .ok()
            .filter(|&n| n > 0)
            .ok_or_else(|| format!("`{c}` is not a feature count"))
    };
    if text.starts_with(|c: char| c.is_ascii_digit()) {
        return Ok(FeaturesArg {
            mode: features::FeatureMode::Fixed,
            count: Some(count(text)?),
        });
    }
    let (mode, n) = match text.split_once(':') {
        Some((m, n)) => (m, Some(count(n)?)),
        None => (text, None),
    };
    Ok(FeaturesArg {
        mode: mode.parse()?,
        count: n,
    })
}

fn parse_range(text: &str) -> Result<std::ops::Range<usize>, String> {
    let (a, b) = text
        .split_once("..")
        .ok_or_else(|| format!("`{text}`: expected START..END"))?;
    let start = a
        .parse()
        .map_err(|_| format!("`{a}` is not a frame index"))?;
    let end = b
        .parse()
        .map_err(|_| format!("`{b}` is not a frame index"))?;
    if start >= end {
        return Err(format!("`{text}`: START must be below END"));
    }
    Ok(start..end)
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        None => {
            // The main job (no subcommand, no sequence): the built-in sequence with the whole
            // system, an edge on loopback and `event` sync (`mobile run` is the device alone).
            let mut args = cli.run;
            if args.spec.is_none()
                && args.sync.edge.is_none()
                && !args.processes.processes
                && args.tracking != "direct"
                && args.offload_frames.is_none()
            {
                args.sync.edge = Some("spawn".into());
            }
            run(args)
        }
        Some(Command::Run(args)) => run(*args),
        Some(Command::Render { spec, out }) => render(&spec, &out),
        Some(Command::Ate {
            ground_truth,
            estimate,
            align,
            out,
        }) => ate(&ground_truth, &estimate, &align, out.as_deref()),
        Some(Command::Role { args }) => multiprocess::role(&args),
    }
}

fn run(args: RunArgs) -> Result<()> {
    if args.tracking == "direct" && args.processes.processes {
        bail!("--tracking direct runs in-process only: drop --processes");
    }
    if args.processes.processes {
        if args.offload_frames.is_some() {
            bail!("--offload-frames with --processes: the offload baseline runs in-process only");
        }
        if args.sync.edge.is_some() {
            if args.sync.loop_closing == "on" {
                bail!(
                    "--processes --edge: loop closing runs in-process only (no correction path back to the local_ba process yet); pass --loop-closing off"
                );
            }
            if args.sync.sync == "periodic" {
                bail!(
                    "--processes --sync periodic: periodic runs local mapping on the edge, the processes deployment runs it on the device; use event, mapit or none (or drop --processes)"
                );
            }
        }
        if args
            .features
            .is_some_and(|f| f.mode != features::FeatureMode::Fixed)
        {
            bail!("--features adaptive with --processes: the search runs in-process only");
        }
        return multiprocess::run(&args);
    }
    // In-process under a budget: this whole process joins the group, and leaves it (the
    // group removed) when `budget_group` drops at the end of the run, on errors too.
    let budget_group = match args.cpu_budget {
        Some(budget) => {
            if args.sync.edge.as_deref() == Some("spawn") {
                bail!(
                    "--cpu-budget with --edge spawn would put the edge under the budget too: start `edge` separately and pass --edge tcp/HOST:PORT"
                );
            }
            let group = runtime::cgroup::CpuCgroup::create("inprocess", budget, false)
                .context("--cpu-budget")?;
            group
                .add_process(std::process::id())
                .context("--cpu-budget: joining the group")?;
            eprintln!(
                "cpu budget: {budget} of a core for this process ({} us per {} us, {})",
                group.quota.quota_us,
                group.quota.period_us,
                group.path().display()
            );
            Some(group)
        }
        None => None,
    };
    let spec = args.spec.as_deref().unwrap_or(DEFAULT_SPEC);
    let options = dataset::SpecOptions {
        calibration: args.calib.clone(),
        ground_truth: args.gt.clone(),
        frame_rate_hz: args.fps,
    };
    let mut sequence =
        dataset::open_spec_with(spec, &options, &[synth::SYNTHETIC, recording::MCAP])
            .with_context(|| format!("opening {spec}"))?;
    if let Some(range) = args.frames.clone() {
        sequence = sequence
            .truncated(range)
            .context("selecting the frame range")?;
    }
    let mut offload = None;
    if let Some(codec) = args.offload_frames {
        if args.sync.edge.is_some() {
            bail!("--offload-frames with --edge: the offload baseline runs without the edge");
        }
        if args.tracking == "direct" && !spec.starts_with("synthetic:") {
            bail!(
                "--tracking direct with --offload-frames: synthetic specs only (the feature pre-pass that gives other specs their depth would send every frame twice)"
            );
        }
        let link = net::LinkProfile::parse(&args.sync.link).context("--link")?;
        let (wrapped, costs) = offload::wrap(sequence, codec, Some(link))?;
        sequence = wrapped;
        offload = Some(costs);
    }
    if args.tracking == "direct" {
        if args.sync.edge.is_some() {
            bail!("--tracking direct has no map to sync: drop --edge");
        }
        let first = args.frames.as_ref().map_or(0, |r| r.start);
        let recorder = record::path(args.record.as_deref(), &args.out)
            .map(|path| record::RunRecorder::create(&path, &sequence, args.record_images_every))
            .transpose()?;
        direct_tracking::run(
            spec,
            first,
            &sequence,
            &args.out,
            recorder,
            offload.as_ref(),
        )?;
        return record_budget(&args.out, budget_group.as_ref());
    }
    let mode: slam::MappingMode = args.mode.parse().map_err(anyhow::Error::msg)?;
    let frame_rate = sequence.frame_rate_hz.unwrap_or(30.0);
    let mut tracker = tracker::TrackerSettings::new(sequence.camera, frame_rate);
    let feature_mode = args
        .features
        .map_or(features::FeatureMode::Fixed, |f| f.mode);
    if let Some(n) = args.features.and_then(|f| f.count) {
        tracker.orb.n_features = n;
    }
    let feature_report = slam::feature_mode::apply(
        feature_mode,
        &sequence,
        &mut tracker,
        &features::AdaptiveOrbSettings::default(),
    )
    .context("--features")?;
    eprintln!("{}", feature_report.summary(&tracker));
    let features_json = feature_report.to_json(&tracker);
    // The attempt overlaps the next frame's extraction; the pipeline places the second
    // keyframe's pose, reported a frame late. Same trajectory as inline.
    tracker.background_init = !args.inline_init;
    if let Some(p) = args.init_parallax {
        tracker.init.min_parallax_deg = p;
    }
    if let Some(limit) = &args.init_max_direction_std {
        tracker.init_gate.max_direction_std_deg = match limit.as_str() {
            "off" => None,
            value => Some(
                value
                    .parse()
                    .with_context(|| format!("--init-max-direction-std {value}"))?,
            ),
        };
    }
    if let Some(check) = &args.init_check {
        tracker.init_check = match check.as_str() {
            "off" => None,
            "on" => Some(tracker::InitCheck::default()),
            value => {
                let fields: Vec<f64> = value
                    .split(',')
                    .map(str::parse)
                    .collect::<Result<_, _>>()
                    .with_context(|| format!("--init-check {value}"))?;
                let [sigmas, min_direction_deg, confirmations] = fields[..] else {
                    bail!("--init-check {value}: expected SIGMAS,DEG,CONFIRMATIONS");
                };
                Some(tracker::InitCheck {
                    sigmas,
                    min_direction_deg,
                    confirmations: confirmations as usize,
                })
            }
        };
    }
    let settings = slam::SlamSettings {
        tracker,
        mapping: local_ba::LocalMappingSettings {
            dump_windows: args.dump_ba_windows.clone(),
            ..local_ba::LocalMappingSettings::default()
        },
        mode,
    };
    if args.sync.edge.is_some() {
        if mode != slam::MappingMode::Sequential {
            bail!("--edge runs the in-process pipeline with sequential local mapping only");
        }
        let recorder = record::path(args.record.as_deref(), &args.out)
            .map(|path| record::RunRecorder::create(&path, &sequence, args.record_images_every))
            .transpose()?;
        sync::run(
            &args.sync, &sequence, settings, &args.out, args.quiet, recorder,
        )?;
        return record_budget(&args.out, budget_group.as_ref());
    }
    eprintln!(
        "{}: {} frames {}x{}, {} features, local mapping {}",
        sequence.name,
        sequence.len(),
        sequence.camera.width,
        sequence.camera.height,
        settings.tracker.orb.n_features,
        args.mode
    );
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(sequence.len() as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames {msg} [{elapsed} < {eta}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let record_path = record::path(args.record.as_deref(), &args.out);
    let mut recorder = record_path
        .as_deref()
        .map(|path| record::RunRecorder::create(path, &sequence, args.record_images_every))
        .transpose()?;
    let (run, errors) =
        slam::run::run_sequence_with_frames(&sequence, settings, |frame, result| {
            if let Some(recorder) = recorder.as_mut() {
                recorder.frame(&sequence, frame, result);
            }
            bar.inc(1);
            bar.set_message(format!(
                "{} {} pts {:.1} ms",
                result.state.as_str(),
                result.tracked_points,
                result.timings.total_ms
            ));
        })
        .context("running SLAM")?;
    bar.finish_and_clear();
    for e in &errors {
        eprintln!("frame {}: {}", e.index, e.error);
    }
    let mut evaluation = slam::run::evaluate(&run, &sequence, &errors, &args.mode);
    evaluation
        .report
        .extra
        .insert("features".into(), features_json);
    if let Some(offload) = &offload {
        evaluation
            .report
            .extra
            .insert("offload".into(), offload.report());
    }
    slam::run::write_outputs(&args.out, &run, &evaluation)
        .with_context(|| format!("writing outputs to {}", args.out.display()))?;
    let recorded = match recorder {
        Some(recorder) => recorder.finish(&run, &errors)?,
        None => None,
    };
    println!("{}", summary(&evaluation));
    if let Some(offload) = &offload {
        println!("{}", offload.summary());
    }
    if let Some(r) = recorded {
        println!("{}", record::summary_line(&r));
    }
    println!("outputs in {}", args.out.display());
    record_budget(&args.out, budget_group.as_ref())
}

/// Adds the budget's group and throttling counters to `OUT/report.json` (`cpu_budget`).
fn record_budget(out: &std::path::Path, group: Option<&runtime::cgroup::CpuCgroup>) -> Result<()> {
    let Some(group) = group else {
        return Ok(());
    };
    let path = out.join("report.json");
    let mut report =
        eval::Report::read_json(&path).with_context(|| format!("reading {}", path.display()))?;
    report.extra.insert("cpu_budget".into(), group.to_json());
    report
        .write_json(&path)
        .with_context(|| format!("writing {}", path.display()))
}

fn summary(evaluation: &slam::run::Evaluation) -> String {
    let r = &evaluation.report;
    let extra = |key: &str| r.extra.get(key).cloned().unwrap_or(serde_json::Value::Null);
    let mut lines = vec![
        format!("sequence            {}", r.sequence),
        format!(
            "frames              {} (tracked {:.1} %, first tracked frame {})",
            r.frames,
            100.0 * r.tracked_fraction,
            extra("first_tracked_frame")
        ),
    ];
    match r.ate_rmse_m {
        Some(ate) => lines.push(format!(
            "ATE RMSE (Sim3)     {ate:.4} m refined, {} m online, {} % of the path",
            fmt_opt(&extra("ate_online_rmse_m"), 4),
            fmt_opt(&extra("ate_percent_of_path"), 3),
        )),
        None => lines.push("ATE RMSE (Sim3)     n/a (no ground truth or too few poses)".into()),
    }
    if let Some(drift) = r.extra.get("scale_drift").filter(|d| !d.is_null()) {
        let label = drift["segments"].as_str().unwrap_or("?");
        let rpe = &r.extra["segments"][label]["translation_error_percent"]["median"];
        lines.push(format!(
            "scale drift         {label} segments: estimated / true length min {} / median {} / max {}; relative error median {} % of the segment",
            fmt_opt(&drift["min"], 3),
            fmt_opt(&drift["median"], 3),
            fmt_opt(&drift["max"], 3),
            fmt_opt(rpe, 2),
        ));
    }
    let l = &r.latency_ms;
    lines.push(format!(
        "tracking latency    mean {:.2} / p50 {:.2} / p95 {:.2} / p99 {:.2} / max {:.2} ms",
        l.mean, l.p50, l.p95, l.p99, l.max
    ));
    lines.push(format!(
        "map                 {} keyframes, {} map points",
        r.keyframes, r.map_points
    ));
    lines.join("\n")
}

fn fmt_opt(value: &serde_json::Value, digits: usize) -> String {
    value
        .as_f64()
        .map_or_else(|| "n/a".to_string(), |v| format!("{v:.digits$}"))
}

fn render(spec: &str, out: &std::path::Path) -> Result<()> {
    let Some(rest) = spec.strip_prefix("synthetic:") else {
        bail!("render takes a synthetic:… spec, got `{spec}`");
    };
    let spec: synth::SyntheticSpec = rest.parse().context("parsing the synthetic spec")?;
    let sequence = synth::SyntheticSequence::new(&spec).context("building the sequence")?;
    let start = std::time::Instant::now();
    sequence
        .write_tum(out)
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{}: {} frames written to {} in {:.2} s (TUM RGB-D layout)",
        sequence.name(),
        sequence.len(),
        out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn ate(
    ground_truth: &std::path::Path,
    estimate: &std::path::Path,
    align: &str,
    out: Option<&std::path::Path>,
) -> Result<()> {
    let alignment = match align {
        "sim3" => eval::Alignment::Sim3,
        "se3" => eval::Alignment::Se3,
        "none" => eval::Alignment::None,
        other => bail!("unknown alignment `{other}` (sim3, se3, none)"),
    };
    let gt = eval::Trajectory::read_tum(ground_truth)?;
    let est = eval::Trajectory::read_tum(estimate)?;
    let result = eval::ate(&est, &gt, alignment)?;
    println!(
        "ATE ({align}) over {} poses: rmse {:.6} m, mean {:.6}, median {:.6}, max {:.6}",
        result.matched, result.rmse, result.mean, result.median, result.max
    );
    if let Ok(rpe) = eval::rpe(&est, &gt, 1, alignment) {
        println!(
            "RPE (1 frame): translation rmse {:.6} m, rotation rmse {:.6} deg",
            rpe.translation.rmse, rpe.rotation_deg.rmse
        );
    }
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)?;
        let aligned = est.transformed(&result.alignment);
        eval::plot::trajectory_top_view(dir.join("trajectory.png"), &aligned, &gt, "ATE")?;
        eval::plot::error_over_time(
            dir.join("ate_over_time.png"),
            &result.stamps,
            &result.errors,
            "ATE over time",
        )?;
        let mut report = eval::Report::new(estimate.display().to_string(), alignment);
        report.frames = est.len() as u64;
        report.ate_rmse_m = Some(result.rmse);
        report.write_json(dir.join("report.json"))?;
        println!("report and plots in {}", dir.display());
    }
    Ok(())
}
