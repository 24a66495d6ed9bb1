//! `coudepth stream --check`: what a state folder holds, verified through the loading code a
//! start runs.

use super::*;

/// What a state folder holds, as checked by [`check_state`].
#[derive(Clone, Debug, Serialize)]
pub struct StateReport {
    /// No state was saved yet (a process killed before its first save): a start begins fresh.
    pub fresh: bool,
    /// Learning steps of the saved learner.
    pub steps: i64,
    /// Counters saved with it.
    pub counters: Counters,
    /// Replay samples named by the saved index that are usable (size, checksum, decodable).
    pub replay_samples: usize,
    /// Their bytes.
    pub replay_bytes: u64,
    /// Samples of the index the learner will drop (file, reason): at its start (missing, wrong
    /// size) or when it draws them (checksum, undecodable).
    pub replay_unusable: Vec<(String, String)>,
    /// Replay samples the learner has dropped so far (unreadable when drawn or restored).
    pub replay_dropped: usize,
    /// The checkpoint folder loaded (the `.old` one after an interrupted save).
    pub checkpoint: PathBuf,
}

/// The stream counters saved in a state's `extra` (default when none were saved yet).
pub(super) fn counters_of(st: &OnlineState, ck: &Path) -> Result<Counters> {
    if st.extra.is_null() {
        return Ok(Counters::default());
    }
    serde_json::from_value(st.extra.clone())
        .map_err(|e| Error::data(checkpoint::current(ck).join(STATE_FILE), format!("stream counters: {e}")))
}

/// Verifies the saved state of `state_dir` without changing it, through the loading code a start
/// runs: its `config.toml`, the learner built from it, [`load_checkpoint`] (state JSON, model,
/// Adam moments and anchor; names, shapes and finiteness), the stream counters; and every replay
/// sample its index names. A folder with no saved state yet is reported as `fresh` (a start
/// begins from the `--from` run); samples a start would drop are listed, not errors.
pub fn check_state(state_dir: &Path) -> Result<StateReport> {
    if !state_dir.is_dir() {
        return Err(Error::data(state_dir, "not a state folder (no such directory)"));
    }
    let ck = state_dir.join("checkpoint");
    if !checkpoint::exists(&ck, STATE_FILE) {
        return Ok(StateReport {
            fresh: true,
            steps: 0,
            counters: Counters::default(),
            replay_samples: 0,
            replay_bytes: 0,
            replay_unusable: Vec::new(),
            replay_dropped: 0,
            checkpoint: ck,
        });
    }
    let cfg = Config::load(&state_dir.join("config.toml"))?;
    let mut learner = Learner::new(&cfg, tch::Device::Cpu)?;
    let o = &cfg.online;
    let mut opt = Adam::new(learner.vs(), o.lr, o.beta1, o.beta2);
    let mut reg = Regularizer::new(learner.vs(), o.gamma);
    let st = load_checkpoint(&ck, &mut learner, &mut opt, &mut reg)?;
    let counters = counters_of(&st, &ck)?;
    let bad = unusable_entries(&state_dir.join("replay"), &st.replay);
    let ok: Vec<_> = st.replay.entries.iter().filter(|e| !bad.iter().any(|b| b.0 == e.file)).collect();
    Ok(StateReport {
        fresh: false,
        steps: st.step,
        counters,
        replay_samples: ok.len(),
        replay_bytes: ok.iter().map(|e| e.bytes).sum(),
        replay_unusable: bad,
        replay_dropped: st.replay_dropped,
        checkpoint: checkpoint::current(&ck),
    })
}
