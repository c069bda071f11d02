//! Error metrics of SPEC §6.1: the root-mean-square error of (P38).

/// A running root-mean-square error, SPEC §6.1 (P38), of one state over a run.
///
/// ```
/// use sideslip_estimator::Rmse;
/// let mut beta = Rmse::default();
/// beta.add(0.011, 0.010);
/// beta.add(0.009, 0.010);
/// assert!((beta.value().unwrap() - 0.001).abs() < 1e-12);
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Rmse {
    sum_squared: f64,
    count: u64,
}

impl Rmse {
    /// Adds one estimate and its true value.
    pub fn add(&mut self, estimate: f64, truth: f64) {
        let error = estimate - truth;
        self.sum_squared += error * error;
        self.count += 1;
    }

    /// Adds every pair of `other`: the RMSE over both sets of pairs.
    ///
    /// ```
    /// use sideslip_estimator::Rmse;
    /// let (mut a, mut b) = (Rmse::default(), Rmse::default());
    /// a.add(3.0, 0.0);
    /// b.add(0.0, 0.0);
    /// a.merge(&b);
    /// assert_eq!(a.count(), 2);
    /// assert!((a.value().unwrap() - (4.5f64).sqrt()).abs() < 1e-12);
    /// ```
    pub fn merge(&mut self, other: &Rmse) {
        self.sum_squared += other.sum_squared;
        self.count += other.count;
    }

    /// Number of pairs added.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// `√(Σ e²/N)`, or `None` before the first pair.
    pub fn value(&self) -> Option<f64> {
        (self.count > 0).then(|| (self.sum_squared / self.count as f64).sqrt())
    }
}

/// The RMSE of `estimates` against `truth` (pairs beyond the shorter slice
/// are ignored); `None` when either is empty.
pub fn rmse(estimates: &[f64], truth: &[f64]) -> Option<f64> {
    let mut acc = Rmse::default();
    for (e, t) in estimates.iter().zip(truth) {
        acc.add(*e, *t);
    }
    acc.value()
}
