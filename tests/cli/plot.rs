//! `lalb plot curve`: learning curves of runs, and bad metrics CSVs named.

use crate::common::{lalb, lalb_ok, stderr, temp_dir};

#[test]
fn plot_curve_draws_several_runs_and_names_a_bad_csv() {
    let dir = temp_dir("cli-plot");
    let header = "episode,actor,env_steps,return,length,outcome,policy_version,opt_steps,replay_transitions,wall_s\n";
    for (name, slope) in [("a.csv", 1.0), ("b.csv", -2.0)] {
        let mut csv = header.to_string();
        for e in 0..150 {
            csv += &format!(
                "{e},0,{},{},500,truncated,0,0,0,0.0\n",
                500 * (e + 1),
                slope * e as f64
            );
        }
        std::fs::write(dir.join(name), csv).unwrap();
    }
    let (a, b) = (dir.join("a.csv"), dir.join("b.csv"));
    for out in ["curve.svg", "curve.png"] {
        let out = dir.join(out);
        lalb_ok(&[
            "plot",
            "curve",
            a.to_str().unwrap(),
            b.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ]);
        assert!(std::fs::metadata(&out).unwrap().len() > 1000);
    }
    let svg = std::fs::read_to_string(dir.join("curve.svg")).unwrap();
    // A title, labelled axes, and a legend naming each run beside its line's colour.
    for words in [
        "Learning curve",
        "mean return",
        "policy episode",
        "\na.csv\n",
        "\nb.csv\n",
    ] {
        assert!(svg.contains(words), "{words:?} missing");
    }
    assert_eq!(
        svg.matches("stroke-width=\"2\" points=").count(),
        2,
        "one curve per run"
    );
    std::fs::write(&b, format!("{header}0,0,500,abc,500,truncated,0,0,0,0.0\n")).unwrap();
    let o = lalb(&[
        "plot",
        "curve",
        b.to_str().unwrap(),
        "-o",
        dir.join("x.png").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("line 2") && stderr(&o).contains("abc"),
        "{}",
        stderr(&o)
    );
    // A return that is not finite is named; one huge return still draws (its flat curve once
    // looped for ever over ticks its rounding could not tell apart).
    let svg_out = dir.join("x.svg");
    for (value, ok) in [("inf", false), ("1e20", true)] {
        std::fs::write(
            &b,
            format!(
                "{header}0,0,500,{value},500,truncated,0,0,0,0.0
"
            ),
        )
        .unwrap();
        let o = lalb(&[
            "plot",
            "curve",
            b.to_str().unwrap(),
            "-o",
            svg_out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.success(), ok, "{value}: {}", stderr(&o));
        if !ok {
            assert!(
                stderr(&o).contains("line 2") && stderr(&o).contains("not a finite number"),
                "{}",
                stderr(&o)
            );
        }
    }
    // A last row cut short by a killed run is left out, said so; returns near f64::MAX draw
    // a curve of finite points.
    let row = |e: u32, value: &str| format!("{e},0,500,{value},500,truncated,0,0,0,0.0\n");
    let cut = format!("{header}{}{}2,0,60,-1\n", row(0, "-5"), row(1, "-7"));
    std::fs::write(&b, cut).unwrap();
    let plot = || {
        lalb(&[
            "plot",
            "curve",
            b.to_str().unwrap(),
            "-o",
            svg_out.to_str().unwrap(),
        ])
    };
    let o = plot();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("line 4: fewer columns than its header (a row cut short), left out"),
        "{}",
        stderr(&o)
    );
    let huge = format!(
        "{header}{}{}{}",
        row(0, "1.7e308"),
        row(1, "1.7e308"),
        row(2, "5")
    );
    std::fs::write(&b, huge).unwrap();
    let o = plot();
    assert!(o.status.success(), "{}", stderr(&o));
    let svg = std::fs::read_to_string(&svg_out).unwrap();
    assert!(!svg.contains("NaN") && !svg.contains("inf"), "{svg}");
    std::fs::remove_dir_all(&dir).unwrap();
}
