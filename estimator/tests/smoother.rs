//! The offline smoothers (`sideslip_estimator::smoother`): the cubature RTS
//! against an independent textbook RTS on a linear-Gaussian model, the
//! Gauss–Newton smoother's reduction to RTS with an infinite kernel, its
//! robustness to outliers, and the tracker's sample semantics.

mod common;

use common::{steering_manoeuvre, Rng, SENSOR_STD};
use nalgebra::{DMatrix, DVector, Matrix2x3, Matrix3, SMatrix, Vector3};
use sideslip_estimator::smoother::gauss_newton::{Kernel, Segment};
use sideslip_estimator::smoother::{
    rts, smooth, GaussNewtonConfig, Moments, Observation, Patterns, Smoother, SmootherMethod, Transition,
};
use sideslip_estimator::{
    flags, CorrentropyConfig, CubatureFilter, Filter, FilterKind, Form, KernelWidth, LinearModel,
    Measurement, Sample, Tracker, TrackerConfig, UpdateRule,
};

const DT: f64 = 0.05;

/// A linear 3-state, 2-channel model with a non-diagonal Q, and its data:
/// `(model, prior, transitions, observations)`, one channel absent at every
/// 7th sample.
#[allow(clippy::type_complexity)]
fn linear_problem(
    steps: usize,
    seed: u64,
) -> (
    LinearModel<3, 2>,
    Moments<3>,
    Vec<Transition<f64, 3>>,
    Vec<Option<Observation<f64, 2>>>,
) {
    let model = LinearModel {
        system: Matrix3::new(-0.5, 1.0, 0.0, -1.0, -0.3, 0.2, 0.1, 0.0, -0.2),
        input: Vector3::new(0.0, 1.0, 0.5),
        observation: Matrix2x3::new(1.0, 0.0, 0.5, 0.0, 1.0, -1.0),
    };
    let q = Matrix3::new(0.02, 0.005, 0.0, 0.005, 0.01, 0.002, 0.0, 0.002, 0.015);
    let r = SMatrix::<f64, 2, 2>::new(0.04, 0.01, 0.01, 0.09);
    let mut rng = Rng::new(seed);
    let q_factor = q.cholesky().unwrap().l();
    let r_factor = r.cholesky().unwrap().l();
    let mut x = Vector3::new(1.0, -0.5, 0.3);
    let mut transitions = Vec::new();
    let mut observations = vec![None];
    for k in 1..steps {
        let input = (k as f64 * 0.3).sin();
        let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        x = model.transition_matrix(DT) * x + model.input * (DT * input) + q_factor * noise;
        transitions.push(Transition {
            input,
            dt: DT,
            process_noise: q,
        });
        let z = model.observation * x + r_factor * nalgebra::Vector2::new(rng.normal(), rng.normal());
        let mut channels = [Some(z[0]), Some(z[1])];
        if k % 7 == 0 {
            channels[1] = None;
        }
        observations.push(Some(Observation {
            input: 0.0,
            measurement: Measurement::from_options(channels),
            noise: r,
        }));
    }
    let prior = Moments {
        mean: Vector3::new(0.8, -0.2, 0.0),
        covariance: Matrix3::from_diagonal(&Vector3::new(0.5, 0.4, 0.3)),
    };
    (model, prior, transitions, observations)
}

/// The forward CKF's filtered moments (node 0: the prior, no update).
fn forward_ckf(
    model: &LinearModel<3, 2>,
    prior: &Moments<3>,
    transitions: &[Transition<f64, 3>],
    observations: &[Option<Observation<f64, 2>>],
) -> Vec<Moments<3>> {
    let r = observations[1].unwrap().noise;
    let mut filter = CubatureFilter::new(
        Form::Covariance,
        UpdateRule::Kalman,
        prior.mean,
        prior.covariance,
        transitions[0].process_noise / DT,
        r,
        None,
    )
    .unwrap();
    let mut filtered = vec![*prior];
    for (t, o) in transitions.iter().zip(&observations[1..]) {
        filter.predict(model, &t.input, t.dt).unwrap();
        let o = o.unwrap();
        filter.update(model, &o.input, &o.measurement, t.dt).unwrap();
        filtered.push(Moments {
            mean: filter.state(),
            covariance: filter.covariance(),
        });
    }
    filtered
}

/// Textbook Kalman filter + RTS smoother with explicit inverses and only
/// the present rows: independent of the library's code.
fn textbook_rts(
    model: &LinearModel<3, 2>,
    prior: &Moments<3>,
    transitions: &[Transition<f64, 3>],
    observations: &[Option<Observation<f64, 2>>],
) -> Vec<(DVector<f64>, DMatrix<f64>)> {
    let a = DMatrix::from_iterator(3, 3, model.transition_matrix(DT).iter().copied());
    let b = DVector::from_iterator(3, model.input.iter().copied()) * DT;
    let mut x = DVector::from_iterator(3, prior.mean.iter().copied());
    let mut p = DMatrix::from_iterator(3, 3, prior.covariance.iter().copied());
    let mut filtered = vec![(x.clone(), p.clone())];
    let mut predicted = Vec::new();
    for (t, o) in transitions.iter().zip(&observations[1..]) {
        let q = DMatrix::from_iterator(3, 3, t.process_noise.iter().copied());
        let xp = &a * &x + &b * t.input;
        let pp = &a * &p * a.transpose() + q;
        predicted.push((xp.clone(), pp.clone()));
        let o = o.unwrap();
        let rows: Vec<usize> = (0..2).filter(|&j| o.measurement.present[j]).collect();
        let h = DMatrix::from_fn(rows.len(), 3, |i, j| model.observation[(rows[i], j)]);
        let r = DMatrix::from_fn(rows.len(), rows.len(), |i, j| o.noise[(rows[i], rows[j])]);
        let z = DVector::from_fn(rows.len(), |i, _| o.measurement.values[rows[i]]);
        let s = &h * &pp * h.transpose() + r;
        let k = &pp * h.transpose() * s.try_inverse().unwrap();
        x = &xp + &k * (z - &h * &xp);
        p = (DMatrix::identity(3, 3) - &k * &h) * &pp;
        filtered.push((x.clone(), p.clone()));
    }
    let mut smoothed = filtered.clone();
    for k in (0..filtered.len() - 1).rev() {
        let (xf, pf) = &filtered[k];
        let (xp, pp) = &predicted[k];
        let g = pf * a.transpose() * pp.clone().try_inverse().unwrap();
        let (xs, ps) = smoothed[k + 1].clone();
        smoothed[k] = (xf + &g * (xs - xp), pf + &g * (ps - pp) * g.transpose());
    }
    smoothed
}

#[test]
fn cubature_rts_equals_a_textbook_rts_on_a_linear_model() {
    let (model, prior, transitions, observations) = linear_problem(300, 3);
    let filtered = forward_ckf(&model, &prior, &transitions, &observations);
    let ours = rts::smooth_segment(&model, &filtered, &transitions, 0).unwrap();
    let reference = textbook_rts(&model, &prior, &transitions, &observations);
    for (k, (m, (x, p))) in ours.iter().zip(&reference).enumerate() {
        for i in 0..3 {
            assert!(
                (m.mean[i] - x[i]).abs() < 1e-10,
                "mean {k}[{i}]: {} vs {}",
                m.mean[i],
                x[i]
            );
            for j in 0..3 {
                assert!((m.covariance[(i, j)] - p[(i, j)]).abs() < 1e-10, "covariance {k}");
            }
        }
    }
    // Smoothing used the future: the first node moved away from its prior.
    assert!((ours[0].mean - prior.mean).norm() > 1e-3);
}

fn infinite_kernel() -> Kernel {
    let correntropy = CorrentropyConfig {
        kernel_width: KernelWidth::Fixed { sigma: 1e150 },
        ..CorrentropyConfig::default()
    };
    Kernel::new(&correntropy, 30)
}

#[test]
fn gauss_newton_with_an_infinite_kernel_equals_rts_on_a_linear_model() {
    let (model, prior, transitions, observations) = linear_problem(300, 4);
    let filtered = forward_ckf(&model, &prior, &transitions, &observations);
    let rts = rts::smooth_segment(&model, &filtered, &transitions, 0).unwrap();
    let segment = Segment {
        prior,
        transitions: &transitions,
        observations: &observations,
        offset: 0,
    };
    let mut patterns = Patterns::new();
    // From a poor start (all zeros), not from the RTS answer.
    let start = vec![Vector3::zeros(); 300];
    let solution = segment
        .solve(
            &model,
            &infinite_kernel(),
            &GaussNewtonConfig::default(),
            &mut patterns,
            start,
        )
        .unwrap();
    for (k, (gn, rts)) in solution.moments.iter().zip(&rts).enumerate() {
        assert!(
            (gn.mean - rts.mean).abs().max() < 1e-10,
            "mean {k}: {} vs {}",
            gn.mean,
            rts.mean
        );
        assert!(
            (gn.covariance - rts.covariance).abs().max() < 1e-10,
            "covariance {k}"
        );
    }
    assert!(solution.weights.iter().all(|w| *w == 1.0));
    assert!(solution.iterations <= 3, "linear: one step, then a check");
    assert_eq!(patterns.len(), 1);
}

fn rmse_beta(estimates: &[sideslip_estimator::Estimate], truth: &[Vector3<f64>]) -> f64 {
    let n = estimates.len() as f64;
    (estimates
        .iter()
        .zip(truth)
        .map(|(e, x)| (e.beta - x[1]).powi(2))
        .sum::<f64>()
        / n)
        .sqrt()
}

fn accepted(
    results: Vec<Result<sideslip_estimator::Estimate, sideslip_estimator::SampleError>>,
) -> Vec<sideslip_estimator::Estimate> {
    results.into_iter().map(|r| r.expect("accepted")).collect()
}

fn causal(config: TrackerConfig, samples: &[Sample]) -> Vec<sideslip_estimator::Estimate> {
    let mut tracker = Tracker::new(config).unwrap();
    samples.iter().map(|s| tracker.step(s).unwrap()).collect()
}

/// The tracker configuration for the model data of `steering_manoeuvre`:
/// its measurement noise is the data's sensor noise (the defaults describe
/// a real car's model error instead, SPEC §3.5) and its process noise the
/// small one of a truth that is the filter's own model.
fn model_data_config(kind: FilterKind) -> TrackerConfig {
    // The smoothers run on the three-state model (SPEC §1.6): the linear
    // one the data are generated with.
    let mut config = TrackerConfig::linear(kind);
    config.filter.measurement_noise = SENSOR_STD.map(|std| std * std);
    config.filter.process_noise = [2.5e-3, 1e-6, 1e-4];
    config
}

#[test]
fn smoothing_lowers_the_beta_error_of_every_causal_filter_on_model_data() {
    let (samples, truth) = steering_manoeuvre(2000, 11);
    let config = model_data_config(FilterKind::default());
    let rts = rmse_beta(
        &accepted(smooth(&config, SmootherMethod::Rts, &samples).unwrap()),
        &truth,
    );
    let gn = rmse_beta(
        &accepted(smooth(&config, SmootherMethod::gauss_newton(), &samples).unwrap()),
        &truth,
    );
    for kind in FilterKind::ALL {
        let filtered = rmse_beta(&causal(model_data_config(kind), &samples), &truth);
        assert!(rts < filtered, "rts {rts} vs {kind} {filtered}");
        assert!(gn < filtered, "gauss-newton {gn} vs {kind} {filtered}");
    }
}

/// The manoeuvre with gross outliers on 5 % of the yaw-rate and a_y samples.
fn with_outliers(samples: &[Sample], seed: u64) -> Vec<Sample> {
    let mut rng = Rng::new(seed);
    samples
        .iter()
        .map(|s| {
            let mut s = *s;
            if rng.chance(0.05) {
                s.yaw_rate = s.yaw_rate.map(|v| v + 40.0 * SENSOR_STD[0] * rng.normal());
            }
            if rng.chance(0.05) {
                s.ay = s.ay.map(|v| v + 40.0 * SENSOR_STD[1] * rng.normal());
            }
            s
        })
        .collect()
}

#[test]
fn correntropy_gauss_newton_is_robust_to_outliers() {
    let (clean, truth) = steering_manoeuvre(2000, 12);
    let dirty = with_outliers(&clean, 99);
    let config = model_data_config(FilterKind::default());
    let method = SmootherMethod::gauss_newton();
    let on_clean = rmse_beta(&accepted(smooth(&config, method, &clean).unwrap()), &truth);
    let robust = smooth(&config, method, &dirty).unwrap();
    let flagged = robust
        .iter()
        .filter(|e| e.as_ref().is_ok_and(|e| e.flags & flags::OUTLIER != 0))
        .count();
    let on_dirty = rmse_beta(&accepted(robust), &truth);
    let mut least_squares = config;
    least_squares.filter.kind = FilterKind::Ckf;
    least_squares.filter.correntropy.kernel_width = KernelWidth::Fixed { sigma: 1e150 };
    let plain = rmse_beta(&accepted(smooth(&least_squares, method, &dirty).unwrap()), &truth);
    assert!(on_dirty < 1.3 * on_clean, "robust {on_dirty} vs clean {on_clean}");
    assert!(
        plain > 1.5 * on_dirty,
        "least squares {plain} vs robust {on_dirty}"
    );
    // About 10 % of the samples carry an outlier; most are flagged.
    assert!((100..400).contains(&flagged), "{flagged} flagged");
}

#[test]
fn smoothing_keeps_the_trackers_sample_semantics() {
    let (mut samples, _) = steering_manoeuvre(600, 13);
    // A duplicate, an out-of-order sample, a gap, missing channels and a
    // low-speed stretch.
    samples[100] = Sample {
        t_us: samples[99].t_us,
        ..samples[100]
    };
    samples[150].t_us = samples[140].t_us;
    for s in &mut samples[300..] {
        s.t_us += 2_000_000;
    }
    samples[200].ay = None;
    samples[201].yaw_rate = Some(f64::NAN);
    for s in &mut samples[450..470] {
        s.speed = Some(1.0);
    }
    let config = TrackerConfig::linear(FilterKind::default());
    let mut tracker = Tracker::new(config).unwrap();
    let forward: Vec<_> = samples.iter().map(|s| tracker.step(s)).collect();
    for method in [SmootherMethod::Rts, SmootherMethod::gauss_newton()] {
        let mut smoother = Smoother::new(config, method).unwrap();
        let smoothing = smoother.smooth(&samples).unwrap();
        assert_eq!(smoothing.estimates.len(), samples.len());
        for (k, (s, f)) in smoothing.estimates.iter().zip(&forward).enumerate() {
            match (s, f) {
                (Err(a), Err(b)) => assert_eq!(a, b, "sample {k}"),
                (Ok(s), Ok(f)) => {
                    assert_eq!(s.t_us, f.t_us);
                    let kept =
                        flags::INITIALISED | flags::GAP_RESET | flags::LOW_SPEED | flags::PARTIAL_UPDATE;
                    assert_eq!(s.flags & kept, f.flags & kept, "sample {k}");
                    assert!(s.state().iter().all(|v| v.is_finite()));
                    if f.flags & flags::LOW_SPEED != 0 {
                        assert_eq!(s, f, "low-speed samples keep the held estimate");
                    } else {
                        assert!(s.covariance[3] > 0.0, "sample {k}");
                        if method == SmootherMethod::Rts {
                            // RTS never loses information: Pˢ ≤ P.
                            assert!(s.covariance[3] <= f.covariance[3] * (1.0 + 1e-9), "sample {k}");
                        }
                    }
                }
                _ => panic!("sample {k}: accepted by one and not the other"),
            }
        }
        assert!(smoothing.estimates[100].is_err() && smoothing.estimates[150].is_err());
        // Start, gap at 300, and the 20 low-speed samples.
        assert_eq!(smoothing.segments, 22);
    }
}

#[test]
fn one_symbolic_analysis_serves_every_log_of_the_same_length() {
    let config = TrackerConfig::linear(FilterKind::default());
    let mut smoother = Smoother::new(config, SmootherMethod::gauss_newton()).unwrap();
    smoother.prepare(500).unwrap();
    for seed in 0..3 {
        let (samples, _) = steering_manoeuvre(500, 20 + seed);
        let smoothing = smoother.smooth(&samples).unwrap();
        assert!(smoothing.iterations >= 1);
    }
    assert_eq!(smoother.patterns().len(), 1);
    let bad = SmootherMethod::GaussNewton(GaussNewtonConfig {
        max_iterations: 0,
        ..GaussNewtonConfig::default()
    });
    let error = Smoother::new(config, bad).unwrap_err();
    assert!(error.to_string().contains("max_iterations"));
}
