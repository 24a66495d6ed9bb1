//! Rectified NYU v2 (Bian et al. 2020): the layout, scene categories and the paper's splits
//! (METHOD.md §6).
//!
//! ```text
//! ROOT/train/<scene>/NNNN.jpg … + cam.txt   consecutive frames of one scene (e.g. living_room_0010)
//! ROOT/test/color/NNNN.png|jpg               the 654 test images
//! ROOT/test/depth/NNNN.npy|png               their depth (.npy float metres, or PNG16 millimetres)
//! ROOT/test/cam.txt                          (optional; else NYU's published Kinect intrinsics)
//! ```
//! A scene's category is its name up to the first part that starts with a digit
//! (`living_room_0010` → `living_room`). Categories sorted by name: up to `home_storage` they
//! are pre-training (basement … home_storage), after it online (indoor_balcony … study_room).

use super::io;
use super::sample::{Sample, VideoSample};
use super::sets::LazySet;
use super::splits::Split;
use super::stream::{list_images, parse_intrinsics};
use crate::config::{DataConfig, Mode};
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use std::path::Path;

/// The last pre-training category.
pub const LAST_PRETRAIN: &str = "home_storage";

/// The category of a scene folder name.
pub fn category(scene: &str) -> String {
    let parts: Vec<&str> = scene.split('_').take_while(|p| !p.starts_with(|c: char| c.is_ascii_digit())).collect();
    if parts.is_empty() { scene.to_string() } else { parts.join("_") }
}

/// NYU v2's Kinect colour intrinsics at 640×480 (Silberman et al.).
pub fn default_intrinsics() -> Intrinsics {
    Intrinsics { fx: 518.857901, fy: 519.469611, cx: 325.582449, cy: 253.736166, width: 640, height: 480 }
}

/// The paper's split of NYU under `cfg.data.nyu_root`, read when asked for. Only SfM uses NYU (a
/// stereo config asks for a stereo dataset).
pub fn split(data: &DataConfig, mode: Mode, split: Split) -> Result<LazySet> {
    let Some(root) = data.nyu_root.as_deref() else {
        return Err(Error::config("data.nyu_root", "is empty: set it to the rectified NYU v2 root"));
    };
    if mode != Mode::Sfm {
        return Err(Error::config("data.other_group", "NYU v2 is monocular: the indoor group is for --mode sfm"));
    }
    let (w, h) = (data.width, data.height);
    if split == Split::Test {
        return test_set(&root.join("test"), w, h);
    }
    let tr = root.join("train");
    let mut scenes: Vec<String> = std::fs::read_dir(&tr)
        .map_err(|e| Error::io(&tr, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    scenes.sort_by(|a, b| (category(a), a.clone()).cmp(&(category(b), b.clone())));
    let online = split == Split::Online;
    let gap = data.frame_gap_indoor.max(1);
    let mut out = LazySet::default();
    for s in scenes.iter().filter(|s| (category(s).as_str() > LAST_PRETRAIN) == online) {
        out.extend(super::sets::dump_pairs(&tr.join(s), gap, w, h, &category(s), data)?);
    }
    Ok(out)
}

fn test_set(dir: &Path, w: u32, h: u32) -> Result<LazySet> {
    let color = dir.join("color");
    let names = list_images(&color)?;
    if names.is_empty() {
        return Err(Error::data(&color, "no test images"));
    }
    let mut out = LazySet::default();
    for n in names {
        let (dir, color) = (dir.to_path_buf(), color.clone());
        out.push("nyu", move || test_frame(&dir, &color, &n, w, h));
    }
    Ok(out)
}

fn test_frame(dir: &Path, color: &Path, n: &str, w: u32, h: u32) -> Result<Sample> {
    let cam = dir.join("cam.txt");
    let p = color.join(n);
    let img = io::load_rgb(&p)?;
    let stem = n.rsplit_once('.').map(|x| x.0).unwrap_or(n);
    let dn = dir.join("depth").join(format!("{stem}.npy"));
    let dp = dir.join("depth").join(format!("{stem}.png"));
    let gt = if dn.exists() {
        io::load_depth_npy(&dn)?
    } else if dp.exists() {
        io::load_depth_png16(&dp, 1000.0)?
    } else {
        return Err(Error::data(&p, format!("no depth for this image: neither {} nor {}", dn.display(), dp.display())));
    };
    if (gt.width, gt.height) != (img.width, img.height) {
        return Err(Error::data(&p, format!("{}x{} image with a {}x{} depth map", img.width, img.height, gt.width, gt.height)));
    }
    let k = if cam.exists() {
        parse_intrinsics(&super::io::read_bounded(&cam, 1 << 16)?, img.width, img.height, &cam)?.k
    } else {
        default_intrinsics().resized(img.width, img.height)
    };
    let f = img.resized(w, h);
    Ok(Sample::Video(VideoSample {
        t: f.clone(),
        t1: f,
        depth_t: Some(gt),
        depth_t1: None,
        k: Some(k.resized(w, h)),
        t_from_t1: None,
        domain: "nyu".into(),
        id: p.display().to_string(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn split(cfg: &Config, s: Split) -> Result<Vec<Sample>> {
        crate::data::sets::collect(&super::split(&cfg.data, cfg.mode, s)?)
    }

    #[test]
    fn a_rectified_nyu_tree_gives_the_papers_splits() {
        let d = tempfile::tempdir().unwrap();
        let cam = "518.86 0 31.5\n0 519.47 23.5\n0 0 1\n";
        for (scene, n) in [("basement_0001a", 3), ("home_storage_0001", 4), ("kitchen_0010", 5), ("study_room_0004", 2)] {
            let s = d.path().join("train").join(scene);
            std::fs::create_dir_all(&s).unwrap();
            for i in 0..n {
                image::RgbImage::from_pixel(64, 48, image::Rgb([i as u8 * 20, 40, 80])).save(s.join(format!("{i:04}.jpg"))).unwrap();
            }
            std::fs::write(s.join("cam.txt"), cam).unwrap();
        }
        let t = d.path().join("test");
        std::fs::create_dir_all(t.join("color")).unwrap();
        std::fs::create_dir_all(t.join("depth")).unwrap();
        for i in 0..3 {
            image::RgbImage::from_pixel(64, 48, image::Rgb([200, 40, 80])).save(t.join(format!("color/{i:04}.png"))).unwrap();
            let dm = crate::data::DepthMap { width: 64, height: 48, data: vec![2.5; 64 * 48] };
            io::save_depth_npy(&dm, &t.join(format!("depth/{i:04}.npy"))).unwrap();
        }
        let mut cfg = Config::tiny();
        cfg.mode = Mode::Sfm;
        cfg.data.dataset = crate::config::Dataset::Real;
        cfg.data.nyu_root = Some(d.path().to_path_buf());
        cfg.data.frame_gap_indoor = 1;
        let pre = split(&cfg, Split::Pretrain).unwrap();
        assert_eq!(pre.len(), 2 + 3);
        assert_eq!((pre[0].domain(), pre[4].domain()), ("basement", "home_storage"));
        let online = split(&cfg, Split::Online).unwrap();
        let doms: Vec<&str> = online.iter().map(|s| s.domain()).collect();
        assert_eq!(doms, ["kitchen", "kitchen", "kitchen", "kitchen", "study_room"]);
        let Sample::Video(v) = &online[0] else { panic!("video expected") };
        let k = v.k.unwrap();
        assert!((k.fx - 518.86 * cfg.data.width as f64 / 64.0).abs() < 1e-9);
        let test = split(&cfg, Split::Test).unwrap();
        assert_eq!(test.len(), 3);
        assert_eq!(test[0].gt(false).unwrap().get(10, 10), 2.5);
        // NYU is monocular: a stereo config is told so.
        cfg.mode = Mode::Stereo;
        assert!(split(&cfg, Split::Pretrain).unwrap_err().to_string().contains("monocular"));
        // A test image without depth names the .npy it looked for, not only the .png.
        cfg.mode = Mode::Sfm;
        std::fs::remove_file(t.join("depth/0001.npy")).unwrap();
        let e = split(&cfg, Split::Test).unwrap_err().to_string();
        assert!(e.contains("0001.npy") && e.contains("0001.png") && e.contains("neither"), "{e}");
    }

    #[test]
    fn categories_and_the_pretrain_online_boundary() {
        assert_eq!(category("living_room_0010"), "living_room");
        assert_eq!(category("basement_0001a"), "basement");
        assert_eq!(category("home_storage_0001"), "home_storage");
        assert!(category("home_storage_0001").as_str() <= LAST_PRETRAIN);
        assert!(category("indoor_balcony_0001").as_str() > LAST_PRETRAIN);
        assert!(category("basement_0001").as_str() <= LAST_PRETRAIN && category("study_room_0004").as_str() > LAST_PRETRAIN);
    }
}
