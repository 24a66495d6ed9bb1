//! Pre-training resumed from a checkpoint gives bit-identical parameters to an uninterrupted run.

use coudepth::Config;
use coudepth::train::pretrain::pretrain;

fn small() -> Config {
    let mut c = Config::tiny();
    c.data.frames_per_sequence = 5;
    c.data.pretrain_sequences = 1;
    c.data.other_group = coudepth::config::Group::Indoor;
    c.pretrain.batch_size = 2;
    c.runtime.threads = 1;
    c
}

#[test]
fn resumed_pretraining_is_bit_identical() {
    coudepth::device::set_threads(1).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut c = small();
    c.pretrain.epochs = 2;
    let (straight, s1) = pretrain(&c, &dir.path().join("a"), None, &mut |_| {}).unwrap();

    let mut c1 = small();
    c1.pretrain.epochs = 1;
    let run_b = dir.path().join("b");
    let (_, half) = pretrain(&c1, &run_b, None, &mut |_| {}).unwrap();
    assert_eq!(half.epoch, 1);
    // A finished run returns at once without training.
    let (_, again) = pretrain(&c1, &run_b, None, &mut |_| {}).unwrap();
    assert_eq!(again.step, half.step);
    let (resumed, s2) = pretrain(&c, &run_b, None, &mut |_| {}).unwrap();
    assert_eq!(s1.step, s2.step);
    assert_eq!(s1.loss_mean, s2.loss_mean);
    let va = straight.vs().variables();
    let vb = resumed.vs().variables();
    assert_eq!(va.len(), vb.len());
    for (name, ta) in va {
        let tb = &vb[&name];
        assert!(ta.equal(tb), "parameter {name} differs after resume");
    }
    // The per-step CSV has one row per step across both sessions.
    let csv = std::fs::read_to_string(run_b.join("pretrain.csv")).unwrap();
    assert_eq!(csv.lines().count() as i64, s2.step + 1);
}
