//! The classical in-betweening curves on every window of one split of a dataset:
//! `cargo run --release -p eval --example baselines -- data/cmu/morph [test|train]`.
//!
//! This is how the encoder's interpolation base was chosen (on the training windows; see
//! docs/DECISIONS.md): SLERP, straight lines, and the cubic Hermite curve through the observed
//! velocities with the angles blended between the line and the cubic.

use eval::{cubic_baseline, evaluate, linear_baseline, slerp_baseline, Motion, PositionStats};
use motion_data::{Dataset, Split};

fn main() {
    let mut args = std::env::args().skip(1);
    let Some(dir) = args.next() else {
        eprintln!("usage: baselines DATASET_DIR [test|train]");
        std::process::exit(2);
    };
    let split = match args.next().as_deref() {
        None | Some("test") => Split::Test,
        Some("train") => Split::Train,
        Some(other) => {
            eprintln!("unknown split '{other}': test or train");
            std::process::exit(2);
        }
    };
    let dataset = match Dataset::read(std::path::Path::new(&dir)) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let n = dataset.n_joints();
    let windows_of = |s: Split| -> Vec<usize> {
        (0..dataset.n_windows())
            .filter(|&w| dataset.split_of(w) == s)
            .collect()
    };
    let stats = PositionStats::from_windows(&dataset, &windows_of(Split::Train));
    let windows = windows_of(split);
    println!("{} {split:?} windows of {dir}", windows.len());
    type Curve = Box<dyn Fn(&Motion) -> Motion>;
    let curves: Vec<(String, Curve)> = vec![
        ("slerp".into(), Box::new(move |m| slerp_baseline(m, n))),
        ("linear".into(), Box::new(move |m| linear_baseline(m, n))),
        (
            "cubic root, linear angles".into(),
            Box::new(move |m| cubic_baseline(m, n, 0.0, 1.0)),
        ),
        (
            "cubic root, 1/4 cubic angles".into(),
            Box::new(move |m| cubic_baseline(m, n, 0.25, 1.0)),
        ),
        (
            "cubic root, 1/2 cubic angles".into(),
            Box::new(move |m| cubic_baseline(m, n, 0.5, 1.0)),
        ),
        (
            "cubic root, 3/4 cubic angles".into(),
            Box::new(move |m| cubic_baseline(m, n, 0.75, 1.0)),
        ),
        (
            "cubic".into(),
            Box::new(move |m| cubic_baseline(m, n, 1.0, 1.0)),
        ),
    ];
    for (name, curve) in curves {
        let predictions: Vec<Motion> = windows
            .iter()
            .map(|&w| curve(&Motion::from_dataset(&dataset, w)))
            .collect();
        let m = evaluate(&dataset, &windows, &predictions, &stats, None).expect("evaluate");
        println!(
            "{name:30} loss {:.4}  rotation {:.2} deg  position {:.2} cm  root {:.2} cm  L2Q {:.3}  L2P {:.3}  NPSS {:.4}",
            m.paper_loss, m.rotation_error_deg, m.position_error_cm, m.root_error_cm, m.l2q, m.l2p, m.npss
        );
    }
}
