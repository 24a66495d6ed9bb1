//! The loops of the real-time policies: synchronous (`every`, `latest`, `infer-only`) and
//! asynchronous (`async`).

use super::*;
use crate::config::LearnerPriority;

/// The synchronous policies: one thread infers and learns in turn.
pub(super) fn run_sync(
    env: &mut Env,
    session: &mut OnlineSession,
    rx: &Receiver<(Item, Instant)>,
    outputs: &mut Outputs,
    run: &mut Run,
) -> Result<()> {
    let (sc, policy, reader, guard) = (&env.cfg.stream, env.policy, env.reader, env.guard);
    let mut ticker = Ticker::new(&run.c);
    let mut consecutive_refused = 0usize;
    let mut since_save = 0usize;
    loop {
        if env.stop.load(Ordering::Relaxed) {
            env.interrupted = true;
            break;
        }
        let first = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(i) => i,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        let mut batch = vec![first];
        if policy == Policy::Latest {
            while let Ok(i) = rx.try_recv() {
                batch.push(i);
            }
        }
        let queued_now = batch.len() - 1;
        let mut ready = Vec::new();
        for (item, t_read) in batch {
            run.c.next_index = item.index + 1;
            run.c.handled += 1;
            let (index, name) = (item.index, item.name.clone());
            match run.prep.prepare(item) {
                Ok(r) => ready.push((r, t_read)),
                Err(reason) => run.skipped_row(index, &name, &reason, queued_now)?,
            }
        }
        let n_ready = ready.len();
        for (k, (r, t_read)) in ready.into_iter().enumerate() {
            let t0 = Instant::now();
            let depth = session.learner.predict_depth(&r.infer, true)?;
            if let Err(e) = write_outputs(outputs, r.index, &depth) {
                // This frame and the rest of the batch are redone after a restart.
                run.c.next_index = r.index;
                return Err(e);
            }
            let ims = t0.elapsed().as_secs_f64() * 1e3;
            run.infer_ms.push(ims);
            run.latency_ms.push(t_read.elapsed().as_secs_f64() * 1e3);
            run.c.inferred += 1;
            run.check_depth(r.index, depth.log_spread());
            let learn_this = match policy {
                Policy::Every => true,
                Policy::Latest => k + 1 == n_ready,
                Policy::InferOnly | Policy::Async => false,
            };
            let mut row = (String::new(), String::new(), String::new());
            let mut status = "inferred";
            match (&r.learn, learn_this) {
                (Some(s), true) => {
                    let t1 = Instant::now();
                    let (rec, _) = learn_step(session, s, &guard, &mut run.c, &mut consecutive_refused, sc.rollback_after)?;
                    let lms = t1.elapsed().as_secs_f64() * 1e3;
                    run.learn_ms.push(lms);
                    since_save += 1;
                    status = "learned";
                    row = (format!("{lms:.2}"), format!("{:.6}", rec.loss), rec.update.name().to_string());
                }
                (Some(_), false) if policy == Policy::Latest => run.c.not_learned += 1,
                _ => {}
            }
            run.c.dropped = run.dropped0 + reader_dropped(reader);
            run.frame_row(r.index, &r.name, status, ims, &row, queued_now)?;
        }
        run.c.dropped = run.dropped0 + reader_dropped(reader);
        if let Some(live) = ticker.tick(&run.c, reader.read.load(Ordering::Relaxed), queued_now) {
            (env.on_live)(&live);
            run.live = live;
        }
        if sc.save_every > 0 && since_save >= sc.save_every && consecutive_refused == 0 {
            run.csv.flush().map_err(|e| Error::io(&run.csv_path, e))?;
            save_or_roll_back(session, &mut run.c)?;
            since_save = 0;
        }
    }
    Ok(())
}

/// A copy of every variable of the learner's networks (weights and BN statistics), to publish.
fn snapshot(learner: &Learner) -> Vec<(String, tch::Tensor)> {
    tch::no_grad(|| learner.vs().variables().into_iter().map(|(n, t)| (n, t.detach().copy())).collect())
}

/// Copies a published snapshot into `learner`'s variables (names must match).
fn load_snapshot(learner: &Learner, snap: &[(String, tch::Tensor)]) -> Result<()> {
    let vars = learner.vs().variables();
    tch::no_grad(|| {
        for (n, t) in snap {
            let v = vars.get(n).ok_or_else(|| Error::Training(format!("published weights name an unknown variable {n}")))?;
            v.shallow_clone().copy_(t);
        }
        Ok(())
    })
}

/// How long a lowered-priority learner may go without finishing a step while samples wait for
/// it before the stream says it is starved.
const STARVED_AFTER: Duration = Duration::from_secs(30);

/// Watches, from the inference thread, whether the async learner finishes steps: a learner at
/// `stream.learner_priority` = idle or low runs only on CPU time nothing else wants, and other
/// processes that keep every core busy stop it (measured: 0.02 steps/s beside a busy 2-thread
/// process on 2 cores, against 0.70 at equal priority).
struct Starvation {
    learned: u64,
    since: Instant,
    warned: bool,
}

impl Starvation {
    fn new(learned: u64, now: Instant) -> Starvation {
        Starvation { learned, since: now, warned: false }
    }

    /// Whether to warn now: `learned` (the learner's step count) has not moved for
    /// [`STARVED_AFTER`] while a sample was `waiting` for it. Once per starved spell: a step
    /// ends the spell.
    fn starved(&mut self, learned: u64, waiting: bool, now: Instant) -> bool {
        if learned != self.learned {
            *self = Starvation::new(learned, now);
            return false;
        }
        if waiting && !self.warned && now.duration_since(self.since) >= STARVED_AFTER {
            self.warned = true;
            return true;
        }
        false
    }
}

fn locked<'m, T>(m: &'m Mutex<T>) -> Result<std::sync::MutexGuard<'m, T>> {
    m.lock().map_err(|_| Error::Training("a stream thread panicked while holding the stream's state".into()))
}

/// The asynchronous policy: an inference thread answers every frame from the most recently
/// published weights (its own copy of the networks, `net`), and hands the newest learnable
/// sample to the learner, which trains on a thread of its own at `stream.learner_priority` (Linux) and
/// publishes its weights every `stream.publish_every` steps. The learner's steps, saves and
/// roll-backs are those of the synchronous policies; which frames it learns on depends on
/// timing, and with it how fast the learner runs.
pub(super) fn run_async(
    env: &mut Env,
    session: &mut OnlineSession,
    net: Learner,
    rx: Receiver<(Item, Instant)>,
    outputs: &mut Outputs,
    run: &mut Run,
) -> Result<()> {
    let (cfg, reader, stop, guard) = (env.cfg, env.reader, env.stop, env.guard);
    let sc = &cfg.stream;
    let shared = Mutex::new(run);
    let mailbox: Mutex<Option<Sample>> = Mutex::new(None);
    let wake = Condvar::new();
    let quit = AtomicBool::new(false);
    let infer_done = AtomicBool::new(false);
    let (snap_tx, snap_rx) = mpsc::channel::<Vec<(String, tch::Tensor)>>();
    snap_tx.send(snapshot(&session.learner)).map_err(|_| Error::Training("the inference thread is gone".into()))?;
    std::thread::scope(|scope| {
        let (shared, mailbox, wake, quit, infer_done) = (&shared, &mailbox, &wake, &quit, &infer_done);
        let outputs = &mut *outputs;
        let inference = scope.spawn(move || -> Result<()> {
            let r = (|| -> Result<()> {
                let mut starvation = Starvation::new(0, Instant::now());
                loop {
                    if stop.load(Ordering::Relaxed) || quit.load(Ordering::Relaxed) {
                        break;
                    }
                    let mut newest = None;
                    while let Ok(s) = snap_rx.try_recv() {
                        newest = Some(s);
                    }
                    if let Some(s) = newest {
                        load_snapshot(&net, &s)?;
                    }
                    let (item, t_read) = match rx.recv_timeout(Duration::from_millis(100)) {
                        Ok(i) => i,
                        Err(RecvTimeoutError::Timeout) => continue,
                        Err(RecvTimeoutError::Disconnected) => break,
                    };
                    let (index, name) = (item.index, item.name.clone());
                    let ready = {
                        let mut g = locked(shared)?;
                        g.c.next_index = index + 1;
                        g.c.handled += 1;
                        match g.prep.prepare(item) {
                            Ok(r) => r,
                            Err(reason) => {
                                g.skipped_row(index, &name, &reason, 0)?;
                                continue;
                            }
                        }
                    };
                    let t0 = Instant::now();
                    let depth = net.predict_depth(&ready.infer, true)?;
                    let written = write_outputs(outputs, ready.index, &depth);
                    let ims = t0.elapsed().as_secs_f64() * 1e3;
                    let spread = depth.log_spread();
                    let mut g = locked(shared)?;
                    if let Err(e) = written {
                        g.c.next_index = ready.index;
                        return Err(e);
                    }
                    g.c.inferred += 1;
                    g.infer_ms.push(ims);
                    g.latency_ms.push(t_read.elapsed().as_secs_f64() * 1e3);
                    g.check_depth(ready.index, spread);
                    g.c.dropped = g.dropped0 + reader_dropped(reader);
                    g.frame_row(ready.index, &ready.name, "inferred", ims, &Default::default(), 0)?;
                    let mut waiting = false;
                    if let Some(s) = ready.learn
                        && locked(mailbox)?.replace(s).is_some()
                    {
                        g.c.not_learned += 1;
                        waiting = true;
                    }
                    if sc.learner_priority != LearnerPriority::Equal && starvation.starved(g.c.learned, waiting, Instant::now()) {
                        tracing::warn!(
                            "the learner has finished no step for {} s while frames waited for it: at stream.learner_priority = \"{}\" it \
                             learns only on CPU time nothing else wants, and the cores are busy (other processes, or inference alone); \
                             set stream.learner_priority = \"equal\" to share them",
                            STARVED_AFTER.as_secs(),
                            sc.learner_priority
                        );
                    }
                    wake.notify_one();
                }
                Ok(())
            })();
            infer_done.store(true, Ordering::Relaxed);
            wake.notify_one();
            r
        });
        // The learner trains on a thread of its own that lowers its priority before its first
        // libtorch op, so that the OpenMP team it leads is created at that priority (libgomp's
        // workers inherit their creator's scheduling policy and nice value) and inference, at
        // the process's priority, gets the cores whenever a frame is waiting. It keeps the
        // calling thread's libtorch thread count.
        let threads = tch::get_num_threads();
        let priority = sc.learner_priority;
        let learner = std::thread::Builder::new().name("coudepth-learner".into()).spawn_scoped(scope, move || -> Result<()> {
            tch::set_num_threads(threads);
            if let Err(e) = crate::device::lower_this_thread_priority(priority) {
                tracing::warn!(
                    "the learner keeps the priority of inference (stream.learner_priority = \"{priority}\" not applied: {e}): learning steps slow depth down"
                );
            }
            let mut ticker = Ticker::new(&locked(shared)?.c);
            let mut consecutive_refused = 0usize;
            let (mut since_save, mut since_publish) = (0usize, 0usize);
            loop {
                if stop.load(Ordering::Relaxed) {
                    env.interrupted = true;
                    break;
                }
                let next = {
                    let mut m = locked(mailbox)?;
                    if m.is_none() {
                        if infer_done.load(Ordering::Relaxed) {
                            break;
                        }
                        m = wake
                            .wait_timeout(m, Duration::from_millis(100))
                            .map_err(|_| Error::Training("the inference thread panicked".into()))?
                            .0;
                    }
                    m.take()
                };
                let Some(s) = next else { continue };
                let t1 = Instant::now();
                let mut c = locked(shared)?.c.clone();
                let (_, rolled_back) = learn_step(session, &s, &guard, &mut c, &mut consecutive_refused, sc.rollback_after)?;
                let lms = t1.elapsed().as_secs_f64() * 1e3;
                since_save += 1;
                since_publish += 1;
                let publish = rolled_back || since_publish >= sc.publish_every.max(1);
                if publish {
                    // A failed send means the inference thread ended: nothing to publish to.
                    let _ = snap_tx.send(snapshot(&session.learner));
                    since_publish = 0;
                }
                let mut g = locked(shared)?;
                g.published += publish as u64;
                g.learn_ms.push(lms);
                (g.c.learned, g.c.refused_updates, g.c.rollbacks) = (c.learned, c.refused_updates, c.rollbacks);
                if let Some(live) = ticker.tick(&g.c, reader.read.load(Ordering::Relaxed), 0) {
                    (env.on_live)(&live);
                    g.live = live;
                }
                if sc.save_every > 0 && since_save >= sc.save_every && consecutive_refused == 0 {
                    // The log and the counters are taken together, then saved without holding
                    // them: inference goes on meanwhile, and rows after the taken count are redone
                    // after a restart.
                    g.csv.flush().map_err(|e| Error::io(&g.csv_path, e))?;
                    let mut c = g.c.clone();
                    drop(g);
                    let before = c.rollbacks;
                    save_or_roll_back(session, &mut c)?;
                    if c.rollbacks > before {
                        locked(shared)?.c.rollbacks += c.rollbacks - before;
                        let _ = snap_tx.send(snapshot(&session.learner));
                    }
                    since_save = 0;
                }
            }
            Ok(())
        });
        let learned = match learner {
            Ok(h) => h.join().unwrap_or_else(|_| Err(Error::Training("the learner thread panicked".into()))),
            Err(e) => Err(Error::Training(format!("could not start the learner thread: {e}"))),
        };
        quit.store(true, Ordering::Relaxed);
        let inferred = inference.join().unwrap_or_else(|_| Err(Error::Training("the inference thread panicked".into())));
        learned.and(inferred)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_learner_is_called_starved_once_per_spell_without_steps_while_samples_wait() {
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        let mut w = Starvation::new(3, t0);
        // Not yet 30 s without a step, or nothing waiting: no warning.
        assert!(!w.starved(3, true, at(29)));
        assert!(!w.starved(3, false, at(31)));
        // 31 s without a step and a sample waiting: one warning, not repeated.
        assert!(w.starved(3, true, at(31)));
        assert!(!w.starved(3, true, at(90)));
        // A step ends the spell; the next spell is timed from that step.
        assert!(!w.starved(4, true, at(91)));
        assert!(!w.starved(4, true, at(120)));
        assert!(w.starved(4, true, at(121)));
    }
}
