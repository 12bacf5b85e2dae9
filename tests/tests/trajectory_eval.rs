//! `semlink-cloud eval-trajectory` against `evo` (`pip install evo`) on the
//! same files: ATE (Umeyama-aligned) and per-frame RPE within 1e-4. Skips
//! when evo is not installed; uses the shared TUM ground truth when present,
//! the fixture's otherwise.

mod common;

use std::path::Path;
use std::process::Command;

use common::{bin, fixture, shared_data};

/// The `rmse` line of an evo_ape / evo_rpe run.
fn evo_rmse(tool: &str, gt: &Path, est: &Path, extra: &[&str]) -> Option<f64> {
    let out = Command::new(tool)
        .args(["tum"])
        .arg(gt)
        .arg(est)
        .args(["--t_max_diff", "0.02"])
        .args(extra)
        .env("MPLBACKEND", "Agg")
        .output()
        .ok()?;
    if !out.status.success() {
        panic!("{tool} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .find_map(|l| l.trim().strip_prefix("rmse")?.trim().parse().ok())
}

/// Every third ground-truth pose, 4 ms late, with a deterministic wobble.
fn perturbed(gt: &Path, est: &Path) {
    let text = std::fs::read_to_string(gt).expect("read gt");
    let mut out = String::new();
    for (i, line) in text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .enumerate()
        .filter(|(i, _)| i % 3 == 0)
    {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().expect("number"))
            .collect();
        let w = |k: f64| 0.01 * ((i as f64) * k).sin();
        let (mut qx, mut qy, mut qz, mut qw) =
            (v[4] + w(0.7) * 0.5, v[5] - w(1.3) * 0.5, v[6], v[7]);
        let n = (qx * qx + qy * qy + qz * qz + qw * qw).sqrt();
        (qx, qy, qz, qw) = (qx / n, qy / n, qz / n, qw / n);
        out.push_str(&format!(
            "{:.6} {} {} {} {qx} {qy} {qz} {qw}\n",
            v[0] + 0.004,
            v[1] + w(1.1),
            v[2] + w(2.3),
            v[3] - w(0.9)
        ));
    }
    std::fs::write(est, out).expect("write est");
}

#[test]
fn eval_trajectory_matches_evo() {
    let gt = shared_data("tum_fr1_rpy_head")
        .map(|d| d.join("groundtruth.txt"))
        .unwrap_or_else(|| fixture().join("groundtruth.txt"));
    let work = tempfile::tempdir().expect("tempdir");
    let est = work.path().join("est.txt");
    perturbed(&gt, &est);
    let out = Command::new(bin("semlink-cloud"))
        .args(["eval-trajectory", "--json", "--gt"])
        .arg(&gt)
        .arg("--est")
        .arg(&est)
        .output()
        .expect("run eval-trajectory");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ours: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    for key in ["ate_rmse_m", "rpe_trans_m", "rpe_rot_deg", "matched"] {
        assert!(ours.get(key).is_some(), "missing {key}: {ours}");
    }
    let Some(ape) = evo_rmse("evo_ape", &gt, &est, &["-a"]) else {
        eprintln!("SKIPPED: evo is not installed (pip install evo)");
        return;
    };
    let rpe_t =
        evo_rmse("evo_rpe", &gt, &est, &["--delta", "1", "--delta_unit", "f"]).expect("evo_rpe");
    let rpe_r = evo_rmse(
        "evo_rpe",
        &gt,
        &est,
        &["--delta", "1", "--delta_unit", "f", "-r", "angle_deg"],
    )
    .expect("evo_rpe");
    let get = |k: &str| ours[k].as_f64().expect("number");
    eprintln!("ours {ours}\nevo: ape {ape} rpe {rpe_t} m {rpe_r} deg");
    assert!(
        (get("ate_rmse_m") - ape).abs() < 1e-4,
        "ATE {} vs evo {ape}",
        get("ate_rmse_m")
    );
    assert!(
        (get("rpe_trans_m") - rpe_t).abs() < 1e-4,
        "RPE {} vs evo {rpe_t}",
        get("rpe_trans_m")
    );
    // evo prints 6 decimals of degrees.
    assert!(
        (get("rpe_rot_deg") - rpe_r).abs() < 1e-3,
        "RPE rot {} vs evo {rpe_r}",
        get("rpe_rot_deg")
    );
}
