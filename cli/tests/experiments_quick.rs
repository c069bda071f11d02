//! `sideslip experiments --quick` runs end to end and writes every result
//! file, with finite numbers and the reference rows present.

use std::path::Path;
use std::process::Command;

fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn quick_experiments_write_sane_results() {
    let dir = std::env::temp_dir().join(format!("sideslip-experiments-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let status = Command::new(env!("CARGO_BIN_EXE_sideslip"))
        .args(["experiments", "--quick", "--out"])
        .arg(&dir)
        .status()
        .expect("the sideslip binary runs");
    assert!(status.success(), "experiments --quick failed: {status}");

    for name in [
        "table1.md",
        "table2.md",
        "extended.md",
        "sweep.md",
        "reidentification.md",
        "own_model.md",
        "dry_limit.md",
    ] {
        let text = read(&dir, name);
        let lower = text.to_lowercase();
        assert!(
            !lower.contains("nan") && !lower.contains("inf "),
            "{name} has a non-finite number:\n{text}"
        );
    }
    let table1 = read(&dir, "table1.md");
    for row in [
        "| double lane change |",
        "| slalom |",
        "CKF, Gaussian noise",
        "| imcc-aickf |",
        "| mcc-ckf |",
    ] {
        assert!(table1.contains(row), "table1.md lacks {row}");
    }
    assert!(
        table1.contains("0.00132") && table1.contains("0.00352"),
        "the paper's numbers are beside ours"
    );
    let table2 = read(&dir, "table2.md");
    assert!(table2.contains("| ckf |") && table2.contains("| imcc-aickf |"));
    assert!(read(&dir, "sweep.md").contains("| default | defaults |"));
    let dry_limit = read(&dir, "dry_limit.md");
    for row in [
        "Made by `sideslip experiments --quick`",
        "| double-lane-change 100 km/h | default R | ckf |",
        "| constant-radius 65 km/h |",
        "## The target",
    ] {
        assert!(dry_limit.contains(row), "dry_limit.md lacks {row}");
    }

    let csv = read(&dir, "cases.csv");
    let mut rows = 0;
    for line in csv.lines().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), 12, "{line}");
        for value in &fields[5..] {
            let v: f64 = value.parse().unwrap_or_else(|_| panic!("not a number in {line}"));
            assert!(v.is_finite() && v >= 0.0, "{line}");
        }
        rows += 1;
    }
    // (9 filters + 2 smoothers) × 2 manoeuvres × 2 noises on the dry road.
    assert_eq!(rows, 44);

    // On the double lane change, Gaussian and contaminated: the RTS smoother
    // beats every causal filter's β and the smoothers beat every causal
    // filter's speed (Gauss–Newton its yaw rate too); the Gauss–Newton smoother's β is within
    // 1 % of the best causal one (β is bounded by the linear tyre model's
    // error against the Pacejka truth, which smoothing cannot remove; see
    // reidentification.md for what does).
    let rmse = |noise: &str, label: &str, column: usize| -> f64 {
        csv.lines()
            .map(|l| l.split(',').collect::<Vec<_>>())
            .find(|f| f[0] == "double-lane-change" && f[2] == noise && f[3] == label)
            .unwrap_or_else(|| panic!("no row {noise} {label}"))[column]
            .parse()
            .expect("a number")
    };
    let causal = [
        "ckf",
        "srckf",
        "mcc-ckf",
        "imcc-ckf",
        "aickf",
        "imcc-aickf",
        "imcc-aickf-sqrt",
        "ekf",
        "ukf",
    ];
    let (yaw_rate, beta, speed) = (5, 7, 9);
    for noise in ["gaussian", "contaminated"] {
        let best = |column| {
            causal
                .iter()
                .map(|k| rmse(noise, k, column))
                .fold(f64::INFINITY, f64::min)
        };
        let rts = rmse(noise, "rts", beta);
        assert!(
            rts < best(beta),
            "{noise}: rts β {rts} vs best causal {}",
            best(beta)
        );
        let gn = rmse(noise, "gauss-newton", beta);
        assert!(
            gn < 1.01 * best(beta),
            "{noise}: gauss-newton β {gn} vs best causal {}",
            best(beta)
        );
        // Speed from both smoothers, yaw rate from Gauss–Newton (the RTS
        // inherits the IMCC-AICKF's adapted R and stays above the MCC-CKF on r).
        for (smoother, column) in [
            ("rts", speed),
            ("gauss-newton", speed),
            ("gauss-newton", yaw_rate),
        ] {
            let smoothed = rmse(noise, smoother, column);
            assert!(
                smoothed < best(column),
                "{noise}: {smoother} column {column}: {smoothed}"
            );
        }
    }
    let extended = read(&dir, "extended.md");
    assert!(extended.contains("| rts |") && extended.contains("| gauss-newton |"));

    let reidentification = read(&dir, "reidentification.md");
    for track in ["double lane change", "slalom"] {
        for scale in ["0.7", "1.3"] {
            assert!(
                reidentification.contains(&format!("| {track} | contaminated | {scale} |")),
                "reidentification.md lacks {track} {scale}"
            );
        }
    }

    let own_model = read(&dir, "own_model.md");
    for row in [
        "| 1 | R = sensor σ² | double lane change | contaminated |",
        "| 0.01 | defaults | slalom | gaussian |",
    ] {
        assert!(own_model.contains(row), "own_model.md lacks {row}");
    }

    for name in ["fig2_dlc.png", "fig3_slalom.png"] {
        let bytes = std::fs::read(dir.join(name)).expect("figure written");
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{name} is a PNG");
        assert!(bytes.len() > 50_000, "{name} has content ({} bytes)", bytes.len());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
