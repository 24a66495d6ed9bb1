//! The on-disk sequence layout written by `coudepth synth` and read back by the folder loader:
//!
//! ```text
//! DIR/sequence.toml        domain, seed, frames, width, height, fx, fy, cx, cy (pixels),
//!                          baseline (metres), depth_scale (PNG16 value = metres · depth_scale)
//! DIR/poses.txt            one line per frame: world_from_left as 12 numbers (row-major 3×4)
//! DIR/left/000000.png      left RGB
//! DIR/right/000000.png     right RGB (optional)
//! DIR/depth/000000.png     left z-depth, 16-bit PNG (optional)
//! DIR/depth_right/000000.png  right z-depth, 16-bit PNG (optional)
//! ```
//! Users can feed their own recordings in the same layout: `left/` alone (plus `sequence.toml`
//! with the intrinsics) is a monocular stream; `left/` + `right/` a stereo one.

use super::io;
use super::sample::{StereoSample, VideoSample};
use crate::error::{Error, Result};
use crate::geometry::{Intrinsics, Pose};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `sequence.toml`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SequenceMeta {
    /// Domain or recording label.
    pub domain: String,
    /// Scene seed (synthetic) or 0.
    #[serde(default)]
    pub seed: u64,
    /// Number of frames.
    pub frames: usize,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point column, pixels.
    pub cx: f64,
    /// Principal point row, pixels.
    pub cy: f64,
    /// Stereo baseline, metres (0 for monocular).
    #[serde(default)]
    pub baseline: f64,
    /// Depth PNG scale: metres = value / depth_scale.
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f32,
}

fn default_depth_scale() -> f32 {
    256.0
}

impl SequenceMeta {
    /// The `sequence.toml` of a synthetic sequence rendered at `width`×`height` pixels: its
    /// domain, seed and length, the rig's intrinsics at that size and its baseline, depth PNGs
    /// at metres · 256.
    pub fn of_synthetic(seq: &super::synthetic::Sequence, width: u32, height: u32) -> SequenceMeta {
        let k = seq.rig.intrinsics(width, height);
        SequenceMeta {
            domain: seq.domain.name(),
            seed: seq.seed,
            frames: seq.frames,
            width,
            height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            baseline: seq.rig.baseline,
            depth_scale: default_depth_scale(),
        }
    }

    /// The intrinsics.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics { fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy, width: self.width, height: self.height }
    }
}

fn frame_name(i: usize) -> String {
    format!("{i:06}.png")
}

/// Writes a sequence in the layout above. `poses[i]` is `world_from_left` of frame i.
pub struct FolderWriter {
    dir: PathBuf,
    meta: SequenceMeta,
    poses: Vec<Pose>,
}

impl FolderWriter {
    /// Creates the folders under `dir`.
    pub fn create(dir: &Path, meta: SequenceMeta) -> Result<Self> {
        for sub in ["left", "right", "depth", "depth_right"] {
            let p = dir.join(sub);
            std::fs::create_dir_all(&p).map_err(|e| Error::io(&p, e))?;
        }
        Ok(FolderWriter { dir: dir.to_path_buf(), meta, poses: Vec::new() })
    }

    /// Writes frame `i` (views and depths at the meta's resolution) with its pose.
    pub fn write(&mut self, i: usize, s: &StereoSample, world_from_left: Pose) -> Result<()> {
        let n = frame_name(i);
        io::save_rgb(&s.left, &self.dir.join("left").join(&n))?;
        io::save_rgb(&s.right, &self.dir.join("right").join(&n))?;
        if let Some(d) = &s.depth_left {
            io::save_depth_png16(d, self.meta.depth_scale, &self.dir.join("depth").join(&n))?;
        }
        if let Some(d) = &s.depth_right {
            io::save_depth_png16(d, self.meta.depth_scale, &self.dir.join("depth_right").join(&n))?;
        }
        self.poses.push(world_from_left);
        Ok(())
    }

    /// Writes `sequence.toml` and `poses.txt`.
    pub fn finish(self) -> Result<()> {
        let p = self.dir.join("sequence.toml");
        let text = toml::to_string(&self.meta).map_err(|e| Error::data(&p, e.to_string()))?;
        std::fs::write(&p, text).map_err(|e| Error::io(&p, e))?;
        let mut lines = String::new();
        for pose in &self.poses {
            let m = pose.to_3x4();
            let s: Vec<String> = m.iter().map(|v| format!("{v:.9e}")).collect();
            lines.push_str(&s.join(" "));
            lines.push('\n');
        }
        let p = self.dir.join("poses.txt");
        std::fs::write(&p, lines).map_err(|e| Error::io(&p, e))
    }
}

/// Parses `poses.txt` (12 numbers per line, `world_from_camera`).
pub fn parse_poses(text: &str, path: &Path) -> Result<Vec<Pose>> {
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let vals: std::result::Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        let vals = vals.map_err(|e| Error::data(path, format!("line {}: {e}", ln + 1)))?;
        let m: [f64; 12] = vals
            .as_slice()
            .try_into()
            .map_err(|_| Error::data(path, format!("line {}: expected 12 numbers, found {}", ln + 1, vals.len())))?;
        if m.iter().any(|v| !v.is_finite()) {
            return Err(Error::data(path, format!("line {}: non-finite value", ln + 1)));
        }
        out.push(Pose::from_3x4(&m));
    }
    Ok(out)
}

/// A sequence read from the layout above.
#[derive(Clone, Debug)]
pub struct FolderSequence {
    /// Root folder.
    pub dir: PathBuf,
    /// `sequence.toml`.
    pub meta: SequenceMeta,
    /// `world_from_left` per frame (empty when `poses.txt` is absent).
    pub poses: Vec<Pose>,
    frames: Vec<String>,
}

impl FolderSequence {
    /// Opens `dir`: reads `sequence.toml`, `poses.txt` (if present) and lists `left/`.
    pub fn open(dir: &Path) -> Result<Self> {
        let mp = dir.join("sequence.toml");
        let text = std::fs::read_to_string(&mp).map_err(|e| Error::io(&mp, e))?;
        let meta: SequenceMeta = toml::from_str(&text).map_err(|e| Error::data(&mp, e.to_string()))?;
        if meta.width == 0 || meta.height == 0 || !(meta.fx.is_finite() && meta.fy.is_finite() && meta.fx != 0.0 && meta.fy != 0.0) {
            return Err(Error::data(&mp, "width, height, fx and fy must be non-zero"));
        }
        let ld = dir.join("left");
        let mut frames: Vec<String> = std::fs::read_dir(&ld)
            .map_err(|e| Error::io(&ld, e))?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().to_string())
            .filter(|n| {
                let l = n.to_ascii_lowercase();
                l.ends_with(".png") || l.ends_with(".jpg") || l.ends_with(".jpeg")
            })
            .collect();
        frames.sort();
        let pp = dir.join("poses.txt");
        let poses = if pp.exists() {
            let t = std::fs::read_to_string(&pp).map_err(|e| Error::io(&pp, e))?;
            let p = parse_poses(&t, &pp)?;
            if p.len() != frames.len() {
                return Err(Error::data(&pp, format!("{} poses for {} frames in {}", p.len(), frames.len(), ld.display())));
            }
            p
        } else {
            Vec::new()
        };
        Ok(FolderSequence { dir: dir.to_path_buf(), meta, poses, frames })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    fn load_checked(&self, sub: &str, i: usize) -> Result<super::Frame> {
        let p = self.dir.join(sub).join(&self.frames[i]);
        let f = io::load_rgb(&p)?;
        if f.width != self.meta.width || f.height != self.meta.height {
            return Err(Error::data(
                &p,
                format!("{}x{} image, sequence.toml says {}x{}", f.width, f.height, self.meta.width, self.meta.height),
            ));
        }
        Ok(f)
    }

    fn depth(&self, sub: &str, i: usize) -> Result<Option<super::DepthMap>> {
        let p = self.dir.join(sub).join(&self.frames[i]);
        if !p.exists() {
            return Ok(None);
        }
        let d = io::load_depth_png16(&p, self.meta.depth_scale)?;
        if d.width != self.meta.width || d.height != self.meta.height {
            return Err(Error::data(&p, format!("{}x{} depth for {}x{} images", d.width, d.height, self.meta.width, self.meta.height)));
        }
        Ok(Some(d))
    }

    fn check(&self, i: usize) -> Result<()> {
        if i >= self.frames.len() {
            return Err(Error::data(&self.dir, format!("frame {i} out of range ({} frames)", self.frames.len())));
        }
        Ok(())
    }

    /// The stereo pair at frame `i`.
    pub fn stereo(&self, i: usize) -> Result<StereoSample> {
        self.check(i)?;
        Ok(StereoSample {
            left: self.load_checked("left", i)?,
            right: self.load_checked("right", i)?,
            depth_left: self.depth("depth", i)?,
            depth_right: self.depth("depth_right", i)?,
            k: self.meta.intrinsics(),
            baseline: self.meta.baseline,
            domain: self.meta.domain.clone(),
            id: format!("{}/{}", self.dir.display(), self.frames[i]),
        })
    }

    /// The monocular pair (i, i+1).
    pub fn video(&self, i: usize) -> Result<VideoSample> {
        self.check(i + 1)?;
        let t_from_t1 = if self.poses.is_empty() { None } else { Some(self.poses[i].inverse().compose(&self.poses[i + 1])) };
        Ok(VideoSample {
            t: self.load_checked("left", i)?,
            t1: self.load_checked("left", i + 1)?,
            depth_t: self.depth("depth", i)?,
            depth_t1: self.depth("depth", i + 1)?,
            k: Some(self.meta.intrinsics()),
            t_from_t1,
            domain: self.meta.domain.clone(),
            id: format!("{}/{}", self.dir.display(), self.frames[i]),
        })
    }
}
