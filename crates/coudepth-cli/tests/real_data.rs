//! `coudepth eval` and `coudepth online` on a generated KITTI-layout tree (the exact file names,
//! folder nesting, PNGs, calibration text and velodyne binaries of KITTI raw).

use std::process::Command;

fn run(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_coudepth")).args(args).env("RUST_LOG", "warn").output().expect("run coudepth");
    (o.status.success(), String::from_utf8_lossy(&o.stdout).to_string(), String::from_utf8_lossy(&o.stderr).to_string())
}

fn ok(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_coudepth")).args(args).env("RUST_LOG", "warn").output().expect("run coudepth");
    let (out, err) = (String::from_utf8_lossy(&o.stdout).to_string(), String::from_utf8_lossy(&o.stderr).to_string());
    assert!(o.status.success(), "coudepth {args:?} failed:\n{out}\n{err}");
    out
}

#[test]
fn eval_and_online_on_a_kitti_layout_tree() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("kitti_raw");
    coudepth::data::kitti::fixture::write(&root, 192, 64, 4).unwrap();
    let pre = dir.path().join("pre");
    let (p, r) = (pre.to_str().unwrap(), root.to_str().unwrap());
    ok(&[
        "pretrain",
        "--out",
        p,
        "--set",
        "pretrain.epochs=1",
        "--set",
        "data.frames_per_sequence=4",
        "--set",
        "data.pretrain_sequences=1",
    ]);
    // Evaluation on the Eigen frames of the tree (the split file is found under the root).
    let out = ok(&["eval", "--run", p, "--dataset", "kitti", "--root", r, "--baselines"]);
    assert!(out.contains("| pretrained |") && out.contains("| constant |"), "{out}");
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(pre.join("eval/kitti/metrics.json")).unwrap()).unwrap();
    let rows = m["rows"].as_array().unwrap();
    let trained = rows.iter().find(|r| r[0] == "pretrained").unwrap();
    let res = &trained[1]["outdoor"];
    assert_eq!(res["frames"], 2, "{res}");
    let abs_rel = res["mean"]["abs_rel"].as_f64().unwrap();
    assert!(abs_rel.is_finite() && abs_rel > 0.0, "{abs_rel}");
    assert!(pre.join("eval/kitti/qualitative.png").exists());
    assert!(out.contains("on the KITTI test set") && !out.contains("synthetic"), "{out}");

    // A frame whose velodyne scan is empty is left out, and stderr says so.
    let vp = root.join("2011_09_26/2011_09_26_drive_0002_sync/velodyne_points/data/0000000002.bin");
    let scan = std::fs::read(&vp).unwrap();
    std::fs::write(&vp, b"").unwrap();
    let (good, out, err) = run(&["eval", "--run", p, "--dataset", "kitti", "--root", r]);
    assert!(good, "{out}\n{err}");
    assert!(err.contains("1 of 2 frames left out"), "{err}");
    assert!(out.contains("(1 frames; 1 left out without ground truth)"), "{out}");
    std::fs::write(&vp, scan).unwrap();
    // An Eigen list whose drives are not under the root: an error, not a table of zeros.
    let list = dir.path().join("elsewhere.txt");
    std::fs::write(&list, "2011_10_03/2011_10_03_drive_0047_sync 0000000000 l\n").unwrap();
    let l = format!("data.kitti_eigen_list={}", list.display());
    let (good, out, err) = run(&["eval", "--run", p, "--dataset", "kitti", "--root", r, "--set", &l]);
    assert!(!good, "an evaluation of 0 frames succeeded:\n{out}");
    assert!(err.contains("0 frames") && err.contains("data.kitti_root"), "{err}");
    assert!(err.contains("2011_10_03_drive_0047_sync"), "the missing drive is not named: {err}");
    // Online learning over the KITTI online split: residential_2 → city (Eigen frames left out) → campus.
    let on = dir.path().join("online");
    let out = ok(&["online", "--from", p, "--dataset", "kitti", "--root", r, "--method", "prop", "--out", on.to_str().unwrap()]);
    assert!(out.contains("10 steps over 10 frames"), "{out}");
    let csv = std::fs::read_to_string(on.join("online.csv")).unwrap();
    let domains: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').nth(2).unwrap()).collect();
    assert_eq!(domains[0], "residential_2");
    assert_eq!(domains[4], "city");
    assert_eq!(domains[9], "campus");
    let cfg = std::fs::read_to_string(on.join("config.toml")).unwrap();
    assert!(cfg.contains("dataset = \"real\"") && cfg.contains("kitti_root"), "{cfg}");
}
