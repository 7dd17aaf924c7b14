//! A small deterministic raster canvas (points, lines, translucent polygons, a 5x7 font), the
//! paper's Figure 2 (mesh, skeleton and proxy cylinders, front and side views) and picture strips.

use std::path::Path;

use glam::{Vec2, Vec3};
use makehuman::Character;

use rig_proxy::Morphology;

use crate::Error;

/// An RGB image with alpha-blended drawing.
pub struct Canvas {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    pixels: Vec<[u8; 3]>,
}

impl Canvas {
    /// A canvas filled with one colour.
    pub fn new(width: usize, height: usize, background: [u8; 3]) -> Self {
        Self {
            width,
            height,
            pixels: vec![background; width * height],
        }
    }

    /// Blends a colour into one pixel (coordinates outside are ignored).
    pub fn blend(&mut self, x: i64, y: i64, color: [u8; 3], alpha: f32) {
        if x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height {
            return;
        }
        let pixel = &mut self.pixels[y as usize * self.width + x as usize];
        for c in 0..3 {
            pixel[c] = (pixel[c] as f32 * (1.0 - alpha) + color[c] as f32 * alpha).round() as u8;
        }
    }

    /// A filled disc.
    pub fn disc(&mut self, center: Vec2, radius: f32, color: [u8; 3], alpha: f32) {
        let r = radius.ceil() as i64;
        let (cx, cy) = (center.x.round() as i64, center.y.round() as i64);
        for dy in -r..=r {
            for dx in -r..=r {
                if ((dx * dx + dy * dy) as f32) <= radius * radius {
                    self.blend(cx + dx, cy + dy, color, alpha);
                }
            }
        }
    }

    /// A line of the given width.
    pub fn line(&mut self, a: Vec2, b: Vec2, width: f32, color: [u8; 3], alpha: f32) {
        let steps = ((b - a).length().ceil() as usize).max(1);
        for step in 0..=steps {
            let p = a + (b - a) * (step as f32 / steps as f32);
            if width <= 1.0 {
                self.blend(p.x.round() as i64, p.y.round() as i64, color, alpha);
            } else {
                self.disc(p, width / 2.0, color, alpha);
            }
        }
    }

    /// A filled convex polygon (each pixel blended once).
    pub fn convex_polygon(&mut self, corners: &[Vec2], color: [u8; 3], alpha: f32) {
        if corners.len() < 3 {
            return;
        }
        let min = corners
            .iter()
            .fold(Vec2::splat(f32::INFINITY), |m, c| m.min(*c));
        let max = corners
            .iter()
            .fold(Vec2::splat(f32::NEG_INFINITY), |m, c| m.max(*c));
        let area: f32 = (0..corners.len())
            .map(|i| corners[i].perp_dot(corners[(i + 1) % corners.len()]))
            .sum();
        let sign = if area >= 0.0 { 1.0 } else { -1.0 };
        for y in min.y.floor() as i64..=max.y.ceil() as i64 {
            for x in min.x.floor() as i64..=max.x.ceil() as i64 {
                let p = Vec2::new(x as f32, y as f32);
                let inside = (0..corners.len()).all(|i| {
                    let (a, b) = (corners[i], corners[(i + 1) % corners.len()]);
                    (b - a).perp_dot(p - a) * sign >= 0.0
                });
                if inside {
                    self.blend(x, y, color, alpha);
                }
            }
        }
    }

    /// Text in a 5x7 pixel font scaled by `scale` (digits, upper-case letters, a few signs).
    pub fn text(&mut self, origin: Vec2, text: &str, scale: usize, color: [u8; 3]) {
        let mut x = origin.x as i64;
        for ch in text.chars() {
            let glyph = glyph(ch.to_ascii_uppercase());
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..5 {
                    if bits & (1 << (4 - col)) != 0 {
                        for sy in 0..scale {
                            for sx in 0..scale {
                                self.blend(
                                    x + (col * scale + sx) as i64,
                                    origin.y as i64 + (row * scale + sy) as i64,
                                    color,
                                    1.0,
                                );
                            }
                        }
                    }
                }
            }
            x += (6 * scale) as i64;
        }
    }

    /// Encodes the canvas as PNG bytes (an empty canvas cannot be encoded).
    pub fn png_bytes(&self) -> Result<Vec<u8>, png::EncodingError> {
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, self.width as u32, self.height as u32);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header()?;
            let data: Vec<u8> = self.pixels.iter().flatten().copied().collect();
            writer.write_image_data(&data)?;
        }
        Ok(out)
    }

    /// Writes the canvas as a PNG file (atomically).
    pub fn write_png(&self, path: &Path) -> Result<(), Error> {
        let bytes = self.png_bytes().map_err(|err| Error::Encode {
            path: path.to_path_buf(),
            problem: err.to_string(),
        })?;
        contract::write_atomically(path, &bytes)?;
        Ok(())
    }

    /// The colour of one pixel (`None` outside the canvas).
    pub fn pixel(&self, x: usize, y: usize) -> Option<[u8; 3]> {
        (x < self.width && y < self.height).then(|| self.pixels[y * self.width + x])
    }
}

fn glyph(ch: char) -> [u8; 7] {
    match ch {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        '/' => [1, 1, 2, 4, 8, 16, 16],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        _ => [0; 7],
    }
}

/// An orthographic view of character space onto a panel of the canvas.
#[derive(Clone, Copy, Debug)]
pub struct View {
    /// Screen right in character space.
    pub right: Vec3,
    /// Pixels per metre.
    pub scale: f32,
    /// Pixel position of the character-space origin.
    pub origin: Vec2,
}

impl View {
    /// Front view, looking at the face (which points along +Z): the character's left (+X) appears
    /// on screen right, as in a photograph.
    pub fn front(scale: f32, origin: Vec2) -> Self {
        Self {
            right: Vec3::X,
            scale,
            origin,
        }
    }

    /// Side view, seen from the character's right: the face (+Z) points to screen right.
    pub fn side(scale: f32, origin: Vec2) -> Self {
        Self {
            right: Vec3::Z,
            scale,
            origin,
        }
    }

    /// Projects a character-space point (Y up) to pixels (y down).
    pub fn project(&self, p: Vec3) -> Vec2 {
        self.origin + Vec2::new(p.dot(self.right), -p.y) * self.scale
    }
}

/// Colour of a bone's cylinder by body part, so left, right and centre are told apart.
pub fn bone_color(name: &str) -> [u8; 3] {
    if name.ends_with("_l") || name.starts_with("Left") || name.starts_with("L_") {
        [214, 96, 77]
    } else if name.ends_with("_r") || name.starts_with("Right") || name.starts_with("R_") {
        [67, 147, 195]
    } else {
        [120, 170, 90]
    }
}

/// Draws skeleton and proxy cylinders given per-joint segment ends and radii.
pub fn draw_cylinders(
    canvas: &mut Canvas,
    view: &View,
    segments: &[(Vec3, Vec3)],
    radii: &[f32],
    names: &[String],
    alpha: f32,
) {
    for (joint_idx, ((start, end), radius)) in segments.iter().zip(radii).enumerate() {
        let (a, b) = (view.project(*start), view.project(*end));
        let r = radius * view.scale;
        let axis = b - a;
        let color = bone_color(&names[joint_idx]);
        if axis.length() < 1.0 {
            canvas.disc(a, r, color, alpha);
        } else {
            let normal = axis.perp().normalize() * r;
            canvas.convex_polygon(
                &[a + normal, b + normal, b - normal, a - normal],
                color,
                alpha,
            );
        }
    }
    for (start, end) in segments {
        canvas.line(
            view.project(*start),
            view.project(*end),
            2.0,
            [30, 30, 30],
            1.0,
        );
        canvas.disc(view.project(*start), 3.0, [20, 20, 20], 1.0);
    }
}

/// The paper's Figure 2 for one character: mesh points beside skeleton and cylinders, front and side.
pub fn figure2(character: &Character, morphology: &Morphology, height_px: usize) -> Canvas {
    let positions = &character.mesh.positions;
    let min = positions
        .iter()
        .fold(Vec3::splat(f32::INFINITY), |m, p| m.min(*p));
    let max = positions
        .iter()
        .fold(Vec3::splat(f32::NEG_INFINITY), |m, p| m.max(*p));
    let extent = (max - min).max(Vec3::splat(1e-3));
    let margin = 30.0;
    let scale = (height_px as f32 - 2.0 * margin - 20.0) / extent.y;
    let panel_width = |span: f32| span * scale + 2.0 * margin;
    let widths = [
        panel_width(extent.x),
        panel_width(extent.x),
        panel_width(extent.z),
        panel_width(extent.z),
    ];
    let width = widths.iter().sum::<f32>().ceil() as usize;
    let mut canvas = Canvas::new(width, height_px, [255, 255, 255]);
    let segments: Vec<(Vec3, Vec3)> = morphology
        .joints
        .iter()
        .map(|p| (Vec3::from(p.start), Vec3::from(p.end)))
        .collect();
    let radii = morphology.radii();
    let names: Vec<String> = morphology.joints.iter().map(|p| p.name.clone()).collect();
    let mut left = 0.0;
    for (panel, panel_w) in widths.iter().enumerate() {
        let side = panel >= 2;
        let (lo, hi) = if side { (min.z, max.z) } else { (min.x, max.x) };
        let origin = Vec2::new(
            left + margin - lo * scale + (panel_w - 2.0 * margin - (hi - lo) * scale) / 2.0,
            margin + 20.0 + max.y * scale,
        );
        let view = if side {
            View::side(scale, origin)
        } else {
            View::front(scale, origin)
        };
        if panel % 2 == 0 {
            for p in positions {
                canvas.blend(
                    view.project(*p).x.round() as i64,
                    view.project(*p).y.round() as i64,
                    [90, 90, 90],
                    0.35,
                );
            }
        } else {
            for p in positions.iter().step_by(3) {
                canvas.blend(
                    view.project(*p).x.round() as i64,
                    view.project(*p).y.round() as i64,
                    [170, 170, 170],
                    0.25,
                );
            }
            draw_cylinders(&mut canvas, &view, &segments, &radii, &names, 0.45);
        }
        let label = match panel {
            0 => "FRONT MESH",
            1 => "FRONT CYLINDERS",
            2 => "SIDE MESH",
            _ => "SIDE CYLINDERS",
        };
        canvas.text(Vec2::new(left + 8.0, 8.0), label, 2, [0, 0, 0]);
        left += panel_w;
    }
    canvas.text(
        Vec2::new(8.0, height_px as f32 - 22.0),
        &character.name,
        2,
        [0, 0, 0],
    );
    canvas
}

/// The proxy segments of a posed character: each bone's rest segment carried by its joint's
/// world transform (rest orientations are identity, so a non-leaf segment ends at its child).
pub fn posed_segments(
    morphology: &Morphology,
    world_rotations: &[glam::Quat],
    world_positions: &[Vec3],
) -> Vec<(Vec3, Vec3)> {
    morphology
        .joints
        .iter()
        .enumerate()
        .map(|(j, proxy)| {
            let (start, end) = (Vec3::from(proxy.start), Vec3::from(proxy.end));
            (
                world_positions[j],
                world_positions[j] + world_rotations[j] * (end - start),
            )
        })
        .collect()
}

/// One row of a picture strip: a label and, per shown frame, the posed proxy segments.
pub struct StripRow {
    /// Row label (e.g. `GROUND TRUTH`).
    pub label: String,
    /// Per frame: segments of every joint.
    pub frames: Vec<Vec<(Vec3, Vec3)>>,
    /// Radii per joint (metres).
    pub radii: Vec<f32>,
}

/// The paper's Figure 6 layout: one row per motion, one column per frame, front view (the camera
/// looks at the character's initial facing), skeleton plus proxy cylinders, frame numbers on top.
pub fn picture_strip(
    rows: &[StripRow],
    frame_numbers: &[usize],
    names: &[String],
    facing: Vec3,
    title: &str,
) -> Canvas {
    let (cell_w, cell_h, scale, left) = (230.0f32, 360.0f32, 150.0f32, 200.0f32);
    let mut canvas = Canvas::new(
        (left + cell_w * frame_numbers.len() as f32) as usize,
        (40.0 + cell_h * rows.len() as f32 + 30.0) as usize,
        [255, 255, 255],
    );
    let facing = facing.with_y(0.0).try_normalize().unwrap_or(Vec3::Z);
    let right = Vec3::Y.cross(facing).normalize_or_zero();
    // Centre every cell on the first row's hips of the first frame, moving with the root in x.
    for (row_idx, row) in rows.iter().enumerate() {
        canvas.text(
            Vec2::new(8.0, 40.0 + cell_h * (row_idx as f32 + 0.5)),
            &row.label,
            2,
            [0, 0, 0],
        );
        for (col, segments) in row.frames.iter().enumerate() {
            let hips = segments.first().map(|s| s.0).unwrap_or(Vec3::ZERO);
            let origin = Vec2::new(
                left + cell_w * (col as f32 + 0.5),
                40.0 + cell_h * row_idx as f32 + cell_h * 0.55,
            );
            let view = View {
                right,
                scale,
                origin: origin - Vec2::new(hips.dot(right), -hips.y) * scale,
            };
            draw_cylinders(&mut canvas, &view, segments, &row.radii, names, 0.4);
            // Floor line.
            let floor = view.project(hips.with_y(0.0));
            canvas.line(
                Vec2::new(origin.x - cell_w * 0.45, floor.y),
                Vec2::new(origin.x + cell_w * 0.45, floor.y),
                1.0,
                [150, 150, 150],
                1.0,
            );
        }
    }
    for (col, frame) in frame_numbers.iter().enumerate() {
        canvas.text(
            Vec2::new(left + cell_w * (col as f32 + 0.5) - 40.0, 10.0),
            &format!("FRAME {frame}"),
            2,
            [0, 0, 0],
        );
    }
    canvas.text(
        Vec2::new(8.0, canvas.height as f32 - 24.0),
        title,
        2,
        [60, 60, 60],
    );
    canvas
}
