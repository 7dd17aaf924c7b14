//! A small deterministic synthetic dataset, for tests and smoke runs of the commands: a five-joint
//! chain, two characters of different build, smooth periodic motion whose amplitude depends on
//! the character's radii (so radius is informative).

use motion_data::{CharacterInfo, Dataset, JointInfo, Manifest, Split, TakeInfo, WINDOW};

/// `n_takes` takes (every fourth is a test take), `windows_per_take` windows each, per character.
pub fn synthetic_dataset(n_takes: usize, windows_per_take: usize) -> Dataset {
    let names = ["hips", "spine", "neck", "upperarm_l", "forearm_l"];
    let parents = [None, Some(0), Some(1), Some(1), Some(3)];
    let depths = [0, 1, 2, 2, 3];
    let joints: Vec<JointInfo> = names
        .iter()
        .zip(parents.iter().zip(depths))
        .map(|(name, (&parent, depth))| JointInfo {
            name: name.to_string(),
            parent,
            depth,
        })
        .collect();
    let character = |name: &str, scale: f32, girth: f32| CharacterInfo {
        name: name.to_string(),
        bone_lengths_m: vec![
            0.1 * scale,
            0.3 * scale,
            0.15 * scale,
            0.3 * scale,
            0.25 * scale,
        ],
        radii_m: vec![
            0.15 * girth,
            0.14 * girth,
            0.06 * girth,
            0.05 * girth,
            0.04 * girth,
        ],
        radii_p95_m: vec![
            0.14 * girth,
            0.13 * girth,
            0.05 * girth,
            0.045 * girth,
            0.035 * girth,
        ],
        rest_offsets_m: vec![
            [0.0, 1.0 * scale, 0.0],
            [0.0, 0.1 * scale, 0.0],
            [0.0, 0.3 * scale, 0.0],
            [0.15 * girth, 0.25 * scale, 0.0],
            [0.3 * scale, 0.0, 0.0],
        ],
    };
    let characters = vec![character("slim", 1.0, 0.8), character("heavy", 1.0, 1.6)];
    let takes: Vec<TakeInfo> = (0..n_takes)
        .map(|t| TakeInfo {
            file: format!("{t:03}_01.bvh.gz"),
            id: format!("{t:03}_01"),
            description: "synthetic".into(),
            split: if t % 4 == 3 {
                Split::Test
            } else {
                Split::Train
            },
            frames: WINDOW * windows_per_take,
            source: String::new(),
            content: String::new(),
            style: String::new(),
        })
        .collect();
    let j = joints.len();
    let mut dataset = Dataset {
        manifest: Manifest {
            variant: "synthetic".into(),
            joints,
            characters,
            takes,
            fps: 30.0,
            window: WINDOW,
            train_stride: WINDOW,
            test_stride: WINDOW,
            euler_order: motion_data::EULER_ORDER.into(),
            seed: 0,
            correction: Vec::new(),
            layout: motion_data::Layout::Windows,
            protocol: motion_data::DataProtocol::V1,
            bodies: motion_data::BodyPlan::default(),
            build: None,
        },
        euler: Vec::new(),
        root: Vec::new(),
        character: Vec::new(),
        take: Vec::new(),
        start: Vec::new(),
        frame: Vec::new(),
        sequences: None,
    };
    for take in 0..n_takes {
        for (c, info) in dataset.manifest.characters.clone().iter().enumerate() {
            // Thicker arms cannot come as close to the body: the abduction offset grows with radius.
            let abduction = 0.3 + 2.0 * info.radii_m[3];
            for w in 0..windows_per_take {
                let start = w * WINDOW;
                let speed = 0.15 + 0.03 * (take % 5) as f32;
                let phase = take as f32 * 1.3;
                for f in 0..WINDOW {
                    let time = (start + f) as f32 * speed + phase;
                    for joint in 0..j {
                        let a = 0.4 / (1.0 + joint as f32);
                        let mut e = [
                            a * time.sin(),
                            0.5 * a * (time * 0.7).cos(),
                            0.3 * a * (time * 1.3).sin(),
                        ];
                        if joint == 3 {
                            e[2] += abduction;
                        }
                        dataset.euler.extend_from_slice(&e);
                    }
                    let x = (start + f) as f32 * 0.02 * (1.0 + (take % 3) as f32);
                    dataset.root.extend_from_slice(&[
                        x,
                        1.0 + 0.02 * time.sin(),
                        0.01 * (start + f) as f32,
                    ]);
                }
                dataset.character.push(c as u32);
                dataset.take.push(take as u32);
                dataset.start.push(start as u32);
            }
        }
    }
    dataset
}
