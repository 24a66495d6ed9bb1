//! The samples of a split of a dataset group: rendered from the synthetic world
//! (`data.dataset = "synthetic"`), or read from disk (`"real"`: the `outdoor` group is KITTI raw,
//! `weather` virtual KITTI 2, `indoor` rectified NYU v2), with the paper's splits (METHOD.md §6).
//!
//! Real splits are [`LazySet`]s: listing a split reads the folder structure and calibration only,
//! and each sample is read from disk when it is asked for, so a paper-size split never has to fit
//! in memory.

use super::kitti::{self, KittiRaw, TestFrame};
use super::sample::{Sample, VideoSample};
use super::splits::{Group, Split, render_split};
use super::{nyu, vkitti};
use crate::config::{Config, Dataset, Mode};
use crate::error::{Error, Result};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// An ordered, indexable set of samples: a split held in memory (`Vec<Sample>`), read from disk
/// on demand ([`LazySet`]), or rendered on demand (`train::pretrain::SyntheticSet`).
pub trait SampleSet {
    /// Number of samples.
    fn count(&self) -> usize;
    /// Sample `i` (`i < count()`); an error names the file at fault.
    fn sample(&self, i: usize) -> Result<Sample>;
    /// The domain label of sample `i` (cheap where the set knows it without loading).
    fn domain(&self, i: usize) -> Result<String> {
        Ok(self.sample(i)?.domain().to_string())
    }
}

fn out_of_range(i: usize, n: usize) -> Error {
    Error::config("data", format!("sample index {i} out of range ({n} samples)"))
}

impl SampleSet for Vec<Sample> {
    fn count(&self) -> usize {
        self.len()
    }
    fn sample(&self, i: usize) -> Result<Sample> {
        self.get(i).cloned().ok_or_else(|| out_of_range(i, self.len()))
    }
    fn domain(&self, i: usize) -> Result<String> {
        self.get(i).map(|s| s.domain().to_string()).ok_or_else(|| out_of_range(i, self.len()))
    }
}

type Loader = Box<dyn Fn() -> Result<Sample> + Send + Sync>;

/// Samples read from disk when asked for: (domain, loader) per sample.
#[derive(Default)]
pub struct LazySet {
    items: Vec<(String, Loader)>,
}

impl LazySet {
    /// Appends a sample of `domain` that `load` reads.
    pub fn push(&mut self, domain: &str, load: impl Fn() -> Result<Sample> + Send + Sync + 'static) {
        self.items.push((domain.to_string(), Box::new(load)));
    }
    /// Appends all of `other`.
    pub fn extend(&mut self, other: LazySet) {
        self.items.extend(other.items);
    }
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.items.len()
    }
    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

impl SampleSet for LazySet {
    fn count(&self) -> usize {
        self.items.len()
    }
    fn sample(&self, i: usize) -> Result<Sample> {
        (self.items.get(i).ok_or_else(|| out_of_range(i, self.items.len()))?.1)()
    }
    fn domain(&self, i: usize) -> Result<String> {
        self.items.get(i).map(|x| x.0.clone()).ok_or_else(|| out_of_range(i, self.items.len()))
    }
}

/// Several sets one after the other.
pub struct Chain(pub Vec<Box<dyn SampleSet>>);

impl Chain {
    fn locate(&self, mut i: usize) -> Result<(&dyn SampleSet, usize)> {
        let n = self.count();
        for s in &self.0 {
            if i < s.count() {
                return Ok((s.as_ref(), i));
            }
            i -= s.count();
        }
        Err(out_of_range(i, n))
    }
}

impl SampleSet for Chain {
    fn count(&self) -> usize {
        self.0.iter().map(|s| s.count()).sum()
    }
    fn sample(&self, i: usize) -> Result<Sample> {
        let (s, j) = self.locate(i)?;
        s.sample(j)
    }
    fn domain(&self, i: usize) -> Result<String> {
        let (s, j) = self.locate(i)?;
        s.domain(j)
    }
}

/// The samples of `split` of `group` under `cfg` (mode, resolution, dataset roots), in order:
/// rendered into memory for the synthetic world, listed lazily for real datasets.
pub fn split_set(cfg: &Config, group: Group, split: Split) -> Result<Box<dyn SampleSet>> {
    match cfg.data.dataset {
        Dataset::Synthetic => Ok(Box::new(render_split(cfg, group, split, &mut || {}))),
        Dataset::Real => Ok(Box::new(match group {
            Group::Outdoor => kitti_split(cfg, split)?,
            Group::Weather => vkitti::split(cfg, split)?,
            Group::Indoor => nyu::split(cfg, split)?,
        })),
    }
}

/// Every sample of `set`, read into memory.
pub fn collect(set: &dyn SampleSet) -> Result<Vec<Sample>> {
    (0..set.count()).map(|i| set.sample(i)).collect()
}

/// [`split_set`] read into memory (test sets).
pub fn split_samples(cfg: &Config, group: Group, split: Split) -> Result<Vec<Sample>> {
    collect(split_set(cfg, group, split)?.as_ref())
}

/// What an online run reads: the online group's online split (the stream) and the replay source,
/// the pre-training splits of the online group and — when its dataset is available — of the other
/// group.
pub fn online_data(cfg: &Config) -> Result<(Box<dyn SampleSet>, Box<dyn SampleSet>)> {
    let (online, other) = (cfg.data.online_group, cfg.data.other_group);
    let stream = split_set(cfg, online, Split::Online)?;
    let mut pre = vec![split_set(cfg, online, Split::Pretrain)?];
    if available(cfg, other) {
        pre.push(split_set(cfg, other, Split::Pretrain)?);
    } else {
        tracing::warn!("the {} group has no dataset root: replay uses the {} pre-training set only", other.name(), online.name());
    }
    Ok((stream, Box::new(Chain(pre))))
}

/// Whether the dataset of `group` is available under `cfg` (always for the synthetic world; a
/// configured root for real data).
pub fn available(cfg: &Config, group: Group) -> bool {
    cfg.data.dataset == Dataset::Synthetic
        || match group {
            Group::Outdoor => &cfg.data.kitti_root,
            Group::Weather => &cfg.data.vkitti_root,
            Group::Indoor => &cfg.data.nyu_root,
        }
        .is_some()
}

/// The path of an optional root, or an error naming its key.
pub fn required<'a>(v: &'a Option<PathBuf>, key: &str) -> Result<&'a Path> {
    v.as_deref().ok_or_else(|| Error::config(key, "is empty: set it to the dataset's root folder"))
}

fn eigen_frames(cfg: &Config) -> Result<Vec<TestFrame>> {
    let Some(p) = cfg.data.kitti_eigen_list.as_deref() else {
        return Ok(Vec::new());
    };
    kitti::parse_split_file(&kitti::read_bounded(p, 16 << 20)?, p)
}

fn cap(n: usize, cfg: &Config) -> usize {
    if cfg.data.max_frames_per_sequence > 0 { n.min(cfg.data.max_frames_per_sequence) } else { n }
}

/// KITTI raw: pre-training = road + residential_1, online = residential_2 → city → campus, test
/// = the Eigen frames (with velodyne or precomputed ground truth); Eigen frames are never
/// trained on. Drives of a category that are not on disk are left out (logged).
pub fn kitti_split(cfg: &Config, split: Split) -> Result<LazySet> {
    let root = required(&cfg.data.kitti_root, "data.kitti_root")?;
    let raw = Arc::new(KittiRaw::open(root)?);
    let cats = match cfg.data.kitti_categories.as_deref() {
        None => kitti::parse_categories(kitti::CATEGORIES, Path::new("kitti_categories.txt"))?,
        Some(p) => kitti::parse_categories(&kitti::read_bounded(p, 1 << 20)?, p)?,
    };
    let eigen = eigen_frames(cfg)?;
    let gt_dir: Option<PathBuf> = cfg.data.kitti_gt.clone();
    let (w, h, mode) = (cfg.data.width, cfg.data.height, cfg.mode);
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
    let (pre, online) = kitti::split_categories(&cats);
    let drives = if split == Split::Pretrain { pre } else { online };
    let gap = cfg.data.frame_gap.max(1);
    let mut found = 0;
    for (cat, name) in &drives {
        if let (Mode::Sfm, Some(sfm_root)) = (cfg.mode, &cfg.data.kitti_sfm_root) {
            let dump = sfm_root.join(format!("{name}_02"));
            if dump.is_dir() {
                found += 1;
                out.extend(dump_pairs(&dump, gap, w, h, cat, cfg)?);
                continue;
            }
        }
        let Some(di) = raw.drives.iter().position(|d| d.name == *name) else {
            tracing::debug!("KITTI drive {name} ({cat}) is not under {}", root.display());
            continue;
        };
        found += 1;
        let d = &raw.drives[di];
        let n = cap(d.frames.len(), cfg);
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

/// Monocular pairs (i, i + gap) of an SC-SfMLearner dump folder (`*.jpg` + `cam.txt`, K at the
/// folder's image size), resized to `width` × `height`, read when asked for. The folder listing,
/// `cam.txt` and the first image's size are read now; an image of another size is an error
/// naming it when it is loaded.
pub fn dump_pairs(dir: &Path, gap: usize, width: u32, height: u32, domain: &str, cfg: &Config) -> Result<LazySet> {
    let names = super::stream::list_images(dir)?;
    let mut out = LazySet::default();
    let Some(first) = names.first() else { return Ok(out) };
    let fp = dir.join(first);
    let size = image::image_dimensions(&fp).map_err(|e| Error::Image { path: fp.clone(), message: e.to_string() })?;
    let cam = dir.join("cam.txt");
    let k = super::stream::parse_intrinsics(&kitti::read_bounded(&cam, 1 << 16)?, size.0, size.1, &cam)?.k.resized(width, height);
    let names = Arc::new(names);
    let n = cap(names.len(), cfg);
    for i in 0..n {
        if i + gap >= names.len() {
            break;
        }
        let (names, dir, dom) = (names.clone(), dir.to_path_buf(), domain.to_string());
        out.push(domain, move || {
            let load = |name: &str| -> Result<super::Frame> {
                let p = dir.join(name);
                let f = super::io::load_rgb(&p)?;
                if (f.width, f.height) != size {
                    return Err(Error::data(&p, format!("{}x{} image in a folder of {}x{} images", f.width, f.height, size.0, size.1)));
                }
                Ok(f)
            };
            Ok(Sample::Video(VideoSample {
                t: load(&names[i])?.resized(width, height),
                t1: load(&names[i + gap])?.resized(width, height),
                depth_t: None,
                depth_t1: None,
                k: Some(k),
                t_from_t1: None,
                domain: dom.clone(),
                id: format!("{}/{}", dir.display(), names[i]),
            }))
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kitti_fixture_tree_gives_the_papers_splits() {
        let d = tempfile::tempdir().unwrap();
        let (w, h) = (160u32, 48u32);
        let list = kitti::fixture::write(d.path(), w, h, 4).unwrap();
        let mut cfg = Config::tiny();
        cfg.data.dataset = crate::config::Dataset::Real;
        cfg.data.kitti_root = Some(d.path().to_path_buf());
        cfg.data.kitti_eigen_list = Some(list.to_path_buf());
        let pre = split_samples(&cfg, Group::Outdoor, Split::Pretrain).unwrap();
        let online = split_samples(&cfg, Group::Outdoor, Split::Online).unwrap();
        let test = split_samples(&cfg, Group::Outdoor, Split::Test).unwrap();
        // Pre-training: road + residential_1 drives, 4 frames each.
        assert_eq!(pre.len(), 8);
        assert!(pre.iter().all(|s| ["road", "residential_1"].contains(&s.domain())));
        // Online, in order: residential_2 (4) → city (4 minus the 2 Eigen frames) → campus (4).
        let domains: Vec<&str> = online.iter().map(|s| s.domain()).collect();
        assert_eq!(domains, ["residential_2"; 4].iter().chain(&["city"; 2]).chain(&["campus"; 4]).copied().collect::<Vec<_>>());
        let ids: Vec<&str> = online.iter().map(|s| s.id()).collect();
        assert!(!ids.contains(&"2011_09_26_drive_0002_sync/0000000000") && ids.contains(&"2011_09_26_drive_0002_sync/0000000001"));
        // Test: the two Eigen frames, resized for the network, GT at the raw size from the scan.
        assert_eq!(test.len(), 2);
        let Sample::Stereo(t) = &test[0] else { panic!("stereo expected") };
        assert_eq!((t.left.width, t.left.height), (cfg.data.width, cfg.data.height));
        let gt = t.depth_left.as_ref().unwrap();
        assert_eq!((gt.width, gt.height), (w, h));
        // The projected scan reproduces the synthetic depth where it has points.
        let seq = crate::data::synthetic::Sequence::new(crate::data::synthetic::Domain::parse("city").unwrap(), 53, 4);
        let exact = seq.stereo(0, w, h).depth_left.unwrap();
        let mut n = 0;
        for (a, b) in gt.data.iter().zip(&exact.data) {
            if *a > 0.0 {
                assert!((a - b).abs() < 1e-3 * b.max(1.0), "{a} vs {b}");
                n += 1;
            }
        }
        assert!(n > 100, "{n} GT pixels");
        assert!((t.baseline - seq.rig.baseline).abs() < 1e-9);
        // The right camera's GT comes from P_rect_03 and is populated too.
        assert!(t.depth_right.as_ref().unwrap().data.iter().filter(|x| **x > 0.0).count() > 100);
        // Precomputed ground truth (.npy metres, or KITTI PNG16 = metres · 256) replaces the scans.
        let g = d.path().join("gt");
        std::fs::create_dir_all(g.join("2011_09_26_drive_0002_sync")).unwrap();
        let seven = crate::data::DepthMap { width: w, height: h, data: vec![7.0; (w * h) as usize] };
        crate::data::io::save_depth_npy(&seven, &g.join("2011_09_26_drive_0002_sync/0000000000.npy")).unwrap();
        crate::data::io::save_depth_png16(&seven, 256.0, &g.join("2011_09_26_drive_0002_sync/0000000002.png")).unwrap();
        cfg.data.kitti_gt = Some(g.to_path_buf());
        let test = split_samples(&cfg, Group::Outdoor, Split::Test).unwrap();
        for s in &test {
            assert_eq!(s.gt(true).unwrap().get(3, 3), 7.0);
            // The per-drive files are the left camera's: the right camera keeps its own scan
            // projection, never the left camera's file.
            let right = s.gt(false).unwrap();
            assert!(right.data.iter().all(|&x| x != 7.0), "the right camera was given the left camera's ground truth");
        }
        // The right camera's own precomputed files (KITTI depth's layout) are used for it.
        let nine = crate::data::DepthMap { width: w, height: h, data: vec![9.0; (w * h) as usize] };
        let r3 = g.join("2011_09_26_drive_0002_sync/proj_depth/groundtruth/image_03");
        std::fs::create_dir_all(&r3).unwrap();
        for f in ["0000000000", "0000000002"] {
            crate::data::io::save_depth_png16(&nine, 256.0, &r3.join(format!("{f}.png"))).unwrap();
        }
        let test = split_samples(&cfg, Group::Outdoor, Split::Test).unwrap();
        for s in &test {
            assert_eq!((s.gt(true).unwrap().get(3, 3), s.gt(false).unwrap().get(3, 3)), (7.0, 9.0));
        }
        std::fs::write(g.join("2011_09_26_drive_0002_sync/0000000000.npy"), b"junk").unwrap();
        let e = split_samples(&cfg, Group::Outdoor, Split::Test).unwrap_err().to_string();
        assert!(e.contains("0000000000.npy"), "{e}");
        cfg.data.kitti_gt = None;
        // SfM: pairs (i, i + gap) per drive.
        cfg.mode = Mode::Sfm;
        cfg.data.frame_gap = 1;
        let pre = split_samples(&cfg, Group::Outdoor, Split::Pretrain).unwrap();
        assert_eq!(pre.len(), 6);
        let Sample::Video(v) = &pre[0] else { panic!("video expected") };
        assert!(v.k.is_some());
        // The SC-SfMLearner dump layout replaces a drive's raw frames when present.
        let dump = d.path().join("dump");
        let dd = dump.join("2011_09_26_drive_0015_sync_02");
        std::fs::create_dir_all(&dd).unwrap();
        for i in 0..6 {
            image::RgbImage::from_pixel(104, 32, image::Rgb([i * 30, 10, 10])).save(dd.join(format!("{i:010}.jpg"))).unwrap();
        }
        std::fs::write(dd.join("cam.txt"), "60.0 0 51.5\n0 60.0 15.5\n0 0 1\n").unwrap();
        cfg.data.kitti_sfm_root = Some(dump.to_path_buf());
        let pre = split_samples(&cfg, Group::Outdoor, Split::Pretrain).unwrap();
        assert_eq!(pre.len(), 5 + 3);
        let Sample::Video(v) = &pre[0] else { panic!("video expected") };
        assert!(v.id.contains("drive_0015_sync_02"));
        assert!((v.k.unwrap().fx - 60.0 * cfg.data.width as f64 / 104.0).abs() < 1e-9);
        cfg.data.kitti_sfm_root = None;
        // Splits are read on demand: listing is cheap, and a file removed after listing is an
        // error naming it when (and only when) its sample is loaded.
        cfg.mode = Mode::Stereo;
        let set = split_set(&cfg, Group::Outdoor, Split::Online).unwrap();
        assert_eq!(set.count(), 10);
        assert_eq!(set.domain(9).unwrap(), "campus");
        std::fs::remove_file(d.path().join("2011_09_28/2011_09_28_drive_0016_sync/image_03/data/0000000003.png")).unwrap();
        assert!(set.sample(8).is_ok());
        let e = set.sample(9).unwrap_err().to_string();
        assert!(e.contains("image_03/data/0000000003.png"), "{e}");
        cfg.mode = Mode::Sfm;
        // Without the Eigen list there is no test set, and the error says which key to set.
        cfg.data.kitti_eigen_list = None;
        let e = split_samples(&cfg, Group::Outdoor, Split::Test).unwrap_err().to_string();
        assert!(e.contains("data.kitti_eigen_list"), "{e}");
    }
}
