//! Order statistics and moments used across the crate (evaluation, analysis of the online log,
//! stream latencies, the tracker's calibration): one definition each, so that every table's
//! "median" means the same thing.

/// Median of `v` (sorted in place): the middle value, or the mean of the two middle values for
/// an even length; NaN when empty.
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// The `q`-quantile of `v` by nearest rank (sorted in place): the element at index
/// ⌊n·q⌋ (clamped to the last), so a p99 is a value that occurred; NaN when empty.
pub fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let i = ((v.len() as f64 * q).floor() as usize).min(v.len() - 1);
    v[i]
}

/// Mean and population variance (ddof 0) of `v`; `None` when empty.
pub fn mean_var(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    Some((mean, v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n))
}

/// The spread of one frame's depths: the population standard deviation of ln(depth) over
/// `depths` (metres, all > 0; 0 for fewer than two values). Dimensionless, and unchanged by a
/// global scale, so a median-scaled prediction and its ground truth compare directly: a depth
/// map that is one constant has 0, a scene from 2 m to 8 m about 0.4.
pub fn log_std(depths: &[f64]) -> f64 {
    let ln: Vec<f64> = depths.iter().map(|d| d.ln()).collect();
    mean_var(&ln).map_or(0.0, |(_, var)| var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_std_of_hand_computed_examples() {
        // ln of (1, e, e²) is (0, 1, 2): mean 1, population variance 2/3.
        let e = 1f64.exp();
        assert!((log_std(&[1.0, e, e * e]) - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        // A constant has no spread, whatever its value; a global scale changes nothing.
        assert!(log_std(&[3.5; 7]).abs() < 1e-12);
        assert!((log_std(&[2.0, 8.0]) - log_std(&[20.0, 80.0])).abs() < 1e-12);
        // 2 m and 8 m: ln differ by ln 4, so the std is ln(4)/2 = ln 2.
        assert!((log_std(&[2.0, 8.0]) - 2f64.ln()).abs() < 1e-12);
        assert_eq!(log_std(&[4.0]), 0.0);
        assert_eq!(log_std(&[]), 0.0);
    }

    #[test]
    fn mean_and_population_variance_by_hand() {
        // 1, 2, 3, 6: mean 3, squared deviations 4 + 1 + 0 + 9 = 14, / 4 = 3.5.
        assert_eq!(mean_var(&[1.0, 2.0, 3.0, 6.0]), Some((3.0, 3.5)));
        assert_eq!(mean_var(&[]), None);
    }

    #[test]
    fn median_and_quantiles_by_hand() {
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut [5.0, 1.0, 3.0]), 3.0);
        assert!(median(&mut []).is_nan());
        // 100 values 1..=100: index ⌊100·0.99⌋ = 99 holds 100; ⌊100·0.5⌋ = 50 holds 51.
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        assert_eq!(quantile(&mut v, 0.99), 100.0);
        assert_eq!(quantile(&mut v, 0.5), 51.0);
        assert_eq!(quantile(&mut v, 0.0), 1.0);
        assert!(quantile(&mut [], 0.5).is_nan());
    }
}
