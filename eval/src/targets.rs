//! Test target sets (the paper's 100, 1000 and 2000 random targets) as CSV files with the
//! header `x,y`, or JSON (`[[x, y], ...]` or `[{"x": .., "y": ..}, ...]`): drawn, written,
//! read back and checked against an environment's layout.

use std::path::{Path, PathBuf};

use lalb_actor::sim::{EnvLayout, TargetSampler};
use lalb_proto::Goal;
use lalb_run::FileError;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Why a target set cannot be read, drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum TargetSetError {
    #[error(transparent)]
    File(#[from] FileError),
    /// Some targets are unusable in the layout, or the file is not a set: every problem, at
    /// its line or element.
    #[error("{}: not a target set for {env}: {}", path.display(), summary(problems))]
    Unusable {
        path: PathBuf,
        env: String,
        problems: Vec<Problem>,
    },
    #[error("{count} targets: a set holds 1 ..= {MAX_TARGETS}")]
    Count { count: usize },
    /// The layout leaves no room to draw a target.
    #[error(transparent)]
    NoRoom(#[from] lalb_actor::sim::env::NoRoomForTargets),
    /// `write` never replaces a file that holds another set.
    #[error(
        "{}: the file exists and holds something else than this set; remove it or write the \
         set to another file (nothing was written)",
        path.display()
    )]
    Exists { path: PathBuf },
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

/// Reads a target set and checks every target against `layout`: the targets, or every problem
/// (`TargetSetError::Unusable`).
pub fn read(path: &Path, layout: &EnvLayout) -> Result<Vec<Goal>, TargetSetError> {
    let text =
        std::fs::read_to_string(path).map_err(FileError::with("reading the target set", path))?;
    let parsed = if is_json(path) {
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
    if problems.is_empty() {
        Ok(targets)
    } else {
        Err(TargetSetError::Unusable {
            path: path.to_owned(),
            env: layout.name.clone(),
            problems,
        })
    }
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

/// The problems of an unusable set in a few words: how many targets were bad, and each problem
/// of the whole file ("holds no targets") as it is.
fn summary(problems: &[Problem]) -> String {
    let mut said: Vec<String> = problems
        .iter()
        .filter(|p| p.place == WHOLE_FILE)
        .map(|p| p.reason.clone())
        .collect();
    let bad = problems.len() - said.len();
    if bad > 0 {
        said.insert(0, format!("{bad} bad target(s)"));
    }
    said.join(", ")
}

/// Draws `count` usable targets, uniform over the arena away from its edges and obstacles.
pub fn generate(layout: &EnvLayout, count: usize, seed: u64) -> Result<Vec<Goal>, TargetSetError> {
    if count == 0 || count > MAX_TARGETS {
        return Err(TargetSetError::Count { count });
    }
    let sampler = TargetSampler::new(layout);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Ok((0..count)
        .map(|_| sampler.sample(&mut rng))
        .collect::<Result<Vec<_>, _>>()?)
}

/// Writes `targets` to `path`, JSON where it ends in `.json`, CSV otherwise, each coordinate in
/// its shortest round-trip form (the file holds exactly the targets). A file already there is
/// replaced only by the same set (the command run again): a hand-made set or another draw is
/// never lost to a mistyped path.
pub fn write(path: &Path, targets: &[Goal]) -> Result<(), TargetSetError> {
    let text = if is_json(path) {
        serde_json::to_string_pretty(targets).expect("numbers serialise")
    } else {
        let mut t = String::from("x,y\n");
        for [x, y] in targets {
            t.push_str(&format!("{x},{y}\n"));
        }
        t
    };
    if path.is_file() && std::fs::read(path).ok().as_deref() != Some(text.as_bytes()) {
        return Err(TargetSetError::Exists {
            path: path.to_owned(),
        });
    }
    Ok(std::fs::write(path, text).map_err(FileError::with("writing", path))?)
}

/// Each target that repeats an earlier one, as (its index, the first one's index), from 0. A
/// target given twice counts twice in every success rate.
pub fn repeats(targets: &[Goal]) -> Vec<(usize, usize)> {
    let mut first_at = std::collections::HashMap::new();
    let mut found = Vec::new();
    for (i, t) in targets.iter().enumerate() {
        let first = *first_at.entry(t.map(f32::to_bits)).or_insert(i);
        if first != i {
            found.push((i, first));
        }
    }
    found
}

fn is_json(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
}

type Parsed = Result<(String, [f32; 2]), Problem>;

fn number(place: &str, column: &str, field: &str) -> Result<f32, Problem> {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("lalb-targets-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_drawn_set_reads_back_exactly_from_csv_and_json() {
        let layout = EnvLayout::load("train").unwrap();
        let drawn = generate(&layout, 50, 7).unwrap();
        assert_eq!(
            drawn,
            generate(&layout, 50, 7).unwrap(),
            "one seed, one set"
        );
        assert_ne!(drawn, generate(&layout, 50, 8).unwrap());
        let d = dir("round-trip");
        for file in ["set.csv", "set.json"] {
            let path = d.join(file);
            write(&path, &drawn).unwrap();
            assert_eq!(read(&path, &layout).unwrap(), drawn, "{file}");
            assert_eq!(digest(&read(&path, &layout).unwrap()), digest(&drawn));
            // The same set again is the command run again: written.
            write(&path, &drawn).unwrap();
        }
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn another_set_never_replaces_a_file() {
        let layout = EnvLayout::load("train").unwrap();
        let d = dir("exists");
        let path = d.join("set.csv");
        std::fs::write(&path, "x,y\n0.5,0.5\n").unwrap();
        let e = write(&path, &generate(&layout, 3, 1).unwrap()).unwrap_err();
        assert!(matches!(e, TargetSetError::Exists { .. }), "{e}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "x,y\n0.5,0.5\n");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn every_problem_is_named_at_its_line_or_element() {
        let layout = EnvLayout::load("train").unwrap();
        let d = dir("problems");
        let [[x, y]] = generate(&layout, 1, 0).unwrap()[..] else {
            unreachable!()
        };
        let csv = d.join("bad.csv");
        std::fs::write(&csv, format!("x,y\n{x},{y}\nnan,1\n1\n2,3,4\n1e9,0\n")).unwrap();
        let Err(TargetSetError::Unusable { problems, env, .. }) = read(&csv, &layout) else {
            panic!("bad lines accepted");
        };
        assert_eq!(env, "train");
        let places: Vec<&str> = problems.iter().map(|p| p.place.as_str()).collect();
        assert_eq!(places, ["line 3", "line 4", "line 5", "line 6"]);
        assert!(problems[1].reason.contains("missing column y"));
        let json = d.join("bad.json");
        std::fs::write(&json, format!(r#"[[{x}, {y}], {{"x": 1, "z": 2}}, "a"]"#)).unwrap();
        let e = read(&json, &layout).unwrap_err();
        let TargetSetError::Unusable { problems, .. } = &e else {
            panic!("{e}");
        };
        assert_eq!(problems.len(), 2);
        assert!(problems[0].reason.contains("unknown key \"z\""), "{e}");
        assert!(
            e.to_string()
                .ends_with("not a target set for train: 2 bad target(s)"),
            "{e}"
        );
        let empty = d.join("empty.csv");
        std::fs::write(&empty, "x,y\n").unwrap();
        let e = read(&empty, &layout).unwrap_err().to_string();
        assert!(
            e.ends_with("not a target set for train: holds no targets"),
            "{e}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn repeated_targets_are_found_with_their_first() {
        let set = [[0.5, 0.5], [1.0, 1.0], [0.5, 0.5], [1.0, 1.0], [0.5, 0.5]];
        assert_eq!(repeats(&set), [(2, 0), (3, 1), (4, 0)]);
        assert!(repeats(&set[..2]).is_empty());
    }

    #[test]
    fn counts_outside_a_set_are_refused() {
        let layout = EnvLayout::load("train").unwrap();
        for count in [0, MAX_TARGETS + 1] {
            let e = generate(&layout, count, 0).unwrap_err();
            assert!(
                matches!(e, TargetSetError::Count { count: c } if c == count),
                "{e}"
            );
        }
    }
}
