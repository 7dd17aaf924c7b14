//! Loss curves as PNG, drawn on the raster canvas.

use std::path::Path;

use crate::Canvas;
use glam::Vec2;

use crate::Error;

/// One curve: a label and `(epoch, loss)` points.
#[derive(Clone, Debug, PartialEq)]
pub struct CurveSeries {
    /// Legend label.
    pub label: String,
    /// Points, epochs from 1.
    pub points: Vec<(f32, f32)>,
}

const COLORS: [[u8; 3]; 12] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
    [188, 189, 34],
    [0, 0, 0],
    [0, 0, 128],
    [127, 127, 127],
];

/// The most characters of a legend label drawn (the picture is at most 1,250 pixels wide).
const LEGEND_CHARS: usize = 90;

/// Draws the curves (log-scaled loss axis) with a legend and writes a PNG atomically.
pub fn plot_loss_curves(path: &Path, title: &str, series: &[CurveSeries]) -> Result<(), Error> {
    plot_curves(path, title, "EPOCH", series)
}

/// [`plot_loss_curves`] with another name for the horizontal axis (`STEP` for the scale protocol).
pub fn plot_curves(
    path: &Path,
    title: &str,
    x_label: &str,
    series: &[CurveSeries],
) -> Result<(), Error> {
    // The legend's column widens to its longest label (6 pixels a character, up to
    // `LEGEND_CHARS`; longer labels are cut), the plot keeps its size.
    let longest = series
        .iter()
        .map(|s| s.label.chars().count().min(LEGEND_CHARS))
        .max()
        .unwrap_or(0);
    let right = (38 + 6 * longest + 12).max(240) as f32;
    let (width, height) = (660 + right as usize, 560usize);
    let (left, top, bottom) = (80.0f32, 40.0f32, 50.0f32);
    let mut canvas = Canvas::new(width, height, [255, 255, 255]);
    let finite = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|(_, y)| y.is_finite() && *y > 0.0);
    let (mut x_max, mut y_min, mut y_max) = (1.0f32, f32::INFINITY, f32::NEG_INFINITY);
    for &(x, y) in finite {
        x_max = x_max.max(x);
        y_min = y_min.min(y);
        y_max = y_max.max(y);
    }
    if !y_min.is_finite() {
        y_min = 0.1;
        y_max = 1.0;
    }
    let (ly_min, ly_max) = (y_min.ln(), (y_max.ln()).max(y_min.ln() + 1e-3));
    let plot_w = width as f32 - left - right;
    let plot_h = height as f32 - top - bottom;
    let to_px = |x: f32, y: f32| {
        Vec2::new(
            left + (x - 1.0) / (x_max - 1.0).max(1.0) * plot_w,
            top + (1.0 - (y.ln() - ly_min) / (ly_max - ly_min)) * plot_h,
        )
    };
    let axis = [60, 60, 60];
    canvas.line(
        Vec2::new(left, top),
        Vec2::new(left, top + plot_h),
        1.5,
        axis,
        1.0,
    );
    canvas.line(
        Vec2::new(left, top + plot_h),
        Vec2::new(left + plot_w, top + plot_h),
        1.5,
        axis,
        1.0,
    );
    canvas.text(Vec2::new(left, 12.0), title, 2, [0, 0, 0]);
    for i in 0..=4 {
        let ly = ly_min + (ly_max - ly_min) * i as f32 / 4.0;
        let p = to_px(1.0, ly.exp());
        canvas.line(p, Vec2::new(left + plot_w, p.y), 1.0, [220, 220, 220], 1.0);
        canvas.text(
            Vec2::new(4.0, p.y - 4.0),
            &format!("{:.4}", ly.exp()),
            1,
            axis,
        );
    }
    canvas.text(
        Vec2::new(left + plot_w - 60.0, top + plot_h + 20.0),
        &format!("{x_label} {x_max:.0}"),
        1,
        axis,
    );
    canvas.text(Vec2::new(left, top + plot_h + 20.0), "1", 1, axis);
    for (idx, s) in series.iter().enumerate() {
        let color = COLORS[idx % COLORS.len()];
        let points: Vec<Vec2> = s
            .points
            .iter()
            .filter(|(_, y)| y.is_finite() && *y > 0.0)
            .map(|&(x, y)| to_px(x, y))
            .collect();
        for pair in points.windows(2) {
            canvas.line(pair[0], pair[1], 2.0, color, 1.0);
        }
        if points.len() == 1 {
            canvas.disc(points[0], 3.0, color, 1.0);
        }
        let ly = top + 10.0 + idx as f32 * 16.0;
        let lx = width as f32 - right + 12.0;
        canvas.line(
            Vec2::new(lx, ly + 3.0),
            Vec2::new(lx + 20.0, ly + 3.0),
            3.0,
            color,
            1.0,
        );
        let label: String = s.label.chars().take(LEGEND_CHARS).collect();
        canvas.text(Vec2::new(lx + 26.0, ly), &label, 1, [0, 0, 0]);
    }
    canvas.write_png(path)?;
    Ok(())
}
