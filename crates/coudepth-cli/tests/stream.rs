//! `coudepth stream` end to end: killed with SIGKILL at random moments and restarted, stopped
//! with SIGTERM, fed corrupt frames from a folder and from standard input.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_coudepth"));
    c.env("RUST_LOG", "warn");
    c
}

fn ok<S: AsRef<std::ffi::OsStr> + std::fmt::Debug>(args: &[S]) -> (String, String) {
    let o = bin().args(args).output().expect("run coudepth");
    let (out, err) = (String::from_utf8_lossy(&o.stdout).to_string(), String::from_utf8_lossy(&o.stderr).to_string());
    assert!(o.status.success(), "coudepth {args:?} failed:\n{out}\n{err}");
    (out, err)
}

/// `stream --from PRE --state STATE --input INPUT`, then `extra`.
fn stream_args(pre: &Path, state: &Path, input: &str, extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = ["stream", "--from", pre.to_str().unwrap(), "--state", state.to_str().unwrap(), "--input", input]
        .iter()
        .map(|s| s.to_string())
        .collect();
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

/// A quickly pre-trained tiny stereo run (a realistic loss tracker start).
fn pretrained(dir: &Path) -> PathBuf {
    let pre = dir.join("pre");
    ok(&[
        "pretrain",
        "--out",
        pre.to_str().unwrap(),
        "--set",
        "pretrain.epochs=2",
        "--set",
        "data.frames_per_sequence=6",
        "--set",
        "data.pretrain_sequences=1",
        "--threads",
        "1",
    ]);
    pre
}

fn check(state: &Path, from: &Path) -> serde_json::Value {
    let (out, _) = ok(&["stream", "--from", from.to_str().unwrap(), "--state", state.to_str().unwrap(), "--check"]);
    serde_json::from_str(&out).expect("--check prints JSON")
}

/// The rows of `stream.csv`: (index, status).
fn rows(state: &Path) -> Vec<(u64, String)> {
    let text = std::fs::read_to_string(state.join("stream.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap(), f[2].to_string())
        })
        .collect()
}

/// A small deterministic generator for the kill times (the test must not depend on the clock for
/// what it checks, only for when it kills).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Polls `child` every 10 ms until `done()` holds; whether the child exited first.
fn poll_until(child: &mut std::process::Child, mut done: impl FnMut() -> bool) -> bool {
    while !done() {
        if child.try_wait().unwrap().is_some() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}

#[test]
fn sigkill_at_random_moments_never_breaks_the_state() {
    let dir = tempfile::tempdir().unwrap();
    let pre = pretrained(dir.path());
    let state = dir.path().join("state");
    let n_frames = 200u64;
    let input = format!("synthetic:rooms:2:{n_frames}");
    let args = || {
        stream_args(&pre, &state, &input, &["--method", "prop", "--save-every", "3", "--set", "online.memory_frames=5", "--threads", "1"])
    };
    let mut rng = Lcg(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(1) | 1);
    let mut last_steps = 0i64;
    let mut kills = 0;
    // Whether any round so far left a saved state; from then on one must exist after every kill.
    let mut ever_saved = false;
    for round in 0..5 {
        let mut child = bin().args(args()).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
        let wait = Duration::from_secs_f64(0.4 + 1.6 * rng.next());
        // Until a first state is saved, the random moment counts from that save (a kill before
        // the first save has its own test); a slow start on a loaded machine must not use up the
        // rounds.
        let t_start = Instant::now();
        let exited =
            poll_until(&mut child, || ever_saved || state.join("checkpoint").exists() || t_start.elapsed() > Duration::from_secs(300)) || {
                let t0 = Instant::now();
                poll_until(&mut child, || t0.elapsed() >= wait)
            };
        if exited {
            break;
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        kills += 1;
        let saved = state.join("checkpoint").exists() || state.join("checkpoint.old").exists();
        if !saved {
            assert!(!ever_saved, "round {round}: a state existed before and is gone after a kill");
            continue;
        }
        ever_saved = true;
        // The state loads, its replay samples are all intact (size, checksum, decodable).
        let r = check(&state, &pre);
        let steps = r["steps"].as_i64().unwrap();
        assert!(steps >= last_steps, "round {round}: saved steps went back from {last_steps} to {steps}");
        assert!(r["replay_samples"].as_u64().unwrap() <= 5);
        last_steps = steps;
    }
    assert!(kills >= 2, "the stream finished before it could be killed twice; the test proves little");
    assert!(last_steps > 0, "no kill came after a saved state; the test proves little");
    // Run to the end.
    let (out, _) = ok(&args());
    assert!(out.contains("finished"), "{out}");
    let r = check(&state, &pre);
    assert_eq!(r["counters"]["next_index"].as_u64().unwrap(), n_frames);
    // Every frame was handled exactly once in the log (rows after a saved state are redone, not
    // duplicated), and every one of them learned: the policy `every` drops nothing.
    let rows = rows(&state);
    let idx: Vec<u64> = rows.iter().map(|r| r.0).collect();
    assert_eq!(idx, (0..n_frames).collect::<Vec<_>>());
    assert!(rows.iter().all(|r| r.1 == "learned"));
    assert_eq!(r["steps"].as_u64().unwrap(), n_frames);
    assert_eq!(r["counters"]["csv_rows"].as_u64().unwrap(), n_frames);
    // The replay store's own index agrees with the saved one.
    let index: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(state.join("replay/index.json")).unwrap()).unwrap();
    assert_eq!(index["entries"].as_array().unwrap().len() as u64, r["replay_samples"].as_u64().unwrap());
    assert!(r["replay_samples"].as_u64().unwrap() > 0, "nothing was stored: the replay check proves little");
}

/// Streams a long paced sequence, sends `signal` after 2.5 s, and checks that the stream saved
/// and said so. Returns (the pre-trained run, the state, the stream's arguments, frames handled).
fn signal_saves(dir: &Path, signal: &str) -> (PathBuf, PathBuf, Vec<String>, u64) {
    let pre = pretrained(dir);
    let state = dir.join("state");
    let a = stream_args(&pre, &state, "synthetic:city:4:400", &["--fps", "15", "--save-every", "1000", "--threads", "1"]);
    let child = bin().args(&a).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    std::thread::sleep(Duration::from_millis(2500));
    let st = Command::new("kill").args([signal, &child.id().to_string()]).status().unwrap();
    assert!(st.success());
    let o = child.wait_with_output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{signal}: {out}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("interrupted (state saved)"), "{out}");
    // No periodic save happened: everything done was saved by the signal handler.
    let r = check(&state, &pre);
    let handled = r["counters"]["handled"].as_u64().unwrap();
    assert!(handled > 0 && handled < 400);
    assert_eq!(r["steps"].as_u64().unwrap(), rows(&state).len() as u64);
    (pre, state, a, handled)
}

#[test]
fn sigterm_saves_the_state_and_a_restart_continues() {
    let dir = tempfile::tempdir().unwrap();
    let (pre, state, a, handled) = signal_saves(dir.path(), "-TERM");
    // A restart continues from there.
    let (out, err) = ok(&[&a[..], &["--frames".to_string(), "5".to_string()]].concat());
    assert!(err.contains("continuing"), "{err}");
    assert!(out.contains("finished"));
    let r2 = check(&state, &pre);
    assert_eq!(r2["counters"]["next_index"].as_u64().unwrap(), handled + 5);
}

#[test]
fn sighup_saves_the_state_like_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    signal_saves(dir.path(), "-HUP");
}

#[test]
fn corrupt_frames_are_skipped_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let pre = pretrained(dir.path());
    // A recorded stereo sequence in the synth layout, then damaged.
    let seq = dir.path().join("seq");
    ok(&["synth", "--domain", "city", "--frames", "10", "--out", seq.to_str().unwrap(), "--width", "96", "--height", "64"]);
    let l = |i: usize| seq.join(format!("left/{i:06}.png"));
    let r = |i: usize| seq.join(format!("right/{i:06}.png"));
    let bytes = std::fs::read(l(2)).unwrap();
    std::fs::write(l(2), &bytes[..bytes.len() / 3]).unwrap(); // truncated PNG
    let mut junk = Vec::new();
    let mut g = Lcg(42);
    for _ in 0..3000 {
        junk.push((g.next() * 256.0) as u8);
    }
    std::fs::write(r(4), &junk).unwrap(); // random bytes
    image::RgbImage::new(80, 50).save(l(6)).unwrap(); // wrong size
    image::RgbImage::new(80, 50).save(r(6)).unwrap();
    image::GrayImage::new(96, 64).save(l(8)).unwrap(); // wrong channel count
    let state = dir.path().join("state");
    let out_dir = dir.path().join("out");
    let (out, err) = ok(&stream_args(&pre, &state, seq.to_str().unwrap(), &["--out", out_dir.to_str().unwrap()]));
    assert!(out.contains("finished") && out.contains("4 skipped"), "{out}");
    for bad in ["left/000002.png", "right/000004.png", "000006.png", "left/000008.png"] {
        assert!(err.contains(bad), "the warning does not name {bad}:\n{err}");
    }
    let rows = rows(&state);
    assert_eq!(rows.len(), 10);
    for (i, s) in &rows {
        let bad = [2, 4, 6, 8].contains(i);
        assert_eq!(s == "skipped", bad, "frame {i}: {s}");
        assert_eq!(out_dir.join(format!("depth/{i:06}.png")).exists(), !bad, "frame {i}");
    }
    // Metric depth from the sequence's calibration: the outputs are 16-bit, metres · 256.
    let d = image::open(out_dir.join("depth/000000.png")).unwrap();
    assert_eq!(d.color(), image::ColorType::L16);
    assert!(out_dir.join("color/000000.png").exists());
}

#[test]
fn raw_frames_on_stdin_with_bad_values_and_a_truncated_tail() {
    let dir = tempfile::tempdir().unwrap();
    let pre = pretrained(dir.path());
    let state = dir.path().join("state");
    let (w, h) = (48u32, 32u32);
    let mut child = bin()
        .args(stream_args(
            &pre,
            &state,
            "-",
            &["--raw-size", &format!("{w}x{h}"), "--raw-format", "rgbf32", "--stdout", "--replay-set", "none", "--method", "ft"],
        ))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let frame = |bad: bool| -> Vec<u8> {
        let mut v = Vec::new();
        for p in 0..(w * h * 3) {
            let x = if bad && p == 100 { f32::INFINITY } else { (p % 97) as f32 / 97.0 };
            v.extend(x.to_le_bytes());
        }
        v
    };
    // Items: good, good, bad (inf in the left view), good, then half a frame.
    for bad in [false, false, true, false] {
        stdin.write_all(&frame(bad)).unwrap();
        stdin.write_all(&frame(false)).unwrap();
    }
    stdin.write_all(&frame(false)[..1000]).unwrap();
    drop(stdin);
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("stdin#2") && err.contains("NaN or infinite"), "{err}");
    assert!(err.contains("truncated"), "{err}");
    assert!(err.contains("2 skipped"), "{err}");
    // Raw depth out: 3 frames of 96×64 f32 (the tiny network's size), all finite and positive.
    assert_eq!(o.stdout.len(), 3 * 96 * 64 * 4);
    assert!(o.stdout.chunks_exact(4).all(|c| {
        let d = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        d.is_finite() && d > 0.0
    }));
}

#[test]
fn a_monocular_folder_streams_through_sfm_pairs() {
    let dir = tempfile::tempdir().unwrap();
    let pre = dir.path().join("pre");
    ok(&["pretrain", "--mode", "sfm", "--out", pre.to_str().unwrap(), "--set", "pretrain.epochs=0"]);
    // A plain folder of images (no sequence.toml: intrinsics are learned), as a camera would record.
    let seq = dir.path().join("cam");
    std::fs::create_dir_all(&seq).unwrap();
    let s = coudepth::data::synthetic::Sequence::new(coudepth::data::synthetic::Domain::parse("rooms").unwrap(), 1, 6);
    for i in 0..6 {
        coudepth::data::io::save_rgb(&s.stereo(i, 128, 96).left, &seq.join(format!("frame_{i:03}.jpg"))).unwrap();
    }
    let state = dir.path().join("state");
    let out_dir = dir.path().join("out");
    let (out, _) = ok(&stream_args(&pre, &state, seq.to_str().unwrap(), &["--out", out_dir.to_str().unwrap(), "--format", "png16"]));
    // Six frames inferred; five (t, t+1) pairs learned (the first frame has no predecessor).
    assert!(out.contains("6 inferred, 5 learning steps"), "{out}");
    assert_eq!(std::fs::read_dir(out_dir.join("depth")).unwrap().count(), 6);
    assert!(!out_dir.join("color").exists());
}

fn fails<S: AsRef<std::ffi::OsStr> + std::fmt::Debug>(args: &[S]) -> String {
    let o = bin().args(args).output().expect("run coudepth");
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(!o.status.success(), "coudepth {args:?} succeeded:\n{}\n{err}", String::from_utf8_lossy(&o.stdout));
    err
}

#[test]
fn two_processes_on_one_state_folder_the_second_is_refused_naming_the_first() {
    let dir = tempfile::tempdir().unwrap();
    let pre = pretrained(dir.path());
    let state = dir.path().join("state");
    let a = stream_args(&pre, &state, "synthetic:city:4:400", &["--fps", "10", "--threads", "1"]);
    let mut first = bin().args(&a).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    // Wait until the first one holds the folder (its lock file names it).
    let deadline = Instant::now() + Duration::from_secs(60);
    while std::fs::read_to_string(state.join(".lock")).unwrap_or_default().trim() != first.id().to_string() {
        assert!(Instant::now() < deadline, "the first stream never locked its state folder");
        std::thread::sleep(Duration::from_millis(50));
    }
    let err = fails(&a);
    assert!(err.contains("in use") && err.contains(&format!("pid {}", first.id())), "{err}");
    // `online --out` on a locked folder is refused the same way.
    let err = fails(&["online", "--from", pre.to_str().unwrap(), "--out", state.to_str().unwrap()]);
    assert!(err.contains("in use"), "{err}");
    let _ = Command::new("kill").args(["-TERM", &first.id().to_string()]).status();
    assert!(first.wait().unwrap().success());
    // Released on exit: the folder continues in a new process, its log has one row per step.
    let (out, _) = ok(&stream_args(&pre, &state, "synthetic:city:4:400", &["--frames", "3", "--threads", "1"]));
    assert!(out.contains("finished"), "{out}");
    let r = check(&state, &pre);
    let idx: Vec<u64> = rows(&state).iter().map(|r| r.0).collect();
    let mut uniq = idx.clone();
    uniq.dedup();
    assert_eq!(idx, uniq, "duplicated rows in stream.csv");
    assert_eq!(r["steps"].as_u64().unwrap(), idx.len() as u64);
}

#[test]
fn poisoned_settings_are_refused_and_a_flipped_replay_byte_is_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let pre = pretrained(dir.path());
    let state = dir.path().join("state");
    for bad in ["online.lr=nan", "online.gamma=inf", "online.lr=-1e-4"] {
        let err = fails(&stream_args(&pre, &state, "synthetic:city:1:3", &["--set", bad]));
        assert!(err.contains(bad.split('=').next().unwrap()), "{bad}: {err}");
    }
    // Prop. stores hard frames; then one byte of a stored sample is flipped.
    let a = stream_args(&pre, &state, "synthetic:campus:2:40", &["--method", "prop", "--replay-set", "none", "--threads", "1"]);
    ok(&a);
    let r = check(&state, &pre);
    let stored = r["replay_samples"].as_u64().unwrap();
    if stored == 0 {
        eprintln!("skipped the replay half: Prop. stored no frame on this stream");
        return;
    }
    let replay = state.join("replay");
    let smp = std::fs::read_dir(&replay).unwrap().map(|e| e.unwrap().path()).find(|p| p.extension().is_some_and(|x| x == "smp")).unwrap();
    let mut b = std::fs::read(&smp).unwrap();
    let k = b.len() - 10;
    b[k] ^= 0x01;
    std::fs::write(&smp, b).unwrap();
    let (_, err) = ok(&["stream", "--from", pre.to_str().unwrap(), "--state", state.to_str().unwrap(), "--check"]);
    assert!(err.contains("will be dropped"), "{err}");
    // The learner drops it when it draws it and goes on; every restart works.
    for _ in 0..2 {
        let (out, _) = ok(&stream_args(
            &pre,
            &state,
            "synthetic:campus:2:80",
            &["--method", "prop", "--replay-set", "none", "--frames", "20", "--threads", "1"],
        ));
        assert!(out.contains("finished"), "{out}");
    }
    // The bad sample was dropped when drawn (counted), or it is still listed as unusable (not
    // drawn yet, or evicted): never both, never neither.
    let r = check(&state, &pre);
    let (dropped, unusable) = (r["replay_dropped"].as_u64().unwrap(), r["replay_unusable"].as_array().unwrap().len() as u64);
    assert_eq!(dropped + unusable, 1, "{r}");
}

#[test]
fn a_state_killed_before_its_first_save_checks_as_fresh_and_bad_arguments_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let pre = pretrained(dir.path());
    let state = dir.path().join("state");
    std::fs::create_dir_all(state.join("replay")).unwrap();
    let (out, err) = ok(&["stream", "--from", pre.to_str().unwrap(), "--state", state.to_str().unwrap(), "--check"]);
    assert!(out.contains("\"fresh\": true") && err.contains("no state saved yet"), "{out}\n{err}");
    ok(&stream_args(&pre, &state, "synthetic:city:1:2", &["--threads", "1"]));
    for (args, says) in [
        (vec!["--threads", "100000"], "100000"),
        (vec!["--preset", "small"], "small"),
        (vec!["--log", "loud"], "loud"),
        (vec!["--mode", "sfm"], "is a stereo run"),
    ] {
        let err = fails(&stream_args(&pre, &state, "synthetic:city:1:2", &args));
        assert!(err.contains(says), "{args:?}: {err}");
    }
    let err = fails(&stream_args(&pre, &state, "synthetic:city:1:0", &[]));
    assert!(err.contains("frame count 0"), "{err}");
    let err = fails(&stream_args(&pre, &state, "-", &["--raw-size", "1x1"]));
    assert!(err.contains("1x1"), "{err}");
    let err = fails(&["online", "--from", pre.to_str().unwrap(), "--mode", "sfm", "--out", dir.path().join("o").to_str().unwrap()]);
    assert!(err.contains("is a stereo run") && !err.contains("tensor"), "{err}");
    // A corrupt state.json or an empty config.toml in --from is an error naming the file.
    let sj = pre.join("checkpoint/state.json");
    let good = std::fs::read(&sj).unwrap();
    std::fs::write(&sj, b"{\"mode\": ").unwrap();
    let err = fails(&stream_args(&pre, &dir.path().join("s2"), "synthetic:city:1:2", &[]));
    assert!(err.contains("state.json"), "{err}");
    std::fs::write(&sj, good).unwrap();
    let ct = pre.join("config.toml");
    let good = std::fs::read(&ct).unwrap();
    std::fs::write(&ct, b"").unwrap();
    let err = fails(&stream_args(&pre, &dir.path().join("s3"), "synthetic:city:1:2", &[]));
    assert!(err.contains("config.toml") && err.contains("empty"), "{err}");
    std::fs::write(&ct, good).unwrap();
    // The OS error is said once.
    let err = fails(&stream_args(&dir.path().join("nowhere"), &state, "synthetic:city:1:2", &[]));
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
}
