//! The weights shipped for the demo's stereo half (`weights/demo-stereo/`) are what the issue
//! asked of them: installed as a run's pre-training they load and, on the outdoor synthetic
//! test set, give metric AbsRel ≤ 0.15, far below a constant depth and the untrained network,
//! and well below the mean depth map of the pre-training frames (what image position alone
//! tells).

use coudepth::config::Group;
use coudepth::eval::suite::{TestSet, suite};
use coudepth::train::shipped::DEMO_STEREO;

#[test]
fn the_shipped_stereo_network_beats_0_15_outdoors_and_every_baseline() {
    let cfg = DEMO_STEREO.config().unwrap();
    let d = tempfile::tempdir().unwrap();
    DEMO_STEREO.install(&cfg, d.path()).unwrap();
    let (learner, _) = coudepth::train::pretrain::pretrain(&cfg, d.path(), None, &mut |_| panic!("the shipped run trained")).unwrap();
    let sets = [TestSet::load(&cfg, Group::Outdoor).unwrap()];
    let s = suite(&cfg, &[("shipped", &learner)], &sets, true).unwrap();
    let abs_rel = |row: &str| s.rows.iter().find(|(n, _)| n == row).unwrap().1["outdoor"].mean.abs_rel;
    let (shipped, constant, untrained, mean_map) = (abs_rel("shipped"), abs_rel("constant"), abs_rel("untrained"), abs_rel("mean map"));
    // Issue 17, must-show 1. Measured when shipped: 0.1468, constant 0.6932, untrained 0.8556;
    // other CPU classes' kernels move the third decimal at most.
    assert!(shipped <= 0.15, "shipped network outdoor AbsRel {shipped:.4}");
    assert!(shipped < 0.3 * constant && shipped < 0.3 * untrained, "{shipped:.4} against constant {constant:.4}, untrained {untrained:.4}");
    // Measured: mean map 0.3822. A network at the mean map's level has learned only the layout.
    assert!(shipped < 0.5 * mean_map, "{shipped:.4} against the mean map's {mean_map:.4}");
}
