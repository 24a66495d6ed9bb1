//! Geometry conventions on real RGB-D frames with poses (skipped when ../shared/data is absent).

use coudepth::eval::realframes::{RgbdCamera, RgbdSequence};
use std::path::PathBuf;

fn data(name: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data").join(name);
    if p.join("pose.txt").exists() {
        Some(p)
    } else {
        eprintln!("skipping: {} is absent", p.display());
        None
    }
}

#[test]
fn icl_nuim_with_negative_fy_warps_consistently() {
    let Some(dir) = data("slambook2_iclnuim_rgbd") else { return };
    let seq = RgbdSequence::load(&dir, &RgbdCamera::ICL_NUIM).unwrap();
    let r = seq.pair_errors(None).unwrap();
    let first = &r[0];
    assert!(first.gt.unwrap() < 0.2 * first.no_motion, "{first:?}");
    // With the sign of fy flipped the same data no longer fits.
    let wrong = RgbdSequence::load(&dir, &RgbdCamera { depth_scale: 5000.0, fxfycxcy: [481.2, 480.0, 319.5, 239.5] })
        .unwrap()
        .pair_errors(None)
        .unwrap();
    assert!(wrong[0].gt.unwrap() > 2.0 * first.gt.unwrap(), "{:?} vs {:?}", wrong[0], first);
}

#[test]
fn kinect_frames_warp_better_than_no_motion() {
    let Some(dir) = data("slambook2_rgbd_kinect") else { return };
    let seq = RgbdSequence::load(&dir, &RgbdCamera::KINECT).unwrap();
    for p in seq.pair_errors(None).unwrap() {
        assert!(p.gt.unwrap() < 0.8 * p.no_motion, "{p:?}");
    }
}
