//! Left-right mirroring of windows, for data augmentation.
//!
//! The canonical skeleton's rest frames are world-aligned (every joint's rest rotation is the
//! identity, offsets in world axes) and the characters are left-right symmetric about the plane
//! x = 0. Mirroring a pose across that plane is the conjugation `R -> M R M` with
//! `M = diag(-1, 1, 1)` of every local rotation, with left and right joints exchanged, and
//! `x -> -x` for the root. For YXZ Euler angles `(y, x, z)` the conjugation is exactly
//! `(-y, x, -z)`: a rotation about Y or Z changes sign under the flip, one about X does not. No
//! angle is wrapped, so an unwrapped curve stays unwrapped.

use crate::{Error, JointInfo};

/// For each joint, the index of its mirror image (`_l` and `_r` suffixes exchanged; a joint
/// without a side is its own image).
pub fn mirror_map(joints: &[JointInfo]) -> Result<Vec<usize>, Error> {
    let find = |name: &str| joints.iter().position(|j| j.name == name);
    joints
        .iter()
        .enumerate()
        .map(|(i, joint)| {
            let other = if let Some(stem) = joint.name.strip_suffix("_l") {
                format!("{stem}_r")
            } else if let Some(stem) = joint.name.strip_suffix("_r") {
                format!("{stem}_l")
            } else {
                return Ok(i);
            };
            find(&other).ok_or_else(|| Error::Dataset {
                path: "manifest.json".into(),
                problem: format!(
                    "joint '{}' has no mirror joint '{other}': the skeleton cannot be mirrored",
                    joint.name
                ),
            })
        })
        .collect()
}

/// The mirror image of a window: `euler` is `[frames, J, 3]` YXZ angles, `root` `[frames, 3]`.
pub fn mirror_window(euler: &[f32], root: &[f32], map: &[usize]) -> (Vec<f32>, Vec<f32>) {
    let n = map.len();
    let frames = root.len() / 3;
    let mut out_euler = vec![0.0; euler.len()];
    for frame in 0..frames {
        for (joint, &image) in map.iter().enumerate() {
            let src = (frame * n + image) * 3;
            let dst = (frame * n + joint) * 3;
            out_euler[dst] = -euler[src];
            out_euler[dst + 1] = euler[src + 1];
            out_euler[dst + 2] = -euler[src + 2];
        }
    }
    let mut out_root = root.to_vec();
    for frame in 0..frames {
        out_root[frame * 3] = -root[frame * 3];
    }
    (out_euler, out_root)
}

/// The window played backwards: `euler` is `[frames, J, 3]`, `root` `[frames, 3]`. The gap of
/// in-betweening (frames 10 to 29 of 40) maps onto itself, so a reversed training window asks the
/// same question of the motion seen the other way round.
pub fn reverse_window(euler: &[f32], root: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let frames = root.len() / 3;
    let width = euler.len().checked_div(frames).unwrap_or(0);
    let reversed = |values: &[f32], width: usize| -> Vec<f32> {
        values
            .chunks_exact(width.max(1))
            .rev()
            .flatten()
            .copied()
            .collect()
    };
    (reversed(euler, width), reversed(root, 3))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{EulerRot, Mat3, Quat, Vec3};

    fn joints() -> Vec<JointInfo> {
        ["hips", "thigh_l", "thigh_r"]
            .iter()
            .enumerate()
            .map(|(i, name)| JointInfo {
                name: name.to_string(),
                parent: (i > 0).then_some(0),
                depth: usize::from(i > 0),
            })
            .collect()
    }

    #[test]
    fn sides_are_exchanged_and_a_missing_side_is_an_error() {
        assert_eq!(mirror_map(&joints()).unwrap(), vec![0, 2, 1]);
        let mut lonely = joints();
        lonely.truncate(2);
        let err = mirror_map(&lonely).unwrap_err().to_string();
        assert!(err.contains("thigh_r"), "{err}");
    }

    #[test]
    fn euler_mirror_is_the_conjugation_by_the_flip() {
        let flip = Mat3::from_diagonal(Vec3::new(-1.0, 1.0, 1.0));
        let map = [0usize];
        for (y, x, z) in [
            (0.3f32, -0.7f32, 1.9f32),
            (-2.5, 1.2, -0.4),
            (3.0, 0.1, 2.2),
        ] {
            let (e, r) = mirror_window(&[y, x, z], &[0.5, 1.0, 2.0], &map);
            let expected = flip * Mat3::from_quat(Quat::from_euler(EulerRot::YXZ, y, x, z)) * flip;
            let got = Mat3::from_quat(Quat::from_euler(EulerRot::YXZ, e[0], e[1], e[2]));
            assert!(
                (expected - got)
                    .to_cols_array()
                    .iter()
                    .all(|d| d.abs() < 1e-5),
                "{expected:?} vs {got:?}"
            );
            assert_eq!(r, vec![-0.5, 1.0, 2.0]);
        }
        // Mirroring twice is the identity, and a non-trivial pose does change.
        let e0 = [0.3f32, -0.7, 1.9, 0.1, 0.2, 0.3, -0.4, 0.5, -0.6];
        let (e1, r1) = mirror_window(&e0, &[1.0, 2.0, 3.0], &[0, 2, 1]);
        assert_ne!(e1, e0);
        let (e2, r2) = mirror_window(&e1, &r1, &[0, 2, 1]);
        assert_eq!(e2, e0);
        assert_eq!(r2, vec![1.0, 2.0, 3.0]);
    }

    #[test]
    fn reversal_plays_frames_backwards_and_twice_is_the_identity() {
        // Three frames of two joints: frame f, joint j, axis a holds 100 f + 10 j + a.
        let euler: Vec<f32> = (0..3)
            .flat_map(|f| {
                (0..2).flat_map(move |j| (0..3).map(move |a| (100 * f + 10 * j + a) as f32))
            })
            .collect();
        let root: Vec<f32> = (0..9).map(|v| v as f32).collect();
        let (e, r) = reverse_window(&euler, &root);
        assert_eq!(&e[..6], &euler[12..18]);
        assert_eq!(&e[12..18], &euler[..6]);
        assert_eq!(r, vec![6.0, 7.0, 8.0, 3.0, 4.0, 5.0, 0.0, 1.0, 2.0]);
        assert_eq!(reverse_window(&e, &r), (euler, root));
    }
}
