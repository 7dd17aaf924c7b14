use super::*;
use crate::synthetic_dataset;
use glam::EulerRot;

fn setup() -> (Dataset, Vec<usize>, PositionStats) {
    let dataset = synthetic_dataset(4, 1);
    let windows: Vec<usize> = (0..dataset.n_windows()).collect();
    let stats = PositionStats::from_windows(&dataset, &windows);
    (dataset, windows, stats)
}

fn truths(dataset: &Dataset, windows: &[usize]) -> Vec<Motion> {
    windows
        .iter()
        .map(|&w| Motion::from_dataset(dataset, w))
        .collect()
}

#[test]
fn identical_motion_has_zero_error() {
    let (dataset, windows, stats) = setup();
    let m = evaluate(
        &dataset,
        &windows,
        &truths(&dataset, &windows),
        &stats,
        None,
    )
    .unwrap();
    assert_eq!(m.paper_loss, 0.0);
    assert!(m.rotation_error_deg < 1e-2, "{}", m.rotation_error_deg);
    assert!(m.position_error_cm < 1e-4 && m.root_error_cm < 1e-4);
    assert!(m.l2q < 1e-5 && m.l2p < 1e-5 && m.npss < 1e-6, "{m:?}");
    assert_eq!(m.penetration_mm, None);
}

#[test]
fn hand_made_errors_have_known_values() {
    let (dataset, windows, stats) = setup();
    let n = dataset.n_joints();
    let mut predictions = truths(&dataset, &windows);
    // Shift the root 1 cm along x in the masked frames: every joint moves 1 cm.
    for p in &mut predictions {
        for f in 10..30 {
            p.root[f * 3] += 0.01;
        }
    }
    let m = evaluate(&dataset, &windows, &predictions, &stats, None).unwrap();
    assert!(
        (m.position_error_cm - 1.0).abs() < 1e-3,
        "{}",
        m.position_error_cm
    );
    assert!((m.root_error_cm - 1.0).abs() < 1e-3, "{}", m.root_error_cm);
    assert_eq!(m.paper_loss, 0.0);
    // Add 0.3 rad to the first Euler angle (yaw) of joint 2 (depth 2): a 0.3 rad geodesic error.
    let mut predictions = truths(&dataset, &windows);
    for p in &mut predictions {
        for f in 10..30 {
            p.euler[(f * n + 2) * 3] += 0.3;
        }
    }
    let m = evaluate(&dataset, &windows, &predictions, &stats, None).unwrap();
    let expected_loss = 0.3 / 3.0 / (n * 3) as f64;
    assert!(
        (m.paper_loss - expected_loss).abs() < 1e-6,
        "{} vs {expected_loss}",
        m.paper_loss
    );
    let expected_deg = 0.3f64.to_degrees() / n as f64;
    assert!(
        (m.rotation_error_deg - expected_deg).abs() < 1e-2,
        "{}",
        m.rotation_error_deg
    );
    assert!(m.l2q > 0.0 && m.npss >= 0.0);
}

#[test]
fn slerp_baseline_is_exact_on_a_slerp() {
    let (mut dataset, _, _) = setup();
    let n = dataset.n_joints();
    // Make window 0 a slerp between frames 9 and 30 (and a linear root).
    let size = WINDOW * n * 3;
    let a: Vec<Quat> = (0..n)
        .map(|j| Quat::from_euler(EulerRot::YXZ, 0.2 * j as f32, 0.1, -0.3))
        .collect();
    let b: Vec<Quat> = (0..n)
        .map(|j| Quat::from_euler(EulerRot::YXZ, -0.4, 0.3 * j as f32, 0.5))
        .collect();
    for f in 0..WINDOW {
        let t = (f as f32 - 9.0) / 21.0;
        for j in 0..n {
            let (y, x, z) = a[j].slerp(b[j], t.clamp(0.0, 1.0)).to_euler(EulerRot::YXZ);
            dataset.euler[(f * n + j) * 3..(f * n + j) * 3 + 3].copy_from_slice(&[y, x, z]);
        }
        let r = Vec3::new(0.0, 1.0, 0.0).lerp(Vec3::new(1.0, 1.0, 0.5), t.clamp(0.0, 1.0));
        dataset.root[f * 3..f * 3 + 3].copy_from_slice(&r.to_array());
    }
    let _ = size;
    let truth = Motion::from_dataset(&dataset, 0);
    let baseline = slerp_baseline(&truth, n);
    for (p, t) in baseline.euler.iter().zip(&truth.euler) {
        assert!((p - t).abs() < 1e-4, "{p} vs {t}");
    }
    for (p, t) in baseline.root.iter().zip(&truth.root) {
        assert!((p - t).abs() < 1e-5);
    }
    let windows = vec![0];
    let stats = PositionStats::from_windows(&dataset, &windows);
    let m = evaluate(&dataset, &windows, &[baseline], &stats, None).unwrap();
    assert!(m.paper_loss < 1e-5 && m.position_error_cm < 1e-3, "{m:?}");
}

#[test]
fn baseline_is_wrong_on_real_curves() {
    let (dataset, windows, stats) = setup();
    let n = dataset.n_joints();
    let baseline: Vec<Motion> = truths(&dataset, &windows)
        .iter()
        .map(|t| slerp_baseline(t, n))
        .collect();
    let m = evaluate(&dataset, &windows, &baseline, &stats, None).unwrap();
    assert!(m.paper_loss > 1e-3 && m.position_error_cm > 0.1, "{m:?}");
}

/// A meter that reads only the character: 2 mm for the first, 4 mm for the second, ...
struct PerCharacter;
impl PenetrationMeter for PerCharacter {
    fn penetration_m(&self, character_idx: usize, _: &[Quat], _: &[Vec3]) -> f32 {
        0.002 * (character_idx + 1) as f32
    }
}

#[test]
fn penetration_hook_and_mismatch() {
    let (dataset, windows, stats) = setup();
    let m = evaluate(
        &dataset,
        &windows,
        &truths(&dataset, &windows),
        &stats,
        Some(&PerCharacter),
    )
    .unwrap();
    // Every window has the same number of masked frames: the mean is the windows' mean.
    let expected_mm = windows
        .iter()
        .map(|&w| 2.0 * (dataset.character[w] + 1) as f64)
        .sum::<f64>()
        / windows.len() as f64;
    assert!(
        windows
            .iter()
            .any(|&w| dataset.character[w] != dataset.character[windows[0]]),
        "the windows span two characters"
    );
    assert!(
        (m.penetration_mm.unwrap() - expected_mm).abs() < 1e-4,
        "{:?} against {expected_mm}",
        m.penetration_mm
    );
    assert_eq!(m.penetration_share, Some(1.0));
    let err = evaluate(&dataset, &windows[..1], &[], &stats, None).unwrap_err();
    assert!(err.to_string().contains("1 windows but 0 predictions"));
    let bad = Motion {
        euler: vec![0.0; 3],
        root: vec![],
    };
    assert!(evaluate(&dataset, &windows[..1], &[bad], &stats, None).is_err());
}

#[test]
fn tables_are_written() {
    use crate::{write_tables, MeanStd, Summary, SummaryRow};
    let dir = tempfile::tempdir().unwrap();
    let summary = Summary {
        dataset: "synthetic".into(),
        protocol: "test".into(),
        rows: vec![SummaryRow {
            name: "One-token".into(),
            loss: MeanStd::of(&[1.0, 2.0, 3.0]),
            ..SummaryRow::default()
        }],
        notes: vec!["A note.".into()],
    };
    assert_eq!(summary.rows[0].loss.std, 1.0);
    let paths = write_tables(dir.path(), "ablation", &summary).unwrap();
    assert_eq!(paths.len(), 3);
    let md = std::fs::read_to_string(&paths[0]).unwrap();
    assert!(md.contains("| One-token | 2.0000 ± 1.0000 |"), "{md}");
}

#[test]
fn linear_and_cubic_baselines_follow_their_curves() {
    let n = 2;
    let width = n * 3;
    // Values moving at constant speed: both curves reproduce them exactly.
    let steady = Motion {
        euler: (0..WINDOW * width)
            .map(|i| 0.01 * (i / width) as f32 * (1 + i % width) as f32)
            .collect(),
        root: (0..WINDOW * 3)
            .map(|i| 0.03 * (i / 3) as f32 - 0.2 * (i % 3) as f32)
            .collect(),
    };
    for curve in [
        linear_baseline(&steady, n),
        cubic_baseline(&steady, n, 0.5, 1.0),
        cubic_baseline(&steady, n, 1.0, 1.0),
    ] {
        for (a, b) in curve.euler.iter().zip(&steady.euler) {
            assert!((a - b).abs() < 1e-5);
        }
        for (a, b) in curve.root.iter().zip(&steady.root) {
            assert!((a - b).abs() < 1e-5);
        }
    }
    // Accelerating values (a parabola in time): the cubic, which knows the end velocities, is
    // closer than the straight line; share 0 is the straight line; observed frames are copied.
    let parabola = |scale: f32, len: usize, w: usize| -> Vec<f32> {
        (0..len)
            .map(|i| scale * ((i / w) as f32 / 10.0).powi(2) * (1 + i % w) as f32)
            .collect()
    };
    let accelerating = Motion {
        euler: parabola(0.3, WINDOW * width, width),
        root: parabola(0.5, WINDOW * 3, 3),
    };
    let error = |m: &Motion| -> f32 {
        m.root
            .iter()
            .zip(&accelerating.root)
            .chain(m.euler.iter().zip(&accelerating.euler))
            .map(|(a, b)| (a - b).abs())
            .sum()
    };
    let linear = linear_baseline(&accelerating, n);
    let cubic = cubic_baseline(&accelerating, n, 1.0, 1.0);
    assert!(
        error(&cubic) < 0.2 * error(&linear),
        "{} vs {}",
        error(&cubic),
        error(&linear)
    );
    assert_eq!(cubic_baseline(&accelerating, n, 0.0, 0.0), linear);
    assert_eq!(cubic.euler[..10 * width], accelerating.euler[..10 * width]);
    assert_eq!(cubic.root[30 * 3..], accelerating.root[30 * 3..]);
}
