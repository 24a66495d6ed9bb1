//! KITTI raw: calibration files, velodyne scans and their projection to ground-truth depth, the
//! raw layout (stereo from `image_02`/`image_03`, monocular pairs), the SC-SfMLearner dump layout,
//! the paper's categories and splits (METHOD.md §6).
//!
//! Layout read:
//! ```text
//! ROOT/<date>/calib_cam_to_cam.txt, calib_velo_to_cam.txt
//! ROOT/<date>/<date>_drive_<n>_sync/image_02/data/<frame>.png   (left colour camera)
//! ROOT/<date>/<date>_drive_<n>_sync/image_03/data/<frame>.png   (right colour camera)
//! ROOT/<date>/<date>_drive_<n>_sync/velodyne_points/data/<frame>.bin
//! SFM_ROOT/<date>_drive_<n>_sync_02/<frame>.jpg + cam.txt        (SC-SfMLearner dump, optional)
//! ```
//! Every parser bounds what it reads (file size, number count) and never panics on its input.

use super::io;
use super::sample::{DepthMap, Frame, Sample, StereoSample, VideoSample};
use super::sets::{LazySet, cap, required};
use super::splits::Split;
use crate::config::{DataConfig, Mode};
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The paper's categories with their drives (the shipped data file).
pub const CATEGORIES: &str = include_str!("../../data/kitti_categories.txt");

/// Largest calibration file read, bytes.
const MAX_CALIB_BYTES: u64 = 1 << 20;
/// Largest velodyne scan read, points (a real scan has ~120k).
pub const MAX_VELO_POINTS: usize = 1 << 22;

pub use super::io::read_bounded;

/// A KITTI calibration text file: `key: v1 v2 …` per line. Lines whose values are not all numbers
/// (e.g. `calib_time: 09-Jan-2012 13:57:47`) are kept out of the map.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CalibFile {
    /// Numeric entries by key.
    pub values: BTreeMap<String, Vec<f64>>,
    path: PathBuf,
}

/// Parses a calibration file's text; `path` names it in errors.
pub fn parse_calib(text: &str, path: &Path) -> Result<CalibFile> {
    let mut values = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let Some((k, v)) = line.split_once(':') else {
            return Err(Error::data(path, format!("line {}: expected 'key: values'", i + 1)));
        };
        if values.len() >= 1000 {
            return Err(Error::data(path, "more than 1000 entries"));
        }
        let nums: std::result::Result<Vec<f64>, _> = v.split_whitespace().take(65).map(str::parse::<f64>).collect();
        if let Ok(n) = nums {
            if n.len() > 64 {
                return Err(Error::data(path, format!("line {}: more than 64 numbers", i + 1)));
            }
            values.insert(k.trim().to_string(), n);
        }
    }
    Ok(CalibFile { values, path: path.to_path_buf() })
}

impl CalibFile {
    /// The `n` finite numbers of `key`; an error names the file and the key.
    pub fn get(&self, key: &str, n: usize) -> Result<&[f64]> {
        let v = self.values.get(key).ok_or_else(|| Error::data(&self.path, format!("no '{key}' entry")))?;
        if v.len() != n {
            return Err(Error::data(&self.path, format!("'{key}' has {} numbers, expected {n}", v.len())));
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(Error::data(&self.path, format!("'{key}' has a non-finite number")));
        }
        Ok(v)
    }
}

/// The calibration of one recording day.
#[derive(Clone, Debug, PartialEq)]
pub struct KittiCalib {
    /// P_rect_02 (3×4, row-major): left colour camera, rectified.
    pub p_rect_02: [f64; 12],
    /// P_rect_03: right colour camera.
    pub p_rect_03: [f64; 12],
    /// R_rect_00 (3×3): rectifying rotation of the reference camera.
    pub r_rect_00: [f64; 9],
    /// Velodyne → camera 0 rotation (3×3).
    pub velo_r: [f64; 9],
    /// Velodyne → camera 0 translation, metres.
    pub velo_t: [f64; 3],
    /// Rectified image size of camera 2 (S_rect_02), pixels.
    pub size: (u32, u32),
}

fn arr<const N: usize>(v: &[f64]) -> [f64; N] {
    let mut a = [0.0; N];
    for (d, s) in a.iter_mut().zip(v) {
        *d = *s;
    }
    a
}

impl KittiCalib {
    /// From the two parsed files.
    pub fn from_files(cam: &CalibFile, velo: &CalibFile) -> Result<Self> {
        let s = cam.get("S_rect_02", 2)?;
        if !(s[0] >= 1.0 && s[1] >= 1.0 && s[0] <= 65536.0 && s[1] <= 65536.0) {
            return Err(Error::data(&cam.path, "'S_rect_02' is not a plausible image size"));
        }
        let c = KittiCalib {
            p_rect_02: arr(cam.get("P_rect_02", 12)?),
            p_rect_03: arr(cam.get("P_rect_03", 12)?),
            r_rect_00: arr(cam.get("R_rect_00", 9)?),
            velo_r: arr(velo.get("R", 9)?),
            velo_t: arr(velo.get("T", 3)?),
            size: (s[0].round() as u32, s[1].round() as u32),
        };
        if c.p_rect_02[0] <= 0.0 || c.p_rect_02[5] <= 0.0 {
            return Err(Error::data(&cam.path, "'P_rect_02' has a non-positive focal length"));
        }
        Ok(c)
    }

    /// Reads `<date_dir>/calib_cam_to_cam.txt` and `calib_velo_to_cam.txt`.
    pub fn load(date_dir: &Path) -> Result<Self> {
        let cp = date_dir.join("calib_cam_to_cam.txt");
        let vp = date_dir.join("calib_velo_to_cam.txt");
        let cam = parse_calib(&read_bounded(&cp, MAX_CALIB_BYTES)?, &cp)?;
        let velo = parse_calib(&read_bounded(&vp, MAX_CALIB_BYTES)?, &vp)?;
        KittiCalib::from_files(&cam, &velo)
    }

    /// Intrinsics of camera 2 (left) at the rectified size.
    pub fn intrinsics(&self) -> Intrinsics {
        let p = &self.p_rect_02;
        Intrinsics { fx: p[0], fy: p[5], cx: p[2], cy: p[6], width: self.size.0, height: self.size.1 }
    }

    /// Stereo baseline between cameras 2 and 3, metres: (`P2[0,3]` − `P3[0,3]`) / fx.
    pub fn baseline(&self) -> f64 {
        (self.p_rect_02[3] - self.p_rect_03[3]) / self.p_rect_02[0]
    }
}

/// Parses a velodyne scan: little-endian f32 quadruples (x, y, z, reflectance), metres.
pub fn parse_velodyne(bytes: &[u8], path: &Path) -> Result<Vec<[f32; 4]>> {
    if bytes.len() % 16 != 0 {
        return Err(Error::data(path, format!("{} bytes is not a whole number of 16-byte points", bytes.len())));
    }
    let n = bytes.len() / 16;
    if n > MAX_VELO_POINTS {
        return Err(Error::data(path, format!("{n} points, more than {MAX_VELO_POINTS}")));
    }
    let f = |c: &[u8]| f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    Ok(bytes.chunks_exact(16).map(|c| [f(&c[0..4]), f(&c[4..8]), f(&c[8..12]), f(&c[12..16])]).collect())
}

/// Reads and parses a velodyne `.bin` (size checked before reading).
pub fn load_velodyne(path: &Path) -> Result<Vec<[f32; 4]>> {
    let m = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if m.len() > (MAX_VELO_POINTS as u64) * 16 {
        return Err(Error::data(path, "velodyne file too large"));
    }
    let b = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_velodyne(&b, path)
}

/// Projects velodyne points into a rectified camera with projection matrix `p_rect` (3×4):
/// `x = P_rect · R_rect_00 · [R|T]_velo→cam0 · X`. Points behind the scanner (x_velo < 0) or
/// the camera (z ≤ 0) are dropped; a point lands on the pixel whose centre is nearest
/// (`round(u)`, `round(v)`, pixel centres at integers; monodepth2 subtracts a further pixel, a
/// MATLAB legacy); where several land on one pixel the nearest is kept. Depth is z in metres.
pub fn project_velodyne(points: &[[f32; 4]], c: &KittiCalib, p_rect: &[f64; 12], width: u32, height: u32) -> DepthMap {
    let mut d = DepthMap::new(width, height);
    let (r, t, rr, p) = (&c.velo_r, &c.velo_t, &c.r_rect_00, p_rect);
    for q in points {
        let x = [q[0] as f64, q[1] as f64, q[2] as f64];
        if !(x[0] >= 0.0) || !x.iter().all(|v| v.is_finite()) {
            continue;
        }
        let mut c0 = [0.0; 3];
        for i in 0..3 {
            c0[i] = r[3 * i] * x[0] + r[3 * i + 1] * x[1] + r[3 * i + 2] * x[2] + t[i];
        }
        let mut cr = [0.0; 3];
        for i in 0..3 {
            cr[i] = rr[3 * i] * c0[0] + rr[3 * i + 1] * c0[1] + rr[3 * i + 2] * c0[2];
        }
        let mut im = [0.0; 3];
        for i in 0..3 {
            im[i] = p[4 * i] * cr[0] + p[4 * i + 1] * cr[1] + p[4 * i + 2] * cr[2] + p[4 * i + 3];
        }
        let z = im[2];
        if !(z > 0.0) {
            continue;
        }
        let (u, v) = ((im[0] / z).round(), (im[1] / z).round());
        if u < 0.0 || v < 0.0 || u >= width as f64 || v >= height as f64 {
            continue;
        }
        let i = v as usize * width as usize + u as usize;
        let cur = d.data[i];
        if cur == 0.0 || (z as f32) < cur {
            d.data[i] = z as f32;
        }
    }
    d
}

/// One `<date>_drive_<n>_sync` folder.
#[derive(Clone, Debug)]
pub struct Drive {
    /// Recording day (`2011_09_26`).
    pub date: String,
    /// Drive name (`2011_09_26_drive_0001_sync`).
    pub name: String,
    /// The folder.
    pub dir: PathBuf,
    /// Frame names without extension (`0000000000`), sorted, from `image_02/data`.
    pub frames: Vec<String>,
    /// Image extension found (`png` or `jpg`).
    pub ext: String,
}

/// A KITTI raw tree.
pub struct KittiRaw {
    /// Root folder.
    pub root: PathBuf,
    /// The drives found, sorted by name.
    pub drives: Vec<Drive>,
    calibs: BTreeMap<String, KittiCalib>,
}

fn is_date(s: &str) -> bool {
    let b = s.as_bytes();
    b.len() == 10 && b[4] == b'_' && b[7] == b'_' && s.chars().filter(|c| c.is_ascii_digit()).count() == 8
}

impl KittiRaw {
    /// Lists `root`: every `<date>/` with its calibration and its drives.
    pub fn open(root: &Path) -> Result<Self> {
        let mut drives = Vec::new();
        let mut calibs = BTreeMap::new();
        let mut dates: Vec<String> = std::fs::read_dir(root)
            .map_err(|e| Error::io(root, e))?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().to_string())
            .filter(|n| is_date(n))
            .collect();
        dates.sort();
        for date in dates {
            let dd = root.join(&date);
            let mut names: Vec<String> = std::fs::read_dir(&dd)
                .map_err(|e| Error::io(&dd, e))?
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().to_string())
                .filter(|n| n.starts_with(&date) && n.contains("_drive_") && n.ends_with("_sync"))
                .collect();
            if names.is_empty() {
                continue;
            }
            names.sort();
            calibs.insert(date.clone(), KittiCalib::load(&dd)?);
            for name in names {
                let dir = dd.join(&name);
                let img = dir.join("image_02").join("data");
                let files = super::stream::list_images(&img)?;
                let ext = files.first().and_then(|f| f.rsplit_once('.').map(|x| x.1.to_string())).unwrap_or_else(|| "png".into());
                let frames = files.iter().filter_map(|f| f.rsplit_once('.').map(|x| x.0.to_string())).collect();
                drives.push(Drive { date: date.clone(), name, dir, frames, ext });
            }
        }
        if drives.is_empty() {
            return Err(Error::data(root, "no <date>/<date>_drive_<n>_sync folders (KITTI raw layout)"));
        }
        Ok(KittiRaw { root: root.to_path_buf(), drives, calibs })
    }

    /// The drive called `name`.
    pub fn drive(&self, name: &str) -> Option<&Drive> {
        self.drives.iter().find(|d| d.name == name)
    }

    /// The calibration of a drive's day.
    pub fn calib(&self, d: &Drive) -> Result<&KittiCalib> {
        self.calibs.get(&d.date).ok_or_else(|| Error::data(&d.dir, "no calibration for this day"))
    }

    fn image(&self, d: &Drive, cam: &str, frame: &str, size: (u32, u32)) -> Result<Frame> {
        let p = d.dir.join(cam).join("data").join(format!("{frame}.{}", d.ext));
        let f = io::load_rgb(&p)?;
        if (f.width, f.height) != size {
            return Err(Error::data(&p, format!("{}x{} image, the calibration says {}x{}", f.width, f.height, size.0, size.1)));
        }
        Ok(f)
    }

    /// Ground-truth depth of camera 2 (`cam3 = false`) or 3 at the raw resolution, from
    /// precomputed files under `gt_dir` when given (float metres `.npy`, or KITTI depth PNG16 =
    /// metres · 256) — `<drive>/proj_depth/groundtruth/image_0N/<frame>.png` (KITTI depth),
    /// `<drive>/image_0N/<frame>.npy|.png`, and for camera 2 only `<drive>/<frame>.npy|.png` —
    /// else from the frame's velodyne scan projected into that camera. A camera's file is never
    /// used for the other camera. `None` without any.
    pub fn ground_truth(&self, d: &Drive, frame: &str, cam3: bool, gt_dir: Option<&Path>) -> Result<Option<DepthMap>> {
        let c = self.calib(d)?;
        let (w, h) = c.size;
        if let Some(g) = gt_dir {
            let cam = if cam3 { "image_03" } else { "image_02" };
            let drive = g.join(&d.name);
            let mut bases = vec![drive.join("proj_depth").join("groundtruth").join(cam).join(frame), drive.join(cam).join(frame)];
            if !cam3 {
                bases.push(drive.join(frame));
            }
            for (base, (ext, npy)) in bases.iter().flat_map(|b| [(b, ("npy", true)), (b, ("png", false))]) {
                let p = base.with_extension(ext);
                if p.exists() {
                    let m = if npy { io::load_depth_npy(&p)? } else { io::load_depth_png16(&p, 256.0)? };
                    if (m.width, m.height) != (w, h) {
                        return Err(Error::data(&p, format!("{}x{} depth for {w}x{h} images", m.width, m.height)));
                    }
                    return Ok(Some(m));
                }
            }
        }
        let vp = d.dir.join("velodyne_points").join("data").join(format!("{frame}.bin"));
        if !vp.exists() {
            return Ok(None);
        }
        let pts = load_velodyne(&vp)?;
        Ok(Some(project_velodyne(&pts, c, if cam3 { &c.p_rect_03 } else { &c.p_rect_02 }, w, h)))
    }

    /// The stereo pair at frame index `i` of drive `d`, resized to `width` × `height` (K rescaled),
    /// with velodyne ground truth of both cameras at the raw resolution when `with_gt`.
    pub fn stereo(
        &self,
        d: &Drive,
        i: usize,
        width: u32,
        height: u32,
        with_gt: bool,
        gt_dir: Option<&Path>,
        domain: &str,
    ) -> Result<StereoSample> {
        let frame = d.frames.get(i).ok_or_else(|| Error::data(&d.dir, format!("frame {i} out of range ({})", d.frames.len())))?;
        let c = self.calib(d)?;
        let left = self.image(d, "image_02", frame, c.size)?;
        let right = self.image(d, "image_03", frame, c.size)?;
        let (gl, gr) =
            if with_gt { (self.ground_truth(d, frame, false, gt_dir)?, self.ground_truth(d, frame, true, gt_dir)?) } else { (None, None) };
        Ok(StereoSample {
            left: left.resized(width, height),
            right: right.resized(width, height),
            depth_left: gl,
            depth_right: gr,
            k: c.intrinsics().resized(width, height),
            baseline: c.baseline(),
            domain: domain.into(),
            id: format!("{}/{}", d.name, frame),
        })
    }

    /// The monocular pair (i, i + gap) of camera 2, resized, with frame i's ground truth when
    /// `with_gt`.
    #[allow(clippy::too_many_arguments)]
    pub fn video(
        &self,
        d: &Drive,
        i: usize,
        gap: usize,
        width: u32,
        height: u32,
        with_gt: bool,
        gt_dir: Option<&Path>,
        domain: &str,
    ) -> Result<VideoSample> {
        let n = d.frames.len();
        if i + gap >= n {
            return Err(Error::data(&d.dir, format!("pair ({i}, {}) out of range ({n} frames)", i + gap)));
        }
        let c = self.calib(d)?;
        let t = self.image(d, "image_02", &d.frames[i], c.size)?;
        let t1 = self.image(d, "image_02", &d.frames[i + gap], c.size)?;
        Ok(VideoSample {
            t: t.resized(width, height),
            t1: t1.resized(width, height),
            depth_t: if with_gt { self.ground_truth(d, &d.frames[i], false, gt_dir)? } else { None },
            depth_t1: None,
            k: Some(c.intrinsics().resized(width, height)),
            t_from_t1: None,
            domain: domain.into(),
            id: format!("{}/{}", d.name, d.frames[i]),
        })
    }
}

/// Parses a category list (`<category> <drive>` per line, `#` comments): (category, drive) in
/// file order. Errors name the line.
pub fn parse_categories(text: &str, path: &Path) -> Result<Vec<(String, String)>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 2 {
            return Err(Error::data(path, format!("line {}: expected '<category> <drive>'", i + 1)));
        }
        out.push((f[0].to_string(), f[1].to_string()));
    }
    Ok(out)
}

/// One Eigen test frame: drive and frame name.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct TestFrame {
    /// Drive name.
    pub drive: String,
    /// Frame name (`0000000069`).
    pub frame: String,
}

/// Parses a monodepth2-style split file (`<date>/<drive> <frame index> <l|r>` per line).
pub fn parse_split_file(text: &str, path: &Path) -> Result<Vec<TestFrame>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        if f.len() < 2 {
            return Err(Error::data(path, format!("line {}: expected '<date>/<drive> <frame> [l|r]'", i + 1)));
        }
        let drive = f[0].rsplit('/').next().unwrap_or(f[0]).to_string();
        let idx: u64 = f[1].parse().map_err(|_| Error::data(path, format!("line {}: '{}' is not a frame index", i + 1, f[1])))?;
        out.push(TestFrame { drive, frame: format!("{idx:010}") });
    }
    Ok(out)
}

/// The drives of the paper's splits by category, from a category list: pre-training = road +
/// residential_1, online = residential_2 → city → campus (in that order).
pub fn split_categories(cats: &[(String, String)]) -> (Vec<(String, String)>, Vec<(String, String)>) {
    let pick = |names: &[&str]| -> Vec<(String, String)> {
        names.iter().flat_map(|n| cats.iter().filter(move |(c, _)| c == n).cloned()).collect()
    };
    (pick(&["road", "residential_1"]), pick(&["residential_2", "city", "campus"]))
}

fn eigen_frames(data: &DataConfig) -> Result<Vec<TestFrame>> {
    let Some(p) = data.kitti_eigen_list.as_deref() else {
        return Ok(Vec::new());
    };
    parse_split_file(&read_bounded(p, 16 << 20)?, p)
}

/// KITTI raw: pre-training = road + residential_1, online = residential_2 → city → campus, test
/// = the Eigen frames (with velodyne or precomputed ground truth); Eigen frames are never
/// trained on. Drives of a category that are not on disk are left out (logged).
pub fn split(data: &DataConfig, mode: Mode, split: Split) -> Result<LazySet> {
    let root = required(&data.kitti_root, "data.kitti_root")?;
    let raw = Arc::new(KittiRaw::open(root)?);
    let cats = match data.kitti_categories.as_deref() {
        None => parse_categories(CATEGORIES, Path::new("kitti_categories.txt"))?,
        Some(p) => parse_categories(&read_bounded(p, 1 << 20)?, p)?,
    };
    let eigen = eigen_frames(data)?;
    let gt_dir: Option<PathBuf> = data.kitti_gt.clone();
    let (w, h) = (data.width, data.height);
    let mut out = LazySet::default();
    if split == Split::Test {
        if eigen.is_empty() {
            return Err(Error::config("data.kitti_eigen_list", "the KITTI test set is the Eigen split: set this to eigen/test_files.txt"));
        }
        let cat_of = |d: &str| cats.iter().find(|c| c.1 == d).map(|c| c.0.clone()).unwrap_or_else(|| "kitti".into());
        let missing: Vec<&str> = eigen.iter().filter(|f| !raw.drives.iter().any(|d| d.name == f.drive)).map(|f| f.drive.as_str()).collect();
        if !missing.is_empty() {
            let mut drives = missing.clone();
            drives.dedup();
            tracing::warn!(
                "{} of {} Eigen test frames are left out: their drives are not under {} ({}{})",
                missing.len(),
                eigen.len(),
                root.display(),
                drives.iter().take(3).copied().collect::<Vec<_>>().join(", "),
                if drives.len() > 3 { ", …" } else { "" }
            );
        }
        for f in &eigen {
            let Some(di) = raw.drives.iter().position(|d| d.name == f.drive) else { continue };
            let d = &raw.drives[di];
            let Some(i) = d.frames.iter().position(|x| *x == f.frame) else {
                return Err(Error::data(&d.dir, format!("Eigen test frame {} is not in image_02/data", f.frame)));
            };
            let domain = cat_of(&d.name);
            let (raw, gt_dir, dom) = (raw.clone(), gt_dir.clone(), domain.clone());
            out.push(&domain, move || {
                let d = &raw.drives[di];
                let g = gt_dir.as_deref();
                Ok(match mode {
                    Mode::Stereo => Sample::Stereo(raw.stereo(d, i, w, h, true, g, &dom)?),
                    Mode::Sfm => {
                        // The pair partner is the next frame (or the previous one at a drive's end).
                        let a = if i + 1 < d.frames.len() { i } else { i.saturating_sub(1) };
                        let mut v = raw.video(d, a, 1, w, h, false, g, &dom)?;
                        v.depth_t = raw.ground_truth(d, &d.frames[i], false, g)?;
                        Sample::Video(v)
                    }
                })
            });
        }
        return Ok(out);
    }
    let excluded: HashSet<(&str, &str)> = eigen.iter().map(|f| (f.drive.as_str(), f.frame.as_str())).collect();
    let (pre, online) = split_categories(&cats);
    let drives = if split == Split::Pretrain { pre } else { online };
    let gap = data.frame_gap.max(1);
    let mut found = 0;
    for (cat, name) in &drives {
        if let (Mode::Sfm, Some(sfm_root)) = (mode, &data.kitti_sfm_root) {
            let dump = sfm_root.join(format!("{name}_02"));
            if dump.is_dir() {
                found += 1;
                out.extend(super::sets::dump_pairs(&dump, gap, w, h, cat, data)?);
                continue;
            }
        }
        let Some(di) = raw.drives.iter().position(|d| d.name == *name) else {
            tracing::debug!("KITTI drive {name} ({cat}) is not under {}", root.display());
            continue;
        };
        found += 1;
        let d = &raw.drives[di];
        let n = cap(d.frames.len(), data);
        for i in 0..n {
            if excluded.contains(&(d.name.as_str(), d.frames[i].as_str())) || (mode == Mode::Sfm && i + gap >= d.frames.len()) {
                continue;
            }
            let (raw, cat2) = (raw.clone(), cat.clone());
            out.push(cat, move || {
                let d = &raw.drives[di];
                Ok(match mode {
                    Mode::Stereo => Sample::Stereo(raw.stereo(d, i, w, h, false, None, &cat2)?),
                    Mode::Sfm => Sample::Video(raw.video(d, i, gap, w, h, false, None, &cat2)?),
                })
            });
        }
    }
    if found == 0 {
        return Err(Error::data(root, format!("none of the {} drives of this split is on disk", drives.len())));
    }
    Ok(out)
}

/// Writes a small KITTI raw tree in the exact on-disk layout and text formats (calibration files,
/// `image_02/03/data/*.png`, `velodyne_points/data/*.bin`) from the synthetic world, plus an
/// Eigen-style split file: for tests and for trying the loaders without the dataset. The camera
/// is the synthetic rig (so the velodyne points — a sparse sampling of the exact depth — give
/// exact ground truth); frames are `width` × `height`. Built for the crate's tests and with the
/// `fixtures` feature (the CLI's tests), not in the library users get.
#[cfg(any(test, feature = "fixtures"))]
pub mod fixture {
    use super::super::io;
    use super::super::synthetic::{Domain, Sequence};
    use crate::error::{Error, Result};
    use std::path::{Path, PathBuf};

    /// The drives written: (date, drive, synthetic domain) — one per category of the paper's
    /// splits; `2011_09_26_drive_0002_sync` is also an Eigen test drive.
    pub const DRIVES: [(&str, &str, &str); 5] = [
        ("2011_09_26", "2011_09_26_drive_0015_sync", "highway"),
        ("2011_09_26", "2011_09_26_drive_0019_sync", "residential"),
        ("2011_09_30", "2011_09_30_drive_0033_sync", "residential"),
        ("2011_09_26", "2011_09_26_drive_0002_sync", "city"),
        ("2011_09_28", "2011_09_28_drive_0016_sync", "campus"),
    ];

    fn mat(v: &[f64]) -> String {
        v.iter().map(|x| format!("{x:.6e}")).collect::<Vec<_>>().join(" ")
    }

    /// Writes the tree under `root`; returns the path of its split file (frames 0 and 2 of
    /// drive 0002 as the test set).
    pub fn write(root: &Path, width: u32, height: u32, frames: usize) -> Result<PathBuf> {
        // Velodyne axes (x forward, y left, z up) → camera (x right, y down, z forward).
        let r_velo = [0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0];
        for (k, (date, drive, dom)) in DRIVES.iter().enumerate() {
            let seq = Sequence::new(Domain::parse(dom)?, 50 + k as u64, frames.max(2));
            let dd = root.join(date);
            let s0 = seq.stereo(0, 32, 32);
            let kk = seq.rig.intrinsics(width, height);
            let b = s0.baseline;
            let p2 = [kk.fx, 0.0, kk.cx, 0.0, 0.0, kk.fy, kk.cy, 0.0, 0.0, 0.0, 1.0, 0.0];
            let p3 = [kk.fx, 0.0, kk.cx, -kk.fx * b, 0.0, kk.fy, kk.cy, 0.0, 0.0, 0.0, 1.0, 0.0];
            let eye = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
            std::fs::create_dir_all(&dd).map_err(|e| Error::io(&dd, e))?;
            let cam = format!(
                "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\nS_rect_00: {w:.6e} {h:.6e}\nR_rect_00: {r}\nP_rect_00: {p0}\nS_rect_02: {w:.6e} {h:.6e}\nR_rect_02: {r}\nP_rect_02: {p2}\nS_rect_03: {w:.6e} {h:.6e}\nR_rect_03: {r}\nP_rect_03: {p3}\n",
                w = width as f64,
                h = height as f64,
                r = mat(&eye),
                p0 = mat(&p2),
                p2 = mat(&p2),
                p3 = mat(&p3)
            );
            let velo = format!(
                "calib_time: 15-Mar-2012 11:37:16\nR: {}\nT: {}\ndelta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n",
                mat(&r_velo),
                mat(&[0.0, 0.0, 0.0])
            );
            std::fs::write(dd.join("calib_cam_to_cam.txt"), cam).map_err(|e| Error::io(dd.join("calib_cam_to_cam.txt"), e))?;
            std::fs::write(dd.join("calib_velo_to_cam.txt"), velo).map_err(|e| Error::io(dd.join("calib_velo_to_cam.txt"), e))?;
            let dir = dd.join(drive);
            for sub in ["image_02/data", "image_03/data", "velodyne_points/data"] {
                std::fs::create_dir_all(dir.join(sub)).map_err(|e| Error::io(dir.join(sub), e))?;
            }
            for i in 0..frames {
                let s = seq.stereo(i, width, height);
                let name = format!("{i:010}");
                io::save_rgb(&s.left, &dir.join(format!("image_02/data/{name}.png")))?;
                io::save_rgb(&s.right, &dir.join(format!("image_03/data/{name}.png")))?;
                // A sparse scan: every 3rd pixel of every 4th row, back-projected with its depth.
                let mut bytes = Vec::new();
                if let Some(d) = &s.depth_left {
                    for v in (0..height).step_by(4) {
                        for u in (0..width).step_by(3) {
                            let z = d.get(u, v) as f64;
                            if !(z > 0.0 && z < 1000.0) {
                                continue;
                            }
                            let c = kk.backproject(u as f64, v as f64, z);
                            // X_velo = R_veloᵀ · X_cam.
                            let x = [c[2], -c[0], -c[1]];
                            for q in [x[0] as f32, x[1] as f32, x[2] as f32, 0.5] {
                                bytes.extend(q.to_le_bytes());
                            }
                        }
                    }
                }
                let vp = dir.join(format!("velodyne_points/data/{name}.bin"));
                std::fs::write(&vp, bytes).map_err(|e| Error::io(&vp, e))?;
            }
        }
        let split = root.join("eigen_test_files.txt");
        let text = "2011_09_26/2011_09_26_drive_0002_sync 0000000000 l\n2011_09_26/2011_09_26_drive_0002_sync 0000000002 l\n";
        std::fs::write(&split, text).map_err(|e| Error::io(&split, e))?;
        Ok(split)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    /// The calibration files of 2011_09_26 in the exact KITTI text format.
    pub const CAM_TO_CAM: &str = "calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_00: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02
R_00: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00
T_00: 2.573699e-16 -1.059758e-16 1.614870e-16
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_rect_02: 1.242000e+03 3.750000e+02
R_rect_02: 9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 2.827154e-03 9.766976e-04 9.999955e-01
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
S_rect_03: 1.242000e+03 3.750000e+02
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
";
    pub const VELO_TO_CAM: &str = "calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
delta_f: 0.000000e+00 0.000000e+00
delta_c: 0.000000e+00 0.000000e+00
";

    fn calib() -> KittiCalib {
        let p = Path::new("calib_cam_to_cam.txt");
        KittiCalib::from_files(&parse_calib(CAM_TO_CAM, p).unwrap(), &parse_calib(VELO_TO_CAM, Path::new("calib_velo_to_cam.txt")).unwrap())
            .unwrap()
    }

    #[test]
    fn calibration_of_a_real_kitti_day() {
        let c = calib();
        let k = c.intrinsics();
        assert_eq!((k.fx, k.fy, k.cx, k.cy, k.width, k.height), (721.5377, 721.5377, 609.5593, 172.854, 1242, 375));
        // (44.85728 + 339.5242) / 721.5377 = 0.53272 m, the KITTI stereo baseline.
        assert!((c.baseline() - (44.85728 + 339.5242) / 721.5377).abs() < 1e-12);
        assert!((c.baseline() - 0.5327).abs() < 1e-3);
        // Missing keys and wrong counts name the file and the key.
        let short = CAM_TO_CAM.replace("P_rect_03: 7.215377e+02 ", "P_rect_03: ");
        let e = KittiCalib::from_files(
            &parse_calib(&short, Path::new("c.txt")).unwrap(),
            &parse_calib(VELO_TO_CAM, Path::new("v.txt")).unwrap(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("c.txt") && e.contains("P_rect_03") && e.contains("11 numbers"), "{e}");
        assert!(parse_calib("no colon here", Path::new("x.txt")).unwrap_err().to_string().contains("line 1"));
    }

    /// Velodyne points placed on known camera rays at known depths project back to those pixels
    /// and depths (the inverse of the projection, built independently from the matrices).
    #[test]
    fn velodyne_projection_recovers_known_geometry() {
        let c = calib();
        // Invert x = P·Rr·(R·X + T) for a camera point with P's intrinsics: for pixel (u, v) at
        // depth z the rectified camera point (before P's translation column) solves a 3×3 system;
        // we build scanner points by going backwards through rotations (orthonormal: inverse =
        // transpose).
        let p = &c.p_rect_02;
        let scanner_point = |u: f64, v: f64, z: f64| -> [f32; 4] {
            // Solve P[:, :3]·y + P[:, 3] = z·(u, v, 1) for y (upper-triangular: p[4] = p[8] = p[9] = 0).
            let y2 = (z - p[11]) / p[10];
            let y1 = (z * v - p[7] - p[6] * y2) / p[5];
            let y0 = (z * u - p[3] - p[1] * y1 - p[2] * y2) / p[0];
            let y = [y0, y1, y2];
            // cam0 = Rrᵀ·y, X = Rᵀ·(cam0 − T).
            let rr = &c.r_rect_00;
            let c0: Vec<f64> = (0..3).map(|j| rr[j] * y[0] + rr[3 + j] * y[1] + rr[6 + j] * y[2]).collect();
            let d: Vec<f64> = (0..3).map(|i| c0[i] - c.velo_t[i]).collect();
            let r = &c.velo_r;
            let x: Vec<f64> = (0..3).map(|j| r[j] * d[0] + r[3 + j] * d[1] + r[6 + j] * d[2]).collect();
            [x[0] as f32, x[1] as f32, x[2] as f32, 0.5]
        };
        let mut pts = Vec::new();
        let mut want = Vec::new();
        for (u, v, z) in [(100.0, 200.0, 10.0), (600.0, 180.0, 25.0), (1100.0, 300.0, 7.5), (640.0, 360.0, 4.0)] {
            pts.push(scanner_point(u, v, z));
            want.push((u as u32, v as u32, z));
        }
        // A point behind the scanner, and one further along the first pixel's ray (occluded by
        // the nearer one), are dropped.
        pts.push([-5.0, 0.0, 0.0, 0.0]);
        pts.push(scanner_point(100.0, 200.0, 20.0));
        let d = project_velodyne(&pts, &c, &c.p_rect_02, 1242, 375);
        for (u, v, z) in want {
            assert!((d.get(u, v) as f64 - z).abs() < 2e-3 * z, "({u}, {v}): {} vs {z}", d.get(u, v));
        }
        assert_eq!(d.data.iter().filter(|x| **x > 0.0).count(), 4);
    }

    #[test]
    fn velodyne_files_are_whole_points() {
        let mut b = Vec::new();
        for x in [1.0f32, 2.0, 3.0, 0.5, -1.0, 0.0, 4.0, 0.25] {
            b.extend(x.to_le_bytes());
        }
        let p = parse_velodyne(&b, Path::new("0.bin")).unwrap();
        assert_eq!(p, vec![[1.0, 2.0, 3.0, 0.5], [-1.0, 0.0, 4.0, 0.25]]);
        assert!(parse_velodyne(&b[..17], Path::new("0.bin")).unwrap_err().to_string().contains("0.bin"));
    }

    #[test]
    fn categories_are_complete_disjoint_and_match_the_paper() {
        let cats = parse_categories(CATEGORIES, Path::new("kitti_categories.txt")).unwrap();
        let count = |c: &str| cats.iter().filter(|x| x.0 == c).count();
        // The KITTI raw website's pages: 12 road, 21 residential, 28 city, 10 campus drives.
        assert_eq!((count("road"), count("residential_1") + count("residential_2"), count("city"), count("campus")), (12, 21, 28, 10));
        let res2: Vec<&str> = cats.iter().filter(|x| x.0 == "residential_2").map(|x| x.1.as_str()).collect();
        assert_eq!(
            res2,
            ["2011_09_30_drive_0033_sync", "2011_09_30_drive_0034_sync", "2011_10_03_drive_0027_sync", "2011_10_03_drive_0034_sync"]
        );
        let drives: HashSet<&str> = cats.iter().map(|x| x.1.as_str()).collect();
        assert_eq!(drives.len(), cats.len(), "a drive is in two categories");
        let (pre, online) = split_categories(&cats);
        assert_eq!((pre.len(), online.len()), (12 + 17, 4 + 28 + 10));
        assert_eq!(online.first().map(|x| x.0.as_str()), Some("residential_2"));
        assert_eq!(online.last().map(|x| x.0.as_str()), Some("campus"));
        for (_, d) in &cats {
            assert!(d.len() == 26 && is_date(&d[..10]) && d.ends_with("_sync"), "{d}");
        }
    }

    #[test]
    fn split_files_in_monodepth2_format() {
        let t = parse_split_file(
            "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n2011_09_26/2011_09_26_drive_0002_sync 54 l\n",
            Path::new("s.txt"),
        )
        .unwrap();
        assert_eq!(t[0], TestFrame { drive: "2011_09_26_drive_0002_sync".into(), frame: "0000000069".into() });
        assert_eq!(t[1].frame, "0000000054");
        assert!(parse_split_file("a b\n", Path::new("s.txt")).unwrap_err().to_string().contains("line 1"));
    }
}
