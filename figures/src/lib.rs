//! The project's figures, drawn with plotters as PNG or SVG (chosen by the file name's
//! extension): learning curves (the paper's Figure 8), an episode's path over the arena
//! (Figures 3, 4, 6 and 7) and where a target set's targets were reached or missed. Each has a
//! title, axes with units and ticks, and a legend. PNG text is set in DejaVu Sans, compiled in,
//! so a figure looks the same on a machine without fonts; SVG names the same family.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use lalb_actor::sim::EnvLayout;
use lalb_proto::{Goal, Outcome};
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

const FONT: &str = "sans-serif";
static DEJAVU_SANS: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");

/// Why a figure was not written.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error("cannot draw {}: the file name must end in .svg or .png", path.display())]
    Format { path: PathBuf },
    #[error("nothing to draw in {}: {reason}", path.display())]
    Empty { path: PathBuf, reason: String },
    #[error("drawing {}: {reason}", path.display())]
    Draw { path: PathBuf, reason: String },
}

/// One run's learning curve: the mean return after each of its policy episodes.
pub struct Curve {
    pub name: String,
    pub means: Vec<f64>,
}

/// The mean of each value and the `window` before it, each summed afresh so that one huge
/// value does not leave its rounding in the means after it.
pub fn trailing_mean(values: &[f64], window: usize) -> Vec<f64> {
    (0..values.len())
        .map(|i| {
            let w = &values[i.saturating_sub(window)..=i];
            let n = w.len() as f64;
            match w.iter().sum::<f64>() {
                sum if sum.is_finite() => sum / n,
                // Finite values near f64::MAX overflow their sum, not their mean.
                _ => w.iter().map(|v| v / n).sum(),
            }
        })
        .collect()
}

/// One path over the arena: the body centre's positions, its goal and how it ended.
pub struct Trajectory<'a> {
    pub path: &'a [[f32; 3]],
    pub goal: Goal,
    pub outcome: Outcome,
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];
const GROUND: RGBColor = RGBColor(245, 242, 232);
const STONE: RGBColor = RGBColor(128, 118, 108);
const BLOCK: RGBColor = RGBColor(70, 80, 100);
const PLANK: RGBColor = RGBColor(196, 160, 110);
const TARGET: RGBColor = RGBColor(200, 30, 40);
const START: RGBColor = RGBColor(30, 120, 40);

fn outcome_colour(o: Outcome) -> RGBColor {
    match o {
        Outcome::Reached => RGBColor(20, 110, 200),
        Outcome::OutOfBounds => RGBColor(220, 120, 0),
        Outcome::Truncated => RGBColor(90, 90, 90),
    }
}

fn outcome_label(o: Outcome) -> &'static str {
    match o {
        Outcome::Reached => "reached",
        Outcome::OutOfBounds => "left the arena",
        Outcome::Truncated => "step limit",
    }
}

enum Format {
    Png,
    Svg,
}

fn format_of(out: &Path) -> Result<Format, FigureError> {
    match out.extension().and_then(|e| e.to_str()) {
        Some("png") => Ok(Format::Png),
        Some("svg") => Ok(Format::Svg),
        _ => Err(FigureError::Format { path: out.into() }),
    }
}

/// The font PNG text is set in, registered with plotters once per process.
fn register_font() -> Result<(), String> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, DEJAVU_SANS)
                .map_err(|_| "the compiled-in font does not parse".to_owned())
        })
        .clone()
}

/// Draws with `draw` on a `size` canvas of the backend `out`'s extension names, and writes it.
macro_rules! render {
    ($out:expr, $size:expr, $draw:expr) => {{
        let out: &Path = $out;
        let failed = |reason: String| FigureError::Draw {
            path: out.into(),
            reason,
        };
        let format = format_of(out)?;
        // Both backends measure text to lay out labels and legends.
        register_font().map_err(failed)?;
        match format {
            Format::Png => {
                let root = BitMapBackend::new(out, $size).into_drawing_area();
                $draw(&root).map_err(failed)?;
                root.present().map_err(|e| failed(e.to_string()))
            }
            Format::Svg => {
                let root = SVGBackend::new(out, $size).into_drawing_area();
                $draw(&root).map_err(failed)?;
                root.present().map_err(|e| failed(e.to_string()))
            }
        }
    }};
}

/// Learning curves, one line per run, named in a legend: the mean return of each policy
/// episode and the `window` before it, against the policy episode's index.
pub fn learning_curves(curves: &[Curve], window: usize, out: &Path) -> Result<(), FigureError> {
    if curves.iter().all(|c| c.means.is_empty()) {
        return Err(FigureError::Empty {
            path: out.into(),
            reason: "no episodes".into(),
        });
    }
    render!(
        out,
        (1000, 600),
        |root: &DrawingArea<_, Shift>| draw_curves(root, curves, window)
    )
}

fn draw_curves<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    curves: &[Curve],
    window: usize,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let longest = curves.iter().map(|c| c.means.len()).max().unwrap_or(1);
    let (mut lo, mut hi) = curves
        .iter()
        .flat_map(|c| c.means.iter().copied())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(v), h.max(v))
        });
    if hi - lo < 1e-9 {
        (lo, hi) = (lo - 1.0, hi + 1.0);
    }
    let pad = (hi - lo) * 0.05;
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("Learning curve: mean return of each episode and the {window} before it"),
            (FONT, 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(0f64..(longest.max(2) - 1) as f64, (lo - pad)..(hi + pad))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("policy episode (demonstrations left out)")
        .y_desc("mean return")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .draw()
        .map_err(err)?;
    for (i, c) in curves.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                c.means.iter().enumerate().map(|(e, v)| (e as f64, *v)),
                colour.stroke_width(2),
            ))
            .map_err(err)?
            .label(c.name.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3))
            });
    }
    draw_legend(&mut chart, SeriesLabelPosition::LowerRight, 15).map_err(err)?;
    Ok(())
}

/// Paths over the arena of `layout`, each with its goal ringed (the success radius) and its
/// end ringed in its outcome's colour; the stones, blocks, planks and start beneath.
pub fn top_view(
    layout: &EnvLayout,
    paths: &[Trajectory<'_>],
    title: &str,
    out: &Path,
) -> Result<(), FigureError> {
    render!(out, canvas(layout), |root: &DrawingArea<_, Shift>| {
        draw_top_view(root, layout, title, |chart| draw_paths(chart, paths))
    })
}

/// Where each target of a set lies, as a dot in its outcome's colour, with a legend counting
/// each outcome.
pub fn targets_view(
    layout: &EnvLayout,
    targets: &[(Goal, Outcome)],
    title: &str,
    out: &Path,
) -> Result<(), FigureError> {
    render!(out, canvas(layout), |root: &DrawingArea<_, Shift>| {
        draw_top_view(root, layout, title, |chart| draw_targets(chart, targets))
    })
}

/// Pixels per metre of a top view.
const PX_PER_M: f64 = 100.0;
const TOP_MARGIN_PX: u32 = 15;
const X_AXIS_PX: u32 = 45;
const Y_AXIS_PX: u32 = 60;
const CAPTION_PX: u32 = 40;

/// A canvas on which the arena is drawn at [`PX_PER_M`] in both directions.
fn canvas(layout: &EnvLayout) -> (u32, u32) {
    let a = layout.arena;
    let w = (f64::from(a.x[1] - a.x[0]) * PX_PER_M).ceil() as u32;
    let h = (f64::from(a.y[1] - a.y[0]) * PX_PER_M).ceil() as u32;
    (
        w + Y_AXIS_PX + 2 * TOP_MARGIN_PX,
        h + X_AXIS_PX + CAPTION_PX + 2 * TOP_MARGIN_PX,
    )
}

/// A chart in metres or episodes on both axes: every figure here is one.
type TopChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The series' names in a box at `position`, over what lies beneath.
fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut TopChart<'a, DB>,
    position: SeriesLabelPosition,
    size: u32,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, size))
        .draw()
}

fn draw_top_view<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    layout: &EnvLayout,
    title: &str,
    overlay: impl FnOnce(&mut TopChart<'_, DB>) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let a = layout.arena;
    let (x0, x1) = (f64::from(a.x[0]), f64::from(a.x[1]));
    let (y0, y1) = (f64::from(a.y[0]), f64::from(a.y[1]));
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FONT, 20))
        .margin(TOP_MARGIN_PX)
        .x_label_area_size(X_AXIS_PX)
        .y_label_area_size(Y_AXIS_PX)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .x_label_formatter(&|v| format!("{v:.1}"))
        .y_label_formatter(&|v| format!("{v:.1}"))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .draw()
        .map_err(err)?;
    let xy = |p: &[f32; 2]| (f64::from(p[0]), f64::from(p[1]));
    let ground = vec![(x0, y0), (x1, y0), (x1, y1), (x0, y1)];
    chart
        .draw_series(std::iter::once(Polygon::new(ground, GROUND.filled())))
        .map_err(err)?;
    // Each kind of obstacle drawn, and named once in the legend.
    let swatch = |c: RGBColor| {
        move |(x, y): (i32, i32)| Rectangle::new([(x - 6, y - 5), (x + 6, y + 5)], c.filled())
    };
    let planks: Vec<Vec<(f64, f64)>> = layout
        .planks
        .iter()
        .map(|p| p.corners().iter().map(xy).collect())
        .collect();
    let stones = layout.stones.len();
    let footprints: Vec<Vec<(f64, f64)>> = layout
        .footprints()
        .iter()
        .map(|f| f.vertices.iter().map(xy).collect())
        .collect();
    for (kind, colour, shapes) in [
        ("plank (5 cm)", PLANK, &planks[..]),
        ("stone", STONE, &footprints[..stones]),
        ("block", BLOCK, &footprints[stones..]),
    ] {
        if shapes.is_empty() {
            continue;
        }
        chart
            .draw_series(
                shapes
                    .iter()
                    .map(|v| Polygon::new(v.clone(), colour.filled())),
            )
            .map_err(err)?
            .label(kind)
            .legend(swatch(colour));
    }
    let start = xy(&layout.start.xy);
    chart
        .draw_series(std::iter::once(Polygon::new(
            disc(start, 0.08),
            START.filled(),
        )))
        .map_err(err)?
        .label("start")
        .legend(|(x, y)| Circle::new((x, y), 5, START.filled()));
    overlay(&mut chart).map_err(err)?;
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight, 14).map_err(err)?;
    Ok(())
}

/// A circle of `radius` metres round `centre`, as a closed outline in metres.
fn disc(centre: (f64, f64), radius: f64) -> Vec<(f64, f64)> {
    (0..=48)
        .map(|i| {
            let t = f64::from(i) / 48.0 * std::f64::consts::TAU;
            (centre.0 + radius * t.cos(), centre.1 + radius * t.sin())
        })
        .collect()
}

fn draw_paths<DB: DrawingBackend>(
    chart: &mut TopChart<'_, DB>,
    paths: &[Trajectory<'_>],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let mut labelled = Vec::new();
    for t in paths {
        let goal = (f64::from(t.goal[0]), f64::from(t.goal[1]));
        chart.draw_series(std::iter::once(PathElement::new(
            disc(goal, 0.15),
            TARGET.stroke_width(2),
        )))?;
        chart.draw_series(std::iter::once(Polygon::new(
            disc(goal, 0.03),
            TARGET.filled(),
        )))?;
        let colour = outcome_colour(t.outcome);
        let line: Vec<_> = t
            .path
            .iter()
            .map(|p| (f64::from(p[0]), f64::from(p[1])))
            .collect();
        let end = line.last().copied();
        let drawn = chart.draw_series(std::iter::once(PathElement::new(
            line,
            colour.stroke_width(3),
        )))?;
        if !labelled.contains(&t.outcome) {
            labelled.push(t.outcome);
            drawn
                .label(format!("path, {}", outcome_label(t.outcome)))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
                });
        }
        if let Some(end) = end {
            chart.draw_series(std::iter::once(PathElement::new(
                disc(end, 0.15),
                colour.stroke_width(2),
            )))?;
        }
    }
    if !paths.is_empty() {
        chart
            .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
            .label("target (0.15 m success radius)")
            .legend(|(x, y)| Circle::new((x, y), 6, TARGET.stroke_width(2)));
    }
    Ok(())
}

fn draw_targets<DB: DrawingBackend>(
    chart: &mut TopChart<'_, DB>,
    targets: &[(Goal, Outcome)],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    for outcome in [Outcome::Reached, Outcome::Truncated, Outcome::OutOfBounds] {
        let colour = outcome_colour(outcome);
        let here: Vec<_> = targets.iter().filter(|(_, o)| *o == outcome).collect();
        let count = here.len();
        chart
            .draw_series(
                here.into_iter().map(|(g, _)| {
                    Circle::new((f64::from(g[0]), f64::from(g[1])), 4, colour.filled())
                }),
            )?
            .label(format!("{} ({count})", outcome_label(outcome)))
            .legend(move |(x, y)| Circle::new((x, y), 5, colour.filled()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("lalb-figures-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_curve_is_written_as_png_and_svg_with_its_words() {
        let dir = scratch("curve");
        let curves = [
            Curve {
                name: "SAC + HER".into(),
                means: (0..50).map(|i| f64::from(i) * 10.0 - 200.0).collect(),
            },
            Curve {
                name: "SAC + LALB-HER".into(),
                means: (0..80).map(|i| f64::from(i) * 5.0).collect(),
            },
        ];
        let png = dir.join("c.png");
        learning_curves(&curves, 100, &png).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let svg = dir.join("c.svg");
        learning_curves(&curves, 100, &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        for words in [
            "SAC + LALB-HER",
            "mean return",
            "policy episode",
            "the 100 before it",
        ] {
            assert!(text.contains(words), "{words} missing from the SVG");
        }
        let e = learning_curves(&curves, 100, &dir.join("c.jpg")).unwrap_err();
        assert!(e.to_string().contains("must end in .svg or .png"), "{e}");
        let e = learning_curves(&[], 100, &png).unwrap_err();
        assert!(e.to_string().contains("no episodes"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_top_view_draws_the_arena_its_axes_and_a_legend() {
        let dir = scratch("top");
        let layout = EnvLayout::load("planks").unwrap();
        let path = [[0.0, 0.0, 0.1], [0.5, 0.8, 0.1], [-1.0, 3.4, 0.1]];
        let paths = [Trajectory {
            path: &path,
            goal: layout.target,
            outcome: Outcome::Reached,
        }];
        let svg = dir.join("t.svg");
        top_view(&layout, &paths, "Greedy episode", &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        for words in ["Greedy episode", "x (m)", "y (m)", "path, reached", "start"] {
            assert!(text.contains(words), "{words} missing from the SVG");
        }
        let png = dir.join("t.png");
        top_view(&layout, &paths, "Greedy episode", &png).unwrap();
        assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
        let targets = [
            (layout.target, Outcome::Reached),
            ([1.0, 1.0], Outcome::Truncated),
        ];
        targets_view(&layout, &targets, "2 targets", &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(
            text.contains("reached (1)") && text.contains("step limit (1)"),
            "{text}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn trailing_mean_is_the_episode_and_the_window_before_it() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(trailing_mean(&v, 2), vec![1.0, 1.5, 2.0, 3.0, 4.0]);
        assert_eq!(trailing_mean(&v, 100), vec![1.0, 1.5, 2.0, 2.5, 3.0]);
        assert_eq!(trailing_mean(&v, 0), v.to_vec());
    }

    #[test]
    fn a_huge_return_leaves_no_rounding_in_the_means_after_it() {
        let v = [1e20, -1341.0, -1341.0];
        assert_eq!(trailing_mean(&v, 1)[2], -1341.0);
        // Returns near f64::MAX: their sum overflows, their mean does not.
        let huge = [1.7e308, 1.7e308, 5.0];
        assert_eq!(trailing_mean(&huge, 100)[1], 1.7e308);
        assert!(trailing_mean(&huge, 100).iter().all(|m| m.is_finite()));
    }
}
