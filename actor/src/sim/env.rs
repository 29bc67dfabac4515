//! Environment layouts: the arena, its obstacles, the start pose and the training target, read
//! from data files (`configs/envs/*.toml`).
//!
//! A layout names exactly [`THREAT_OBSTACLES`] threatening obstacles (stones first, then blocks),
//! which are s1 of the observation in file order; planks are terrain, not obstacles.

use std::path::{Path, PathBuf};

use lalb_proto::{Goal, THREAT_OBSTACLES};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

/// The layouts built into the binary, by name.
pub const BUILTIN: &[(&str, &str)] = &[
    ("train", include_str!("../../../configs/envs/train.toml")),
    ("planks", include_str!("../../../configs/envs/planks.toml")),
];

/// Points on the hull of a generated stone (the reference scene's 24-point hulls).
pub const STONE_HULL_POINTS: usize = 24;

/// Why a layout cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LayoutError {
    #[error("unknown environment {name:?}: built in are {known}, or give a path to a .toml file")]
    Unknown { name: String, known: String },
    #[error("cannot read environment file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("environment {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("environment {origin}: {field} = {value}: {reason}")]
    Field {
        origin: String,
        field: String,
        value: String,
        reason: String,
    },
    #[error(
        "environment {origin}: {stones} stones and {blocks} blocks make {} threatening obstacles; \
         the observation has room for exactly {THREAT_OBSTACLES}",
        stones + blocks
    )]
    ObstacleCount {
        origin: String,
        stones: usize,
        blocks: usize,
    },
    #[error("environment {origin}: {what} at ({x}, {y}) is {reason}")]
    Placement {
        origin: String,
        what: String,
        x: f32,
        y: f32,
        reason: String,
    },
    #[error("environment {origin} extends {base:?}, which extends again: one level only")]
    NestedExtends { origin: String, base: String },
    #[error(
        "environment {origin}: extends = {base:?} is neither a built-in layout ({known}) nor {beside}"
    )]
    UnknownBase {
        origin: String,
        base: String,
        known: String,
        beside: String,
    },
}

/// The arena: foot tips must stay inside this x–y rectangle (R1).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arena {
    /// [min, max] along x, metres.
    pub x: [f32; 2],
    /// [min, max] along y, metres.
    pub y: [f32; 2],
}

impl Arena {
    pub fn contains(&self, x: f32, y: f32) -> bool {
        x >= self.x[0] && x <= self.x[1] && y >= self.y[0] && y <= self.y[1]
    }

    /// Distance from (x, y) to the nearest arena edge (negative outside).
    pub fn margin(&self, x: f32, y: f32) -> f32 {
        (x - self.x[0])
            .min(self.x[1] - x)
            .min(y - self.y[0])
            .min(self.y[1] - y)
    }
}

/// Where and how each episode starts.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Start {
    /// Body centre (x, y), metres.
    pub xy: [f32; 2],
    /// Heading of the robot about the vertical, degrees.
    #[serde(default)]
    pub yaw_deg: f32,
}

/// An irregular stone: the convex hull of 24 points on a jittered ellipsoid.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stone {
    /// Centre (x, y), metres.
    pub centre: [f32; 2],
    /// Ellipsoid semi-axes (a, b, c), metres; c is vertical.
    pub semi_axes: [f32; 3],
    #[serde(default)]
    pub yaw_deg: f32,
    /// How far the stone is sunk into the ground, metres (so it sits, not balances).
    #[serde(default = "default_sink")]
    pub sink_m: f32,
    /// Radial jitter of the hull points, as a fraction of the semi-axes.
    #[serde(default = "default_irregularity")]
    pub irregularity: f32,
    /// Seed of this stone's shape (the jitter): the shape is data, fixed by the file.
    pub shape_seed: u64,
}

fn default_sink() -> f32 {
    0.02
}
fn default_irregularity() -> f32 {
    0.25
}

/// A box resting on the ground: the large blocks and the planks.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Slab {
    /// Centre (x, y), metres.
    pub centre: [f32; 2],
    /// Size along its own x, y and z, metres.
    pub size: [f32; 3],
    #[serde(default)]
    pub yaw_deg: f32,
}

/// A validated environment layout.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvLayout {
    pub name: String,
    pub arena: Arena,
    pub start: Start,
    /// The fixed training target (x, y).
    pub target: Goal,
    pub stones: Vec<Stone>,
    pub blocks: Vec<Slab>,
    pub planks: Vec<Slab>,
    /// Targets (and the start) must keep this x–y clearance from every threatening obstacle, m.
    pub obstacle_clearance_m: f32,
    /// Targets must keep this clearance from the arena edges, metres.
    pub edge_margin_m: f32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLayout {
    name: Option<String>,
    extends: Option<String>,
    arena: Option<Arena>,
    start: Option<Start>,
    target: Option<Goal>,
    stones: Option<Vec<Stone>>,
    blocks: Option<Vec<Slab>>,
    #[serde(default)]
    planks: Vec<Slab>,
    obstacle_clearance_m: Option<f32>,
    edge_margin_m: Option<f32>,
}

impl EnvLayout {
    /// A built-in layout by name, or a layout file by path (anything ending in `.toml`).
    pub fn load(name_or_path: &str) -> Result<Self, LayoutError> {
        if name_or_path.ends_with(".toml") {
            return Self::from_file(Path::new(name_or_path));
        }
        let text = builtin_text(name_or_path)?;
        Self::parse(text, name_or_path, None)
    }

    /// A layout file; `extends = "NAME"` refers to a built-in layout or to `NAME.toml` beside it.
    pub fn from_file(path: &Path) -> Result<Self, LayoutError> {
        let text = std::fs::read_to_string(path).map_err(|source| LayoutError::Io {
            path: path.to_owned(),
            source,
        })?;
        let origin = path.display().to_string();
        let layout = Self::parse(&text, &origin, path.parent())?;
        // A layout is reported by its name: a file may take a built-in's only by being it.
        if let Ok(builtin) = builtin_text(&layout.name)
            && Self::parse(builtin, &layout.name, None)? != layout
        {
            return Err(LayoutError::Field {
                origin,
                field: "name".into(),
                value: format!("{:?}", layout.name),
                reason: "is a built-in layout's name, and this layout differs from it; give it a name of its own".into(),
            });
        }
        Ok(layout)
    }

    /// Parses and validates a layout; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str, dir: Option<&Path>) -> Result<Self, LayoutError> {
        let raw = parse_raw(text, origin)?;
        let base = match &raw.extends {
            None => None,
            Some(base) => {
                let beside = dir
                    .map(|d| d.join(format!("{base}.toml")))
                    .filter(|p| p.exists());
                let (base_text, base_origin) = match beside {
                    Some(p) => (
                        std::fs::read_to_string(&p).map_err(|source| LayoutError::Io {
                            path: p.clone(),
                            source,
                        })?,
                        p.display().to_string(),
                    ),
                    None => match builtin_text(base) {
                        Ok(text) => (text.to_owned(), base.clone()),
                        Err(LayoutError::Unknown { known, .. }) => {
                            return Err(LayoutError::UnknownBase {
                                origin: origin.into(),
                                base: base.clone(),
                                known,
                                beside: match dir {
                                    Some(d) => {
                                        format!(
                                            "a file {}",
                                            d.join(format!("{base}.toml")).display()
                                        )
                                    }
                                    None => "a file (a built-in layout has none beside it)".into(),
                                },
                            });
                        }
                        Err(e) => return Err(e),
                    },
                };
                let base_raw = parse_raw(&base_text, &base_origin)?;
                if base_raw.extends.is_some() {
                    return Err(LayoutError::NestedExtends {
                        origin: origin.into(),
                        base: base.clone(),
                    });
                }
                Some(base_raw)
            }
        };
        let missing = |field: &str| LayoutError::Parse {
            origin: origin.into(),
            message: format!("missing field `{field}`"),
        };
        macro_rules! field {
            ($f:ident) => {
                raw.$f
                    .or_else(|| base.as_ref().and_then(|b| b.$f.clone()))
                    .ok_or_else(|| missing(stringify!($f)))
            };
        }
        let mut planks = base.as_ref().map(|b| b.planks.clone()).unwrap_or_default();
        planks.extend(raw.planks.iter().copied());
        let layout = EnvLayout {
            name: raw.name.clone().unwrap_or_else(|| origin.to_owned()),
            arena: field!(arena)?,
            start: field!(start)?,
            target: field!(target)?,
            stones: field!(stones)?,
            blocks: field!(blocks)?,
            planks,
            obstacle_clearance_m: field!(obstacle_clearance_m).unwrap_or(0.35),
            edge_margin_m: field!(edge_margin_m).unwrap_or(0.4),
        };
        layout.validate(origin)?;
        Ok(layout)
    }

    /// A fingerprint of what the layout holds, its name left out: FNV-1a (64 bits) over
    /// every value in a fixed order (the arena, the start, the target, each stone, block and
    /// plank, the two margins; counts before lists; floats by their bits, -0 as 0), as 16
    /// hex digits. Two layouts that differ in any obstacle, the arena, the start or a margin
    /// differ here, whatever they are called; `eval.json` and a run's `env-digest` record it.
    pub fn digest(&self) -> String {
        let mut words: Vec<u64> = Vec::new();
        let floats = |words: &mut Vec<u64>, values: &[f32]| {
            words.extend(values.iter().map(|v| u64::from((v + 0.0).to_bits())));
        };
        floats(&mut words, &self.arena.x);
        floats(&mut words, &self.arena.y);
        floats(&mut words, &self.start.xy);
        floats(&mut words, &[self.start.yaw_deg]);
        floats(&mut words, &self.target);
        words.push(self.stones.len() as u64);
        for st in &self.stones {
            floats(&mut words, &st.centre);
            floats(&mut words, &st.semi_axes);
            floats(&mut words, &[st.yaw_deg, st.sink_m, st.irregularity]);
            words.push(st.shape_seed);
        }
        for slabs in [&self.blocks, &self.planks] {
            words.push(slabs.len() as u64);
            for slab in slabs {
                floats(&mut words, &slab.centre);
                floats(&mut words, &slab.size);
                floats(&mut words, &[slab.yaw_deg]);
            }
        }
        floats(&mut words, &[self.obstacle_clearance_m, self.edge_margin_m]);
        lalb_proto::digest::fnv1a_hex(words.iter().flat_map(|w| w.to_le_bytes()))
    }

    fn validate(&self, origin: &str) -> Result<(), LayoutError> {
        let bad = |field: String, value: String, reason: &str| LayoutError::Field {
            origin: origin.into(),
            field,
            value,
            reason: reason.into(),
        };
        let finite = |field: String, values: &[f32]| -> Result<(), LayoutError> {
            match values.iter().find(|v| !v.is_finite()) {
                Some(v) => Err(bad(field, v.to_string(), "must be finite")),
                None => Ok(()),
            }
        };
        let positive = |field: String, values: &[f32]| -> Result<(), LayoutError> {
            finite(field.clone(), values)?;
            match values.iter().find(|v| **v <= 0.0) {
                Some(v) => Err(bad(field, v.to_string(), "must be positive")),
                None => Ok(()),
            }
        };
        // The name reports every evaluation and keys every episode's environment.
        if self.name.trim().is_empty() || self.name.contains('\n') {
            return Err(bad(
                "name".into(),
                format!("{:?}", self.name),
                "must be a non-empty name on one line",
            ));
        }
        finite("arena.x".into(), &self.arena.x)?;
        finite("arena.y".into(), &self.arena.y)?;
        for (axis, [lo, hi]) in [("x", self.arena.x), ("y", self.arena.y)] {
            if hi - lo < 1.0 {
                return Err(bad(
                    format!("arena.{axis}"),
                    format!("[{lo}, {hi}]"),
                    "must span at least 1 m",
                ));
            }
            // The observation's distances are scaled for an arena of metres (S1..S7); 100 m
            // is 15 times the paper's.
            if hi - lo > 100.0 {
                return Err(bad(
                    format!("arena.{axis}"),
                    format!("[{lo}, {hi}]"),
                    "must span at most 100 m",
                ));
            }
        }
        finite("start.xy".into(), &self.start.xy)?;
        finite("start.yaw_deg".into(), &[self.start.yaw_deg])?;
        finite("target".into(), &self.target)?;
        positive("obstacle_clearance_m".into(), &[self.obstacle_clearance_m])?;
        positive("edge_margin_m".into(), &[self.edge_margin_m])?;
        for (i, s) in self.stones.iter().enumerate() {
            finite(format!("stones[{i}].centre"), &s.centre)?;
            positive(format!("stones[{i}].semi_axes"), &s.semi_axes)?;
            finite(format!("stones[{i}].yaw_deg"), &[s.yaw_deg])?;
            finite(format!("stones[{i}].sink_m"), &[s.sink_m])?;
            if s.sink_m < 0.0 || s.sink_m >= s.semi_axes[2] {
                return Err(bad(
                    format!("stones[{i}].sink_m"),
                    s.sink_m.to_string(),
                    "must be in [0, semi_axes[2])",
                ));
            }
            if !(0.0..0.9).contains(&s.irregularity) {
                return Err(bad(
                    format!("stones[{i}].irregularity"),
                    s.irregularity.to_string(),
                    "must be in [0, 0.9)",
                ));
            }
        }
        for (kind, slabs) in [("blocks", &self.blocks), ("planks", &self.planks)] {
            for (i, b) in slabs.iter().enumerate() {
                finite(format!("{kind}[{i}].centre"), &b.centre)?;
                positive(format!("{kind}[{i}].size"), &b.size)?;
                finite(format!("{kind}[{i}].yaw_deg"), &[b.yaw_deg])?;
            }
        }
        if self.stones.len() + self.blocks.len() != THREAT_OBSTACLES {
            return Err(LayoutError::ObstacleCount {
                origin: origin.into(),
                stones: self.stones.len(),
                blocks: self.blocks.len(),
            });
        }
        let place = |what: &str, [x, y]: [f32; 2], clearance: f32| -> Result<(), LayoutError> {
            let err = |reason: String| LayoutError::Placement {
                origin: origin.into(),
                what: what.into(),
                x,
                y,
                reason,
            };
            if self.arena.margin(x, y) < self.edge_margin_m {
                return Err(err(format!(
                    "within {} m of the arena edge or outside it",
                    self.edge_margin_m
                )));
            }
            for (i, fp) in self.footprints().iter().enumerate() {
                let d = fp.distance(x, y);
                if d < clearance {
                    let inside = if d <= 0.0 { "inside" } else { "too near" };
                    return Err(err(format!(
                        "{inside} threatening obstacle {i} ({d:.3} m away, clearance {clearance} m)"
                    )));
                }
            }
            Ok(())
        };
        place("start", self.start.xy, self.obstacle_clearance_m)?;
        place("target", self.target, self.obstacle_clearance_m)?;
        // Every obstacle stands in the arena: one outside it would still fill a slot of the
        // observation, an obstacle the robot can never meet.
        let centres = self
            .stones
            .iter()
            .enumerate()
            .map(|(i, s)| (format!("stones[{i}].centre"), s.centre))
            .chain(
                self.blocks
                    .iter()
                    .enumerate()
                    .map(|(i, b)| (format!("blocks[{i}].centre"), b.centre)),
            )
            .chain(
                self.planks
                    .iter()
                    .enumerate()
                    .map(|(i, p)| (format!("planks[{i}].centre"), p.centre)),
            );
        for (field, [x, y]) in centres {
            if self.arena.margin(x, y) < 0.0 {
                return Err(bad(field, format!("[{x}, {y}]"), "is outside the arena"));
            }
        }
        // The robot is not dropped onto or into a plank: its legs would start inside it.
        for (i, plank) in self.planks.iter().enumerate() {
            let d = plank
                .footprint()
                .distance(self.start.xy[0], self.start.xy[1]);
            if d < self.obstacle_clearance_m {
                return Err(LayoutError::Placement {
                    origin: origin.into(),
                    what: "start".into(),
                    x: self.start.xy[0],
                    y: self.start.xy[1],
                    reason: format!(
                        "{} plank {i} ({d:.3} m away, clearance {} m)",
                        if d <= 0.0 { "on" } else { "too near" },
                        self.obstacle_clearance_m
                    ),
                });
            }
        }
        Ok(())
    }

    /// The x–y footprints of the threatening obstacles, in observation order.
    pub fn footprints(&self) -> Vec<Footprint> {
        let stones = self
            .stones
            .iter()
            .map(|s| Footprint::hull(s.hull_points().iter().map(|p| [p[0], p[1]]).collect()));
        let blocks = self.blocks.iter().map(Slab::footprint);
        stones.chain(blocks).collect()
    }

    /// The centroids of the threatening obstacles (3-D, for R3), in observation order.
    pub fn obstacle_centroids(&self) -> Vec<[f32; 3]> {
        let stones = self
            .stones
            .iter()
            .map(|s| [s.centre[0], s.centre[1], s.semi_axes[2] - s.sink_m]);
        let blocks = self
            .blocks
            .iter()
            .map(|b| [b.centre[0], b.centre[1], b.size[2] / 2.0]);
        stones.chain(blocks).collect()
    }
}

fn parse_raw(text: &str, origin: &str) -> Result<RawLayout, LayoutError> {
    toml::from_str(text).map_err(|e| LayoutError::Parse {
        origin: origin.into(),
        message: lalb_proto::text::clip_long_lines(&e.to_string()),
    })
}

fn builtin_text(name: &str) -> Result<&'static str, LayoutError> {
    BUILTIN
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .ok_or_else(|| LayoutError::Unknown {
            name: name.into(),
            known: BUILTIN
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", "),
        })
}

impl Stone {
    /// The hull points in world coordinates (z up, ground at 0): a Fibonacci sphere scaled to
    /// the semi-axes, each point's radius jittered by the shape seed.
    pub fn hull_points(&self) -> Vec<[f32; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.shape_seed);
        let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
        let (sin_yaw, cos_yaw) = self.yaw_deg.to_radians().sin_cos();
        let zc = self.semi_axes[2] - self.sink_m;
        (0..STONE_HULL_POINTS)
            .map(|k| {
                let z = 1.0 - 2.0 * (k as f32 + 0.5) / STONE_HULL_POINTS as f32;
                let r = (1.0 - z * z).sqrt();
                let phi = golden * k as f32;
                let jitter = 1.0 + self.irregularity * (2.0 * rng.random::<f32>() - 1.0);
                let (lx, ly, lz) = (
                    r * phi.cos() * self.semi_axes[0] * jitter,
                    r * phi.sin() * self.semi_axes[1] * jitter,
                    z * self.semi_axes[2] * jitter,
                );
                [
                    self.centre[0] + cos_yaw * lx - sin_yaw * ly,
                    self.centre[1] + sin_yaw * lx + cos_yaw * ly,
                    (zc + lz).max(0.0),
                ]
            })
            .collect()
    }
}

impl Slab {
    /// The x–y footprint: the polygon of its corners.
    pub fn footprint(&self) -> Footprint {
        Footprint::hull(self.corners().to_vec())
    }

    /// The four x–y corners, counter-clockwise.
    pub fn corners(&self) -> [[f32; 2]; 4] {
        let (s, c) = self.yaw_deg.to_radians().sin_cos();
        let (hx, hy) = (self.size[0] / 2.0, self.size[1] / 2.0);
        [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)].map(|(x, y)| {
            [
                self.centre[0] + c * x - s * y,
                self.centre[1] + s * x + c * y,
            ]
        })
    }
}

/// A convex polygon in the x–y plane, counter-clockwise.
#[derive(Clone, Debug, PartialEq)]
pub struct Footprint {
    pub vertices: Vec<[f32; 2]>,
}

impl Footprint {
    /// The convex hull of some points (Andrew's monotone chain).
    pub fn hull(mut points: Vec<[f32; 2]>) -> Self {
        points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        points.dedup();
        if points.len() < 3 {
            return Self { vertices: points };
        }
        let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
            (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
        };
        let mut hull: Vec<[f32; 2]> = Vec::with_capacity(points.len() * 2);
        for pass in 0..2 {
            let start = hull.len();
            let iter: Box<dyn Iterator<Item = &[f32; 2]>> = if pass == 0 {
                Box::new(points.iter())
            } else {
                Box::new(points.iter().rev())
            };
            for &p in iter {
                while hull.len() >= start + 2
                    && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
                {
                    hull.pop();
                }
                hull.push(p);
            }
            hull.pop();
        }
        Self { vertices: hull }
    }

    /// Distance from (x, y) to the polygon: 0 inside, else to the nearest edge.
    pub fn distance(&self, x: f32, y: f32) -> f32 {
        let n = self.vertices.len();
        let mut inside = n >= 3;
        let mut best = f32::INFINITY;
        for i in 0..n {
            let a = self.vertices[i];
            let b = self.vertices[(i + 1) % n];
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let (px, py) = (x - a[0], y - a[1]);
            if ex * py - ey * px < 0.0 {
                inside = false;
            }
            let len2 = ex * ex + ey * ey;
            let t = if len2 > 0.0 {
                ((px * ex + py * ey) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (dx, dy) = (px - t * ex, py - t * ey);
            best = best.min((dx * dx + dy * dy).sqrt());
        }
        if inside { 0.0 } else { best }
    }
}

/// Draws random usable targets for a layout (see [`TargetSampler::usable`]).
pub struct TargetSampler {
    layout: EnvLayout,
    footprints: Vec<Footprint>,
}

/// Why a point is not a usable target.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TargetProblem {
    #[error("not a finite number")]
    NotFinite,
    #[error("outside the arena (x in [{}, {}], y in [{}, {}])", x[0], x[1], y[0], y[1])]
    OutsideArena { x: [f32; 2], y: [f32; 2] },
    #[error("{distance_m:.3} m from the arena's edge, nearer than its {margin_m} m margin")]
    NearEdge { distance_m: f32, margin_m: f32 },
    #[error("inside obstacle {obstacle}")]
    InsideObstacle { obstacle: usize },
    #[error(
        "{distance_m:.3} m from obstacle {obstacle}, nearer than the {clearance_m} m clearance"
    )]
    NearObstacle {
        obstacle: usize,
        distance_m: f32,
        clearance_m: f32,
    },
}

/// Rejection sampling gave up: the layout leaves (almost) no room for targets.
#[derive(Debug, thiserror::Error)]
#[error("environment {env}: no obstacle-free target found in {tries} tries")]
pub struct NoRoomForTargets {
    pub env: String,
    pub tries: usize,
}

impl TargetSampler {
    pub fn new(layout: &EnvLayout) -> Self {
        Self {
            footprints: layout.footprints(),
            layout: layout.clone(),
        }
    }

    /// Whether (x, y) is a usable target: inside the arena by the edge margin and at least the
    /// clearance away from every threatening obstacle.
    pub fn usable(&self, x: f32, y: f32) -> bool {
        self.check(x, y).is_ok()
    }

    /// Why (x, y) is not a usable target, if it is not.
    pub fn check(&self, x: f32, y: f32) -> Result<(), TargetProblem> {
        let l = &self.layout;
        if !(x.is_finite() && y.is_finite()) {
            return Err(TargetProblem::NotFinite);
        }
        let margin = l.arena.margin(x, y);
        if margin < 0.0 {
            return Err(TargetProblem::OutsideArena {
                x: l.arena.x,
                y: l.arena.y,
            });
        }
        if margin < l.edge_margin_m {
            return Err(TargetProblem::NearEdge {
                distance_m: margin,
                margin_m: l.edge_margin_m,
            });
        }
        for (obstacle, f) in self.footprints.iter().enumerate() {
            let d = f.distance(x, y);
            if d == 0.0 {
                return Err(TargetProblem::InsideObstacle { obstacle });
            }
            if d < l.obstacle_clearance_m {
                return Err(TargetProblem::NearObstacle {
                    obstacle,
                    distance_m: d,
                    clearance_m: l.obstacle_clearance_m,
                });
            }
        }
        Ok(())
    }

    /// One target, uniform over the usable area.
    pub fn sample(&self, rng: &mut impl Rng) -> Result<Goal, NoRoomForTargets> {
        let l = &self.layout;
        let m = l.edge_margin_m;
        const TRIES: usize = 100_000;
        for _ in 0..TRIES {
            let x = rng.random_range(l.arena.x[0] + m..=l.arena.x[1] - m);
            let y = rng.random_range(l.arena.y[0] + m..=l.arena.y[1] - m);
            if self.usable(x, y) {
                return Ok([x, y]);
            }
        }
        Err(NoRoomForTargets {
            env: l.name.clone(),
            tries: TRIES,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_layouts_load() {
        let train = EnvLayout::load("train").unwrap();
        assert_eq!(train.target, [-1.02, 3.5]);
        assert_eq!(
            (train.stones.len(), train.blocks.len(), train.planks.len()),
            (5, 2, 0)
        );
        for b in &train.blocks {
            assert_eq!(b.size, [2.9, 0.4, 0.6]);
        }
        let planks = EnvLayout::load("planks").unwrap();
        assert_eq!(planks.planks.len(), 9);
        assert!(
            planks
                .planks
                .iter()
                .all(|p| (p.size[2] - 0.05).abs() < 1e-6)
        );
        assert_eq!(
            (planks.stones.clone(), planks.blocks.clone()),
            (train.stones, train.blocks)
        );
    }

    #[test]
    fn the_built_in_layouts_digests_are_pinned() {
        // A change here re-evaluates every experiment's runs and refuses every run's resume:
        // only for a change of what a layout holds.
        let train = EnvLayout::load("train").unwrap();
        let planks = EnvLayout::load("planks").unwrap();
        assert_eq!(train.digest(), "0318c388745526a4");
        assert_eq!(planks.digest(), "f231475cc2c21bfc");
        // Not the name, and -0 is 0.
        let renamed = EnvLayout {
            name: "other".into(),
            start: Start {
                yaw_deg: -train.start.yaw_deg,
                ..train.start
            },
            ..train.clone()
        };
        assert_eq!(renamed.digest(), train.digest());
        let moved = EnvLayout {
            target: [train.target[0] + 0.01, train.target[1]],
            ..train.clone()
        };
        assert_ne!(moved.digest(), train.digest());
    }

    #[test]
    fn unknown_name_lists_the_known_ones() {
        let e = EnvLayout::load("moon").unwrap_err().to_string();
        assert!(
            e.contains("\"moon\"") && e.contains("train") && e.contains("planks"),
            "{e}"
        );
    }

    fn train_text() -> String {
        BUILTIN[0].1.to_owned()
    }

    #[test]
    fn malformed_files_name_the_offence() {
        let no_target = train_text().replace("target = [-1.02, 3.5]", "");
        let e = EnvLayout::parse(&no_target, "t", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `target`"), "{e}");

        let negative =
            train_text().replacen("size = [2.9, 0.4, 0.6]", "size = [2.9, -0.4, 0.6]", 1);
        let e = EnvLayout::parse(&negative, "t", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("blocks[0].size = -0.4: must be positive"), "{e}");

        let typo = train_text().replacen("[arena]", "[arena]\nwidth = 3", 1);
        let e = EnvLayout::parse(&typo, "t", None).unwrap_err().to_string();
        assert!(e.contains("unknown field `width`"), "{e}");

        // An obstacle outside the arena, an arena of light years, a plank under the start.
        let l = EnvLayout::load("train").unwrap();
        let s = l.stones[0].centre;
        let outside = train_text().replacen(
            &format!("centre = [{:?}, {:?}]", s[0], s[1]),
            "centre = [100.0, 100.0]",
            1,
        );
        assert_ne!(outside, train_text(), "stone 0's centre not found");
        let e = EnvLayout::parse(&outside, "t", None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("stones[0].centre = [100, 100]: is outside the arena"),
            "{e}"
        );
        let [lo, hi] = l.arena.x;
        let huge = train_text().replacen(&format!("x = [{lo:?}, {hi:?}]"), "x = [-1e30, 1e30]", 1);
        assert_ne!(huge, train_text(), "arena.x not found");
        let e = EnvLayout::parse(&huge, "t", None).unwrap_err().to_string();
        assert!(
            e.contains("arena.x") && e.contains("must span at most 100 m"),
            "{e}"
        );
        let unnamed = train_text().replacen("name = \"train\"", "name = \"\"", 1);
        assert_ne!(unnamed, train_text(), "name not found");
        let e = EnvLayout::parse(&unnamed, "t", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("name = \"\": must be a non-empty name"), "{e}");
        let plank = train_text() + "\n[[planks]]\ncentre = [0.0, 0.0]\nsize = [1.0, 1.0, 0.5]\n";
        let e = EnvLayout::parse(&plank, "t", None).unwrap_err().to_string();
        assert!(e.contains("start at (0, 0) is on plank 0"), "{e}");
    }

    #[test]
    fn start_or_target_inside_an_obstacle_is_refused() {
        let l = EnvLayout::load("train").unwrap();
        let b = l.blocks[0].centre;
        let text = train_text().replace(
            "target = [-1.02, 3.5]",
            &format!("target = [{}, {}]", b[0], b[1]),
        );
        let e = EnvLayout::parse(&text, "t", None).unwrap_err().to_string();
        assert!(
            e.contains("target at") && e.contains("inside threatening obstacle 5"),
            "{e}"
        );

        let s = l.stones[2].centre;
        let text = train_text().replace(
            "xy = [0.0, 0.0]",
            &format!("xy = [{}, {}]", s[0] + 0.2, s[1]),
        );
        let e = EnvLayout::parse(&text, "t", None).unwrap_err().to_string();
        assert!(
            e.contains("start at") && e.contains("threatening obstacle 2"),
            "{e}"
        );
    }

    #[test]
    fn too_many_obstacles_is_refused() {
        let extra = "\n[[blocks]]\ncentre = [2.0, -1.0]\nsize = [0.5, 0.5, 0.5]\n";
        let e = EnvLayout::parse(&(train_text() + extra), "t", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("5 stones and 3 blocks"), "{e}");
    }

    #[test]
    fn footprint_distance() {
        let square = Footprint::hull(vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.5, 0.5],
        ]);
        assert_eq!(square.vertices.len(), 4);
        assert_eq!(square.distance(0.5, 0.5), 0.0);
        assert!((square.distance(2.0, 0.5) - 1.0).abs() < 1e-6);
        assert!((square.distance(2.0, 2.0) - 2f32.sqrt()).abs() < 1e-6);
    }

    #[test]
    fn sampled_targets_are_never_inside_or_near_an_obstacle() {
        for env in ["train", "planks"] {
            let layout = EnvLayout::load(env).unwrap();
            let sampler = TargetSampler::new(&layout);
            let footprints = layout.footprints();
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            for _ in 0..5000 {
                let [x, y] = sampler.sample(&mut rng).unwrap();
                assert!(layout.arena.margin(x, y) >= layout.edge_margin_m);
                for f in &footprints {
                    assert!(
                        f.distance(x, y) >= layout.obstacle_clearance_m,
                        "({x}, {y}) near {f:?}"
                    );
                }
            }
        }
    }
}
