//! The plain data types every later step shares: a validated skeleton and a skinned mesh.

use glam::Vec3;

use crate::Error;

/// One joint of a skeleton in its rest pose.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// Joint name, unique within the skeleton.
    pub name: String,
    /// Index of the parent joint; `None` for the root.
    pub parent: Option<usize>,
    /// Rest position in character space (metres, Y up, facing +Z).
    pub rest_position: Vec3,
}

/// A skeleton whose joints are ordered parents-first, with exactly one root.
///
/// The rest pose has identity joint orientations: each joint's local frame is parallel to the
/// character frame, so the rest transform of a joint is a pure translation from its parent.
#[derive(Clone, Debug, PartialEq)]
pub struct Skeleton {
    joints: Vec<Joint>,
}

impl Skeleton {
    /// Validates the joint list: one root at index 0, each parent before its child, unique names,
    /// finite positions.
    pub fn new(joints: Vec<Joint>) -> Result<Self, Error> {
        if joints.is_empty() {
            return Err(Error::InvalidSkeleton("the skeleton has no joints".into()));
        }
        for (joint_idx, joint) in joints.iter().enumerate() {
            match joint.parent {
                None if joint_idx != 0 => {
                    return Err(Error::InvalidSkeleton(format!(
                        "joint '{}' has no parent but is not the first joint (only one root is allowed)",
                        joint.name
                    )))
                }
                Some(_) if joint_idx == 0 => {
                    return Err(Error::InvalidSkeleton(format!(
                        "the first joint '{}' must be the root",
                        joint.name
                    )))
                }
                Some(parent_idx) if parent_idx >= joint_idx => {
                    return Err(Error::InvalidSkeleton(format!(
                        "joint '{}' is listed before its parent",
                        joint.name
                    )))
                }
                _ => {}
            }
            if !joint.rest_position.is_finite() {
                return Err(Error::InvalidSkeleton(format!(
                    "joint '{}' has a non-finite rest position {:?}",
                    joint.name, joint.rest_position
                )));
            }
            if joints[..joint_idx]
                .iter()
                .any(|other| other.name == joint.name)
            {
                return Err(Error::InvalidSkeleton(format!(
                    "joint name '{}' appears twice",
                    joint.name
                )));
            }
        }
        Ok(Self { joints })
    }

    /// The joints, parents first.
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// Number of joints.
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// Always false: a validated skeleton has a root.
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// Index of the joint with this name.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|joint| joint.name == name)
    }

    /// The skeleton's topology (parents and depths), the type the measures take.
    pub fn topology(&self) -> contract::Topology {
        let parents: Vec<Option<usize>> = self.joints.iter().map(|j| j.parent).collect();
        contract::Topology::from_parents(&parents)
    }

    /// Number of edges from the root (the root has depth 0).
    pub fn depth(&self, joint_idx: usize) -> usize {
        let mut depth = 0;
        let mut current = self.joints[joint_idx].parent;
        while let Some(parent_idx) = current {
            depth += 1;
            current = self.joints[parent_idx].parent;
        }
        depth
    }

    /// Indices of the direct children of a joint, in order.
    pub fn children(&self, joint_idx: usize) -> Vec<usize> {
        (0..self.joints.len())
            .filter(|&child_idx| self.joints[child_idx].parent == Some(joint_idx))
            .collect()
    }

    /// Rest offset of a joint from its parent (the root's offset is its rest position).
    pub fn rest_offset(&self, joint_idx: usize) -> Vec3 {
        let joint = &self.joints[joint_idx];
        match joint.parent {
            Some(parent_idx) => joint.rest_position - self.joints[parent_idx].rest_position,
            None => joint.rest_position,
        }
    }

    /// Joint names in order.
    pub fn names(&self) -> Vec<String> {
        self.joints.iter().map(|joint| joint.name.clone()).collect()
    }
}

/// Maximum number of joint influences per vertex.
pub const MAX_INFLUENCES: usize = 4;

/// A triangle mesh bound to a skeleton in its rest (bind) pose.
#[derive(Clone, Debug, PartialEq)]
pub struct SkinnedMesh {
    /// Bind-pose vertex positions (metres).
    pub positions: Vec<Vec3>,
    /// Unit vertex normals, one per position.
    pub normals: Vec<Vec3>,
    /// Triangle list, three vertex indices per triangle.
    pub indices: Vec<u32>,
    /// Up to four joint indices per vertex (unused slots carry weight 0).
    pub joints: Vec<[u16; MAX_INFLUENCES]>,
    /// Weights matching `joints`, summing to 1 per vertex.
    pub weights: Vec<[f32; MAX_INFLUENCES]>,
}

impl SkinnedMesh {
    /// Index of the joint with the largest weight for each vertex (first one on ties).
    pub fn dominant_joints(&self) -> Vec<usize> {
        self.joints
            .iter()
            .zip(&self.weights)
            .map(|(joints, weights)| {
                let mut best = 0;
                for slot in 1..MAX_INFLUENCES {
                    if weights[slot] > weights[best] {
                        best = slot;
                    }
                }
                joints[best] as usize
            })
            .collect()
    }
}

/// A rigged character: a name, a skeleton and a skinned body mesh.
#[derive(Clone, Debug, PartialEq)]
pub struct Character {
    /// Character name (file stem for generated characters).
    pub name: String,
    /// Skeleton in its rest pose.
    pub skeleton: Skeleton,
    /// Body mesh skinned to `skeleton`.
    pub mesh: SkinnedMesh,
}

/// Area-weighted vertex normals of a triangle mesh.
pub fn vertex_normals(positions: &[Vec3], indices: &[u32]) -> Vec<Vec3> {
    let mut normals = vec![Vec3::ZERO; positions.len()];
    for triangle in indices.chunks_exact(3) {
        let [a, b, c] = [
            triangle[0] as usize,
            triangle[1] as usize,
            triangle[2] as usize,
        ];
        let face = (positions[b] - positions[a]).cross(positions[c] - positions[a]);
        normals[a] += face;
        normals[b] += face;
        normals[c] += face;
    }
    normals
        .into_iter()
        .map(|normal| normal.try_normalize().unwrap_or(Vec3::Y))
        .collect()
}
