//! The `grainpress` command line: law listing, config errors (file, field, value, nonzero
//! exit, no panic, no output), the single-sphere protocols and every shipped config.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn grainpress(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_grainpress"))
        .args(args)
        .output()
        .expect("grainpress runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

#[test]
fn laws_list_names_every_registered_law_with_its_summary() {
    let o = grainpress(&["laws", "list"]);
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("hertz"), "{out}");
    assert!(
        out.contains("nonlocal") && out.contains("Gonzalez–Cuitiño nonlocal contact formulation"),
        "{out}"
    );
}

/// Writes `text` as a config in a temp dir and runs `grainpress run` on it.
fn run_config(text: &str) -> (Output, tempfile::TempDir) {
    run_config_with(text, &[])
}

/// [`run_config`] with `extra` arguments; the config is `<dir>/bad.toml`, outputs go to
/// `<dir>/out`.
fn run_config_with(text: &str, extra: &[&str]) -> (Output, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = dir.path().join("out");
    let mut args = vec![
        "run",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ];
    args.extend_from_slice(extra);
    let o = grainpress(&args);
    (o, dir)
}

/// The 50-sphere bed of [`GOOD`] compacted past jamming (16 steps to rho 0.72: floppy steps,
/// the onset and jammed steps), with the lines `protocol` added to its `[protocol.die]`.
fn past_jamming(protocol: &str) -> String {
    GOOD.replace("steps = 5", &format!("steps = 16{protocol}"))
        .replace("rho_end = 0.55", "rho_end = 0.72")
}

/// `grainpress run <cfg> --out <out> --quiet`, going on from `resume` if given.
fn run_into(cfg: &Path, out: &Path, resume: Option<&Path>) -> Output {
    let mut args = vec![
        "run",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ];
    if let Some(c) = resume {
        args.extend(["--resume", c.to_str().unwrap()]);
    }
    grainpress(&args)
}

fn assert_clean_failure(o: &Output, dir: &Path, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    for n in needles {
        assert!(e.contains(n), "missing {n:?} in: {e}");
    }
    assert!(
        !dir.join("out/steps.csv").exists(),
        "no output on a config error"
    );
}

const GOOD: &str = r#"
[packing]
count = 50
die_radius = 6.0e-4
seed = 1
radius = { distribution = "monodisperse", value = 1.25e-4 }

[material]
young_modulus = 7.0e9
poisson_ratio = 0.35

[law.hertz]

[protocol.die]
steps = 5
rho_end = 0.55
"#;

#[test]
fn unknown_law_is_an_error_that_lists_the_registered_ones() {
    let (o, dir) = run_config(&GOOD.replace("[law.hertz]", "[law.hooke]"));
    assert_clean_failure(&o, dir.path(), &["bad.toml", "hooke", "hertz", "nonlocal"]);
}

#[test]
fn bad_values_name_the_file_the_field_and_the_value() {
    let cases = [
        (
            "poisson_ratio = 0.35",
            "poisson_ratio = 0.7",
            "poisson_ratio",
            "0.7",
        ),
        (
            "young_modulus = 7.0e9",
            "young_modulus = -1.0",
            "young_modulus",
            "-1",
        ),
        ("steps = 5", "steps = 0", "steps", "0"),
        ("rho_end = 0.55", "rho_end = 1.7", "rho_end", "1.7"),
        ("count = 50", "count = 0", "count", "0"),
        (
            "[law.hertz]",
            "[law.hertz]\n[solver.relax]\nhandover = -1.0",
            "solver.relax.handover",
            "-1",
        ),
        (
            "[law.hertz]",
            "[law.hertz]\n[solver.relax]\nrestart_ratio = 0.0",
            "solver.relax.restart_ratio",
            "0",
        ),
        (
            "[law.hertz]",
            "[law.nonlocal]\n[solver.relax]\nnewton_far = false",
            "solver.relax.newton_far",
            "false",
        ),
        (
            "[law.hertz]",
            "[law.hertz]\n[solver.cg]\ntolerance = -1e-6",
            "solver.cg.tolerance",
            "-0.000001",
        ),
    ];
    for (from, to, field, value) in cases {
        let (o, dir) = run_config(&GOOD.replace(from, to));
        assert_clean_failure(&o, dir.path(), &["bad.toml", field, value]);
    }
}

#[test]
fn unknown_field_and_syntax_errors_are_reported_with_the_file() {
    let (o, dir) = run_config(&GOOD.replace("seed = 1", "seed = 1\ncolour = 3"));
    assert_clean_failure(&o, dir.path(), &["bad.toml", "colour"]);
    let (o, dir) = run_config(&format!("{GOOD}\n[solver]\nlinear = \"lu\"\n"));
    assert_clean_failure(
        &o,
        dir.path(),
        &["bad.toml", "solver.linear", "lu", "hertz"],
    );
    let (o, dir) = run_config("[packing\ncount = 3");
    assert_clean_failure(&o, dir.path(), &["bad.toml"]);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("missing-out");
    let o = grainpress(&[
        "run",
        "/nonexistent/config.toml",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!out.exists(), "no output folder for a missing config");
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/nonexistent/config.toml"));
}

#[test]
fn a_small_run_writes_every_output_file() {
    let (o, dir) = run_config(GOOD);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [
        "steps.csv",
        "summary.json",
        "final.csv",
        "contacts.csv",
        "distributions.csv",
        "state.json",
        "log.jsonl",
    ] {
        assert!(dir.path().join("out").join(f).is_file(), "{f} missing");
    }
    assert!(
        !dir.path().join("out/unconverged.csv").exists(),
        "only a stopped run has one"
    );
    let steps = std::fs::read_to_string(dir.path().join("out/steps.csv")).unwrap();
    let header = steps.lines().next().unwrap();
    for col in [
        "step",
        "rho",
        "punch_height_m",
        "punch_force_n",
        "bottom_force_n",
        "die_wall_force_n",
        "punch_pressure_pa",
        "die_wall_pressure_pa",
        "bottom_pressure_pa",
        "z_mech",
        "z_nonrattler",
        "rattler_fraction",
        "n_contacts_pp",
        "n_contacts_wall",
        "max_imbalance_rel",
        "newton_iters",
        "converged",
    ] {
        assert!(
            header.split(',').any(|c| c == col),
            "column {col} missing: {header}"
        );
    }
    assert_eq!(steps.lines().count(), 1 + 5, "header and 5 steps");
    assert!(!steps.contains("NaN"));
}

/// summary.json says how many threads the run had, as `RAYON_NUM_THREADS` sets them.
#[test]
fn the_summary_names_the_threads_of_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("run.toml");
    std::fs::write(&cfg, GOOD).unwrap();
    for threads in [1, 2] {
        let out = dir.path().join(format!("out{threads}"));
        let o = Command::new(env!("CARGO_BIN_EXE_grainpress"))
            .env("RAYON_NUM_THREADS", threads.to_string())
            .args([
                "run",
                cfg.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "--quiet",
            ])
            .output()
            .expect("grainpress runs");
        assert!(o.status.success(), "{}", stderr(&o));
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(summary["threads"], threads, "{summary}");
    }
}

#[test]
fn a_time_limit_stops_the_run_with_its_converged_steps_kept() {
    let long = GOOD.replace("steps = 5", "steps = 100000");
    let (o, dir) = run_config_with(&long, &["--time-limit", "0.5"]);
    let out = dir.path().join("out");
    let cfg = dir.path().join("bad.toml");
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let stopped = &summary["protocol"]["stopped"];
    assert_eq!(stopped["status"], "time_limit", "{summary}");
    let done = summary["protocol"]["steps_done"].as_u64().unwrap();
    assert!(done < 100000, "{done}");
    assert_eq!(stopped["step"].as_u64(), Some(done + 1));
    // The step's own work, all attempts included, besides the last Newton run's.
    let work = |k: &str| {
        stopped[k]
            .as_u64()
            .unwrap_or_else(|| panic!("{k}: {stopped}"))
    };
    assert!(work("step_newton_iters") >= work("iterations"), "{stopped}");
    let _ = work("step_relax_iters");
    let report = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(
        report.contains("relaxation iterations on the step"),
        "{report}"
    );
    let steps = std::fs::read_to_string(out.join("steps.csv")).unwrap();
    assert!(steps.starts_with("step,rho,"), "header even without rows");
    assert_eq!(steps.lines().count() as u64, 1 + done);
    assert!(!steps.contains("NaN"));
    for r in step_rows(&out.join("steps.csv")) {
        assert!(r.converged, "only converged steps are kept");
    }
    // Where the stopped step gave up: every sphere, with its net force.
    let u = std::fs::read_to_string(out.join("unconverged.csv")).unwrap();
    assert!(u.starts_with("x,y,z,r,fx,fy,fz,f\n"), "{u}");
    assert_eq!(u.lines().count(), 1 + 50);
    assert!(!u.to_lowercase().contains("nan") && !u.contains("inf"));
    let e = grainpress(&["run", cfg.to_str().unwrap(), "--time-limit=-1"]);
    assert_eq!(e.status.code(), Some(2));
    assert!(stderr(&e).contains("--time-limit"), "{}", stderr(&e));
}

#[test]
fn plates_and_box_write_their_curves_for_any_law() {
    for (cmd, file) in [("plates", "plates.csv"), ("box", "box.csv")] {
        for law in ["hertz", "nonlocal"] {
            let dir = tempfile::tempdir().unwrap();
            let o = grainpress(&[
                cmd,
                "--law",
                law,
                "--nu",
                "0.35",
                "--dmax",
                "0.05",
                "--steps",
                "5",
                "--out",
                dir.path().to_str().unwrap(),
            ]);
            assert!(o.status.success(), "{cmd} {law}: {}", stderr(&o));
            let text = std::fs::read_to_string(dir.path().join(file)).unwrap();
            assert!(text.starts_with("d_over_r,force_over_er2,contact_radius_over_r"));
            assert_eq!(text.lines().count(), 6, "{text}");
        }
    }
    let o = grainpress(&["plates", "--law", "hooke"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("hertz"));
}

#[test]
fn every_shipped_config_parses_and_validates() {
    use grainpress_driver::config::{PackConfig, RunConfig, read};
    let mut n = 0;
    for e in std::fs::read_dir(configs()).unwrap() {
        let path = e.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with("packing") {
            let c: PackConfig = read(&path).unwrap_or_else(|e| panic!("{name}: {e:#}"));
            c.packing
                .validate()
                .unwrap_or_else(|e| panic!("{name}: {e}"));
        } else {
            let c: RunConfig = read(&path).unwrap_or_else(|e| panic!("{name}: {e:#}"));
            c.validate(&name)
                .unwrap_or_else(|e| panic!("{name}: {e:#}"));
        }
        n += 1;
    }
    assert!(n >= 9);
}

/// The rows of a steps.csv.
fn step_rows(path: &Path) -> Vec<grainpress_driver::output::StepRow> {
    let mut reader = csv::Reader::from_path(path).unwrap();
    reader.deserialize().map(Result::unwrap).collect()
}

/// Columns of steps.csv without the wall time (which no two runs share).
fn steps_without_time(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let t = header.iter().position(|c| *c == "wall_s").unwrap();
    lines
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(k, _)| *k != t)
                .map(|(_, v)| v.to_string())
                .collect()
        })
        .collect()
}

#[test]
fn the_report_gives_the_error_of_the_load_bearing_steps_apart() {
    // 50 spheres past jamming: the floppy steps meet the absolute floor of the tolerance,
    // which is large against their round-off mean contact force; the jammed ones meet the
    // relative tolerance (default 1e-8 of the mean contact force).
    let (o, dir) = run_config(&past_jamming(""));
    assert!(o.status.success(), "{}", stderr(&o));
    let report = String::from_utf8_lossy(&o.stdout);
    let line = report
        .lines()
        .find(|l| l.starts_with("error: max force imbalance "))
        .unwrap_or_else(|| panic!("no error line in {report}"));
    let words: Vec<&str> = line.split_whitespace().collect();
    let loaded: f64 = words[4].parse().unwrap();
    let count: usize = words[words.iter().position(|w| *w == "converged").unwrap() - 1]
        .parse()
        .unwrap();
    let rows = step_rows(&dir.path().join("out").join("steps.csv"));
    let relative: Vec<_> = rows
        .iter()
        .filter(|r| r.relative_tolerance_governs)
        .collect();
    // Both kinds of step, and the line counts and measures the relative ones only.
    assert!(
        !relative.is_empty() && relative.len() < rows.len(),
        "{line}"
    );
    assert_eq!(count, relative.len(), "{line}");
    assert!(
        line.contains(&format!("(the first at step {})", relative[0].step)),
        "{line}"
    );
    let largest = relative
        .iter()
        .map(|r| r.max_imbalance_rel)
        .fold(0.0, f64::max);
    assert_eq!(words[4], format!("{largest:.2e}"), "{line}");
    // Where the relative tolerance governs a converged step, it holds.
    assert!(loaded > 0.0 && loaded <= 1e-8, "{line}");
    // The floppy steps before the onset are governed by the floor.
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("out").join("summary.json")).unwrap(),
    )
    .unwrap();
    let onset = summary["jamming_onset"]["step"].as_u64().unwrap() as usize;
    assert!(relative[0].step >= onset, "{line}");
    // summary.json holds the same figures.
    let acc = &summary["accuracy"];
    assert_eq!(acc["relative_steps"].as_u64(), Some(count as u64), "{acc}");
    assert_eq!(
        acc["first_relative_step"].as_u64(),
        Some(relative[0].step as u64)
    );
    assert_eq!(acc["max_imbalance_rel"].as_f64(), Some(largest), "{acc}");
    assert!(
        acc["max_imbalance_rel_all"].as_f64().unwrap() >= largest,
        "{acc}"
    );
    assert!(acc["max_imbalance_rel_unconverged"].is_null(), "{acc}");
    assert!(acc["steps_s"].as_f64().unwrap() > 0.0, "{acc}");
}

#[test]
fn a_run_stopped_and_resumed_repeats_the_uninterrupted_run_exactly() {
    // 50 spheres compacted past jamming: floppy steps, the onset and jammed steps.
    let cfg_text = past_jamming("");
    let (o, dir) = run_config_with(&cfg_text, &["--stop-after", "9"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let cfg = dir.path().join("bad.toml");
    let first = dir.path().join("out");
    let report = String::from_utf8_lossy(&o.stdout);
    assert!(
        report.contains("9/16 steps") && report.contains("--resume"),
        "{report}"
    );
    assert_eq!(steps_without_time(&first.join("steps.csv")).len(), 9);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(first.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["completed"], false, "{summary}");
    assert!(summary["protocol"]["stopped"].is_null(), "{summary}");

    let whole = dir.path().join("whole");
    let resumed = dir.path().join("resumed");
    let checkpoint = first.join("checkpoint.json");
    let cfg_s = cfg.to_str().unwrap();
    let o = run_into(&cfg, &whole, None);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run_into(&cfg, &resumed, Some(&checkpoint));
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = steps_without_time(&whole.join("steps.csv"));
    assert_eq!(rows.len(), 16);
    assert_eq!(steps_without_time(&resumed.join("steps.csv")), rows);
    for f in [
        "final.csv",
        "state.json",
        "contacts.csv",
        "distributions.csv",
    ] {
        assert_eq!(
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(resumed.join(f)).unwrap(),
            "{f} differs"
        );
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(resumed.join("summary.json")).unwrap())
            .unwrap();
    let w: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(whole.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(s["completed"], true);
    for k in [
        "newton_iters_total",
        "relax_iters_total",
        "cutbacks",
        "steps_done",
    ] {
        assert_eq!(s["protocol"][k], w["protocol"][k], "{k}");
    }
    // The resumed part holds the onset: it was detected after the checkpoint.
    assert!(w["jamming_onset"]["step"].as_u64().unwrap() > 9, "{w}");
    assert_eq!(s["jamming_onset"], w["jamming_onset"]);
    assert_eq!(s["steps"], w["steps"], "per-step entries of summary.json");

    // Another protocol cannot go on from it: the error names the checkpoint and the section.
    let other = dir.path().join("other.toml");
    std::fs::write(&other, cfg_text.replace("steps = 16", "steps = 17")).unwrap();
    let o = grainpress(&[
        "run",
        other.to_str().unwrap(),
        "--out",
        dir.path().join("other").to_str().unwrap(),
        "--resume",
        checkpoint.to_str().unwrap(),
    ]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    assert!(
        e.contains("checkpoint.json") && e.contains("[protocol]"),
        "{e}"
    );
    assert!(!dir.path().join("other").exists(), "nothing written");
    let nowhere = dir.path().join("nowhere");
    let o = grainpress(&[
        "run",
        cfg_s,
        "--out",
        nowhere.to_str().unwrap(),
        "--resume",
        "/nonexistent/checkpoint.json",
    ]);
    assert!(!nowhere.exists(), "nothing written");
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("/nonexistent/checkpoint.json"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_secant_run_resumed_predicts_its_next_step_as_the_uninterrupted_one() {
    // 50 spheres past jamming, predicted by the secant of the last step; stopped in the
    // jammed branch, where the secant is in use.
    let cfg_text = past_jamming("\npredictor = \"secant\"");
    let (o, dir) = run_config_with(&cfg_text, &["--stop-after", "13"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let cfg = dir.path().join("bad.toml");
    let checkpoint = dir.path().join("out").join("checkpoint.json");
    let ck: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&checkpoint).unwrap()).unwrap();
    assert_eq!(ck["resume"]["increment"].as_array().map(Vec::len), Some(50));

    let run = |out: &Path, resume: Option<&Path>| {
        let o = run_into(&cfg, out, resume);
        assert!(o.status.success(), "{}", stderr(&o));
        steps_without_time(&out.join("steps.csv"))
    };
    let whole = run(&dir.path().join("whole"), None);
    assert_eq!(whole.len(), 16);
    assert_eq!(run(&dir.path().join("resumed"), Some(&checkpoint)), whole);
    // Without the increment the first resumed step is predicted affinely, and the run
    // takes other iterations: the increment is what makes the resumed run exact.
    let mut bare = ck.clone();
    bare["resume"].as_object_mut().unwrap().remove("increment");
    let bare_path = dir.path().join("bare.json");
    std::fs::write(&bare_path, bare.to_string()).unwrap();
    assert_ne!(run(&dir.path().join("bare"), Some(&bare_path)), whole);
}

#[test]
fn accepted_unconverged_steps_are_flagged_and_the_run_goes_on_to_the_jammed_branch() {
    // 50 spheres past jamming on budgets too small for the steps before the onset: Newton
    // 3 iterations, FIRE 300, one cut.
    let starved = past_jamming("\nmax_cuts = 1")
        + "\n[solver]\nmax_iterations = 3\n\n[solver.relax]\nmax_iterations = 300\n";
    let (o, dir) = run_config(&starved);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let stopped_at = {
        let s: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("out/summary.json")).unwrap(),
        )
        .unwrap();
        s["protocol"]["stopped"]["step"].as_u64().unwrap() as usize
    };
    let strict = steps_without_time(&dir.path().join("out/steps.csv"));
    assert_eq!(strict.len(), stopped_at - 1);

    let accept = starved.replace("max_cuts = 1", "max_cuts = 1\nunconverged = \"accept\"");
    let cfg = dir.path().join("accept.toml");
    std::fs::write(&cfg, &accept).unwrap();
    let whole = dir.path().join("whole");
    let o = grainpress(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        whole.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report = String::from_utf8_lossy(&o.stdout);
    assert!(report.contains("16/16 steps"), "{report}");
    assert!(report.contains("not converged:"), "{report}");
    assert!(
        stderr(&o).contains("accepted without converging"),
        "{}",
        stderr(&o)
    );
    let rows = steps_without_time(&whole.join("steps.csv"));
    assert_eq!(rows.len(), 16);
    let header = std::fs::read_to_string(whole.join("steps.csv")).unwrap();
    assert!(!header.contains("NaN") && !header.to_lowercase().contains("inf"));
    let col = |name: &str| {
        header
            .lines()
            .next()
            .unwrap()
            .split(',')
            .filter(|c| *c != "wall_s")
            .position(|c| c == name)
            .unwrap()
    };
    let flagged: Vec<u64> = rows
        .iter()
        .filter(|r| r[col("converged")] == "false")
        .map(|r| r[col("step")].parse().unwrap())
        .collect();
    // The steps the strict run converged are the same; the one it stopped at is the first
    // flagged; the jammed steps after the flagged ones converge again.
    assert_eq!(&rows[..strict.len()], &strict[..]);
    assert_eq!(
        flagged.first().copied(),
        Some(stopped_at as u64),
        "{flagged:?}"
    );
    assert_eq!(rows[15][col("converged")], "true", "{rows:?}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(whole.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(s["completed"], true);
    assert_eq!(
        s["protocol"]["unconverged_steps"],
        serde_json::json!(flagged)
    );
    let in_summary: Vec<u64> = s["steps"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["converged"] == false)
        .map(|e| e["step"].as_u64().unwrap())
        .collect();
    assert_eq!(in_summary, flagged);

    // The strict run's checkpoint takes the accepting protocol (the load path is the same)
    // and the resumed run repeats the whole one.
    let resumed = dir.path().join("resumed");
    let o = run_into(
        &cfg,
        &resumed,
        Some(&dir.path().join("out/checkpoint.json")),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(steps_without_time(&resumed.join("steps.csv")), rows);
    assert_eq!(
        std::fs::read(whole.join("final.csv")).unwrap(),
        std::fs::read(resumed.join("final.csv")).unwrap()
    );
}

/// The single piece of a `.vtp` file written by the run.
fn vtp_piece(path: &Path) -> vtkio::model::PolyDataPiece {
    use vtkio::model::{DataSet, Vtk};
    let vtk = Vtk::import(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let DataSet::PolyData { pieces, .. } = vtk.data else {
        panic!("{}: not PolyData", path.display())
    };
    assert_eq!(pieces.len(), 1);
    pieces
        .into_iter()
        .next()
        .unwrap()
        .into_loaded_piece_data(None)
        .unwrap()
}

/// The named data array of `attributes` as f64.
fn vtk_array(attributes: &[vtkio::model::Attribute], name: &str) -> Vec<f64> {
    use vtkio::model::Attribute;
    let a = attributes
        .iter()
        .find(|a| a.name() == name)
        .unwrap_or_else(|| panic!("no array {name}"));
    let Attribute::DataArray(d) = a else {
        panic!("{name}: not a data array")
    };
    d.data.cast_into::<f64>().unwrap()
}

#[test]
fn paraview_files_hold_the_spheres_and_the_force_network_of_the_contacts_csv() {
    let text = format!(
        "{}\n[output]\nvtk = true\ndistributions_every = 4\n",
        past_jamming("")
    );
    let (o, dir) = run_config(&text);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.path().join("out");
    // At the distribution steps only.
    assert!(out.join("vtk/particles_0004.vtp").is_file());
    assert!(!out.join("vtk/particles_0005.vtp").exists());
    let particles = vtp_piece(&out.join("vtk/particles_0016.vtp"));
    assert_eq!(particles.num_points(), 50);
    let radius = vtk_array(&particles.data.point, "radius");
    assert!(radius.iter().all(|&r| r == 1.25e-4), "{radius:?}");
    let points = particles.points.cast_into::<f64>().unwrap();
    let network = vtp_piece(&out.join("vtk/contacts_0016.vtp"));
    assert_eq!(network.points.cast_into::<f64>().unwrap(), points);
    let Some(vtkio::model::VertexNumbers::XML { connectivity, .. }) = &network.lines else {
        panic!("no lines")
    };
    let force = vtk_array(&network.data.cell, "force");
    assert_eq!(connectivity.len(), 2 * force.len());
    assert!(!force.is_empty());
    // Every line is a particle pair of contacts.csv (the final state), with its force.
    let contacts = std::fs::read_to_string(out.join("contacts.csv")).unwrap();
    let pairs: std::collections::HashMap<(u64, u64), f64> = contacts
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(2) == Some("pp"))
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                (f[0].parse().unwrap(), f[1].parse().unwrap()),
                f[3].parse().unwrap(),
            )
        })
        .collect();
    for (k, ij) in connectivity.chunks(2).enumerate() {
        assert_eq!(
            pairs.get(&(ij[0], ij[1])),
            Some(&force[k]),
            "line {k}: {ij:?}"
        );
    }
    // The spheres' summed forces hold each line's force twice.
    let sums = vtk_array(&particles.data.point, "force_sum");
    let (s, lines) = (sums.iter().sum::<f64>(), force.iter().sum::<f64>());
    assert!(s >= 2.0 * lines * (1.0 - 1e-12), "{s} against {lines}");
}

#[test]
fn a_nonlocal_run_resumed_at_its_first_loaded_step_repeats_the_uninterrupted_run_exactly() {
    // Below jamming the nonlocal law's solves relax the positions with the gammas held
    // first, a choice made from the state the last solve left: a run resumed from the first
    // loaded step must not make it where the uninterrupted run did not.
    let cfg_text = past_jamming("").replace("[law.hertz]", "[law.nonlocal]");
    let (o, dir) = run_config(&cfg_text);
    assert!(o.status.success(), "{}", stderr(&o));
    let cfg = dir.path().join("bad.toml");
    let whole = dir.path().join("out");
    let rows = step_rows(&whole.join("steps.csv"));
    assert_eq!(rows.len(), 16);
    assert!(rows.iter().all(|r| r.converged));
    let loaded = rows
        .iter()
        .find(|r| r.relative_tolerance_governs)
        .expect("the bed jams")
        .step;
    assert!(loaded > 1 && loaded < 16, "first loaded step {loaded}");
    let first = dir.path().join("first");
    let stop = loaded.to_string();
    let o = grainpress(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        first.to_str().unwrap(),
        "--quiet",
        "--stop-after",
        &stop,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let resumed = dir.path().join("resumed");
    let o = run_into(&cfg, &resumed, Some(&first.join("checkpoint.json")));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        steps_without_time(&resumed.join("steps.csv")),
        steps_without_time(&whole.join("steps.csv"))
    );
    for f in ["final.csv", "state.json", "contacts.csv"] {
        assert_eq!(
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(resumed.join(f)).unwrap(),
            "{f} differs"
        );
    }
}
