//! Analysis of an online run's log: does the novelty score D_t rise where the stream's domain
//! truly changes?

use crate::train::online::StepRecord;
use serde::Serialize;

/// D_t around each true domain boundary of a run: for a boundary at stream position p, the
/// largest D_t of online steps in [p, p + window) against the median D_t of all online steps.
#[derive(Clone, Debug, Serialize)]
pub struct BoundarySpike {
    /// Boundary stream position.
    pub position: usize,
    /// Domain that starts there.
    pub domain: String,
    /// Largest D_t within the window after it.
    pub max_d_t: f64,
    /// Median D_t over the run's online steps.
    pub median_d_t: f64,
    /// Rank of that D_t among all online steps (1 = largest).
    pub rank: usize,
}

/// The spikes at `boundaries` in the online steps of `log` (replay steps and non-finite D_t
/// left out).
pub fn boundary_spikes(log: &[StepRecord], boundaries: &[usize], window: usize) -> Vec<BoundarySpike> {
    let rows = online_steps(log);
    let mut all: Vec<f64> = rows.iter().map(|r| r.d_t).collect();
    let median = crate::stats::median(&mut all);
    boundaries
        .iter()
        .filter_map(|&b| {
            let best = rows.iter().filter(|r| r.position >= b && r.position < b + window).max_by(|x, y| x.d_t.total_cmp(&y.d_t))?;
            let rank = rank_among(rows.iter().map(|r| r.d_t), best.d_t);
            Some(BoundarySpike { position: b, domain: best.domain.clone(), max_d_t: best.d_t, median_d_t: median, rank })
        })
        .collect()
}

/// The online steps of `log` with a finite D_t, the population every rank here is taken in.
fn online_steps(log: &[StepRecord]) -> Vec<&StepRecord> {
    log.iter().filter(|r| !r.replay && r.d_t.is_finite()).collect()
}

/// The rank of `d` among `values` (1 = largest): one more than the number of values above it.
fn rank_among(values: impl Iterator<Item = f64>, d: f64) -> usize {
    values.filter(|&v| v > d).count() + 1
}

/// How the novelty score behaved at one true domain change.
#[derive(Clone, Debug, Serialize)]
pub struct ChangeResponse {
    /// The spike (largest D_t of the online steps within the window after the change, its rank).
    pub spike: BoundarySpike,
    /// Online steps of the stream (the population the rank is taken in).
    pub online_steps: usize,
    /// Whether the spike exceeds 1 and ranks in the top `top_fraction` of the stream's online
    /// D_t values (D_t > 1 alone holds for about a third of in-distribution frames: it is a
    /// squared z-score).
    pub fires: bool,
    /// Mean loss of the online steps in the window before the change (NaN when there are none).
    pub loss_before: f64,
    /// Mean loss of the online steps in the window after it.
    pub loss_after: f64,
}

/// A true change whose window holds no online step: with coin mixing (METHOD.md §3.3) every
/// frame of it was skipped for a replay sample (probability 2^-window per change), so the
/// tracker never saw the new domain there. It does not fire.
#[derive(Clone, Debug, Serialize)]
pub struct UnseenChange {
    /// Change stream position.
    pub position: usize,
    /// Domain that starts there (from the log's replay steps, which carry the stream's domain).
    pub domain: String,
    /// Mean loss of the online steps in the window before the change (NaN when there are none).
    pub loss_before: f64,
    /// The first online step after the window, if any: its stream position, D_t and rank among
    /// the stream's online D_t values.
    pub next: Option<(usize, f64, usize)>,
}

/// D_t at the true domain changes of a run and replay admission inside and outside the windows
/// after them.
#[derive(Clone, Debug, Serialize)]
pub struct Novelty {
    /// One entry per change with an online step in its window.
    pub changes: Vec<ChangeResponse>,
    /// The changes whose window holds no online step (each change is in `changes` or here).
    pub unseen: Vec<UnseenChange>,
    /// Online steps within `window` frames after a change, and how many of them stored the frame.
    pub inside: (usize, usize),
    /// Online steps elsewhere, and how many stored the frame.
    pub outside: (usize, usize),
}

impl Novelty {
    /// Changes whose spike fires.
    pub fn fired(&self) -> usize {
        self.changes.iter().filter(|c| c.fires).count()
    }

    /// Admission rate (stored / online steps) inside the windows after changes, and outside.
    pub fn admission_rates(&self) -> (f64, f64) {
        let r = |(n, k): (usize, usize)| if n == 0 { f64::NAN } else { k as f64 / n as f64 };
        (r(self.inside), r(self.outside))
    }
}

/// How many of `n` values make up the top `fraction` (⌈fraction · n⌉): a spike fires at a rank
/// no larger than this.
pub fn top_rank(n: usize, fraction: f64) -> usize {
    (fraction * n as f64).ceil() as usize
}

/// The D_t a spike must reach to rank in the top `fraction` of `log`'s online steps (the
/// [`top_rank`]-th largest); `None` without online steps.
pub fn fire_level(log: &[StepRecord], fraction: f64) -> Option<f64> {
    let mut v: Vec<f64> = online_steps(log).iter().map(|r| r.d_t).collect();
    v.sort_by(|a, b| b.total_cmp(a));
    v.get(top_rank(v.len(), fraction).saturating_sub(1)).copied()
}

/// The [`Novelty`] of `log` at `boundaries`: windows of `window` stream positions after each
/// change (and, for the loss jump, before it); a spike fires when its D_t > 1 and its rank is at
/// most ⌈`top_fraction` · online steps⌉.
pub fn novelty(log: &[StepRecord], boundaries: &[usize], window: usize, top_fraction: f64) -> Novelty {
    let online = online_steps(log);
    let n = online.len();
    let top = top_rank(n, top_fraction);
    let mean_loss = |lo: usize, hi: usize| {
        let v: Vec<f64> = online.iter().filter(|r| r.position >= lo && r.position < hi).map(|r| r.loss).collect();
        if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
    };
    let changes = boundary_spikes(log, boundaries, window)
        .into_iter()
        .map(|spike| {
            let b = spike.position;
            ChangeResponse {
                fires: spike.max_d_t > 1.0 && spike.rank <= top,
                online_steps: n,
                loss_before: mean_loss(b.saturating_sub(window), b),
                loss_after: mean_loss(b, b + window),
                spike,
            }
        })
        .collect::<Vec<ChangeResponse>>();
    let unseen = boundaries
        .iter()
        .filter(|&&b| log.iter().any(|r| r.position >= b && r.position < b + window) && !changes.iter().any(|c| c.spike.position == b))
        .map(|&b| UnseenChange {
            position: b,
            domain: log.iter().find(|r| r.position >= b).map(|r| r.domain.clone()).unwrap_or_default(),
            loss_before: mean_loss(b.saturating_sub(window), b),
            next: online
                .iter()
                .find(|r| r.position >= b + window)
                .map(|r| (r.position, r.d_t, rank_among(online.iter().map(|o| o.d_t), r.d_t))),
        })
        .collect();
    let near = |p: usize| boundaries.iter().any(|&b| p >= b && p < b + window);
    let (mut inside, mut outside) = ((0, 0), (0, 0));
    for r in &online {
        let slot = if near(r.position) { &mut inside } else { &mut outside };
        slot.0 += 1;
        slot.1 += r.stored as usize;
    }
    Novelty { changes, unseen, inside, outside }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::online::Update;

    fn rec(position: usize, d_t: f64, replay: bool) -> StepRecord {
        StepRecord {
            step: position as i64 + 1,
            position,
            domain: if position < 4 { "a".into() } else { "b".into() },
            loss: 0.1,
            d_t,
            l_reg: 0.0,
            replay,
            stored: false,
            memory_bytes: 0,
            memory_frames: 0,
            step_ms: 1.0,
            update: Update::Applied,
        }
    }

    #[test]
    fn the_spike_after_a_boundary_is_ranked_among_online_steps_only() {
        // Online D_t 1, 2, 3, 0.5 then 9 at the boundary (position 4); a replay step of D_t 50
        // must not count. Online values sorted down: 9, 3, 2, 1, 0.5, 0.4 → 9 ranks 1st; median of
        // the six online values (0.4, 0.5, 1, 2, 3, 9) is (1 + 2) / 2.
        let log = vec![
            rec(0, 1.0, false),
            rec(1, 2.0, false),
            rec(2, 3.0, false),
            rec(3, 0.5, false),
            rec(4, 50.0, true),
            rec(4, 9.0, false),
            rec(5, 0.4, false),
        ];
        let s = boundary_spikes(&log, &[4, 100], 2);
        assert_eq!(s.len(), 1, "no step lies after position 100");
        assert_eq!((s[0].position, s[0].domain.as_str(), s[0].max_d_t, s[0].rank), (4, "b", 9.0, 1));
        assert_eq!(s[0].median_d_t, 1.5);
        // A boundary whose window only holds the 0.4 step: it ranks last of six.
        let s = boundary_spikes(&log, &[5], 1);
        assert_eq!((s[0].max_d_t, s[0].rank), (0.4, 6));
    }

    #[test]
    fn a_change_fires_only_above_one_and_in_the_top_fraction() {
        // 20 online steps: D_t 0.5 everywhere except 3.0 at 4, 1.5 at 10 and 2.0 at 15 (changes
        // at 4, 10 and 15; window 2). Top 10 % of 20 = the 2 largest: 3.0 (rank 1) and 2.0
        // (rank 2) fire, 1.5 (rank 3) exceeds 1 but does not. Frames 4 and 10 are stored, and 7.
        let mut log: Vec<StepRecord> = (0..20).map(|p| rec(p, 0.5, false)).collect();
        for (p, d) in [(4, 3.0), (10, 1.5), (15, 2.0)] {
            log[p].d_t = d;
        }
        for p in [4, 7, 10] {
            log[p].stored = true;
        }
        for (p, l) in [(2, 0.2), (3, 0.4), (4, 0.9), (5, 0.7)] {
            log[p].loss = l;
        }
        let n = novelty(&log, &[4, 10, 15], 2, 0.1);
        let fired: Vec<bool> = n.changes.iter().map(|c| c.fires).collect();
        assert_eq!(fired, [true, false, true]);
        assert_eq!(n.fired(), 2);
        assert_eq!(n.changes[1].spike.rank, 3);
        // Loss before the change at 4: mean of positions 2, 3 = 0.3; after: of 4, 5 = 0.8.
        assert!((n.changes[0].loss_before - 0.3).abs() < 1e-12 && (n.changes[0].loss_after - 0.8).abs() < 1e-12);
        // Inside the windows: positions 4, 5, 10, 11, 15, 16 (6 steps, 2 stored); outside 14, 1.
        assert_eq!((n.inside, n.outside), ((6, 2), (14, 1)));
        let (a, b) = n.admission_rates();
        assert!((a - 2.0 / 6.0).abs() < 1e-12 && (b - 1.0 / 14.0).abs() < 1e-12);
        // The level to reach: the 2nd largest of the 20 online D_t values.
        assert_eq!(fire_level(&log, 0.1), Some(2.0));
        assert!(n.unseen.is_empty());
    }

    #[test]
    fn a_change_whose_window_was_replayed_throughout_is_reported_unseen_not_dropped() {
        // 12 stream positions, D_t 0.5 online; the change at 6 has its window (6, 7) replayed
        // (replay D_t 40 must not count), and the first online step after it, at 8, has D_t 4.0:
        // the largest of the 10 online values, rank 1. A change past the log's end (at 50) is
        // neither seen nor unseen.
        let mut log: Vec<StepRecord> = (0..12).map(|p| rec(p, 0.5, false)).collect();
        for p in [6, 7] {
            log[p].replay = true;
            log[p].d_t = 40.0;
        }
        log[8].d_t = 4.0;
        for (p, l) in [(4, 0.2), (5, 0.6)] {
            log[p].loss = l;
        }
        let n = novelty(&log, &[6, 50], 2, 0.1);
        assert!(n.changes.is_empty());
        assert_eq!(n.fired(), 0);
        assert_eq!(n.unseen.len(), 1);
        let u = &n.unseen[0];
        assert_eq!((u.position, u.domain.as_str(), u.next), (6, "b", Some((8, 4.0, 1))));
        // Loss before: mean of the online positions 4 and 5.
        assert!((u.loss_before - 0.4).abs() < 1e-12);
        // No online step is inside a window: the replayed ones are not admissions' population.
        assert_eq!((n.inside, n.outside), ((0, 0), (10, 0)));
    }
}
