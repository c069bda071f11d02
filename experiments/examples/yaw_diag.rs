//! Diagnosis of the IMCC-AICKF's yaw-rate error on real logs (issue 15's
//! race-track yaw-rate target): the filter with one setting of the robust
//! update (SPEC §4.3–4.7) changed at a time, on plain (not gzip'd) CSV sample
//! logs with truth columns (SPEC §7.2), pooled RMSE as `sideslip evaluate`
//! scores it (SPEC §6.3), with the share of estimates flagged OUTLIER and
//! READMITTED.
//!
//!     cargo run -p sideslip-experiments --example yaw_diag -- CONFIG.toml LOG.csv...
//!
//! `VARIANTS=tuning` runs noise and model changes on both the CKF and the
//! IMCC-AICKF instead; `NO_AY=1` drops the a_y channel from every sample.

use std::path::Path;

use sideslip_estimator::evaluate::{score_track, Reference, Score, DEFAULT_MIN_SPEED};
use sideslip_estimator::{flags, FilterKind, KernelShape, KernelWidth, Sample, Tracker, TrackerConfig};

struct Track {
    samples: Vec<Sample>,
    references: Vec<Reference>,
}

/// The tracks of one CSV file, by vehicle, sorted by time.
fn read(path: &Path) -> Result<Vec<Track>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut by_id: std::collections::BTreeMap<String, Vec<(Sample, Reference)>> = Default::default();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 10 {
            return Err(format!(
                "{}: a row with {} columns, not 10",
                path.display(),
                f.len()
            ));
        }
        let v = |i: usize| f[i].trim().parse::<f64>().ok().filter(|x| x.is_finite());
        let sample = Sample {
            t_us: (v(1).unwrap_or(0.0) * 1e6).round() as i64,
            steer: v(2).unwrap_or(0.0),
            ax: v(3).unwrap_or(0.0),
            yaw_rate: v(4),
            ay: v(5),
            speed: v(6),
        };
        let reference = Reference {
            yaw_rate: v(7),
            beta: v(8),
            speed: v(9),
        };
        by_id
            .entry(f[0].to_string())
            .or_default()
            .push((sample, reference));
    }
    Ok(by_id
        .into_values()
        .map(|mut rows| {
            rows.sort_by_key(|(s, _)| s.t_us);
            let (samples, references) = rows.into_iter().unzip();
            Track { samples, references }
        })
        .collect())
}

/// Pooled score, and the share of estimates flagged OUTLIER and READMITTED.
fn run(config: TrackerConfig, tracks: &[Track]) -> Result<(Score, f64, f64), String> {
    let mut pooled = Score::default();
    let (mut outliers, mut readmitted, mut total) = (0u64, 0u64, 0u64);
    for track in tracks {
        let mut tracker = Tracker::new(config).map_err(|e| e.to_string())?;
        let estimates: Vec<_> = track.samples.iter().map(|s| tracker.step(s).ok()).collect();
        for e in estimates.iter().flatten() {
            total += 1;
            outliers += u64::from(e.flags & flags::OUTLIER != 0);
            readmitted += u64::from(e.flags & flags::READMITTED != 0);
        }
        pooled.merge(&score_track(
            estimates.iter().map(Option::as_ref),
            &track.references,
            DEFAULT_MIN_SPEED,
        ));
    }
    Ok((
        pooled,
        outliers as f64 / total as f64,
        readmitted as f64 / total as f64,
    ))
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (config, logs) = args
        .split_first()
        .ok_or("usage: yaw_diag CONFIG.toml LOG.csv...")?;
    let base = sideslip_convert::config_file::load(Path::new(config))?;
    let mut tracks = Vec::new();
    for log in logs {
        tracks.extend(read(Path::new(log))?);
    }
    let with = |kind: FilterKind, edit: &dyn Fn(&mut TrackerConfig)| {
        let mut c = base;
        c.filter.kind = kind;
        edit(&mut c);
        c
    };
    let both = |name: &'static str, edit: &dyn Fn(&mut TrackerConfig)| {
        vec![
            (format!("ckf, {name}"), with(FilterKind::Ckf, edit)),
            (format!("imcc-aickf, {name}"), with(FilterKind::ImccAickf, edit)),
        ]
    };
    let mut variants: Vec<(String, TrackerConfig)> = Vec::new();
    if std::env::var("VARIANTS").as_deref() == Ok("zeta") {
        variants.extend(both("Q_ζ × 0.1", &|c| c.filter.augmented.process_noise *= 0.1));
        variants.extend(both("Q_ζ × 10", &|c| c.filter.augmented.process_noise *= 10.0));
        variants.extend(both("P₀_ζ × 0.25", &|c| {
            c.filter.augmented.initial_variance *= 0.25
        }));
        variants.push((
            "imcc-aickf, J = 1".into(),
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.max_iterations = 1
            }),
        ));
    }
    if std::env::var("VARIANTS").as_deref() == Ok("width") {
        for scale in [1.0, 1.5] {
            variants.push((
                format!("imcc-aickf, adaptive c = {scale}"),
                with(FilterKind::ImccAickf, &|c| {
                    c.filter.correntropy.kernel_width = KernelWidth::Adaptive {
                        scale,
                        min_sigma: 1.0,
                    }
                }),
            ));
        }
        variants.push((
            "imcc-aickf, fixed σ = 2".into(),
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.kernel_width = KernelWidth::Fixed { sigma: 2.0 }
            }),
        ));
    }
    if std::env::var("VARIANTS").as_deref() == Ok("tuning") {
        variants.extend(both("R_r × 0.25", &|c| c.filter.measurement_noise[0] *= 0.25));
        variants.extend(both("Q_ζ × 0.1", &|c| c.filter.augmented.process_noise *= 0.1));
        variants.extend(both("Q_ζ × 10", &|c| c.filter.augmented.process_noise *= 10.0));
        variants.extend(both("R_r × 0.04", &|c| c.filter.measurement_noise[0] *= 0.04));
        variants.extend(both("Q_r × 4", &|c| c.filter.process_noise[0] *= 4.0));
        variants.extend(both("Q_r × 0.25", &|c| c.filter.process_noise[0] *= 0.25));
        variants.extend(both("Q_β × 0.1", &|c| c.filter.process_noise[1] *= 0.1));
        variants.extend(both("R_ay × 4", &|c| c.filter.measurement_noise[1] *= 4.0));
        variants.extend(both("augment none", &|c| {
            c.vehicle.augment = sideslip_estimator::Augmentation::None
        }));
        variants.extend(both("linear, augment none", &|c| {
            c.vehicle.augment = sideslip_estimator::Augmentation::None;
            c.vehicle.tyre = sideslip_estimator::TyreModel::Linear;
        }));
        variants.extend(both("linear + scale", &|c| {
            c.vehicle.tyre = sideslip_estimator::TyreModel::Linear
        }));
    }
    let strip_ay = std::env::var("NO_AY").is_ok();
    let tracks: Vec<Track> = if strip_ay {
        tracks
            .into_iter()
            .map(|mut t| {
                t.samples.iter_mut().for_each(|s| s.ay = None);
                t
            })
            .collect()
    } else {
        tracks
    };
    let fixed: Vec<(&str, TrackerConfig)> = vec![
        ("ckf", with(FilterKind::Ckf, &|_| {})),
        ("imcc-aickf (default)", with(FilterKind::ImccAickf, &|_| {})),
        (
            "J = 1",
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.max_iterations = 1
            }),
        ),
        (
            "J = 2",
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.max_iterations = 2
            }),
        ),
        (
            "J = 5",
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.max_iterations = 5
            }),
        ),
        (
            "no inflation (gate ∞)",
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.agreement_gate = 1e300
            }),
        ),
        (
            "no inflation, J = 1",
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.agreement_gate = 1e300;
                c.filter.correntropy.max_iterations = 1;
            }),
        ),
        (
            "gate 0 (cap only)",
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.agreement_gate = 0.0
            }),
        ),
        (
            "gate 25",
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.agreement_gate = 25.0
            }),
        ),
        (
            "no re-admission",
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.readmit_after = 3600.0
            }),
        ),
        (
            "joint kernel",
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.kernel = KernelShape::Joint
            }),
        ),
        (
            "adaptive c = 4",
            with(FilterKind::ImccAickf, &|c| {
                c.filter.correntropy.kernel_width = KernelWidth::Adaptive {
                    scale: 4.0,
                    min_sigma: 1.0,
                }
            }),
        ),
    ];
    if variants.is_empty() {
        variants = fixed.into_iter().map(|(n, c)| (n.to_string(), c)).collect();
    }
    println!("| variant | r (rad/s) | β (rad) | u (m/s) | OUTLIER share | READMITTED share |\n|---|---|---|---|---|---|");
    for (name, config) in variants {
        let (s, o, r) = run(config, &tracks)?;
        println!(
            "| {name} | {:.6} | {:.6} | {:.5} | {:.4} | {:.5} |",
            s.yaw_rate.value().unwrap_or(f64::NAN),
            s.beta.value().unwrap_or(f64::NAN),
            s.speed.value().unwrap_or(f64::NAN),
            o,
            r
        );
    }
    Ok(())
}
