//! Self-collision-aware adaptation (docs/DECISIONS.md, "motion, retargeting and adaptation"): convex hulls of each bone's vertices,
//! limb-versus-body tests, the smallest corrective rotation at the chain root, temporal smoothing
//! and a re-check.

use glam::{Quat, Vec3};
use makehuman::Character;
use parry3d::math::Pose;
use parry3d::shape::ConvexPolyhedron;

use crate::retarget::forward_kinematics;
use crate::{Clip, CorrectionStats};

/// Options of the adaptation.
#[derive(Clone, Debug)]
pub struct CollisionConfig {
    /// Clearance added to every correction (metres).
    pub margin_m: f32,
    /// Solver iterations per frame.
    pub iterations: usize,
    /// Largest rotation applied in one iteration (radians).
    pub max_step_rad: f32,
    /// Half-width of the temporal smoothing window (frames).
    pub smoothing_half_width: usize,
    /// A vertex joins its bone's hull only if that bone's weight is at least this: the blend
    /// zones around joints (armpit, groin) would otherwise make neighbours overlap in every pose.
    pub core_weight: f32,
}

impl Default for CollisionConfig {
    fn default() -> Self {
        Self {
            margin_m: 0.004,
            iterations: 24,
            max_step_rad: 0.15,
            smoothing_half_width: 3,
            core_weight: 0.75,
        }
    }
}

struct Hull {
    shape: ConvexPolyhedron,
    /// Bounding sphere centre (joint-local) and radius, for a cheap pre-test.
    center: Vec3,
    radius: f32,
}

/// A tested pair: a limb bone against a body bone, with the joints its correction rotates.
#[derive(Clone, Debug)]
struct Pair {
    limb: usize,
    body: usize,
    /// The joint the body bone points to, so the push can be radial from the body bone's axis.
    body_tip: usize,
    /// Chain roots rotated to resolve the pair, with the share of the push each takes (limb side
    /// +1, body side -1 for leg pairs).
    roots: Vec<(usize, f32)>,
    /// A joint further down the chain (the elbow) used instead of the root when the root has almost
    /// no leverage (the push points along the line from the shoulder).
    fallback: Option<usize>,
    /// Penetration depth already present in the rest pose (metres), subtracted.
    rest_depth: f32,
}

/// Convex hulls of a character's bones and the limb-versus-body pairs to test.
pub struct BodyHulls {
    hulls: Vec<Option<Hull>>,
    rest_positions: Vec<Vec3>,
    pairs: Vec<Pair>,
    character: Character,
}

fn pose(rotation: Quat, position: Vec3) -> Pose {
    Pose::from_parts(position, rotation)
}

impl BodyHulls {
    /// Builds the hulls (rest-pose vertices of each bone, by highest weight) and the pairs.
    pub fn new(character: &Character, config: &CollisionConfig) -> Self {
        let skeleton = &character.skeleton;
        let rest_positions: Vec<Vec3> = skeleton.joints().iter().map(|j| j.rest_position).collect();
        let mut points: Vec<Vec<Vec3>> = vec![Vec::new(); skeleton.len()];
        for (vertex, joint) in character.mesh.dominant_joints().into_iter().enumerate() {
            let weight = character.mesh.weights[vertex]
                .iter()
                .copied()
                .fold(0.0, f32::max);
            if weight >= config.core_weight {
                points[joint].push(character.mesh.positions[vertex] - rest_positions[joint]);
            }
        }
        let hulls = points
            .iter()
            .map(|pts| {
                if pts.len() < 4 {
                    return None;
                }
                let shape = ConvexPolyhedron::from_convex_hull(pts)?;
                let center = pts.iter().copied().sum::<Vec3>() / pts.len() as f32;
                let radius = pts
                    .iter()
                    .map(|p| (*p - center).length())
                    .fold(0.0, f32::max);
                Some(Hull {
                    shape,
                    center,
                    radius,
                })
            })
            .collect();
        let find = |name: &str| skeleton.find(name);
        let primary = crate::retarget::primary_children(skeleton);
        let tip = |joint: usize| primary[joint].unwrap_or(joint);
        let mut pairs = Vec::new();
        for side in ["l", "r"] {
            let Some(root) = find(&format!("upperarm_{side}")) else {
                continue;
            };
            let elbow = find(&format!("forearm_{side}"));
            for limb in ["upperarm", "forearm", "hand"] {
                for body in ["hips", "spine", "spine1", "chest"] {
                    // The upper arm hangs from the chest (through the clavicle): their contact at
                    // the shoulder is anatomy, not a collision.
                    if limb == "upperarm" && body == "chest" {
                        continue;
                    }
                    if let (Some(l), Some(b)) = (find(&format!("{limb}_{side}")), find(body)) {
                        let fallback = if limb == "upperarm" { None } else { elbow };
                        pairs.push(Pair {
                            limb: l,
                            body: b,
                            body_tip: tip(b),
                            roots: vec![(root, 1.0)],
                            fallback,
                            rest_depth: 0.0,
                        });
                    }
                }
            }
        }
        for limb in ["thigh", "shin"] {
            if let (Some(l), Some(r), Some(tl), Some(tr)) = (
                find(&format!("{limb}_l")),
                find(&format!("{limb}_r")),
                find("thigh_l"),
                find("thigh_r"),
            ) {
                pairs.push(Pair {
                    limb: l,
                    body: r,
                    body_tip: tip(r),
                    roots: vec![(tl, 0.5), (tr, -0.5)],
                    fallback: None,
                    rest_depth: 0.0,
                });
            }
        }
        let mut hulls = Self {
            hulls,
            rest_positions,
            pairs,
            character: character.clone(),
        };
        // Contact already present at rest is not a collision to fix.
        let rest_rotations = vec![Quat::IDENTITY; skeleton.len()];
        let rest_positions = hulls.rest_positions.clone();
        for pair_idx in 0..hulls.pairs.len() {
            let (limb, body) = (hulls.pairs[pair_idx].limb, hulls.pairs[pair_idx].body);
            let depth = hulls
                .depth(limb, body, &rest_rotations, &rest_positions)
                .map(|c| c.0)
                .unwrap_or(0.0);
            hulls.pairs[pair_idx].rest_depth = depth.max(0.0);
        }
        hulls
            .pairs
            .retain(|p| hulls.hulls[p.limb].is_some() && hulls.hulls[p.body].is_some());
        hulls
    }

    /// Penetration depth (positive when overlapping) of two bones, with the contact point on the
    /// limb and the direction pushing the limb out of the body.
    fn depth(
        &self,
        limb: usize,
        body: usize,
        world_rotations: &[Quat],
        world_positions: &[Vec3],
    ) -> Option<(f32, Vec3, Vec3)> {
        let (a, b) = (self.hulls[limb].as_ref()?, self.hulls[body].as_ref()?);
        let center_a = world_positions[limb] + world_rotations[limb] * a.center;
        let center_b = world_positions[body] + world_rotations[body] * b.center;
        if (center_a - center_b).length() > a.radius + b.radius {
            return None;
        }
        let contact = parry3d::query::contact(
            &pose(world_rotations[limb], world_positions[limb]),
            &a.shape,
            &pose(world_rotations[body], world_positions[body]),
            &b.shape,
            0.0,
        )
        .ok()??;
        Some((-contact.dist, contact.point1, -contact.normal1))
    }

    /// Penetration beyond the rest-pose contact of every pair in one frame, as
    /// `(limb, body, metres)`, for reports and debugging.
    pub fn pair_penetrations(
        &self,
        rotations: &[Quat],
        root_position: Vec3,
    ) -> Vec<(String, String, f32)> {
        let (world_rotations, world_positions) =
            forward_kinematics(&self.character.skeleton, rotations, root_position);
        let names = self.character.skeleton.names();
        self.pairs
            .iter()
            .map(|p| {
                let d = self
                    .depth(p.limb, p.body, &world_rotations, &world_positions)
                    .map(|d| d.0 - p.rest_depth)
                    .unwrap_or(0.0);
                (names[p.limb].clone(), names[p.body].clone(), d.max(0.0))
            })
            .collect()
    }

    /// Largest penetration beyond the rest-pose contact over all pairs in one frame (metres).
    pub fn max_penetration(&self, rotations: &[Quat], root_position: Vec3) -> f32 {
        let (world_rotations, world_positions) =
            forward_kinematics(&self.character.skeleton, rotations, root_position);
        self.max_penetration_world(&world_rotations, &world_positions)
    }

    /// [`BodyHulls::max_penetration`] for a pose given as world joint rotations and positions.
    pub fn max_penetration_world(&self, world_rotations: &[Quat], world_positions: &[Vec3]) -> f32 {
        self.pairs
            .iter()
            .filter_map(|p| {
                self.depth(p.limb, p.body, world_rotations, world_positions)
                    .map(|d| d.0 - p.rest_depth)
            })
            .fold(0.0, f32::max)
    }

    /// Resolves one frame in place (public for diagnostics); returns whether anything changed.
    pub fn solve_frame(
        &self,
        rotations: &mut [Quat],
        root_position: Vec3,
        config: &CollisionConfig,
    ) -> bool {
        let skeleton = &self.character.skeleton;
        let mut changed = false;
        for _ in 0..config.iterations {
            let (world_rotations, world_positions) =
                forward_kinematics(skeleton, rotations, root_position);
            let worst = self
                .pairs
                .iter()
                .filter_map(|p| {
                    let (depth, point, push) =
                        self.depth(p.limb, p.body, &world_rotations, &world_positions)?;
                    let excess = depth - p.rest_depth;
                    (excess > 0.0).then_some((excess, point, push, p))
                })
                .max_by(|a, b| a.0.total_cmp(&b.0));
            let Some((excess, point, contact_push, pair)) = worst else {
                break;
            };
            // Push radially away from the body bone's axis: robust for deep overlaps, where the
            // contact normal of the hulls can point sideways.
            let (axis_start, axis_end) =
                (world_positions[pair.body], world_positions[pair.body_tip]);
            let axis_dir = (axis_end - axis_start).normalize_or_zero();
            let along = (point - axis_start)
                .dot(axis_dir)
                .clamp(0.0, (axis_end - axis_start).length());
            let push = (point - (axis_start + axis_dir * along))
                .reject_from(axis_dir)
                .try_normalize()
                .unwrap_or(contact_push);
            let leverage = |joint: usize| (point - world_positions[joint]).cross(push).length();
            let mut roots = pair.roots.clone();
            if let Some(elbow) = pair.fallback {
                if leverage(roots[0].0) < 0.5 * leverage(elbow) {
                    roots = vec![(elbow, 1.0)];
                }
            }
            for &(root, share) in &roots {
                let pivot = world_positions[root];
                let lever = point - pivot;
                let Some(axis) = lever.cross(push * share.signum()).try_normalize() else {
                    continue;
                };
                let arm = lever.reject_from(axis).length().max(0.05);
                let angle =
                    ((excess + config.margin_m) * share.abs() / arm).min(config.max_step_rad);
                let world_turn = Quat::from_axis_angle(axis, angle);
                let parent_rotation = skeleton.joints()[root]
                    .parent
                    .map(|p| world_rotations[p])
                    .unwrap_or(Quat::IDENTITY);
                rotations[root] =
                    (parent_rotation.inverse() * world_turn * parent_rotation * rotations[root])
                        .normalize();
                changed = true;
            }
        }
        changed
    }

    /// Adapts a clip to this body: per-frame corrections at the chain roots, smoothed in time, then
    /// re-checked and re-solved. Returns the adapted clip and its statistics.
    pub fn adapt(&self, clip: &Clip, config: &CollisionConfig) -> (Clip, CorrectionStats) {
        let n_frames = clip.n_frames();
        let roots: Vec<usize> = {
            let mut r: Vec<usize> = self
                .pairs
                .iter()
                .flat_map(|p| p.roots.iter().map(|x| x.0).chain(p.fallback))
                .collect();
            r.sort();
            r.dedup();
            r
        };
        let mut before = vec![0.0f32; n_frames];
        // Pass 1: per-frame corrections, kept as local rotation deltas (scaled axis) per chain root.
        let mut deltas: Vec<Vec<Vec3>> = vec![vec![Vec3::ZERO; roots.len()]; n_frames];
        #[allow(clippy::needless_range_loop)]
        for frame in 0..n_frames {
            before[frame] =
                self.max_penetration(&clip.rotations[frame], clip.root_positions[frame]);
            let mut rotations = clip.rotations[frame].clone();
            if self.solve_frame(&mut rotations, clip.root_positions[frame], config) {
                for (k, &root) in roots.iter().enumerate() {
                    deltas[frame][k] =
                        (rotations[root] * clip.rotations[frame][root].inverse()).to_scaled_axis();
                }
            }
        }
        // Temporal smoothing: a running maximum-magnitude envelope, then a triangle blur, so a
        // correction starts before and ends after the frames that need it instead of popping.
        let h = config.smoothing_half_width as isize;
        let smoothed: Vec<Vec<Vec3>> = (0..n_frames as isize)
            .map(|t| {
                (0..roots.len())
                    .map(|k| {
                        let mut sum = Vec3::ZERO;
                        let mut weight = 0.0;
                        for dt in -h..=h {
                            let s = (t + dt).clamp(0, n_frames as isize - 1) as usize;
                            let w = (h + 1 - dt.abs()) as f32;
                            // Envelope: the largest correction within the window around s.
                            let lo = (s as isize - h).max(0) as usize;
                            let hi = ((s as isize + h) as usize).min(n_frames - 1);
                            let peak = (lo..=hi)
                                .map(|u| deltas[u][k])
                                .max_by(|a, b| a.length().total_cmp(&b.length()))
                                .unwrap_or(Vec3::ZERO);
                            sum += peak * w;
                            weight += w;
                        }
                        sum / weight
                    })
                    .collect()
            })
            .collect();
        // Apply, re-check and re-solve what remains.
        let mut adapted = clip.clone();
        let mut corrected_frames = 0usize;
        let mut angle_sum = 0.0f64;
        let mut angle_count = 0usize;
        let mut max_angle = 0.0f32;
        let mut max_after = 0.0f32;
        #[allow(clippy::needless_range_loop)]
        for frame in 0..n_frames {
            let rotations = &mut adapted.rotations[frame];
            for (k, &root) in roots.iter().enumerate() {
                rotations[root] =
                    (Quat::from_scaled_axis(smoothed[frame][k]) * rotations[root]).normalize();
            }
            self.solve_frame(rotations, clip.root_positions[frame], config);
            let root_position = clip.root_positions[frame];
            let mut depth = self.max_penetration(rotations, root_position);
            if depth > contract::PENETRATION_THRESHOLD_M && depth > before[frame] {
                // The smoothed correction of the frames around pushed this one deeper than it was
                // (crossed legs pushed through each other): the frame's own correction of pass 1,
                // or the frame as it came, whichever overlaps least.
                let mut own = clip.rotations[frame].clone();
                for (k, &root) in roots.iter().enumerate() {
                    own[root] = (Quat::from_scaled_axis(deltas[frame][k]) * own[root]).normalize();
                }
                let own_depth = self.max_penetration(&own, root_position);
                let (fallback, fallback_depth) = if own_depth <= before[frame] {
                    (own, own_depth)
                } else {
                    (clip.rotations[frame].clone(), before[frame])
                };
                if fallback_depth < depth {
                    *rotations = fallback;
                    depth = fallback_depth;
                }
            }
            let mut any = false;
            for &root in &roots {
                let angle = (rotations[root] * clip.rotations[frame][root].inverse())
                    .to_scaled_axis()
                    .length()
                    .to_degrees();
                if angle > 0.01 {
                    any = true;
                    angle_sum += angle as f64;
                    angle_count += 1;
                    max_angle = max_angle.max(angle);
                }
            }
            corrected_frames += any as usize;
            max_after = max_after.max(depth);
        }
        let stats = CorrectionStats {
            character: self.character.name.clone(),
            frames: n_frames,
            share_corrected: corrected_frames as f32 / n_frames.max(1) as f32,
            mean_angle_deg: if angle_count > 0 {
                (angle_sum / angle_count as f64) as f32
            } else {
                0.0
            },
            max_angle_deg: max_angle,
            max_penetration_before_m: before.iter().copied().fold(0.0, f32::max),
            max_penetration_after_m: max_after,
        };
        (adapted, stats)
    }
}
