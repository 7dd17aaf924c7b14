//! The prediction put back onto the clip's own skeleton: the user's BVH as it came (every joint,
//! name, OFFSET and channel, at its own frame rate), with the frames inside the gap replaced by
//! the predicted motion.
//!
//! Retargeting gives each mapped source joint's world rotation, up to a turn of the joint's own
//! frame (its rest conventions and roll), to its canonical joint. That turn is measured at the
//! two frames of the source that bound the gap (`E = W_canonical^-1 * T * W_source`, `T` the turn
//! to Y up) and slerped between them; inside the gap each mapped joint takes
//! `W_source = T^-1 * W_predicted * E`. A joint the mapping leaves out (a finger, a twist, a
//! helper) slerps its local rotation between the two bounding frames; the hips go where the
//! predicted root goes, in the source's units and axes (the root's position channels carry the
//! difference). Frames outside the gap keep their channel values exactly.

use std::path::PathBuf;

use anyhow::{bail, Result};
use glam::{DQuat, DVec3, EulerRot, Quat};
use motion_data::{Bvh, Channel, Clip, JointMap, PositionChannels, SourceJoint};

use crate::predict::Body;

/// A clip as it was read, to write results back onto its own skeleton.
#[derive(Clone, Debug)]
pub struct ClipSource {
    /// The clip's file.
    pub path: PathBuf,
    /// The clip as a BVH (a glTF clip converted, on its own skeleton).
    pub bvh: Bvh,
    /// The mapping it was retargeted with.
    pub map: JointMap,
    /// The clip retargeted to the character at its own frame rate (before the resampling the
    /// window was cut from): the canonical pose of every source frame.
    pub canonical: Clip,
    /// A glTF clip's animations, by name (`animationN` for an unnamed one); empty for a BVH.
    pub animations: Vec<String>,
}

/// World rotations of a canonical clip's frame (rest orientations are identity).
fn canonical_world(parents: &[Option<usize>], locals: &[Quat]) -> Vec<Quat> {
    let mut world: Vec<Quat> = Vec::with_capacity(locals.len());
    for (j, local) in locals.iter().enumerate() {
        let w = match parents[j] {
            Some(p) => (world[p] * *local).normalize(),
            None => *local,
        };
        world.push(w);
    }
    world
}

/// The Euler order of a joint's three rotation channels (in file order), if it has three.
fn euler_order(channels: &[Channel]) -> Option<EulerRot> {
    let axes: Vec<char> = channels
        .iter()
        .filter_map(|c| match c {
            Channel::Xrotation => Some('x'),
            Channel::Yrotation => Some('y'),
            Channel::Zrotation => Some('z'),
            _ => None,
        })
        .collect();
    Some(match axes.as_slice() {
        ['x', 'y', 'z'] => EulerRot::XYZ,
        ['x', 'z', 'y'] => EulerRot::XZY,
        ['y', 'x', 'z'] => EulerRot::YXZ,
        ['y', 'z', 'x'] => EulerRot::YZX,
        ['z', 'x', 'y'] => EulerRot::ZXY,
        ['z', 'y', 'x'] => EulerRot::ZYX,
        _ => return None,
    })
}

/// The channel values of one joint for a local rotation and translation, in its channels' order
/// (`previous` supplies any value that cannot be written: rotation channels other than three).
fn joint_channels(
    channels: &[Channel],
    rotation: DQuat,
    translation: DVec3,
    offset: DVec3,
    convention: PositionChannels,
    previous: &[f64],
) -> Vec<f64> {
    let position = match convention {
        PositionChannels::Offset => translation - offset,
        PositionChannels::Absolute => translation,
    };
    let angles = euler_order(channels).map(|order| {
        let (a, b, c) = rotation.to_euler(order);
        [a.to_degrees(), b.to_degrees(), c.to_degrees()]
    });
    let mut next_angle = 0;
    channels
        .iter()
        .zip(previous)
        .map(|(channel, &old)| match channel {
            Channel::Xposition => position.x,
            Channel::Yposition => position.y,
            Channel::Zposition => position.z,
            _ => match angles {
                Some(values) => {
                    next_angle += 1;
                    values[next_angle - 1]
                }
                None => old,
            },
        })
        .collect()
}

/// Each joint's channel range in a frame row.
fn channel_ranges(bvh: &Bvh) -> Vec<std::ops::Range<usize>> {
    let mut start = 0;
    bvh.joints
        .iter()
        .map(|j| {
            let range = start..start + j.channels.len();
            start = range.end;
            range
        })
        .collect()
}

/// The source's frames replaced by a window that starts at `start` (30 fps frames): those
/// strictly between the source frames at or before the last observed frame's time and at or
/// after the first observed frame's after the gap. Returns the two bounding frames.
pub fn bounding_frames(bvh: &Bvh, start: usize) -> (usize, usize) {
    let fps = bvh.fps();
    let window_fps = contract::WINDOW_FPS as f64;
    let before = (start + contract::LAST_OBSERVED) as f64 / window_fps * fps;
    let after = (start + contract::END_MASKED) as f64 / window_fps * fps;
    (
        (before + 1e-6).floor() as usize,
        (after - 1e-6).ceil() as usize,
    )
}

/// Per canonical joint, the source joint it is mapped to (None where it is placed between its
/// neighbours or absent); per source joint, the canonical joint mapped to it.
fn mapped_joints(
    rig: &motion_data::SourceRig,
    n_source: usize,
) -> (Vec<Option<usize>>, Vec<Option<usize>>) {
    let mapped: Vec<Option<usize>> = rig
        .joints
        .iter()
        .map(|s| match s {
            SourceJoint::Mapped(i) => Some(*i),
            _ => None,
        })
        .collect();
    let mut canonical_of = vec![None; n_source];
    for (c, s) in mapped.iter().enumerate() {
        if let Some(s) = *s {
            canonical_of[s] = Some(c);
        }
    }
    (mapped, canonical_of)
}

/// The scale `k` of canonical = k * T * source (file units) + b: the canonical legs' length at
/// rest (thigh to shin to foot, both sides) over the source's, else the mapping's units.
/// `mapped` gives each canonical joint's source joint.
fn root_scale(
    source: &ClipSource,
    skeleton: &makehuman::Skeleton,
    mapped: &[Option<usize>],
) -> f64 {
    let rest_pose = source.bvh.rest_pose(source.map.position_channels);
    let leg = |pos: &dyn Fn(usize) -> Option<DVec3>| -> Option<f64> {
        let mut total = 0.0;
        for side in ["l", "r"] {
            let idx = |name: &str| skeleton.find(&format!("{name}_{side}"));
            let (t, s, f) = (idx("thigh")?, idx("shin")?, idx("foot")?);
            total += (pos(s)? - pos(t)?).length() + (pos(f)? - pos(s)?).length();
        }
        Some(total)
    };
    let source_leg = leg(&|c| mapped[c].map(|s| rest_pose.positions[s]));
    let target_leg = leg(&|c| Some(skeleton.joints()[c].rest_position.as_dvec3()));
    match (source_leg, target_leg) {
        (Some(s), Some(t)) if s > 1e-9 => t / s,
        _ => 1.0 / source.map.units_per_metre,
    }
}

/// `source`'s BVH with the frames inside the gap of the window starting at `start` replaced by
/// `predicted` (the 40-frame window on `body`'s canonical skeleton, 30 fps).
pub fn bvh_on_clip_skeleton(
    source: &ClipSource,
    body: &Body,
    predicted: &Clip,
    start: usize,
) -> Result<Bvh> {
    let bvh = &source.bvh;
    let skeleton = &body.character.skeleton;
    let parents: Vec<Option<usize>> = skeleton.joints().iter().map(|j| j.parent).collect();
    let n_canonical = parents.len();
    if predicted.n_frames() != contract::WINDOW {
        bail!(
            "a window has {} frames, not {}",
            contract::WINDOW,
            predicted.n_frames()
        );
    }
    let rig = source.map.resolve(skeleton, bvh, &source.path)?;
    let canonical = &source.canonical;
    let (before, after) = bounding_frames(bvh, start);
    if after >= bvh.frames.len() || after <= before {
        bail!(
            "{}: the window at {start} (30 fps) ends past the clip's {} frames at {:.1} fps",
            source.path.display(),
            bvh.frames.len(),
            bvh.fps()
        );
    }
    let convention = source.map.position_channels;
    let turn = rig.to_y_up.as_dquat();
    let unturn = turn.inverse();
    // The source joint of each mapped canonical joint and the reverse, and the hips' source joint.
    let (mapped, canonical_of) = mapped_joints(&rig, bvh.joints.len());
    let Some(hips) = mapped[0] else {
        bail!(
            "{}: the root joint is not one of the clip's own joints",
            source.path.display()
        );
    };
    // Root positions: canonical = k * T * source (file units) + b, k from the rest legs.
    let k = root_scale(source, skeleton, &mapped);
    let poses: Vec<_> = [before, after]
        .iter()
        .map(|&f| bvh.pose_as(&bvh.frames[f], convention))
        .collect();
    let b = {
        let mut sum = DVec3::ZERO;
        for (pose, &f) in poses.iter().zip(&[before, after]) {
            sum += canonical.root_positions[f].as_dvec3() - k * (turn * pose.positions[hips]);
        }
        sum / 2.0
    };
    // E per mapped source joint at the two bounding frames.
    let offsets: Vec<Vec<DQuat>> = [before, after]
        .iter()
        .zip(&poses)
        .map(|(&f, pose)| {
            let world = canonical_world(&parents, &canonical.rotations[f]);
            (0..bvh.joints.len())
                .map(|s| match canonical_of[s] {
                    Some(c) => {
                        (world[c].as_dquat().inverse() * turn * pose.rotations[s]).normalize()
                    }
                    None => DQuat::IDENTITY,
                })
                .collect()
        })
        .collect();
    let locals: Vec<Vec<(DQuat, DVec3)>> = [before, after]
        .iter()
        .map(|&f| bvh.local_transforms_as(&bvh.frames[f], convention))
        .collect();
    let ranges = channel_ranges(bvh);
    let mut out = bvh.clone();
    let fps = bvh.fps();
    for frame in before + 1..after {
        let share = (frame - before) as f64 / (after - before) as f64;
        // The predicted canonical pose at this frame's time (window frames, between 9 and 30).
        let at = (frame as f64 / fps * contract::WINDOW_FPS as f64 - start as f64)
            .clamp(contract::LAST_OBSERVED as f64, contract::END_MASKED as f64);
        let f0 = (at.floor() as usize).min(contract::END_MASKED - 1);
        let t = (at - f0 as f64) as f32;
        let pose_locals: Vec<Quat> = (0..n_canonical)
            .map(|c| {
                predicted.rotations[f0][c]
                    .slerp(predicted.rotations[f0 + 1][c], t)
                    .normalize()
            })
            .collect();
        let root = predicted.root_positions[f0].lerp(predicted.root_positions[f0 + 1], t);
        let world_canonical = canonical_world(&parents, &pose_locals);
        // Parents first: the new world rotation and position of every source joint.
        let mut world: Vec<DQuat> = Vec::with_capacity(bvh.joints.len());
        let mut position: Vec<DVec3> = Vec::with_capacity(bvh.joints.len());
        let mut new_locals: Vec<(DQuat, DVec3)> = Vec::with_capacity(bvh.joints.len());
        for (s, joint) in bvh.joints.iter().enumerate() {
            let translation = locals[0][s].1.lerp(locals[1][s].1, share);
            let parent_world = joint.parent.map(|p| world[p]).unwrap_or(DQuat::IDENTITY);
            let rotation = match canonical_of[s] {
                Some(c) => {
                    let e = offsets[0][s].slerp(offsets[1][s], share);
                    let w = (unturn * world_canonical[c].as_dquat() * e).normalize();
                    (parent_world.inverse() * w).normalize()
                }
                None => locals[0][s].0.slerp(locals[1][s].0, share).normalize(),
            };
            let w = (parent_world * rotation).normalize();
            let p = match joint.parent {
                Some(parent) => position[parent] + parent_world * translation,
                None => translation,
            };
            world.push(w);
            position.push(p);
            new_locals.push((rotation, translation));
        }
        // The hips where the predicted root is: the BVH root's translation carries the difference.
        let target = unturn * ((root.as_dvec3() - b) / k);
        let shift = target - position[hips];
        new_locals[0].1 += shift;
        let row = &mut out.frames[frame];
        for (s, joint) in bvh.joints.iter().enumerate() {
            let range = ranges[s].clone();
            let values = joint_channels(
                &joint.channels,
                new_locals[s].0,
                new_locals[s].1,
                joint.offset,
                convention,
                &row[range.clone()],
            );
            row[range].copy_from_slice(&values);
        }
    }
    // No channel without a value: a non-finite one means a degenerate source.
    if let Some(frame) = out
        .frames
        .iter()
        .position(|r| !r.iter().all(|v| v.is_finite()))
    {
        bail!(
            "{}: frame {frame} of the result on the clip's skeleton is not finite",
            source.path.display()
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_order_writes_the_rotation_it_reads() {
        let rotation = DQuat::from_euler(EulerRot::YXZ, 0.4, -0.7, 1.1);
        let orders = [
            [Channel::Zrotation, Channel::Xrotation, Channel::Yrotation],
            [Channel::Xrotation, Channel::Yrotation, Channel::Zrotation],
            [Channel::Yrotation, Channel::Zrotation, Channel::Xrotation],
            [Channel::Zrotation, Channel::Yrotation, Channel::Xrotation],
        ];
        for order in orders {
            let mut channels = vec![Channel::Xposition, Channel::Yposition, Channel::Zposition];
            channels.extend(order);
            let values = joint_channels(
                &channels,
                rotation,
                DVec3::new(1.0, 2.0, 3.0),
                DVec3::new(0.5, 0.5, 0.5),
                PositionChannels::Offset,
                &[0.0; 6],
            );
            assert_eq!(&values[..3], &[0.5, 1.5, 2.5]);
            let bvh = Bvh {
                joints: vec![motion_data::BvhJoint {
                    name: "root".into(),
                    parent: None,
                    offset: DVec3::new(0.5, 0.5, 0.5),
                    channels: channels.clone(),
                    end_site: None,
                }],
                frame_time: 1.0 / 30.0,
                frames: vec![values.clone()],
            };
            let (back, translation) = bvh.local_transforms(&values)[0];
            assert!(back.dot(rotation).abs() > 1.0 - 1e-9, "{order:?}");
            assert!((translation - DVec3::new(1.0, 2.0, 3.0)).length() < 1e-12);
        }
    }

    #[test]
    fn the_bounding_frames_are_the_observed_ends_at_any_rate() {
        let bvh = |fps: f64| Bvh {
            joints: Vec::new(),
            frame_time: 1.0 / fps,
            frames: Vec::new(),
        };
        assert_eq!(bounding_frames(&bvh(30.0), 5), (14, 35));
        assert_eq!(bounding_frames(&bvh(120.0), 5), (56, 140));
        // 50 fps: frame 9 of the window at 0.3 s is source frame 15; frame 30 at 1.0 s is 50.
        assert_eq!(bounding_frames(&bvh(50.0), 0), (15, 50));
    }
}
