//! `lalb targets generate | check`: test target sets (the paper's 100, 1000 and 2000 random
//! targets) as CSV files with the header `x,y`, or JSON (`[[x, y], ...]` or
//! `[{"x": .., "y": ..}, ...]`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use lalb_actor::sim::{EnvLayout, TargetSampler};
use lalb_proto::Goal;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[derive(Args)]
pub struct TargetsArgs {
    #[command(subcommand)]
    command: TargetsCommand,
}

#[derive(Subcommand)]
enum TargetsCommand {
    /// Draw COUNT usable targets, uniform over the arena away from its edges and obstacles.
    Generate {
        /// Environment: a built-in layout or a layout file.
        #[arg(long)]
        env: String,
        #[arg(long)]
        count: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file; `.json` writes JSON, anything else CSV.
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
    },
    /// Check a target set: every bad line is reported with its number and reason.
    Check {
        file: PathBuf,
        /// Environment: a built-in layout or a layout file.
        #[arg(long)]
        env: String,
    },
}

/// Most targets a set may hold.
pub const MAX_TARGETS: usize = 1_000_000;

/// The place of a problem of the whole file (empty, too many targets, not a JSON array), not of
/// one line or element.
const WHOLE_FILE: &str = "file";

/// One problem of a target set, at its line (CSV) or element (JSON), counted from 1.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub place: String,
    pub reason: String,
}

/// Reads a target set and checks every target against `layout`: the targets, or every problem.
pub fn read(
    path: &Path,
    layout: &EnvLayout,
) -> Result<std::result::Result<Vec<Goal>, Vec<Problem>>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the target set {}", path.display()))?;
    let parsed = if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
    {
        parse_json(&text)
    } else {
        parse_csv(&text)
    };
    let mut problems = Vec::new();
    let mut targets = Vec::new();
    let sampler = TargetSampler::new(layout);
    for item in parsed {
        match item {
            Ok((place, [x, y])) => match sampler.check(x, y) {
                Ok(()) => targets.push([x, y]),
                Err(p) => problems.push(Problem {
                    place,
                    reason: format!("({x}, {y}) is {p}"),
                }),
            },
            Err(p) => problems.push(p),
        }
    }
    if targets.is_empty() && problems.is_empty() {
        problems.push(Problem {
            place: WHOLE_FILE.into(),
            reason: "holds no targets".into(),
        });
    }
    if targets.len() + problems.len() > MAX_TARGETS {
        problems.push(Problem {
            place: WHOLE_FILE.into(),
            reason: format!("holds more than {MAX_TARGETS} targets"),
        });
    }
    Ok(if problems.is_empty() {
        Ok(targets)
    } else {
        Err(problems)
    })
}

/// A fingerprint of a target set: FNV-1a (64 bits) over each coordinate's `f32` bits,
/// little-endian, in the set's order, as 16 hex digits. Two sets of one size that differ in
/// any target differ here; `eval.json` records it, so an evaluation is known by its set, not
/// only by its size.
pub fn digest(targets: &[Goal]) -> String {
    lalb_proto::digest::fnv1a_hex(
        targets
            .iter()
            .flatten()
            .flat_map(|c| c.to_bits().to_le_bytes()),
    )
}

/// Reads a target set that must be usable in `layout`. Every problem is printed to stderr with
/// its line or element; the error then says how many targets were bad, `then` appended.
pub fn read_usable(path: &Path, layout: &EnvLayout, then: &str) -> Result<Vec<Goal>> {
    let problems = match read(path, layout)? {
        Ok(targets) => return Ok(targets),
        Err(problems) => problems,
    };
    for p in &problems {
        eprintln!("{}: {}: {}", path.display(), p.place, p.reason);
    }
    // A problem of the whole file ("holds no targets") is said as it is, not counted as a target.
    let mut said: Vec<String> = problems
        .iter()
        .filter(|p| p.place == WHOLE_FILE)
        .map(|p| p.reason.clone())
        .collect();
    let bad = problems.len() - said.len();
    if bad > 0 {
        said.insert(0, format!("{bad} bad target(s)"));
    }
    bail!(
        "{}: not a target set for {}: {}{then}",
        path.display(),
        layout.name,
        said.join(", ")
    )
}

type Parsed = std::result::Result<(String, [f32; 2]), Problem>;

fn number(place: &str, column: &str, field: &str) -> std::result::Result<f32, Problem> {
    field.trim().parse::<f32>().map_err(|_| Problem {
        place: place.into(),
        reason: format!("{column} = {:?} is not a number", field.trim()),
    })
}

fn parse_csv(text: &str) -> Vec<Parsed> {
    let mut lines = text.lines().enumerate();
    let header = lines.next().map(|(_, l)| l.trim().to_ascii_lowercase());
    if header.as_deref().map(|h| h.replace(' ', "")) != Some("x,y".into()) {
        return vec![Err(Problem {
            place: "line 1".into(),
            reason: format!(
                "the header must be \"x,y\", found {:?}",
                header.unwrap_or_default()
            ),
        })];
    }
    lines
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, line)| {
            let place = format!("line {}", i + 1);
            let fields: Vec<&str> = line.split(',').collect();
            match fields.as_slice() {
                [x, y] => Ok((
                    place.clone(),
                    [number(&place, "x", x)?, number(&place, "y", y)?],
                )),
                [_] => Err(Problem {
                    place,
                    reason: "missing column y".into(),
                }),
                _ => Err(Problem {
                    place,
                    reason: format!("{} columns, expected 2 (x,y)", fields.len()),
                }),
            }
        })
        .collect()
}

fn parse_json(text: &str) -> Vec<Parsed> {
    let value: serde_json::Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(e) => {
            return vec![Err(Problem {
                place: format!("line {}", e.line()),
                reason: format!("not valid JSON: {e}"),
            })];
        }
    };
    let Some(items) = value.as_array() else {
        return vec![Err(Problem {
            place: WHOLE_FILE.into(),
            reason: "must be a JSON array of [x, y] or {\"x\": .., \"y\": ..}".into(),
        })];
    };
    items
        .iter()
        .enumerate()
        .map(|(i, item)| {
            let place = format!("element {}", i + 1);
            let get = |v: Option<&serde_json::Value>, column: &str| match v {
                None => Err(Problem {
                    place: place.clone(),
                    reason: format!("missing {column}"),
                }),
                Some(v) => v.as_f64().map(|f| f as f32).ok_or_else(|| Problem {
                    place: place.clone(),
                    reason: format!("{column} = {v} is not a number"),
                }),
            };
            let (x, y) = match item {
                serde_json::Value::Array(a) if a.len() <= 2 => (a.first(), a.get(1)),
                serde_json::Value::Object(o) => {
                    // As a CSV line with a third column is refused, so is a third key.
                    if let Some(k) = o.keys().find(|k| *k != "x" && *k != "y") {
                        return Err(Problem {
                            place: place.clone(),
                            reason: format!("unknown key {k:?}; a target has only x and y"),
                        });
                    }
                    (o.get("x"), o.get("y"))
                }
                _ => {
                    return Err(Problem {
                        place: place.clone(),
                        reason: format!("{item} is neither [x, y] nor {{\"x\": .., \"y\": ..}}"),
                    });
                }
            };
            Ok((place.clone(), [get(x, "x")?, get(y, "y")?]))
        })
        .collect()
}

pub fn run(args: TargetsArgs) -> Result<()> {
    match args.command {
        TargetsCommand::Generate {
            env,
            count,
            seed,
            out,
        } => {
            if count == 0 || count > MAX_TARGETS {
                bail!("--count {count}: must be in 1 ..= {MAX_TARGETS}");
            }
            let layout = EnvLayout::load(&env)?;
            let sampler = TargetSampler::new(&layout);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let targets = (0..count)
                .map(|_| sampler.sample(&mut rng))
                .collect::<std::result::Result<Vec<_>, _>>()?;
            // Shortest round-trip formatting: the file holds exactly the targets drawn.
            let text = if out
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("json"))
            {
                serde_json::to_string_pretty(&targets)?
            } else {
                let mut t = String::from("x,y\n");
                for [x, y] in &targets {
                    t.push_str(&format!("{x},{y}\n"));
                }
                t
            };
            // A file already there is replaced only by the same set (the command run again):
            // a hand-made set or another draw is never lost to a mistyped -o.
            if out.is_file() && std::fs::read(&out).ok().as_deref() != Some(text.as_bytes()) {
                bail!(
                    "-o {}: the file exists and holds something else than this set; remove it \
                     or write the set to another file (nothing was written)",
                    out.display()
                );
            }
            std::fs::write(&out, text).with_context(|| format!("writing {}", out.display()))?;
            eprintln!(
                "{count} targets for {} written to {}",
                layout.name,
                out.display()
            );
            Ok(())
        }
        TargetsCommand::Check { file, env } => {
            let layout = EnvLayout::load(&env)?;
            let targets = read_usable(&file, &layout, "")?;
            // A target given twice counts twice in every success rate: said, not refused.
            let mut first_at = std::collections::HashMap::new();
            let mut repeats = 0;
            for (i, t) in targets.iter().enumerate() {
                match first_at.entry(t.map(f32::to_bits)) {
                    std::collections::hash_map::Entry::Vacant(v) => {
                        v.insert(i);
                    }
                    std::collections::hash_map::Entry::Occupied(first) => {
                        repeats += 1;
                        eprintln!(
                            "note: target {} ({}, {}) repeats target {}",
                            i + 1,
                            t[0],
                            t[1],
                            first.get() + 1
                        );
                    }
                }
            }
            println!(
                "{}: {} targets, all usable in {}{}",
                file.display(),
                targets.len(),
                layout.name,
                if repeats > 0 {
                    format!(" ({repeats} repeated)")
                } else {
                    String::new()
                }
            );
            Ok(())
        }
    }
}
