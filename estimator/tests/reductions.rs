//! The reductions of SPEC §4.9 that pin the filters to known results:
//! CKF = Kalman filter on linear-Gaussian models, SRCKF = CKF, square-root
//! IMCC-AICKF = its covariance form, IMCC with σ → ∞ = CKF (J = 1) and =
//! the iterated CKF (J > 1).

mod common;

use common::{steering_manoeuvre, Rng};
use nalgebra::{Matrix2, Matrix2x3, Matrix3, SMatrix, Vector2, Vector3};
use proptest::prelude::*;
use sideslip_estimator::{
    AnyFilter, Controls, CorrentropyConfig, CubatureFilter, Filter, FilterKind, Form, KernelWidth,
    LinearModel, Measurement, Model, SingleTrack, Tracker, TrackerConfig, UpdateRule, VehicleParams,
};

fn random_spd(rng: &mut Rng, scale: f64) -> Matrix3<f64> {
    let l = Matrix3::from_fn(|_, _| rng.range(-1.0, 1.0));
    (l * l.transpose() + Matrix3::identity() * 0.1) * scale
}

fn relative_difference<const R: usize, const C: usize>(
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, R, C>,
) -> f64 {
    (a - b).abs().max() / b.abs().max().max(1e-300)
}

/// The textbook Kalman filter, written with explicit inverses on purpose:
/// it is the reference, not the product.
struct ExactKalman {
    x: Vector3<f64>,
    p: Matrix3<f64>,
}

impl ExactKalman {
    fn step(
        &mut self,
        model: &LinearModel<3, 2>,
        q: &Matrix3<f64>,
        r: &Matrix2<f64>,
        input: f64,
        z: &Vector2<f64>,
        dt: f64,
    ) {
        let f = model.transition_matrix(dt);
        self.x = f * self.x + model.input * (dt * input);
        self.p = f * self.p * f.transpose() + q * dt;
        let h = model.observation;
        let s = h * self.p * h.transpose() + r;
        let k = self.p * h.transpose() * s.try_inverse().expect("S invertible");
        self.x += k * (z - h * self.x);
        self.p = (Matrix3::identity() - k * h) * self.p;
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// SPEC §4.9 reduction: on a linear-Gaussian model with a non-diagonal Q
    /// the CKF is the exact Kalman filter.
    #[test]
    fn ckf_equals_the_kalman_filter_on_linear_models(seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let model = LinearModel::<3, 2> {
            system: Matrix3::from_fn(|_, _| rng.range(-1.0, 1.0)),
            input: Vector3::from_fn(|_, _| rng.range(-1.0, 1.0)),
            observation: Matrix2x3::from_fn(|_, _| rng.range(-1.0, 1.0)),
        };
        let q = random_spd(&mut rng, 0.5);
        prop_assume!((q[(0, 1)].abs() + q[(1, 2)].abs()) > 0.05, "Q must be clearly non-diagonal");
        let r2 = Matrix2::from_fn(|_, _| rng.range(-1.0, 1.0));
        let r = r2 * r2.transpose() + Matrix2::identity() * 0.2;
        let p0 = random_spd(&mut rng, 1.0);
        let x0 = Vector3::from_fn(|_, _| rng.normal());
        let mut ckf = CubatureFilter::new(Form::Covariance, UpdateRule::Kalman, x0, p0, q, r, None).unwrap();
        let mut reference = ExactKalman { x: x0, p: p0 };
        let mut truth = Vector3::from_fn(|_, _| rng.normal());
        let dt = 0.05;
        for _ in 0..40 {
            let input = rng.normal();
            truth = model.transition(&truth, &input, dt);
            let z = model.observation * truth + Vector2::new(rng.normal(), rng.normal());
            ckf.predict(&model, &input, dt).unwrap();
            ckf.update(&model, &input, &Measurement::full(z), dt).unwrap();
            reference.step(&model, &q, &r, input, &z, dt);
            let scale = reference.x.abs().max().max(1.0);
            prop_assert!((ckf.state() - reference.x).abs().max() <= 1e-10 * scale,
                "state {} vs {}", ckf.state(), reference.x);
            prop_assert!(relative_difference(&ckf.covariance(), &reference.p) <= 1e-10,
                "covariance {} vs {}", ckf.covariance(), reference.p);
        }
    }
}

/// The CKF on a linear model with one channel absent equals the Kalman filter
/// on the present channel alone (SPEC §2 partial update).
#[test]
fn partial_update_equals_the_reduced_kalman_filter() {
    let mut rng = Rng::new(7);
    let model = LinearModel::<3, 2> {
        system: Matrix3::from_fn(|_, _| rng.range(-1.0, 1.0)),
        input: Vector3::zeros(),
        observation: Matrix2x3::from_fn(|_, _| rng.range(-1.0, 1.0)),
    };
    let reduced = LinearModel::<3, 1> {
        system: model.system,
        input: model.input,
        observation: model.observation.row(0).into_owned(),
    };
    let q = random_spd(&mut rng, 0.3);
    let r = Matrix2::new(0.5, 0.2, 0.2, 0.7);
    let p0 = random_spd(&mut rng, 1.0);
    let x0 = Vector3::new(0.3, -0.2, 1.0);
    let r_single = r.fixed_view::<1, 1>(0, 0).into_owned();
    let correntropy = UpdateRule::Correntropy(CorrentropyConfig::default());
    for (form, rule) in [
        (Form::Covariance, UpdateRule::Kalman),
        (Form::SquareRoot, UpdateRule::Kalman),
        (Form::Covariance, correntropy),
        (Form::SquareRoot, correntropy),
    ] {
        let mut full = CubatureFilter::new(form, rule, x0, p0, q, r, None).unwrap();
        let mut single = CubatureFilter::new(form, rule, x0, p0, q, r_single, None).unwrap();
        for _ in 0..20 {
            let z0 = rng.normal();
            full.predict(&model, &0.0, 0.1).unwrap();
            single.predict(&reduced, &0.0, 0.1).unwrap();
            full.update(&model, &0.0, &Measurement::from_options([Some(z0), None]), 0.1)
                .unwrap();
            single
                .update(
                    &reduced,
                    &0.0,
                    &Measurement::full(nalgebra::Vector1::new(z0)),
                    0.1,
                )
                .unwrap();
            assert!(
                (full.state() - single.state()).abs().max() < 1e-12,
                "{form:?} {rule:?}"
            );
            assert!(relative_difference(&full.covariance(), &single.covariance()) < 1e-12);
        }
    }
}

fn run_filters(
    a: &mut AnyFilter,
    b: &mut AnyFilter,
    steps: usize,
    seed: u64,
    check: impl Fn(usize, &AnyFilter, &AnyFilter),
) {
    let model = SingleTrack::new(VehicleParams::linear());
    let (samples, _) = steering_manoeuvre(steps, seed);
    let ratio = VehicleParams::linear().steering_ratio;
    let controls = |s: &sideslip_estimator::Sample| Controls {
        steer: s.steer / ratio,
        ax: s.ax,
    };
    let x0 = Vector3::new(samples[0].yaw_rate.unwrap(), 0.0, samples[0].speed.unwrap());
    let p0 = Matrix3::from_diagonal(&Vector3::new(1e-4, 2.5e-3, 1e-2));
    a.reset(x0, p0);
    b.reset(x0, p0);
    for k in 1..samples.len() {
        let previous = controls(&samples[k - 1]);
        let current = controls(&samples[k]);
        let z = Measurement::from_options([samples[k].yaw_rate, samples[k].ay, samples[k].speed]);
        for f in [&mut *a, &mut *b] {
            f.predict(&model, &previous, 0.01).unwrap();
            f.update(&model, &current, &z, 0.01).unwrap();
        }
        check(k, a, b);
    }
}

fn filter(kind: FilterKind, edit: impl FnOnce(&mut TrackerConfig)) -> AnyFilter {
    let mut config = TrackerConfig::linear(kind);
    edit(&mut config);
    AnyFilter::new(&config).unwrap()
}

/// SPEC §4.2, §4.9: the square-root CKF agrees with the CKF to rounding over a
/// 10,000-step steering manoeuvre.
#[test]
fn srckf_equals_ckf_over_a_long_manoeuvre() {
    let mut ckf = filter(FilterKind::Ckf, |_| {});
    let mut srckf = filter(FilterKind::Srckf, |_| {});
    run_filters(&mut ckf, &mut srckf, 10_000, 11, |k, a, b| {
        let ds = relative_difference(&b.state(), &a.state());
        let dp = relative_difference(&b.covariance(), &a.covariance());
        assert!(
            ds <= 1e-9 && dp <= 1e-9,
            "step {k}: state {ds:e}, covariance {dp:e}"
        );
    });
}

/// The square-root IMCC-AICKF equals its covariance form to 1e-8, with
/// adaptation of both R and Q active.
#[test]
fn square_root_imcc_aickf_equals_its_covariance_form() {
    let both = |c: &mut TrackerConfig| {
        c.filter.adaptation.adapt_q = true;
    };
    let mut covariance = filter(FilterKind::ImccAickf, both);
    let mut square_root = filter(FilterKind::ImccAickfSqrt, both);
    run_filters(&mut covariance, &mut square_root, 10_000, 12, |k, a, b| {
        let ds = relative_difference(&b.state(), &a.state());
        let dp = relative_difference(&b.covariance(), &a.covariance());
        assert!(
            ds <= 1e-8 && dp <= 1e-8,
            "step {k}: state {ds:e}, covariance {dp:e}"
        );
    });
}

/// SPEC §4.9 reduction: IMCC with σ = 1e12 and J = 1 is the CKF.
#[test]
fn imcc_with_an_infinite_kernel_and_one_iteration_is_the_ckf() {
    let mut ckf = filter(FilterKind::Ckf, |_| {});
    let mut imcc = filter(FilterKind::ImccCkf, |c| {
        c.filter.correntropy.max_iterations = 1;
        c.filter.correntropy.kernel_width = KernelWidth::Fixed { sigma: 1e12 };
    });
    run_filters(&mut ckf, &mut imcc, 3_000, 13, |k, a, b| {
        let ds = relative_difference(&b.state(), &a.state());
        let dp = relative_difference(&b.covariance(), &a.covariance());
        assert!(
            ds <= 1e-12 && dp <= 1e-12,
            "step {k}: state {ds:e}, covariance {dp:e}"
        );
    });
}

/// The iterated CKF (Gauss–Newton iterated cubature update), written
/// independently from the filter under test.
struct IteratedCkf {
    x: Vector3<f64>,
    p: Matrix3<f64>,
    q_rate: Matrix3<f64>,
    r: Matrix3<f64>,
    iterations: usize,
}

impl IteratedCkf {
    fn points(mean: &Vector3<f64>, p: &Matrix3<f64>) -> Vec<Vector3<f64>> {
        let s = p.cholesky().expect("SPD").l() * 3f64.sqrt();
        (0..6)
            .map(|i| {
                if i < 3 {
                    mean + s.column(i)
                } else {
                    mean - s.column(i - 3)
                }
            })
            .collect()
    }

    fn step(
        &mut self,
        model: &SingleTrack,
        previous: &Controls,
        current: &Controls,
        z: &Vector3<f64>,
        dt: f64,
    ) {
        let propagated: Vec<_> = Self::points(&self.x, &self.p)
            .iter()
            .map(|x| model.transition(x, previous, dt))
            .collect();
        let prior = propagated.iter().sum::<Vector3<f64>>() / 6.0;
        let mut p_prior = self.q_rate * dt;
        for x in &propagated {
            p_prior += (x - prior) * (x - prior).transpose() / 6.0;
        }
        let p_prior_inverse = p_prior.try_inverse().expect("invertible");
        let mut iterate = prior;
        let mut gain = Matrix3::zeros();
        let mut innovation_covariance = Matrix3::zeros();
        for _ in 0..self.iterations {
            let points = Self::points(&iterate, &p_prior);
            let images: Vec<_> = points.iter().map(|x| model.measure(x, current)).collect();
            let predicted = images.iter().sum::<Vector3<f64>>() / 6.0;
            let mut pzz = self.r;
            let mut pxz = Matrix3::zeros();
            for (x, zi) in points.iter().zip(&images) {
                pzz += (zi - predicted) * (zi - predicted).transpose() / 6.0;
                pxz += (x - iterate) * (zi - predicted).transpose() / 6.0;
            }
            let h = pxz.transpose() * p_prior_inverse;
            gain = pxz * pzz.try_inverse().expect("invertible");
            innovation_covariance = pzz;
            iterate = prior + gain * (z - predicted - h * (prior - iterate));
        }
        self.x = iterate;
        self.p = p_prior - gain * innovation_covariance * gain.transpose();
        self.p = (self.p + self.p.transpose()) / 2.0;
    }
}

/// SPEC §4.9 reduction: IMCC with σ = 1e12 and J = 3 is the iterated CKF.
#[test]
fn imcc_with_an_infinite_kernel_and_three_iterations_is_the_iterated_ckf() {
    let config = TrackerConfig::linear(FilterKind::default());
    let model = SingleTrack::new(config.vehicle);
    let correntropy = CorrentropyConfig {
        max_iterations: 3,
        tolerance: 1e-300,
        kernel_width: KernelWidth::Fixed { sigma: 1e12 },
        ..CorrentropyConfig::default()
    };
    let (samples, _) = steering_manoeuvre(2_000, 14);
    let x0 = Vector3::new(samples[0].yaw_rate.unwrap(), 0.0, samples[0].speed.unwrap());
    let p0 = Matrix3::from_diagonal(&Vector3::from(config.filter.initial_covariance));
    let q = Matrix3::from_diagonal(&Vector3::from(config.filter.process_noise));
    let r = Matrix3::from_diagonal(&Vector3::from(config.filter.measurement_noise));
    let mut imcc = CubatureFilter::new(
        Form::Covariance,
        UpdateRule::Correntropy(correntropy),
        x0,
        p0,
        q,
        r,
        None,
    )
    .unwrap();
    let mut reference = IteratedCkf {
        x: x0,
        p: p0,
        q_rate: q,
        r,
        iterations: 3,
    };
    let ratio = config.vehicle.steering_ratio;
    for k in 1..samples.len() {
        let previous = Controls {
            steer: samples[k - 1].steer / ratio,
            ax: samples[k - 1].ax,
        };
        let current = Controls {
            steer: samples[k].steer / ratio,
            ax: samples[k].ax,
        };
        let s = &samples[k];
        let z = Vector3::new(s.yaw_rate.unwrap(), s.ay.unwrap(), s.speed.unwrap());
        imcc.predict(&model, &previous, 0.01).unwrap();
        let report = imcc
            .update(&model, &current, &Measurement::full(z), 0.01)
            .unwrap();
        assert_eq!(report.iterations, 3);
        reference.step(&model, &previous, &current, &z, 0.01);
        let ds = relative_difference(&imcc.state(), &reference.x);
        let dp = relative_difference(&imcc.covariance(), &reference.p);
        assert!(
            ds <= 1e-12 && dp <= 1e-10,
            "step {k}: state {ds:e}, covariance {dp:e}"
        );
    }
}

/// The iterated update differs measurably from a single one on this model,
/// so the J > 1 reduction test above is not the J = 1 test in disguise.
#[test]
fn iterations_change_the_estimate() {
    let mut one = Tracker::new(TrackerConfig {
        filter: sideslip_estimator::FilterConfig {
            kind: FilterKind::ImccCkf,
            correntropy: CorrentropyConfig {
                max_iterations: 1,
                tolerance: 1e-300,
                ..Default::default()
            },
            ..Default::default()
        },
        ..Default::default()
    })
    .unwrap();
    let mut three = Tracker::new(TrackerConfig {
        filter: sideslip_estimator::FilterConfig {
            kind: FilterKind::ImccCkf,
            correntropy: CorrentropyConfig {
                max_iterations: 3,
                tolerance: 1e-300,
                ..Default::default()
            },
            ..Default::default()
        },
        ..Default::default()
    })
    .unwrap();
    let (samples, _) = steering_manoeuvre(500, 15);
    let mut largest = 0.0_f64;
    for s in &samples {
        let a = one.step(s).unwrap();
        let b = three.step(s).unwrap();
        largest = largest.max((a.beta - b.beta).abs());
    }
    assert!(largest > 1e-9, "J = 3 and J = 1 agree to {largest:e}");
}
