//! The samples of a split of a dataset group: rendered from the synthetic world
//! (`data.dataset = "synthetic"`), or read from disk (`"real"`: the `outdoor` group is KITTI raw,
//! `weather` virtual KITTI 2, `indoor` rectified NYU v2), with the paper's splits (METHOD.md §6).

use super::kitti::{self, KittiRaw, TestFrame};
use super::sample::{Sample, VideoSample};
use super::splits::{Group, Split, render_split};
use super::{nyu, vkitti};
use crate::config::{Config, Mode};
use crate::error::{Error, Result};
use std::collections::HashSet;
use std::path::Path;

/// The samples of `split` of `group` under `cfg` (mode, resolution, dataset roots), in order.
pub fn split_samples(cfg: &Config, group: Group, split: Split) -> Result<Vec<Sample>> {
    match cfg.data.dataset.as_str() {
        "synthetic" => Ok(render_split(cfg, group, split, &mut || {})),
        "real" => match group {
            Group::Outdoor => kitti_split(cfg, split),
            Group::Weather => vkitti::split(cfg, split),
            Group::Indoor => nyu::split(cfg, split),
        },
        d => Err(Error::config("data.dataset", format!("'{d}' is not one of synthetic, real"))),
    }
}

/// Whether the dataset of `group` is available under `cfg` (always for the synthetic world; a
/// configured root for real data).
pub fn available(cfg: &Config, group: Group) -> bool {
    cfg.data.dataset == "synthetic"
        || !match group {
            Group::Outdoor => &cfg.data.kitti_root,
            Group::Weather => &cfg.data.vkitti_root,
            Group::Indoor => &cfg.data.nyu_root,
        }
        .is_empty()
}

fn required<'a>(v: &'a str, key: &str) -> Result<&'a Path> {
    if v.is_empty() {
        return Err(Error::config(key, "is empty: set it to the dataset's root folder"));
    }
    Ok(Path::new(v))
}

fn eigen_frames(cfg: &Config) -> Result<Vec<TestFrame>> {
    if cfg.data.kitti_eigen_list.is_empty() {
        return Ok(Vec::new());
    }
    let p = Path::new(&cfg.data.kitti_eigen_list);
    kitti::parse_split_file(&kitti::read_bounded(p, 16 << 20)?, p)
}

fn cap(n: usize, cfg: &Config) -> usize {
    if cfg.data.max_frames_per_sequence > 0 { n.min(cfg.data.max_frames_per_sequence) } else { n }
}

/// KITTI raw: pre-training = road + residential_1, online = residential_2 → city → campus, test
/// = the Eigen frames (with velodyne or precomputed ground truth); Eigen frames are never
/// trained on. Drives of a category that are not on disk are left out (logged).
pub fn kitti_split(cfg: &Config, split: Split) -> Result<Vec<Sample>> {
    let root = required(&cfg.data.kitti_root, "data.kitti_root")?;
    let raw = KittiRaw::open(root)?;
    let cats = if cfg.data.kitti_categories.is_empty() {
        kitti::parse_categories(kitti::CATEGORIES, Path::new("kitti_categories.txt"))?
    } else {
        let p = Path::new(&cfg.data.kitti_categories);
        kitti::parse_categories(&kitti::read_bounded(p, 1 << 20)?, p)?
    };
    let eigen = eigen_frames(cfg)?;
    let gt_dir = (!cfg.data.kitti_gt.is_empty()).then(|| Path::new(&cfg.data.kitti_gt));
    let (w, h) = (cfg.data.width, cfg.data.height);
    let mut out = Vec::new();
    if split == Split::Test {
        if eigen.is_empty() {
            return Err(Error::config("data.kitti_eigen_list", "the KITTI test set is the Eigen split: set this to eigen/test_files.txt"));
        }
        let cat_of = |d: &str| cats.iter().find(|c| c.1 == d).map(|c| c.0.clone()).unwrap_or_else(|| "kitti".into());
        for f in &eigen {
            let Some(d) = raw.drive(&f.drive) else { continue };
            let Some(i) = d.frames.iter().position(|x| *x == f.frame) else {
                return Err(Error::data(&d.dir, format!("Eigen test frame {} is not in image_02/data", f.frame)));
            };
            let domain = cat_of(&d.name);
            out.push(match cfg.mode {
                Mode::Stereo => Sample::Stereo(raw.stereo(d, i, w, h, true, gt_dir, &domain)?),
                Mode::Sfm => {
                    // The pair partner is the next frame (or the previous one at a drive's end).
                    let (a, gap) = if i + 1 < d.frames.len() { (i, 1) } else { (i.saturating_sub(1), 1) };
                    let mut v = raw.video(d, a, gap, w, h, false, gt_dir, &domain)?;
                    v.depth_t = raw.ground_truth(d, &d.frames[i], false, gt_dir)?;
                    Sample::Video(v)
                }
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
        if cfg.mode == Mode::Sfm && !cfg.data.kitti_sfm_root.is_empty() {
            let dump = Path::new(&cfg.data.kitti_sfm_root).join(format!("{name}_02"));
            if dump.is_dir() {
                found += 1;
                out.extend(dump_pairs(&dump, gap, w, h, cat, cfg)?.into_iter().map(Sample::Video));
                continue;
            }
        }
        let Some(d) = raw.drive(name) else {
            tracing::debug!("KITTI drive {name} ({cat}) is not under {}", root.display());
            continue;
        };
        found += 1;
        let n = cap(d.frames.len(), cfg);
        for i in 0..n {
            if excluded.contains(&(d.name.as_str(), d.frames[i].as_str())) {
                continue;
            }
            match cfg.mode {
                Mode::Stereo => out.push(Sample::Stereo(raw.stereo(d, i, w, h, false, None, cat)?)),
                Mode::Sfm if i + gap < d.frames.len() => out.push(Sample::Video(raw.video(d, i, gap, w, h, false, None, cat)?)),
                Mode::Sfm => {}
            }
        }
    }
    if found == 0 {
        return Err(Error::data(root, format!("none of the {} drives of this split is on disk", drives.len())));
    }
    Ok(out)
}

/// Monocular pairs (i, i + gap) of an SC-SfMLearner dump folder (`*.jpg` + `cam.txt`, K at the
/// folder's image size), resized to `width` × `height`.
pub fn dump_pairs(dir: &Path, gap: usize, width: u32, height: u32, domain: &str, cfg: &Config) -> Result<Vec<VideoSample>> {
    let names = super::stream::list_images(dir)?;
    let cam = dir.join("cam.txt");
    let mut out = Vec::new();
    let mut first: Option<(u32, u32)> = None;
    let mut k = None;
    let n = cap(names.len(), cfg);
    let load = |name: &str, first: &mut Option<(u32, u32)>| -> Result<super::Frame> {
        let p = dir.join(name);
        let f = super::io::load_rgb(&p)?;
        match first {
            None => *first = Some((f.width, f.height)),
            Some(s) if *s != (f.width, f.height) => {
                return Err(Error::data(&p, format!("{}x{} image in a folder of {}x{} images", f.width, f.height, s.0, s.1)));
            }
            _ => {}
        }
        Ok(f)
    };
    for i in 0..n {
        if i + gap >= names.len() {
            break;
        }
        let t = load(&names[i], &mut first)?;
        let t1 = load(&names[i + gap], &mut first)?;
        if k.is_none() {
            let text = kitti::read_bounded(&cam, 1 << 16)?;
            k = Some(super::stream::parse_intrinsics(&text, t.width, t.height, &cam)?.k);
        }
        out.push(VideoSample {
            t: t.resized(width, height),
            t1: t1.resized(width, height),
            depth_t: None,
            depth_t1: None,
            k: k.map(|k| k.resized(width, height)),
            t_from_t1: None,
            domain: domain.into(),
            id: format!("{}/{}", dir.display(), names[i]),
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
        cfg.data.dataset = "real".into();
        cfg.data.kitti_root = d.path().display().to_string();
        cfg.data.kitti_eigen_list = list.display().to_string();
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
        cfg.data.kitti_gt = g.display().to_string();
        let test = split_samples(&cfg, Group::Outdoor, Split::Test).unwrap();
        for s in &test {
            assert_eq!(s.gt(true).unwrap().get(3, 3), 7.0);
        }
        std::fs::write(g.join("2011_09_26_drive_0002_sync/0000000000.npy"), b"junk").unwrap();
        let e = split_samples(&cfg, Group::Outdoor, Split::Test).unwrap_err().to_string();
        assert!(e.contains("0000000000.npy"), "{e}");
        cfg.data.kitti_gt.clear();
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
        cfg.data.kitti_sfm_root = dump.display().to_string();
        let pre = split_samples(&cfg, Group::Outdoor, Split::Pretrain).unwrap();
        assert_eq!(pre.len(), 5 + 3);
        let Sample::Video(v) = &pre[0] else { panic!("video expected") };
        assert!(v.id.contains("drive_0015_sync_02"));
        assert!((v.k.unwrap().fx - 60.0 * cfg.data.width as f64 / 104.0).abs() < 1e-9);
        cfg.data.kitti_sfm_root.clear();
        // Without the Eigen list there is no test set, and the error says which key to set.
        cfg.data.kitti_eigen_list.clear();
        let e = split_samples(&cfg, Group::Outdoor, Split::Test).unwrap_err().to_string();
        assert!(e.contains("data.kitti_eigen_list"), "{e}");
    }
}
