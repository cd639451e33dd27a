//! Sequence loaders for the standard dataset layouts.
//!
//! Each loader parses the layout's text files once, at open, and returns a [`Sequence`]: the
//! camera ([`geometry::PinholeCamera`]), one timestamp per frame (seconds), ground truth
//! (`world_from_camera` per frame, `None` where no sample was associated, empty when the dataset
//! has none) and a [`FrameSource`] that decodes frame `i` to 8-bit grey only when asked
//! ([`Sequence::frame`], [`Sequence::frames`]). Errors ([`DatasetError`]) name the file and line.
//!
//! | spec | layout | calibration | ground truth |
//! |---|---|---|---|
//! | `tum:DIR` | `rgb.txt`, `rgb/` | `camera.yaml`, `calib.yaml` or `calibration.toml` in DIR, or `calibration` | `groundtruth.txt` if present, associated as TUM's `associate.py` (nearest, < 0.02 s, one-to-one) |
//! | `euroc:DIR` | `DIR/mav0/cam0/{data.csv, data/}` (DIR may be `mav0`) | `cam0/sensor.yaml` | `state_groundtruth_estimate0/data.csv` if present (nearest, < 2.5 ms), times `T_BS` |
//! | `kitti:DIR` | `DIR = sequences/XX/{image_0/, times.txt}` | `calib.txt` row `P0` | `../../poses/XX.txt` if present, or `ground_truth` |
//! | `images:DIR` | image files, natural name order | `calibration`, else a calibration file in DIR | none |
//!
//! [`open_spec`] takes `KIND:PATH` plus [`SpecOptions`] (`calibration`, `ground_truth`,
//! `frame_rate_hz`); an option that does not apply to the kind is an error, not ignored. Kinds
//! defined by crates that depend on this one (e.g. `synthetic:`) are passed to
//! [`open_spec_with`] as [`SpecKind`]s.
//! Examples: `kitti:../shared/datasets/kitti-07-first160/sequences/07`,
//! `tum:/data/rgbd_dataset_freiburg1_xyz` with `calibration = Some("fr1.yaml")`.
//!
//! Timestamps are kept as the dataset writes them. ICL-NUIM's TUM-format files use the frame
//! index as the stamp (0, 1, 2, ... at 30 Hz): the stamps stay indices (not divided by the fps),
//! because evaluation matches estimated and ground-truth poses by those same stamps. For a folder
//! of images, all-numeric file stems are the stamps (nanoseconds above 10¹², else seconds);
//! otherwise stamp `i` is `i / frame_rate_hz`.
//!
//! Colour images become grey with the BT.601 weights, as OpenCV's `cvtColor` does.
//! [`shared_datasets_dir`] finds the real benchmark data that tests across the workspace use;
//! [`shared_dataset_for_test`] skips with a message (or fails, under `EDGESLAM2_REQUIRE_DATA=1`).

mod associate;
mod error;
mod euroc;
mod images;
mod kitti;
mod opencv_yaml;
mod sequence;
mod text;
mod tum;

use std::path::{Path, PathBuf};

pub use associate::{TUM_MAX_DIFFERENCE_S, associate};
pub use error::DatasetError;
pub use euroc::EUROC_MAX_DIFFERENCE_NS;
pub use images::{
    IMAGE_EXTENSIONS, ImageFiles, NANOSECOND_STEM_THRESHOLD, decode_grey, image_size, list_images,
    natural_cmp, to_grey,
};
pub use kitti::{KITTI_FRAME_RATE_HZ, read_kitti_poses};
pub use sequence::{Frame, FrameSource, Sequence};
pub use tum::read_tum_trajectory;

/// Calibration files looked for in a TUM or image folder, in this order.
pub const CALIBRATION_FILE_NAMES: &[&str] = &["camera.yaml", "calib.yaml", "calibration.toml"];

/// The first of [`CALIBRATION_FILE_NAMES`] present in `dir`.
pub fn find_calibration(dir: &Path) -> Result<PathBuf, DatasetError> {
    CALIBRATION_FILE_NAMES
        .iter()
        .map(|name| dir.join(name))
        .find(|path| path.is_file())
        .ok_or_else(|| DatasetError::NoCalibration {
            dir: dir.to_path_buf(),
            tried: CALIBRATION_FILE_NAMES.join(", "),
        })
}

/// Opens a TUM RGB-D folder, with its calibration file found in the folder.
pub fn open_tum(path: impl AsRef<Path>) -> Result<Sequence, DatasetError> {
    tum::open(path.as_ref(), None, None)
}

/// Opens a TUM RGB-D folder with an explicit calibration file.
pub fn open_tum_with_calibration(
    path: impl AsRef<Path>,
    calibration: impl AsRef<Path>,
) -> Result<Sequence, DatasetError> {
    tum::open(path.as_ref(), Some(calibration.as_ref()), None)
}

/// Opens a EuRoC MAV recording (camera 0): the folder containing `mav0/`, or `mav0/` itself.
pub fn open_euroc(path: impl AsRef<Path>) -> Result<Sequence, DatasetError> {
    euroc::open(path.as_ref())
}

/// Opens a KITTI odometry sequence folder (`sequences/XX`). Ground truth comes from `gt` when
/// given, else from `../../poses/XX.txt` when that exists.
pub fn open_kitti(path: impl AsRef<Path>, gt: Option<&Path>) -> Result<Sequence, DatasetError> {
    kitti::open(path.as_ref(), gt)
}

/// Opens a folder of images (see the crate docs for how timestamps are chosen).
/// `frame_rate_hz` overrides the calibration file's `fps`.
pub fn open_images(
    path: impl AsRef<Path>,
    calibration: &Path,
    frame_rate_hz: Option<f64>,
) -> Result<Sequence, DatasetError> {
    images::open(path.as_ref(), calibration, frame_rate_hz)
}

/// Options for [`open_spec`]; each applies only to some kinds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SpecOptions {
    /// `tum`: instead of the folder's calibration file; `images`: the calibration (else one from
    /// the folder).
    pub calibration: Option<PathBuf>,
    /// `kitti`: instead of `../../poses/XX.txt`; `tum`: instead of `groundtruth.txt`.
    pub ground_truth: Option<PathBuf>,
    /// `images`: frame rate for timestamps when file names are not numbers.
    pub frame_rate_hz: Option<f64>,
}

/// The kinds [`open_spec`] understands (also listed in its error for an unknown kind).
pub const KNOWN_KINDS: &[&str] = &["tum", "euroc", "kitti", "images"];

/// A sequence kind supplied from outside this crate, for [`open_spec_with`]: a crate that depends
/// on this one (a generator making [`Sequence`]s) cannot be an arm of [`open_spec`] without a
/// dependency cycle. `open` gets the text after `KIND:`.
#[derive(Debug, Clone, Copy)]
pub struct SpecKind {
    pub name: &'static str,
    pub open: fn(rest: &str, options: &SpecOptions) -> Result<Sequence, DatasetError>,
}

/// Opens `KIND:PATH` (see the crate docs).
pub fn open_spec(spec: &str, options: &SpecOptions) -> Result<Sequence, DatasetError> {
    open_spec_with(spec, options, &[])
}

/// [`open_spec`], also accepting the kinds in `extra` (built-in kinds take precedence).
pub fn open_spec_with(
    spec: &str,
    options: &SpecOptions,
    extra: &[SpecKind],
) -> Result<Sequence, DatasetError> {
    let known = || {
        let extra_names = extra.iter().map(|k| k.name);
        let names: Vec<&str> = KNOWN_KINDS.iter().copied().chain(extra_names).collect();
        names.join(", ")
    };
    let bad = |why: String| DatasetError::BadSpec {
        spec: spec.to_string(),
        why,
    };
    let Some((kind, rest)) = spec.split_once(':') else {
        return Err(bad(format!(
            "expected KIND:PATH with KIND one of {}",
            known()
        )));
    };
    if rest.is_empty() {
        return Err(bad("the path after `:` is empty".to_string()));
    }
    let path = Path::new(rest);
    // Options a kind does not use are refused, so a misplaced flag is not silently dropped.
    let only = |allowed: &[&str]| -> Result<(), DatasetError> {
        let given = [
            ("calibration", options.calibration.is_some()),
            ("ground_truth", options.ground_truth.is_some()),
            ("frame_rate_hz", options.frame_rate_hz.is_some()),
        ];
        match given
            .iter()
            .find(|(name, set)| *set && !allowed.contains(name))
        {
            Some((name, _)) => Err(bad(format!("option `{name}` does not apply to `{kind}`"))),
            None => Ok(()),
        }
    };
    match kind {
        "tum" => {
            only(&["calibration", "ground_truth"])?;
            tum::open(
                path,
                options.calibration.as_deref(),
                options.ground_truth.as_deref(),
            )
        }
        "euroc" => {
            only(&[])?;
            euroc::open(path)
        }
        "kitti" => {
            only(&["ground_truth"])?;
            kitti::open(path, options.ground_truth.as_deref())
        }
        "images" => {
            only(&["calibration", "frame_rate_hz"])?;
            let calibration = match &options.calibration {
                Some(path) => path.clone(),
                None => find_calibration(path)?,
            };
            images::open(path, &calibration, options.frame_rate_hz)
        }
        _ => match extra.iter().find(|k| k.name == kind) {
            Some(extra_kind) => (extra_kind.open)(rest, options),
            None => Err(DatasetError::UnknownKind {
                spec: spec.to_string(),
                kind: kind.to_string(),
                known: known(),
            }),
        },
    }
}

/// Environment variable that points at the shared benchmark data.
pub const DATA_DIR_VARIABLE: &str = "EDGESLAM2_DATA";

/// The shared benchmark data folder: `$EDGESLAM2_DATA` when set (as is, existing or not), else
/// `<workspace root>/../shared/datasets` (workspace root as compiled), else `shared/datasets`
/// under the current directory or one of its ancestors; `None` when there is none.
pub fn shared_datasets_dir() -> Option<PathBuf> {
    if let Some(value) = std::env::var_os(DATA_DIR_VARIABLE)
        && !value.is_empty()
    {
        return Some(PathBuf::from(value));
    }
    let compiled = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/datasets");
    if compiled.is_dir() {
        return Some(compiled);
    }
    let cwd = std::env::current_dir().ok()?;
    cwd.ancestors()
        .map(|dir| dir.join("shared/datasets"))
        .find(|dir| dir.is_dir())
}

/// `shared_datasets_dir()/name` when that folder exists.
pub fn shared_dataset(name: &str) -> Option<PathBuf> {
    shared_datasets_dir()
        .map(|dir| dir.join(name))
        .filter(|dir| dir.is_dir())
}

/// Environment variable that makes a missing shared dataset a test failure (CI sets it to `1`).
pub const REQUIRE_DATA_VARIABLE: &str = "EDGESLAM2_REQUIRE_DATA";

/// For tests: [`shared_dataset`], or `None` after printing why the caller should skip.
///
/// # Panics
/// When `EDGESLAM2_REQUIRE_DATA=1` and the folder is absent, so that in CI a broken path fails
/// instead of turning into a silent skip.
pub fn shared_dataset_for_test(name: &str) -> Option<PathBuf> {
    if let Some(dir) = shared_dataset(name) {
        return Some(dir);
    }
    let looked_in = shared_datasets_dir().map_or_else(
        || "no shared datasets folder found".to_string(),
        |dir| dir.display().to_string(),
    );
    if std::env::var(REQUIRE_DATA_VARIABLE).is_ok_and(|v| v == "1") {
        panic!("{REQUIRE_DATA_VARIABLE}=1 but shared dataset `{name}` is absent ({looked_in})");
    }
    eprintln!(
        "SKIPPED: shared dataset `{name}` not found ({looked_in}; set {DATA_DIR_VARIABLE}); \
         set {REQUIRE_DATA_VARIABLE}=1 to make this a failure"
    );
    None
}
