//! `holorig calibrate detect IMAGE`: find the calibration target in one colour image and print
//! its corners (id, pixel) and its pose in that camera; `holorig calibrate --source ...`: the
//! whole rig's extrinsics (see `rig_calib`).

use anyhow::{Context, bail};
use holorig_charuco::intrinsics::read_intrinsics;
use holorig_charuco::{BoardDetector, BoardSpec, Dictionary, GreyImage, OpencvDetector, Target};
use serde_json::json;
use std::path::PathBuf;

/// `calibrate`: either a subcommand, or the rig calibration's flags.
#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CalibrateArgs {
    /// A single-image tool.
    #[command(subcommand)]
    pub what: Option<CalibrateCommand>,
    /// The rig calibration.
    #[command(flatten)]
    pub rig: RigArgs,
}

/// `calibrate` subcommands.
#[derive(clap::Subcommand)]
pub enum CalibrateCommand {
    /// Detect the target in one image (JPEG or PNG, colour or 16-bit IR) and print its corners
    /// and pose.
    Detect(DetectArgs),
}

/// Arguments of `calibrate detect`.
#[derive(clap::Args)]
pub struct DetectArgs {
    /// The image: a colour frame (JPEG, or PNG of 8 or 16 bits) or an IR frame (16-bit grey
    /// PNG; with an Azure Kinect calibration its size picks the depth camera's intrinsics).
    pub image: PathBuf,
    /// The target's board file (TOML, see config/boards/cuboid.toml); or give one planar board
    /// by --squares, --square-size, --marker-size and --dictionary.
    #[arg(long, conflicts_with_all = ["squares", "square_size", "marker_size", "dictionary"])]
    pub board: Option<PathBuf>,
    /// Squares of a planar board, COLSxROWS.
    #[arg(long)]
    pub squares: Option<String>,
    /// Square edge of a planar board, metres.
    #[arg(long)]
    pub square_size: Option<f64>,
    /// Marker edge of a planar board, metres.
    #[arg(long)]
    pub marker_size: Option<f64>,
    /// Marker dictionary of a planar board, by OpenCV's name (e.g. DICT_5X5_250).
    #[arg(long)]
    pub dictionary: Option<String>,
    /// The camera's intrinsics: an Azure Kinect calibration (.json) or an OpenCV YAML/XML file
    /// (camera_matrix or K; distortion_coefficients, dist or D).
    #[arg(long)]
    pub intrinsics: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

fn target(args: &DetectArgs) -> anyhow::Result<Target> {
    if let Some(path) = &args.board {
        return Ok(Target::from_file(path)?);
    }
    let (Some(squares), Some(square), Some(marker), Some(dict)) = (
        &args.squares,
        args.square_size,
        args.marker_size,
        &args.dictionary,
    ) else {
        bail!(
            "give the target: --board FILE, or all of --squares, --square-size, --marker-size and --dictionary"
        );
    };
    let parsed = squares
        .split_once(['x', 'X'])
        .and_then(|(a, b)| Some([a.trim().parse().ok()?, b.trim().parse().ok()?]));
    let Some(squares) = parsed else {
        bail!("--squares {squares:?}: expected COLSxROWS, e.g. 14x9");
    };
    let dictionary = Dictionary::parse(dict).with_context(|| {
        let names: Vec<_> = Dictionary::ALL.iter().map(|d| d.name()).collect();
        format!(
            "--dictionary {dict:?}: unknown; expected one of {}",
            names.join(", ")
        )
    })?;
    Ok(Target::planar(
        BoardSpec {
            squares,
            square_size_m: square,
            marker_size_m: marker,
            dictionary,
            first_marker_id: 0,
        },
        "flags",
    )?)
}

/// Run `calibrate`.
pub fn run(args: &CalibrateArgs) -> anyhow::Result<()> {
    match &args.what {
        Some(CalibrateCommand::Detect(d)) => detect(d),
        None => Ok(holorig_calibrate::run(&args.rig.job())?),
    }
}

fn detect(args: &DetectArgs) -> anyhow::Result<()> {
    let target = target(args)?;
    let image = GreyImage::read(&args.image)?;
    let k = read_intrinsics(&args.intrinsics, image.width, image.height)?;
    let detector = OpencvDetector::new(target)?;
    let det = detector
        .detect(&image, &k)
        .with_context(|| format!("{}: detection failed", args.image.display()))?;
    if det.corners.is_empty() {
        bail!(
            "{}: no board corner found ({} markers decoded)",
            args.image.display(),
            det.markers
        );
    }
    let pose = det.pose.as_ref();
    if args.json {
        let corners: Vec<_> = det
            .corners
            .iter()
            .map(|c| json!({"id": c.id, "pixel": c.pixel}))
            .collect();
        let pose = pose.map(|p| {
            json!({
                "rotation_row_major": p.target_to_camera.rotation_row_major(),
                "translation_m": p.target_to_camera.translation_m.to_array(),
                "reprojection_rms_px": p.rms_px,
            })
        });
        let out = json!({
            "image": args.image.display().to_string(),
            "markers": det.markers,
            "corners": corners,
            "pose": pose,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{}: {} markers, {} corners",
        args.image.display(),
        det.markers,
        det.corners.len()
    );
    println!("{:>6} {:>10} {:>10}", "id", "u px", "v px");
    for c in &det.corners {
        println!("{:>6} {:>10.3} {:>10.3}", c.id, c.pixel[0], c.pixel[1]);
    }
    match pose {
        Some(p) => {
            let r = p.target_to_camera.rotation_row_major();
            let t = p.target_to_camera.translation_m.to_array();
            println!("target to camera: rotation (row-major), translation (m)");
            crate::inspect::print_transform(&r, &t);
            println!("reprojection RMS {:.3} px", p.rms_px);
        }
        None => println!("pose: too few corners"),
    }
    Ok(())
}

/// Arguments of `calibrate --source ...`.
#[derive(clap::Args, Debug)]
pub struct RigArgs {
    /// Where the capture sets come from: `sim` (the synthetic rig), `files DIR` (a capture
    /// directory as --save-captures writes it), `recording FILE...` or `devices`.
    #[arg(long, num_args = 1.., value_name = "SOURCE", required = true)]
    pub source: Vec<String>,
    /// The target's board file (TOML, e.g. config/boards/cuboid.toml); with --markerless or
    /// --markerless-from only for `--source sim`: it then films this target box instead of
    /// its textured scene box.
    #[arg(long, required_unless_present_any = ["markerless_from", "markerless"])]
    pub board: Option<PathBuf>,
    /// The extrinsics file to write (TOML).
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Directory for report.md, report.json, before.png and after.png.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Fewest lifted corners a camera must see.
    #[arg(long, default_value_t = 12)]
    pub min_corners: usize,
    /// Capture sets to take; each corner's 3D point is averaged over them.
    #[arg(long, default_value_t = 1)]
    pub frames: usize,
    /// Also write the capture sets to this directory (readable by `--source files`).
    #[arg(long)]
    pub save_captures: Option<PathBuf>,
    /// Seed of the synthetic rig (sim source).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Hold out one corner id in this many for the held-out check (0: no check).
    #[arg(long, default_value_t = 5)]
    pub hold_out_every: u32,
    /// Re-calibrate from the scene alone (geometry and colour of what the cameras see, no
    /// target needed), starting from these extrinsics and the depth corrections they hold
    /// (as a marker calibration writes them); one capture set.
    #[arg(long, value_name = "EXTRINSICS.toml", conflicts_with = "markerless")]
    pub markerless_from: Option<PathBuf>,
    /// Calibrate from the scene alone with no earlier extrinsics (no target needed in view):
    /// colour features matched between every pair of cameras and lifted through the depth,
    /// a RANSAC fit per pair chained from camera 0, then the refinement by geometry and
    /// colour; the depth is not corrected (a marker calibration measures that). One capture
    /// set.
    #[arg(long)]
    pub markerless: bool,
}

impl RigArgs {
    /// The calibration these options ask for.
    fn job(&self) -> holorig_calibrate::Job {
        holorig_calibrate::Job {
            source: self.source.clone(),
            board: self.board.clone(),
            out: self.out.clone(),
            report: self.report.clone(),
            min_corners: self.min_corners,
            frames: self.frames,
            save_captures: self.save_captures.clone(),
            seed: self.seed,
            hold_out_every: self.hold_out_every,
            markerless: match (&self.markerless_from, self.markerless) {
                (Some(file), _) => Some(holorig_calibrate::MarkerlessStart::From(file.clone())),
                (None, true) => Some(holorig_calibrate::MarkerlessStart::Features),
                (None, false) => None,
            },
        }
    }
}
