//! The pictures draw what they are given: Figure 2 of a real character covers the body and
//! differs between a slim and a heavy one; text and lines land where they are put; PNGs decode to
//! the canvas; loss curves write a PNG of the stated size; an empty canvas is an error, not a panic.

use std::path::Path;

use glam::Vec2;
use pictures::{figure2, plot_loss_curves, Canvas, CurveSeries};

fn character(name: &str) -> (makehuman::Character, rig_proxy::Morphology) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/characters")
        .join(format!("{name}.glb"));
    let (character, _) = rig_proxy::load_character(&path, &Default::default()).unwrap();
    let morphology = rig_proxy::fit_proxies(&character);
    (character, morphology)
}

/// Pixels that are not the background colour.
fn ink(canvas: &Canvas, background: [u8; 3]) -> usize {
    (0..canvas.height)
        .flat_map(|y| (0..canvas.width).map(move |x| (x, y)))
        .filter(|&(x, y)| canvas.pixel(x, y) != Some(background))
        .count()
}

fn decode(bytes: &[u8]) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let reader = decoder.read_info().unwrap();
    let info = reader.info();
    (info.width, info.height)
}

#[test]
fn figure2_covers_the_body_and_a_heavy_body_inks_more_than_a_slim_one() {
    let (slim, slim_m) = character("slim");
    let (heavy, heavy_m) = character("heavy");
    let a = figure2(&slim, &slim_m, 400);
    let b = figure2(&heavy, &heavy_m, 400);
    assert_eq!(a.height, 400);
    let background = a.pixel(0, 0).unwrap();
    let (ink_slim, ink_heavy) = (ink(&a, background), ink(&b, background));
    assert!(ink_slim > a.width * a.height / 20, "{ink_slim}");
    assert!(
        ink_heavy > ink_slim,
        "heavy {ink_heavy} against slim {ink_slim}"
    );
    let bytes = a.png_bytes().unwrap();
    assert_eq!(decode(&bytes), (a.width as u32, a.height as u32));
}

#[test]
fn text_and_lines_land_where_they_are_put() {
    let white = [255, 255, 255];
    let mut canvas = Canvas::new(120, 40, white);
    canvas.text(Vec2::new(4.0, 4.0), "AB", 2, [0, 0, 0]);
    // Two glyphs of 5x7 at scale 2 (12 px advance): ink only inside x 4..28, y 4..18.
    for y in 0..40 {
        for x in 0..120 {
            if canvas.pixel(x, y) != Some(white) {
                assert!(
                    (4..28).contains(&x) && (4..18).contains(&y),
                    "ink at {x},{y}"
                );
            }
        }
    }
    assert!(ink(&canvas, white) > 20);
    canvas.line(
        Vec2::new(50.0, 30.0),
        Vec2::new(110.0, 30.0),
        1.0,
        [255, 0, 0],
        1.0,
    );
    assert_eq!(canvas.pixel(80, 30), Some([255, 0, 0]));
    assert_eq!(canvas.pixel(80, 33), Some(white));
    assert_eq!(canvas.pixel(500, 30), None);
}

#[test]
fn curves_write_a_png_and_an_empty_canvas_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("curves.png");
    let series = vec![CurveSeries {
        label: "train".into(),
        points: vec![(1.0, 1.0), (2.0, 0.5), (3.0, f32::NAN)],
    }];
    plot_loss_curves(&path, "LOSS", &series).unwrap();
    assert_eq!(decode(&std::fs::read(&path).unwrap()), (900, 560));
    // A long legend label widens the picture until it fits (6 pixels a character, after the
    // 38-pixel swatch), the plot keeping its size.
    let label = "STEPS 24000 --DROPOUT 0 --MIRROR OFF --POSITION-LOSS 1 --X";
    let long = vec![CurveSeries {
        label: label.into(),
        points: vec![(1.0, 1.0), (2.0, 0.5)],
    }];
    plot_loss_curves(&path, "LOSS", &long).unwrap();
    let (width, height) = decode(&std::fs::read(&path).unwrap());
    assert_eq!(height, 560);
    assert!(width as usize >= 660 + 38 + 6 * label.len(), "{width}");
    // ... but not without bound: a label of 100,000 characters is cut.
    let huge = vec![CurveSeries {
        label: "X".repeat(100_000),
        points: vec![(1.0, 1.0), (2.0, 0.5)],
    }];
    plot_loss_curves(&path, "LOSS", &huge).unwrap();
    let (width, _) = decode(&std::fs::read(&path).unwrap());
    assert!(width <= 1250, "{width}");
    let empty = Canvas::new(0, 0, [0, 0, 0]);
    let err = empty.write_png(&dir.path().join("empty.png")).unwrap_err();
    assert!(err.to_string().contains("empty.png"), "{err}");
    assert!(!dir.path().join("empty.png").exists());
}
