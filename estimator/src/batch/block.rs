//! A block of up to `WIDTH` lanes: their filter state in structure-of-arrays
//! form, the per-lane checks of SPEC §3 that send a sample to the fast path
//! or to the scalar [`Tracker`] (and so to its §4.6 recovery), and the gather
//! and scatter between the two.
//!
//! A lane in the block's kernel ([`Mode::Lanes`]) lives in the arrays
//! alone: the block keeps its configuration and its latest estimate beside
//! them, and no tracker. For a rare step its state is gathered into the
//! block's scratch tracker (of the lane's configuration; it holds no lane's
//! state between steps), stepped and scattered back; for an export (a
//! checkpoint) into a new tracker built from its configuration. A lane the
//! kernel does not cover ([`Mode::Scalar`]) is its own [`Tracker`].
//!
//! A block's arrays hold one state count, the `N` of [`StateBlock`]: three
//! states, or four with the stiffness scale (SPEC §1.6). [`Block`] is either;
//! the state count is part of the kernel plan, so a lane with the other
//! state count than its block's plan is a scalar lane, as a lane of another
//! filter kind is. A block takes the plan of its first lane the kernel
//! covers, and changes state count when a re-seat leaves it no lane in the
//! kernel.

use std::any::Any;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::adaptation::{AdaptationPlan, HistoryLanes, WindowLanes};
use super::cubature::CorrentropyPlan;
use super::dispatch;
use super::lane::{sym_index, Symmetric};
use super::pack::{Mask, Pack, WIDTH};
use super::step::{FilterLanes, Outcome, ParamLanes, Plan, StepLanes};
use super::vehicle::VehicleLanes;
use crate::augmented::{Augmentation, AUGMENTED_STATES};
use crate::config::{ConfigError, FilterKind, KernelShape, KernelWidth, Memory};
use crate::cubature::CubatureFilter;
use crate::tracker::{
    flags, AnyFilter, Estimate, LastSample, Sample, SampleError, Tracker, TrackerConfig, TrackerFilter,
};
use crate::vehicle::{substep_count, Controls, Integrator, CHANNELS, STATES};

/// How a lane is stepped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// In the block's structure-of-arrays kernel; rare steps go through
    /// the scalar tracker, gathered and scattered.
    Lanes,
    /// Always by its own scalar [`Tracker`] (a kind or option the kernel
    /// does not cover, or a plan other than its block's).
    Scalar,
}

/// How many lane steps (accepted or rejected samples) took each path.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepCounts {
    /// Steps done by the lanes kernel.
    pub lanes: u64,
    /// Steps done by a scalar tracker: rare branches of lanes-mode lanes,
    /// and every step of scalar-mode lanes.
    pub scalar: u64,
}

impl std::ops::AddAssign for StepCounts {
    fn add_assign(&mut self, other: Self) {
        self.lanes += other.lanes;
        self.scalar += other.scalar;
    }
}

/// The kernel plan of a configuration, or `None` when the lanes kernel
/// does not cover it: the square-root forms, the EKF and the UKF, RK4 and
/// Sage–Husa memory, and the a_y bias state (SPEC §1.7: its fourth state
/// is not the kernel's ζ). The state count (three, or four with the
/// stiffness scale of SPEC §1.6) is part of the plan. Either tyre law and the roll
/// term (SPEC §1.4–1.5) are per-lane numbers, not part of the plan: linear
/// and Fiala vehicles, with and without roll, share a block's kernel.
pub(crate) fn plan_of(config: &TrackerConfig) -> Option<Plan> {
    if config.integrator != Integrator::Euler {
        return None;
    }
    let f = &config.filter;
    let adaptation = AdaptationPlan {
        window: f.adaptation.window as usize,
        adapt_r: f.adaptation.adapt_r,
        diagonal_r: f.adaptation.diagonal_r,
        adapt_q: f.adaptation.adapt_q,
        weighted: f.adaptation.weighted,
    };
    let correntropy = |max_iterations: u32, adapting: bool| CorrentropyPlan {
        max_iterations: max_iterations.max(1),
        per_channel: f.correntropy.kernel == KernelShape::PerChannel,
        history_window: match f.correntropy.kernel_width {
            KernelWidth::Fixed { .. } => None,
            KernelWidth::Adaptive { .. } => Some(if adapting { adaptation.window.max(1) } else { 30 }),
        },
    };
    let iterations = f.correntropy.max_iterations;
    let (correntropy, adaptation) = match f.kind {
        FilterKind::Ckf => (None, None),
        FilterKind::MccCkf => (Some(correntropy(1, false)), None),
        FilterKind::ImccCkf => (Some(correntropy(iterations, false)), None),
        FilterKind::Aickf => (None, Some(adaptation)),
        FilterKind::ImccAickf => (Some(correntropy(iterations, true)), Some(adaptation)),
        FilterKind::Srckf | FilterKind::ImccAickfSqrt | FilterKind::Ekf | FilterKind::Ukf => return None,
    };
    if adaptation.is_some() && f.adaptation.memory != Memory::Window {
        return None;
    }
    let states = match config.vehicle.augment {
        Augmentation::None => STATES,
        Augmentation::StiffnessScale => AUGMENTED_STATES,
        Augmentation::AyBias => return None,
    };
    Some(Plan {
        states,
        correntropy,
        adaptation,
    })
}

/// The numbers of a lane's configuration that the per-sample checks read,
/// kept in the block so that the fast path never touches the trackers.
#[derive(Clone, Copy, Debug)]
struct Checks {
    /// Hand-wheel per road-wheel angle.
    steering_ratio: f64,
    /// Largest plausible |δ| and |a_x|.
    input_limits: [f64; 2],
    /// Largest plausible |r|, |a_y|, |u|.
    measurement_limits: [f64; 3],
    /// Longest interval before a gap reset, s.
    max_gap: f64,
    /// Low-speed threshold, m/s.
    low_speed: f64,
    /// The model's longest sub-step, s.
    max_substep: f64,
    /// The kernel width σ.
    kernel_width: KernelWidth,
    /// The longest set-aside before a re-admission, s (SPEC §4.7).
    readmit_after: f64,
}

impl Checks {
    fn of(tracker: &Tracker) -> Self {
        let config = tracker.config();
        Self {
            steering_ratio: config.vehicle.steering_ratio,
            input_limits: config.input_limits,
            measurement_limits: config.measurement_limits,
            max_gap: config.max_gap,
            low_speed: config.low_speed,
            max_substep: tracker.model.max_substep(),
            kernel_width: config.filter.correntropy.kernel_width,
            readmit_after: config.filter.correntropy.readmit_after,
        }
    }
}

/// Where a lane's filter lives.
#[derive(Clone, Debug)]
// The lanes variant is the common one, and holds the configuration inline
// (a boxed one would cost a pointer and an allocation per lane).
#[allow(clippy::large_enum_variant)]
enum Seat {
    /// In the block's arrays ([`Mode::Lanes`]): only its configuration is
    /// kept here.
    Lanes(TrackerConfig),
    /// In its own tracker ([`Mode::Scalar`]).
    Scalar(Box<Tracker>),
}

/// One lane: where its filter lives, and its kernel plan.
#[derive(Clone, Debug)]
pub(crate) struct Slot {
    /// The lane's filter: in the arrays, or its own tracker.
    seat: Seat,
    /// The kernel plan of its configuration, if the kernel covers it.
    plan: Option<Plan>,
}

impl Slot {
    /// A scalar slot holding `tracker`.
    fn scalar(tracker: Tracker) -> Self {
        Self {
            plan: plan_of(tracker.config()),
            seat: Seat::Scalar(Box::new(tracker)),
        }
    }

    /// The lane's configuration.
    fn config(&self) -> &TrackerConfig {
        match &self.seat {
            Seat::Lanes(config) => config,
            Seat::Scalar(tracker) => tracker.config(),
        }
    }

    /// The lane's tracker, if it is a scalar lane.
    fn tracker(&self) -> Option<&Tracker> {
        match &self.seat {
            Seat::Lanes(_) => None,
            Seat::Scalar(tracker) => Some(tracker),
        }
    }
}

/// Up to `WIDTH` lanes whose kernel runs on `N` states, and their state.
#[derive(Clone, Debug)]
pub(crate) struct StateBlock<const N: usize> {
    /// The kernel of this block's lanes-mode lanes (on `N` states).
    plan: Option<Plan>,
    /// The lanes, at most `WIDTH`.
    slots: Vec<Slot>,
    /// Each lane's numeric options.
    params: ParamLanes<N>,
    /// Each lane's state, covariance and noise.
    filter: FilterLanes<N>,
    /// Each lane's adaptation window, for plans that adapt.
    window: Option<WindowLanes>,
    /// Each lane's kernel distances, for an adaptive kernel width.
    history: Option<HistoryLanes>,
    /// The last accepted sample's time, per lane.
    last_t_us: [i64; WIDTH],
    /// The last accepted sample's δ, per lane.
    last_steer: Pack,
    /// The last accepted sample's a_x, per lane.
    last_ax: Pack,
    /// Whether the lane has accepted a sample.
    initialised: [bool; WIDTH],
    /// Whether the lane is in low-speed mode (its adaptation paused).
    low_speed: [bool; WIDTH],
    /// The latest estimate of each lanes-mode lane (a scalar lane's
    /// tracker keeps its own).
    last_estimates: [Option<Estimate>; WIDTH],
    /// The tracker of the block's last rare step, kept for the next one so
    /// that a rare step allocates nothing: it holds no lane's state between
    /// steps (each rare step gathers into it), and is rebuilt when the next
    /// lane's configuration differs.
    scratch: Option<Box<Tracker>>,
    /// Each lane's mode (a copy of its slot's).
    modes: [Mode; WIDTH],
    /// Each lane's per-sample checks.
    checks: [Checks; WIDTH],
    /// Steps by path.
    counts: StepCounts,
}

/// A lane whose sample takes the scalar path this step.
type Fallbacks = [bool; WIDTH];

/// Up to `WIDTH` lanes on the state count of their kernel plan.
#[derive(Clone, Debug)]
// Inline on purpose: blocks are stepped in order from one `Vec`, and the
// four-state block is larger by its wider covariance and noise arrays only
// (a few hundred bytes per block of `WIDTH` vehicles).
#[allow(clippy::large_enum_variant)]
pub(crate) enum Block {
    /// A kernel on `[r, β, u]`.
    Plain(StateBlock<STATES>),
    /// A kernel on `[r, β, u, ζ]` (SPEC §1.6).
    Augmented(StateBlock<AUGMENTED_STATES>),
}

/// `$body` with `$b` bound to the block of either state count.
macro_rules! each_block {
    ($block:expr, $b:ident => $body:expr) => {
        match $block {
            Block::Plain($b) => $body,
            Block::Augmented($b) => $body,
        }
    };
}

impl Block {
    /// A block of `configs.len() ≤ WIDTH` fresh lanes; `first_lane` numbers
    /// the errors.
    pub(crate) fn new(configs: &[TrackerConfig], first_lane: usize) -> Result<Self, ConfigError> {
        debug_assert!(!configs.is_empty() && configs.len() <= WIDTH);
        let mut slots = Vec::with_capacity(WIDTH);
        for (i, config) in configs.iter().enumerate() {
            slots.push(Slot::scalar(lane_tracker(*config, first_lane + i)?));
        }
        let plan = slots.iter().find_map(|s| s.plan);
        Ok(Self::from_slots(slots, plan))
    }

    /// A block of one lane holding `tracker`, as it is.
    pub(crate) fn with_tracker(tracker: Tracker) -> Self {
        let mut slots = Vec::with_capacity(WIDTH);
        slots.push(Slot::scalar(tracker));
        let plan = slots[0].plan;
        Self::from_slots(slots, plan)
    }

    /// A block of scalar-mode `slots` with the kernel `plan`, on its state
    /// count.
    fn from_slots(slots: Vec<Slot>, plan: Option<Plan>) -> Self {
        if plan.is_some_and(|p| p.states == AUGMENTED_STATES) {
            Block::Augmented(StateBlock::from_slots(slots, plan))
        } else {
            Block::Plain(StateBlock::from_slots(slots, plan))
        }
    }

    /// How many steps took each path so far.
    pub(crate) fn counts(&self) -> StepCounts {
        each_block!(self, b => b.counts)
    }

    /// Lane `lane`'s mode.
    pub(crate) fn mode(&self, lane: usize) -> Mode {
        each_block!(self, b => b.modes[lane])
    }

    /// Replaces lane `lane` with a fresh tracker for `config`.
    pub(crate) fn reseat(
        &mut self,
        lane: usize,
        config: TrackerConfig,
        index: usize,
    ) -> Result<(), ConfigError> {
        self.install(lane, lane_tracker(config, index)?);
        Ok(())
    }

    /// Replaces lane `lane` with `tracker`, as it is (its state, its
    /// configuration).
    pub(crate) fn install(&mut self, lane: usize, tracker: Tracker) {
        each_block!(self, b => {
            b.slots[lane] = Slot::scalar(tracker);
            b.modes[lane] = Mode::Scalar;
        });
        self.settle(lane);
    }

    /// Adds a lane holding `tracker` (the block has fewer than `WIDTH`).
    pub(crate) fn push(&mut self, tracker: Tracker) {
        let lane = each_block!(self, b => {
            debug_assert!(b.slots.len() < WIDTH);
            b.slots.push(Slot::scalar(tracker));
            b.slots.len() - 1
        });
        self.settle(lane);
    }

    /// Puts the scalar lane `lane` (just installed) into the block's
    /// kernel if its plan is the block's, or makes its plan the block's if
    /// no other lane is in the kernel.
    fn settle(&mut self, lane: usize) {
        let (plan, block_plan, others_in_lanes) = each_block!(self, b => {
            let others = (0..b.slots.len()).any(|i| i != lane && b.modes[i] == Mode::Lanes);
            (b.slots[lane].plan, b.plan, others)
        });
        if plan.is_some() && plan == block_plan {
            each_block!(self, b => b.enter_lanes(lane));
        } else if !others_in_lanes {
            let first = each_block!(self, b => b.slots.iter().find_map(|s| s.plan));
            self.replan(plan.or(first));
        }
    }

    /// The number of lanes.
    pub(crate) fn len(&self) -> usize {
        each_block!(self, b => b.slots.len())
    }

    /// Lane `lane`'s configuration.
    pub(crate) fn config(&self, lane: usize) -> &TrackerConfig {
        each_block!(self, b => b.slots[lane].config())
    }

    /// Lane `lane`'s latest estimate, as [`Tracker::last_estimate`] has it.
    pub(crate) fn last_estimate(&self, lane: usize) -> Option<&Estimate> {
        each_block!(self, b => match b.slots[lane].tracker() {
            Some(tracker) => tracker.last_estimate(),
            None => b.last_estimates[lane].as_ref(),
        })
    }

    /// Lane `lane` as a tracker of its own, bit for bit the tracker that
    /// has seen the lane's samples.
    pub(crate) fn export(&self, lane: usize) -> Tracker {
        each_block!(self, b => match b.slots[lane].tracker() {
            Some(tracker) => tracker.clone(),
            None => b.gather(lane),
        })
    }

    /// Sets the block's kernel plan, on its state count, and moves every
    /// lane with that plan into lanes mode (all lanes are scalar when this
    /// is called).
    fn replan(&mut self, plan: Option<Plan>) {
        let states = each_block!(self, b => b.filter.state.len());
        if plan.is_none_or(|p| p.states == states) {
            each_block!(self, b => b.replan(plan));
        } else {
            let slots = each_block!(self, b => std::mem::take(&mut b.slots));
            *self = Self::from_slots(slots, plan);
        }
    }

    /// One sample (or none) per lane; `out[l]` gets lane `l`'s result.
    pub(crate) fn step(
        &mut self,
        samples: &[Option<Sample>],
        out: &mut [Option<Result<Estimate, SampleError>>],
    ) {
        each_block!(self, b => b.step(samples, out))
    }
}

impl<const N: usize> StateBlock<N> {
    /// A block of scalar-mode `slots` (at least one) with the kernel
    /// `plan` on `N` states.
    fn from_slots(slots: Vec<Slot>, plan: Option<Plan>) -> Self {
        let template = slots
            .iter()
            .find_map(Slot::tracker)
            .expect("a block is built from scalar lanes only");
        let mut block = Self {
            plan: None,
            params: broadcast_params(template),
            filter: broadcast_filter(template),
            window: None,
            history: None,
            last_t_us: [0; WIDTH],
            last_steer: Pack::zero(),
            last_ax: Pack::zero(),
            initialised: [false; WIDTH],
            low_speed: [false; WIDTH],
            last_estimates: [None; WIDTH],
            scratch: None,
            counts: StepCounts::default(),
            modes: [Mode::Scalar; WIDTH],
            checks: [Checks::of(template); WIDTH],
            slots,
        };
        block.replan(plan);
        block
    }

    /// Sets the block's kernel plan (on `N` states, or none) and moves
    /// every lane with that plan into lanes mode (all lanes are scalar when
    /// this is called).
    fn replan(&mut self, plan: Option<Plan>) {
        debug_assert!(plan.is_none_or(|p| p.states == N));
        self.plan = plan;
        self.window = plan.and_then(|p| p.adaptation).map(|a| WindowLanes::new(&a));
        self.history = plan
            .and_then(|p| p.correntropy)
            .and_then(|c| c.history_window)
            .map(HistoryLanes::new);
        for lane in 0..self.slots.len() {
            if plan.is_some() && self.slots[lane].plan == plan {
                self.enter_lanes(lane);
            }
        }
    }

    /// Moves a scalar lane with the block's plan from its tracker into the
    /// arrays; the tracker is dropped.
    fn enter_lanes(&mut self, lane: usize) {
        let config = *self.slots[lane].config();
        let Seat::Scalar(tracker) = std::mem::replace(&mut self.slots[lane].seat, Seat::Lanes(config)) else {
            return;
        };
        self.modes[lane] = Mode::Lanes;
        self.set_params(lane, &tracker);
        self.scatter(lane, &tracker);
        self.last_estimates[lane] = tracker.last_estimate().copied();
    }

    /// Sets lane `lane`'s numbers and checks to `tracker`'s configuration.
    fn set_params(&mut self, lane: usize, tracker: &Tracker) {
        self.checks[lane] = Checks::of(tracker);
        let c = tracker.config();
        let p = &mut self.params;
        p.vehicle.set(lane, &tracker.model, c.min_speed);
        let set = |pack: &mut Pack, value: f64| pack.0[lane] = value;
        let k = &c.filter.correntropy;
        set(&mut p.tolerance, k.tolerance);
        set(&mut p.lambda_min, k.lambda_min);
        set(&mut p.lambda_max, k.lambda_max);
        set(&mut p.log_lambda_max, k.lambda_max.ln());
        set(&mut p.agreement_gate, k.agreement_gate);
        for i in 0..3 {
            set(&mut p.configured_noise[i], c.filter.measurement_noise[i]);
        }
        let a = &c.filter.adaptation;
        for i in 0..3 {
            set(&mut p.r_floor[i], a.r_floor[i]);
            set(&mut p.r_ceiling[i], a.r_ceiling[i]);
        }
        let (q_floor, q_ceiling) = q_bounds::<N>(c);
        for i in 0..N {
            set(&mut p.q_floor[i], q_floor[i]);
            set(&mut p.q_ceiling[i], q_ceiling[i]);
        }
    }

    /// Lane `lane` (in lanes mode) as a tracker: one built from its
    /// configuration, with the lane's dynamic state copied from the arrays.
    fn gather(&self, lane: usize) -> Tracker {
        let mut tracker = fresh_tracker(self.slots[lane].config());
        self.gather_into(lane, &mut tracker);
        tracker
    }

    /// Lane `lane` gathered into the block's scratch tracker (built when
    /// there is none, or when its configuration is not the lane's).
    fn gather_scratch(&mut self, lane: usize) -> Box<Tracker> {
        let config = self.slots[lane].config();
        let mut tracker = match self.scratch.take() {
            Some(tracker) if tracker.config() == config => tracker,
            _ => Box::new(fresh_tracker(config)),
        };
        self.gather_into(lane, &mut tracker);
        tracker
    }

    /// Copies lane `lane`'s dynamic state from the arrays into `tracker`,
    /// a tracker of the lane's configuration: every part a step can change.
    fn gather_into(&self, lane: usize, tracker: &mut Tracker) {
        tracker.set_last_estimate(self.last_estimates[lane]);
        tracker.last = self.initialised[lane].then(|| LastSample {
            t_us: self.last_t_us[lane],
            controls: Controls {
                steer: self.last_steer.0[lane],
                ax: self.last_ax.0[lane],
            },
        });
        tracker.low_speed = self.low_speed[lane];
        let filter = cubature_mut::<N>(tracker);
        let lanes = &self.filter;
        filter.state = SVector::from_fn(|i, _| lanes.state[i].0[lane]);
        filter.spread = SMatrix::from_fn(|i, j| lanes.covariance[i][j].0[lane]);
        filter.process_noise_rate = SMatrix::from_fn(|i, j| lanes.process_noise_rate[i][j].0[lane]);
        filter.measurement_noise = matrix(&lanes.measurement_noise, lane);
        filter.set_aside = Vector3::from_fn(|i, _| lanes.set_aside[i].0[lane]);
        if let (Some(adaptation), Some(window)) = (filter.adaptation.as_mut(), self.window.as_ref()) {
            // The tracker keeps only the parts its adaptation reads.
            for (v, kept) in adaptation.innovations.iter_mut().zip(&window.innovations) {
                *v = Vector3::from_fn(|i, _| kept[i].0[lane]);
            }
            for (e, kept) in adaptation.residuals.iter_mut().zip(&window.residuals) {
                *e = Vector3::from_fn(|i, _| kept[i].0[lane]);
            }
            for (w, kept) in adaptation.weights.iter_mut().zip(&window.weights) {
                *w = kept.0[lane];
            }
            adaptation.next = window.next[lane];
            adaptation.seen = window.seen[lane];
            adaptation.set_paused(self.low_speed[lane]);
        }
        if let (Some(kernel), Some(history)) = (filter.kernel_history.as_mut(), self.history.as_ref()) {
            for (s, d) in kernel.distances.iter_mut().enumerate() {
                *d = history.distances[s].0[lane];
            }
            kernel.next = history.next[lane];
            kernel.filled = history.filled[lane];
        }
    }

    /// Copies `tracker`'s dynamic state into lane `lane`'s arrays.
    fn scatter(&mut self, lane: usize, tracker: &Tracker) {
        match tracker.last {
            Some(last) => {
                self.initialised[lane] = true;
                self.last_t_us[lane] = last.t_us;
                self.last_steer.0[lane] = last.controls.steer;
                self.last_ax.0[lane] = last.controls.ax;
            }
            None => self.initialised[lane] = false,
        }
        self.low_speed[lane] = tracker.low_speed;
        let filter = cubature::<N>(tracker);
        let lanes = &mut self.filter;
        for i in 0..N {
            lanes.state[i].0[lane] = filter.state[i];
            for j in 0..N {
                lanes.covariance[i][j].0[lane] = filter.spread[(i, j)];
                lanes.process_noise_rate[i][j].0[lane] = filter.process_noise_rate[(i, j)];
            }
        }
        store(&mut lanes.measurement_noise, &filter.measurement_noise, lane);
        for i in 0..3 {
            lanes.set_aside[i].0[lane] = filter.set_aside[i];
        }
        if let (Some(adaptation), Some(window)) = (filter.adaptation.as_ref(), self.window.as_mut()) {
            // Both keep the same parts (the tracker's own rule).
            for (s, kept) in window.innovations.iter_mut().enumerate() {
                let v = adaptation
                    .innovations
                    .get(s)
                    .copied()
                    .unwrap_or_else(Vector3::zeros);
                for i in 0..3 {
                    kept[i].0[lane] = v[i];
                }
            }
            for (s, kept) in window.residuals.iter_mut().enumerate() {
                let e = adaptation
                    .residuals
                    .get(s)
                    .copied()
                    .unwrap_or_else(Vector3::zeros);
                for i in 0..3 {
                    kept[i].0[lane] = e[i];
                }
            }
            for (s, kept) in window.weights.iter_mut().enumerate() {
                kept.0[lane] = adaptation.weights.get(s).copied().unwrap_or(1.0);
            }
            window.next[lane] = adaptation.next;
            window.seen[lane] = adaptation.seen;
        }
        if let (Some(kernel), Some(history)) = (filter.kernel_history.as_ref(), self.history.as_mut()) {
            for (s, d) in kernel.distances.iter().enumerate() {
                history.distances[s].0[lane] = *d;
            }
            history.next[lane] = kernel.next;
            history.filled[lane] = kernel.filled;
            history.rebuild(lane);
        }
    }

    /// One sample (or none) per lane; `out[l]` gets lane `l`'s result.
    pub(crate) fn step(
        &mut self,
        samples: &[Option<Sample>],
        out: &mut [Option<Result<Estimate, SampleError>>],
    ) {
        let mut fallbacks: Fallbacks = [false; WIDTH];
        let mut input = StepLanes {
            fast: Mask::splat(false),
            dt: Pack::splat(0.01),
            substep: Pack::splat(0.01),
            substeps: [1; WIDTH],
            most_substeps: 1,
            previous_steer: Pack::zero(),
            previous_ax: Pack::zero(),
            steer: Pack::zero(),
            // Harmless measurements for the lanes without a sample.
            measured: [self.filter.state[0], self.filter.state[1], self.filter.state[2]],
            two_sigma_squared: Pack::splat(2.0),
        };
        let mut any_fast = false;
        for (lane, (sample, result)) in samples.iter().zip(out.iter_mut()).enumerate() {
            // A lane with a sample gets its result below, in any case.
            let Some(sample) = sample else {
                *result = None;
                continue;
            };
            if let Seat::Scalar(tracker) = &mut self.slots[lane].seat {
                self.counts.scalar += 1;
                *result = Some(tracker.step(sample));
                continue;
            }
            if self.prepare(lane, sample, &mut input) {
                any_fast = true;
            } else {
                fallbacks[lane] = true;
            }
        }
        // (Not `input.fast.any()`: a mask just stored lane by lane and read
        // back whole stalls the load.)
        if any_fast {
            if let Some(plan) = self.plan {
                let outcome = dispatch::step(
                    &plan,
                    &self.params,
                    &mut self.filter,
                    self.window.as_mut(),
                    self.history.as_mut(),
                    &input,
                );
                self.commit(&outcome, &input, samples, out, &mut fallbacks);
            }
        }
        for lane in 0..self.slots.len() {
            if !fallbacks[lane] {
                continue;
            }
            let Some(sample) = &samples[lane] else { continue };
            self.counts.scalar += 1;
            let mut tracker = self.gather_scratch(lane);
            let result = tracker.step(sample);
            if let Ok(estimate) = &result {
                self.scatter(lane, &tracker);
                self.last_estimates[lane] = Some(*estimate);
            }
            self.scratch = Some(tracker);
            out[lane] = Some(result);
        }
    }

    /// The checks of `Tracker::step`, in its order: whether `sample` takes
    /// the fast path (a complete, plausible update with valid inputs, no
    /// initialisation, gap or low speed), and its inputs if so.
    fn prepare(&self, lane: usize, sample: &Sample, input: &mut StepLanes) -> bool {
        let config = &self.checks[lane];
        if !self.initialised[lane]
            || self.low_speed[lane]
            || !sample.steer.is_finite()
            || !sample.ax.is_finite()
        {
            return false;
        }
        // The tracker's dt is the i128 difference converted to f64; an i64
        // difference converts to the same value (both are correctly
        // rounded) without the software conversion of a 128-bit integer.
        // A difference beyond i64, as a rejection, takes the scalar path.
        let dt = match sample.t_us.checked_sub(self.last_t_us[lane]) {
            Some(dt_us) if dt_us > 0 => dt_us as f64 / 1e6,
            _ => return false,
        };
        if dt > config.max_gap {
            return false;
        }
        let steer = sample.steer / config.steering_ratio;
        if steer.abs() > config.input_limits[0] || sample.ax.abs() > config.input_limits[1] {
            return false;
        }
        let mut measured = [0.0; 3];
        for ((value, channel), limit) in measured
            .iter_mut()
            .zip([sample.yaw_rate, sample.ay, sample.speed])
            .zip(config.measurement_limits)
        {
            match channel {
                Some(v) if v.is_finite() && v.abs() <= limit => *value = v,
                _ => return false,
            }
        }
        if measured[2] < config.low_speed {
            return false;
        }
        // A re-admission (SPEC §4.7) is a rare branch of the scalar update.
        if self.plan.is_some_and(|p| p.correntropy.is_some())
            && self
                .filter
                .set_aside
                .iter()
                .any(|t| t.0[lane] >= config.readmit_after)
        {
            return false;
        }
        let substeps = substep_count(dt, config.max_substep);
        input.fast.set(lane, true);
        input.dt.0[lane] = dt;
        // dt/1 is dt exactly.
        input.substep.0[lane] = if substeps == 1 { dt } else { dt / substeps as f64 };
        input.substeps[lane] = substeps as u32;
        input.most_substeps = input.most_substeps.max(substeps as u32);
        input.previous_steer.0[lane] = self.last_steer.0[lane];
        input.previous_ax.0[lane] = self.last_ax.0[lane];
        input.steer.0[lane] = steer;
        for (i, value) in measured.iter().enumerate() {
            input.measured[i].0[lane] = *value;
        }
        if self.plan.is_some_and(|p| p.correntropy.is_some()) {
            input.two_sigma_squared.0[lane] = match config.kernel_width {
                KernelWidth::Fixed { sigma } => 2.0 * sigma * sigma,
                KernelWidth::Adaptive { scale, min_sigma } => {
                    let median = self.history.as_ref().and_then(|h| h.median(lane));
                    let sigma = median.map_or(min_sigma, |m| (scale * m.sqrt()).max(min_sigma));
                    2.0 * sigma * sigma
                }
            };
        }
        true
    }

    /// Records the committed lanes' estimates and their last sample; the
    /// fast lanes the kernel did not commit become fallbacks.
    fn commit(
        &mut self,
        outcome: &Outcome,
        input: &StepLanes,
        samples: &[Option<Sample>],
        out: &mut [Option<Result<Estimate, SampleError>>],
        fallbacks: &mut Fallbacks,
    ) {
        for lane in 0..self.slots.len() {
            if !input.fast.get(lane) {
                continue;
            }
            let Some(sample) = &samples[lane] else { continue };
            if !outcome.committed.get(lane) {
                fallbacks[lane] = true;
                continue;
            }
            self.counts.lanes += 1;
            self.last_t_us[lane] = sample.t_us;
            self.last_steer.0[lane] = input.steer.0[lane];
            self.last_ax.0[lane] = sample.ax;
            let mut flags = 0;
            if outcome.inflation.0[lane] >= crate::tracker::OUTLIER_INFLATION {
                flags |= flags::OUTLIER;
            }
            if outcome.adapting.get(lane) {
                flags |= flags::ADAPTING;
            }
            let f = &self.filter;
            let nis = outcome.nis.0[lane];
            let estimate = Estimate {
                t_us: sample.t_us,
                yaw_rate: f.state[0].0[lane],
                beta: f.state[1].0[lane],
                speed: f.state[2].0[lane],
                covariance: [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
                    .map(|(i, k)| f.covariance[i][k].0[lane]),
                nis: nis.is_finite().then_some(nis),
                iterations: outcome.iterations[lane],
                flags,
            };
            self.last_estimates[lane] = Some(estimate);
            out[lane] = Some(Ok(estimate));
        }
    }
}

/// A fresh tracker for a lane's configuration (validated when the lane was
/// seated).
fn fresh_tracker(config: &TrackerConfig) -> Tracker {
    Tracker::new(*config).expect("a lane's configuration was validated when it was seated")
}

/// A lane's tracker, its configuration error naming the lane.
fn lane_tracker(config: TrackerConfig, index: usize) -> Result<Tracker, ConfigError> {
    Tracker::new(config).map_err(|e| ConfigError::new(format!("lanes[{index}].{}", e.field), e.message))
}

/// The covariance-form cubature filter on `N` states of a lanes-mode
/// lane's tracker.
fn cubature<const N: usize>(tracker: &Tracker) -> &CubatureFilter<N, CHANNELS> {
    let filter: &dyn Any = match &tracker.filter {
        TrackerFilter::Plain(AnyFilter::Cubature(filter)) => filter,
        TrackerFilter::Augmented(augmented) => match augmented.filter() {
            AnyFilter::Cubature(filter) => filter,
            _ => unreachable!("lanes mode holds cubature filters only"),
        },
        _ => unreachable!("lanes mode holds cubature filters only"),
    };
    filter
        .downcast_ref()
        .expect("a lanes-mode lane has its block's state count")
}

/// [`cubature`], mutable.
fn cubature_mut<const N: usize>(tracker: &mut Tracker) -> &mut CubatureFilter<N, CHANNELS> {
    let filter: &mut dyn Any = match &mut tracker.filter {
        TrackerFilter::Plain(AnyFilter::Cubature(filter)) => filter,
        TrackerFilter::Augmented(augmented) => match augmented.filter_mut() {
            AnyFilter::Cubature(filter) => filter,
            _ => unreachable!("lanes mode holds cubature filters only"),
        },
        _ => unreachable!("lanes mode holds cubature filters only"),
    };
    filter
        .downcast_mut()
        .expect("a lanes-mode lane has its block's state count")
}

/// A diagonal over `N` states: `head` for `[r, β, u]`, `tail` for ζ (the
/// tracker's `state_diagonal`).
fn state_diagonal<const N: usize>(head: [f64; STATES], tail: f64) -> [f64; N] {
    std::array::from_fn(|i| if i < STATES { head[i] } else { tail })
}

/// The floor and ceiling of the adapted Q rate's diagonal on `N` states:
/// ζ's rate is held at its configured value (SPEC §1.6).
fn q_bounds<const N: usize>(config: &TrackerConfig) -> ([f64; N], [f64; N]) {
    let a = &config.filter.adaptation;
    let zeta = config.filter.augmented.process_noise;
    (state_diagonal(a.q_floor, zeta), state_diagonal(a.q_ceiling, zeta))
}

fn matrix(m: &Symmetric, lane: usize) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[sym_index(i, j)].0[lane])
}

fn store(m: &mut Symmetric, value: &Matrix3<f64>, lane: usize) {
    for i in 0..3 {
        for j in i..3 {
            m[sym_index(i, j)].0[lane] = value[(i, j)];
        }
    }
}

/// Every lane's parameters set to `config`'s (the unused lanes of a block
/// keep them, so that the kernel's arithmetic on them stays harmless).
fn broadcast_params<const N: usize>(tracker: &Tracker) -> ParamLanes<N> {
    let config = tracker.config();
    let k = &config.filter.correntropy;
    let a = &config.filter.adaptation;
    let splat3 = |x: [f64; 3]| x.map(Pack::splat);
    let (q_floor, q_ceiling) = q_bounds::<N>(config);
    ParamLanes {
        vehicle: VehicleLanes::splat(&tracker.model, config.min_speed),
        tolerance: Pack::splat(k.tolerance),
        lambda_min: Pack::splat(k.lambda_min),
        lambda_max: Pack::splat(k.lambda_max),
        log_lambda_max: Pack::splat(k.lambda_max.ln()),
        agreement_gate: Pack::splat(k.agreement_gate),
        configured_noise: splat3(config.filter.measurement_noise),
        r_floor: splat3(a.r_floor),
        r_ceiling: splat3(a.r_ceiling),
        q_floor: q_floor.map(Pack::splat),
        q_ceiling: q_ceiling.map(Pack::splat),
    }
}

/// Every lane's filter state set to a fresh `tracker`'s: the initial state
/// (ζ = 0), P₀ and the nominal noise (harmless arithmetic in unused lanes).
fn broadcast_filter<const N: usize>(tracker: &Tracker) -> FilterLanes<N> {
    let x = tracker.filter().state();
    let f = &tracker.config().filter;
    let square = |d: [f64; N]| {
        let mut m = [[Pack::zero(); N]; N];
        for (i, value) in d.into_iter().enumerate() {
            m[i][i] = Pack::splat(value);
        }
        m
    };
    let state = state_diagonal([x[0], x[1], x[2].max(1.0)], 0.0);
    let m = f.measurement_noise;
    FilterLanes {
        state: state.map(Pack::splat),
        covariance: square(state_diagonal(f.initial_covariance, f.augmented.initial_variance)),
        process_noise_rate: square(state_diagonal(f.process_noise, f.augmented.process_noise)),
        measurement_noise: [m[0], 0.0, 0.0, m[1], 0.0, m[2]].map(Pack::splat),
        set_aside: [Pack::zero(); 3],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tyre::TyreModel;

    /// Clean samples of a weave at 20 m/s with a little noise.
    fn sample(k: i64, lane: usize) -> Sample {
        let t = k as f64 * 0.01;
        let wobble = (0.37 * k as f64 + lane as f64).sin();
        let steer = 1.5 * (1.3 * t + lane as f64).sin();
        Sample {
            t_us: k * 10_000,
            steer,
            ax: 0.2 * (0.4 * t).cos(),
            yaw_rate: Some(0.02 * steer + 0.002 * wobble),
            ay: Some(0.3 * steer + 0.05 * wobble),
            speed: Some(20.0 + 0.02 * wobble),
        }
    }

    /// IMCC-AICKF on the three-state linear model.
    fn plain_config() -> TrackerConfig {
        TrackerConfig::linear(FilterKind::ImccAickf)
    }

    /// Augmented lanes of one plan (IMCC-AICKF with a kernel history and Q
    /// adapted on four states), linear and Fiala tyres.
    fn augmented_configs() -> Vec<TrackerConfig> {
        (0..WIDTH)
            .map(|l| {
                let mut config = plain_config();
                config.vehicle.augment = Augmentation::StiffnessScale;
                config.vehicle.cornering_front *= 1.0 + 0.1 * l as f64;
                config.filter.adaptation.adapt_q = true;
                if l >= 2 {
                    config.vehicle.tyre = TyreModel::Fiala;
                    config.vehicle.friction = 1.5;
                }
                config
            })
            .collect()
    }

    /// A lane's gathered tracker is the per-vehicle tracker exactly (filter,
    /// windows, kernel history, last sample, latest estimate); written to a
    /// checkpoint, restored and scattered back, the lane goes on as if
    /// never stopped, bit for bit.
    #[test]
    fn an_augmented_lane_gathers_round_trips_and_goes_on() {
        let configs = augmented_configs();
        let mut block = Block::new(&configs, 0).unwrap();
        assert!(matches!(block, Block::Augmented(_)));
        let mut references: Vec<Tracker> = configs.iter().map(|c| Tracker::new(*c).unwrap()).collect();
        let mut untouched = block.clone();
        let mut out = vec![None; WIDTH];
        let mut expected_out = vec![None; WIDTH];
        for k in 0..400 {
            let samples: Vec<Option<Sample>> = (0..WIDTH).map(|l| Some(sample(k, l))).collect();
            block.step(&samples, &mut out);
            untouched.step(&samples, &mut expected_out);
            for (l, reference) in references.iter_mut().enumerate() {
                let expected = reference.step(&sample(k, l));
                assert_eq!(out[l], Some(expected), "lane {l}, sample {k}");
                assert_eq!(expected_out[l], Some(expected), "lane {l}, sample {k}");
            }
            if k % 97 != 96 {
                continue;
            }
            let Block::Augmented(lanes) = &mut block else {
                unreachable!("checked above");
            };
            for (l, reference) in references.iter().enumerate() {
                assert_eq!(lanes.modes[l], Mode::Lanes);
                assert!(lanes.slots[l].tracker().is_none(), "no tracker beside the lane");
                let gathered = lanes.gather(l);
                assert_eq!(gathered, *reference, "lane {l}, sample {k}");
                let checkpoint = postcard::to_allocvec(&gathered).unwrap();
                let restored: Tracker = postcard::from_bytes(&checkpoint).unwrap();
                lanes.scatter(l, &restored);
            }
        }
        let counts = block.counts();
        assert_eq!(counts.scalar, WIDTH as u64, "only the first samples: {counts:?}");
    }

    /// A re-seat that leaves a block no lane in the kernel moves the block
    /// to the state count of the new lane's plan, and back.
    #[test]
    fn a_reseat_changes_the_blocks_state_count() {
        let plain = vec![plain_config(); WIDTH];
        let mut block = Block::new(&plain, 0).unwrap();
        assert!(matches!(block, Block::Plain(_)));
        let augmented = augmented_configs();
        for (lane, config) in augmented.iter().enumerate() {
            // Until the last plain lane leaves, the new lanes are scalar.
            assert!(matches!(block, Block::Plain(_)));
            block.reseat(lane, *config, lane).unwrap();
        }
        assert!(matches!(block, Block::Augmented(_)));
        assert!((0..WIDTH).all(|l| block.mode(l) == Mode::Lanes));
        for lane in 0..WIDTH {
            block.reseat(lane, plain_config(), lane).unwrap();
        }
        assert!(matches!(block, Block::Plain(_)));
        assert!((0..WIDTH).all(|l| block.mode(l) == Mode::Lanes));
    }
}
