//! What the demo's estimates subscriber books: estimates received, their
//! latency from put to arrival, and their errors against the simulator's
//! truth per manoeuvre; and the live line and closing tables made from it.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use sideslip_proto::EstimateBatch;

use super::fleet::{Fleet, MANOEUVRES};

/// The tally, shared by the subscriber, the publishing loop and the report.
pub struct Tally {
    /// Per car, per sample index: nanoseconds since the start when it was put
    /// (0 = not yet put).
    pub sent_ns: Vec<Vec<AtomicU64>>,
    /// Estimates received in total.
    pub received: AtomicU64,
    /// Estimates that named a sample the demo never sent (must stay 0).
    pub unexpected: AtomicU64,
    /// Estimates that arrived out of order for their car (must stay 0).
    pub reordered: AtomicU64,
    inner: Mutex<TallyInner>,
}

#[derive(Default)]
struct TallyInner {
    /// Latencies, put → estimate received, µs, since the last report.
    window_latency_us: Vec<f64>,
    /// Every latency, µs.
    latency_us: Vec<f64>,
    /// Per manoeuvre: Σ (β̂ − β)², Σ (r̂ − r)², Σ (û − u)², count.
    errors: [[f64; 4]; 4],
    /// Per car: the last estimate's sample index.
    last_index: HashMap<usize, i64>,
}

impl Tally {
    /// An empty tally for `fleet`.
    pub fn new(fleet: &Fleet) -> Tally {
        Tally {
            sent_ns: fleet
                .runs
                .iter()
                .map(|r| (0..r.samples.len()).map(|_| AtomicU64::new(0)).collect())
                .collect(),
            received: AtomicU64::new(0),
            unexpected: AtomicU64::new(0),
            reordered: AtomicU64::new(0),
            inner: Mutex::new(TallyInner::default()),
        }
    }

    /// Books one estimate batch of `car`, received `now_ns` after the start.
    pub fn record(&self, fleet: &Fleet, car: usize, batch: &EstimateBatch, now_ns: u64) {
        let Ok(mut inner) = self.inner.lock() else {
            return;
        };
        let run = &fleet.runs[car];
        let which = fleet.manoeuvre_of[car];
        for estimate in &batch.estimates {
            let index = estimate.t_us / fleet.period_us;
            let Some(truth) = usize::try_from(index).ok().and_then(|i| run.samples.get(i)) else {
                self.unexpected.fetch_add(1, Ordering::Relaxed);
                continue;
            };
            self.received.fetch_add(1, Ordering::Relaxed);
            let previous = inner.last_index.insert(car, index);
            if previous.is_some_and(|p| p >= index) {
                self.reordered.fetch_add(1, Ordering::Relaxed);
            }
            let sent_ns = self.sent_ns[car][index as usize].load(Ordering::Relaxed);
            if sent_ns > 0 {
                let latency_us = now_ns.saturating_sub(sent_ns) as f64 / 1000.0;
                inner.window_latency_us.push(latency_us);
                inner.latency_us.push(latency_us);
            }
            let errors = &mut inner.errors[which];
            errors[0] += (estimate.beta - truth.true_beta).powi(2);
            errors[1] += (estimate.yaw_rate - truth.true_yaw_rate).powi(2);
            errors[2] += (estimate.speed - truth.true_speed).powi(2);
            errors[3] += 1.0;
        }
    }

    /// The latency p50 and p99 (ms) since the last call, and the fleet's β
    /// RMSE so far.
    pub fn window(&self) -> Result<(f64, f64, f64), String> {
        let mut inner = self.inner.lock().map_err(|_| "tally lock poisoned".to_string())?;
        let mut window = std::mem::take(&mut inner.window_latency_us);
        let p50 = percentile(&mut window, 0.50) / 1000.0;
        let p99 = percentile(&mut window, 0.99) / 1000.0;
        Ok((p50, p99, fleet_rmse(&inner.errors, 0)))
    }

    /// The closing tables: delivery and latency, then the errors per
    /// manoeuvre. `sent` samples were published in `drive_seconds`.
    pub fn summary(
        &self,
        vehicles: usize,
        sent: u64,
        drive_seconds: f64,
        rejects: u64,
    ) -> Result<String, String> {
        let received = self.received.load(Ordering::Relaxed);
        let inner = self.inner.lock().map_err(|_| "tally lock poisoned".to_string())?;
        let mut latency = inner.latency_us.clone();
        let mut md = String::from("\n| | |\n|---|---|\n");
        md += &format!("| vehicles | {vehicles} |\n");
        md += &format!(
            "| samples published | {sent} in {drive_seconds:.1} s ({:.0}/s) |\n",
            sent as f64 / drive_seconds
        );
        md += &format!(
            "| estimates received | {received} ({} missing) |\n",
            sent.saturating_sub(received)
        );
        md += &format!(
            "| out of order / unexpected | {} / {} |\n",
            self.reordered.load(Ordering::Relaxed),
            self.unexpected.load(Ordering::Relaxed)
        );
        md += &format!(
            "| latency put → estimate | p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms |\n",
            percentile(&mut latency, 0.50) / 1000.0,
            percentile(&mut latency, 0.99) / 1000.0,
            percentile(&mut latency, 1.0) / 1000.0
        );
        md += &format!("| service rejects | {rejects} |\n\n");
        md += "| manoeuvre | β RMSE (mrad) | yaw rate RMSE (mrad/s) | speed RMSE (m/s) | estimates |\n";
        md += "|---|---|---|---|---|\n";
        for (which, name) in MANOEUVRES.iter().enumerate() {
            let [beta, yaw, speed, count] = inner.errors[which];
            if count > 0.0 {
                md += &format!(
                    "| {name} | {:.3} | {:.3} | {:.4} | {count} |\n",
                    (beta / count).sqrt() * 1e3,
                    (yaw / count).sqrt() * 1e3,
                    (speed / count).sqrt()
                );
            }
        }
        md += &format!(
            "| fleet | {:.3} | | | {received} |\n",
            fleet_rmse(&inner.errors, 0) * 1e3
        );
        Ok(md)
    }
}

/// The RMSE of error column `column` over every manoeuvre.
fn fleet_rmse(errors: &[[f64; 4]; 4], column: usize) -> f64 {
    let (sum, count) = errors
        .iter()
        .fold((0.0, 0.0), |(s, n), e| (s + e[column], n + e[3]));
    if count > 0.0 {
        (sum / count).sqrt()
    } else {
        f64::NAN
    }
}

/// The `q` quantile (0–1) of `values` (sorted in place); NaN when empty.
fn percentile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((values.len() - 1) as f64 * q).round() as usize;
    values[rank.min(values.len() - 1)]
}
