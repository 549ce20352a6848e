//! One linear solve of the nonlocal law's coupled Newton system on a jammed bed: sparse LU
//! against GMRES preconditioned by the Cholesky factor of the position block
//! (`grainpress_solver::gmres`).
//!
//! ```text
//! cargo run --release -p grainpress-driver --example coupled_solve -- <checkpoint.json> [lu | solve SECONDS | residual]
//! ```
//!
//! Reads the state of a die run (its `checkpoint.json`: positions and walls, in balance under
//! the run's law), builds the nonlocal law's system on it (nu = 0.35; the gammas of the
//! checkpoint, zero for a Hertz run's), assembles its
//! Jacobian with Newton's smallest damping, and solves J du = -r once with GMRES and, if
//! `lu` is given, once with LU, each on the closed contacts only (as Newton does). Prints the
//! times of analysis, factorisation and solve, GMRES's iterations, each solution's relative
//! residual and the peak memory after each solver (the LU runs last, so its figure includes
//! GMRES's). With `solve SECONDS`, it then solves the nonlocal equilibrium at the walls of
//! the checkpoint as a load step does (FIRE with following gammas, then the coupled Newton
//! with `solver.linear = "auto"`), for at most that long, and prints its report. With
//! `residual`, it only times 15 evaluations of the residual alone (what Newton's line search
//! takes) and 15 of relaxation's check (the residual with the gamma weights), and prints
//! their medians and fastest. Set `RAYON_NUM_THREADS=1` to measure one core.

#![allow(clippy::print_stdout)] // printing the measurements is this example's job

use std::time::Instant;

use grainpress_contact::Coupling;
use grainpress_core::{Material, Real};
use grainpress_driver::run::Checkpoint;
use grainpress_model::{Scene, System, SystemConfig};
use grainpress_solver::{
    BlockGmres, FaerLu, GmresConfig, LinearSolver, NewtonConfig, Problem, Pruned,
};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let path = args
        .next()
        .ok_or_else(|| anyhow::anyhow!("usage: coupled_solve <checkpoint.json> [lu]"))?;
    let mode = args.next();
    let with_lu = mode.as_deref() == Some("lu");
    let solve_for: Option<f64> = match mode.as_deref() {
        Some("solve") => Some(
            args.next()
                .ok_or_else(|| anyhow::anyhow!("solve needs a time limit in seconds"))?
                .parse()?,
        ),
        _ => None,
    };
    let checkpoint: Checkpoint = serde_json::from_str(&std::fs::read_to_string(&path)?)?;
    let n = checkpoint.radii.len();
    let material = Material {
        young_modulus: 7e9,
        poisson_ratio: 0.35,
    };
    let scene = grainpress_loading::die::die_scene(
        Scene {
            centers: checkpoint.state.centers.clone(),
            radii: checkpoint.radii.clone(),
            materials: vec![material; n],
            walls: vec![],
        },
        checkpoint.die_radius_m,
    );
    let law = grainpress_driver::law_by_name("nonlocal")?.build()?;
    let t = Instant::now();
    let mut system = System::new(scene, law, SystemConfig::default());
    system.restore_state(&checkpoint.state);
    if mode.as_deref() == Some("residual") {
        return time_residual(&system);
    }
    one_solve(&system, with_lu, t)?;
    if let Some(limit) = solve_for {
        let section = grainpress_driver::config::SolverSection::default();
        let mut newton = section.newton(Coupling::PerParticle);
        newton.deadline = Some(Instant::now() + std::time::Duration::from_secs_f64(limit));
        let mut linear = section.linear_solvers();
        let t = Instant::now();
        let report = system.solve(&newton, &mut linear);
        let c = linear.counters();
        println!(
            "nonlocal solve: {:?} in {:.1} s, Newton's last error {} tolerances; {} FIRE and {} Newton \
             iterations, {} neighbour rebuilds; relaxation {:.1} s, factorisation {:.1} s \
             ({} numeric, {} failed), solves {:.1} s ({} GMRES iterations, {} at the budget); \
             {}; peak RSS {} MiB",
            report.outcome.status,
            t.elapsed().as_secs_f64(),
            report
                .outcome
                .errors
                .last()
                .map_or("-".to_string(), |e| format!("{e:.3e}")),
            report.relax_iterations,
            report.iterations,
            report.rebuilds,
            system.counters.relax_s,
            c.numeric_s,
            c.numeric,
            c.numeric_failed,
            c.solve_s,
            c.iterations,
            c.unconverged,
            linear.names(),
            grainpress_driver::output::peak_rss_bytes() >> 20
        );
    }
    Ok(())
}

/// The residual alone and relaxation's check, each evaluated 15 times: medians and
/// fastest.
fn time_residual(system: &System) -> anyhow::Result<()> {
    let mut problem = system.problem();
    let u = system.unknowns();
    let mut r = vec![0.0; u.len()];
    let (median, fastest) = median_and_fastest(|| {
        std::hint::black_box(problem.evaluate(&u, &mut r, None).error);
    });
    println!(
        "{} unknowns: residual {median:.1} ms median, {fastest:.1} ms fastest",
        u.len()
    );
    let mut weights = grainpress_model::nonlocal::GammaWeights::default();
    let (median, fastest) = median_and_fastest(|| {
        std::hint::black_box(system.check(&mut weights));
    });
    println!(
        "relaxation's check (the residual with the gamma weights): {median:.1} ms median, \
         {fastest:.1} ms fastest"
    );
    Ok(())
}

/// Median and fastest of 15 runs of `f`, in milliseconds.
fn median_and_fastest(mut f: impl FnMut()) -> (f64, f64) {
    let mut times: Vec<f64> = (0..15)
        .map(|_| {
            let t = Instant::now();
            f();
            1e3 * t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    (times[7], times[0])
}

/// One coupled solve of the system's Newton step by GMRES and, with `with_lu`, by LU.
fn one_solve(system: &System, with_lu: bool, t: Instant) -> anyhow::Result<()> {
    let n = system.scene.len();
    let mut problem = system.problem();
    let u = system.unknowns();
    let dim = problem.len();
    let pattern = problem.pattern();
    let mut r = vec![0.0; dim];
    let mut jac = vec![0.0; pattern.nnz()];
    problem.evaluate(&u, &mut r, Some(&mut jac));
    // Newton's first damping: lambda |a_ii|, floored at a fraction of the mean diagonal.
    let damping = NewtonConfig::default().damping;
    let diag = pattern.diagonal_slots();
    let mean = diag.iter().flatten().map(|&k| jac[k].abs()).sum::<Real>() / dim as Real;
    for &k in diag.iter().flatten() {
        jac[k] += damping.initial * jac[k].abs().max(damping.diagonal_floor * mean);
    }
    let b: Vec<Real> = r.iter().map(|x| -x).collect();
    println!(
        "{n} spheres, {dim} unknowns ({} positions), {} stored entries; assembled in {:.1} s; \
         peak RSS {} MiB",
        3 * n,
        pattern.nnz(),
        t.elapsed().as_secs_f64(),
        grainpress_driver::output::peak_rss_bytes() >> 20
    );

    let gmres = Pruned::new(BlockGmres::new(GmresConfig {
        min_unknowns: 0,
        ..Default::default()
    }));
    let mut solvers: Vec<(&str, Box<dyn LinearSolver>)> = vec![("GMRES", Box::new(gmres))];
    if with_lu {
        solvers.push(("LU", Box::new(Pruned::new(FaerLu::default()))));
    }
    for (name, mut solver) in solvers {
        let t = Instant::now();
        solver.analyze(&pattern)?;
        if let Err(e) = solver.factor(&jac) {
            println!("{name}: {e}");
            continue;
        }
        let factored = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let mut x = b.clone();
        solver.solve(&mut x)?;
        let solved = t.elapsed().as_secs_f64();
        let mut jx = vec![0.0; dim];
        pattern.matvec(&jac, &x, &mut jx, false);
        let res = jx
            .iter()
            .zip(&b)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<Real>()
            .sqrt()
            / b.iter().map(|b| b * b).sum::<Real>().sqrt();
        let c = solver.counters();
        println!(
            "{name}: analysis and factorisation {factored:.2} s (symbolic {:.2} s, numeric \
             {:.2} s), solve {solved:.2} s, {} iterations, relative residual {res:.1e}, \
             peak RSS {} MiB",
            c.symbolic_s,
            c.numeric_s,
            c.iterations,
            grainpress_driver::output::peak_rss_bytes() >> 20
        );
    }
    Ok(())
}
