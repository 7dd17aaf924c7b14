//! Guessing the joint mapping of a skeleton nobody wrote a mapping for: by its joints' names where
//! they follow a convention, by the tree's shape and the rest pose where they do not.
//!
//! The extremities come first: the head, the hands and the feet, found by name ("Head",
//! "mixamorig:LeftHand", "CC_Base_R_Foot", "DEF-hand.L", "J_Bip_L_Foot", "foot_l", "lHand",
//! "mWristLeft", "Bip01 L Foot", ...) or, failing names, from the rest pose (the up axis is the one
//! along which the two lowest far-apart leaves, the feet, sit at one height; the head is the
//! highest leaf, the hands the outermost leaves on either side). The hips are the common ancestor
//! of the feet and the head, the chest that of the hands. Each limb is then the path from its
//! branching joint to its extremity: its joints are named by role where the names are unambiguous
//! (upper arm, forearm; thigh, shin), else the two longest adjacent bones are taken as the upper
//! and lower limb. Joints that coincide with their parent (zero-length bones) are never chosen
//! where a later joint at the same place exists. Canonical joints the rig does not have (a second
//! spine joint, a neck, clavicles, toes) are left out of the mapping: see
//! [`crate::SourceJoint`].

use std::collections::BTreeMap;

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

/// A source's up axis, in its own coordinates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
pub enum Up {
    /// +X.
    #[serde(rename = "x")]
    PosX,
    /// -X.
    #[serde(rename = "-x")]
    NegX,
    /// +Y (glTF's, and most BVH files').
    #[default]
    #[serde(rename = "y")]
    PosY,
    /// -Y.
    #[serde(rename = "-y")]
    NegY,
    /// +Z (Blender's, 3ds Max's).
    #[serde(rename = "z")]
    PosZ,
    /// -Z.
    #[serde(rename = "-z")]
    NegZ,
}

impl Up {
    /// The axis as a unit vector.
    pub fn vector(self) -> Vec3 {
        match self {
            Up::PosX => Vec3::X,
            Up::NegX => -Vec3::X,
            Up::PosY => Vec3::Y,
            Up::NegY => -Vec3::Y,
            Up::PosZ => Vec3::Z,
            Up::NegZ => -Vec3::Z,
        }
    }

    /// The rotation taking this axis to +Y (the smallest one; +Z goes to +Y and -Y to +Z, so a
    /// Z-up figure facing -Y ends facing +Z).
    pub fn to_y_up(self) -> Quat {
        match self {
            Up::PosY => Quat::IDENTITY,
            Up::NegY => Quat::from_rotation_x(std::f32::consts::PI),
            other => Quat::from_rotation_arc(other.vector(), Vec3::Y),
        }
    }

    /// Its name in a mapping file.
    pub fn name(self) -> &'static str {
        match self {
            Up::PosX => "x",
            Up::NegX => "-x",
            Up::PosY => "y",
            Up::NegY => "-y",
            Up::PosZ => "z",
            Up::NegZ => "-z",
        }
    }

    fn nearest(v: Vec3) -> Up {
        let a = v.abs();
        if a.x >= a.y && a.x >= a.z {
            if v.x >= 0.0 {
                Up::PosX
            } else {
                Up::NegX
            }
        } else if a.y >= a.z {
            if v.y >= 0.0 {
                Up::PosY
            } else {
                Up::NegY
            }
        } else if v.z >= 0.0 {
            Up::PosZ
        } else {
            Up::NegZ
        }
    }
}

/// A skeleton as the guesser sees it.
#[derive(Clone, Debug)]
pub struct RigTree {
    /// Joint names.
    pub names: Vec<String>,
    /// Parent of each joint (parents come first).
    pub parents: Vec<Option<usize>>,
    /// World rest positions, in the source's units and axes.
    pub rest: Vec<Vec3>,
    /// Leaves that carry no skin (end nubs such as "HeadTop_End"): never chosen as a joint.
    pub nub: Vec<bool>,
    /// Joints that move the skin (some vertex is weighted to them); every joint of a BVH. Of two
    /// joints a name gives the same role, the one that moves the skin is the body's: the other
    /// is a control rig's ("Foot_IK_Left" beside "mixamorig:LeftFoot").
    pub deforming: Vec<bool>,
}

/// What [`guess`] chose.
#[derive(Clone, Debug)]
pub struct Guess {
    /// Canonical joint -> source joint name (canonical joints the rig lacks are absent).
    pub joints: BTreeMap<String, String>,
    /// Canonical joints the rig lacks.
    pub missing: Vec<String>,
    /// The source's up axis.
    pub up: Up,
    /// The rest pose's height along `up`, in source units (lowest foot joint to the head).
    pub height: f32,
    /// How the extremities were found: "names" or "shape".
    pub found_by: &'static str,
}

mod names;

pub use names::name_words;
use names::{role_of, side_and_core, Role, Side};

struct Tree<'a> {
    rig: &'a RigTree,
    children: Vec<Vec<usize>>,
    depth: Vec<usize>,
    sides: Vec<Option<Side>>,
    roles: Vec<Option<Role>>,
}

impl<'a> Tree<'a> {
    fn new(rig: &'a RigTree) -> Self {
        let n = rig.names.len();
        let mut children = vec![Vec::new(); n];
        let mut depth = vec![0; n];
        for j in 0..n {
            if let Some(p) = rig.parents[j].filter(|&p| p < j) {
                children[p].push(j);
                depth[j] = depth[p] + 1;
            }
        }
        let (sides, roles) = rig
            .names
            .iter()
            .map(|name| {
                let (side, core) = side_and_core(name);
                (side, role_of(&core, side))
            })
            .unzip();
        Tree {
            rig,
            children,
            depth,
            sides,
            roles,
        }
    }

    fn parent(&self, j: usize) -> Option<usize> {
        self.rig.parents[j].filter(|&p| p < j)
    }

    fn ancestors(&self, j: usize) -> Vec<usize> {
        let mut out = vec![j];
        let mut cursor = j;
        while let Some(p) = self.parent(cursor) {
            out.push(p);
            cursor = p;
        }
        out
    }

    fn lca(&self, a: usize, b: usize) -> Option<usize> {
        let above_a = self.ancestors(a);
        self.ancestors(b).into_iter().find(|x| above_a.contains(x))
    }

    /// Joints strictly below `top` down to `bottom` (inclusive), top first.
    fn path(&self, top: usize, bottom: usize) -> Option<Vec<usize>> {
        let mut out = Vec::new();
        let mut cursor = bottom;
        while cursor != top {
            out.push(cursor);
            cursor = self.parent(cursor)?;
        }
        out.reverse();
        Some(out)
    }

    fn is_leaf(&self, j: usize) -> bool {
        self.children[j].is_empty()
    }

    /// The shallowest joint of a role and side, one that moves the skin before one that does
    /// not.
    fn named(&self, role: Role, side: Option<Side>) -> Option<usize> {
        (0..self.rig.names.len())
            .filter(|&j| self.roles[j] == Some(role) && self.sides[j] == side)
            .min_by_key(|&j| (!self.rig.deforming[j], self.depth[j], j))
    }
}

/// The joints of a path with those that coincide with the next one dropped (a zero-length bone
/// keeps its lower joint), `start` the point the path hangs from.
fn distinct(tree: &Tree, start: usize, path: &[usize], tolerance: f32) -> Vec<usize> {
    let rest = &tree.rig.rest;
    let mut out: Vec<usize> = Vec::new();
    for (i, &j) in path.iter().enumerate() {
        let next_same = path
            .get(i + 1)
            .is_some_and(|&k| rest[k].distance(rest[j]) < tolerance);
        let at_start = rest[j].distance(rest[start]) < tolerance;
        if next_same || (at_start && i + 1 < path.len()) {
            continue;
        }
        out.push(j);
    }
    out
}

struct Limb {
    root: Option<usize>,
    upper: usize,
    lower: usize,
    end: usize,
}

/// Names the joints of a limb hanging from `attach` down to `end` (the hand or foot when named,
/// else the limb's outermost leaf). `upper_roles`/`lower_roles` are the name roles of its two long
/// bones; `root_role` that of the joint before them (clavicle).
fn limb(
    tree: &Tree,
    attach: usize,
    end: usize,
    end_named: bool,
    arm: bool,
    tolerance: f32,
) -> Option<Limb> {
    let full = tree.path(attach, end)?;
    let joints = distinct(tree, attach, &full, tolerance);
    // By name: the first joint of each role, in order.
    let first = |pred: &dyn Fn(Role) -> bool| -> Option<usize> {
        joints.iter().position(|&j| tree.roles[j].is_some_and(pred))
    };
    if end_named {
        let end_pos = joints.len() - 1;
        let (upper, lower, root) = if arm {
            let has_clavicle = first(&|r| r == Role::Clavicle).is_some();
            let has_forearm = first(&|r| r == Role::Forearm).is_some();
            let upper = first(&|r| {
                r == Role::UpperArm
                    || (r == Role::Shoulder && has_clavicle)
                    || (r == Role::Arm && has_forearm)
            });
            let lower = first(&|r| r == Role::Forearm);
            let root = first(&|r| r == Role::Clavicle || (r == Role::Shoulder && !has_clavicle));
            (upper, lower, root)
        } else {
            let has_thigh = first(&|r| r == Role::Thigh).is_some();
            let upper = first(&|r| r == Role::Thigh || (r == Role::SideHip && !has_thigh));
            let lower = first(&|r| r == Role::Shin || (r == Role::Leg && upper.is_some()));
            (upper, lower, None)
        };
        if let (Some(u), Some(l)) = (upper, lower) {
            if u < l && l < end_pos && root.is_none_or(|r| r < u) {
                return Some(Limb {
                    root: root.map(|r| joints[r]),
                    upper: joints[u],
                    lower: joints[l],
                    end: joints[end_pos],
                });
            }
        }
    }
    // By shape: the two longest adjacent bones are the upper and lower limb; the end is the joint
    // after them (the hand or foot named, if it was). points[0] is `attach`, points[i] joints[i-1];
    // bone k runs from points[k-1] to points[k]. Bones k and k+1 are the limb: the upper joint is
    // joints[k-2] (so k >= 2), the end joints[k] (so k + 1 <= m).
    let rest = &tree.rig.rest;
    let m = joints.len();
    if m < 3 {
        return None;
    }
    let points: Vec<Vec3> = std::iter::once(rest[attach])
        .chain(joints.iter().map(|&j| rest[j]))
        .collect();
    let bone = |k: usize| points[k].distance(points[k - 1]);
    let candidates: Vec<usize> = if end_named {
        vec![m - 1]
    } else {
        (2..m).collect()
    };
    let k = candidates
        .into_iter()
        .max_by(|&a, &b| (bone(a) + bone(a + 1)).total_cmp(&(bone(b) + bone(b + 1))))?;
    Some(Limb {
        root: (k >= 3).then(|| joints[k - 3]),
        upper: joints[k - 2],
        lower: joints[k - 1],
        end: joints[k],
    })
}

/// Guesses the mapping of a skeleton to the canonical joints; an error says what could not be
/// found and lists the skeleton's joints.
pub fn guess(rig: &RigTree) -> Result<Guess, String> {
    // Names that lead nowhere (a "Foot.L" that is an IK target under the root) give way to the
    // shape.
    guess_with(rig, true).or_else(|by_names| guess_with(rig, false).map_err(|_| by_names))
}

fn guess_with(rig: &RigTree, use_names: bool) -> Result<Guess, String> {
    let n = rig.names.len();
    if n < 8 {
        return Err(format!(
            "{n} joints are too few for a body (hips, spine, head, two arms and two legs)"
        ));
    }
    let tree = Tree::new(rig);
    let limbs_named = (
        tree.named(Role::Hand, Some(Side::Left)),
        tree.named(Role::Hand, Some(Side::Right)),
        tree.named(Role::Foot, Some(Side::Left)),
        tree.named(Role::Foot, Some(Side::Right)),
    );
    let (hand_l, hand_r, foot_l, foot_r, by_name) = match limbs_named {
        (Some(hl), Some(hr), Some(fl), Some(fr)) if use_names => (hl, hr, fl, fr, true),
        _ => {
            let (_, hl, hr, fl, fr) = extremities_by_shape(&tree)?;
            (hl, hr, fl, fr, false)
        }
    };
    // The head by name, else the highest joint above the hands' common ancestor outside the arms.
    let head_named = tree.named(Role::Head, None).filter(|&h| {
        use_names
            && tree
                .lca(hand_l, hand_r)
                .is_some_and(|chest| tree.ancestors(h).contains(&chest))
    });
    let head = match head_named {
        Some(h) => h,
        None => head_by_shape(rig, &tree, (hand_l, hand_r), (foot_l, foot_r))?,
    };
    let found_by = match (by_name, head_named.is_some()) {
        (true, true) => "names",
        (false, false) => "shape",
        _ => "names and shape",
    };
    let (shin_l, shin_r) = if by_name {
        (
            detached_shin(&tree, foot_l, Side::Left),
            detached_shin(&tree, foot_r, Side::Right),
        )
    } else {
        (None, None)
    };
    let hips = tree
        .lca(shin_l.unwrap_or(foot_l), shin_r.unwrap_or(foot_r))
        .and_then(|legs| tree.lca(legs, head))
        .ok_or("the feet and the head have no common ancestor")?;
    let chest = tree
        .lca(hand_l, hand_r)
        .ok_or("the hands have no common ancestor")?;
    if !tree.ancestors(head).contains(&chest) || !tree.ancestors(chest).contains(&hips) {
        return Err(format!(
            "the hands' common ancestor '{}' is not on the way from the hips '{}' to the head '{}'",
            rig.names[chest], rig.names[hips], rig.names[head]
        ));
    }
    let up_vector =
        (rig.rest[head] - (rig.rest[foot_l] + rig.rest[foot_r]) * 0.5).normalize_or_zero();
    let up = Up::nearest(up_vector);
    let lowest = (0..n)
        .filter(|&j| {
            let above = tree.ancestors(j);
            above.contains(&foot_l) || above.contains(&foot_r)
        })
        .map(|j| rig.rest[j].dot(up.vector()))
        .fold(f32::INFINITY, f32::min);
    let height = rig.rest[head].dot(up.vector()) - lowest;
    if !(height.is_finite() && height > 0.0) {
        return Err("the rest pose has no height between its feet and its head".into());
    }
    let tolerance = 0.005 * height;
    let mut joints: BTreeMap<String, usize> = BTreeMap::new();
    joints.insert("hips".into(), hips);
    joints.insert("chest".into(), chest);
    // Spine: the distinct joints between the hips and the chest, at about a third and two thirds.
    let spine = distinct(
        &tree,
        hips,
        &tree.path(hips, chest).unwrap_or_default(),
        tolerance,
    );
    let spine: Vec<usize> = spine.into_iter().filter(|&j| j != chest).collect();
    match spine.len() {
        0 => {}
        1 => {
            joints.insert("spine".into(), spine[0]);
        }
        k => {
            joints.insert("spine".into(), spine[0]);
            joints.insert(
                "spine1".into(),
                spine[(k * 2).div_ceil(3).min(k - 1).max(1)],
            );
        }
    }
    // Neck and head.
    let neck_path = distinct(
        &tree,
        chest,
        &tree.path(chest, head).unwrap_or_default(),
        tolerance,
    );
    if neck_path.is_empty() {
        return Err("nothing lies between the chest and the head".into());
    }
    let head_joint = head;
    joints.insert("head".into(), head_joint);
    if let Some(&neck) = neck_path.first().filter(|&&j| j != head_joint) {
        joints.insert("neck".into(), neck);
    }
    for (side, hand, foot, detached_shin) in
        [("l", hand_l, foot_l, shin_l), ("r", hand_r, foot_r, shin_r)]
    {
        let arm = limb(&tree, chest, hand, by_name, true, tolerance).ok_or_else(|| {
            format!(
                "the arm from '{}' to '{}' has too few joints (a clavicle or shoulder, an elbow, a hand)",
                rig.names[chest], rig.names[hand]
            )
        })?;
        if let Some(root) = arm.root {
            joints.insert(format!("clavicle_{side}"), root);
        }
        joints.insert(format!("upperarm_{side}"), arm.upper);
        joints.insert(format!("forearm_{side}"), arm.lower);
        joints.insert(format!("hand_{side}"), arm.end);
        let leg = leg_of(rig, &tree, hips, foot, detached_shin, by_name, tolerance)?;
        joints.insert(format!("thigh_{side}"), leg.upper);
        joints.insert(format!("shin_{side}"), leg.lower);
        joints.insert(format!("foot_{side}"), leg.end);
        let toe = toe_of(rig, &tree, leg.end, tolerance);
        if let Some(toe) = toe {
            joints.insert(format!("toe_{side}"), toe);
        }
    }
    finish(rig, joints, up, height, found_by)
}

/// The head by the rig's shape: the highest leaf above the chest (the hands' common ancestor)
/// outside the arms, then down its path to the first joint past the neck where the tree branches
/// (the face's joints hang from the head).
fn head_by_shape(
    rig: &RigTree,
    tree: &Tree,
    (hand_l, hand_r): (usize, usize),
    (foot_l, foot_r): (usize, usize),
) -> Result<usize, String> {
    let n = rig.names.len();
    let chest = tree
        .lca(hand_l, hand_r)
        .ok_or("the hands have no common ancestor")?;
    let (arm_l, arm_r) = (tree.ancestors(hand_l), tree.ancestors(hand_r));
    let up = (rig.rest[chest] - (rig.rest[foot_l] + rig.rest[foot_r]) * 0.5).normalize_or_zero();
    let top = (chest + 1..n)
        .filter(|&j| {
            let above = tree.ancestors(j);
            above.contains(&chest)
                && !above.contains(&hand_l)
                && !above.contains(&hand_r)
                && !arm_l.contains(&j)
                && !arm_r.contains(&j)
                && tree.is_leaf(j)
                && !rig.nub[j]
        })
        .max_by(|&a, &b| rig.rest[a].dot(up).total_cmp(&rig.rest[b].dot(up)))
        .ok_or("nothing above the chest stands for a head")?;
    let path = tree.path(chest, top).unwrap_or_default();
    let branches = |j: usize| {
        tree.children[j]
            .iter()
            .filter(|&&c| !(rig.nub[c] && tree.is_leaf(c)))
            .count()
            >= 2
    };
    let mut head = path
        .iter()
        .skip(1)
        .copied()
        .find(|&j| branches(j))
        .unwrap_or(top);
    // A helper at the head's own place (a face root) stands for the head: take the head.
    let scale = rig.rest[top]
        .distance(rig.rest[chest])
        .max(f32::MIN_POSITIVE);
    while let Some(p) = tree
        .parent(head)
        .filter(|&p| p != chest && path.contains(&p))
    {
        if rig.rest[p].distance(rig.rest[head]) > 0.01 * scale {
            break;
        }
        head = p;
    }
    Ok(head)
}

/// A foot named so that hangs from no leg (a game rig's IK "Foot.L" under its root) while a shin
/// of its side ends with no foot below: the leg is that shin's, the foot joins it.
fn detached_shin(tree: &Tree, foot: usize, side: Side) -> Option<usize> {
    let n = tree.roles.len();
    let leg_role = |j: usize| {
        matches!(
            tree.roles[j],
            Some(Role::Thigh | Role::Shin | Role::Leg | Role::SideHip)
        )
    };
    if tree.ancestors(foot).into_iter().any(leg_role) {
        return None;
    }
    let shin = tree
        .named(Role::Shin, Some(side))
        .or_else(|| tree.named(Role::Leg, Some(side)))?;
    let below_shin_is_foot = (shin + 1..n)
        .any(|j| tree.roles[j] == Some(Role::Foot) && tree.ancestors(j).contains(&shin));
    (!below_shin_is_foot).then_some(shin)
}

/// The leg from the hips to `foot`: the thigh, shin and foot, the shin given when the foot is a
/// detached one ([`detached_shin`]).
fn leg_of(
    rig: &RigTree,
    tree: &Tree,
    hips: usize,
    foot: usize,
    detached_shin: Option<usize>,
    by_name: bool,
    tolerance: f32,
) -> Result<Limb, String> {
    Ok(match detached_shin {
        Some(shin) => {
            // The thigh: named so on the way to the shin, else the shin's parent.
            let path = tree.path(hips, shin).unwrap_or_default();
            let thigh = path
                .iter()
                .copied()
                .find(|&j| matches!(tree.roles[j], Some(Role::Thigh | Role::SideHip)))
                .or_else(|| tree.parent(shin).filter(|&p| p != hips))
                .ok_or_else(|| format!("the leg above '{}' has no thigh", rig.names[shin]))?;
            Limb {
                root: None,
                upper: thigh,
                lower: shin,
                end: foot,
            }
        }
        None => limb(tree, hips, foot, by_name, false, tolerance).ok_or_else(|| {
            format!(
                "the leg from '{}' to '{}' has too few joints (a thigh, a knee, a foot)",
                rig.names[hips], rig.names[foot]
            )
        })?,
    })
}

/// The guess from its joints (canonical name to source joint), once no source joint stands for
/// two canonical ones.
fn finish(
    rig: &RigTree,
    joints: BTreeMap<String, usize>,
    up: Up,
    height: f32,
    found_by: &'static str,
) -> Result<Guess, String> {
    let mut seen: BTreeMap<usize, &str> = BTreeMap::new();
    for (canonical, &source) in &joints {
        if let Some(other) = seen.insert(source, canonical) {
            return Err(format!(
                "'{}' would be both {other} and {canonical}",
                rig.names[source]
            ));
        }
    }
    let missing = makehuman::CANONICAL_JOINTS
        .iter()
        .map(|(c, _)| c.to_string())
        .filter(|c| !joints.contains_key(c))
        .collect();
    Ok(Guess {
        joints: joints
            .into_iter()
            .map(|(c, s)| (c, rig.names[s].clone()))
            .collect(),
        missing,
        up,
        height,
        found_by,
    })
}

/// The toe below `foot`: a joint named so, else the foot's first child that is not a nub nor at
/// the foot's place.
fn toe_of(rig: &RigTree, tree: &Tree, foot: usize, tolerance: f32) -> Option<usize> {
    let n = rig.names.len();
    let below: Vec<usize> = (foot + 1..n)
        .filter(|&j| tree.ancestors(j).contains(&foot) && !rig.nub[j])
        .collect();
    below
        .iter()
        .copied()
        .filter(|&j| tree.roles[j] == Some(Role::Toe))
        .min_by_key(|&j| tree.depth[j])
        .or_else(|| {
            tree.children[foot]
                .iter()
                .copied()
                .filter(|&c| {
                    !rig.nub[c]
                        && rig.rest[c].distance(rig.rest[foot]) >= tolerance
                        && !name_words(&rig.names[c])
                            .iter()
                            .any(|w| matches!(w.as_str(), "heel" | "end" | "nub" | "tip" | "site"))
                })
                .max_by(|&a, &b| {
                    // The toe carries the toes' joints; the farthest breaks a tie.
                    let size =
                        |c: usize| (c..n).filter(|&k| tree.ancestors(k).contains(&c)).count();
                    let d = |c: usize| rig.rest[c].distance(rig.rest[foot]);
                    size(a).cmp(&size(b)).then(d(a).total_cmp(&d(b)))
                })
        })
}

/// The head, hands and feet from the rest pose alone: (head, hand_l, hand_r, foot_l, foot_r), the
/// hands and feet being the ends of their limbs.
fn extremities_by_shape(tree: &Tree) -> Result<(usize, usize, usize, usize, usize), String> {
    let rig = tree.rig;
    let leaves: Vec<usize> = (0..rig.names.len())
        .filter(|&j| tree.is_leaf(j) && !rig.nub[j])
        .collect();
    let leaves: Vec<usize> = if leaves.len() >= 5 {
        leaves
    } else {
        (0..rig.names.len()).filter(|&j| tree.is_leaf(j)).collect()
    };
    let (min, max) = rig.rest.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    let extent = max - min;
    let largest = extent.max_element();
    if !(largest.is_finite() && largest > 0.0) {
        return Err("the rest pose has no extent".into());
    }
    // The up axis: the one along which the two lowest far-apart leaves (the feet) sit at one
    // height.
    let mut best: Option<(f32, Vec3, usize, usize)> = None;
    for axis in [Vec3::X, Vec3::Y, Vec3::Z] {
        if extent.dot(axis) < 0.6 * largest {
            continue;
        }
        for up in [axis, -axis] {
            let mut sorted = leaves.clone();
            sorted.sort_by(|&a, &b| rig.rest[a].dot(up).total_cmp(&rig.rest[b].dot(up)));
            let first = sorted[0];
            let Some(&second) = sorted[1..]
                .iter()
                .find(|&&j| rig.rest[j].distance(rig.rest[first]) > 0.08 * largest)
            else {
                continue;
            };
            let gap = (rig.rest[second].dot(up) - rig.rest[first].dot(up)).abs();
            // A walking take's first frame may have one foot off the floor.
            if gap > 0.1 * largest {
                continue;
            }
            let span = extent.dot(axis);
            if best.is_none_or(|(s, ..)| span > s) {
                best = Some((span, up, first, second));
            }
        }
    }
    let (_, up, foot_a, foot_b) = best.ok_or(
        "no rest-pose axis has two feet at one height (is the rest pose a standing figure?)",
    )?;
    let height_of = |j: usize| rig.rest[j].dot(up);
    let head = *leaves
        .iter()
        .max_by(|&&a, &&b| height_of(a).total_cmp(&height_of(b)))
        .expect("leaves");
    let hips = tree
        .lca(foot_a, foot_b)
        .ok_or("the feet have no common ancestor")?;
    // Lateral: between the tops of the legs (a walking figure's stride may be wider than its
    // hips); forward is where the toes point, else glTF's convention (facing +Z).
    let leg_point = |foot: usize| {
        tree.path(hips, foot)
            .unwrap_or_default()
            .into_iter()
            .find(|&j| rig.rest[j].distance(rig.rest[hips]) > 0.02 * largest)
            .map(|j| rig.rest[j])
            .unwrap_or(rig.rest[foot])
    };
    let flat = |v: Vec3| v - up * v.dot(up);
    let across = flat(leg_point(foot_a) - leg_point(foot_b)).normalize_or_zero();
    if across == Vec3::ZERO {
        return Err("the legs of the rest pose are not side by side".into());
    }
    let forward_if_a_left = across.cross(up);
    let toes_ahead =
        flat((rig.rest[foot_a] + rig.rest[foot_b]) * 0.5 - rig.rest[hips]).dot(forward_if_a_left);
    let a_left = if toes_ahead.abs() > 0.02 * largest {
        toes_ahead > 0.0
    } else {
        across.dot(up.cross(Vec3::Z)) >= 0.0
    };
    let left = if a_left { across } else { -across };
    let leg_side = |foot: usize| leg_point(foot).dot(left);
    let (foot_l, foot_r) = if leg_side(foot_a) >= leg_side(foot_b) {
        (foot_a, foot_b)
    } else {
        (foot_b, foot_a)
    };
    // Every leaf of either leg (the subtree below the feet's common ancestor towards each foot)
    // is out.
    let leg_top = |foot: usize| {
        tree.path(hips, foot)
            .and_then(|p| p.first().copied())
            .unwrap_or(foot)
    };
    let (top_l, top_r) = (leg_top(foot_l), leg_top(foot_r));
    let candidates: Vec<usize> = leaves
        .iter()
        .copied()
        .filter(|&j| j != head)
        .filter(|&j| {
            let a = tree.ancestors(j);
            !a.contains(&top_l) && !a.contains(&top_r)
        })
        .collect();
    let outermost = |sign: f32| {
        candidates.iter().copied().max_by(|&a, &b| {
            (rig.rest[a].dot(left) * sign).total_cmp(&(rig.rest[b].dot(left) * sign))
        })
    };
    let (hand_l, hand_r) = match (outermost(1.0), outermost(-1.0)) {
        (Some(l), Some(r)) if l != r => (l, r),
        _ => return Err("no two hands stand out on either side of the rest pose".into()),
    };
    // The outermost leaf picks the arm; the arm's end is its leaf farthest along the bones from
    // the chest (a fingertip, not an elbow's helper joint).
    let chest = tree
        .lca(hand_l, hand_r)
        .ok_or("the hands have no common ancestor")?;
    let along = |leaf: usize| -> f32 {
        tree.path(chest, leaf)
            .unwrap_or_default()
            .iter()
            .map(|&j| {
                let p = tree.parent(j).unwrap_or(j);
                rig.rest[j].distance(rig.rest[p])
            })
            .sum()
    };
    let arm_end = |hand: usize| -> usize {
        let Some(top) = tree.path(chest, hand).and_then(|p| p.first().copied()) else {
            return hand;
        };
        candidates
            .iter()
            .copied()
            .filter(|&j| tree.ancestors(j).contains(&top))
            .max_by(|&a, &b| along(a).total_cmp(&along(b)))
            .unwrap_or(hand)
    };
    let (hand_l, hand_r) = (arm_end(hand_l), arm_end(hand_r));
    Ok((head, hand_l, hand_r, foot_l, foot_r))
}

impl RigTree {
    /// A BVH hierarchy's tree, posed as in its first frame: the pose of every channel at zero
    /// is whatever the rig's bone frames make it (a Character Creator rig's is not upright), the
    /// first frame is a body as captured.
    pub fn of_bvh(bvh: &crate::Bvh) -> Self {
        let pose = match bvh.frames.first() {
            Some(frame) => bvh.pose(frame),
            None => bvh.rest_pose(crate::PositionChannels::Offset),
        };
        RigTree {
            names: bvh.joints.iter().map(|j| j.name.clone()).collect(),
            parents: bvh.joints.iter().map(|j| j.parent).collect(),
            rest: pose.positions.iter().map(|p| p.as_vec3()).collect(),
            nub: vec![false; bvh.joints.len()],
            deforming: vec![true; bvh.joints.len()],
        }
    }

    /// A character's tree; leaves that no vertex is weighted to are nubs.
    pub fn of_character(character: &makehuman::Character) -> Self {
        let skeleton = &character.skeleton;
        let mut weighted = vec![false; skeleton.len()];
        for (joints, weights) in character.mesh.joints.iter().zip(&character.mesh.weights) {
            for (j, w) in joints.iter().zip(weights) {
                if *w > 0.0 {
                    if let Some(slot) = weighted.get_mut(*j as usize) {
                        *slot = true;
                    }
                }
            }
        }
        let has_children: Vec<bool> = (0..skeleton.len())
            .map(|j| !skeleton.children(j).is_empty())
            .collect();
        RigTree {
            names: skeleton.names(),
            parents: skeleton.joints().iter().map(|j| j.parent).collect(),
            rest: skeleton.joints().iter().map(|j| j.rest_position).collect(),
            nub: (0..skeleton.len())
                .map(|j| !has_children[j] && !weighted[j])
                .collect(),
            deforming: weighted,
        }
    }
}

/// The words of a guessed mapping as a TOML file the user can edit and pass back.
pub fn mapping_toml(
    name: &str,
    units_per_metre: f64,
    up: Up,
    joints: &BTreeMap<String, String>,
    missing: &[String],
    source: &str,
) -> String {
    let mut out = format!(
        "# Joint mapping guessed for {source}: canonical joint = \"the file's joint\".\n\
         # Edit it and pass it back with --mapping (a clip) or --character-mapping (a character).\n\
         name = {name:?}\n\
         # Source units per metre (1 for metres, 100 for centimetres, 39.37 for inches).\n\
         units_per_metre = {units_per_metre}\n\
         # The source's up axis: y, z, x, -y, -z or -x.\n\
         up = \"{}\"\n\n[joints]\n",
        up.name()
    );
    for (canonical, _) in makehuman::CANONICAL_JOINTS {
        match joints.get(canonical) {
            Some(source) => out.push_str(&format!("{canonical} = {source:?}\n")),
            None if missing.iter().any(|m| m == canonical) => out.push_str(&format!(
                "# {canonical}: the rig has none (placed between its neighbours, or held with its parent)\n"
            )),
            None => {}
        }
    }
    out
}
