//! Summary statistics shared by every table and report: the mean of an iterator and the
//! (upper) median of a sample, both `None` when there is nothing to summarise.

/// Arithmetic mean of `values`; `None` when empty.
pub fn mean(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (s, n) = values
        .into_iter()
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

/// The upper median of `values` (element `⌊n/2⌋` in sorted order, NaNs last by `total_cmp`);
/// `None` when empty.
pub fn median(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let mut v: Vec<f64> = values.into_iter().collect();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_median_agree_with_their_definitions() {
        assert_eq!(mean([]), None);
        assert_eq!(median([]), None);
        assert_eq!(mean([1.0, 2.0, 6.0]), Some(3.0));
        assert_eq!(median([6.0, 1.0, 2.0]), Some(2.0));
        // Even length: the upper of the two middle values.
        assert_eq!(median([4.0, 1.0, 3.0, 2.0]), Some(3.0));
        assert_eq!(median([5.0]), Some(5.0));
    }
}
