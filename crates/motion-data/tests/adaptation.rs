//! The adaptation never leaves a frame deeper in the body than it found it: where the smoothed
//! corrections of neighbouring frames push a pose further in (legs crossed through each other),
//! the frame keeps its own correction or its pose as it came.

use glam::Quat;
use motion_data::{BodyHulls, Clip, CollisionConfig};

mod common;
use common::character;

/// Legs swinging across each other: both thighs turned towards the other (the left one a little
/// forward), deepest in the middle of the clip.
fn crossing_legs(character: &makehuman::Character, depth: f32) -> Clip {
    let skeleton = &character.skeleton;
    let (thigh_l, thigh_r) = (
        skeleton.find("thigh_l").unwrap(),
        skeleton.find("thigh_r").unwrap(),
    );
    let n = 40;
    let rotations = (0..n)
        .map(|f| {
            let t = (std::f32::consts::PI * f as f32 / (n - 1) as f32).sin();
            let mut frame = vec![Quat::IDENTITY; skeleton.len()];
            frame[thigh_l] = Quat::from_rotation_z(-depth * t) * Quat::from_rotation_x(-0.1 * t);
            frame[thigh_r] = Quat::from_rotation_z(0.5 * depth * t);
            frame
        })
        .collect();
    Clip {
        fps: 30.0,
        rotations,
        root_positions: vec![skeleton.joints()[0].rest_position; n],
    }
}

#[test]
fn no_frame_is_left_deeper_than_it_came() {
    let config = CollisionConfig::default();
    for name in ["heavy", "slim", "stout"] {
        let body = character(name);
        let hulls = BodyHulls::new(&body, &config);
        for depth in [0.4f32, 0.7, 1.0] {
            let clip = crossing_legs(&body, depth);
            let (adapted, stats) = hulls.adapt(&clip, &config);
            let mut deepest_before = 0.0f32;
            for f in 0..clip.n_frames() {
                let before = hulls.max_penetration(&clip.rotations[f], clip.root_positions[f]);
                let after = hulls.max_penetration(&adapted.rotations[f], adapted.root_positions[f]);
                deepest_before = deepest_before.max(before);
                assert!(
                    after <= before.max(contract::PENETRATION_THRESHOLD_M) + 1e-6,
                    "{name}, crossing {depth} rad, frame {f}: {:.1} mm after, {:.1} mm before",
                    after * 1e3,
                    before * 1e3
                );
            }
            assert!(stats.max_penetration_after_m <= stats.max_penetration_before_m.max(1e-3));
            assert!(
                deepest_before > 0.01,
                "{name} {depth}: the legs do not cross ({deepest_before})"
            );
        }
    }
}
