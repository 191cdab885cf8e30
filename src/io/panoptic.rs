//! Loading of real CMU Panoptic Studio files, as published: the rig calibration
//! `calibration_<seq>.json` and the 3D skeleton frames
//! `hdPose3d_stage1_coco19/body3DScene_<frame>.json`.
//!
//! The files are in centimetres in the Panoptic world frame (y points down, floor at
//! y ≈ 0). Everything returned here is in **millimetres** in the same axes.
//!
//! Every file is validated: a bad file gives a [`PanopticError`] that names the file,
//! the field (a JSON path such as `cameras[3].R`) and what is wrong with it. No input
//! makes these functions panic.
//!
//! ```
//! use active_pose::io::panoptic::parse_body_frame;
//! use std::path::Path;
//!
//! let text = r#"{"univTime": 47896.6, "bodies": []}"#;
//! let frame = parse_body_frame(text, Path::new("body3DScene_00000001.json"))?;
//! assert!(frame.bodies.is_empty());
//! # Ok::<(), active_pose::io::panoptic::PanopticError>(())
//! ```

use crate::algo::skeleton::{JOINTS, Pose};
use nalgebra::{Matrix3, Vector3};
use serde_json::{Map, Value};
use std::fmt::Display;
use std::path::{Path, PathBuf};

/// Millimetres per centimetre: Panoptic files are in cm, the library works in mm.
pub const MM_PER_CM: f64 = 10.0;

/// Number of joints of the coco19 body format of the skeleton files.
pub const COCO19_JOINTS: usize = 19;

/// Numbers per joint in `joints19`: x, y, z (cm) and a confidence (negative = missing).
const VALUES_PER_JOINT: usize = 4;

/// Prefix of the skeleton frame file names.
const FRAME_PREFIX: &str = "body3DScene_";

/// Tolerance of the rotation checks: max |R R^T - I| entry and |det R - 1|.
const ROTATION_TOLERANCE: f64 = 1e-3;

/// Tolerance of the exact-zero / exact-one entries of the intrinsic matrix K.
const INTRINSICS_TOLERANCE: f64 = 1e-9;

/// Why a Panoptic file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum PanopticError {
    /// The file or directory could not be read (missing, unreadable, not UTF-8 text...).
    #[error("cannot read {}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not valid JSON (truncated, a `NaN` token, a stray comma...).
    #[error("{}:{line}:{column}: invalid JSON: {message}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// Line of the error, 1-based (serde_json's).
        line: usize,
        /// Column of the error, 1-based (serde_json's).
        column: usize,
        /// What the JSON parser found wrong.
        message: String,
    },
    /// A field is missing, has the wrong type or holds a value that is not valid.
    #[error("{}: field `{field}`: {problem}", path.display())]
    Field {
        /// The file.
        path: PathBuf,
        /// JSON path of the field, e.g. `cameras[3].R` or `bodies[0].joints19`.
        field: String,
        /// What is wrong and what was expected.
        problem: String,
    },
    /// No person in the file or in any frame of the directory.
    #[error("no person in {}", path.display())]
    NoBodies {
        /// The file or directory.
        path: PathBuf,
    },
    /// The directory holds no `body3DScene_<frame>.json` file.
    #[error("no body3DScene_<frame>.json file in {}", path.display())]
    NoFrames {
        /// The directory.
        path: PathBuf,
    },
    /// A `body3DScene_*.json` file name whose frame part is not a number that fits u32.
    #[error(
        "{}: file name is not body3DScene_<frame number>.json (frame number: decimal digits, at most {})",
        path.display(),
        u32::MAX
    )]
    FrameName {
        /// The file.
        path: PathBuf,
    },
    /// Two files of the directory name the same frame (e.g. `_7.json` and `_007.json`).
    #[error("{} and {} are both frame {frame}", first.display(), second.display())]
    DuplicateFrame {
        /// The frame number.
        frame: u32,
        /// The first file.
        first: PathBuf,
        /// The second file.
        second: PathBuf,
    },
}

/// One camera of a Panoptic calibration file, in millimetres.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibratedCamera {
    /// Camera name, `PP_NN` (panel, node), e.g. `00_03`.
    pub name: String,
    /// Camera type (JSON `type`): `hd`, `vga`, `kinect-color`, ...
    pub kind: String,
    /// Panel number (JSON `panel`, or the `PP` of the name when absent).
    pub panel: u32,
    /// Node number within the panel (JSON `node`, or the `NN` of the name when absent).
    pub node: u32,
    /// Image width in pixels (> 0).
    pub width: u32,
    /// Image height in pixels (> 0).
    pub height: u32,
    /// Intrinsic matrix (pixels): upper triangular, positive focal lengths, last row
    /// (0, 0, 1).
    pub k: Matrix3<f64>,
    /// Distortion coefficients, OpenCV order k1, k2, p1, p2, k3.
    pub dist: [f64; 5],
    /// Rotation world -> camera (a proper rotation, det +1).
    pub r: Matrix3<f64>,
    /// Translation world -> camera in mm: `p_cam = R p_world + t`.
    pub t_mm: Vector3<f64>,
}

/// One person of a skeleton frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    /// The person's id (JSON `id`), stable across the frames of a sequence.
    pub id: i64,
    /// Joints 0..14 of coco19 in mm, world frame; NaN where the confidence is negative.
    pub pose: Pose,
    /// The file's confidence of each joint of `pose`, as written (negative = missing).
    pub confidence: [f32; JOINTS],
}

/// One skeleton frame: every person at one instant.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyFrame {
    /// Universal time of the frame in milliseconds (JSON `univTime`).
    pub univ_time_ms: f64,
    /// The people in the frame; empty when nobody is there (legal in the format).
    pub bodies: Vec<Body>,
}

/// Reads a Panoptic calibration file (`calibration_<seq>.json`); see
/// [`parse_calibration`].
pub fn load_calibration(path: &Path) -> Result<Vec<CalibratedCamera>, PanopticError> {
    parse_calibration(&read(path)?, path)
}

/// Parses the text of a Panoptic calibration file; `origin` names it in errors.
///
/// Accepts every camera type. Rules beyond the obvious types:
/// - `panel` / `node` may be absent: they are then taken from a name `PP_NN`;
/// - `t` may be a 3x1 nested list `[[x], [y], [z]]` or a flat `[x, y, z]` (cm);
/// - `distCoef` has 5 values (k1, k2, p1, p2, k3) or 4 (k1, k2, p1, p2: OpenCV's
///   four-coefficient model, k3 = 0);
/// - `K` is upper triangular with positive focal lengths and a last row (0, 0, 1);
/// - `R` is orthonormal (max |R R^T - I| entry < 1e-3) with det ≈ +1 (no reflection);
/// - `resolution` is `[width, height]`, positive integers;
/// - the `cameras` list is not empty.
pub fn parse_calibration(
    text: &str,
    origin: &Path,
) -> Result<Vec<CalibratedCamera>, PanopticError> {
    let root = parse_json(text, origin)?;
    let top = Ctx::new(origin, String::new());
    let obj = top.object(&root, "(top level)")?;
    let cameras = top.array(obj, "cameras")?;
    if cameras.is_empty() {
        return Err(top.err("cameras", "empty list: the file has no camera"));
    }
    cameras
        .iter()
        .enumerate()
        .map(|(i, v)| parse_camera(origin, i, v))
        .collect()
}

/// Reads one skeleton frame file (`body3DScene_<frame>.json`); see [`parse_body_frame`].
pub fn load_body_frame(path: &Path) -> Result<BodyFrame, PanopticError> {
    parse_body_frame(&read(path)?, path)
}

/// Parses the text of one skeleton frame file; `origin` names it in errors.
///
/// `univTime` (ms) and `bodies` are required. Each body has an integer `id` (unique in
/// the frame) and `joints19`: exactly 19 x 4 numbers (x, y, z in cm, confidence).
/// Joints 0..14 are kept, converted to mm; a joint whose confidence is negative is
/// missing (NaN), a confidence of zero is kept as present. An empty `bodies` list is a
/// frame with nobody and parses to an empty `Vec`.
pub fn parse_body_frame(text: &str, origin: &Path) -> Result<BodyFrame, PanopticError> {
    let root = parse_json(text, origin)?;
    let top = Ctx::new(origin, String::new());
    let obj = top.object(&root, "(top level)")?;
    let univ_time_ms = top.number(top.get(obj, "univTime")?, "univTime")?;
    let list = top.array(obj, "bodies")?;
    let mut bodies: Vec<Body> = Vec::with_capacity(list.len());
    for (i, v) in list.iter().enumerate() {
        let body = parse_body(origin, i, v)?;
        if let Some(j) = bodies.iter().position(|b| b.id == body.id) {
            return Err(Ctx::new(origin, format!("bodies[{i}]")).err(
                "id",
                format!("id {} is already used by bodies[{j}]", body.id),
            ));
        }
        bodies.push(body);
    }
    Ok(BodyFrame {
        univ_time_ms,
        bodies,
    })
}

/// The frame number of a skeleton file named `body3DScene_<digits>.json`, or None for
/// any other name (or digits that do not fit u32).
pub fn frame_number(path: &Path) -> Option<u32> {
    match classify_frame_file(path) {
        FrameFile::Frame(n) => Some(n),
        FrameFile::BadNumber | FrameFile::Other => None,
    }
}

/// Reads every `body3DScene_<frame>.json` of a directory (other files are ignored),
/// sorted by frame number.
///
/// Errors: the directory cannot be read, holds no frame file ([`PanopticError::NoFrames`]),
/// a frame file name has a bad number, two files are the same frame, any frame is
/// invalid, or no frame has any person ([`PanopticError::NoBodies`]). Frames with
/// nobody are kept (with an empty `bodies`).
pub fn load_body_sequence(dir: &Path) -> Result<Vec<(u32, BodyFrame)>, PanopticError> {
    let io = |source| PanopticError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut files: Vec<(u32, PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        match classify_frame_file(&path) {
            FrameFile::Frame(n) => files.push((n, path)),
            FrameFile::BadNumber => return Err(PanopticError::FrameName { path }),
            FrameFile::Other => {}
        }
    }
    if files.is_empty() {
        return Err(PanopticError::NoFrames {
            path: dir.to_path_buf(),
        });
    }
    files.sort();
    if let Some(w) = files.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(PanopticError::DuplicateFrame {
            frame: w[0].0,
            first: w[0].1.clone(),
            second: w[1].1.clone(),
        });
    }
    let frames = files
        .into_iter()
        .map(|(n, path)| load_body_frame(&path).map(|f| (n, f)))
        .collect::<Result<Vec<_>, _>>()?;
    if frames.iter().all(|(_, f)| f.bodies.is_empty()) {
        return Err(PanopticError::NoBodies {
            path: dir.to_path_buf(),
        });
    }
    Ok(frames)
}

/// What a directory entry is, judged by its name.
enum FrameFile {
    /// `body3DScene_<n>.json` with n fitting u32.
    Frame(u32),
    /// `body3DScene_<something>.json` where something is not such a number.
    BadNumber,
    /// Any other name.
    Other,
}

fn classify_frame_file(path: &Path) -> FrameFile {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
        return FrameFile::Other;
    };
    let Some(middle) = name
        .strip_prefix(FRAME_PREFIX)
        .and_then(|rest| rest.strip_suffix(".json"))
    else {
        return FrameFile::Other;
    };
    if middle.is_empty() || !middle.bytes().all(|b| b.is_ascii_digit()) {
        return FrameFile::BadNumber;
    }
    middle
        .parse()
        .map_or(FrameFile::BadNumber, FrameFile::Frame)
}

fn read(path: &Path) -> Result<String, PanopticError> {
    std::fs::read_to_string(path).map_err(|source| PanopticError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn parse_json(text: &str, origin: &Path) -> Result<Value, PanopticError> {
    serde_json::from_str(text).map_err(|e| {
        let full = e.to_string();
        let position = format!(" at line {} column {}", e.line(), e.column());
        PanopticError::Json {
            path: origin.to_path_buf(),
            line: e.line(),
            column: e.column(),
            message: full.strip_suffix(&position).unwrap_or(&full).to_string(),
        }
    })
}

fn parse_camera(origin: &Path, i: usize, v: &Value) -> Result<CalibratedCamera, PanopticError> {
    let mut c = Ctx::new(origin, format!("cameras[{i}]"));
    let obj = c.object(v, "")?;
    let name = c.string(obj, "name")?;
    c.label = Some(format!("camera \"{name}\""));
    let kind = c.string(obj, "type")?;

    let from_name = panel_node_from_name(&name);
    let panel = c.id_field(obj, "panel", from_name.map(|(p, _)| p), &name)?;
    let node = c.id_field(obj, "node", from_name.map(|(_, n)| n), &name)?;

    let resolution = c.numbers(obj, "resolution", &[2])?;
    let width = c.pixels(resolution[0], "resolution", "width")?;
    let height = c.pixels(resolution[1], "resolution", "height")?;

    let k = c.matrix3(obj, "K")?;
    check_intrinsics(&c, &k)?;

    let d = c.numbers(obj, "distCoef", &[5, 4])?;
    let dist = [d[0], d[1], d[2], d[3], d.get(4).copied().unwrap_or(0.0)];

    let r = c.matrix3(obj, "R")?;
    check_rotation(&c, &r)?;

    let t_cm = c.translation(obj, "t")?;
    if let Some(i) = t_cm.iter().position(|v| !(v * MM_PER_CM).is_finite()) {
        return Err(c.err(
            "t",
            format!("[{i}] = {} cm is out of range (not finite in mm)", t_cm[i]),
        ));
    }
    Ok(CalibratedCamera {
        name,
        kind,
        panel,
        node,
        width,
        height,
        k,
        dist,
        r,
        t_mm: t_cm * MM_PER_CM,
    })
}

/// `PP_NN` -> (PP, NN).
fn panel_node_from_name(name: &str) -> Option<(u32, u32)> {
    let (p, n) = name.split_once('_')?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if !digits(p) || !digits(n) {
        return None;
    }
    Some((p.parse().ok()?, n.parse().ok()?))
}

fn check_intrinsics(c: &Ctx, k: &Matrix3<f64>) -> Result<(), PanopticError> {
    for (row, col) in [(1, 0), (2, 0), (2, 1)] {
        if k[(row, col)].abs() > INTRINSICS_TOLERANCE {
            return Err(c.err(
                "K",
                format!(
                    "K[{row}][{col}] = {} but K must be upper triangular (expected 0)",
                    k[(row, col)]
                ),
            ));
        }
    }
    if (k[(2, 2)] - 1.0).abs() > INTRINSICS_TOLERANCE {
        return Err(c.err("K", format!("K[2][2] = {} (expected 1)", k[(2, 2)])));
    }
    for (axis, value) in [("fx = K[0][0]", k[(0, 0)]), ("fy = K[1][1]", k[(1, 1)])] {
        if value <= 0.0 {
            return Err(c.err("K", format!("focal length {axis} = {value} (expected > 0)")));
        }
    }
    Ok(())
}

fn check_rotation(c: &Ctx, r: &Matrix3<f64>) -> Result<(), PanopticError> {
    let deviation = (r * r.transpose() - Matrix3::identity()).amax();
    if deviation >= ROTATION_TOLERANCE {
        return Err(c.err(
            "R",
            format!(
                "not a rotation: max |R R^T - I| entry is {deviation:.3e} (expected < {ROTATION_TOLERANCE:e})"
            ),
        ));
    }
    let det = r.determinant();
    if (det - 1.0).abs() >= ROTATION_TOLERANCE {
        return Err(c.err(
            "R",
            format!("not a rotation: det R = {det:.6} (expected +1; -1 is a reflection)"),
        ));
    }
    Ok(())
}

fn parse_body(origin: &Path, i: usize, v: &Value) -> Result<Body, PanopticError> {
    let c = Ctx::new(origin, format!("bodies[{i}]"));
    let obj = c.object(v, "")?;
    let id = c.integer(c.get(obj, "id")?, "id")?;
    let values = c.numbers(obj, "joints19", &[COCO19_JOINTS * VALUES_PER_JOINT])?;
    let mut pose = Pose::missing();
    let mut confidence = [0.0f32; JOINTS];
    for (j, chunk) in values
        .chunks_exact(VALUES_PER_JOINT)
        .take(JOINTS)
        .enumerate()
    {
        confidence[j] = chunk[3] as f32;
        if chunk[3] >= 0.0 {
            let mm = Vector3::new(chunk[0], chunk[1], chunk[2]).map(|x| (x * MM_PER_CM) as f32);
            if let Some(axis) = mm.iter().position(|v| !v.is_finite()) {
                return Err(c.err(
                    "joints19",
                    format!(
                        "element [{}] = {} cm is out of range (its value in mm does not fit f32)",
                        j * VALUES_PER_JOINT + axis,
                        chunk[axis]
                    ),
                ));
            }
            pose.joints[j] = mm;
        }
    }
    Ok(Body {
        id,
        pose,
        confidence,
    })
}

/// Where in a file we are, to build [`PanopticError::Field`] errors.
struct Ctx<'a> {
    /// The file.
    origin: &'a Path,
    /// JSON path of the enclosing object (`cameras[3]`), empty at the top level.
    base: String,
    /// What the enclosing object is, for the reader (`camera "00_03"`), once known.
    label: Option<String>,
}

impl<'a> Ctx<'a> {
    fn new(origin: &'a Path, base: String) -> Self {
        Self {
            origin,
            base,
            label: None,
        }
    }

    fn err(&self, key: &str, problem: impl Display) -> PanopticError {
        let field = match (self.base.is_empty(), key.is_empty()) {
            (true, _) => key.to_string(),
            (false, true) => self.base.clone(),
            (false, false) => format!("{}.{key}", self.base),
        };
        let problem = match &self.label {
            Some(label) => format!("{label}: {problem}"),
            None => problem.to_string(),
        };
        PanopticError::Field {
            path: self.origin.to_path_buf(),
            field,
            problem,
        }
    }

    fn object<'v>(&self, v: &'v Value, key: &str) -> Result<&'v Map<String, Value>, PanopticError> {
        v.as_object()
            .ok_or_else(|| self.err(key, format!("expected an object, found {}", describe(v))))
    }

    fn get<'v>(&self, obj: &'v Map<String, Value>, key: &str) -> Result<&'v Value, PanopticError> {
        obj.get(key).ok_or_else(|| self.err(key, "missing"))
    }

    fn array<'v>(
        &self,
        obj: &'v Map<String, Value>,
        key: &str,
    ) -> Result<&'v [Value], PanopticError> {
        let v = self.get(obj, key)?;
        v.as_array()
            .map(Vec::as_slice)
            .ok_or_else(|| self.err(key, format!("expected a list, found {}", describe(v))))
    }

    fn string(&self, obj: &Map<String, Value>, key: &str) -> Result<String, PanopticError> {
        let v = self.get(obj, key)?;
        v.as_str()
            .map(str::to_string)
            .ok_or_else(|| self.err(key, format!("expected a string, found {}", describe(v))))
    }

    fn number(&self, v: &Value, key: &str) -> Result<f64, PanopticError> {
        match v.as_f64() {
            Some(x) if x.is_finite() => Ok(x),
            _ => Err(self.err(key, format!("expected a number, found {}", describe(v)))),
        }
    }

    fn integer(&self, v: &Value, key: &str) -> Result<i64, PanopticError> {
        if let Some(n) = v.as_i64() {
            return Ok(n);
        }
        match v.as_f64() {
            Some(x) if x.fract() == 0.0 && x.abs() < 9.0e15 => Ok(x as i64),
            _ => Err(self.err(key, format!("expected an integer, found {}", describe(v)))),
        }
    }

    /// A list of numbers whose length is one of `lengths` (the first is the preferred).
    fn numbers(
        &self,
        obj: &Map<String, Value>,
        key: &str,
        lengths: &[usize],
    ) -> Result<Vec<f64>, PanopticError> {
        let list = self.array(obj, key)?;
        if !lengths.contains(&list.len()) {
            let expected: Vec<String> = lengths.iter().map(usize::to_string).collect();
            return Err(self.err(
                key,
                format!(
                    "expected {} numbers, found a list of {}",
                    expected.join(" or "),
                    list.len()
                ),
            ));
        }
        list.iter()
            .enumerate()
            .map(|(j, v)| self.element(v, key, &format!("[{j}]")))
            .collect()
    }

    fn element(&self, v: &Value, key: &str, at: &str) -> Result<f64, PanopticError> {
        match v.as_f64() {
            Some(x) if x.is_finite() => Ok(x),
            _ => Err(self.err(
                key,
                format!("element {at} is {}, expected a number", describe(v)),
            )),
        }
    }

    fn matrix3(&self, obj: &Map<String, Value>, key: &str) -> Result<Matrix3<f64>, PanopticError> {
        let v = self.get(obj, key)?;
        let shape = || {
            self.err(
                key,
                format!(
                    "expected a 3x3 list of rows of numbers, found {}",
                    describe(v)
                ),
            )
        };
        let rows = v.as_array().filter(|r| r.len() == 3).ok_or_else(shape)?;
        let mut m = Matrix3::zeros();
        for (i, row) in rows.iter().enumerate() {
            let row = row.as_array().filter(|r| r.len() == 3).ok_or_else(shape)?;
            for (j, x) in row.iter().enumerate() {
                m[(i, j)] = self.element(x, key, &format!("[{i}][{j}]"))?;
            }
        }
        Ok(m)
    }

    /// A 3-vector written as `[[x], [y], [z]]` or `[x, y, z]`.
    fn translation(
        &self,
        obj: &Map<String, Value>,
        key: &str,
    ) -> Result<Vector3<f64>, PanopticError> {
        let v = self.get(obj, key)?;
        let shape = || {
            self.err(
                key,
                format!(
                    "expected [[x], [y], [z]] or [x, y, z] numbers, found {}",
                    describe(v)
                ),
            )
        };
        let list = v.as_array().filter(|l| l.len() == 3).ok_or_else(shape)?;
        let mut t = Vector3::zeros();
        for (i, item) in list.iter().enumerate() {
            t[i] = match item.as_array() {
                Some(inner) if inner.len() == 1 => {
                    self.element(&inner[0], key, &format!("[{i}][0]"))?
                }
                Some(_) => return Err(shape()),
                None => self.element(item, key, &format!("[{i}]"))?,
            };
        }
        Ok(t)
    }

    /// A positive pixel count.
    fn pixels(&self, x: f64, key: &str, what: &str) -> Result<u32, PanopticError> {
        if x.fract() == 0.0 && x >= 1.0 && x <= f64::from(u32::MAX) {
            Ok(x as u32)
        } else {
            Err(self.err(key, format!("{what} {x} is not a positive integer")))
        }
    }

    /// `panel` or `node`: a non-negative integer, or taken from the name when absent.
    fn id_field(
        &self,
        obj: &Map<String, Value>,
        key: &str,
        from_name: Option<u32>,
        name: &str,
    ) -> Result<u32, PanopticError> {
        match (obj.get(key), from_name) {
            (Some(v), _) => {
                let n = self.integer(v, key)?;
                u32::try_from(n)
                    .map_err(|_| self.err(key, format!("{n} is not a non-negative 32-bit integer")))
            }
            (None, Some(n)) => Ok(n),
            (None, None) => Err(self.err(
                key,
                format!(
                    "missing, and the name \"{name}\" is not of the form PP_NN to derive it from"
                ),
            )),
        }
    }
}

/// A short description of a JSON value for error messages.
fn describe(v: &Value) -> String {
    match v {
        Value::Null => "null".to_string(),
        Value::Bool(b) => format!("the boolean {b}"),
        Value::Number(n) => format!("the number {n}"),
        Value::String(s) if s.chars().count() > 20 => {
            let head: String = s.chars().take(20).collect();
            format!("the string \"{head}...\"")
        }
        Value::String(s) => format!("the string \"{s}\""),
        Value::Array(a) => format!("a list of {}", a.len()),
        Value::Object(_) => "an object".to_string(),
    }
}

/// The vendored calibration of the 31 HD cameras of Panoptic sequence 160906_band1.
pub const PANOPTIC_HD_RIG_JSON: &str = include_str!("../data/panoptic_hd_rig.json");

/// The rig geometry of Panoptic calibrations: the built-in HD rig and a rig of any
/// calibration's cameras of one type.
mod rig_of_calibration {
    use super::{CalibratedCamera, PANOPTIC_HD_RIG_JSON, PanopticError, parse_calibration};
    use crate::algo::rig::{Camera, Rig, RigError};
    use std::path::Path;
    use std::sync::LazyLock;

    impl From<&CalibratedCamera> for Camera {
        fn from(c: &CalibratedCamera) -> Self {
            Self {
                name: c.name.clone(),
                panel: c.panel,
                node: c.node,
                width: c.width,
                height: c.height,
                k: c.k,
                dist: c.dist,
                r: c.r,
                t_mm: c.t_mm,
                centre_mm: -(c.r.transpose() * c.t_mm),
            }
        }
    }

    static PANOPTIC_HD: LazyLock<Result<Rig, String>> = LazyLock::new(|| {
        let cams = parse_calibration(
            PANOPTIC_HD_RIG_JSON,
            Path::new("src/data/panoptic_hd_rig.json"),
        )
        .map_err(|e: PanopticError| e.to_string())?;
        Rig::from_calibration(&cams, "hd").map_err(|e| e.to_string())
    });

    impl Rig {
        /// The rig of the cameras of one type (JSON `type`, e.g. `hd`) of a calibration, in
        /// file order. Errors when fewer than 4 cameras have that type (naming the types
        /// available) or their centres do not determine a sphere.
        pub fn from_calibration(cams: &[CalibratedCamera], kind: &str) -> Result<Rig, RigError> {
            let chosen: Vec<Camera> = cams
                .iter()
                .filter(|c| c.kind == kind)
                .map(Camera::from)
                .collect();
            if chosen.len() < 4 {
                let mut counts: Vec<(&str, usize)> = Vec::new();
                for c in cams {
                    match counts.iter_mut().find(|(k, _)| *k == c.kind) {
                        Some((_, n)) => *n += 1,
                        None => counts.push((&c.kind, 1)),
                    }
                }
                let available = if counts.is_empty() {
                    "none".to_string()
                } else {
                    counts
                        .iter()
                        .map(|(k, n)| format!("{k} ({n})"))
                        .collect::<Vec<_>>()
                        .join(", ")
                };
                return Err(RigError::TooFewCamerasOfType {
                    kind: kind.to_string(),
                    found: chosen.len(),
                    available,
                });
            }
            Rig::from_cameras(chosen)
        }

        /// The built-in default rig: the 31 HD cameras of CMU Panoptic sequence 160906_band1
        /// (vendored calibration `src/data/panoptic_hd_rig.json`, see `src/data/README.md`).
        pub fn panoptic_hd() -> Rig {
            match &*PANOPTIC_HD {
                Ok(rig) => rig.clone(),
                // The vendored file is fixed at compile time and checked by the unit tests.
                Err(e) => unreachable!("the vendored HD rig is invalid: {e}"),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::rig::{Rig, RigError};

    const ORIGIN: &str = "calib.json";

    /// One valid HD camera (00_00 of 160906_band1); `extra` replaces fields textually.
    fn camera_json(name: &str, fields: &[(&str, &str)]) -> String {
        let mut map: Vec<(String, String)> = [
            ("name", format!("\"{name}\"")),
            ("type", "\"hd\"".to_string()),
            ("resolution", "[1920,1080]".to_string()),
            ("panel", "0".to_string()),
            ("node", "0".to_string()),
            (
                "K",
                "[[1634.03,0,942.792],[0,1629.73,558.29],[0,0,1]]".to_string(),
            ),
            (
                "distCoef",
                "[-0.222445,0.199192,8.73054e-05,0.000982243,0.0238445]".to_string(),
            ),
            (
                "R",
                "[[0.1369296663,0.03357591931,-0.9900115778],\
                 [-0.09021094677,0.9956950625,0.02129149064],\
                 [0.9864645212,0.08639444504,0.1393691081]]"
                    .to_string(),
            ),
            (
                "t",
                "[[20.90028135],[127.2202879],[283.1159034]]".to_string(),
            ),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        for (key, value) in fields {
            map.retain(|(k, _)| k != key);
            if !value.is_empty() {
                map.push((key.to_string(), value.to_string()));
            }
        }
        let body: Vec<String> = map.iter().map(|(k, v)| format!("\"{k}\": {v}")).collect();
        format!("{{{}}}", body.join(", "))
    }

    fn calibration(cameras: &[String]) -> String {
        format!(
            "{{\"calibDataSource\": \"test\", \"cameras\": [{}]}}",
            cameras.join(",\n")
        )
    }

    fn parse_one(fields: &[(&str, &str)]) -> Result<CalibratedCamera, PanopticError> {
        let text = calibration(&[camera_json("00_00", &[]), camera_json("00_03", fields)]);
        parse_calibration(&text, Path::new(ORIGIN)).map(|mut v| v.remove(1))
    }

    fn field_error(e: &PanopticError) -> (&str, &str) {
        match e {
            PanopticError::Field { field, problem, .. } => (field, problem),
            other => panic!("expected a field error, got {other:?}"),
        }
    }

    #[test]
    fn valid_camera_is_converted_to_millimetres() {
        let cam = parse_one(&[]).unwrap();
        assert_eq!(cam.name, "00_03");
        assert_eq!(cam.kind, "hd");
        assert_eq!((cam.width, cam.height), (1920, 1080));
        assert!((cam.t_mm.x - 209.0028135).abs() < 1e-9);
        assert_eq!(cam.k[(0, 2)], 942.792);
        assert_eq!(cam.dist[4], 0.0238445);
    }

    #[test]
    fn truncated_json_reports_file_line_and_column() {
        let text = calibration(&[camera_json("00_00", &[])]);
        let cut = &text[..text.len() / 2];
        let e = parse_calibration(cut, Path::new(ORIGIN)).unwrap_err();
        let PanopticError::Json {
            path,
            line,
            column,
            message,
        } = &e
        else {
            panic!("{e:?}");
        };
        assert_eq!(path, Path::new(ORIGIN));
        assert!(*line >= 1 && *column >= 1);
        assert!(message.contains("EOF"), "{message}");
        assert!(e.to_string().starts_with("calib.json:1:"), "{e}");
    }

    #[test]
    fn nan_token_is_a_json_syntax_error_with_position() {
        let text = "{\"cameras\": [\n{\"name\": NaN}]}";
        let e = parse_calibration(text, Path::new(ORIGIN)).unwrap_err();
        let PanopticError::Json { line, column, .. } = e else {
            panic!("{e:?}");
        };
        assert_eq!((line, column), (2, 10));
    }

    #[test]
    fn wrong_type_names_camera_and_field() {
        let e = parse_one(&[("R", "\"abc\"")]).unwrap_err();
        let (field, problem) = field_error(&e);
        assert_eq!(field, "cameras[1].R");
        assert!(
            problem.contains("00_03") && problem.contains("\"abc\""),
            "{problem}"
        );
        let e = parse_one(&[("K", "[[1,0,0],[0,1,0],[0,0,\"x\"]]")]).unwrap_err();
        assert!(field_error(&e).1.contains("[2][2]"), "{e}");
        let e = parse_one(&[("name", "3")]).unwrap_err();
        assert_eq!(field_error(&e).0, "cameras[1].name");
    }

    #[test]
    fn missing_field_is_named() {
        let e = parse_one(&[("distCoef", "")]).unwrap_err();
        assert_eq!(
            field_error(&e),
            ("cameras[1].distCoef", "camera \"00_03\": missing")
        );
    }

    #[test]
    fn singular_rotation_is_rejected_naming_r() {
        let e = parse_one(&[("R", "[[0,0,0],[0,0,0],[0,0,0]]")]).unwrap_err();
        let (field, problem) = field_error(&e);
        assert_eq!(field, "cameras[1].R");
        assert!(
            problem.contains("00_03") && problem.contains("not a rotation"),
            "{problem}"
        );
    }

    #[test]
    fn reflection_is_rejected_naming_r() {
        let e = parse_one(&[("R", "[[1,0,0],[0,1,0],[0,0,-1]]")]).unwrap_err();
        let (field, problem) = field_error(&e);
        assert_eq!(field, "cameras[1].R");
        assert!(problem.contains("det R = -1"), "{problem}");
    }

    #[test]
    fn bad_intrinsics_and_resolution_are_rejected() {
        for (key, value) in [
            ("K", "[[1000,0,960],[5,1000,540],[0,0,1]]"),
            ("K", "[[-1000,0,960],[0,1000,540],[0,0,1]]"),
            ("K", "[[1000,0,960],[0,1000,540],[0,0,2]]"),
            ("resolution", "[0,1080]"),
            ("resolution", "[1920.5,1080]"),
            ("resolution", "[1920]"),
            ("distCoef", "[1,2,3]"),
        ] {
            let e = parse_one(&[(key, value)]).unwrap_err();
            assert_eq!(field_error(&e).0, format!("cameras[1].{key}"), "{value}");
        }
    }

    #[test]
    fn translation_may_be_flat_or_nested() {
        let nested = parse_one(&[("t", "[[1.5],[2],[-3]]")]).unwrap();
        let flat = parse_one(&[("t", "[1.5,2,-3]")]).unwrap();
        assert_eq!(nested.t_mm, Vector3::new(15.0, 20.0, -30.0));
        assert_eq!(flat.t_mm, nested.t_mm);
        let e = parse_one(&[("t", "[[1,2],[2],[3]]")]).unwrap_err();
        assert_eq!(field_error(&e).0, "cameras[1].t");
    }

    #[test]
    fn four_distortion_coefficients_mean_k3_zero() {
        let cam = parse_one(&[("distCoef", "[0.1,0.2,0.3,0.4]")]).unwrap();
        assert_eq!(cam.dist, [0.1, 0.2, 0.3, 0.4, 0.0]);
    }

    #[test]
    fn panel_and_node_are_derived_from_the_name_when_absent() {
        let text = calibration(&[camera_json("07_12", &[("panel", ""), ("node", "")])]);
        let cams = parse_calibration(&text, Path::new(ORIGIN)).unwrap();
        assert_eq!((cams[0].panel, cams[0].node), (7, 12));
        let text = calibration(&[camera_json("left", &[("node", "")])]);
        let e = parse_calibration(&text, Path::new(ORIGIN)).unwrap_err();
        let (field, problem) = field_error(&e);
        assert_eq!(field, "cameras[0].node");
        assert!(problem.contains("PP_NN"), "{problem}");
        let e = parse_one(&[("panel", "-1")]).unwrap_err();
        assert_eq!(field_error(&e).0, "cameras[1].panel");
    }

    #[test]
    fn empty_or_missing_camera_list_is_an_error() {
        let e = parse_calibration("{\"cameras\": []}", Path::new(ORIGIN)).unwrap_err();
        assert_eq!(field_error(&e).0, "cameras");
        let e = parse_calibration("[1, 2]", Path::new(ORIGIN)).unwrap_err();
        assert_eq!(field_error(&e).0, "(top level)");
    }

    #[test]
    fn missing_file_is_an_io_error_naming_it() {
        let path = Path::new("/nonexistent/calibration_x.json");
        let e = load_calibration(path).unwrap_err();
        assert!(
            matches!(&e, PanopticError::Io { path: p, .. } if p == path),
            "{e:?}"
        );
        assert!(e.to_string().contains("calibration_x.json"));
        assert!(load_body_frame(path).is_err());
        assert!(matches!(
            load_body_sequence(Path::new("/nonexistent")),
            Err(PanopticError::Io { .. })
        ));
    }

    fn joints19(missing: &[usize]) -> String {
        let values: Vec<String> = (0..COCO19_JOINTS)
            .flat_map(|j| {
                if missing.contains(&j) {
                    vec!["0".into(), "0".into(), "0".into(), "-1".into()]
                } else {
                    vec![format!("{j}"), "-100.5".into(), "2".into(), "0.5".into()]
                }
            })
            .collect();
        format!("[{}]", values.join(","))
    }

    #[test]
    fn body_frame_converts_to_mm_and_missing_joints_to_nan() {
        let text = format!(
            "{{\"version\": 0.7, \"univTime\": 47896.621, \"fpsType\": \"hd_29_97\", \"bodies\": [\
             {{\"id\": 0, \"joints19\": {}}}, {{\"id\": 4, \"joints19\": {}}}]}}",
            joints19(&[8]),
            joints19(&[])
        );
        let frame = parse_body_frame(&text, Path::new("f.json")).unwrap();
        assert_eq!(frame.univ_time_ms, 47896.621);
        assert_eq!(frame.bodies.len(), 2);
        let b = &frame.bodies[0];
        assert_eq!(b.id, 0);
        assert!(!b.pose.has(8) && b.pose.joints[8].x.is_nan());
        assert_eq!(b.confidence[8], -1.0);
        assert_eq!(b.pose.joints[3], Vector3::new(30.0, -1005.0, 20.0));
        assert_eq!(b.pose.present(), JOINTS - 1);
        assert_eq!(frame.bodies[1].id, 4);
        assert_eq!(frame.bodies[1].pose.present(), JOINTS);
    }

    #[test]
    fn empty_bodies_list_is_a_frame_with_nobody() {
        let frame = parse_body_frame("{\"univTime\": 1.5, \"bodies\": []}", Path::new("f.json"));
        assert_eq!(frame.unwrap().bodies, vec![]);
    }

    /// Found while writing the `panoptic_json` fuzz target's property (every present
    /// joint and the translation are finite), then checked with that target: a
    /// coordinate of 1e38 cm passed as a finite number but became infinite in mm (f32),
    /// and a translation of 1e308 cm became infinite in mm (f64).
    #[test]
    fn coordinates_that_overflow_in_millimetres_are_rejected() {
        let mut values: Vec<String> = (0..COCO19_JOINTS * VALUES_PER_JOINT)
            .map(|k| if k % 4 == 3 { "0.5" } else { "1.0" }.to_string())
            .collect();
        values[5] = "1e38".to_string();
        let text = format!(
            "{{\"univTime\": 1, \"bodies\": [{{\"id\": 0, \"joints19\": [{}]}}]}}",
            values.join(",")
        );
        let e = parse_body_frame(&text, Path::new("b.json")).unwrap_err();
        let (field, problem) = field_error(&e);
        assert_eq!(field, "bodies[0].joints19");
        assert!(
            problem.contains("element [5] = 100000000000000000000000000000000000000 cm"),
            "{problem}"
        );
        // The same value on a missing joint (negative confidence) is not converted.
        let text = text.replace("1.0,1e38,1.0,0.5", "1.0,1e38,1.0,-1");
        let frame = parse_body_frame(&text, Path::new("b.json")).unwrap();
        assert!(frame.bodies[0].pose.joints[1].iter().all(|v| v.is_nan()));
        // The largest coordinates that fit are kept.
        let text = text
            .replace("1e38", "3.4e37")
            .replace("1.0,3.4e37,1.0,-1", "1.0,3.4e37,1.0,1");
        let frame = parse_body_frame(&text, Path::new("b.json")).unwrap();
        let y = frame.bodies[0].pose.joints[1].y;
        assert!(y.is_finite() && y > 3.3e38, "{y}");

        let e = parse_one(&[("t", "[[1e308],[0],[0]]")]).unwrap_err();
        let (field, problem) = field_error(&e);
        assert_eq!(field, "cameras[1].t");
        assert!(problem.contains("[0] = 1000"), "{problem}");
        assert!(
            problem.ends_with("cm is out of range (not finite in mm)"),
            "{problem}"
        );
    }

    #[test]
    fn bad_joints19_length_names_the_body() {
        let text = "{\"univTime\": 1, \"bodies\": [{\"id\": 1, \"joints19\": [1, 2, 3]}]}";
        let e = parse_body_frame(text, Path::new("f.json")).unwrap_err();
        let (field, problem) = field_error(&e);
        assert_eq!(field, "bodies[0].joints19");
        assert!(problem.contains("76"), "{problem}");
    }

    #[test]
    fn bad_body_fields_are_named() {
        let good = joints19(&[]);
        for (text, field) in [
            (r#"{"bodies": []}"#.to_string(), "univTime"),
            (r#"{"univTime": "x", "bodies": []}"#.to_string(), "univTime"),
            (r#"{"univTime": 1}"#.to_string(), "bodies"),
            (r#"{"univTime": 1, "bodies": [3]}"#.to_string(), "bodies[0]"),
            (
                format!("{{\"univTime\": 1, \"bodies\": [{{\"id\": 0.5, \"joints19\": {good}}}]}}"),
                "bodies[0].id",
            ),
            (
                format!(
                    "{{\"univTime\": 1, \"bodies\": [{{\"id\": 2, \"joints19\": {good}}}, \
                     {{\"id\": 2, \"joints19\": {good}}}]}}"
                ),
                "bodies[1].id",
            ),
        ] {
            let e = parse_body_frame(&text, Path::new("f.json")).unwrap_err();
            assert_eq!(field_error(&e).0, field, "{text}");
        }
    }

    #[test]
    fn frame_numbers_come_from_file_names() {
        assert_eq!(
            frame_number(Path::new("a/body3DScene_00000168.json")),
            Some(168)
        );
        assert_eq!(frame_number(Path::new("body3DScene_x.json")), None);
        assert_eq!(frame_number(Path::new("notes.txt")), None);
        assert_eq!(
            frame_number(Path::new("body3DScene_99999999999.json")),
            None
        );
    }

    #[test]
    fn sequence_is_sorted_and_rejects_empty_folders_and_frames_without_people() {
        let dir = std::env::temp_dir().join(format!("active-pose-seq-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        assert!(matches!(
            load_body_sequence(&dir),
            Err(PanopticError::NoFrames { .. })
        ));
        std::fs::write(dir.join("readme.txt"), "not a frame").unwrap();
        let empty = "{\"univTime\": 1, \"bodies\": []}";
        std::fs::write(dir.join("body3DScene_00000002.json"), empty).unwrap();
        assert!(matches!(
            load_body_sequence(&dir),
            Err(PanopticError::NoBodies { .. })
        ));
        let one = format!(
            "{{\"univTime\": 2, \"bodies\": [{{\"id\": 3, \"joints19\": {}}}]}}",
            joints19(&[])
        );
        std::fs::write(dir.join("body3DScene_00000010.json"), one).unwrap();
        let seq = load_body_sequence(&dir).unwrap();
        let frames: Vec<u32> = seq.iter().map(|(n, _)| *n).collect();
        assert_eq!(frames, vec![2, 10]);
        std::fs::write(dir.join("body3DScene_2.json"), empty).unwrap();
        assert!(matches!(
            load_body_sequence(&dir),
            Err(PanopticError::DuplicateFrame { frame: 2, .. })
        ));
        std::fs::remove_file(dir.join("body3DScene_2.json")).unwrap();
        std::fs::write(dir.join("body3DScene_abc.json"), empty).unwrap();
        assert!(matches!(
            load_body_sequence(&dir),
            Err(PanopticError::FrameName { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn arbitrary_bytes_never_panic() {
        let seeds = [
            calibration(&[camera_json("00_00", &[])]),
            format!(
                "{{\"univTime\": 1, \"bodies\": [{{\"id\": 1, \"joints19\": {}}}]}}",
                joints19(&[])
            ),
        ];
        for seed in &seeds {
            for cut in 0..seed.len() {
                let mut text = seed.clone();
                text.replace_range(cut..=cut, "]");
                let _ = parse_calibration(&text, Path::new(ORIGIN));
                let _ = parse_body_frame(&text, Path::new(ORIGIN));
                let _ = parse_calibration(&seed[..cut], Path::new(ORIGIN));
            }
        }
    }

    #[test]
    fn from_calibration_selects_a_type_and_names_the_types_available() {
        let hd = Rig::panoptic_hd();
        let cams: Vec<CalibratedCamera> = hd
            .cameras()
            .iter()
            .enumerate()
            .map(|(i, c)| CalibratedCamera {
                name: c.name.clone(),
                kind: if i < 3 { "vga".into() } else { "hd".into() },
                panel: c.panel,
                node: c.node,
                width: c.width,
                height: c.height,
                k: c.k,
                dist: c.dist,
                r: c.r,
                t_mm: c.t_mm,
            })
            .collect();
        assert_eq!(Rig::from_calibration(&cams, "hd").unwrap().len(), 28);
        let e = Rig::from_calibration(&cams, "vga").unwrap_err().to_string();
        assert!(
            e.contains("\"vga\"") && e.contains("vga (3), hd (28)"),
            "{e}"
        );
        let e = Rig::from_calibration(&cams, "kinect-color").unwrap_err();
        assert!(matches!(e, RigError::TooFewCamerasOfType { found: 0, .. }));
        assert!(matches!(
            Rig::from_cameras(vec![]),
            Err(RigError::TooFewCameras { found: 0 })
        ));
    }
}
