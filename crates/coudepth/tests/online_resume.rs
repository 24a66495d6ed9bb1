//! Online learning stopped and resumed gives bit-identical parameters and replay contents to an
//! uninterrupted run (CPU, one thread).

use coudepth::Config;
use coudepth::data::splits::{Group, Split};
use coudepth::train::Learner;
use coudepth::train::online::{OnlineInputs, run_online};
use coudepth::train::pretrain::render_split;

fn cfg(method: &str) -> Config {
    let mut c = Config::tiny();
    c.data.frames_per_sequence = 5;
    c.data.pretrain_sequences = 1;
    c.runtime.threads = 1;
    c.online.method = coudepth::config::Method::parse(method).unwrap();
    c
}

#[test]
fn resumed_online_learning_is_bit_identical() {
    coudepth::device::set_threads(1).unwrap();
    let c = cfg("prop");
    let stream = render_split(&c, Group::Outdoor, Split::Online, &mut || {});
    let pre = render_split(&c, Group::Indoor, Split::Pretrain, &mut || {});
    let n = stream.len();
    assert!(n >= 12);
    let dir = tempfile::tempdir().unwrap();
    let make = || {
        coudepth::rng::seed_torch(7);
        Learner::new(&c, tch::Device::Cpu).unwrap()
    };
    // A tight tracker so that many steps have D_t > 1 and the memory fills.
    let inputs = |stop| OnlineInputs { stream: &stream, pretrain_set: &pre, tracker_init: (0.2, 1e-5), stop_after: stop };
    let (a, sa) = run_online(&c, make(), &inputs(None), &dir.path().join("a"), &mut |_| {}).unwrap();
    let run_b = dir.path().join("b");
    let (_, half) = run_online(&c, make(), &inputs(Some(5)), &run_b, &mut |_| {}).unwrap();
    assert_eq!(half.position, 5);
    let (b, sb) = run_online(&c, make(), &inputs(None), &run_b, &mut |_| {}).unwrap();
    assert!(sa.finished && sb.finished);
    assert_eq!(sa.step as usize, n);
    assert_eq!(sa.tracker, sb.tracker);
    assert_eq!(sa.replay, sb.replay, "replay contents differ");
    assert!(!sa.replay.entries.is_empty(), "nothing was stored: the test would prove little");
    for (name, ta) in a.vs().variables() {
        assert!(ta.equal(&b.vs().variables()[&name]), "{name} differs after resume");
    }
    // The CSV has one row per step, and the domain boundaries were recorded.
    let csv = std::fs::read_to_string(run_b.join("online.csv")).unwrap();
    assert_eq!(csv.lines().count(), n + 1);
    assert_eq!(sa.boundaries.len(), 2);
    assert!(run_b.join("domains").read_dir().unwrap().count() == 3);
}
