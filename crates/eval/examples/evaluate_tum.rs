//! Evaluates a TUM estimate against TUM ground truth: prints ATE and RPE, writes `report.json`,
//! `trajectory_top.png` and `ate_over_time.png` into an output folder.
//!
//! `cargo run -p eval --release --example evaluate_tum -- GT.tum EST.tum OUT_DIR [sim3|se3|none]`

use std::path::PathBuf;
use std::process::ExitCode;

use eval::{Alignment, Report, Trajectory, ate, plot, rpe};

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [gt_path, est_path, out_dir, rest @ ..] = args.as_slice() else {
        return Err("usage: evaluate_tum GT.tum EST.tum OUT_DIR [sim3|se3|none]".into());
    };
    let alignment: Alignment = match rest.first().map(String::as_str) {
        None | Some("sim3") => Alignment::Sim3,
        Some("se3") => Alignment::Se3,
        Some("none") => Alignment::None,
        Some(other) => return Err(format!("unknown alignment {other:?}").into()),
    };
    let gt = Trajectory::read_tum(gt_path)?;
    let est = Trajectory::read_tum(est_path)?;
    let out = PathBuf::from(out_dir);
    std::fs::create_dir_all(&out)?;

    let result = ate(&est, &gt, alignment)?;
    println!(
        "ATE ({alignment:?}): rmse {:.4} m, mean {:.4}, median {:.4}, max {:.4} over {} poses; scale {:.4}",
        result.rmse, result.mean, result.median, result.max, result.matched, result.alignment.scale
    );
    let relative = rpe(&est, &gt, 1, alignment)?;
    println!(
        "RPE (1 frame): translation rmse {:.4} m, rotation rmse {:.4} deg",
        relative.translation.rmse, relative.rotation_deg.rmse
    );

    let name = PathBuf::from(est_path)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    plot::trajectory_top_view(
        out.join("trajectory_top.png"),
        &est.transformed(&result.alignment),
        &gt,
        &format!(
            "{name}: top view, {alignment:?}-aligned (ATE {:.3} m)",
            result.rmse
        ),
    )?;
    plot::error_over_time(
        out.join("ate_over_time.png"),
        &result.stamps,
        &result.errors,
        &format!("{name}: absolute trajectory error"),
    )?;
    let mut report = Report::new(name, alignment);
    report.frames = est.len() as u64;
    report.tracked_fraction = result.matched as f64 / gt.len().max(1) as f64;
    report.ate_rmse_m = Some(result.rmse);
    report.extra.insert(
        "rpe_translation_rmse_m".into(),
        serde_json::json!(relative.translation.rmse),
    );
    report.write_json(out.join("report.json"))?;
    println!("wrote {}", out.display());
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
