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
    let rows: Vec<&StepRecord> = log.iter().filter(|r| !r.replay && r.d_t.is_finite()).collect();
    let mut all: Vec<f64> = rows.iter().map(|r| r.d_t).collect();
    let median = crate::stats::median(&mut all.clone());
    all.sort_by(|a, b| b.total_cmp(a));
    boundaries
        .iter()
        .filter_map(|&b| {
            let best = rows.iter().filter(|r| r.position >= b && r.position < b + window).max_by(|x, y| x.d_t.total_cmp(&y.d_t))?;
            let rank = all.iter().position(|&v| v <= best.d_t).unwrap_or(all.len()) + 1;
            Some(BoundarySpike { position: b, domain: best.domain.clone(), max_d_t: best.d_t, median_d_t: median, rank })
        })
        .collect()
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
}
