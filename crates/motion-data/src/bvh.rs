//! BVH import (plain or gzip) with forward kinematics, and export.

use std::io::Read;
use std::path::Path;

use glam::{DQuat, DVec3, Quat, Vec3};

use crate::Error;

/// One channel of a BVH joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    /// Translation along X.
    Xposition,
    /// Translation along Y.
    Yposition,
    /// Translation along Z.
    Zposition,
    /// Rotation about X, degrees.
    Xrotation,
    /// Rotation about Y, degrees.
    Yrotation,
    /// Rotation about Z, degrees.
    Zrotation,
}

impl Channel {
    fn parse(text: &str) -> Option<Self> {
        Some(match text {
            "Xposition" => Self::Xposition,
            "Yposition" => Self::Yposition,
            "Zposition" => Self::Zposition,
            "Xrotation" => Self::Xrotation,
            "Yrotation" => Self::Yrotation,
            "Zrotation" => Self::Zrotation,
            _ => return None,
        })
    }

    fn name(self) -> &'static str {
        match self {
            Self::Xposition => "Xposition",
            Self::Yposition => "Yposition",
            Self::Zposition => "Zposition",
            Self::Xrotation => "Xrotation",
            Self::Yrotation => "Yrotation",
            Self::Zrotation => "Zrotation",
        }
    }
}

/// What a joint's position channels mean. BVH leaves it open; a source says which it uses (the
/// `position_channels` key of its joint mapping).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PositionChannels {
    /// The channels add to the joint's OFFSET (the CMU files: the root's OFFSET is its rest height
    /// and its channels are small changes to it).
    #[default]
    Offset,
    /// The channels are the joint's translation in its parent's frame, instead of its OFFSET (the
    /// Bandai-Namco files: every joint has six channels, and below the hips they repeat the
    /// OFFSET).
    Absolute,
}

/// One joint of a BVH hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhJoint {
    /// Joint name.
    pub name: String,
    /// Parent index, `None` for the root.
    pub parent: Option<usize>,
    /// Offset from the parent, in the parent's frame (file units).
    pub offset: DVec3,
    /// Channels in file order.
    pub channels: Vec<Channel>,
    /// Offset of the end site, if the joint has one.
    pub end_site: Option<DVec3>,
}

/// A parsed BVH file: hierarchy (parents first) and motion.
#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    /// Joints in file order (parents first).
    pub joints: Vec<BvhJoint>,
    /// Seconds per frame.
    pub frame_time: f64,
    /// One row of channel values per frame, in joint and channel order.
    pub frames: Vec<Vec<f64>>,
}

/// World transforms of every joint in one frame.
#[derive(Clone, Debug)]
pub struct Pose {
    /// World positions (file units).
    pub positions: Vec<DVec3>,
    /// World rotations.
    pub rotations: Vec<DQuat>,
}

fn axis_rotation(channel: Channel, degrees: f64) -> DQuat {
    let angle = degrees.to_radians();
    match channel {
        Channel::Xrotation => DQuat::from_rotation_x(angle),
        Channel::Yrotation => DQuat::from_rotation_y(angle),
        Channel::Zrotation => DQuat::from_rotation_z(angle),
        _ => DQuat::IDENTITY,
    }
}

struct Lines<'a> {
    path: &'a Path,
    lines: Vec<(usize, Vec<&'a str>)>,
    cursor: usize,
}

impl<'a> Lines<'a> {
    fn next(&mut self, expected: &str) -> Result<(usize, Vec<&'a str>), Error> {
        let line = self
            .lines
            .get(self.cursor)
            .cloned()
            .ok_or_else(|| Error::Bvh {
                path: self.path.to_path_buf(),
                line: self.lines.last().map(|l| l.0).unwrap_or(0),
                problem: format!("file ends early: expected {expected}"),
            })?;
        self.cursor += 1;
        Ok(line)
    }

    fn err(&self, line: usize, problem: impl Into<String>) -> Error {
        Error::Bvh {
            path: self.path.to_path_buf(),
            line,
            problem: problem.into(),
        }
    }

    /// The joints of the hierarchy, up to and including its `MOTION` line.
    fn hierarchy(&mut self) -> Result<Vec<BvhJoint>, Error> {
        let mut joints: Vec<BvhJoint> = Vec::new();
        let mut stack: Vec<Option<usize>> = Vec::new(); // joint index per open brace, None for End Site
        loop {
            let (line, fields) = self.next("a joint, '}' or MOTION")?;
            match fields[0] {
                "ROOT" | "JOINT" => {
                    let joint = self.joint((line, &fields), &stack, joints.len())?;
                    joints.push(joint);
                    stack.push(Some(joints.len() - 1));
                }
                "End" => {
                    let owner = stack
                        .last()
                        .copied()
                        .flatten()
                        .ok_or_else(|| self.err(line, "End Site outside a joint"))?;
                    let (brace_line, brace) = self.next("'{'")?;
                    if brace != ["{"] {
                        return Err(self.err(brace_line, "expected '{'"));
                    }
                    let (offset_line, offset) = self.next("OFFSET")?;
                    joints[owner].end_site = Some(parse_vec3(self, offset_line, &offset)?);
                    stack.push(None);
                }
                "}" => {
                    if stack.pop().is_none() {
                        return Err(self.err(line, "unbalanced '}'"));
                    }
                }
                "MOTION" => {
                    if !stack.is_empty() {
                        return Err(self.err(line, "MOTION before the hierarchy is closed"));
                    }
                    break;
                }
                other => {
                    return Err(self.err(line, format!("unexpected '{other}' in the hierarchy")))
                }
            }
        }
        if joints.is_empty() {
            return Err(self.err(0, "the hierarchy has no joints"));
        }
        Ok(joints)
    }

    /// The rest of a `ROOT NAME` or `JOINT NAME` line (`line`, `fields`) up to its channels, as a
    /// joint; `stack` holds the open braces (a joint's index, `None` for an End Site) and
    /// `n_joints` counts the joints read so far.
    fn joint(
        &mut self,
        (line, fields): (usize, &[&str]),
        stack: &[Option<usize>],
        n_joints: usize,
    ) -> Result<BvhJoint, Error> {
        if fields.len() != 2 {
            return Err(self.err(line, format!("expected '{} NAME'", fields[0])));
        }
        if (fields[0] == "ROOT") != stack.is_empty() {
            return Err(self.err(
                line,
                "ROOT must be the outermost joint and JOINT must be inside one",
            ));
        }
        if stack.last() == Some(&None) {
            return Err(self.err(line, "a JOINT inside an End Site (which has no children)"));
        }
        let parent = stack.last().copied().flatten();
        let (brace_line, brace) = self.next("'{'")?;
        if brace != ["{"] {
            return Err(self.err(brace_line, "expected '{'"));
        }
        let (offset_line, offset) = self.next("OFFSET")?;
        if offset[0] != "OFFSET" {
            return Err(self.err(offset_line, "expected OFFSET"));
        }
        let offset = parse_vec3(self, offset_line, &offset)?;
        let (channel_line, channel_fields) = self.next("CHANNELS")?;
        if channel_fields[0] != "CHANNELS" || channel_fields.len() < 2 {
            return Err(self.err(channel_line, "expected 'CHANNELS n ...'"));
        }
        let count: usize = channel_fields[1]
            .parse()
            .map_err(|_| self.err(channel_line, "channel count is not a number"))?;
        if channel_fields.len() != count + 2 {
            return Err(self.err(
                channel_line,
                format!(
                    "CHANNELS says {count} channels but lists {}",
                    channel_fields.len() - 2
                ),
            ));
        }
        let channels = channel_fields[2..]
            .iter()
            .map(|c| {
                Channel::parse(c)
                    .ok_or_else(|| self.err(channel_line, format!("unknown channel '{c}'")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        if n_joints >= contract::limits::MAX_JOINTS {
            return Err(self.err(
                line,
                format!(
                    "more than {} joints in the hierarchy",
                    contract::limits::MAX_JOINTS
                ),
            ));
        }
        Ok(BvhJoint {
            name: fields[1].to_string(),
            parent,
            offset,
            channels,
            end_site: None,
        })
    }

    /// The motion header: the frame count and the frame time, checked against the limits.
    fn motion_header(&mut self) -> Result<(usize, f64), Error> {
        let (line, fields) = self.next("'Frames: n'")?;
        if fields.len() != 2 || fields[0] != "Frames:" {
            return Err(self.err(line, "expected 'Frames: n'"));
        }
        let n_frames: usize = fields[1]
            .parse()
            .map_err(|_| self.err(line, format!("frame count '{}' is not a number", fields[1])))?;
        if n_frames == 0 || n_frames > contract::limits::MAX_FRAMES {
            return Err(self.err(
                line,
                format!(
                    "frame count {n_frames}: a take has 1 to {} frames",
                    contract::limits::MAX_FRAMES
                ),
            ));
        }
        // Each frame is one line: a count beyond the lines left is a truncated file (said before
        // anything is allocated for the frames).
        let left = self.lines.len().saturating_sub(self.cursor + 1);
        if n_frames > left {
            return Err(self.err(
            line,
            format!("announces {n_frames} frames but only {left} lines follow (the file is truncated)"),
        ));
        }
        let (line, fields) = self.next("'Frame Time: t'")?;
        if fields.len() != 3 || fields[0] != "Frame" || fields[1] != "Time:" {
            return Err(self.err(line, "expected 'Frame Time: t'"));
        }
        let frame_time: f64 = fields[2]
            .parse()
            .map_err(|_| self.err(line, "frame time is not a number"))?;
        let rates = contract::limits::FPS_RANGE;
        if !(frame_time > 0.0 && frame_time.is_finite() && rates.contains(&(1.0 / frame_time))) {
            return Err(self.err(
                line,
                format!(
                    "frame time {frame_time}: a take runs at {} to {} frames per second",
                    rates.start(),
                    rates.end()
                ),
            ));
        }
        if n_frames as f64 * frame_time > contract::limits::MAX_DURATION_S {
            return Err(self.err(
            line,
            format!(
                "{n_frames} frames of {frame_time} s are {:.0} s of motion; a take lasts at most {} s",
                n_frames as f64 * frame_time,
                contract::limits::MAX_DURATION_S
            ),
        ));
        }
        Ok((n_frames, frame_time))
    }

    /// `n_frames` frame lines of the channels of `joints`.
    fn frames(&mut self, joints: &[BvhJoint], n_frames: usize) -> Result<Vec<Vec<f64>>, Error> {
        let n_channels: usize = joints.iter().map(|j| j.channels.len()).sum();
        let mut frames = Vec::with_capacity(n_frames);
        for frame_idx in 0..n_frames {
            let (line, fields) = self.next(&format!(
                "frame {} of {n_frames} (the file is truncated)",
                frame_idx + 1
            ))?;
            if fields.len() != n_channels {
                return Err(self.err(
                    line,
                    format!(
                        "frame {} has {} values, but the hierarchy has {n_channels} channels",
                        frame_idx + 1,
                        fields.len()
                    ),
                ));
            }
            let values = fields
                .iter()
                .map(|t| parse_number(self, line, t, "value"))
                .collect::<Result<Vec<_>, _>>()?;
            frames.push(values);
        }
        Ok(frames)
    }
}

/// A number of a BVH file: finite and of magnitude at most `contract::limits::MAX_ABS_VALUE`;
/// `what` names it in the error ("offset value", "value").
fn parse_number(lines: &Lines<'_>, line: usize, text: &str, what: &str) -> Result<f64, Error> {
    text.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && v.abs() <= contract::limits::MAX_ABS_VALUE)
        .ok_or_else(|| {
            lines.err(
                line,
                format!(
                    "{what} '{text}' is not a finite number of magnitude at most {:e}",
                    contract::limits::MAX_ABS_VALUE
                ),
            )
        })
}

fn parse_vec3(lines: &Lines<'_>, line: usize, fields: &[&str]) -> Result<DVec3, Error> {
    if fields.len() != 4 {
        return Err(lines.err(
            line,
            format!("expected 'OFFSET x y z', found '{}'", fields.join(" ")),
        ));
    }
    let mut values = [0.0; 3];
    for (slot, text) in fields[1..].iter().enumerate() {
        values[slot] = parse_number(lines, line, text, "offset value")?;
    }
    Ok(DVec3::from_array(values))
}

impl Bvh {
    /// Reads a BVH file; `.gz` files are decompressed on the fly.
    pub fn read(path: &Path) -> Result<Self, Error> {
        let bytes = contract::read_regular_file(path, contract::limits::MAX_INPUT_BYTES).map_err(
            |err| Error::Bvh {
                path: path.to_path_buf(),
                line: 0,
                problem: format!("cannot read: {err}"),
            },
        )?;
        Self::from_bytes(&bytes, path)
    }

    /// Parses a BVH file's bytes, gzip-compressed when `path` ends in `.gz` (as [`Bvh::read`]
    /// does); `path` names the source in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, Error> {
        let text = if path.extension().is_some_and(|e| e == "gz") {
            let limit = contract::limits::MAX_DECOMPRESSED_BYTES;
            let mut inflated = Vec::new();
            // Every member of a multi-member gzip file (as `gzip -d` reads it).
            flate2::read::MultiGzDecoder::new(bytes)
                .take(limit + 1)
                .read_to_end(&mut inflated)
                .map_err(|err| Error::Bvh {
                    path: path.to_path_buf(),
                    line: 0,
                    problem: format!("cannot decompress (truncated or not gzip?): {err}"),
                })?;
            if inflated.len() as u64 > limit {
                return Err(Error::Bvh {
                    path: path.to_path_buf(),
                    line: 0,
                    problem: format!("inflates to more than {} MiB", limit >> 20),
                });
            }
            String::from_utf8(inflated).map_err(|_| Error::Bvh {
                path: path.to_path_buf(),
                line: 0,
                problem: "decompresses to bytes that are not UTF-8 text".into(),
            })?
        } else {
            String::from_utf8(bytes.to_vec()).map_err(|_| Error::Bvh {
                path: path.to_path_buf(),
                line: 0,
                problem: "not UTF-8 text".into(),
            })?
        };
        Self::parse(&text, path)
    }

    /// Parses BVH text; `path` names the source in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, Error> {
        // A byte-order mark and CR-only or CR LF line ends read like plain LF text.
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let text = if text.contains('\r') {
            std::borrow::Cow::Owned(text.replace("\r\n", "\n").replace('\r', "\n"))
        } else {
            std::borrow::Cow::Borrowed(text)
        };
        let mut lines = Lines {
            path,
            lines: text
                .lines()
                .enumerate()
                .map(|(i, l)| (i + 1, l.split_whitespace().collect::<Vec<_>>()))
                .filter(|(_, f)| !f.is_empty())
                .collect(),
            cursor: 0,
        };
        let (line, fields) = lines.next("HIERARCHY")?;
        if fields != ["HIERARCHY"] {
            return Err(lines.err(line, "expected 'HIERARCHY' at the start of the file"));
        }
        let joints = lines.hierarchy()?;
        let (n_frames, frame_time) = lines.motion_header()?;
        let frames = lines.frames(&joints, n_frames)?;
        // Whole frames past the count the header announces (exporters that write one more, as
        // assimp's test files have) are left, as three.js reads them; anything else is an error.
        let n_channels: usize = joints.iter().map(|j| j.channels.len()).sum();
        while let Some((line, fields)) = lines.lines.get(lines.cursor) {
            let whole = fields.len() == n_channels
                && fields
                    .iter()
                    .all(|t| parse_number(&lines, *line, t, "value").is_ok());
            if !whole {
                return Err(lines.err(
                    *line,
                    format!(
                        "more data after the {n_frames} frames the header announces, and not a \
                         frame of {n_channels} values"
                    ),
                ));
            }
            lines.cursor += 1;
        }
        Ok(Self {
            joints,
            frame_time,
            frames,
        })
    }

    /// Index of a joint by name.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Frames per second.
    pub fn fps(&self) -> f64 {
        1.0 / self.frame_time
    }

    /// Local rotation and translation of every joint in one frame (file units), position channels
    /// added to the OFFSET ([`PositionChannels::Offset`]).
    pub fn local_transforms(&self, frame: &[f64]) -> Vec<(DQuat, DVec3)> {
        self.local_transforms_as(frame, PositionChannels::Offset)
    }

    /// Local rotation and translation of every joint in one frame (file units) under a convention
    /// for the position channels.
    pub fn local_transforms_as(
        &self,
        frame: &[f64],
        convention: PositionChannels,
    ) -> Vec<(DQuat, DVec3)> {
        let mut cursor = 0;
        self.joints
            .iter()
            .map(|joint| {
                let mut rotation = DQuat::IDENTITY;
                let mut translation = joint.offset;
                let mut has_position = false;
                let mut position = DVec3::ZERO;
                for &channel in &joint.channels {
                    let value = frame.get(cursor).copied().unwrap_or(0.0);
                    cursor += 1;
                    match channel {
                        Channel::Xposition => (position.x, has_position) = (value, true),
                        Channel::Yposition => (position.y, has_position) = (value, true),
                        Channel::Zposition => (position.z, has_position) = (value, true),
                        rotation_channel => rotation *= axis_rotation(rotation_channel, value),
                    }
                }
                if has_position {
                    translation = match convention {
                        PositionChannels::Offset => joint.offset + position,
                        PositionChannels::Absolute => position,
                    };
                }
                (rotation, translation)
            })
            .collect()
    }

    /// Forward kinematics of one frame: offsets in the parent's frame, channels applied in order;
    /// position channels add to the joint's OFFSET.
    pub fn pose(&self, frame: &[f64]) -> Pose {
        self.pose_as(frame, PositionChannels::Offset)
    }

    /// Forward kinematics of one frame under a convention for the position channels.
    pub fn pose_as(&self, frame: &[f64], convention: PositionChannels) -> Pose {
        self.pose_of_locals(&self.local_transforms_as(frame, convention))
    }

    /// The rest pose: every rotation identity, every joint at its OFFSET from its parent. Under
    /// [`PositionChannels::Offset`] that is the pose of all channels at zero, computed as such.
    pub fn rest_pose(&self, convention: PositionChannels) -> Pose {
        let n_channels = self.joints.iter().map(|j| j.channels.len()).sum();
        match convention {
            PositionChannels::Offset => self.pose(&vec![0.0; n_channels]),
            PositionChannels::Absolute => self.pose_of_locals(
                &self
                    .joints
                    .iter()
                    .map(|j| (DQuat::IDENTITY, j.offset))
                    .collect::<Vec<_>>(),
            ),
        }
    }

    fn pose_of_locals(&self, locals: &[(DQuat, DVec3)]) -> Pose {
        let mut positions = vec![DVec3::ZERO; self.joints.len()];
        let mut rotations = vec![DQuat::IDENTITY; self.joints.len()];
        for (joint_idx, joint) in self.joints.iter().enumerate() {
            let (local_rotation, local_translation) = locals[joint_idx];
            match joint.parent {
                Some(parent) => {
                    positions[joint_idx] =
                        positions[parent] + rotations[parent] * local_translation;
                    rotations[joint_idx] = rotations[parent] * local_rotation;
                }
                None => {
                    positions[joint_idx] = local_translation;
                    rotations[joint_idx] = local_rotation;
                }
            }
        }
        Pose {
            positions,
            rotations,
        }
    }

    /// Checks that position channels fit `convention` on a frame: a joint below `top` (the
    /// figure's root, whose own translation is its placement in the world) whose
    /// position channels give it a bone more than 1.5 times or less than 2/3 of its OFFSET's
    /// length (bones of at least `min_bone` file units) is a sign of the other convention (adding
    /// channels that repeat the OFFSET doubles every bone; replacing an OFFSET by small changes
    /// collapses it). Returns the first such joint and its two lengths.
    pub fn implausible_bone(
        &self,
        frame: &[f64],
        convention: PositionChannels,
        min_bone: f64,
        top: usize,
    ) -> Option<(String, f64, f64)> {
        let locals = self.local_transforms_as(frame, convention);
        // Joints are stored parents first: a joint is below `top` when its parent is `top` or
        // below it.
        let mut below = vec![false; self.joints.len()];
        for (j, joint) in self.joints.iter().enumerate() {
            below[j] = joint.parent.is_some_and(|p| p == top || below[p]);
        }
        self.joints
            .iter()
            .zip(&locals)
            .enumerate()
            .find_map(|(j, (joint, local))| {
                let positional = joint.channels.iter().any(|c| {
                    matches!(
                        c,
                        Channel::Xposition | Channel::Yposition | Channel::Zposition
                    )
                });
                let rest = joint.offset.length();
                let posed = local.1.length();
                (below[j]
                    && positional
                    && rest >= min_bone
                    && !(posed <= 1.5 * rest && posed >= rest / 1.5))
                    .then(|| (joint.name.clone(), posed, rest))
            })
    }

    /// The BVH text of this hierarchy and motion (values with 6 decimals).
    pub fn to_text(&self) -> String {
        let mut out = String::from("HIERARCHY\n");
        fn write_joint(bvh: &Bvh, joint_idx: usize, depth: usize, out: &mut String) {
            let joint = &bvh.joints[joint_idx];
            let indent = "  ".repeat(depth);
            let keyword = if joint.parent.is_none() {
                "ROOT"
            } else {
                "JOINT"
            };
            out.push_str(&format!("{indent}{keyword} {}\n{indent}{{\n", joint.name));
            out.push_str(&format!(
                "{indent}  OFFSET {:.6} {:.6} {:.6}\n",
                joint.offset.x, joint.offset.y, joint.offset.z
            ));
            let channels: Vec<&str> = joint.channels.iter().map(|c| c.name()).collect();
            out.push_str(&format!(
                "{indent}  CHANNELS {} {}\n",
                channels.len(),
                channels.join(" ")
            ));
            for child in (0..bvh.joints.len()).filter(|&c| bvh.joints[c].parent == Some(joint_idx))
            {
                write_joint(bvh, child, depth + 1, out);
            }
            if let Some(end) = joint.end_site {
                out.push_str(&format!("{indent}  End Site\n{indent}  {{\n{indent}    OFFSET {:.6} {:.6} {:.6}\n{indent}  }}\n", end.x, end.y, end.z));
            }
            out.push_str(&format!("{indent}}}\n"));
        }
        write_joint(self, 0, 0, &mut out);
        out.push_str(&format!(
            "MOTION\nFrames: {}\nFrame Time: {:.6}\n",
            self.frames.len(),
            self.frame_time
        ));
        for frame in &self.frames {
            let values: Vec<String> = frame.iter().map(|v| format!("{v:.6}")).collect();
            out.push_str(&values.join(" "));
            out.push('\n');
        }
        out
    }

    /// Writes the BVH file atomically.
    pub fn write(&self, path: &Path) -> Result<(), Error> {
        makehuman::write_atomically(path, self.to_text().as_bytes())?;
        Ok(())
    }

    /// A BVH of a canonical-skeleton clip: offsets in centimetres, root channels
    /// `Xposition Yposition Zposition Zrotation Yrotation Xrotation`, other joints `Z Y X`
    /// rotations (degrees), which BVH applies as `Rz * Ry * Rx`.
    pub fn from_clip(
        skeleton: &makehuman::Skeleton,
        clip: &crate::Clip,
        leaf_ends: &[Vec3],
    ) -> Self {
        const M_TO_CM: f64 = 100.0;
        let joints = skeleton
            .joints()
            .iter()
            .enumerate()
            .map(|(joint_idx, joint)| {
                let mut channels = vec![Channel::Zrotation, Channel::Yrotation, Channel::Xrotation];
                if joint.parent.is_none() {
                    channels.splice(
                        0..0,
                        [Channel::Xposition, Channel::Yposition, Channel::Zposition],
                    );
                }
                let offset = if joint.parent.is_some() {
                    skeleton.rest_offset(joint_idx).as_dvec3() * M_TO_CM
                } else {
                    DVec3::ZERO
                };
                let end_site = skeleton
                    .children(joint_idx)
                    .is_empty()
                    .then(|| (leaf_ends[joint_idx] - joint.rest_position).as_dvec3() * M_TO_CM);
                BvhJoint {
                    name: joint.name.clone(),
                    parent: joint.parent,
                    offset,
                    channels,
                    end_site,
                }
            })
            .collect();
        let frames = (0..clip.n_frames())
            .map(|frame| {
                let mut values = Vec::new();
                for (joint_idx, rotation) in clip.rotations[frame].iter().enumerate() {
                    if joint_idx == 0 {
                        values.extend(
                            clip.root_positions[frame]
                                .as_dvec3()
                                .to_array()
                                .map(|v| v * M_TO_CM),
                        );
                    }
                    let (z, y, x) = rotation.as_dquat().to_euler(glam::EulerRot::ZYX);
                    values.extend([z.to_degrees(), y.to_degrees(), x.to_degrees()]);
                }
                values
            })
            .collect();
        Self {
            joints,
            frame_time: 1.0 / clip.fps as f64,
            frames,
        }
    }

    /// Reads a BVH written by [`Bvh::from_clip`] back as a clip on the same joint order
    /// (centimetres to metres).
    pub fn to_canonical_clip(&self, names: &[String]) -> Result<crate::Clip, String> {
        let indices: Vec<usize> = names
            .iter()
            .map(|n| {
                self.find(n)
                    .ok_or_else(|| format!("joint '{n}' is missing"))
            })
            .collect::<Result<_, _>>()?;
        let mut rotations = Vec::with_capacity(self.frames.len());
        let mut root_positions = Vec::with_capacity(self.frames.len());
        for frame in &self.frames {
            let locals = self.local_transforms(frame);
            rotations.push(
                indices
                    .iter()
                    .map(|&i| locals[i].0.as_quat())
                    .collect::<Vec<Quat>>(),
            );
            root_positions.push((locals[indices[0]].1 * 0.01).as_vec3());
        }
        Ok(crate::Clip {
            fps: self.fps() as f32,
            rotations,
            root_positions,
        })
    }
}
