use super::*;

const J: usize = 4;

use crate::synthetic::OwnedWindow as Owned;

fn stats(owned: &[Owned]) -> Normalisation {
    let samples: Vec<Sample> = owned.iter().map(Owned::sample).collect();
    Normalisation::from_samples(&samples).unwrap()
}

fn check_shape(design: TokenDesign, radius: bool, expected: (usize, usize, usize, usize)) {
    let owned = [
        Owned::smooth(0, J),
        Owned::smooth(1, J),
        Owned::smooth(2, J),
    ];
    let norm = stats(&owned);
    let config = TokenConfig { design, radius };
    let samples: Vec<Sample> = owned.iter().map(Owned::sample).collect();
    let batch = make_batch(config, &norm, &samples).unwrap();
    let (frame_width, n_morph, morph_width, n_tokens) = expected;
    assert_eq!(batch.frame_width(), frame_width, "{config:?}");
    assert_eq!(batch.n_morph_tokens(), n_morph, "{config:?}");
    assert_eq!(batch.morph_width(), morph_width, "{config:?}");
    assert_eq!(config.n_tokens(J), n_tokens, "{config:?}");
    assert_eq!(batch.frames.len(), 3 * WINDOW * frame_width);
    assert_eq!(batch.morph.len(), 3 * n_morph * morph_width);
    assert_eq!(batch.targets.len(), 3 * WINDOW * (3 * J + 3));
    assert_eq!(batch.layout.type_ids.len(), n_tokens);
    assert_eq!(batch.layout.position_ids.len(), n_tokens);
    assert_eq!(batch.layout.masked.iter().filter(|&&m| m).count(), 20);
}

#[test]
fn shapes_of_every_design() {
    let d = 3 * J + 3;
    check_shape(TokenDesign::One, true, (d, 1, 2 * J, WINDOW + 1));
    check_shape(TokenDesign::One, false, (d, 1, J, WINDOW + 1));
    check_shape(TokenDesign::Bone, true, (d, J, 2, WINDOW + J));
    check_shape(TokenDesign::Bone, false, (d, J, 1, WINDOW + J));
    check_shape(TokenDesign::TimeBone, true, (d + 2 * J, 0, 0, WINDOW));
    check_shape(TokenDesign::TimeBone, false, (d + J, 0, 0, WINDOW));
}

#[test]
fn no_radius_removes_radii_rather_than_zeroing() {
    let owned = [Owned::smooth(0, J), Owned::smooth(1, J)];
    let norm = stats(&owned);
    let samples: Vec<Sample> = owned.iter().map(Owned::sample).collect();
    for design in TokenDesign::ALL {
        let with = make_batch(
            TokenConfig {
                design,
                radius: true,
            },
            &norm,
            &samples,
        )
        .unwrap();
        let without = make_batch(
            TokenConfig {
                design,
                radius: false,
            },
            &norm,
            &samples,
        )
        .unwrap();
        assert!(
            with.frames.len() + with.morph.len() > without.frames.len() + without.morph.len(),
            "{design}: no-radius input must be narrower"
        );
        // The lengths are the same values in both; the radii are simply absent.
        if design == TokenDesign::One {
            assert_eq!(&with.morph[..J], &without.morph[..J]);
        }
        if design == TokenDesign::Bone {
            let lengths_with: Vec<f32> = with.morph.iter().step_by(2).copied().collect();
            assert_eq!(lengths_with, without.morph);
        }
    }
}

#[test]
fn masked_frame_values_never_leave_the_crate() {
    let owned = [Owned::smooth(5, J)];
    let norm = stats(&[Owned::smooth(0, J), Owned::smooth(1, J)]);
    let mut changed = Owned::smooth(5, J);
    for frame in FIRST_MASKED..END_MASKED {
        for v in &mut changed.euler[frame * J * 3..(frame + 1) * J * 3] {
            *v += 3.0;
        }
        changed.root[frame * 3] += 5.0;
    }
    for config in TokenConfig::all() {
        let a = make_batch(config, &norm, &[owned[0].sample()]).unwrap();
        let b = make_batch(config, &norm, &[changed.sample()]).unwrap();
        assert_eq!(a.frames, b.frames, "{config:?}");
        assert_eq!(a.morph, b.morph, "{config:?}");
        assert_ne!(a.targets, b.targets, "the targets do see the masked frames");
        let width = a.frame_width();
        for frame in FIRST_MASKED..END_MASKED {
            let motion = &a.frames[frame * width..frame * width + 3 * J + 3];
            assert!(motion.iter().all(|&v| v == 0.0));
        }
    }
}

#[test]
fn root_is_relative_to_frame_nine_and_round_trips() {
    let owned = Owned::smooth(3, J);
    let values = owned.sample().frame_values();
    let d = 3 * J + 3;
    assert_eq!(
        &values[LAST_OBSERVED * d + 3 * J..(LAST_OBSERVED + 1) * d],
        &[0.0; 3]
    );
    let (euler, root) = frame_values_to_motion(&values, J, owned.sample().root_anchor());
    assert_eq!(euler, owned.euler);
    for (a, b) in root.iter().zip(&owned.root) {
        assert!((a - b).abs() < 1e-6);
    }
}

#[test]
fn normalisation_centres_training_data() {
    let owned = [
        Owned::smooth(0, J),
        Owned::smooth(1, J),
        Owned::smooth(2, J),
    ];
    let norm = stats(&owned);
    let samples: Vec<Sample> = owned.iter().map(Owned::sample).collect();
    let config = TokenConfig {
        design: TokenDesign::One,
        radius: true,
    };
    let batch = make_batch(config, &norm, &samples).unwrap();
    let d = 3 * J + 3;
    for channel in 0..3 * J {
        let mean: f32 =
            batch.targets.iter().skip(channel).step_by(d).sum::<f32>() / (3 * WINDOW) as f32;
        assert!(mean.abs() < 1e-4, "channel {channel}: mean {mean}");
    }
    let mut raw = batch.targets[..d].to_vec();
    norm.denormalise_frames(&mut raw);
    let expected = samples[0].frame_values();
    for (a, b) in raw.iter().zip(&expected[..d]) {
        assert!((a - b).abs() < 1e-4);
    }
}

#[test]
fn mismatched_samples_are_errors() {
    let norm = stats(&[Owned::smooth(0, J)]);
    let mut short = Owned::smooth(0, J);
    short.lengths.pop();
    let config = TokenConfig {
        design: TokenDesign::Bone,
        radius: false,
    };
    let err = make_batch(config, &norm, &[short.sample()]).unwrap_err();
    assert!(err.to_string().contains("expected 4 joints"), "{err}");
    assert!(Normalisation::from_samples(&[]).is_err());
}

#[test]
fn loss_weights_follow_depth() {
    let weights = loss_weights(&[0, 1, 2]);
    assert_eq!(
        weights,
        vec![
            1.0,
            1.0,
            1.0,
            0.5,
            0.5,
            0.5,
            1.0 / 3.0,
            1.0 / 3.0,
            1.0 / 3.0,
            1.0,
            1.0,
            1.0
        ]
    );
}

#[test]
fn design_names_round_trip() {
    for design in TokenDesign::ALL {
        assert_eq!(design.name().parse::<TokenDesign>().unwrap(), design);
        let json = serde_json::to_string(&design).unwrap();
        assert_eq!(json, format!("\"{}\"", design.name()));
    }
    assert!("two".parse::<TokenDesign>().is_err());
}

#[test]
fn radius_over_length_divides_each_radius_by_its_bone_and_is_kept_in_the_config() {
    let mut owned = [
        Owned::smooth(0, J),
        Owned::smooth(1, J),
        Owned::smooth(2, J),
    ];
    // A zero-length bone is divided by the floor, not by zero.
    owned[2].lengths[0] = 0.0;
    let samples: Vec<Sample> = owned.iter().map(Owned::sample).collect();
    let values = samples[1].morph_values_as(RadiusInput::OverLength);
    assert_eq!(&values[..J], &owned[1].lengths[..]);
    for j in 0..J {
        assert_eq!(
            values[J + j],
            owned[1].radii[j] / owned[1].lengths[j],
            "joint {j}"
        );
    }
    let floored = samples[2].morph_values_as(RadiusInput::OverLength);
    assert_eq!(floored[J], owned[2].radii[0] / RadiusInput::MIN_LENGTH_M);
    assert_eq!(
        samples[1].morph_values(),
        samples[1].morph_values_as(RadiusInput::Absolute)
    );

    let absolute = Normalisation::from_samples(&samples).unwrap();
    let ratio = Normalisation::from_samples_with(&samples, RadiusInput::OverLength).unwrap();
    // The lengths' statistics are shared; the radii's are the ratios'.
    assert_eq!(absolute.morph_mean[..J], ratio.morph_mean[..J]);
    let mean0: f32 = samples
        .iter()
        .map(|s| s.morph_values_as(RadiusInput::OverLength)[J])
        .sum::<f32>()
        / 3.0;
    assert!((ratio.morph_mean[J] - mean0).abs() < 1e-4 * mean0.abs().max(1.0));
    assert_ne!(absolute.morph_mean[J], ratio.morph_mean[J]);

    // make_batch reads the measure from the statistics: the radius values of the One token are
    // the standardised ratios.
    let config = TokenConfig {
        design: TokenDesign::One,
        radius: true,
    };
    let batch = make_batch(config, &ratio, &samples[1..2]).unwrap();
    let r0 = (values[J] - ratio.morph_mean[J]) / ratio.morph_std[J];
    assert!(
        (batch.morph[J] - r0).abs() < 1e-5,
        "{} against {r0}",
        batch.morph[J]
    );

    // Written configs keep the paper's measure implicit and read the other back.
    let text = serde_json::to_string(&absolute).unwrap();
    assert!(!text.contains("radius_input"), "{text}");
    let back: Normalisation = serde_json::from_str(&text).unwrap();
    assert_eq!(back.radius_input, RadiusInput::Absolute);
    let text = serde_json::to_string(&ratio).unwrap();
    assert!(text.contains("\"radius_input\":\"over-length\""), "{text}");
    assert_eq!(serde_json::from_str::<Normalisation>(&text).unwrap(), ratio);
}

/// `owned` turned by `angle` radians about the vertical through the world's origin: the root's
/// yaw (its first Euler angle) and the root's positions.
fn turned_about_vertical(owned: &Owned, angle: f32) -> Owned {
    let about = glam::Quat::from_rotation_y(angle);
    let mut turned = owned.clone();
    for frame in 0..WINDOW {
        let hips = frame * J * 3;
        turned.euler[hips] += angle;
        // The yaw channel is the world turn: Ry(angle) * R(y, x, z) = R(y + angle, x, z).
        let before = contract::euler_to_quat(&owned.euler[hips..hips + 3]);
        let after = contract::euler_to_quat(&turned.euler[hips..hips + 3]);
        assert!((about * before).dot(after).abs() > 1.0 - 1e-6);
        let p = glam::Vec3::from_slice(&owned.root[frame * 3..frame * 3 + 3]);
        turned.root[frame * 3..frame * 3 + 3].copy_from_slice(&(about * p).to_array());
    }
    turned
}

#[test]
fn the_heading_frame_does_not_see_a_turn_about_the_vertical_and_turns_back() {
    let owned = Owned::smooth(4, J);
    let d = 3 * J + 3;
    let own = owned.sample().frame_values_in(Framing::Heading);
    assert!(
        own[LAST_OBSERVED * d].abs() < 1e-6,
        "the root's yaw is 0 at the last observed frame"
    );
    // Only the root's yaw and its translation change; every other angle is the world frame's.
    let world = owned.sample().frame_values();
    for (i, (a, b)) in own.iter().zip(&world).enumerate() {
        let channel = i % d;
        if channel != 0 && channel < 3 * J {
            assert_eq!(a, b, "channel {channel}");
        }
    }
    for angle in [0.6f32, -2.5, 3.0, 7.0] {
        let turned = turned_about_vertical(&owned, angle);
        assert_ne!(
            turned.sample().frame_values(),
            world,
            "the world frame sees it"
        );
        let values = turned.sample().frame_values_in(Framing::Heading);
        for (i, (a, b)) in values.iter().zip(&own).enumerate() {
            assert!(
                (a - b).abs() < 1e-5,
                "turned {angle}: value {i}: {a} against {b}"
            );
        }
        let sample = turned.sample();
        let (euler, root) = frame_values_to_motion_turned(
            &values,
            J,
            sample.root_anchor(),
            sample.heading_in(Framing::Heading),
        );
        for (a, b) in euler.iter().zip(&turned.euler) {
            assert!((a - b).abs() < 1e-5);
        }
        for (a, b) in root.iter().zip(&turned.root) {
            assert!((a - b).abs() < 1e-5);
        }
    }
}

#[test]
fn the_framing_is_kept_in_the_statistics_and_decides_the_batch() {
    let owned = [
        Owned::smooth(0, J),
        turned_about_vertical(&Owned::smooth(1, J), 1.2),
        turned_about_vertical(&Owned::smooth(2, J), -2.0),
    ];
    let samples: Vec<Sample> = owned.iter().map(Owned::sample).collect();
    let world = Normalisation::from_samples(&samples).unwrap();
    let heading =
        Normalisation::from_samples_framed(&samples, RadiusInput::Absolute, Framing::Heading)
            .unwrap();
    assert_eq!(world.framing, Framing::World);
    assert_eq!(heading.framing, Framing::Heading);
    assert_ne!(world.frame_mean[0], heading.frame_mean[0]);
    // A checkpoint written before the option reads as the world frame, and the option survives.
    let text = serde_json::to_string(&world).unwrap();
    assert!(!text.contains("framing"));
    assert_eq!(serde_json::from_str::<Normalisation>(&text).unwrap(), world);
    let text = serde_json::to_string(&heading).unwrap();
    assert_eq!(
        serde_json::from_str::<Normalisation>(&text).unwrap(),
        heading
    );

    let config = TokenConfig {
        design: TokenDesign::One,
        radius: true,
    };
    let in_world = make_batch(config, &world, &samples).unwrap();
    let in_heading = make_batch(config, &heading, &samples).unwrap();
    assert_eq!(in_world.headings, vec![0.0; 3]);
    let expected: Vec<f32> = samples.iter().map(Sample::heading).collect();
    assert_eq!(in_heading.headings, expected);
    assert_ne!(in_world.frames, in_heading.frames);
}

#[test]
fn the_angle_floor_raises_only_the_angle_spreads_below_it() {
    let owned = [
        Owned::smooth(0, J),
        Owned::smooth(1, J),
        Owned::smooth(2, J),
    ];
    let measured = stats(&owned);
    let angles = 3 * J;
    let floor = 0.2875;
    assert!(
        measured.frame_std[..angles].iter().any(|&s| s < floor)
            && measured.frame_std[..angles].iter().any(|&s| s > floor),
        "the test needs spreads on both sides of the floor: {:?}",
        measured.frame_std
    );
    let floored = measured.clone().with_angle_floor(floor);
    for (i, (a, b)) in floored
        .frame_std
        .iter()
        .zip(&measured.frame_std)
        .enumerate()
    {
        let want = if i < angles { b.max(floor) } else { *b };
        assert_eq!(*a, want, "channel {i}");
    }
    assert_eq!(floored.frame_mean, measured.frame_mean);
    assert_eq!(floored.morph_std, measured.morph_std);
    assert_eq!(measured.clone().with_angle_floor(0.0), measured);
    // What reaches the encoder on a narrow channel shrinks by its spread over the floor.
    let samples: Vec<Sample> = owned.iter().map(Owned::sample).collect();
    let config = TokenConfig {
        design: TokenDesign::One,
        radius: true,
    };
    let narrow = (0..angles)
        .find(|&i| measured.frame_std[i] < floor)
        .unwrap();
    let as_measured = make_batch(config, &measured, &samples).unwrap();
    let with_floor = make_batch(config, &floored, &samples).unwrap();
    let width = as_measured.frame_width();
    let (a, b) = (as_measured.frames[narrow], with_floor.frames[narrow]);
    assert!(
        (b - a * measured.frame_std[narrow] / floor).abs() < 1e-5,
        "{a} {b}"
    );
    assert_eq!(as_measured.frames[width - 1], with_floor.frames[width - 1]);
}
