//! Forward kinematics on tensors, for the position term of the training loss (a departure from
//! the paper, `--position-loss W`): the masked frames' Euler angles and root translation, as the
//! encoder predicts them, turned into global joint positions through each window's rest offsets,
//! differentiably. The angles follow [`contract::EULER`] (YXZ: `R = Ry(a) Rx(b) Rz(c)`), the chain
//! [`contract::forward_kinematics`].

use candle_core::{Result, Tensor, D};
use serde::{Deserialize, Serialize};

/// The position term: `weight` times the mean distance (metres) between predicted and true
/// global joint positions over the masked frames, added to the paper's loss.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PositionLoss {
    /// Weight of the term (per metre of mean joint distance).
    pub weight: f32,
    /// Parent of each joint, parents before children, one root.
    pub parents: Vec<Option<usize>>,
}

impl PositionLoss {
    /// Checks the weight and the parents list against `n_joints`.
    pub fn validate(&self, n_joints: usize) -> std::result::Result<(), String> {
        if !(self.weight.is_finite() && self.weight > 0.0) {
            return Err(format!(
                "position loss weight {} (positive and finite)",
                self.weight
            ));
        }
        if self.parents.len() != n_joints {
            return Err(format!(
                "position loss: {} parents for {n_joints} joints",
                self.parents.len()
            ));
        }
        let roots = self.parents.iter().filter(|p| p.is_none()).count();
        let ordered = self
            .parents
            .iter()
            .enumerate()
            .all(|(j, p)| p.is_none_or(|p| p < j));
        if roots != 1 || !ordered || self.parents[0].is_some() {
            return Err(
                "position loss: the parents must list the root first and every parent before its children"
                    .into(),
            );
        }
        Ok(())
    }
}

/// `[..., 3, 3]` rotation matrices of `[..., 3]` angle triples in YXZ order.
pub fn euler_matrices(angles: &Tensor) -> Result<Tensor> {
    let (a, b, c) = (
        angles.narrow(D::Minus1, 0, 1)?,
        angles.narrow(D::Minus1, 1, 1)?,
        angles.narrow(D::Minus1, 2, 1)?,
    );
    let (ca, sa) = (a.cos()?, a.sin()?);
    let (cb, sb) = (b.cos()?, b.sin()?);
    let (cc, sc) = (c.cos()?, c.sin()?);
    let sa_sb = (&sa * &sb)?;
    let ca_sb = (&ca * &sb)?;
    // Ry(a) Rx(b) Rz(c), row by row.
    let entries = [
        ((&ca * &cc)? + (&sa_sb * &sc)?)?,
        ((&sa_sb * &cc)? - (&ca * &sc)?)?,
        (&sa * &cb)?,
        (&cb * &sc)?,
        (&cb * &cc)?,
        sb.neg()?,
        ((&ca_sb * &sc)? - (&sa * &cc)?)?,
        ((&sa * &sc)? + (&ca_sb * &cc)?)?,
        (&ca * &cb)?,
    ];
    let flat = Tensor::cat(&entries, D::Minus1)?;
    let mut shape = angles.dims().to_vec();
    let last = shape.len() - 1;
    shape[last] = 3;
    shape.push(3);
    flat.reshape(shape)
}

/// `a @ b` over the last two axes of `[..., 3, 3]` tensors, by broadcasting (a batched matmul
/// of thousands of 3 x 3 products costs far more per product).
fn mat_mul3(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let rank = a.rank();
    a.unsqueeze(rank)?
        .broadcast_mul(&b.unsqueeze(rank - 2)?)?
        .sum(rank - 1)
}

/// `m @ v` for `[..., 3, 3]` matrices and `[..., 3]` vectors.
fn mat_vec3(m: &Tensor, v: &Tensor) -> Result<Tensor> {
    m.broadcast_mul(&v.unsqueeze(v.rank() - 1)?)?
        .sum(m.rank() - 1)
}

/// Global joint positions `[B, F, J, 3]` of local joint angles `[B, F, J, 3]` (radians), root
/// positions `[B, F, 3]` and rest offsets `[B, J, 3]` (each joint's offset from its parent in
/// the rest pose, metres; the root's is not used).
pub fn global_positions(
    angles: &Tensor,
    root: &Tensor,
    offsets: &Tensor,
    parents: &[Option<usize>],
) -> Result<Tensor> {
    let n_joints = parents.len();
    let local = euler_matrices(angles)?; // [B, F, J, 3, 3]
    let frames = angles.dim(1)?;
    let mut rotations: Vec<Tensor> = Vec::with_capacity(n_joints);
    let mut positions: Vec<Tensor> = Vec::with_capacity(n_joints);
    for (j, parent) in parents.iter().enumerate() {
        let own = local.narrow(2, j, 1)?.squeeze(2)?; // [B, F, 3, 3]
        match *parent {
            None => {
                rotations.push(own);
                positions.push(root.clone());
            }
            Some(p) => {
                let offset = offsets.narrow(1, j, 1)?; // [B, 1, 3]
                let offset = offset.broadcast_as((offset.dim(0)?, frames, 3))?;
                let moved = mat_vec3(&rotations[p], &offset)?;
                positions.push((&positions[p] + moved)?);
                rotations.push(mat_mul3(&rotations[p], &own)?);
            }
        }
    }
    Tensor::stack(&positions, 2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn matrices_and_chain_match_the_quaternion_forward_kinematics() {
        // A three-joint chain with a branch, random angles in two windows of two frames.
        let parents = [None, Some(0), Some(1), Some(0)];
        let offsets = [
            [0.0f32, 0.0, 0.0],
            [0.0, 0.3, 0.05],
            [0.1, -0.25, 0.0],
            [-0.2, 0.1, 0.02],
        ];
        let (b, f, j) = (2usize, 2usize, parents.len());
        let mut state = 7u64;
        let mut angle =
            || (contract::splitmix64(&mut state) % 10_000) as f32 / 10_000.0 * 6.0 - 3.0;
        let angles: Vec<f32> = (0..b * f * j * 3).map(|_| angle()).collect();
        let roots: Vec<f32> = (0..b * f * 3).map(|i| i as f32 * 0.1).collect();
        let device = Device::Cpu;
        let positions = global_positions(
            &Tensor::from_slice(&angles, (b, f, j, 3), &device).unwrap(),
            &Tensor::from_slice(&roots, (b, f, 3), &device).unwrap(),
            &Tensor::from_slice(
                &offsets
                    .iter()
                    .cycle()
                    .take(b * j)
                    .flatten()
                    .copied()
                    .collect::<Vec<f32>>(),
                (b, j, 3),
                &device,
            )
            .unwrap(),
            &parents,
        )
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
        for window in 0..b {
            for frame in 0..f {
                let at = |joint: usize| ((window * f + frame) * j + joint) * 3;
                let root = (window * f + frame) * 3;
                let (_, expected) = contract::forward_kinematics(
                    &parents,
                    |k| glam::Vec3::from_array(offsets[k]),
                    |k| contract::euler_to_quat(&angles[at(k)..at(k) + 3]),
                    glam::Vec3::from_slice(&roots[root..root + 3]),
                );
                for (k, e) in expected.iter().enumerate() {
                    for axis in 0..3 {
                        let got = positions[at(k) + axis];
                        assert!(
                            (got - e[axis]).abs() < 1e-5,
                            "window {window} frame {frame} joint {k} axis {axis}: {got} vs {}",
                            e[axis]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn bad_parents_and_weights_are_refused() {
        let ok = PositionLoss {
            weight: 1.0,
            parents: vec![None, Some(0)],
        };
        assert!(ok.validate(2).is_ok());
        assert!(ok.validate(3).is_err());
        let mut bad = ok.clone();
        bad.weight = f32::NAN;
        assert!(bad.validate(2).is_err());
        let mut bad = ok.clone();
        bad.parents = vec![Some(1), None];
        assert!(bad.validate(2).is_err());
        let mut bad = ok;
        bad.parents = vec![None, None];
        assert!(bad.validate(2).is_err());
    }
}
