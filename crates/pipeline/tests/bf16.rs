//! bf16 products against fp32 on a trained model (its own test binary: the precision is the
//! process's). Needs AMX bf16; on a machine without it the test says so and checks the fallback.

use std::path::Path;

use contract::WINDOW;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

#[test]
fn bf16_predictions_of_the_shipped_model_stay_within_a_hundredth_of_a_radian_of_fp32() {
    let model =
        model::Model::load(&root().join("models/one-radius"), &candle_core::Device::Cpu).unwrap();
    let body =
        pipeline::predict::load_body(&root().join("fixtures/characters/heavy.glb"), None, None)
            .unwrap();
    // 64 real windows (a batch large enough for the products to leave the batch-1 kernel), from
    // two embedded CMU takes retargeted to heavy.
    let mut windows = Vec::new();
    for take in ["006_14", "005_02"] {
        let path = root().join(format!("fixtures/mocap/cmu/{take}.bvh.gz"));
        let clip = pipeline::predict::load_clip(&path, None, &body, motion_data::DataProtocol::V1)
            .unwrap();
        let angles = motion_data::to_euler_unwrapped(&clip);
        for start in (0..clip.n_frames() - WINDOW).step_by(2).take(32) {
            let root: Vec<f32> = clip.root_positions[start..start + WINDOW]
                .iter()
                .flat_map(|p| p.to_array())
                .collect();
            windows.push((motion_data::window_euler(&angles, start), root));
        }
    }
    assert_eq!(windows.len(), 64);
    let (lengths, radii) = (body.morphology.bone_lengths(), body.morphology.radii());
    let samples: Vec<tokens::Sample> = windows
        .iter()
        .map(|(euler, root)| tokens::Sample {
            euler,
            root,
            bone_lengths_m: &lengths,
            radii_m: &radii,
        })
        .collect();

    assert_eq!(
        kernels::set_precision(kernels::Precision::Fp32),
        kernels::Precision::Fp32
    );
    let fp32 = model.predict(&samples).unwrap();
    let effective = kernels::set_precision(kernels::Precision::Bf16);
    let bf16 = model.predict(&samples).unwrap();
    kernels::set_precision(kernels::Precision::Fp32);
    if !kernels::bf16_available() {
        eprintln!("no AMX bf16 here: bf16 falls back to fp32, which must then agree exactly");
        assert_eq!(effective, kernels::Precision::Fp32);
    } else {
        assert_eq!(effective, kernels::Precision::Bf16);
    }
    let (mut worst, mut sum, mut count) = (0.0f32, 0.0f64, 0usize);
    for (a, b) in fp32.iter().zip(&bf16) {
        for (x, y) in a.euler.iter().zip(&b.euler) {
            let d = (x - y).abs();
            worst = worst.max(d);
            sum += d as f64;
            count += 1;
        }
    }
    eprintln!(
        "bf16 against fp32 over 64 windows: largest Euler difference {worst:.2e} rad, mean {:.2e}",
        sum / count as f64
    );
    assert!(worst < 1e-2, "largest difference {worst} rad");
    if kernels::bf16_available() {
        // The products really ran in bf16 (a difference exists), yet small.
        assert!(worst > 0.0, "bf16 gave fp32's predictions bit for bit");
    } else {
        assert_eq!(worst, 0.0);
    }
}
