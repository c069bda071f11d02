//! The experiment reports: the paper's Table 1 and Table 2 with our numbers
//! beside the paper's, the extended table with its CSV, and the defaults
//! sweep (SPEC §6). Every function returns Markdown (or CSV) text; the
//! command writes it to `results/`.

use std::fmt::Write as _;

use super::{CaseResult, Stat, Track};

/// The paper's Table 1: β RMSE of IMCC-AICKF and CKF, contaminated noise.
pub const PAPER_TABLE1: [(Track, f64, f64); 2] = [
    (Track::DoubleLaneChange, 0.00132, 0.00301),
    (Track::Slalom, 0.00156, 0.00352),
];

/// The paper's Table 2: β RMSE with initial R = 0.01·I and 2·I.
pub const PAPER_TABLE2: [(&str, f64, f64); 2] = [("imcc-aickf", 0.001, 0.003), ("ckf", 0.002, 0.081)];

/// `mean ± std` with `digits` decimals.
pub fn stat(s: &Stat, digits: usize) -> String {
    format!("{:.*} ± {:.*}", digits, s.mean, digits, s.std)
}

/// The result labelled `label` for `track` and `noise`, if any.
pub fn find<'a>(results: &'a [CaseResult], track: Track, noise: &str, label: &str) -> Option<&'a CaseResult> {
    results.iter().find(|r| {
        r.case.track == track
            && r.case.noise == noise
            && r.case.label == label
            && r.case.road == sideslip_sim::Road::Dry
    })
}

/// Table 1 and its reference rows. `results` must hold, on the dry road,
/// every robust filter and `ckf` on contaminated and Gaussian noise, and the
/// tuned CKF labelled `ckf-tuned <its R and Q scales>`.
pub fn table1(results: &[CaseResult], seeds: u64, robust: &[&str]) -> Result<String, String> {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Table 1 — β RMSE (rad), contaminated noise\n\n\
         Dry road (μ = 0.9), contaminated Gaussian noise (ε = 0.1, κ = 10) on yaw rate, a_y and speed, \
         {seeds} seeds of 20 s at 100 Hz each; mean ± std over the seeds. Every filter has the default R of SPEC §3.5. \
         Paper values from its Table 1 (CarSim truth; ours is the nonlinear Pacejka single-track of `sim`).\n"
    );
    let _ = writeln!(md, "| manoeuvre | IMCC-AICKF (ours) | CKF (ours) | ratio (ours) | IMCC-AICKF (paper) | CKF (paper) | ratio (paper) |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    for (track, paper_robust, paper_ckf) in PAPER_TABLE1 {
        let ours = find(results, track, "contaminated", "imcc-aickf").ok_or("missing imcc-aickf")?;
        let ckf = find(results, track, "contaminated", "ckf").ok_or("missing ckf")?;
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.2} | {paper_robust} | {paper_ckf} | {:.2} |",
            track.name(),
            stat(&ours.beta, 5),
            stat(&ckf.beta, 5),
            ours.beta.mean / ckf.beta.mean,
            paper_robust / paper_ckf
        );
    }
    let _ = writeln!(
        md,
        "\n## Reference rows\n\n\
         The CKF on Gaussian noise is the floor that model error alone sets; the tuned CKF is the best β RMSE \
         a grid search over R and Q scales finds on the same contaminated data.\n"
    );
    let _ = writeln!(
        md,
        "| manoeuvre | CKF, Gaussian noise | CKF tuned on contaminated | tuned R, Q scale |"
    );
    let _ = writeln!(md, "|---|---|---|---|");
    for track in Track::ALL {
        let floor = find(results, track, "gaussian", "ckf").ok_or("missing ckf gaussian")?;
        let tuned = results
            .iter()
            .find(|r| r.case.track == track && r.case.label.starts_with("ckf-tuned"))
            .ok_or("missing tuned ckf")?;
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} |",
            track.name(),
            stat(&floor.beta, 5),
            stat(&tuned.beta, 5),
            tuned.case.label.trim_start_matches("ckf-tuned ")
        );
    }
    let _ = writeln!(
        md,
        "\n## Share of the outlier damage removed\n\n\
         `share = (CKF_contaminated − F_contaminated) / (CKF_contaminated − CKF_gaussian)` (SPEC §6; goal ≥ 0.9), \
         on β and on r, and the loss on Gaussian noise `F_gaussian / CKF_gaussian − 1` on β (goal ≤ 2 %; \
         negative is a gain). A share is only meaningful where the outliers damage the CKF: the damage \
         `CKF_contaminated / CKF_gaussian − 1` is given first.\n"
    );
    let mut damage = String::from("Outlier damage to the CKF:");
    for track in Track::ALL {
        let rmse = |noise: &str| find(results, track, noise, "ckf").ok_or("missing ckf");
        let (c, g) = (rmse("contaminated")?, rmse("gaussian")?);
        let _ = write!(
            damage,
            " {} β {:+.1} %, r {:+.1} %;",
            track.name(),
            (c.beta.mean / g.beta.mean - 1.0) * 100.0,
            (c.yaw_rate.mean / g.yaw_rate.mean - 1.0) * 100.0
        );
    }
    let _ = writeln!(md, "{}\n", damage.trim_end_matches(';'));
    let _ = writeln!(md, "| filter | DLC β share | DLC r share | DLC Gaussian β loss | slalom β share | slalom r share | slalom Gaussian β loss |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    for label in robust {
        let mut row = format!("| {label} |");
        for track in Track::ALL {
            let get = |noise: &str, label: &str| {
                find(results, track, noise, label).ok_or_else(|| format!("missing {label}"))
            };
            let (ckf_c, ckf_g) = (get("contaminated", "ckf")?, get("gaussian", "ckf")?);
            let (f_c, f_g) = (get("contaminated", label)?, get("gaussian", label)?);
            let share = |c: f64, g: f64, f: f64| (c - f) / (c - g);
            let _ = write!(
                row,
                " {:.2} | {:.2} | {:+.1} % |",
                share(ckf_c.beta.mean, ckf_g.beta.mean, f_c.beta.mean),
                share(ckf_c.yaw_rate.mean, ckf_g.yaw_rate.mean, f_c.yaw_rate.mean),
                (f_g.beta.mean / ckf_g.beta.mean - 1.0) * 100.0
            );
        }
        let _ = writeln!(md, "{row}");
    }
    Ok(md)
}

/// Table 2: β RMSE for initial R = 0.01·I and 2·I. `results` hold cases
/// labelled `<kind> R=<scale>` on contaminated noise.
pub fn table2(results: &[CaseResult], seeds: u64) -> Result<String, String> {
    let defaults = crate::paper_config(sideslip_estimator::FilterKind::ImccAickf).filter;
    let [r, ay, u] = defaults.measurement_noise.map(f64::sqrt);
    let adaptation = if defaults.adaptation.adapt_r {
        "The adaptive filter may move away from R₀; the CKF keeps it."
    } else {
        "R adaptation is off by default (SPEC §4.4), so the IMCC-AICKF keeps R₀ as the CKF does."
    };
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Table 2 — β RMSE (rad) by initial R\n\n\
         Contaminated noise, dry road, {seeds} seeds; R₀ = scale·I for all three channels (the default R of SPEC \
         §3.5 has σ = ({r} rad/s, {ay} m/s², {u} m/s); the sensors' nominal σ are (0.005 rad/s, 0.05 m/s², 0.05 \
         m/s)). {adaptation}\n"
    );
    let _ = writeln!(
        md,
        "| filter | manoeuvre | R₀ = 0.01·I (ours) | R₀ = 2·I (ours) | 0.01·I (paper) | 2·I (paper) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for (kind, paper_small, paper_large) in PAPER_TABLE2 {
        for track in Track::ALL {
            let small =
                find(results, track, "contaminated", &format!("{kind} R=0.01")).ok_or("missing R=0.01")?;
            let large = find(results, track, "contaminated", &format!("{kind} R=2")).ok_or("missing R=2")?;
            let _ = writeln!(
                md,
                "| {kind} | {} | {} | {} | {paper_small} | {paper_large} |",
                track.name(),
                stat(&small.beta, 5),
                stat(&large.beta, 5)
            );
        }
    }
    let ratio = |track| -> Result<f64, String> {
        let ckf = find(results, track, "contaminated", "ckf R=2").ok_or("missing")?;
        let ours = find(results, track, "contaminated", "imcc-aickf R=2").ok_or("missing")?;
        Ok(ckf.beta.mean / ours.beta.mean)
    };
    let _ = writeln!(
        md,
        "\nCKF / IMCC-AICKF at R₀ = 2·I: {:.1}× (double lane change), {:.1}× (slalom); paper 27×.",
        ratio(Track::DoubleLaneChange)?,
        ratio(Track::Slalom)?
    );
    Ok(md)
}

/// The extended table (Markdown) of every case in `results`.
pub fn extended(results: &[CaseResult], seeds: u64) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Extended results\n\n\
         Every filter × manoeuvre × noise × road; RMSE mean ± std over {seeds} seeds; ns per tracker step \
         measured inside the Monte Carlo workers (wall clock, both cores busy — orientation only; \
         `docs/PERFORMANCE.md` has the benchmark). The same data is in `cases.csv`. Rows `rts` and \
         `gauss-newton` are the offline smoothers of the whole run (`sideslip_estimator::smoother`, not causal: \
         every estimate uses the future too), behind the default IMCC-AICKF; their ns/step is smoothing time per \
         sample.\n"
    );
    let _ = writeln!(
        md,
        "| manoeuvre | road | noise | filter | r (rad/s) | β (rad) | u (m/s) | ns/step |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|");
    for r in results {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {:.0} |",
            r.case.track.name(),
            r.case.road,
            r.case.noise,
            r.case.label,
            stat(&r.yaw_rate, 4),
            stat(&r.beta, 5),
            stat(&r.speed, 4),
            r.ns_per_step
        );
    }
    md
}

/// `cases.csv`: one row per case.
pub fn cases_csv(results: &[CaseResult]) -> String {
    let mut csv = String::from(
        "manoeuvre,road,noise,filter,seeds,yaw_rate_rmse_mean,yaw_rate_rmse_std,beta_rmse_mean,beta_rmse_std,speed_rmse_mean,speed_rmse_std,ns_per_step\n",
    );
    for r in results {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{},{:.1}",
            r.case.track.name().replace(' ', "-"),
            r.case.road,
            r.case.noise,
            r.case.label,
            r.seeds,
            r.yaw_rate.mean,
            r.yaw_rate.std,
            r.beta.mean,
            r.beta.std,
            r.speed.mean,
            r.speed.std,
            r.ns_per_step
        );
    }
    csv
}
