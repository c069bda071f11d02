//! What the `/metrics` endpoint exposes (`docs/DEPLOY.md`, "Metrics and
//! probes"), in the OpenMetrics text format of the `prometheus-client`
//! crate, all under the prefix `sideslip_`:
//!
//! - the counters and gauges of [`ServiceStatus`] (`docs/PROTOCOL.md` §4.6),
//!   read from [`Stats`] at each scrape, so the two can never disagree:
//!   samples received, estimates and events published, rejections by
//!   reason (every reason, zeros included), sample batches lost upstream
//!   and not recovered (`batches_lost`, a counter of its own since it is
//!   no rejection), vehicles in memory and only
//!   checkpointed, workers, uptime;
//! - every worker's queue depth;
//! - the histogram of the time a worker takes for one sample batch: from
//!   taking it off its queue to its estimates and events handed to Zenoh
//!   (restoring the vehicle from the store, if needed, included). A batch,
//!   not a sample, because the batch is the worker's unit of work and what
//!   a publisher waits on; `sum / count` over samples is in the counters.
//!
//! The metrics exist only when `metrics_listen` is set: with it unset the
//! workers observe nothing.

use std::fmt;
use std::sync::Arc;

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeMetric};
use prometheus_client::metrics::counter::ConstCounter;
use prometheus_client::metrics::gauge::ConstGauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::metrics::info::Info;
use prometheus_client::metrics::TypedMetric;
use prometheus_client::registry::{Registry, Unit};
use sideslip_proto::RejectReason;

use super::stats::Stats;

/// The `Content-Type` of [`Metrics::render`]'s text.
pub const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// The smallest upper bound of the batch-time histogram: 10 µs.
const BATCH_SECONDS_FIRST_BOUND: f64 = 1e-5;

/// The batch-time histogram's buckets, each twice the one before: 10 µs to
/// 0.66 s, and +Inf.
const BATCH_SECONDS_BUCKETS: u16 = 17;

/// The registry of one service instance and the histogram its workers
/// observe.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    batch_seconds: Histogram,
}

impl Metrics {
    /// The metrics of the instance counted by `stats`.
    pub fn new(stats: Arc<Stats>) -> Self {
        let mut registry = Registry::with_prefix("sideslip");
        let status = stats.snapshot();
        registry.register(
            "build",
            "The service's version and instance name",
            Info::new(vec![
                ("version", env!("CARGO_PKG_VERSION").to_owned()),
                ("instance", status.instance),
            ]),
        );
        let batch_seconds = Histogram::new(exponential_buckets(
            BATCH_SECONDS_FIRST_BOUND,
            2.0,
            BATCH_SECONDS_BUCKETS,
        ));
        registry.register_with_unit(
            "worker_batch",
            "Time a worker takes for one sample batch: off its queue to estimates and events handed to Zenoh",
            Unit::Seconds,
            batch_seconds.clone(),
        );
        registry.register_collector(Box::new(StatusCollector { stats }));
        Self {
            registry,
            batch_seconds,
        }
    }

    /// The histogram of the time one sample batch takes in a worker (give
    /// a clone to every worker).
    pub fn batch_seconds(&self) -> Histogram {
        self.batch_seconds.clone()
    }

    /// Every metric in the OpenMetrics text format ([`CONTENT_TYPE`]),
    /// ending with `# EOF`.
    pub fn render(&self) -> Result<String, fmt::Error> {
        let mut text = String::new();
        prometheus_client::encoding::text::encode(&mut text, &self.registry)?;
        Ok(text)
    }
}

/// Reads the status counters at each scrape. (The registry ends the help
/// of the metrics registered with it with a period; these end with one too.)
#[derive(Debug)]
struct StatusCollector {
    stats: Arc<Stats>,
}

/// Writes one metric without labels.
fn plain<M: EncodeMetric + TypedMetric>(
    encoder: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    unit: Option<&Unit>,
    metric: M,
) -> Result<(), fmt::Error> {
    metric.encode(encoder.encode_descriptor(name, help, unit, M::TYPE)?)
}

impl Collector for StatusCollector {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), fmt::Error> {
        let status = self.stats.snapshot();
        let e = &mut encoder;
        plain(
            e,
            "samples_received",
            "Samples received in decoded batches, accepted or not.",
            None,
            ConstCounter::new(status.samples_in),
        )?;
        let mut family = e.encode_descriptor(
            "rejected",
            "Rejected inputs by reason: samples, or whole payloads that could not be decoded.",
            None,
            <ConstCounter as TypedMetric>::TYPE,
        )?;
        for reason in RejectReason::ALL
            .into_iter()
            .filter(|r| *r != RejectReason::BatchesLost)
        {
            let labels = [("reason", reason.as_str())];
            ConstCounter::new(self.stats.rejected(reason)).encode(family.encode_family(&labels)?)?;
        }
        plain(
            e,
            "sample_batches_lost",
            "Sample batches a sequenced publisher sent that never arrived and could not be recovered from its cache.",
            None,
            ConstCounter::new(self.stats.rejected(RejectReason::BatchesLost)),
        )?;
        plain(
            e,
            "estimates_published",
            "Estimates published.",
            None,
            ConstCounter::new(status.estimates_out),
        )?;
        plain(
            e,
            "events_published",
            "Events published.",
            None,
            ConstCounter::new(status.events_out),
        )?;
        plain(
            e,
            "vehicles",
            "Vehicles with a filter in memory.",
            None,
            ConstGauge::new(status.vehicles),
        )?;
        plain(
            e,
            "vehicles_checkpointed",
            "Vehicles known only from the checkpoint store.",
            None,
            ConstGauge::new(status.vehicles_checkpointed),
        )?;
        plain(
            e,
            "workers",
            "Worker threads.",
            None,
            ConstGauge::new(status.workers),
        )?;
        plain(
            e,
            "uptime",
            "Time since the service started.",
            Some(&Unit::Seconds),
            ConstGauge::new(status.uptime_s),
        )?;
        let mut family = e.encode_descriptor(
            "worker_queue_depth",
            "Commands (sample batches, queries) queued for a worker, a sender waiting for room included.",
            None,
            <ConstGauge as TypedMetric>::TYPE,
        )?;
        for (worker, depth) in self.stats.queue_depths().into_iter().enumerate() {
            let labels = [("worker", worker.to_string())];
            ConstGauge::new(depth).encode(family.encode_family(&labels)?)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    fn value<'a>(text: &'a str, series: &str) -> Option<&'a str> {
        text.lines()
            .find_map(|line| line.strip_prefix(series)?.strip_prefix(' '))
    }

    #[test]
    fn the_text_has_the_status_counters_depths_and_histogram() {
        let stats = Arc::new(Stats::new("node-1".into(), 2, Duration::from_secs(1)));
        Stats::add(&stats.samples_in, 42);
        stats.reject(RejectReason::OutOfOrder, 3, "late");
        stats.reject(RejectReason::BatchesLost, 2, "lost");
        stats.queued(1);
        let metrics = Metrics::new(stats.clone());
        metrics.batch_seconds().observe(0.002);
        let text = metrics.render().expect("renders");
        assert_eq!(
            value(&text, "sideslip_samples_received_total"),
            Some("42"),
            "{text}"
        );
        assert_eq!(
            value(&text, "sideslip_rejected_total{reason=\"out_of_order\"}"),
            Some("3"),
            "{text}"
        );
        assert_eq!(
            value(&text, "sideslip_rejected_total{reason=\"duplicate\"}"),
            Some("0"),
            "every reason is listed: {text}"
        );
        assert_eq!(
            value(&text, "sideslip_sample_batches_lost_total"),
            Some("2"),
            "{text}"
        );
        assert!(!text.contains("reason=\"batches_lost\""), "no rejection: {text}");
        assert_eq!(
            value(&text, "sideslip_worker_queue_depth{worker=\"0\"}"),
            Some("0"),
            "{text}"
        );
        assert_eq!(
            value(&text, "sideslip_worker_queue_depth{worker=\"1\"}"),
            Some("1"),
            "{text}"
        );
        assert_eq!(value(&text, "sideslip_workers"), Some("2"), "{text}");
        assert_eq!(
            value(&text, "sideslip_worker_batch_seconds_count"),
            Some("1"),
            "{text}"
        );
        assert!(
            text.contains("sideslip_build_info{version=\"") && text.contains("instance=\"node-1\""),
            "{text}"
        );
        assert!(text.ends_with("# EOF\n"), "{text}");
    }
}
