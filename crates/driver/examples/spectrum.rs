//! The spectrum of the stiffness (the Hessian of the energy) of a bed in a die, as a load step
//! leaves it: how many directions are unstable (negative curvature) or floppy, and how stiff
//! the softest stable ones are. A diagnostic for the relaxation's behaviour near the jamming
//! onset.
//!
//! ```text
//! cargo run --release -p grainpress-driver --example spectrum -- <config.toml> <checkpoint.json>
//! ```
//!
//! Builds the system of the config (law, material, solver settings) on the checkpoint's
//! state, assembles the exact Jacobian of the net forces (dense: a few thousand spheres at
//! most) and prints its eigenvalues in units of the mean contact stiffness: the counts below
//! zero, near zero and above, the lowest twenty, and the participation of the lowest mode
//! (how many spheres it moves). A law with an energy only (Hertz): the nonlocal law's coupled
//! Jacobian is not symmetric.
//!
//! Measured on the 1,000-sphere bed of `configs/die-1000-hertz.toml` (ARCHITECTURE.md): balanced
//! and jammed at step 80, one zero mode (the frictionless bed's rotation about the die axis)
//! and the softest stable one at 6.4e-4; in the middle of the relaxation of step 62, just
//! below the onset, 70 weakly unstable directions (down to -2.7e-5), each moving 60-250
//! spheres.

#![allow(clippy::print_stdout)] // printing the measurements is this example's job

use faer::{Mat, Side};
use grainpress_driver::config::parse;
use grainpress_driver::run::Checkpoint;
use grainpress_solver::Problem;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [config, checkpoint] = &args[..] else {
        anyhow::bail!("usage: spectrum <config.toml> <checkpoint.json>");
    };
    let cfg = parse(&std::fs::read_to_string(config)?, config)?;
    let ck = Checkpoint::read(checkpoint.as_ref(), &cfg, config)?;
    let system = ck.system(&cfg)?;
    let n = ck.radii.len();
    let mut problem = system.problem();
    anyhow::ensure!(
        problem.symmetric(),
        "the {} law's Jacobian is not symmetric: no energy Hessian to take the spectrum of",
        system.law().name()
    );
    let u = system.unknowns();
    let m = u.len();
    anyhow::ensure!(m <= 20_000, "{m} unknowns: too many for a dense spectrum");
    let pattern = problem.pattern();
    let mut r = vec![0.0; m];
    let mut jac = vec![0.0; pattern.nnz()];
    let e = problem.evaluate(&u, &mut r, Some(&mut jac));
    // The symmetric Jacobian is stored as its lower triangle.
    let mut a = Mat::<f64>::zeros(m, m);
    for c in 0..m {
        let entries = pattern.col_ptr()[c]..pattern.col_ptr()[c + 1];
        for (&row, &v) in pattern.row_idx()[entries.clone()].iter().zip(&jac[entries]) {
            a[(row, c)] = v;
            a[(c, row)] = v;
        }
    }
    let diag: Vec<f64> = (0..m).map(|i| a[(i, i)]).filter(|d| *d != 0.0).collect();
    let scale = diag.iter().map(|d| d.abs()).sum::<f64>() / diag.len().max(1) as f64;
    let evd = a
        .self_adjoint_eigen(Side::Lower)
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let s = evd.S();
    let mut lam: Vec<(f64, usize)> = (0..m).map(|i| (s[i] / scale, i)).collect();
    lam.sort_by(|x, y| x.0.total_cmp(&y.0));
    let count = |lo: f64, hi: f64| lam.iter().filter(|(l, _)| *l >= lo && *l < hi).count();
    println!(
        "{n} spheres, {m} unknowns, error {:.3e} tolerances; eigenvalues over the mean diagonal \
         {scale:.3e} N/m:",
        e.error
    );
    println!(
        "  below -1e-3: {}, -1e-3..-1e-8: {}, |l| < 1e-8: {}, 1e-8..1e-3: {}, 1e-3..1e-1: {}, above 1e-1: {}",
        count(f64::NEG_INFINITY, -1e-3),
        count(-1e-3, -1e-8),
        count(-1e-8, 1e-8),
        count(1e-8, 1e-3),
        count(1e-3, 1e-1),
        count(1e-1, f64::INFINITY)
    );
    let first: Vec<String> = lam
        .iter()
        .take(20)
        .map(|(l, _)| format!("{l:.2e}"))
        .collect();
    println!("  lowest: {}", first.join(" "));
    // Participation of the lowest nonzero-force mode: (sum |v_i|^2)^2 / sum |v_i|^4 per sphere.
    let v = evd.U();
    for &(l, k) in lam.iter().filter(|(l, _)| l.abs() >= 1e-8).take(3) {
        let w: Vec<f64> = (0..n)
            .map(|p| (0..3).map(|d| v[(3 * p + d, k)].powi(2)).sum::<f64>())
            .collect();
        let pr = w.iter().sum::<f64>().powi(2) / w.iter().map(|x| x * x).sum::<f64>();
        println!("  mode {l:.3e}: participation {pr:.0} spheres");
    }
    Ok(())
}
