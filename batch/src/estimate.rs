//! The estimation step of a batch run: the sorted rows of a bucket, vehicle
//! by vehicle, through the filters or the smoother, and each vehicle's log
//! through the re-identification of its parameters when asked.
//!
//! [`Engine::run`] is the one place that runs filters. It works one of three
//! ways ([`Method`]):
//!
//! - **Lanes**, for the filter kinds the estimator's lanes kernel covers
//!   (`ckf`, `mcc-ckf`, `imcc-ckf`, `aickf`, `imcc-aickf`, with Euler
//!   integration and windowed adaptation). The rows of up to
//!   [`GROUP_VEHICLES`] consecutive vehicles, at most the engine's
//!   `group_rows` rows in all, are gathered and stepped together in one
//!   [`Lanes`]: call k gives every vehicle its k-th row, each on its own
//!   clock, and a vehicle with fewer rows is idle (`None`). The results are
//!   then handed on vehicle by vehicle, in the stream's order. A vehicle
//!   with more than [`MAX_LANE_ROWS`] rows is not gathered: it runs through
//!   a [`Tracker`] as its rows stream, so memory does not grow with a log.
//! - **Tracker**: one [`Tracker`] per vehicle as its rows stream, for the
//!   other kinds and options (the lanes would step them by the same scalar
//!   tracker, only slower).
//! - **Smooth**: each vehicle's log through a [`Smoother`], which runs the
//!   tracker forward and then smooths; its estimates replace the filtered
//!   ones. A vehicle's log is held whole, up to [`MAX_LOG_SAMPLES`] samples
//!   (RTS) or [`MAX_GAUSS_NEWTON_SAMPLES`] (Gauss–Newton, which needs about
//!   three times the memory per sample); a longer one is smoothed in
//!   consecutive pieces of that many, each from a fresh start.
//!
//! With an [`IdentifyConfig`], each vehicle's log (its first
//! [`MAX_LOG_SAMPLES`] samples) also goes through
//! [`sideslip_estimator::identify::identify`], from the run's configuration,
//! and with a [`TuneConfig`] as well (`--tune`, [`Engine::with_tuning`])
//! through [`sideslip_estimator::tune::tune`] (SPEC §4.8), from the fitted
//! stiffnesses when there are any.
//!
//! Every way gives each sample the result a fresh [`Tracker`] (or the
//! smoother) gives it over the vehicle's rows in order: the lanes are the
//! tracker's arithmetic operation by operation, and the tests here compare
//! them with per-vehicle trackers bit for bit on randomised buckets with
//! duplicates, gaps and bad rows. Which way a vehicle takes depends only on
//! its own row count, never on the other vehicles of its bucket, the jobs or
//! the memory budget.

use std::io;
use std::sync::{Arc, Mutex};

use sideslip_estimator::batch::{Lanes, Mode};
use sideslip_estimator::identify::{identify, Identification, IdentifyConfig, IdentifyError};
use sideslip_estimator::smoother::{Smoother, SmootherError, SmootherMethod};
use sideslip_estimator::tune::{tune, TuneConfig, TuneError, Tuning};
use sideslip_estimator::{Estimate, Sample, SampleError, Tracker, TrackerConfig};

use super::spill::{Origin, RowStream, SortedRow};

/// Most vehicles stepped together in one lanes group.
pub const GROUP_VEHICLES: usize = 64;

/// Most rows of one vehicle gathered for the lanes (2^16, about 11 minutes
/// at 100 Hz); a longer vehicle streams through a tracker.
pub const MAX_LANE_ROWS: usize = 1 << 16;

/// Most samples of one vehicle held at once for RTS smoothing and for
/// identification (2^19, about 87 minutes at 100 Hz; about 0.7 kB a sample
/// while they run).
pub const MAX_LOG_SAMPLES: usize = 1 << 19;

/// Most samples of one vehicle smoothed at once by Gauss–Newton (2^17,
/// about 22 minutes at 100 Hz; about 2.4 kB a sample while it runs).
pub const MAX_GAUSS_NEWTON_SAMPLES: usize = 1 << 17;

/// Most blocks the Gauss–Newton smoother's cache of faer analyses may hold
/// (summed over its segment lengths, a few hundred bytes a block) before a
/// worker starts a fresh cache.
pub const MAX_CACHED_BLOCKS: usize = 1 << 18;

/// Bytes of one row gathered for the lanes: its sample, origin and result.
pub const GROUP_BYTES_PER_ROW: usize = std::mem::size_of::<Sample>()
    + std::mem::size_of::<Origin>()
    + std::mem::size_of::<Option<Result<Estimate, SampleError>>>();

/// Most samples of one vehicle smoothed at once by `method`:
/// [`MAX_LOG_SAMPLES`], or [`MAX_GAUSS_NEWTON_SAMPLES`] for Gauss–Newton.
pub fn piece_samples(method: SmootherMethod) -> usize {
    match method {
        SmootherMethod::Rts => MAX_LOG_SAMPLES,
        SmootherMethod::GaussNewton(_) => MAX_GAUSS_NEWTON_SAMPLES,
    }
}

/// Where [`Engine::run`] puts what it produces.
pub trait EstimateSink {
    /// One estimate of `vehicle`, in the vehicle's time order.
    fn estimate(&mut self, vehicle: &Arc<str>, estimate: &Estimate) -> io::Result<()>;
    /// A row the tracker rejected; nothing else changes.
    fn rejected(&mut self, origin: Origin, error: SampleError);
    /// The rows at `origins` of `vehicle` could not be smoothed (`error`):
    /// they have no estimates.
    fn not_smoothed(&mut self, vehicle: &Arc<str>, origins: &[Origin], error: &SmootherError);
    /// The re-identification of `vehicle` from its log.
    fn identified(&mut self, vehicle: &Arc<str>, identified: &Identified) -> io::Result<()>;
    /// Every row of one vehicle has been processed (`rows` of them).
    fn vehicle_done(&mut self, rows: u64);
}

/// One vehicle's re-identification.
#[derive(Debug, Clone)]
pub struct Identified {
    /// The vehicle's rows in this run.
    pub rows: u64,
    /// The rows given to the identification: all of them, or the first
    /// [`MAX_LOG_SAMPLES`].
    pub samples: usize,
    /// The fit, or why there is none.
    pub result: Result<Identification, IdentifyError>,
    /// With `--tune`: the noise fitted after the stiffnesses, or why none.
    pub tuning: Option<Result<Tuning, TuneError>>,
}

/// How the vehicles of a run are estimated (see the [module docs](self)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    /// Many vehicles stepped together in the lanes kernel.
    Lanes,
    /// One tracker per vehicle.
    Tracker,
    /// Each vehicle's log smoothed.
    Smooth(SmootherMethod),
}

/// What [`Engine::run`] did, for the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EngineStats {
    /// Vehicles seen.
    pub vehicles: u64,
    /// Vehicles stepped in lanes.
    pub in_lanes: u64,
    /// Vehicles run by their own tracker (with [`Method::Lanes`]: those
    /// with more than [`MAX_LANE_ROWS`] rows).
    pub by_tracker: u64,
    /// Vehicles smoothed.
    pub smoothed: u64,
    /// Smoothed vehicles longer than a piece ([`piece_samples`]), smoothed
    /// in pieces.
    pub split: u64,
    /// Pieces that could not be smoothed.
    pub failed_pieces: u64,
    /// Segments smoothed (the tracker's resets split a log).
    pub segments: u64,
    /// Vehicles identified.
    pub identified: u64,
    /// Vehicles the identification gave no fit for.
    pub not_identified: u64,
    /// Vehicles whose noise was fitted (`--tune`).
    pub tuned: u64,
    /// Vehicles the tuning gave no fit for.
    pub not_tuned: u64,
}

impl std::ops::AddAssign for EngineStats {
    fn add_assign(&mut self, o: Self) {
        self.vehicles += o.vehicles;
        self.in_lanes += o.in_lanes;
        self.by_tracker += o.by_tracker;
        self.smoothed += o.smoothed;
        self.split += o.split;
        self.failed_pieces += o.failed_pieces;
        self.tuned += o.tuned;
        self.not_tuned += o.not_tuned;
        self.segments += o.segments;
        self.identified += o.identified;
        self.not_identified += o.not_identified;
    }
}

/// What a run does with each vehicle, and the limits of its memory.
#[derive(Debug, Clone)]
pub struct Engine {
    config: TrackerConfig,
    method: Method,
    identify: Option<IdentifyConfig>,
    /// Fit each identified vehicle's noise as well (`--tune`).
    tune: Option<TuneConfig>,
    /// Most rows a lanes group gathers (at least `max_lane_rows`).
    group_rows: usize,
    /// Most rows of one vehicle in a lanes group.
    max_lane_rows: usize,
    /// Most samples of one vehicle smoothed at once.
    piece_samples: usize,
    /// Most samples of one vehicle identified.
    max_log_samples: usize,
    /// A fresh tracker, cloned for each vehicle.
    fresh: Tracker,
    /// `config`, once per lane of a group.
    configs: Vec<TrackerConfig>,
    /// A smoother with an empty cache, cloned into each worker.
    smoother: Option<Smoother>,
}

/// One worker thread's reusable buffers and smoother.
#[derive(Debug, Default)]
pub struct Worker {
    /// The gathered rows' samples (a lanes group, or a piece to smooth).
    samples: Vec<Sample>,
    /// Where each gathered row came from.
    origins: Vec<Origin>,
    /// The results of the gathered rows, by row.
    results: Vec<Option<Result<Estimate, SampleError>>>,
    /// The gathered vehicles: id and their rows' range.
    vehicles: Vec<(Arc<str>, usize, usize)>,
    /// One lanes step's samples, one per lane (`None`: idle).
    step_samples: Vec<Option<Sample>>,
    /// One lanes step's results, one per lane.
    step_results: Vec<Option<Result<Estimate, SampleError>>>,
    /// This worker's smoother, with its cache of faer analyses.
    smoother: Option<Smoother>,
}

impl Engine {
    /// The engine for `config`: the lanes when they cover it, else a
    /// tracker per vehicle; the smoother instead with `smooth`; and the
    /// identification with `identify`. A lanes group gathers at most
    /// `group_rows` rows (raised to [`MAX_LANE_ROWS`]).
    pub fn new(
        config: TrackerConfig,
        smooth: Option<SmootherMethod>,
        identify: Option<IdentifyConfig>,
        group_rows: usize,
    ) -> Result<Engine, String> {
        let fresh = Tracker::new(config).map_err(|e| format!("vehicle config: {e}"))?;
        if let Some(options) = &identify {
            options
                .validate()
                .map_err(|e| format!("identification options: {e}"))?;
        }
        let smoother = smooth
            .map(|method| Smoother::new(config, method))
            .transpose()
            .map_err(|e| e.to_string())?;
        let in_lanes = Lanes::new(&[config])
            .map_err(|e| format!("vehicle config: {e}"))?
            .mode(0)
            == Mode::Lanes;
        let method = match smooth {
            Some(method) => Method::Smooth(method),
            None if in_lanes => Method::Lanes,
            None => Method::Tracker,
        };
        Ok(Engine {
            config,
            method,
            identify,
            tune: None,
            group_rows: group_rows.max(MAX_LANE_ROWS),
            max_lane_rows: MAX_LANE_ROWS,
            piece_samples: smooth.map_or(MAX_LOG_SAMPLES, piece_samples),
            max_log_samples: MAX_LOG_SAMPLES,
            fresh,
            configs: vec![config; GROUP_VEHICLES],
            smoother,
        })
    }

    /// The same engine that also fits each identified vehicle's noise with
    /// `tune` (SPEC §4.8); `None` leaves it as it is. Fails on invalid
    /// options, or when there is no identification to go with.
    pub fn with_tuning(mut self, tune: Option<TuneConfig>) -> Result<Engine, String> {
        if let Some(options) = &tune {
            options.validate().map_err(|e| format!("tuning options: {e}"))?;
            if self.identify.is_none() {
                return Err(
                    "--tune needs --identify DIR: the tuned noise goes into DIR's config files".into(),
                );
            }
        }
        self.tune = tune.or(self.tune);
        Ok(self)
    }

    /// The same engine with lanes groups of at most `group_rows` rows
    /// (raised to [`MAX_LANE_ROWS`]); the results do not depend on it.
    pub fn with_group_rows(mut self, group_rows: usize) -> Self {
        self.group_rows = group_rows.max(self.max_lane_rows);
        self
    }

    /// The same engine with smaller limits, to exercise them in tests:
    /// `max_log_samples` for both the smoothing pieces and the
    /// identification.
    #[cfg(test)]
    pub fn with_limits(mut self, group_rows: usize, max_lane_rows: usize, max_log_samples: usize) -> Self {
        self.max_lane_rows = max_lane_rows.max(1);
        self.group_rows = group_rows.max(self.max_lane_rows);
        self.max_log_samples = max_log_samples.max(1);
        self.piece_samples = self.max_log_samples;
        self
    }

    /// How the vehicles are estimated.
    pub fn method(&self) -> Method {
        self.method
    }

    /// The tracker configuration of every vehicle.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Fresh buffers for one worker thread.
    pub fn worker(&self) -> Worker {
        Worker::default()
    }

    /// One set of worker buffers per thread of the current rayon pool, for
    /// [`Engine::with_thread_worker`].
    pub fn thread_workers(&self) -> Vec<Mutex<Worker>> {
        (0..rayon::current_num_threads().max(1))
            .map(|_| Mutex::new(self.worker()))
            .collect()
    }

    /// Calls `f` with this rayon thread's worker of `workers` (one per
    /// thread, [`Engine::thread_workers`]), so that its buffers and
    /// smoother are reused from bucket to bucket; with fresh buffers
    /// should that worker be taken (a thread that stole another bucket
    /// while it waited inside one) or poisoned. Which worker runs a
    /// bucket never changes its results.
    pub fn with_thread_worker<R>(&self, workers: &[Mutex<Worker>], f: impl FnOnce(&mut Worker) -> R) -> R {
        let slot = rayon::current_thread_index().unwrap_or(0) % workers.len().max(1);
        match workers.get(slot).and_then(|w| w.try_lock().ok()) {
            Some(mut worker) => f(&mut worker),
            None => f(&mut self.worker()),
        }
    }

    /// Runs every vehicle of `rows` and hands the results to `sink`. `rows`
    /// must be grouped by vehicle (one contiguous run of rows per vehicle)
    /// and in time order within a vehicle, as
    /// [`super::spill::sort_bucket`] gives them; a sample the tracker
    /// rejects (a duplicate time, an implausible input) goes to
    /// [`EstimateSink::rejected`] and the vehicle goes on.
    pub fn run(
        &self,
        worker: &mut Worker,
        rows: &mut RowStream<'_>,
        sink: &mut dyn EstimateSink,
    ) -> io::Result<EngineStats> {
        let mut reader = VehicleRows::new(rows);
        let mut stats = EngineStats::default();
        match self.method {
            Method::Lanes => self.run_lanes(worker, &mut reader, sink, &mut stats)?,
            Method::Tracker => {
                while let Some(first) = reader.next_vehicle()? {
                    stats.vehicles += 1;
                    stats.by_tracker += 1;
                    let vehicle = first.vehicle.clone();
                    let first = std::iter::once((first.origin, first.sample));
                    self.stream_vehicle(&vehicle, first, &mut reader, sink, &mut stats)?;
                }
            }
            Method::Smooth(_) => {
                while let Some(first) = reader.next_vehicle()? {
                    stats.vehicles += 1;
                    self.smooth_vehicle(worker, first, &mut reader, sink, &mut stats)?;
                }
            }
        }
        Ok(stats)
    }

    /// The lanes way: gathers groups of vehicles and steps each together.
    fn run_lanes(
        &self,
        w: &mut Worker,
        reader: &mut VehicleRows<'_, '_>,
        sink: &mut dyn EstimateSink,
        stats: &mut EngineStats,
    ) -> io::Result<()> {
        w.samples.clear();
        w.origins.clear();
        w.vehicles.clear();
        while let Some(first) = reader.next_vehicle()? {
            stats.vehicles += 1;
            let vehicle = first.vehicle.clone();
            let mut start = w.samples.len();
            let mut row = Some(first);
            let mut overflow = None;
            while let Some(r) = row {
                if w.samples.len() - start == self.max_lane_rows {
                    overflow = Some(r);
                    break;
                }
                if w.samples.len() == self.group_rows {
                    // The group is full: the vehicles before this one go,
                    // and its rows move to the front.
                    self.flush_group(w, sink, stats)?;
                    start = 0;
                }
                w.samples.push(r.sample);
                w.origins.push(r.origin);
                row = reader.next_row(&vehicle)?;
            }
            match overflow {
                None => {
                    w.vehicles.push((vehicle, start, w.samples.len()));
                    if w.vehicles.len() == GROUP_VEHICLES {
                        self.flush_group(w, sink, stats)?;
                    }
                }
                Some(r) => {
                    // Too long for the lanes: the vehicles before it go, then
                    // it streams through a tracker, from its gathered rows on.
                    self.flush_group(w, sink, stats)?;
                    stats.by_tracker += 1;
                    let gathered = w.origins.iter().copied().zip(w.samples.iter().copied());
                    let rows = gathered.chain(std::iter::once((r.origin, r.sample)));
                    self.stream_vehicle(&vehicle, rows, reader, sink, stats)?;
                    w.samples.clear();
                    w.origins.clear();
                }
            }
        }
        self.flush_group(w, sink, stats)
    }

    /// Steps the gathered vehicles together, hands on their results vehicle
    /// by vehicle, and drops their rows (keeping any rows after them).
    fn flush_group(
        &self,
        w: &mut Worker,
        sink: &mut dyn EstimateSink,
        stats: &mut EngineStats,
    ) -> io::Result<()> {
        let Some(&(_, _, end)) = w.vehicles.last() else {
            return Ok(());
        };
        let lanes_count = w.vehicles.len();
        let mut lanes = Lanes::new(&self.configs[..lanes_count])
            .map_err(|e| io::Error::other(format!("vehicle config: {e}")))?;
        w.results.clear();
        w.results.resize(end, None);
        w.step_samples.clear();
        w.step_samples.resize(lanes_count, None);
        w.step_results.clear();
        w.step_results.resize(lanes_count, None);
        let longest = w.vehicles.iter().map(|(_, a, b)| b - a).max().unwrap_or(0);
        for k in 0..longest {
            for (slot, (_, start, stop)) in w.step_samples.iter_mut().zip(&w.vehicles) {
                *slot = (start + k < *stop).then(|| w.samples[start + k]);
            }
            lanes.step_sequential(&w.step_samples, &mut w.step_results);
            for (result, (_, start, _)) in w.step_results.iter_mut().zip(&w.vehicles) {
                if let Some(result) = result.take() {
                    w.results[start + k] = Some(result);
                }
            }
        }
        for (vehicle, start, stop) in &w.vehicles {
            for i in *start..*stop {
                let result = w.results[i]
                    .take()
                    .ok_or_else(|| io::Error::other("the lanes gave no result for a sample"))?;
                emit(sink, vehicle, w.origins[i], result)?;
            }
            stats.in_lanes += 1;
            let rows = (stop - start) as u64;
            self.identify_vehicle(vehicle, rows, &w.samples[*start..*stop], sink, stats)?;
            sink.vehicle_done(rows);
        }
        w.samples.drain(..end);
        w.origins.drain(..end);
        w.vehicles.clear();
        Ok(())
    }

    /// One vehicle through a fresh tracker: `first` rows, then the rest of
    /// its rows from `reader`, each result handed on as it comes.
    fn stream_vehicle(
        &self,
        vehicle: &Arc<str>,
        first: impl Iterator<Item = (Origin, Sample)>,
        reader: &mut VehicleRows<'_, '_>,
        sink: &mut dyn EstimateSink,
        stats: &mut EngineStats,
    ) -> io::Result<()> {
        let mut tracker = self.fresh.clone();
        let mut log = Vec::new();
        let mut rows = 0u64;
        let mut step = |origin: Origin, sample: Sample, sink: &mut dyn EstimateSink| {
            rows += 1;
            if self.identify.is_some() && log.len() < self.max_log_samples {
                log.push(sample);
            }
            emit(sink, vehicle, origin, tracker.step(&sample))
        };
        for (origin, sample) in first {
            step(origin, sample, sink)?;
        }
        while let Some(row) = reader.next_row(vehicle)? {
            step(row.origin, row.sample, sink)?;
        }
        self.identify_vehicle(vehicle, rows, &log, sink, stats)?;
        sink.vehicle_done(rows);
        Ok(())
    }

    /// One vehicle through the worker's smoother, in pieces of at most
    /// `piece_samples` rows; identified from its first `max_log_samples`.
    fn smooth_vehicle(
        &self,
        w: &mut Worker,
        first: SortedRow,
        reader: &mut VehicleRows<'_, '_>,
        sink: &mut dyn EstimateSink,
        stats: &mut EngineStats,
    ) -> io::Result<()> {
        let Some(prototype) = &self.smoother else {
            return Err(io::Error::other("smoothing without a smoother"));
        };
        let smoother = w.smoother.get_or_insert_with(|| prototype.clone());
        let vehicle = first.vehicle.clone();
        let mut next = Some(first);
        let mut rows = 0u64;
        let mut pieces = 0u64;
        let mut log = Vec::new();
        while let Some(r) = next.take() {
            w.samples.clear();
            w.origins.clear();
            w.samples.push(r.sample);
            w.origins.push(r.origin);
            while w.samples.len() < self.piece_samples {
                match reader.next_row(&vehicle)? {
                    Some(r) => {
                        w.samples.push(r.sample);
                        w.origins.push(r.origin);
                    }
                    None => break,
                }
            }
            pieces += 1;
            rows += w.samples.len() as u64;
            match smoother.smooth(&w.samples) {
                Ok(smoothing) => {
                    stats.segments += smoothing.segments as u64;
                    for (result, origin) in smoothing.estimates.into_iter().zip(&w.origins) {
                        emit(sink, &vehicle, *origin, result)?;
                    }
                }
                Err(error) => {
                    stats.failed_pieces += 1;
                    sink.not_smoothed(&vehicle, &w.origins, &error);
                }
            }
            if smoother.patterns().blocks() > MAX_CACHED_BLOCKS {
                *smoother = prototype.clone();
            }
            if self.identify.is_some() && log.len() < self.max_log_samples {
                let wanted = (self.max_log_samples - log.len()).min(w.samples.len());
                log.extend_from_slice(&w.samples[..wanted]);
            }
            next = reader.next_row(&vehicle)?;
        }
        stats.smoothed += 1;
        stats.split += u64::from(pieces > 1);
        self.identify_vehicle(&vehicle, rows, &log, sink, stats)?;
        sink.vehicle_done(rows);
        Ok(())
    }

    /// Identifies `vehicle` from `log` (its first rows) when asked.
    fn identify_vehicle(
        &self,
        vehicle: &Arc<str>,
        rows: u64,
        log: &[Sample],
        sink: &mut dyn EstimateSink,
        stats: &mut EngineStats,
    ) -> io::Result<()> {
        let Some(options) = &self.identify else {
            return Ok(());
        };
        let result = identify(&self.config, options, log);
        let tuning = self.tune.as_ref().map(|tune_options| {
            let mut start = self.config;
            if let Ok(fit) = &result {
                start.vehicle = fit.params;
            }
            tune(&start, tune_options, log)
        });
        self.report_identification(vehicle, rows, log.len(), result, tuning, sink, stats)
    }

    /// Counts and hands on one identification (and tuning).
    #[allow(clippy::too_many_arguments)]
    fn report_identification(
        &self,
        vehicle: &Arc<str>,
        rows: u64,
        samples: usize,
        result: Result<Identification, IdentifyError>,
        tuning: Option<Result<Tuning, TuneError>>,
        sink: &mut dyn EstimateSink,
        stats: &mut EngineStats,
    ) -> io::Result<()> {
        if result.is_ok() {
            stats.identified += 1;
        } else {
            stats.not_identified += 1;
        }
        match &tuning {
            Some(Ok(_)) => stats.tuned += 1,
            Some(Err(_)) => stats.not_tuned += 1,
            None => {}
        }
        sink.identified(
            vehicle,
            &Identified {
                rows,
                samples,
                result,
                tuning,
            },
        )
    }
}

/// Hands one row's result to the sink.
fn emit(
    sink: &mut dyn EstimateSink,
    vehicle: &Arc<str>,
    origin: Origin,
    result: Result<Estimate, SampleError>,
) -> io::Result<()> {
    match result {
        Ok(estimate) => sink.estimate(vehicle, &estimate),
        Err(error) => {
            sink.rejected(origin, error);
            Ok(())
        }
    }
}

/// Whether two rows' ids are the same vehicle (usually the same `Arc`).
fn same_vehicle(a: &Arc<str>, b: &Arc<str>) -> bool {
    Arc::ptr_eq(a, b) || **a == **b
}

/// A row stream read one vehicle at a time: the first row of the next
/// vehicle is kept back until that vehicle is asked for.
struct VehicleRows<'s, 'a> {
    rows: &'s mut RowStream<'a>,
    /// The next vehicle's first row, read ahead.
    next: Option<SortedRow>,
    /// The stream has ended.
    done: bool,
}

impl<'s, 'a> VehicleRows<'s, 'a> {
    fn new(rows: &'s mut RowStream<'a>) -> Self {
        Self {
            rows,
            next: None,
            done: false,
        }
    }

    fn read(&mut self) -> io::Result<Option<SortedRow>> {
        if self.done {
            return Ok(None);
        }
        match self.rows.next() {
            Some(row) => row.map(Some),
            None => {
                self.done = true;
                Ok(None)
            }
        }
    }

    /// The first row of the next vehicle, `None` at the end. The previous
    /// vehicle's rows must all have been read.
    fn next_vehicle(&mut self) -> io::Result<Option<SortedRow>> {
        match self.next.take() {
            Some(row) => Ok(Some(row)),
            None => self.read(),
        }
    }

    /// The next row of `vehicle`, `None` when its rows are done.
    fn next_row(&mut self, vehicle: &Arc<str>) -> io::Result<Option<SortedRow>> {
        if let Some(row) = &self.next {
            return Ok(if same_vehicle(&row.vehicle, vehicle) {
                self.next.take()
            } else {
                None
            });
        }
        match self.read()? {
            Some(row) if same_vehicle(&row.vehicle, vehicle) => Ok(Some(row)),
            Some(row) => {
                self.next = Some(row);
                Ok(None)
            }
            None => Ok(None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sideslip_estimator::smoother::smooth;
    use sideslip_estimator::FilterKind;

    /// Everything a sink is told, in order.
    #[derive(Default, Debug)]
    struct Collect {
        estimates: Vec<(String, Estimate)>,
        rejected: Vec<(Origin, String)>,
        not_smoothed: Vec<(String, Vec<Origin>)>,
        identified: Vec<(String, u64, usize, Result<Identification, IdentifyError>)>,
        done: Vec<u64>,
    }

    impl EstimateSink for Collect {
        fn estimate(&mut self, vehicle: &Arc<str>, estimate: &Estimate) -> io::Result<()> {
            self.estimates.push((vehicle.to_string(), *estimate));
            Ok(())
        }
        fn rejected(&mut self, origin: Origin, error: SampleError) {
            // Errors may carry NaN: compare their text.
            self.rejected.push((origin, format!("{error:?}")));
        }
        fn not_smoothed(&mut self, vehicle: &Arc<str>, origins: &[Origin], _error: &SmootherError) {
            self.not_smoothed.push((vehicle.to_string(), origins.to_vec()));
        }
        fn identified(&mut self, vehicle: &Arc<str>, identified: &Identified) -> io::Result<()> {
            self.identified.push((
                vehicle.to_string(),
                identified.rows,
                identified.samples,
                identified.result.clone(),
            ));
            Ok(())
        }
        fn vehicle_done(&mut self, rows: u64) {
            self.done.push(rows);
        }
    }

    /// The reference: a fresh tracker per vehicle over its rows in order,
    /// as `sideslip batch` ran before the lanes.
    fn reference(config: &TrackerConfig, rows: &[SortedRow], sink: &mut Collect) -> u64 {
        let fresh = Tracker::new(*config).unwrap();
        let mut current: Option<(Arc<str>, Tracker, u64)> = None;
        let mut vehicles = 0;
        for row in rows {
            let same = current
                .as_ref()
                .is_some_and(|(v, _, _)| same_vehicle(v, &row.vehicle));
            if !same {
                if let Some((_, _, n)) = current.take() {
                    sink.vehicle_done(n);
                }
                vehicles += 1;
            }
            let (vehicle, tracker, n) =
                current.get_or_insert_with(|| (row.vehicle.clone(), fresh.clone(), 0));
            *n += 1;
            match tracker.step(&row.sample) {
                Ok(estimate) => sink.estimate(vehicle, &estimate).unwrap(),
                Err(error) => sink.rejected(row.origin, error),
            }
        }
        if let Some((_, _, n)) = current {
            sink.vehicle_done(n);
        }
        vehicles
    }

    /// Runs `engine` over `rows`.
    fn run(engine: &Engine, rows: &[SortedRow]) -> (Collect, EngineStats) {
        let mut sink = Collect::default();
        let mut worker = engine.worker();
        let mut stream = rows.iter().cloned().map(Ok);
        let stats = engine.run(&mut worker, &mut stream, &mut sink).unwrap();
        (sink, stats)
    }

    /// A small deterministic generator.
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            self.0 >> 11
        }
        fn uniform(&mut self) -> f64 {
            self.next() as f64 / (1u64 << 53) as f64
        }
        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }
    }

    /// A bucket's sorted rows: `vehicles` vehicles of random lengths (some
    /// empty of good rows, some longer than `long`), on irregular clocks
    /// with duplicates, gaps beyond max_gap, low-speed stretches, absent,
    /// NaN and implausible channels, non-finite and implausible inputs, and
    /// outliers.
    fn hazardous_bucket(seed: u64, vehicles: usize, long: usize) -> Vec<SortedRow> {
        let mut rng = Rng(seed);
        let mut rows = Vec::new();
        let mut line = 2;
        for v in 0..vehicles {
            let vehicle: Arc<str> = Arc::from(format!("car-{v:03}"));
            let len = match rng.below(10) {
                0 => 1 + rng.below(3) as usize,
                1 => long + 1 + rng.below(50) as usize,
                _ => 20 + rng.below(400) as usize,
            };
            let mut t_us = rng.below(1_000_000) as i64 - 500_000;
            let speed = 8.0 + 25.0 * rng.uniform();
            let phase = rng.uniform() * 6.0;
            for k in 0..len {
                t_us += match rng.below(100) {
                    0 => 0,                                     // duplicate
                    1 => 600_000 + rng.below(400_000) as i64,   // gap reset
                    2..=4 => 30_000 + rng.below(60_000) as i64, // sub-steps
                    _ => 10_000,
                };
                let t = k as f64 * 0.01 + phase;
                let u = if (len / 3..len / 3 + 10).contains(&k) && v % 4 == 0 {
                    0.5 // a low-speed stretch
                } else {
                    speed
                };
                let mut sample = Sample {
                    t_us,
                    steer: 0.6 * (1.7 * t).sin(),
                    ax: 0.4 * (0.3 * t).cos(),
                    yaw_rate: Some(0.2 * (1.7 * t - 0.3).sin() + 0.003 * (rng.uniform() - 0.5)),
                    ay: Some(3.0 * (1.7 * t - 0.2).sin() + 0.1 * (rng.uniform() - 0.5)),
                    speed: Some(u + 0.05 * (rng.uniform() - 0.5)),
                };
                match rng.below(60) {
                    0 => sample.yaw_rate = None,
                    1 => sample.ay = Some(f64::NAN),
                    2 => sample.speed = None,
                    3 => sample.ay = Some(sample.ay.unwrap_or(0.0) + 40.0), // outlier
                    4 => sample.yaw_rate = Some(9.0),                       // implausible channel
                    5 => sample.steer = f64::NAN,                           // rejected
                    6 => sample.ax = 1e4,                                   // rejected
                    7 => {
                        sample.yaw_rate = None;
                        sample.ay = None;
                        sample.speed = None;
                    }
                    _ => {}
                }
                rows.push(SortedRow {
                    vehicle: vehicle.clone(),
                    origin: Origin {
                        file: (v % 3) as u32,
                        line,
                    },
                    sample,
                });
                line += 1;
            }
        }
        rows
    }

    fn assert_same(got: &Collect, expected: &Collect, label: &str) {
        assert_eq!(got.done, expected.done, "{label}: rows per vehicle");
        assert_eq!(got.rejected, expected.rejected, "{label}: rejected rows");
        assert_eq!(got.estimates.len(), expected.estimates.len(), "{label}");
        for (i, (g, e)) in got.estimates.iter().zip(&expected.estimates).enumerate() {
            assert_eq!(g, e, "{label}: estimate {i}");
        }
    }

    #[test]
    fn lanes_equal_per_vehicle_trackers_on_a_hazardous_bucket() {
        for (kind, seed) in [
            (FilterKind::ImccAickf, 1),
            (FilterKind::Ckf, 2),
            (FilterKind::Aickf, 3),
            (FilterKind::ImccCkf, 4),
        ] {
            let config = TrackerConfig::linear(kind);
            // 150 vehicles: several full groups of 64 and a partial one; a
            // group buffer that fills mid-vehicle; vehicles over the lanes
            // limit of 300 rows through a tracker.
            let rows = hazardous_bucket(seed, 150, 300);
            let mut expected = Collect::default();
            let vehicles = reference(&config, &rows, &mut expected);
            assert!(!expected.rejected.is_empty());
            let engine = Engine::new(config, None, None, 0)
                .unwrap()
                .with_limits(2_000, 300, MAX_LOG_SAMPLES);
            assert_eq!(engine.method(), Method::Lanes, "{kind}");
            let (got, stats) = run(&engine, &rows);
            assert_same(&got, &expected, kind.name());
            assert_eq!(stats.vehicles, vehicles);
            assert!(stats.by_tracker > 3 && stats.in_lanes > 64, "{stats:?}");
            assert_eq!(stats.in_lanes + stats.by_tracker, vehicles);
            // The production limits: every vehicle in lanes.
            let engine = Engine::new(config, None, None, 0).unwrap();
            let (got, stats) = run(&engine, &rows);
            assert_same(&got, &expected, kind.name());
            assert_eq!((stats.in_lanes, stats.by_tracker), (vehicles, 0));
        }
    }

    #[test]
    fn kinds_the_lanes_do_not_cover_run_by_trackers() {
        for kind in [FilterKind::Srckf, FilterKind::Ekf, FilterKind::Ukf] {
            let config = TrackerConfig::linear(kind);
            let rows = hazardous_bucket(9, 12, 100);
            let mut expected = Collect::default();
            let vehicles = reference(&config, &rows, &mut expected);
            let engine = Engine::new(config, None, None, 0).unwrap();
            assert_eq!(engine.method(), Method::Tracker, "{kind}");
            let (got, stats) = run(&engine, &rows);
            assert_same(&got, &expected, kind.name());
            assert_eq!(stats.by_tracker, vehicles);
        }
    }

    #[test]
    fn each_vehicle_gets_its_own_fresh_tracker() {
        let sample = |t_us, yaw_rate| Sample {
            t_us,
            steer: 0.3,
            ax: 0.0,
            yaw_rate: Some(yaw_rate),
            ay: Some(1.0),
            speed: Some(20.0),
        };
        let a: Arc<str> = Arc::from("a");
        let b: Arc<str> = Arc::from("b");
        let rows: Vec<SortedRow> = [
            (&a, 1, sample(0, 0.1)),
            (&a, 2, sample(10_000, 0.1)),
            (&a, 3, sample(10_000, 0.1)),
            (&b, 4, sample(0, 0.2)),
            (&b, 5, sample(10_000, 0.2)),
        ]
        .iter()
        .map(|(v, line, s)| SortedRow {
            vehicle: (*v).clone(),
            origin: Origin { file: 0, line: *line },
            sample: *s,
        })
        .collect();
        let config = TrackerConfig::linear(FilterKind::default());
        let (sink, stats) = run(&Engine::new(config, None, None, 0).unwrap(), &rows);
        assert_eq!(stats.vehicles, 2);
        assert_eq!(sink.done, [3, 2]);
        assert_eq!(sink.rejected.len(), 1);
        assert_eq!(sink.rejected[0].0.line, 3);
        assert!(sink.rejected[0].1.starts_with("Duplicate"));
        let mut reference = Tracker::new(config).unwrap();
        let first_b = reference.step(&sample(0, 0.2)).unwrap();
        assert_eq!(sink.estimates[2], ("b".to_owned(), first_b));
    }

    /// The rows of each vehicle of `rows`, in order.
    fn by_vehicle(rows: &[SortedRow]) -> Vec<(String, Vec<SortedRow>)> {
        let mut out: Vec<(String, Vec<SortedRow>)> = Vec::new();
        for row in rows {
            match out.last_mut() {
                Some((v, list)) if **v == *row.vehicle => list.push(row.clone()),
                _ => out.push((row.vehicle.to_string(), vec![row.clone()])),
            }
        }
        out
    }

    #[test]
    fn smoothing_replaces_each_vehicle_s_estimates_by_the_smoother_s() {
        sideslip_estimator::smoother::use_sequential_linear_algebra();
        let config = TrackerConfig::linear(FilterKind::default());
        let rows = hazardous_bucket(21, 8, 200);
        for method in [SmootherMethod::Rts, SmootherMethod::gauss_newton()] {
            let engine = Engine::new(config, Some(method), None, 0)
                .unwrap()
                .with_limits(0, 1, 150);
            assert_eq!(engine.method(), Method::Smooth(method));
            let (got, stats) = run(&engine, &rows);
            let mut expected = Collect::default();
            for (vehicle, list) in by_vehicle(&rows) {
                // Pieces of at most 150 rows, each smoothed from a fresh start.
                for piece in list.chunks(150) {
                    let samples: Vec<Sample> = piece.iter().map(|r| r.sample).collect();
                    let results = smooth(&config, method, &samples).unwrap();
                    for (result, row) in results.into_iter().zip(piece) {
                        match result {
                            Ok(e) => expected.estimates.push((vehicle.clone(), e)),
                            Err(e) => expected.rejected.push((row.origin, format!("{e:?}"))),
                        }
                    }
                }
                expected.done.push(list.len() as u64);
            }
            assert_same(&got, &expected, method.name());
            assert!(got.not_smoothed.is_empty());
            assert_eq!(stats.smoothed, 8);
            assert!(stats.split >= 1, "{stats:?}");
            // Smoothed estimates have no NIS; low-speed ones keep the tracker's.
            let low_speed = sideslip_estimator::flags::LOW_SPEED;
            assert!(got
                .estimates
                .iter()
                .all(|(_, e)| e.nis.is_none() || e.flags & low_speed != 0));
        }
    }

    #[test]
    fn identification_gets_each_vehicle_s_log_whichever_way_it_is_estimated() {
        sideslip_estimator::smoother::use_sequential_linear_algebra();
        let config = TrackerConfig::linear(FilterKind::default());
        let rows = hazardous_bucket(33, 10, 250);
        let options = IdentifyConfig {
            min_excited_samples: 10,
            ..IdentifyConfig::default()
        };
        let expected: Vec<(String, u64, usize, Result<Identification, IdentifyError>)> = by_vehicle(&rows)
            .into_iter()
            .map(|(vehicle, list)| {
                let samples: Vec<Sample> = list.iter().take(220).map(|r| r.sample).collect();
                let result = identify(&config, &options, &samples);
                (vehicle, list.len() as u64, samples.len(), result)
            })
            .collect();
        assert!(expected.iter().any(|e| e.3.is_ok()));
        assert!(expected.iter().any(|e| e.3.is_err()));
        let square_root = TrackerConfig::with_kind(FilterKind::Srckf);
        for (engine, label) in [
            (Engine::new(config, None, Some(options), 0).unwrap(), "lanes"),
            (
                Engine::new(config, Some(SmootherMethod::Rts), Some(options), 0).unwrap(),
                "smoothed",
            ),
        ] {
            let engine = engine.with_limits(1_000, 200, 220);
            let (got, stats) = run(&engine, &rows);
            assert_eq!(got.identified, expected, "{label}");
            assert_eq!(stats.identified + stats.not_identified, 10);
        }
        // The tracker way, from the run's configuration.
        let engine = Engine::new(square_root, None, Some(options), 0)
            .unwrap()
            .with_limits(0, 1, 220);
        assert_eq!(engine.method(), Method::Tracker);
        let (got, _) = run(&engine, &rows);
        let (vehicle, list) = &by_vehicle(&rows)[0];
        let samples: Vec<Sample> = list.iter().take(220).map(|r| r.sample).collect();
        let first = (
            vehicle.clone(),
            list.len() as u64,
            samples.len(),
            identify(&square_root, &options, &samples),
        );
        assert_eq!(got.identified.len(), 10);
        assert_eq!(got.identified[0], first);
    }
}
