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

    for name in ["table1.md", "table2.md", "extended.md", "sweep.md"] {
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
    // 9 filters × 2 manoeuvres × 2 noises on the dry road.
    assert_eq!(rows, 36);

    for name in ["fig2_dlc.png", "fig3_slalom.png"] {
        let bytes = std::fs::read(dir.join(name)).expect("figure written");
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{name} is a PNG");
        assert!(bytes.len() > 50_000, "{name} has content ({} bytes)", bytes.len());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
