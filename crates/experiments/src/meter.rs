//! The self-penetration meter of the evaluation: motion-data's collision hulls of each character.

use std::path::Path;

use anyhow::{Context, Result};
use glam::{Quat, Vec3};

/// Hulls of every character of a dataset, in manifest order.
pub struct HullMeter {
    hulls: Vec<motion_data::BodyHulls>,
}

impl HullMeter {
    /// Loads `<characters_dir>/<name>.glb` for every character of the dataset.
    pub fn for_dataset(dataset: &motion_data::Dataset, characters_dir: &Path) -> Result<Self> {
        let hulls = dataset
            .manifest
            .characters
            .iter()
            .map(|info| {
                let path = characters_dir.join(format!("{}.glb", info.name));
                let (character, _) = rig_proxy::load_character(&path, &Default::default())
                    .with_context(|| {
                        format!(
                            "the penetration metric needs the character files of the dataset ({})",
                            path.display()
                        )
                    })?;
                let character = motion_data::canonicalize_character(&character, None)?;
                Ok(motion_data::BodyHulls::new(&character, &Default::default()))
            })
            .collect::<Result<_>>()?;
        Ok(Self { hulls })
    }
}

/// The meter of one character's hulls, borrowed (character index 0).
pub struct BodyMeter<'a>(pub &'a motion_data::BodyHulls);

impl eval::PenetrationMeter for BodyMeter<'_> {
    fn penetration_m(&self, _character_idx: usize, rotations: &[Quat], positions: &[Vec3]) -> f32 {
        self.0.max_penetration_world(rotations, positions)
    }
}

impl eval::PenetrationMeter for HullMeter {
    fn penetration_m(&self, character_idx: usize, rotations: &[Quat], positions: &[Vec3]) -> f32 {
        self.hulls[character_idx].max_penetration_world(rotations, positions)
    }
}
