//! Integration tests: the real `coudepth` binary on tiny embedded data.

use coudepth::data::folder::FolderSequence;
use coudepth::data::synthetic::{Domain, Sequence};
use std::path::Path;
use std::process::Command;

fn coudepth(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_coudepth")).args(args).env("RUST_LOG", "warn").output().expect("run coudepth")
}

fn ok(args: &[&str]) -> String {
    let o = coudepth(args);
    assert!(
        o.status.success(),
        "coudepth {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).to_string()
}

#[test]
fn help_documents_every_command() {
    let out = ok(&["--help"]);
    for c in ["demo", "synth", "pretrain", "eval", "report", "bench"] {
        assert!(out.contains(c), "--help lacks {c}:\n{out}");
    }
}

#[test]
fn synth_lists_domains_one_per_line() {
    let out = ok(&["synth", "--list"]);
    let lines: Vec<&str> = out.lines().collect();
    for d in ["city", "residential", "highway", "campus", "rooms", "corridor", "office", "kitchen", "city-fog", "rooms-night"] {
        assert!(lines.contains(&d), "{d} missing from --list");
    }
    for l in &lines {
        Domain::parse(l).unwrap();
    }
}

#[test]
fn synth_writes_a_layout_that_reads_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("seq");
    let o = out.to_str().unwrap();
    ok(&["synth", "--domain", "office-dusk", "--frames", "5", "--out", o, "--width", "96", "--height", "64", "--seed", "3"]);
    assert!(out.join("contact_sheet.png").exists());
    let fs = FolderSequence::open(&out).unwrap();
    assert_eq!(fs.len(), 5);
    let seq = Sequence::new(Domain::parse("office-dusk").unwrap(), 3, 5);
    for i in [0, 3] {
        let disk = fs.stereo(i).unwrap();
        let mem = seq.stereo(i, 96, 64);
        assert_eq!(disk.left.data, mem.left.data, "left image {i}");
        assert_eq!(disk.right.data, mem.right.data, "right image {i}");
        assert_eq!(disk.k, mem.k);
        assert_eq!(disk.baseline, mem.baseline);
        let (a, b) = (disk.depth_left.unwrap(), mem.depth_left.unwrap());
        for (x, y) in a.data.iter().zip(&b.data) {
            // PNG16 at 1/256 m per step.
            assert!((x - y).abs() <= 0.5 / 256.0 + 1e-6, "{x} vs {y}");
        }
        let pm = seq.world_from_left(i).to_3x4();
        let pd = fs.poses[i].to_3x4();
        for (x, y) in pm.iter().zip(pd) {
            assert!((x - y).abs() < 1e-8);
        }
    }
    let v = fs.video(2).unwrap();
    let want = seq.t_from_t1(2).to_3x4();
    for (x, y) in want.iter().zip(v.t_from_t1.unwrap().to_3x4()) {
        assert!((x - y).abs() < 1e-8);
    }
    // A truncated image is an error naming the file, not a panic.
    std::fs::write(out.join("left").join("000001.png"), b"\x89PNG\r\n").unwrap();
    let e = fs.stereo(1).unwrap_err().to_string();
    assert!(e.contains("000001.png"), "{e}");
}

#[test]
fn bad_config_and_device_give_clear_errors() {
    let o = coudepth(&["pretrain", "--out", "/nonexistent/x", "--set", "pretrain.lrr=1"]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("pretrain.lrr"), "{e}");
    if !tch::Cuda::is_available() {
        let dir = tempfile::tempdir().unwrap();
        let o = coudepth(&["pretrain", "--out", dir.path().to_str().unwrap(), "--device", "cuda:0"]);
        assert!(!o.status.success());
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains("CUDA is not available"), "{e}");
    }
}

fn abs_rel(v: &serde_json::Value, row: &str, set: &str) -> f64 {
    let rows = v["rows"].as_array().unwrap();
    let r = rows.iter().find(|r| r[0] == row).unwrap();
    r[1][set]["mean"]["abs_rel"].as_f64().unwrap()
}

#[test]
fn stereo_pretraining_learns_depth() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let r = run.to_str().unwrap();
    ok(&["pretrain", "--mode", "stereo", "--out", r, "--set", "pretrain.epochs=1", "--set", "data.other_group=weather", "--threads", "2"]);
    assert!(run.join("checkpoint/model.safetensors").exists());
    assert!(run.join("config.toml").exists());
    let csv = std::fs::read_to_string(run.join("pretrain.csv")).unwrap();
    assert!(csv.lines().count() > 100);
    let md = ok(&["eval", "--run", r, "--baselines", "--groups", "outdoor"]);
    assert!(md.contains("AbsRel"));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("eval/metrics.json")).unwrap()).unwrap();
    let (p, u, c) = (abs_rel(&v, "pretrained", "outdoor"), abs_rel(&v, "untrained", "outdoor"), abs_rel(&v, "constant", "outdoor"));
    assert!(p < 0.75 * c && p < 0.75 * u, "pretrained {p} vs constant {c} / untrained {u}");
    // The mean depth map of the pre-training frames: the layout alone (road below, sky above)
    // beats a constant outdoors, and one stereo epoch must learn more than that layout
    // (measured: pretrained 0.314, mean map 0.381, constant 0.686).
    let m = abs_rel(&v, "mean map", "outdoor");
    assert!(m < 0.75 * c, "mean map {m} vs constant {c}");
    assert!(p < 0.95 * m, "pretrained {p} vs mean map {m}");
    assert!(run.join("eval/qualitative.png").exists());
    let rep = ok(&["report", r]);
    assert!(rep.contains("pretrained"));
}

#[test]
fn diffnet_pretraining_learns_depth() {
    // The paper's comparison network, selected by `model.network`: one tiny stereo epoch must
    // beat both an untrained DiffNet and the constant-depth baseline clearly; an SfM epoch
    // (HRNet depth net + CBAM pose net) must lower the self-supervised loss.
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("stereo");
    let r = run.to_str().unwrap();
    let net = ["--set", "model.network=diffnet", "--threads", "2"];
    let mut args = vec!["pretrain", "--mode", "stereo", "--out", r, "--set", "pretrain.epochs=1", "--set", "data.other_group=weather"];
    args.extend(net);
    ok(&args);
    assert!(std::fs::read_to_string(run.join("config.toml")).unwrap().contains("diffnet"));
    ok(&["eval", "--run", r, "--baselines", "--groups", "outdoor"]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("eval/metrics.json")).unwrap()).unwrap();
    let (p, u, c) = (abs_rel(&v, "pretrained", "outdoor"), abs_rel(&v, "untrained", "outdoor"), abs_rel(&v, "constant", "outdoor"));
    assert!(p < 0.75 * c && p < 0.75 * u, "DiffNet pretrained {p} vs constant {c} / untrained {u}");
    let run = dir.path().join("sfm");
    let r = run.to_str().unwrap();
    let mut args = vec!["pretrain", "--mode", "sfm", "--out", r, "--set", "pretrain.epochs=1", "--set", "pretrain.lr=2e-4"];
    args.extend(net);
    ok(&args);
    let csv = std::fs::read_to_string(run.join("pretrain.csv")).unwrap();
    let loss: Vec<f64> = csv.lines().skip(1).map(|l| l.split(',').nth(2).unwrap().parse().unwrap()).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let k = loss.len() / 4;
    assert!(k >= 10 && mean(&loss[loss.len() - k..]) < mean(&loss[..k]), "SfM loss did not fall: {loss:?}");
}

#[test]
fn the_untrained_row_is_the_runs_own_initialisation() {
    // "Before" in eval (depth metrics and learned intrinsics) must be the network the run
    // started from: with zero epochs the saved checkpoint is that start, so the "untrained"
    // and "pretrained" rows must agree exactly; a differently seeded run must not.
    let dir = tempfile::tempdir().unwrap();
    let mut rows = Vec::new();
    for (name, seed) in [("a", "seed=0"), ("b", "seed=5")] {
        let run = dir.path().join(name);
        let r = run.to_str().unwrap();
        ok(&["pretrain", "--mode", "sfm", "--out", r, "--set", "pretrain.epochs=0", "--set", seed]);
        let md = ok(&["eval", "--run", r, "--baselines", "--groups", "outdoor"]);
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("eval/metrics.json")).unwrap()).unwrap();
        let (p, u) = (abs_rel(&v, "pretrained", "outdoor"), abs_rel(&v, "untrained", "outdoor"));
        assert_eq!(p, u, "run {name}: pretrained {p} vs untrained {u} after zero epochs");
        // The intrinsics error table: the untrained and pretrained rows carry the same numbers.
        let k_row = |who: &str| {
            let line = md
                .lines()
                .find(|l| l.starts_with(&format!("| {who} | outdoor | ")))
                .unwrap_or_else(|| panic!("no {who} intrinsics row in\n{md}"));
            line.split('|').skip(3).map(str::trim).filter(|c| !c.is_empty()).map(String::from).collect::<Vec<_>>()
        };
        assert_eq!(k_row("untrained"), k_row("pretrained"), "run {name}");
        rows.push(u);
    }
    assert_ne!(rows[0], rows[1], "seeds 0 and 5 gave the same untrained network");
}

#[test]
fn middlebury_adaptation_lowers_the_self_supervised_loss() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/middlebury2006_aloe");
    if !root.join("aloeL.jpg").exists() {
        eprintln!("skipping: {} is absent", root.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let r = run.to_str().unwrap();
    ok(&["pretrain", "--out", r, "--set", "pretrain.epochs=0"]);
    let out = dir.path().join("mb");
    let txt = ok(&[
        "eval",
        "--run",
        r,
        "--dataset",
        "middlebury",
        "--root",
        root.to_str().unwrap(),
        "--adapt-steps",
        "16",
        "--size",
        "320x288",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(txt.contains("EPE") && txt.contains("Middlebury 2006 Aloe, left disparity at 1282x1110 (network input 320x288"), "{txt}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("middlebury.json")).unwrap()).unwrap();
    let (b, a) = (v["loss_before"].as_f64().unwrap(), v["loss_after"].as_f64().unwrap());
    assert!(a < b, "loss {b} -> {a}");
    assert!(v["after"]["epe"].as_f64().unwrap().is_finite());
}

/// A textured left view and its right view shifted by `d` pixels (x_right = x_left − d), with the
/// left disparity `d` where the right view sees the point and ∞ (unknown) in the first `d`
/// columns of the left view, whose points fall outside the right image.
fn shifted_pair(w: u32, h: u32, d: u32, seed: u32) -> (image::RgbImage, image::RgbImage, Vec<f32>) {
    let tex = |x: i64, y: i64| -> image::Rgb<u8> {
        let v = ((x * 37 + y * 101 + seed as i64 * 7919).wrapping_mul(2654435761) >> 7) as u8;
        image::Rgb([v, v.wrapping_mul(3), v.wrapping_add(90)])
    };
    let left = image::RgbImage::from_fn(w, h, |x, y| tex(x as i64, y as i64));
    let right = image::RgbImage::from_fn(w, h, |x, y| tex(x as i64 + d as i64, y as i64));
    let gt = (0..h).flat_map(|_| (0..w).map(move |x| if x >= d { d as f32 } else { f32::INFINITY })).collect();
    (left, right, gt)
}

#[test]
fn stereo_benchmarks_in_the_middlebury_2014_and_kitti_2015_layouts() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let r = run.to_str().unwrap();
    ok(&["pretrain", "--out", r, "--set", "pretrain.epochs=0"]);
    // Middlebury 2014: two scene folders (im0, im1, disp0.pfm, calib.txt) in a set folder.
    let set = dir.path().join("mb2014");
    for (k, scene) in ["Adirondack-perfect", "Motorcycle-perfect"].iter().enumerate() {
        let sd = set.join(scene);
        std::fs::create_dir_all(&sd).unwrap();
        let (l, rt, gt) = shifted_pair(70, 45, 4, k as u32);
        l.save(sd.join("im0.png")).unwrap();
        rt.save(sd.join("im1.png")).unwrap();
        coudepth::data::io::save_pfm(&sd.join("disp0.pfm"), 70, 45, &gt).unwrap();
        std::fs::write(
            sd.join("calib.txt"),
            "cam0=[80 0 35; 0 80 22; 0 0 1]\ncam1=[80 0 35; 0 80 22; 0 0 1]\ndoffs=0\nbaseline=100\nwidth=70\nheight=45\nndisp=16\n",
        )
        .unwrap();
    }
    let out = dir.path().join("o");
    let base = ["eval", "--run", r, "--adapt-steps", "2", "--out", out.to_str().unwrap()];
    let one = set.join("Motorcycle-perfect");
    let txt = ok(&[&base[..], &["--dataset", "middlebury", "--root", one.to_str().unwrap()]].concat());
    // Default input: the native 70x45 rounded to multiples of 32.
    assert!(txt.contains("Middlebury Motorcycle-perfect, left disparity at 70x45 (network input 64x64, 1 pair(s))"), "{txt}");
    // With --adapt-every, a row after every 2 steps and the end; the JSON has them too.
    let txt = ok(&[&base[..], &["--dataset", "middlebury", "--root", one.to_str().unwrap(), "--adapt-every", "2"]].concat());
    let rows: Vec<&str> = txt.lines().filter(|l| l.starts_with("| after")).collect();
    assert_eq!(rows.len(), 1, "{txt}");
    let txt =
        ok(&["eval", "--run", r, "--adapt-steps", "5", "--adapt-every", "2", "--dataset", "middlebury", "--root", one.to_str().unwrap()]);
    let rows: Vec<&str> = txt.lines().filter(|l| l.starts_with("| after")).map(|l| l.split(" |").next().unwrap()).collect();
    assert_eq!(rows, ["| after 2 steps", "| after 4 steps", "| after 5 steps"], "{txt}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("middlebury.json")).unwrap()).unwrap();
    assert_eq!(v["progress"].as_array().unwrap().len(), 1, "{v}");
    assert_eq!(v["progress"][0]["errors"], v["after"], "{v}");
    let o = coudepth(&["eval", "--run", r, "--adapt-every", "2"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("--adapt-every") && e.contains("synthetic"), "{e}");
    let o = coudepth(&["eval", "--run", r, "--adapt-steps", "2"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("--adapt-steps") && e.contains("--dataset synthetic"), "{e}");
    let txt = ok(&[&base[..], &["--dataset", "middlebury", "--root", set.to_str().unwrap(), "--size", "96x64"]].concat());
    assert!(txt.contains("Middlebury Adirondack-perfect … (2 pairs)") && txt.contains("network input 96x64"), "{txt}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("middlebury.json")).unwrap()).unwrap();
    // 2 scenes × 45 rows × (70 − 4) matched columns of known disparity.
    assert_eq!(v["before"]["pixels"].as_u64().unwrap(), 2 * 45 * 66, "{v}");
    assert!(v["after"]["epe"].as_f64().unwrap().is_finite() && v["after"]["d1"].as_f64().unwrap() >= 0.0);
    // KITTI 2015: training/{image_2, image_3, disp_occ_0}/NNNNNN_10.png, disparity · 256 in uint16.
    let kt = dir.path().join("kitti2015/training");
    for sub in ["image_2", "image_3", "disp_occ_0"] {
        std::fs::create_dir_all(kt.join(sub)).unwrap();
    }
    for i in 0..3u32 {
        let (l, rt, gt) = shifted_pair(100, 40, 6, 10 + i);
        l.save(kt.join(format!("image_2/{i:06}_10.png"))).unwrap();
        rt.save(kt.join(format!("image_3/{i:06}_10.png"))).unwrap();
        let g: Vec<u16> = gt.iter().map(|&d| if d.is_finite() { (d * 256.0) as u16 } else { 0 }).collect();
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(100, 40, g)
            .unwrap()
            .save(kt.join(format!("disp_occ_0/{i:06}_10.png")))
            .unwrap();
    }
    let root = dir.path().join("kitti2015");
    let txt = ok(&[&base[..], &["--dataset", "kitti2015", "--root", root.to_str().unwrap(), "--pairs", "2"]].concat());
    assert!(txt.contains("KITTI 2015 000000_10 … (2 pairs), left disparity at 100x40 (network input 96x64"), "{txt}");
    assert!(txt.contains("| D1 |"), "{txt}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("kitti2015.json")).unwrap()).unwrap();
    assert_eq!(v["before"]["pixels"].as_u64().unwrap(), 2 * 40 * 94, "{v}");
}

const SMALL: [&str; 6] = [
    "data.frames_per_sequence=6",
    "data.pretrain_sequences=1",
    "data.online_sequences=1",
    "data.test_sequences=1",
    "data.test_stride=2",
    "pretrain.epochs=1",
];

/// A stereo experiment file `x.toml` in `dir` (FT and Prop., the SMALL data) with `extra` lines.
fn small_stereo_spec(dir: &std::path::Path, extra: &str) -> std::path::PathBuf {
    let spec = dir.join("x.toml");
    let sets: Vec<String> = SMALL.iter().map(|s| format!("\"{s}\"")).collect();
    let head = "name = \"x\"\nmode = \"stereo\"\npreset = \"tiny\"\nonline_group = \"outdoor\"\nother_group = \"indoor\"\nmethods = [\"ft\", \"prop\"]";
    std::fs::write(&spec, format!("{head}\n{extra}\nset = [{}]\n", sets.join(", "))).unwrap();
    spec
}

#[test]
fn an_experiment_runs_end_to_end_writes_its_report_and_is_cached() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_stereo_spec(dir.path(), "seeds = [0, 1]");
    let out = dir.path().join("run");
    let md = ok(&["run", spec.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "2"]);
    for s in [
        "## TDP",
        "## NDP",
        "| none |",
        "| FT |",
        "| Prop. |",
        "| constant (baseline) |",
        "| mean map (baseline) |",
        "| untrained (baseline) |",
        "After each domain",
        "## Novelty D_t at the true domain changes",
        "## Forgetting and its prevention, per seed",
    ] {
        assert!(md.contains(s), "report lacks {s}:\n{md}");
    }
    // The loss tracker started from a calibration on the online objective, stored with the
    // pre-training run.
    let cal: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("pretrain/tracker_calibration.json")).unwrap()).unwrap();
    assert!(cal["var"].as_f64().unwrap() > 0.0 && cal["frames"].as_u64().unwrap() > 1, "{cal}");
    for f in [
        "report.md",
        "results.json",
        "results.csv",
        "per_domain_tdp.png",
        "per_domain_ndp.png",
        "forgetting.png",
        "stream_prop.png",
        "memory.png",
        "qualitative.png",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    // FT once, Prop. with both seeds.
    assert_eq!(v["cells"].as_array().unwrap().len(), 3);
    // The baselines, on both test sets, each its own prediction (this run's tiny pre-training
    // need not beat them: the demo's and `eval --baselines`' tests hold networks to them).
    let baselines = v["baselines"].as_array().unwrap();
    let names: Vec<&str> = baselines.iter().map(|b| b[0].as_str().unwrap()).collect();
    assert_eq!(names, ["constant", "mean map", "untrained"]);
    let abs = |b: &serde_json::Value, set: usize| b[1][set]["mean"]["abs_rel"].as_f64().unwrap();
    let tdp: Vec<f64> = baselines.iter().map(|b| abs(b, 0)).collect();
    assert!(baselines.iter().all(|b| abs(b, 0) > 0.0 && abs(b, 1) > 0.0), "{tdp:?}");
    assert!(tdp[0] != tdp[1] && tdp[1] != tdp[2], "{tdp:?}");
    let csv = std::fs::read_to_string(out.join("online/prop-s1/online.csv")).unwrap();
    assert!(csv.starts_with("step,position,domain,loss,d_t,l_reg,replay,stored,memory_bytes,memory_frames,step_ms"));
    // A second run finds every cell cached and reports the same numbers.
    let md2 = ok(&["run", spec.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let table = |m: &str| m.split("## AbsRel per domain").next().unwrap_or("").to_string();
    assert_eq!(table(&md), table(&md2));
}

/// `online.weight_jitter` gives FT a seed: it runs with every seed, its runs start from
/// different weights and end apart, and the forgetting section measures against their mean.
#[test]
fn a_jittered_experiment_runs_ft_with_every_seed() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_stereo_spec(dir.path(), "seeds = [0, 1]");
    let out = dir.path().join("run");
    let md = ok(&["run", spec.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "2", "--set", "online.weight_jitter=1e-3"]);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let cells = v["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 4, "FT and Prop. with both seeds");
    let ft: Vec<f64> = cells.iter().filter(|c| c["method"] == "ft").map(|c| c["ndp"]["mean"]["abs_rel"].as_f64().unwrap()).collect();
    assert_eq!(ft.len(), 2);
    assert_ne!(ft[0], ft[1], "two FT seeds ended at the same NDP AbsRel");
    assert!(md.contains("FT's mean NDP AbsRel over its 2 runs"), "{md}");
    assert!(md.contains("`online.weight_jitter`"), "{md}");
}

#[test]
fn an_experiment_with_both_networks_reports_a_row_per_method_and_network() {
    let dir = tempfile::tempdir().unwrap();
    let spec = small_stereo_spec(dir.path(), "seeds = [0]\nnetworks = [\"resnet18\", \"diffnet\"]");
    let out = dir.path().join("run");
    let md = ok(&["run", spec.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "2"]);
    for s in [
        "## TDP",
        "## NDP",
        "| none · Proposed |",
        "| FT · Proposed |",
        "| Prop. · Proposed |",
        "| none · DiffNet |",
        "| FT · DiffNet |",
        "| Prop. · DiffNet |",
    ] {
        assert!(md.contains(s), "report lacks {s}:\n{md}");
    }
    for n in ["resnet18", "diffnet"] {
        let cfg = std::fs::read_to_string(out.join(n).join("pretrain/config.toml")).unwrap();
        assert!(cfg.contains(&format!("network = \"{n}\"")), "{n}: {cfg}");
        assert!(out.join(n).join("report.md").exists());
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join(n).join("results.json")).unwrap()).unwrap();
        assert_eq!(v["cells"].as_array().unwrap().len(), 2, "{n}");
    }
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert!(csv.starts_with("network,method,set,") && csv.contains("\ndiffnet,prop,tdp,"), "{csv}");
}

#[test]
fn online_command_streams_the_online_split_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let pre = dir.path().join("pre");
    let mut args = vec!["pretrain", "--out", pre.to_str().unwrap()];
    for s in SMALL {
        args.push("--set");
        args.push(s);
    }
    ok(&args);
    let out = dir.path().join("on");
    let txt = ok(&["online", "--from", pre.to_str().unwrap(), "--method", "ft", "--out", out.to_str().unwrap()]);
    assert!(txt.contains("true boundary"), "{txt}");
    let csv = std::fs::read_to_string(out.join("online.csv")).unwrap();
    let domains: Vec<String> = csv.lines().skip(1).map(|l| l.split(',').nth(2).unwrap().to_string()).collect();
    assert_eq!(domains.len(), 3 * 5);
    assert_eq!(domains[0], "residential");
    assert_eq!(domains[14], "campus");
    // FT never replays nor stores.
    assert!(csv.lines().skip(1).all(|l| {
        let f: Vec<&str> = l.split(',').collect();
        f[6] == "0" && f[7] == "0"
    }));
    let e = coudepth(&["online", "--from", pre.to_str().unwrap(), "--method", "ewc", "--out", out.to_str().unwrap()]);
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("ewc"));
}

#[test]
fn bench_profiles_the_online_steps_and_times_them_under_contention() {
    // --profile: every phase of both modes, each timed (the regulariser and the stereo loss are
    // differences of two timings, so only finite: on a busy machine one can come out below 0).
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("p.json");
    let out = ok(&["bench", "--profile", "--presets", "tiny", "--reps", "1", "--threads", "2", "--json", json.to_str().unwrap()]);
    for phase in [
        "forward (disparity network)",
        "warp (right view",
        "backward",
        "Adam (fused)",
        "regulariser",
        "forward (depth x2",
        "whole Prop. step",
    ] {
        assert!(out.contains(phase), "profile lacks '{phase}':\n{out}");
    }
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), (7 + 2) + (6 + 1), "{out}");
    let difference = |r: &serde_json::Value| {
        let phase = r["phase"].as_str().unwrap();
        phase.starts_with("regulariser") || phase.starts_with("loss (L1")
    };
    for r in rows {
        let ms = r["median_ms"].as_f64();
        if difference(r) {
            assert!(ms.is_some_and(f64::is_finite), "{r}");
        } else {
            assert!(ms.is_some_and(|x| x > 0.0), "{r}");
        }
    }
    assert_eq!(rows.iter().filter(|r| difference(r)).count(), 3, "{out}");
    // --set reaches the timed networks (here the input size, printed as H x W), and an unknown
    // key is refused, naming it.
    let out = ok(&["bench", "--profile", "--presets", "tiny", "--reps", "1", "--set", "data.height=96", "--set", "data.width=128"]);
    assert!(out.contains("stereo, tiny fp32, 96x128") && !out.contains("64x96"), "{out}");
    let e = coudepth(&["bench", "--profile", "--presets", "tiny", "--reps", "1", "--set", "model.no_such_key=1"]);
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("no_such_key"), "{}", String::from_utf8_lossy(&e.stderr));
    // --contention: one row per mode with both policies and their ratios to the step alone.
    let json = dir.path().join("c.json");
    let out = ok(&[
        "bench",
        "--contention",
        "--presets",
        "tiny",
        "--reps",
        "2",
        "--rounds",
        "1",
        "--threads",
        "2",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(out.contains("competitor") && out.contains("fewer-threads"), "{out}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = v.as_array().unwrap();
    assert_eq!(rows.iter().map(|r| r["mode"].as_str().unwrap()).collect::<Vec<_>>(), ["stereo", "sfm"]);
    for r in rows {
        for k in ["alone_ms", "keep_ms", "fewer_threads_ms"] {
            assert!(r[k].as_f64().is_some_and(|x| x > 0.0), "{k}: {r}");
        }
    }
    // The burner is gone with the command.
    let o = Command::new("pgrep").args(["-f", "bench --burn"]).output();
    if let Ok(o) = o {
        assert!(String::from_utf8_lossy(&o.stdout).trim().is_empty(), "a --burn competitor outlived bench --contention");
    }
}

#[test]
fn bench_streams_a_paced_recording_under_every_policy() {
    // --stream: one row per policy, each with depth for every frame of a recording too short to
    // fill the queue; the learning policies learn, a bare inference does not.
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("s.json");
    let args = ["bench", "--stream", "--presets", "tiny", "--frames", "6", "--fps", "50", "--rounds", "1", "--json"];
    let out = ok(&[&args[..], &[json.to_str().unwrap()]].concat());
    assert!(out.contains("async, learner_priority = idle (default)"), "{out}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = v.as_array().unwrap();
    let policies: Vec<&str> = rows.iter().map(|r| r["policy"].as_str().unwrap()).collect();
    assert_eq!(
        policies,
        ["infer-only (bare inference)", "latest", "async, learner_priority = equal", "async, learner_priority = idle (default)"]
    );
    for r in rows {
        assert_eq!((r["inferred"].as_f64(), r["dropped"].as_f64()), (Some(6.0), Some(0.0)), "{r}");
        let (p50, p99) = (r["latency_p50_ms"].as_f64().unwrap(), r["latency_p99_ms"].as_f64().unwrap());
        assert!(p50 > 0.0 && p99 >= p50, "{r}");
        let bare = rows[0]["infer_ms"].as_f64().unwrap();
        assert!((r["p99_over_bare"].as_f64().unwrap() - p99 / bare).abs() < 1e-9, "{r}");
        let learned = r["learn_steps_per_s"].as_f64().unwrap() > 0.0;
        assert_eq!(learned, r["policy"] != "infer-only (bare inference)", "{r}");
    }
}

#[test]
fn the_demo_starts_both_halves_from_the_shipped_weights() {
    // The demo's own experiments, shortened only where pre-training does not look (one online
    // seed, one sequence of two domains, one test sequence), so that the shipped weights apply;
    // then `--from-scratch` on that folder is refused rather than mixed in.
    for (half, what, order) in [
        ("stereo", "Stereo", "data.online_order=['residential-overcast', 'residential-night']"),
        ("sfm", "SfM", "data.online_order=['office', 'kitchen']"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("demo");
        let o = out.to_str().unwrap();
        let printed = ok(&[
            "demo",
            "--only",
            half,
            "--seeds",
            "1",
            "--out",
            o,
            "--set",
            "data.online_sequences=1",
            "--set",
            "data.test_sequences=1",
            "--set",
            order,
        ]);
        assert!(printed.contains(&format!("starting from the weights shipped in weights/demo-{half}")), "{printed}");
        let pre = out.join(half).join("pretrain");
        assert!(pre.join("SHIPPED.md").exists() && !pre.join("pretrain.csv").exists(), "the shipped {half} run was pre-trained again");
        let shipped = std::fs::read(format!("{}/../../weights/demo-{half}/model.safetensors", env!("CARGO_MANIFEST_DIR"))).unwrap();
        assert_eq!(std::fs::read(pre.join("checkpoint").join("model.safetensors")).unwrap(), shipped);
        let report = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(report.contains(&format!("{what} pre-training: the weights shipped in `weights/demo-{half}/`")), "{report}");
        let again = coudepth(&["demo", "--only", half, "--from-scratch", "--out", o]);
        assert!(!again.status.success());
        assert!(String::from_utf8_lossy(&again.stderr).contains("holds the shipped weights"), "{}", String::from_utf8_lossy(&again.stderr));
    }
}

/// `eval --dataset kitti-frames` compares the predicted warp with no motion at the network's
/// input size; with `--adapt-steps N` it learns online on the real frames before it warps them
/// again, and says so; the loss on the pairs falls (skipped without ../shared/data).
#[test]
fn real_frames_can_be_adapted_to_before_the_warp_check() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/slambook2_kitti");
    if !root.join("ch8_000001.png").exists() {
        eprintln!("skipping: {} is absent", root.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("sfm");
    let r = run.to_str().unwrap();
    ok(&["pretrain", "--mode", "sfm", "--out", r, "--set", "pretrain.epochs=0"]);
    // Zero-shot, the predicted warp (at the network's 96×64) is compared with no motion at
    // 96×64, where resizing has smoothed the frames, not with no motion at the native size.
    let zero = dir.path().join("zero");
    let md = ok(&["eval", "--dataset", "kitti-frames", "--root", root.to_str().unwrap(), "--run", r, "--out", zero.to_str().unwrap()]);
    assert!(md.contains("| no motion at 96x64 | predicted depth + pose + K at 96x64 |"), "{md}");
    assert!(md.lines().any(|l| l.starts_with("better than no motion at 96x64: ") && l.ends_with(" of 4 pairs")), "{md}");
    let rows: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(zero.join("kitti-frames.json")).unwrap()).unwrap();
    for row in rows.as_array().unwrap() {
        let (native, small) = (row["no_motion"].as_f64().unwrap(), row["no_motion_at_input"].as_f64().unwrap());
        assert!(small < native, "{row}");
    }
    let out = dir.path().join("frames");
    let args = ["eval", "--dataset", "kitti-frames", "--root", root.to_str().unwrap(), "--run", r, "--adapt-steps", "30"];
    let md = ok(&[&args[..], &["--out", out.to_str().unwrap(), "--set", "online.lr=1e-3"]].concat());
    assert!(md.contains("after 30 online steps on these frames"), "{md}");
    let line = md.lines().find(|l| l.contains("SfM loss on the pairs")).unwrap_or_else(|| panic!("{md}"));
    let nums: Vec<f64> = line.rsplit("pairs ").next().unwrap().split(" -> ").map(|x| x.trim().parse().unwrap()).collect();
    assert!(nums[1] < nums[0], "{line}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("kitti-frames_adapted.json")).unwrap()).unwrap();
    assert_eq!(v["steps"], 30);
    assert_eq!(v["predicted_after"].as_array().unwrap().len(), 4);
}
