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

#[derive(clap::Args)]
pub struct OnRigArgs {
    /// A character file as `inbetween predict --on-rig` writes it (the user's GLB with the
    /// prediction as its first animation).
    #[arg(long)]
    glb: PathBuf,
    /// Frames of the animation to draw (the window's: 10 to 29 are the prediction's).
    #[arg(long, value_delimiter = ',', default_values_t = [5usize, 10, 14, 18, 22, 26, 30, 35])]
    frames: Vec<usize>,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
}

/// `cargo xtask figure-on-rig`: the user's own mesh, skinned by their own skeleton as the
/// on-rig file's first animation moves it, every few frames of the window (the predicted ones in
/// blue): what importing the file elsewhere shows.
pub fn run_on_rig(args: OnRigArgs) -> Result<()> {
    inbetween::outputs::refuse_overwriting_inputs(&[("--out", args.out.as_path())], &[&args.glb])?;
    let (character, clip) = motion_data::read_gltf_animation(&args.glb, Some(0))?;
    let (map, _) = pipeline::predict::guess_character_mapping(&character, &args.glb)?;
    let up = map.up.to_y_up();
    let frames: Vec<usize> = args
        .frames
        .iter()
        .copied()
        .filter(|&f| f < clip.n_frames())
        .collect();
    if frames.is_empty() {
        anyhow::bail!(
            "{}: none of the frames asked for is among its animation's {}",
            args.glb.display(),
            clip.n_frames()
        );
    }
    let posed: Vec<Vec<Vec3>> = frames
        .iter()
        .map(|&f| {
            let (rotations, positions) = motion_data::forward_kinematics(
                &character.skeleton,
                &clip.rotations[f],
                clip.root_positions[f],
            );
            skin(&character, &rotations, &positions)
                .into_iter()
                .map(|v| up * v)
                .collect()
        })
        .collect();
    // One scale for every cell: the tallest pose fills 85% of a cell's height.
    let height = posed
        .iter()
        .map(|vs| {
            let (lo, hi) = vs
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(v.y), hi.max(v.y))
                });
            hi - lo
        })
        .fold(0.0f32, f32::max);
    if !(height.is_finite() && height > 0.0) {
        anyhow::bail!("{}: the posed mesh has no height", args.glb.display());
    }
    let (cell_w, cell_h) = (220.0f32, 380.0f32);
    let scale = 0.85 * cell_h / height;
    let mut canvas = Canvas::new(
        (cell_w * frames.len() as f32) as usize,
        (2.0 * cell_h + 40.0) as usize,
        [255, 255, 255],
    );
    // Front (screen right: +X) and side (screen right: +Z) views.
    for (row, right) in [Vec3::X, Vec3::Z].into_iter().enumerate() {
        for (col, (f, vertices)) in frames.iter().zip(&posed).enumerate() {
            let predicted = contract::is_masked(*f);
            let floor = vertices.iter().map(|v| v.y).fold(f32::INFINITY, f32::min);
            let centre: Vec3 = vertices.iter().copied().sum::<Vec3>() / vertices.len() as f32;
            let origin = Vec2::new(
                cell_w * (col as f32 + 0.5),
                30.0 + (row as f32 + 0.93) * cell_h,
            );
            let view = View {
                right,
                scale,
                origin,
            };
            for v in vertices {
                let p = view.project(Vec3::new(v.x - centre.x, v.y - floor, v.z - centre.z));
                let color = if predicted {
                    [40, 80, 200]
                } else {
                    [90, 90, 90]
                };
                canvas.blend(p.x.round() as i64, p.y.round() as i64, color, 0.45);
            }
            if row == 0 {
                canvas.text(
                    Vec2::new(origin.x - 50.0, 8.0),
                    &format!("FRAME {f}{}", if predicted { " PRED" } else { "" }),
                    2,
                    [0, 0, 0],
                );
            }
        }
    }
    canvas.write_png(&args.out)?;
    println!(
        "wrote {}: {} on its own rig, frames {:?} (the predicted ones in blue)",
        args.out.display(),
        args.glb.display(),
        frames
    );
    Ok(())
}
