//! `lalb targets`: drawn sets, checked sets, and bad lines named.

use crate::common::{lalb, lalb_ok, stderr, temp_dir};

#[test]
fn targets_are_generated_usable_and_bad_lines_are_named() {
    let dir = temp_dir("cli-targets");
    for (name, env) in [("train.csv", "train"), ("planks.json", "planks")] {
        let file = dir.join(name);
        let f = file.to_str().unwrap();
        lalb_ok(&[
            "targets", "generate", "--env", env, "--count", "200", "--seed", "4", "-o", f,
        ]);
        let o = lalb_ok(&["targets", "check", f, "--env", env]);
        assert!(String::from_utf8_lossy(&o.stdout).contains("200 targets"));
    }
    let csv = std::fs::read_to_string(dir.join("train.csv")).unwrap();
    assert!(csv.starts_with("x,y\n"));
    assert_eq!(csv.lines().count(), 201);
    // The same command again rewrites the same set; another draw is refused and the file kept.
    let f = dir.join("train.csv");
    let again = |seed: &str| {
        lalb(&[
            "targets",
            "generate",
            "--env",
            "train",
            "--count",
            "200",
            "--seed",
            seed,
            "-o",
            f.to_str().unwrap(),
        ])
    };
    assert!(again("4").status.success());
    let o = again("5");
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("holds something else"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read_to_string(&f).unwrap(), csv);

    // A target given twice is said (it counts twice in a success rate), not refused.
    let twice = dir.join("twice.csv");
    std::fs::write(&twice, "x,y\n0.5,-0.5\n0.6,-0.6\n0.5,-0.5\n").unwrap();
    let o = lalb_ok(&[
        "targets",
        "check",
        twice.to_str().unwrap(),
        "--env",
        "train",
    ]);
    assert!(
        stderr(&o).contains("note: target 3 (0.5, -0.5) repeats target 1")
            && String::from_utf8_lossy(&o.stdout)
                .contains("3 targets, all usable in train (1 repeated)"),
        "{}",
        stderr(&o)
    );
    // Each bad line: its number and reason. Line 3 is outside the arena, 4 is not a number,
    // 5 misses a column; line 6 is checked against the obstacles too.
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "x,y\n0.5,-0.5\n40,1\nabc,1\n1.0\n-1.0,2.0\n").unwrap();
    let o = lalb(&["targets", "check", bad.to_str().unwrap(), "--env", "train"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    for (line, reason) in [
        ("line 3", "outside the arena"),
        ("line 4", "\"abc\" is not a number"),
        ("line 5", "missing column y"),
    ] {
        assert!(
            err.lines().any(|l| l.contains(line) && l.contains(reason)),
            "{line}: {reason}\n{err}"
        );
    }
    assert!(!err.contains("line 2:"), "{err}");
    assert!(err.contains("bad target(s)"), "{err}");
    let empty = dir.join("empty.csv");
    std::fs::write(&empty, "x,y\n").unwrap();
    let o = lalb(&[
        "targets",
        "check",
        empty.to_str().unwrap(),
        "--env",
        "train",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no targets"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("bad target"), "{}", stderr(&o));
    let o = lalb(&["targets", "check", "/nonexistent/t.csv", "--env", "train"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/nonexistent/t.csv"), "{}", stderr(&o));
    // JSON: an element with a key besides x and y is refused, as a third CSV column is.
    let json = dir.join("extra.json");
    std::fs::write(
        &json,
        r#"[{"x": 0.5, "y": -0.5}, {"x": 0.5, "y": -0.6, "z": 1}]"#,
    )
    .unwrap();
    let o = lalb(&["targets", "check", json.to_str().unwrap(), "--env", "train"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("element 2: unknown key \"z\""),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
