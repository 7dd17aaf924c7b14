//! Proxy cylinders: per bone a segment and the radius of the vertices assigned to it.

use glam::Vec3;
use makehuman::{Character, Skeleton};
use serde::{Deserialize, Serialize};

/// The proxy cylinder of one joint's bone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Proxy {
    /// Joint name.
    pub name: String,
    /// Parent joint name (`null` for the root).
    pub parent: Option<String>,
    /// Edges from the root.
    pub depth: usize,
    /// Length of the bone segment (metres).
    pub length_m: f32,
    /// The paper's radius: largest distance from an assigned vertex to the segment (metres).
    pub radius_m: f32,
    /// 95th percentile of those distances (metres), robust to stray vertices.
    pub radius_p95_m: f32,
    /// Number of vertices assigned to this bone (highest skin weight).
    pub vertices: usize,
    /// True when no vertex is assigned: the radii are 0 and should not be trusted.
    pub no_vertices: bool,
    /// Segment start (the joint), character space.
    pub start: [f32; 3],
    /// Segment end, character space.
    pub end: [f32; 3],
}

/// A character's morphology: one proxy per joint, in skeleton order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Morphology {
    /// Character name.
    pub character: String,
    /// The proxies.
    pub joints: Vec<Proxy>,
}

impl Morphology {
    /// Bone lengths in skeleton order (metres).
    pub fn bone_lengths(&self) -> Vec<f32> {
        self.joints.iter().map(|p| p.length_m).collect()
    }

    /// Max radii in skeleton order (metres).
    pub fn radii(&self) -> Vec<f32> {
        self.joints.iter().map(|p| p.radius_m).collect()
    }

    /// Robust p95 radii in skeleton order (metres).
    pub fn radii_p95(&self) -> Vec<f32> {
        self.joints.iter().map(|p| p.radius_p95_m).collect()
    }

    /// The proxy of a named joint.
    pub fn get(&self, name: &str) -> Option<&Proxy> {
        self.joints.iter().find(|p| p.name == name)
    }
}

/// The bone segment of every joint.
///
/// A joint with one child spans to it. With several children it spans to the child that best
/// continues the direction from its parent (the root: to the child with the largest subtree), so a
/// chest spans to the neck, not to a clavicle. A leaf spans along its parent's direction up to the
/// farthest of its own vertices (at least 1 cm), since glTF stores no bone tails.
pub fn bone_segments(skeleton: &Skeleton, vertices_of: &[Vec<Vec3>]) -> Vec<(Vec3, Vec3)> {
    let joints = skeleton.joints();
    primary_children(skeleton)
        .into_iter()
        .enumerate()
        .map(|(joint_idx, child)| {
            let start = joints[joint_idx].rest_position;
            let end = match child {
                Some(child) => joints[child].rest_position,
                None => {
                    let direction = joints[joint_idx]
                        .parent
                        .and_then(|p| (start - joints[p].rest_position).try_normalize())
                        .unwrap_or(Vec3::Y);
                    let reach = vertices_of[joint_idx]
                        .iter()
                        .map(|v| (*v - start).dot(direction))
                        .fold(0.01f32, f32::max);
                    start + direction * reach
                }
            };
            (start, end)
        })
        .collect()
}

/// The child each joint's bone points to (`None` for a leaf): the only child; with several, the
/// one best continuing the parent-to-joint direction (the root: the one with the largest subtree).
pub fn primary_children(skeleton: &Skeleton) -> Vec<Option<usize>> {
    let joints = skeleton.joints();
    let subtree_size = |root: usize| -> usize {
        let mut count = 0;
        let mut stack = vec![root];
        while let Some(j) = stack.pop() {
            count += 1;
            stack.extend(skeleton.children(j));
        }
        count
    };
    (0..joints.len())
        .map(|joint_idx| {
            let start = joints[joint_idx].rest_position;
            let children = skeleton.children(joint_idx);
            let incoming = joints[joint_idx]
                .parent
                .and_then(|p| (start - joints[p].rest_position).try_normalize());
            match (children.len(), incoming) {
                (0, _) => None,
                (1, _) => Some(children[0]),
                (_, Some(direction)) => children.iter().copied().max_by(|&a, &b| {
                    let da = (joints[a].rest_position - start)
                        .normalize_or_zero()
                        .dot(direction);
                    let db = (joints[b].rest_position - start)
                        .normalize_or_zero()
                        .dot(direction);
                    da.total_cmp(&db).then(b.cmp(&a))
                }),
                (_, None) => children
                    .iter()
                    .copied()
                    .max_by(|&a, &b| subtree_size(a).cmp(&subtree_size(b)).then(b.cmp(&a))),
            }
        })
        .collect()
}

/// Distance from a point to the segment `[a, b]`.
pub fn distance_to_segment(point: Vec3, a: Vec3, b: Vec3) -> f32 {
    let axis = b - a;
    let length_sq = axis.length_squared();
    let t = if length_sq > 0.0 {
        ((point - a).dot(axis) / length_sq).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (point - (a + axis * t)).length()
}

/// Fits one proxy cylinder per joint: vertices go to their highest-weight joint, the radius is the
/// largest distance from those vertices to the joint's bone segment.
pub fn fit_proxies(character: &Character) -> Morphology {
    let skeleton = &character.skeleton;
    let mut vertices_of: Vec<Vec<Vec3>> = vec![Vec::new(); skeleton.len()];
    for (vertex, joint_idx) in character.mesh.dominant_joints().into_iter().enumerate() {
        vertices_of[joint_idx].push(character.mesh.positions[vertex]);
    }
    let segments = bone_segments(skeleton, &vertices_of);
    let joints = skeleton
        .joints()
        .iter()
        .enumerate()
        .map(|(joint_idx, joint)| {
            let (start, end) = segments[joint_idx];
            let mut distances: Vec<f32> = vertices_of[joint_idx]
                .iter()
                .map(|v| distance_to_segment(*v, start, end))
                .collect();
            distances.sort_by(f32::total_cmp);
            let radius_m = distances.last().copied().unwrap_or(0.0);
            let radius_p95_m = if distances.is_empty() {
                0.0
            } else {
                // Nearest-rank 95th percentile.
                let rank =
                    ((0.95 * distances.len() as f32).ceil() as usize).clamp(1, distances.len());
                distances[rank - 1]
            };
            Proxy {
                name: joint.name.clone(),
                parent: joint.parent.map(|p| skeleton.joints()[p].name.clone()),
                depth: skeleton.depth(joint_idx),
                length_m: (end - start).length(),
                radius_m,
                radius_p95_m,
                vertices: distances.len(),
                no_vertices: distances.is_empty(),
                start: start.to_array(),
                end: end.to_array(),
            }
        })
        .collect();
    Morphology {
        character: character.name.clone(),
        joints,
    }
}
