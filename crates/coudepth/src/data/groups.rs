//! Which data backs each split of each group: the embedded world's rendering
//! (`data.dataset = "synthetic"`), or a real dataset read from disk (`"real"`: the `outdoor`
//! group is KITTI raw, `weather` virtual KITTI 2, `indoor` rectified NYU v2), with the paper's
//! splits (METHOD.md §6).

use super::sample::Sample;
use super::sets::{Chain, SampleSet, collect};
use super::splits::{Group, Split, render_split};
use super::{kitti, nyu, vkitti};
use crate::config::{Config, Dataset, PretrainGroups};
use crate::error::Result;

/// The samples of `split` of `group` under `cfg` (mode, resolution, dataset roots), in order:
/// rendered into memory for the synthetic world, listed lazily for real datasets.
pub fn split_set(cfg: &Config, group: Group, split: Split) -> Result<Box<dyn SampleSet>> {
    if split == Split::Online {
        super::splits::check_online_order(&cfg.data)?;
    }
    match cfg.data.dataset {
        Dataset::Synthetic => Ok(Box::new(render_split(cfg, group, split, &mut || {}))),
        Dataset::Real => Ok(Box::new(match group {
            Group::Outdoor => kitti::split(&cfg.data, cfg.mode, split)?,
            Group::Weather => vkitti::split(&cfg.data, cfg.mode, split)?,
            Group::Indoor => nyu::split(&cfg.data, cfg.mode, split)?,
        })),
    }
}

/// [`split_set`] read into memory (test sets).
pub fn split_samples(cfg: &Config, group: Group, split: Split) -> Result<Vec<Sample>> {
    collect(split_set(cfg, group, split)?.as_ref())
}

/// The groups pre-training trains on, in order (`data.pretrain_groups`): the online then the
/// other group, or the other group only.
pub fn pretrain_groups(cfg: &Config) -> Vec<Group> {
    match cfg.data.pretrain_groups {
        PretrainGroups::Both => vec![cfg.data.online_group, cfg.data.other_group],
        PretrainGroups::Other => vec![cfg.data.other_group],
    }
}

/// What an online run reads: the online group's online split (the stream) and the replay source,
/// the pre-training splits of the pre-training groups ([`pretrain_groups`]; the first one always,
/// the second when its dataset is available), one part each.
pub fn online_data(cfg: &Config) -> Result<(Box<dyn SampleSet>, Box<dyn SampleSet>)> {
    let stream = split_set(cfg, cfg.data.online_group, Split::Online)?;
    let groups = pretrain_groups(cfg);
    let mut pre = Vec::new();
    for (k, &g) in groups.iter().enumerate() {
        if k == 0 || available(cfg, g) {
            pre.push(split_set(cfg, g, Split::Pretrain)?);
        } else {
            tracing::warn!("the {} group has no dataset root: replay uses the {} pre-training set only", g.name(), groups[0].name());
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Mode;
    use crate::data::kitti;

    #[test]
    fn with_the_other_group_only_replay_draws_from_what_was_pre_trained_on() {
        let mut cfg = Config::tiny();
        cfg.data.frames_per_sequence = 5;
        cfg.data.pretrain_sequences = 1;
        cfg.data.online_group = Group::Weather;
        cfg.data.other_group = Group::Outdoor;
        cfg.data.pretrain_groups = PretrainGroups::Other;
        assert_eq!(pretrain_groups(&cfg), [Group::Outdoor]);
        let (stream, pre) = online_data(&cfg).unwrap();
        // One part: outdoor's 2 pre-training domains (highway, residential) × 4 frames.
        assert_eq!(pre.parts(), [8]);
        for i in 0..pre.count() {
            let d = pre.domain(i).unwrap();
            assert!(d == "highway" || d == "residential", "replay frame {i} is of {d}, not pre-trained on");
        }
        assert!(stream.domain(0).unwrap().contains("overcast"), "the stream is the weather group's");
        cfg.data.pretrain_groups = PretrainGroups::Both;
        assert_eq!(pretrain_groups(&cfg), [Group::Weather, Group::Outdoor]);
        let (_, pre) = online_data(&cfg).unwrap();
        assert_eq!(pre.parts(), [6 * 4, 8], "weather: 6 pre-training domains × 4 frames, then outdoor");
    }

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
