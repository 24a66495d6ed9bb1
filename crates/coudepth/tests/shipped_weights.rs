//! The weights shipped for the demo's halves are what issue 17 asked of them. Installed as a
//! run's pre-training they load and, on the synthetic test sets, the stereo network
//! (`weights/demo-stereo/`) gives metric AbsRel ≤ 0.15 outdoors, far below a constant depth, the
//! untrained network and the mean depth map of the pre-training frames (what image position
//! alone tells); the SfM network (`weights/demo-sfm/`, learned pose and K) gives median-scaled
//! AbsRel ≤ 0.7× the constant's outdoors and indoors (0.53× and 0.60×), below the mean map
//! and the untrained network on both.

use coudepth::config::Group;
use coudepth::eval::suite::{TestSet, suite};
use coudepth::train::shipped::{DEMO_SFM, DEMO_STEREO, Shipped};

/// `shipped` installed as a run's pre-training, loaded (it must not train) and evaluated with
/// the baselines on `groups`' test sets: `abs_rel(row, group)`.
fn evaluate(shipped: Shipped, groups: &[Group]) -> impl Fn(&str, &str) -> f64 {
    let cfg = shipped.config().unwrap();
    let d = tempfile::tempdir().unwrap();
    shipped.install(&cfg, d.path()).unwrap();
    let (learner, _) = coudepth::train::pretrain::pretrain(&cfg, d.path(), None, &mut |_| panic!("the shipped run trained")).unwrap();
    let sets: Vec<TestSet> = groups.iter().map(|&g| TestSet::load(&cfg, g).unwrap()).collect();
    let s = suite(&cfg, &[("shipped", &learner)], &sets, true).unwrap();
    move |row, group| s.rows.iter().find(|(n, _)| n == row).unwrap().1[group].mean.abs_rel
}

#[test]
fn the_shipped_stereo_network_beats_0_15_outdoors_and_every_baseline() {
    let scores = evaluate(DEMO_STEREO, &[Group::Outdoor]);
    let abs_rel = |row: &str| scores(row, "outdoor");
    let (shipped, constant, untrained, mean_map) = (abs_rel("shipped"), abs_rel("constant"), abs_rel("untrained"), abs_rel("mean map"));
    // Issue 17, must-show 1. Measured when shipped: 0.1468, constant 0.6932, untrained 0.8556;
    // other CPU classes' kernels move the third decimal at most.
    assert!(shipped <= 0.15, "shipped network outdoor AbsRel {shipped:.4}");
    assert!(shipped < 0.3 * constant && shipped < 0.3 * untrained, "{shipped:.4} against constant {constant:.4}, untrained {untrained:.4}");
    // Measured: mean map 0.3822. A network at the mean map's level has learned only the layout.
    assert!(shipped < 0.5 * mean_map, "{shipped:.4} against the mean map's {mean_map:.4}");
}

#[test]
fn the_shipped_sfm_network_learns_depth_beyond_the_layout_outdoors_and_indoors() {
    let scores = evaluate(DEMO_SFM, &[Group::Outdoor, Group::Indoor]);
    // Issue 17, must-show 2: 0.7× the constant on both. Measured when shipped (AMD EPYC):
    // outdoor 0.2701 against 0.5079 (0.532×), indoor 0.1597 against 0.2669 (0.598×); mean map
    // 0.3479 / 0.2124, untrained 0.6043 / 0.3062. Other CPU classes move the third decimal.
    for group in ["outdoor", "indoor"] {
        let abs_rel = |row: &str| scores(row, group);
        let (shipped, constant, untrained, mean_map) = (abs_rel("shipped"), abs_rel("constant"), abs_rel("untrained"), abs_rel("mean map"));
        assert!(shipped <= 0.7 * constant, "{group}: shipped {shipped:.4} against constant {constant:.4}");
        assert!(
            shipped < untrained && shipped < mean_map,
            "{group}: {shipped:.4} against untrained {untrained:.4}, mean map {mean_map:.4}"
        );
    }
}
