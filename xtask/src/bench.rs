//! `cargo xtask bench [reference] <config>`: one whole run in the release build, recorded with
//! the machine and the command into `target/bench/<config-name>.json`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use grainpress_driver::config::{RunConfig, read};
use grainpress_driver::run::run;
use serde_json::{Value, json};

/// What the machine is, as far as a benchmark record needs it.
pub fn machine() -> Value {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    let mem_kib = std::fs::read_to_string("/proc/meminfo")
        .unwrap_or_default()
        .lines()
        .find(|l| l.starts_with("MemTotal"))
        .and_then(|l| {
            l.split_whitespace()
                .nth(1)
                .and_then(|v| v.parse::<u64>().ok())
        })
        .unwrap_or(0);
    json!({
        "cpu": model,
        "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        "memory_bytes": mem_kib * 1024,
        "os": std::env::consts::OS,
    })
}

/// Runs `config` and writes the record; returns its path and a one-line summary.
pub fn bench(config: &Path, root: &Path, command: &str) -> Result<(PathBuf, String)> {
    let cfg: RunConfig = read(config)?;
    let name = config
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    let out = root.join("target/bench").join(&name);
    let base = config.parent().unwrap_or(Path::new("."));
    let t = Instant::now();
    let res = run(&cfg, &config.display().to_string(), base, &out, false)?;
    let wall_s = t.elapsed().as_secs_f64();
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).context("summary.json")?,
    )?;
    let rho_max = res.rows.iter().map(|r| r.rho).fold(0.0, f64::max);
    let per_step: Vec<Value> = res
        .rows
        .iter()
        .map(|r| {
            json!({"step": r.step, "rho": r.rho, "newton_iters": r.newton_iters, "relax_iters": r.relax_iters,
                   "substeps": r.substeps, "wall_s": r.wall_s})
        })
        .collect();
    let t = &summary["timing"];
    let record = json!({
        "config": config.display().to_string(),
        "command": command,
        "machine": machine(),
        "n_particles": summary["n_particles"],
        "law": summary["law"],
        "wall_s": wall_s,
        "peak_rss_bytes": summary["peak_rss_bytes"],
        "steps": res.summary.steps_done,
        "steps_planned": res.summary.steps,
        "rho_max": rho_max,
        "newton_iters_total": res.summary.newton_iters_total,
        "relax_iters_total": res.summary.relax_iters_total,
        "cutbacks": res.summary.cutbacks,
        "stopped": serde_json::to_value(&res.summary.stopped)?,
        "phases_s": {
            "packing": t["packing_s"],
            "neighbour_search": t["neighbour_s"],
            "relaxation": t["relax_s"],
            "law_evaluation_and_assembly": t["evaluate_s"],
            "factorisation": t["factor_s"],
            "linear_solve": t["solve_s"],
            "line_search": t["line_search_s"],
            "output": t["output_s"],
        },
        "linear": summary["linear"],
        "per_step": per_step,
    });
    let path = root.join("target/bench").join(format!("{name}.json"));
    grainpress_io::write_json(&path, &record)?;
    let line = format!(
        "{name}: {} spheres, {} of {} steps to rho {rho_max:.4}, {wall_s:.1} s, {} Newton iterations, {} relaxation iterations, {} cut-backs, peak RSS {:.0} MiB",
        summary["n_particles"],
        res.summary.steps_done,
        res.summary.steps,
        res.summary.newton_iters_total,
        res.summary.relax_iters_total,
        res.summary.cutbacks,
        summary["peak_rss_bytes"].as_f64().unwrap_or(0.0) / (1024.0 * 1024.0)
    );
    Ok((path, line))
}
