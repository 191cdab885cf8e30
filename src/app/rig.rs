//! `active-pose rig`: the geometry of a camera rig read from a Panoptic calibration
//! file (or the built-in HD rig), as a table or as JSON.

use crate::algo::rig::{CANVAS_AZIMUTH_BINS, Rig, RigSummary};
use crate::io::panoptic::load_calibration;
use anyhow::{Context, bail};
use std::io::Write;
use std::path::PathBuf;

/// Arguments of `active-pose rig`.
#[derive(Debug, clap::Args)]
pub struct RigArgs {
    /// Calibration JSON (`calibration_<seq>.json`); the built-in 31 HD cameras of
    /// 160906_band1 when omitted.
    pub path: Option<PathBuf>,
    /// Camera type to build the rig from (the JSON `type`: hd, vga, kinect-color, ...).
    #[arg(long = "type", value_name = "TYPE", default_value = "hd")]
    pub kind: String,
    /// Print the summary as JSON (pretty) instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The camera rig a command runs on (`--calibration FILE --type TYPE` of every command
/// that uses a rig, and of firmware-sim).
#[derive(Clone, Debug, clap::Args)]
pub struct RigSourceArgs {
    /// Panoptic calibration JSON (`calibration_<seq>.json`) to take the rig from, so
    /// the synthetic world is shot by your rig's cameras (default: the built-in 31 HD
    /// cameras of 160906_band1).
    #[arg(long, value_name = "FILE")]
    pub calibration: Option<PathBuf>,
    /// Camera type of `--calibration` to build the rig from (the JSON `type`: hd, vga,
    /// kinect-color, ...).
    #[arg(long = "type", value_name = "TYPE", default_value = "hd")]
    pub camera_type: String,
}

impl Default for RigSourceArgs {
    fn default() -> Self {
        Self {
            calibration: None,
            camera_type: "hd".into(),
        }
    }
}

impl RigSourceArgs {
    /// The rig: from the calibration file, or the built-in one.
    pub fn rig(&self) -> anyhow::Result<Rig> {
        load_rig(self.calibration.as_deref(), &self.camera_type)
    }
}

/// The rig of the cameras of type `kind` in the calibration file `path`, or the
/// built-in HD rig without one (which has only `hd` cameras). Errors name the file,
/// and the field or camera at fault.
pub fn load_rig(path: Option<&std::path::Path>, kind: &str) -> anyhow::Result<Rig> {
    match path {
        Some(path) => {
            let cams = load_calibration(path)?;
            Rig::from_calibration(&cams, kind)
                .with_context(|| format!("cannot build a rig from {}", path.display()))
        }
        None if kind == "hd" => Ok(Rig::panoptic_hd()),
        None => bail!(
            "the built-in rig has only \"hd\" cameras (asked for \"{kind}\"): give a calibration file"
        ),
    }
}

/// Runs `active-pose rig`: prints the rig summary to stdout.
pub fn run(args: &RigArgs) -> anyhow::Result<()> {
    let (rig, source) = match &args.path {
        Some(path) => {
            let cams = load_calibration(path)?;
            let rig = Rig::from_calibration(&cams, &args.kind)
                .with_context(|| format!("cannot build a rig from {}", path.display()))?;
            (rig, path.display().to_string())
        }
        None if args.kind == "hd" => (Rig::panoptic_hd(), "built-in 160906_band1".to_string()),
        None => bail!(
            "the built-in rig has only \"hd\" cameras (asked for \"{}\"): give a calibration file",
            args.kind
        ),
    };
    let summary = rig.summary();
    let mut out = std::io::stdout().lock();
    let written = if args.json {
        serde_json::to_writer_pretty(&mut out, &summary)
            .map_err(std::io::Error::from)
            .and_then(|()| writeln!(out))
    } else {
        write_table(&mut out, &summary, &args.kind, &source)
    };
    quiet_broken_pipe(written.and_then(|()| out.flush()))?;
    Ok(())
}

/// Treats a closed stdout (`active-pose rig | head`) as success.
fn quiet_broken_pipe(r: std::io::Result<()>) -> std::io::Result<()> {
    match r {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other,
    }
}

fn write_table(
    out: &mut impl Write,
    s: &RigSummary,
    kind: &str,
    source: &str,
) -> std::io::Result<()> {
    let [cx, cy, cz] = s.sphere_centre_mm;
    writeln!(
        out,
        "rig: {} \"{kind}\" cameras from {source}",
        s.camera_count
    )?;
    writeln!(
        out,
        "sphere: centre ({cx:.1}, {cy:.1}, {cz:.1}) mm, radius {:.1} mm (world y down)",
        s.sphere_radius_mm
    )?;
    let [cx, cy, cz] = s.sphere_centre_cm;
    writeln!(
        out,
        "        = centre ({cx:.1}, {cy:.1}, {cz:.1}) cm, radius {:.1} cm",
        s.sphere_radius_mm / 10.0
    )?;
    writeln!(
        out,
        "elevation: {:.1} to {:.1} deg (mean {:.1}, kappa {:.1})",
        s.elevation_min_deg,
        s.elevation_max_deg,
        0.5 * (s.elevation_min_deg + s.elevation_max_deg),
        s.kappa_deg
    )?;
    writeln!(out)?;
    writeln!(
        out,
        "{:<14} {:>10} {:>9} {:>10} {:>12}",
        "camera", "panel/node", "azim_deg", "elev_deg", "distance_mm"
    )?;
    for c in &s.cameras {
        writeln!(
            out,
            "{:<14} {:>10} {:>9.1} {:>10.1} {:>12.1}",
            c.name,
            format!("{}/{}", c.panel, c.node),
            c.azimuth_deg,
            c.elevation_deg,
            c.distance_to_sphere_centre_mm
        )?;
    }
    writeln!(out)?;
    let width = 360.0 / CANVAS_AZIMUTH_BINS as f64;
    writeln!(
        out,
        "cameras per canvas bin (rows: elevation bins, highest first; columns: azimuth bins of {width:.0} deg from -180):"
    )?;
    for row in s.canvas_counts.iter().rev() {
        let cells: Vec<String> = row.iter().map(|n| format!("{n:>2}")).collect();
        writeln!(out, "  {}", cells.join(" "))?;
    }
    Ok(())
}
