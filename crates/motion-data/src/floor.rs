//! Standing a retargeted clip on the character's own floor.

use crate::{forward_kinematics, Clip};
use makehuman::Skeleton;

/// The joints a figure stands on.
const CONTACTS: [&str; 4] = ["foot_l", "foot_r", "toe_l", "toe_r"];

/// Moves `clip` up or down (the root's height only) so that its lowest contact joint over the
/// take (feet and toes) is as high as the skeleton's rest pose has it, and returns the shift in
/// metres. The root trajectory of a retargeted take is the source's scaled by the ratio of leg
/// lengths; a body whose hips sit otherwise above its legs than the source's (a cartoon's short
/// legs under a long pelvis) floats or sinks by the difference, which this takes out. Every
/// measure of a window (errors, the encoder's inputs) is relative to its root and unchanged by
/// it. A skeleton without contact joints, or a clip without frames, is left as it is (shift 0).
pub fn stand_on_rest_floor(clip: &mut Clip, skeleton: &Skeleton) -> f32 {
    let contacts: Vec<usize> = CONTACTS
        .iter()
        .filter_map(|name| skeleton.find(name))
        .collect();
    if contacts.is_empty() || clip.root_positions.is_empty() {
        return 0.0;
    }
    let joints = skeleton.joints();
    let rest = contacts
        .iter()
        .map(|&c| joints[c].rest_position.y)
        .fold(f32::INFINITY, f32::min);
    let mut lowest = f32::INFINITY;
    for (rotations, root) in clip.rotations.iter().zip(&clip.root_positions) {
        let (_, positions) = forward_kinematics(skeleton, rotations, *root);
        for &c in &contacts {
            lowest = lowest.min(positions[c].y);
        }
    }
    let shift = rest - lowest;
    if !shift.is_finite() {
        return 0.0;
    }
    for root in &mut clip.root_positions {
        root.y += shift;
    }
    shift
}
