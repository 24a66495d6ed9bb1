//! Virtual KITTI 2: the layout, its camera tables, and the paper's splits (METHOD.md §6).
//!
//! ```text
//! ROOT/SceneNN/<variation>/frames/rgb/Camera_0/rgb_00000.jpg      (Camera_1: right)
//! ROOT/SceneNN/<variation>/frames/depth/Camera_0/depth_00000.png  (uint16, centimetres)
//! ROOT/SceneNN/<variation>/intrinsic.txt   frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]
//! ROOT/SceneNN/<variation>/extrinsic.txt   frame cameraID r1,1 r1,2 r1,3 t1 … r3,3 t3 0 0 0 1
//! ```
//! Pre-training variations 15-deg-left, 15-deg-right, clone, fog, morning; online 30-deg-left,
//! 30-deg-right, overcast, rain, sunset (in that order); per sequence the first 90 % of the frames
//! train, the last 10 % are the test set.

use super::io;
use super::io::read_bounded;
use super::sample::{Sample, StereoSample, VideoSample};
use super::splits::Split;
use crate::config::{DataConfig, Mode};
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use std::path::{Path, PathBuf};

/// Pre-training variations.
pub const PRETRAIN: [&str; 5] = ["15-deg-left", "15-deg-right", "clone", "fog", "morning"];
/// Online variations, in stream order.
pub const ONLINE: [&str; 5] = ["30-deg-left", "30-deg-right", "overcast", "rain", "sunset"];

/// Parses a whitespace table with one header line: rows of `cols` finite numbers.
pub fn parse_table(text: &str, cols: usize, path: &Path) -> Result<Vec<Vec<f64>>> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        if rows.len() >= 1_000_000 {
            return Err(Error::data(path, "more than a million rows"));
        }
        let v: std::result::Result<Vec<f64>, _> = line.split_whitespace().take(cols + 1).map(str::parse::<f64>).collect();
        let v = v.map_err(|_| Error::data(path, format!("line {}: not a row of numbers", i + 1)))?;
        if v.len() != cols || v.iter().any(|x| !x.is_finite()) {
            return Err(Error::data(path, format!("line {}: expected {cols} finite numbers", i + 1)));
        }
        rows.push(v);
    }
    if rows.is_empty() {
        return Err(Error::data(path, "no rows"));
    }
    Ok(rows)
}

/// One sequence (scene × variation).
pub struct VkittiSequence {
    /// `SceneNN/<variation>` folder.
    pub dir: PathBuf,
    /// Variation name.
    pub variation: String,
    /// Frame numbers (from `frames/rgb/Camera_0`), sorted.
    pub frames: Vec<u32>,
    /// Camera 0 intrinsics at the native size.
    pub k: Intrinsics,
    /// Stereo baseline, metres (|t_1 − t_0| of frame 0's extrinsics).
    pub baseline: f64,
}

impl VkittiSequence {
    /// Opens a `SceneNN/<variation>` folder.
    pub fn open(dir: &Path, variation: &str) -> Result<Self> {
        let rgb = dir.join("frames/rgb/Camera_0");
        let mut frames: Vec<u32> = super::stream::list_images(&rgb)?
            .iter()
            .filter_map(|n| n.strip_prefix("rgb_").and_then(|x| x.split('.').next()).and_then(|x| x.parse().ok()))
            .collect();
        frames.sort();
        if frames.is_empty() {
            return Err(Error::data(&rgb, "no rgb_NNNNN images"));
        }
        let first = rgb.join(format!("rgb_{:05}.jpg", frames[0]));
        let (w, h) = image::image_dimensions(&first).map_err(|e| Error::Image { path: first.clone(), message: e.to_string() })?;
        let ip = dir.join("intrinsic.txt");
        let it = parse_table(&read_bounded(&ip, 64 << 20)?, 6, &ip)?;
        let r = it.iter().find(|r| r[1] == 0.0).ok_or_else(|| Error::data(&ip, "no row for camera 0"))?;
        if r[2] <= 0.0 || r[3] <= 0.0 {
            return Err(Error::data(&ip, "non-positive focal length"));
        }
        let k = Intrinsics { fx: r[2], fy: r[3], cx: r[4], cy: r[5], width: w, height: h };
        let ep = dir.join("extrinsic.txt");
        let et = parse_table(&read_bounded(&ep, 64 << 20)?, 18, &ep)?;
        let t = |cam: f64| et.iter().find(|r| r[1] == cam).map(|r| [r[5], r[9], r[13]]);
        let baseline = match (t(0.0), t(1.0)) {
            (Some(a), Some(b)) => ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt(),
            _ => return Err(Error::data(&ep, "needs rows for cameras 0 and 1")),
        };
        Ok(VkittiSequence { dir: dir.to_path_buf(), variation: variation.into(), frames, k, baseline })
    }

    fn rgb(&self, cam: u8, f: u32) -> PathBuf {
        self.dir.join(format!("frames/rgb/Camera_{cam}/rgb_{f:05}.jpg"))
    }

    /// Ground-truth depth (metres) of camera `cam` at frame `f`, native size.
    pub fn depth(&self, cam: u8, f: u32) -> Result<super::DepthMap> {
        let p = self.dir.join(format!("frames/depth/Camera_{cam}/depth_{f:05}.png"));
        let d = io::load_depth_png16(&p, 100.0)?;
        if (d.width, d.height) != (self.k.width, self.k.height) {
            return Err(Error::data(&p, format!("{}x{} depth for {}x{} images", d.width, d.height, self.k.width, self.k.height)));
        }
        Ok(d)
    }

    fn image(&self, cam: u8, f: u32) -> Result<super::Frame> {
        let p = self.rgb(cam, f);
        let im = io::load_rgb(&p)?;
        if (im.width, im.height) != (self.k.width, self.k.height) {
            return Err(Error::data(&p, format!("{}x{} image, the sequence is {}x{}", im.width, im.height, self.k.width, self.k.height)));
        }
        Ok(im)
    }

    /// Frame indices of the training part (first 90 %) or the test part (last 10 %).
    pub fn part(&self, test: bool) -> std::ops::Range<usize> {
        let n = self.frames.len();
        let cut = (n * 9).div_ceil(10).min(n);
        if test { cut..n } else { 0..cut }
    }

    /// The sample at index `i` for `mode` (video pairs (i, i + gap)), resized.
    pub fn sample(&self, mode: Mode, i: usize, gap: usize, w: u32, h: u32, with_gt: bool) -> Result<Sample> {
        let f = self.frames[i];
        let id = format!("{}/{f:05}", self.dir.display());
        let k = self.k.resized(w, h);
        Ok(match mode {
            Mode::Stereo => Sample::Stereo(StereoSample {
                left: self.image(0, f)?.resized(w, h),
                right: self.image(1, f)?.resized(w, h),
                depth_left: if with_gt { Some(self.depth(0, f)?) } else { None },
                depth_right: if with_gt { Some(self.depth(1, f)?) } else { None },
                k,
                baseline: self.baseline,
                domain: self.variation.clone(),
                id,
            }),
            Mode::Sfm => {
                let f1 = self.frames[(i + gap).min(self.frames.len() - 1)];
                Sample::Video(VideoSample {
                    t: self.image(0, f)?.resized(w, h),
                    t1: self.image(0, f1)?.resized(w, h),
                    depth_t: if with_gt { Some(self.depth(0, f)?) } else { None },
                    depth_t1: None,
                    k: Some(k),
                    t_from_t1: None,
                    domain: self.variation.clone(),
                    id,
                })
            }
        })
    }
}

/// The sequences of `variations` under `root` (scene after scene), in order.
pub fn sequences(root: &Path, variations: &[&str]) -> Result<Vec<VkittiSequence>> {
    let mut scenes: Vec<String> = std::fs::read_dir(root)
        .map_err(|e| Error::io(root, e))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with("Scene"))
        .collect();
    scenes.sort();
    let mut out = Vec::new();
    for v in variations {
        for s in &scenes {
            let d = root.join(s).join(v);
            if d.is_dir() {
                out.push(VkittiSequence::open(&d, v)?);
            }
        }
    }
    Ok(out)
}

/// The paper's split of virtual KITTI 2 under `cfg.data.vkitti_root`, read when asked for.
pub fn split(data: &DataConfig, mode: Mode, split: Split) -> Result<super::sets::LazySet> {
    let Some(root) = data.vkitti_root.as_deref() else {
        return Err(Error::config("data.vkitti_root", "is empty: set it to the Virtual KITTI 2 root"));
    };
    let vars: Vec<&str> = match split {
        Split::Pretrain => PRETRAIN.to_vec(),
        Split::Online => ONLINE.to_vec(),
        Split::Test => PRETRAIN.iter().chain(ONLINE.iter()).copied().collect(),
    };
    let seqs = sequences(root, &vars)?;
    if seqs.is_empty() {
        return Err(Error::data(root, "no SceneNN/<variation> folder of this split"));
    }
    let gap = data.frame_gap.max(1);
    let seqs = std::sync::Arc::new(seqs);
    let (mode, w, h, test) = (mode, data.width, data.height, split == Split::Test);
    let mut out = super::sets::LazySet::default();
    for (si, s) in seqs.iter().enumerate() {
        let r = s.part(test);
        let mut n = 0;
        for i in r.clone() {
            if mode == Mode::Sfm && i + gap >= r.end {
                break;
            }
            if data.max_frames_per_sequence > 0 && n >= data.max_frames_per_sequence {
                break;
            }
            let seqs2 = seqs.clone();
            out.push(&s.variation, move || seqs2[si].sample(mode, i, gap, w, h, test));
            n += 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    #[test]
    fn tables_in_the_vkitti2_format() {
        let p = Path::new("intrinsic.txt");
        let t = parse_table(
            "frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]\n0 0 725.0087 725.0087 620.5 187\n0 1 725.0087 725.0087 620.5 187\n",
            6,
            p,
        )
        .unwrap();
        assert_eq!(t[1], vec![0.0, 1.0, 725.0087, 725.0087, 620.5, 187.0]);
        for bad in ["header only\n", "h\n0 0 1 2 3\n", "h\n0 0 1 2 3 x\n", "h\n0 0 1 2 3 4 5\n", "h\n0 0 1 2 3 inf\n"] {
            assert!(parse_table(bad, 6, p).unwrap_err().to_string().contains("intrinsic.txt"), "{bad:?}");
        }
    }

    /// A two-scene tree in the Virtual KITTI 2 layout: images, uint16 centimetre depth, tables.
    fn write_tree(root: &Path, frames: u32) {
        for scene in ["Scene01", "Scene02"] {
            for var in ["clone", "fog", "rain"] {
                let d = root.join(scene).join(var);
                for cam in 0..2 {
                    std::fs::create_dir_all(d.join(format!("frames/rgb/Camera_{cam}"))).unwrap();
                    std::fs::create_dir_all(d.join(format!("frames/depth/Camera_{cam}"))).unwrap();
                    for f in 0..frames {
                        image::RgbImage::from_pixel(40, 12, image::Rgb([f as u8 * 10, 90, 30]))
                            .save(d.join(format!("frames/rgb/Camera_{cam}/rgb_{f:05}.jpg")))
                            .unwrap();
                        // 1234 cm everywhere, 65535 (sky) in the first row.
                        let mut dm = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(40, 12, image::Luma([1234]));
                        for u in 0..40 {
                            dm.put_pixel(u, 0, image::Luma([65535]));
                        }
                        dm.save(d.join(format!("frames/depth/Camera_{cam}/depth_{f:05}.png"))).unwrap();
                    }
                }
                let mut it = String::from("frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]\n");
                let mut et = String::from("frame cameraID r1,1 r1,2 r1,3 t1 r2,1 r2,2 r2,3 t2 r3,1 r3,2 r3,3 t3 0 0 0 1\n");
                for f in 0..frames {
                    for cam in 0..2 {
                        it.push_str(&format!("{f} {cam} 23.36 23.36 19.5 5.5\n"));
                        let tx = if cam == 0 { -100.0 } else { -100.532725 };
                        et.push_str(&format!("{f} {cam} 1 0 0 {tx} 0 1 0 2.0 0 0 1 -3.0 0 0 0 1\n"));
                    }
                }
                std::fs::write(d.join("intrinsic.txt"), it).unwrap();
                std::fs::write(d.join("extrinsic.txt"), et).unwrap();
            }
        }
    }

    fn split(cfg: &Config, s: Split) -> Result<Vec<Sample>> {
        crate::data::sets::collect(&super::split(&cfg.data, cfg.mode, s)?)
    }

    #[test]
    fn a_vkitti2_tree_gives_the_papers_splits() {
        let d = tempfile::tempdir().unwrap();
        write_tree(d.path(), 10);
        let mut cfg = Config::tiny();
        cfg.data.dataset = crate::config::Dataset::Real;
        cfg.data.vkitti_root = Some(d.path().to_path_buf());
        // Pre-training: clone and fog (rain is online) of both scenes, first 9 of 10 frames.
        let pre = split(&cfg, Split::Pretrain).unwrap();
        assert_eq!(pre.len(), 2 * 2 * 9);
        assert_eq!(pre[0].domain(), "clone");
        assert_eq!(pre[18].domain(), "fog");
        let online = split(&cfg, Split::Online).unwrap();
        assert_eq!(online.len(), 2 * 9);
        assert!(online.iter().all(|s| s.domain() == "rain"));
        // Test: the last frame of every sequence, with depth in metres (sky above any cap).
        let test = split(&cfg, Split::Test).unwrap();
        assert_eq!(test.len(), 6);
        let Sample::Stereo(s) = &test[0] else { panic!("stereo expected") };
        assert!(s.id.ends_with("00009"));
        let gt = s.depth_left.as_ref().unwrap();
        assert_eq!((gt.width, gt.height), (40, 12));
        assert!((gt.get(5, 5) - 12.34).abs() < 1e-5 && (gt.get(5, 0) - 655.35).abs() < 1e-3);
        assert!((s.baseline - 0.532725).abs() < 1e-9);
        assert!((s.k.fx - 23.36 * cfg.data.width as f64 / 40.0).abs() < 1e-9);
        // SfM pairs stay inside their part: 8 pairs of the 9 training frames.
        cfg.mode = Mode::Sfm;
        cfg.data.frame_gap = 1;
        assert_eq!(split(&cfg, Split::Online).unwrap().len(), 2 * 8);
        // A depth map of the wrong size is an error naming it.
        let bad = d.path().join("Scene01/rain/frames/depth/Camera_0/depth_00009.png");
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(8, 8).save(&bad).unwrap();
        cfg.mode = Mode::Stereo;
        let e = split(&cfg, Split::Test).unwrap_err().to_string();
        assert!(e.contains("depth_00009.png"), "{e}");
    }

    #[test]
    fn ninety_ten_parts() {
        let s = VkittiSequence {
            dir: PathBuf::new(),
            variation: "clone".into(),
            frames: (0..21).collect(),
            k: Intrinsics { fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0, width: 1, height: 1 },
            baseline: 0.5,
        };
        assert_eq!((s.part(false), s.part(true)), (0..19, 19..21));
    }
}
