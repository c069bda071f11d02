//! Which build of the lanes step runs: the baseline target, or AVX2 and
//! FMA where the CPU has them (detected at run time), with the `unsafe`
//! calls into the AVX2 builds and their SAFETY arguments.
//!
//! Rust never fuses a multiply and an add on its own, so both builds give
//! the same results bit for bit (a test compares them).

use super::adaptation::{HistoryLanes, WindowLanes};
use super::cubature::{correntropy_update, kalman_update, CorrentropyPlan, Posterior};
use super::lane::{Square, Symmetric};
use super::pack::Pack;
use super::step::{step_lanes, FilterLanes, Outcome, ParamLanes, Plan, StepLanes};
use super::vehicle::VehicleLanes;

/// The instruction set a build of [`step_lanes`] is for, and how it calls
/// the two measurement updates.
///
/// The updates are kept out of line in the AVX2 build: inlined into the one
/// large step function, where both are present, the register allocation of
/// the CKF path suffers (it measured 8 % slower per step than with the
/// Kalman update on its own).
pub(super) trait Isa {
    /// [`kalman_update`].
    fn kalman_update<const N: usize>(
        vehicle: &VehicleLanes,
        prior: &[Pack; N],
        prior_covariance: &Square<N>,
        noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior<N>;

    /// [`correntropy_update`].
    #[allow(clippy::too_many_arguments)]
    fn correntropy_update<const N: usize>(
        plan: &CorrentropyPlan,
        weighted: bool,
        params: &ParamLanes<N>,
        prior: &[Pack; N],
        prior_covariance: &Square<N>,
        nominal_noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior<N>;
}

/// The baseline target: everything inlined into [`step_portable`].
struct Portable;

impl Isa for Portable {
    #[inline(always)]
    fn kalman_update<const N: usize>(
        vehicle: &VehicleLanes,
        prior: &[Pack; N],
        prior_covariance: &Square<N>,
        noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior<N> {
        kalman_update(vehicle, prior, prior_covariance, noise, input)
    }

    #[inline(always)]
    fn correntropy_update<const N: usize>(
        plan: &CorrentropyPlan,
        weighted: bool,
        params: &ParamLanes<N>,
        prior: &[Pack; N],
        prior_covariance: &Square<N>,
        nominal_noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior<N> {
        correntropy_update(
            plan,
            weighted,
            params,
            prior,
            prior_covariance,
            nominal_noise,
            input,
        )
    }
}

/// AVX2 and FMA: the updates in their own functions built for them, called
/// only from [`step_avx2`].
#[cfg(target_arch = "x86_64")]
struct Avx2;

#[cfg(target_arch = "x86_64")]
impl Isa for Avx2 {
    #[inline(always)]
    fn kalman_update<const N: usize>(
        vehicle: &VehicleLanes,
        prior: &[Pack; N],
        prior_covariance: &Square<N>,
        noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior<N> {
        // SAFETY: only `step_avx2` uses `Avx2`, and it runs only where AVX2
        // and FMA were detected.
        unsafe { kalman_update_avx2(vehicle, prior, prior_covariance, noise, input) }
    }

    #[inline(always)]
    fn correntropy_update<const N: usize>(
        plan: &CorrentropyPlan,
        weighted: bool,
        params: &ParamLanes<N>,
        prior: &[Pack; N],
        prior_covariance: &Square<N>,
        nominal_noise: &Symmetric,
        input: &StepLanes,
    ) -> Posterior<N> {
        // SAFETY: as above.
        unsafe {
            correntropy_update_avx2(
                plan,
                weighted,
                params,
                prior,
                prior_covariance,
                nominal_noise,
                input,
            )
        }
    }
}

/// [`kalman_update`] compiled with AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
fn kalman_update_avx2<const N: usize>(
    vehicle: &VehicleLanes,
    prior: &[Pack; N],
    prior_covariance: &Square<N>,
    noise: &Symmetric,
    input: &StepLanes,
) -> Posterior<N> {
    kalman_update(vehicle, prior, prior_covariance, noise, input)
}

/// [`correntropy_update`] compiled with AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
fn correntropy_update_avx2<const N: usize>(
    plan: &CorrentropyPlan,
    weighted: bool,
    params: &ParamLanes<N>,
    prior: &[Pack; N],
    prior_covariance: &Square<N>,
    nominal_noise: &Symmetric,
    input: &StepLanes,
) -> Posterior<N> {
    correntropy_update(
        plan,
        weighted,
        params,
        prior,
        prior_covariance,
        nominal_noise,
        input,
    )
}

/// [`step_lanes`] compiled for the baseline target.
fn step_portable<const N: usize>(
    plan: &Plan,
    params: &ParamLanes<N>,
    lanes: &mut FilterLanes<N>,
    window: Option<&mut WindowLanes>,
    history: Option<&mut HistoryLanes>,
    input: &StepLanes,
) -> Outcome {
    step_lanes::<Portable, N>(plan, params, lanes, window, history, input)
}

/// [`step_lanes`] compiled with AVX2 and FMA enabled (wider registers; Rust
/// never fuses a multiply and an add on its own, so the results are the
/// same as [`step_portable`]'s).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn step_avx2<const N: usize>(
    plan: &Plan,
    params: &ParamLanes<N>,
    lanes: &mut FilterLanes<N>,
    window: Option<&mut WindowLanes>,
    history: Option<&mut HistoryLanes>,
    input: &StepLanes,
) -> Outcome {
    step_lanes::<Avx2, N>(plan, params, lanes, window, history, input)
}

/// One fast step of a block, with AVX2/FMA when this CPU has them. (An
/// AVX-512 build of the same kernel measured slower here, up to 1.5× for
/// IMCC-AICKF, and is not offered.)
pub(crate) fn step<const N: usize>(
    plan: &Plan,
    params: &ParamLanes<N>,
    lanes: &mut FilterLanes<N>,
    window: Option<&mut WindowLanes>,
    history: Option<&mut HistoryLanes>,
    input: &StepLanes,
) -> Outcome {
    #[cfg(target_arch = "x86_64")]
    if !portable_forced()
        && std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
    {
        // SAFETY: `step_avx2` only needs the CPU to support AVX2 and FMA,
        // which was just detected at run time.
        return unsafe { step_avx2(plan, params, lanes, window, history, input) };
    }
    step_portable(plan, params, lanes, window, history, input)
}

#[cfg(test)]
thread_local! {
    /// Set by tests to run [`step_portable`] on a CPU with AVX2.
    pub(crate) static FORCE_PORTABLE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether a test asked for the baseline build on this thread.
#[inline(always)]
fn portable_forced() -> bool {
    #[cfg(test)]
    return FORCE_PORTABLE.with(std::cell::Cell::get);
    #[cfg(not(test))]
    false
}
