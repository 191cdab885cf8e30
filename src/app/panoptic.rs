//! `active-pose panoptic ...`: inspection of real Panoptic data files.

use crate::algo::skeleton::{BONES, JOINT_NAMES, JOINTS};
use crate::io::panoptic::{
    BodyFrame, PanopticError, frame_number, load_body_frame, load_body_sequence,
};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Subcommands of `active-pose panoptic`.
#[derive(Debug, clap::Subcommand)]
pub enum PanopticCommand {
    /// Summarise a folder of body3DScene_*.json skeleton frames (or one file).
    Bodies {
        /// A folder of body3DScene_NNNNNNNN.json files (e.g. hdPose3d_stage1_coco19), or
        /// one such file.
        path: PathBuf,
        /// Print the summary as JSON (pretty) instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// Runs an `active-pose panoptic` subcommand, printing to stdout.
pub fn run(cmd: &PanopticCommand) -> anyhow::Result<()> {
    match cmd {
        PanopticCommand::Bodies { path, json } => {
            let summary = summarise(path, &load_frames(path)?);
            let mut out = std::io::stdout().lock();
            let written = if *json {
                serde_json::to_writer_pretty(&mut out, &summary)
                    .map_err(std::io::Error::from)
                    .and_then(|()| writeln!(out))
            } else {
                write_text(&mut out, &summary)
            };
            quiet_broken_pipe(written.and_then(|()| out.flush()))?;
            Ok(())
        }
    }
}

/// Treats a closed stdout (`active-pose panoptic bodies DIR | head`) as success.
fn quiet_broken_pipe(r: std::io::Result<()>) -> std::io::Result<()> {
    match r {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other,
    }
}

/// A folder as a sequence; a single file as a one-frame sequence that must hold a person.
fn load_frames(path: &Path) -> Result<Vec<(Option<u32>, BodyFrame)>, PanopticError> {
    if path.is_dir() {
        return Ok(load_body_sequence(path)?
            .into_iter()
            .map(|(n, f)| (Some(n), f))
            .collect());
    }
    let frame = load_body_frame(path)?;
    if frame.bodies.is_empty() {
        return Err(PanopticError::NoBodies {
            path: path.to_path_buf(),
        });
    }
    Ok(vec![(frame_number(path), frame)])
}

/// What `panoptic bodies` reports.
#[derive(Debug, Serialize)]
struct BodiesSummary {
    /// The folder or file summarised.
    source: String,
    /// Number of frames.
    frames: usize,
    /// First and last frame numbers (None for a single file with another name).
    first_frame: Option<u32>,
    last_frame: Option<u32>,
    /// Frames in which nobody is present.
    frames_without_people: usize,
    /// univTime of the first and last frame, ms, and the span between them.
    time_first_ms: f64,
    time_last_ms: f64,
    time_span_ms: f64,
    /// Person observations (sum over frames of the people present).
    person_frames: usize,
    /// Per joint, in how many person observations it is missing.
    missing_per_joint: Vec<JointMissing>,
    /// Per person id, in increasing id order.
    people: Vec<PersonSummary>,
}

#[derive(Debug, Serialize)]
struct JointMissing {
    joint: &'static str,
    missing: usize,
}

#[derive(Debug, Serialize)]
struct PersonSummary {
    id: i64,
    frames: usize,
    /// Median length of each bone (skeleton::BONES order) over the frames, mm; None if
    /// the bone is never complete.
    median_bone_mm: Vec<BoneLength>,
}

#[derive(Debug, Serialize)]
struct BoneLength {
    bone: String,
    median_mm: Option<f32>,
}

fn summarise(path: &Path, frames: &[(Option<u32>, BodyFrame)]) -> BodiesSummary {
    let mut missing = [0usize; JOINTS];
    let mut bones: BTreeMap<i64, (usize, Vec<Vec<f32>>)> = BTreeMap::new();
    for (_, frame) in frames {
        for body in &frame.bodies {
            for (j, m) in missing.iter_mut().enumerate() {
                if !body.pose.has(j) {
                    *m += 1;
                }
            }
            let entry = bones
                .entry(body.id)
                .or_insert_with(|| (0, vec![Vec::new(); BONES.len()]));
            entry.0 += 1;
            for (lengths, l) in entry.1.iter_mut().zip(body.pose.bone_lengths()) {
                if l.is_finite() {
                    lengths.push(l);
                }
            }
        }
    }
    let time = |f: Option<&(Option<u32>, BodyFrame)>| f.map_or(f64::NAN, |(_, f)| f.univ_time_ms);
    let (time_first_ms, time_last_ms) = (time(frames.first()), time(frames.last()));
    BodiesSummary {
        source: path.display().to_string(),
        frames: frames.len(),
        first_frame: frames.first().and_then(|(n, _)| *n),
        last_frame: frames.last().and_then(|(n, _)| *n),
        frames_without_people: frames.iter().filter(|(_, f)| f.bodies.is_empty()).count(),
        time_first_ms,
        time_last_ms,
        time_span_ms: time_last_ms - time_first_ms,
        person_frames: frames.iter().map(|(_, f)| f.bodies.len()).sum(),
        missing_per_joint: JOINT_NAMES
            .iter()
            .zip(missing)
            .map(|(&joint, missing)| JointMissing { joint, missing })
            .collect(),
        people: bones
            .into_iter()
            .map(|(id, (frames, lengths))| PersonSummary {
                id,
                frames,
                median_bone_mm: BONES
                    .iter()
                    .zip(lengths)
                    .map(|(&(a, b), mut l)| BoneLength {
                        bone: format!("{}-{}", JOINT_NAMES[a], JOINT_NAMES[b]),
                        median_mm: median(&mut l),
                    })
                    .collect(),
            })
            .collect(),
    }
}

/// Median of finite values (mean of the middle two for an even count); None if empty.
fn median(values: &mut [f32]) -> Option<f32> {
    values.sort_by(f32::total_cmp);
    let n = values.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(values[n / 2]),
        _ => Some(0.5 * (values[n / 2 - 1] + values[n / 2])),
    }
}

fn write_text(out: &mut impl Write, s: &BodiesSummary) -> std::io::Result<()> {
    writeln!(out, "source: {}", s.source)?;
    let range = match (s.first_frame, s.last_frame) {
        (Some(a), Some(b)) => format!(" (frame {a} to {b})"),
        _ => String::new(),
    };
    writeln!(
        out,
        "frames: {}{range}, {} without people",
        s.frames, s.frames_without_people
    )?;
    writeln!(
        out,
        "time: {:.3} to {:.3} ms (span {:.3} ms)",
        s.time_first_ms, s.time_last_ms, s.time_span_ms
    )?;
    writeln!(out, "people: {}", s.people.len())?;
    for p in &s.people {
        writeln!(out, "  id {}: {} frames", p.id, p.frames)?;
    }
    writeln!(
        out,
        "missing joints (of {} person-frames):",
        s.person_frames
    )?;
    for m in &s.missing_per_joint {
        writeln!(out, "  {:<12} {}", m.joint, m.missing)?;
    }
    writeln!(out, "median bone lengths (mm):")?;
    write!(out, "  {:<22}", "bone")?;
    for p in &s.people {
        write!(out, " {:>8}", format!("id {}", p.id))?;
    }
    writeln!(out)?;
    for (b, &(a, c)) in BONES.iter().enumerate() {
        write!(
            out,
            "  {:<22}",
            format!("{}-{}", JOINT_NAMES[a], JOINT_NAMES[c])
        )?;
        for p in &s.people {
            match p.median_bone_mm.get(b).and_then(|l| l.median_mm) {
                Some(l) => write!(out, " {l:>8.1}")?,
                None => write!(out, " {:>8}", "-")?,
            }
        }
        writeln!(out)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
    }

    #[test]
    fn single_file_with_nobody_is_an_error_naming_it() {
        let path = std::env::temp_dir().join(format!(
            "active-pose-empty-{}-body3DScene_00000001.json",
            std::process::id()
        ));
        std::fs::write(&path, "{\"univTime\": 1.0, \"bodies\": []}").unwrap();
        let e = run(&PanopticCommand::Bodies {
            path: path.clone(),
            json: false,
        })
        .unwrap_err();
        std::fs::remove_file(&path).unwrap();
        let msg = format!("{e:#}");
        assert!(
            msg.starts_with("no person in ") && msg.contains("active-pose-empty-"),
            "{msg}"
        );
    }
}
