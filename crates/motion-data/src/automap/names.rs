//! Joint names: their words, their side and the role a rig's naming conventions give them.

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Side {
    Left,
    Right,
}

/// The lowercase words of a joint name: the namespace ("mixamorig:", "Armature|") dropped, split at
/// separators, case changes and digits.
pub fn name_words(name: &str) -> Vec<String> {
    let base = name.rsplit([':', '|']).next().unwrap_or(name);
    let chars: Vec<char> = base.chars().collect();
    let mut words = Vec::new();
    let mut current = String::new();
    for (i, &c) in chars.iter().enumerate() {
        if !c.is_alphanumeric() {
            if !current.is_empty() {
                words.push(std::mem::take(&mut current));
            }
            continue;
        }
        if let Some(&prev) = i.checked_sub(1).and_then(|p| chars.get(p)) {
            let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
            let boundary = (prev.is_lowercase() && c.is_uppercase())
                || (prev.is_uppercase() && c.is_uppercase() && next_lower)
                || (prev.is_alphabetic() && c.is_ascii_digit())
                || (prev.is_ascii_digit() && c.is_alphabetic());
            if boundary && !current.is_empty() {
                words.push(std::mem::take(&mut current));
            }
        }
        current.extend(c.to_lowercase());
    }
    if !current.is_empty() {
        words.push(current);
    }
    words
}

/// Words that carry no meaning of their own in rig names.
const NOISE: &[&str] = &[
    "m",
    "def",
    "org",
    "mch",
    "j",
    "bip",
    "cc",
    "base",
    "mixamorig",
    "jnt",
    "bn",
    "b",
    "bone",
    "joint",
    "skeleton",
    "armature",
    "rig",
    "sk",
    "ik",
    "valve",
    "biped",
    "c",
];

pub(super) fn side_and_core(name: &str) -> (Option<Side>, String) {
    let mut side = None;
    let mut core = String::new();
    for word in name_words(name) {
        match word.as_str() {
            "l" | "left" | "lft" => side = Some(Side::Left),
            "r" | "right" | "rgt" => side = Some(Side::Right),
            w if w.chars().all(|c| c.is_ascii_digit()) => {}
            w if NOISE.contains(&w) => {}
            w => core.push_str(w),
        }
    }
    (side, core)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Role {
    Head,
    Hand,
    Foot,
    Clavicle,
    UpperArm,
    Forearm,
    Thigh,
    Shin,
    Toe,
    /// "shoulder": the clavicle or the upper arm, by what else the arm has.
    Shoulder,
    /// "leg": the shin where another joint is the thigh.
    Leg,
    /// "hip" with a side: the thigh where no other joint is.
    SideHip,
    /// "arm": the upper arm where another joint is the forearm.
    Arm,
}

pub(super) fn role_of(core: &str, side: Option<Side>) -> Option<Role> {
    Some(match core {
        "head" => Role::Head,
        "hand" | "wrist" | "palm" => Role::Hand,
        "foot" | "ankle" => Role::Foot,
        "clavicle" | "collar" | "collarbone" | "clav" => Role::Clavicle,
        "upperarm" | "uparm" | "shldr" | "shldrbend" | "humerus" | "armupper" => Role::UpperArm,
        "forearm" | "lowerarm" | "lowarm" | "loarm" | "elbow" | "forearmbend" | "armlower" => {
            Role::Forearm
        }
        "thigh" | "upleg" | "upperleg" | "thighbend" | "femur" | "legupper" | "upperthigh" => {
            Role::Thigh
        }
        "shin" | "calf" | "knee" | "lowerleg" | "lowleg" | "loleg" | "tibia" | "leglower"
        | "shinbend" => Role::Shin,
        "toe" | "toes" | "toebase" | "ball" | "toebase0" => Role::Toe,
        "shoulder" => Role::Shoulder,
        "leg" => Role::Leg,
        "arm" => Role::Arm,
        "hip" if side.is_some() => Role::SideHip,
        _ => return None,
    })
}
