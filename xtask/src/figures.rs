//! `cargo xtask figure-adaptation`: frames of one take on one character, before (plain
//! retargeting) and after the self-collision adaptation, drawn as skinned mesh points.

use std::path::PathBuf;

use anyhow::{Context, Result};
use glam::{Quat, Vec2, Vec3};
use motion_data::{BuildConfig, JointMap};
use pictures::{Canvas, View};

#[derive(clap::Args)]
pub struct Args {
    /// Character name (a `.glb` in --characters).
    #[arg(long, default_value = "heavy")]
    character: String,
    /// Take id.
    #[arg(long, default_value = "002_10")]
    take: String,
    /// Number of frames to show (those with the largest arm correction).
    #[arg(long, default_value_t = 5)]
    frames: usize,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Folder of BVH takes. Default: $MOCAP_DIR or ../shared/mocap/cmu.
    #[arg(long)]
    mocap: Option<PathBuf>,
    /// Folder of character `.glb` files.
    #[arg(long, default_value = "fixtures/characters")]
    characters: PathBuf,
}

/// Linear-blend-skinned vertex positions for world joint transforms.
pub fn skin(character: &makehuman::Character, rotations: &[Quat], positions: &[Vec3]) -> Vec<Vec3> {
    let rest: Vec<Vec3> = character
        .skeleton
        .joints()
        .iter()
        .map(|j| j.rest_position)
        .collect();
    character
        .mesh
        .positions
        .iter()
        .zip(character.mesh.joints.iter().zip(&character.mesh.weights))
        .map(|(v, (joints, weights))| {
            (0..4)
                .map(|k| {
                    let j = joints[k] as usize;
                    (positions[j] + rotations[j] * (*v - rest[j])) * weights[k]
                })
                .sum()
        })
        .collect()
}

pub fn run(args: Args) -> Result<()> {
    let mocap = args
        .mocap
        .clone()
        .unwrap_or_else(inbetween::dataset::default_mocap_dir);
    inbetween::dataset::check_mocap_dir(&mocap)?;
    let path = args.characters.join(format!("{}.glb", args.character));
    let (character, _) = rig_proxy::load_character(&path, &Default::default())?;
    let take = motion_data::list_takes(&mocap)?
        .into_iter()
        .find(|t| t.id == args.take)
        .with_context(|| format!("no take '{}' in {}", args.take, mocap.display()))?;
    let bvh = motion_data::Bvh::read(&take.path)?;
    let config = BuildConfig::default();
    let hulls = motion_data::BodyHulls::new(&character, &config.collision);
    let (plain, morph, stats, _) = motion_data::process_take(
        &bvh,
        &take.path,
        &JointMap::cmu(),
        &character,
        &hulls,
        &config,
    )?;
    let skeleton = &character.skeleton;
    let arm_roots: Vec<usize> = ["upperarm_l", "upperarm_r", "forearm_l", "forearm_r"]
        .iter()
        .filter_map(|n| skeleton.find(n))
        .collect();
    let correction = |f: usize| -> f32 {
        arm_roots
            .iter()
            .map(|&j| {
                (plain.rotations[f][j].inverse() * morph.rotations[f][j])
                    .normalize()
                    .to_axis_angle()
                    .1
                    .abs()
            })
            .sum()
    };
    // The frames with the largest arm correction, at least 10 frames apart, in time order.
    let mut order: Vec<usize> = (0..plain.n_frames()).collect();
    order.sort_by(|&a, &b| correction(b).total_cmp(&correction(a)));
    let mut chosen: Vec<usize> = Vec::new();
    for f in order {
        if chosen.len() < args.frames && chosen.iter().all(|&c| c.abs_diff(f) >= 10) {
            chosen.push(f);
        }
    }
    chosen.sort();
    let dominant = character.mesh.dominant_joints();
    let is_arm: Vec<bool> = dominant
        .iter()
        .map(|&j| {
            ["upperarm", "forearm", "hand"]
                .iter()
                .any(|p| skeleton.joints()[j].name.starts_with(p))
        })
        .collect();
    let (cell_w, cell_h, scale) = (300.0f32, 420.0f32, 170.0f32);
    let mut canvas = Canvas::new(
        (cell_w * chosen.len() as f32 + 150.0) as usize,
        (4.0 * cell_h + 50.0) as usize,
        [255, 255, 255],
    );
    let rows = [
        ("PLAIN", &plain, false),
        ("ADAPTED", &morph, false),
        ("PLAIN SIDE", &plain, true),
        ("ADAPTED SIDE", &morph, true),
    ];
    for (row, (label, clip, side)) in rows.iter().enumerate() {
        canvas.text(
            Vec2::new(8.0, 40.0 + row as f32 * cell_h + cell_h / 2.0),
            label,
            2,
            [0, 0, 0],
        );
        for (col, &f) in chosen.iter().enumerate() {
            let (rotations, positions) = motion_data::forward_kinematics(
                skeleton,
                &clip.rotations[f],
                clip.root_positions[f],
            );
            let vertices = skin(&character, &rotations, &positions);
            // Centre each cell on the chest, looking at the character's front (its facing this frame).
            let chest = skeleton.find("chest").unwrap_or(0);
            let facing = (rotations[0] * Vec3::Z).with_y(0.0).normalize_or_zero();
            let right = if *side {
                facing
            } else {
                Vec3::Y.cross(facing).normalize_or_zero()
            };
            let center = positions[chest];
            let origin = Vec2::new(
                150.0 + cell_w * (col as f32 + 0.5),
                40.0 + row as f32 * cell_h + cell_h * 0.45,
            );
            let view = View {
                right,
                scale,
                origin,
            };
            for (v, arm) in vertices.iter().zip(&is_arm) {
                let p = view.project(*v - center + Vec3::new(0.0, 0.0, 0.0));
                let (color, alpha) = if *arm {
                    ([200, 40, 40], 0.5)
                } else {
                    ([90, 90, 90], 0.18)
                };
                canvas.blend(
                    p.x.round() as i64,
                    (p.y + center.y * 0.0).round() as i64,
                    color,
                    alpha,
                );
            }
            if row == 0 {
                canvas.text(
                    Vec2::new(origin.x - 40.0, 8.0),
                    &format!("FRAME {f}"),
                    2,
                    [0, 0, 0],
                );
            }
        }
    }
    canvas.write_png(&args.out)?;
    println!(
        "wrote {}: {} on {} (frames {:?}); over the take: {:.1}% of frames corrected, mean {:.1} deg, remaining penetration {:.1} mm",
        args.out.display(),
        take.id,
        character.name,
        chosen,
        100.0 * stats.share_corrected,
        stats.mean_angle_deg,
        1000.0 * stats.max_penetration_after_m
    );
    Ok(())
}
