//! Top views of an environment with robot paths, as SVG or PNG.
//!
//! A picture is a list of shapes in world metres; one function turns it into SVG text, another
//! rasterises it with tiny-skia, so both formats show exactly the same thing.

use std::path::Path;

use anyhow::{Context, Result, bail};
use lalb_actor::sim::EnvLayout;
use lalb_proto::{Goal, Outcome};

/// Pixels per metre of the picture.
const SCALE: f32 = 100.0;
const MARGIN_PX: f32 = 20.0;

#[derive(Clone, Copy)]
pub(crate) struct Rgb(pub u8, pub u8, pub u8);

pub(crate) enum Shape {
    Polygon {
        points: Vec<[f32; 2]>,
        fill: Rgb,
        stroke: Option<Rgb>,
    },
    Polyline {
        points: Vec<[f32; 2]>,
        stroke: Rgb,
        width_m: f32,
    },
    Circle {
        centre: [f32; 2],
        radius_m: f32,
        fill: Option<Rgb>,
        stroke: Option<Rgb>,
    },
    /// A label `size_px` high, its left end (or centre, `centred`) at `at`, on its baseline.
    /// SVG leaves the glyphs to the viewer's sans-serif font; PNG strokes them with
    /// [`crate::font`], which draws printable ASCII and a box for any other character.
    Text {
        at: [f32; 2],
        text: String,
        size_px: f32,
        centred: bool,
        colour: Rgb,
    },
}

const GROUND: Rgb = Rgb(245, 242, 232);
const STONE: Rgb = Rgb(128, 118, 108);
const BLOCK: Rgb = Rgb(70, 80, 100);
const PLANK: Rgb = Rgb(196, 160, 110);
const TARGET: Rgb = Rgb(200, 30, 40);
const START: Rgb = Rgb(30, 120, 40);

fn outcome_colour(o: Outcome) -> Rgb {
    match o {
        Outcome::Reached => Rgb(20, 110, 200),
        Outcome::OutOfBounds => Rgb(220, 120, 0),
        Outcome::Truncated => Rgb(90, 90, 90),
    }
}

fn scene(layout: &EnvLayout, paths: &[(&Vec<[f32; 3]>, Goal, Outcome)]) -> Vec<Shape> {
    let a = layout.arena;
    let mut shapes = vec![Shape::Polygon {
        points: vec![
            [a.x[0], a.y[0]],
            [a.x[1], a.y[0]],
            [a.x[1], a.y[1]],
            [a.x[0], a.y[1]],
        ],
        fill: GROUND,
        stroke: Some(Rgb(0, 0, 0)),
    }];
    for p in &layout.planks {
        shapes.push(Shape::Polygon {
            points: p.corners().to_vec(),
            fill: PLANK,
            stroke: None,
        });
    }
    let footprints = layout.footprints();
    for (i, f) in footprints.iter().enumerate() {
        let fill = if i < layout.stones.len() {
            STONE
        } else {
            BLOCK
        };
        shapes.push(Shape::Polygon {
            points: f.vertices.clone(),
            fill,
            stroke: None,
        });
    }
    shapes.push(Shape::Circle {
        centre: layout.start.xy,
        radius_m: 0.08,
        fill: Some(START),
        stroke: None,
    });
    for (path, goal, outcome) in paths {
        shapes.push(Shape::Circle {
            centre: *goal,
            radius_m: 0.15,
            fill: None,
            stroke: Some(TARGET),
        });
        shapes.push(Shape::Circle {
            centre: *goal,
            radius_m: 0.03,
            fill: Some(TARGET),
            stroke: None,
        });
        shapes.push(Shape::Polyline {
            points: path.iter().map(|p| [p[0], p[1]]).collect(),
            stroke: outcome_colour(*outcome),
            width_m: 0.025,
        });
        if let Some(end) = path.last() {
            shapes.push(Shape::Circle {
                centre: [end[0], end[1]],
                radius_m: 0.15,
                fill: None,
                stroke: Some(outcome_colour(*outcome)),
            });
        }
    }
    shapes
}

/// Writes a top view of `layout` with robot paths (each with its goal and outcome) to an .svg or
/// .png file.
pub fn top_view(
    layout: &EnvLayout,
    paths: &[(&Vec<[f32; 3]>, Goal, Outcome)],
    out: &Path,
) -> Result<()> {
    let shapes = scene(layout, paths);
    let a = layout.arena;
    let frame = Frame {
        x0: a.x[0],
        y1: a.y[1],
        scale: SCALE,
        margin: MARGIN_PX,
    };
    let width = ((a.x[1] - a.x[0]) * SCALE + 2.0 * MARGIN_PX).ceil() as u32;
    let height = ((a.y[1] - a.y[0]) * SCALE + 2.0 * MARGIN_PX).ceil() as u32;
    write_picture(&shapes, &frame, width, height, out)
}

/// Writes shapes as an .svg or .png file, by the file's extension.
pub(crate) fn write_picture(
    shapes: &[Shape],
    frame: &Frame,
    width: u32,
    height: u32,
    out: &Path,
) -> Result<()> {
    match out.extension().and_then(|e| e.to_str()) {
        Some("svg") => std::fs::write(out, svg(shapes, frame, width, height))
            .with_context(|| format!("writing {}", out.display()))?,
        Some("png") => png(shapes, frame, width, height, out)
            .with_context(|| format!("writing {}", out.display()))?,
        _ => bail!(
            "cannot render to {}: the file name must end in .svg or .png",
            out.display()
        ),
    }
    Ok(())
}

/// World units (y up) to picture pixels (y down): `scale` pixels per unit, `margin` pixels
/// around. Widths and radii are in world units too.
pub(crate) struct Frame {
    pub x0: f32,
    pub y1: f32,
    pub scale: f32,
    pub margin: f32,
}

impl Frame {
    fn px(&self, p: [f32; 2]) -> (f32, f32) {
        (
            self.margin + (p[0] - self.x0) * self.scale,
            self.margin + (self.y1 - p[1]) * self.scale,
        )
    }
}

fn hex(c: Rgb) -> String {
    format!("#{:02x}{:02x}{:02x}", c.0, c.1, c.2)
}

fn svg(shapes: &[Shape], f: &Frame, width: u32, height: u32) -> String {
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" viewBox=\"0 0 {width} {height}\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    let pts = |points: &[[f32; 2]]| {
        points
            .iter()
            .map(|p| f.px(*p))
            .map(|(x, y)| format!("{x:.1},{y:.1}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    for shape in shapes {
        match shape {
            Shape::Polygon {
                points,
                fill,
                stroke,
            } => {
                let stroke = stroke.map_or("none".into(), hex);
                s += &format!(
                    "<polygon points=\"{}\" fill=\"{}\" stroke=\"{stroke}\"/>\n",
                    pts(points),
                    hex(*fill)
                );
            }
            Shape::Polyline {
                points,
                stroke,
                width_m,
            } => {
                s += &format!(
                    "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{:.1}\" stroke-linejoin=\"round\"/>\n",
                    pts(points),
                    hex(*stroke),
                    width_m * f.scale
                );
            }
            Shape::Circle {
                centre,
                radius_m,
                fill,
                stroke,
            } => {
                let (x, y) = f.px(*centre);
                s += &format!(
                    "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"{:.1}\" fill=\"{}\" stroke=\"{}\" stroke-width=\"2\"/>\n",
                    radius_m * f.scale,
                    fill.map_or("none".into(), hex),
                    stroke.map_or("none".into(), hex)
                );
            }
            Shape::Text {
                at,
                text,
                size_px,
                centred,
                colour,
            } => {
                let (x, y) = f.px(*at);
                let anchor = if *centred { "middle" } else { "start" };
                let escaped = text
                    .replace('&', "&amp;")
                    .replace('<', "&lt;")
                    .replace('>', "&gt;");
                s += &format!(
                    "<text x=\"{x:.1}\" y=\"{y:.1}\" font-family=\"sans-serif\" font-size=\"{size_px:.0}\" text-anchor=\"{anchor}\" fill=\"{}\">{escaped}</text>\n",
                    hex(*colour)
                );
            }
        }
    }
    s + "</svg>\n"
}

fn png(shapes: &[Shape], f: &Frame, width: u32, height: u32, out: &Path) -> Result<()> {
    raster(shapes, f, width, height)?.save_png(out)?;
    Ok(())
}

fn raster(shapes: &[Shape], f: &Frame, width: u32, height: u32) -> Result<tiny_skia::Pixmap> {
    use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Stroke, Transform};
    let mut pixmap = Pixmap::new(width, height)
        .ok_or_else(|| anyhow::anyhow!("picture of {width}x{height} px"))?;
    pixmap.fill(Color::WHITE);
    let paint = |c: Rgb| {
        let mut p = Paint::default();
        p.set_color_rgba8(c.0, c.1, c.2, 255);
        p.anti_alias = true;
        p
    };
    let path_of = |points: &[[f32; 2]], close: bool| {
        let mut pb = PathBuilder::new();
        for (i, p) in points.iter().enumerate() {
            let (x, y) = f.px(*p);
            if i == 0 {
                pb.move_to(x, y)
            } else {
                pb.line_to(x, y)
            }
        }
        if close {
            pb.close();
        }
        pb.finish()
    };
    let thin = Stroke {
        width: 2.0,
        ..Stroke::default()
    };
    for shape in shapes {
        match shape {
            Shape::Polygon {
                points,
                fill,
                stroke,
            } => {
                if let Some(path) = path_of(points, true) {
                    pixmap.fill_path(
                        &path,
                        &paint(*fill),
                        FillRule::Winding,
                        Transform::identity(),
                        None,
                    );
                    if let Some(c) = stroke {
                        pixmap.stroke_path(&path, &paint(*c), &thin, Transform::identity(), None);
                    }
                }
            }
            Shape::Polyline {
                points,
                stroke,
                width_m,
            } => {
                if let Some(path) = path_of(points, false) {
                    let st = Stroke {
                        width: width_m * f.scale,
                        line_join: tiny_skia::LineJoin::Round,
                        ..Stroke::default()
                    };
                    pixmap.stroke_path(&path, &paint(*stroke), &st, Transform::identity(), None);
                }
            }
            Shape::Circle {
                centre,
                radius_m,
                fill,
                stroke,
            } => {
                let (x, y) = f.px(*centre);
                if let Some(path) = PathBuilder::from_circle(x, y, radius_m * f.scale) {
                    if let Some(c) = fill {
                        pixmap.fill_path(
                            &path,
                            &paint(*c),
                            FillRule::Winding,
                            Transform::identity(),
                            None,
                        );
                    }
                    if let Some(c) = stroke {
                        pixmap.stroke_path(&path, &paint(*c), &thin, Transform::identity(), None);
                    }
                }
            }
            Shape::Text {
                at,
                text,
                size_px,
                centred,
                colour,
            } => {
                // The stroke font's grid scaled so a capital is 0.7 of the size, a glyph's
                // box plus 1.5 units of gap per character, baseline at `at`.
                let unit = size_px * 0.7 / crate::font::CAP_UNITS;
                let advance = unit * (crate::font::WIDTH_UNITS + 1.5);
                let (mut x, y) = f.px(*at);
                if *centred {
                    x -= advance * text.chars().count() as f32 / 2.0;
                }
                let top = y - unit * crate::font::CAP_UNITS;
                let st = Stroke {
                    width: (size_px / 10.0).max(1.0),
                    line_cap: tiny_skia::LineCap::Round,
                    line_join: tiny_skia::LineJoin::Round,
                    ..Stroke::default()
                };
                for ch in text.chars() {
                    let mut pb = PathBuilder::new();
                    for line in crate::font::strokes(ch) {
                        for (i, p) in line.iter().enumerate() {
                            let (px, py) = (x + p[0] * unit, top + p[1] * unit);
                            if i == 0 {
                                pb.move_to(px, py);
                            } else {
                                pb.line_to(px, py);
                            }
                        }
                    }
                    if let Some(path) = pb.finish() {
                        pixmap.stroke_path(
                            &path,
                            &paint(*colour),
                            &st,
                            Transform::identity(),
                            None,
                        );
                    }
                    x += advance;
                }
            }
        }
    }
    Ok(pixmap)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rasterises one black label of `text` at (10, 10) on a 300 × 40 white picture and
    /// returns the picture's pixels that are not white.
    fn inked(text: &str) -> Vec<usize> {
        let frame = Frame {
            x0: 0.0,
            y1: 40.0,
            scale: 1.0,
            margin: 0.0,
        };
        let label = Shape::Text {
            at: [10.0, 10.0],
            text: text.into(),
            size_px: 20.0,
            centred: false,
            colour: Rgb(0, 0, 0),
        };
        let pixmap = raster(&[label], &frame, 300, 40).unwrap();
        pixmap
            .pixels()
            .iter()
            .enumerate()
            .filter(|(_, p)| p.red() < 250)
            .map(|(i, _)| i)
            .collect()
    }

    #[test]
    fn a_png_label_draws_words_not_only_numbers() {
        let words = inked("run d3");
        assert!(words.len() > 50, "{} pixels inked", words.len());
        assert_ne!(words, inked("run d4"), "a different name draws differently");
        assert!(inked("   ").is_empty());
        // The label stays within its line: 14 px of glyph above the baseline at y = 30 and
        // descenders below it.
        let rows: Vec<usize> = inked("Rg").iter().map(|i| i / 300).collect();
        let (top, bottom) = (rows.iter().min().unwrap(), rows.iter().max().unwrap());
        assert!(*top >= 14 && *bottom <= 37, "rows {top}..{bottom}");
        assert!(*bottom > 30, "the g's descender goes below the baseline");
    }
}
