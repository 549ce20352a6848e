//! Fill-reducing ordering of the Cholesky factor on the stiffness pattern of a dense bed:
//! minimum degree against geometric nested dissection (`grainpress_solver::ordering`).
//!
//! ```text
//! cargo run --release -p grainpress-driver --example ordering -- [spheres] [Z]
//! ```
//!
//! Deposits `spheres` (default 40,000) monodisperse spheres of R = 0.125 mm ballistically
//! into a die scaled from the 10 mm reference die, joins every pair closer than the gap that
//! gives the coordination number `Z` (default 10.5, the jammed reference bed), and factorises
//! the stiffness matrix of normal springs k n n^T along those pairs (plus a small shift on
//! the diagonal, so that it is definite) with faer's sparse Cholesky, once with the pattern
//! alone (approximate minimum degree) and once with the sphere centres attached (nested
//! dissection, kept when its factor is smaller). Prints the times of the symbolic and the
//! numeric factorisation and the factor's entries for both. Set `RAYON_NUM_THREADS=1` to
//! measure one core.

#![allow(clippy::print_stdout)] // printing the measurements is this example's job

use std::sync::Arc;
use std::time::Instant;

use grainpress_core::{Mat3, Real};
use grainpress_solver::{CscPattern, FaerCholesky, LinearSolver, NodeGeometry};

const RADIUS: Real = 1.25e-4;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let count: usize = args.next().map_or(Ok(40_000), |s| s.parse())?;
    let z_target: Real = args.next().map_or(Ok(10.5), |s| s.parse())?;
    let die = 5e-3 * (count as Real / 40_000.0).cbrt();
    let cfg: grainpress_packing::DepositionConfig = toml::from_str(&format!(
        "count = {count}\ndie_radius = {die}\nseed = 1\n\
         radius = {{ distribution = \"monodisperse\", value = {RADIUS} }}\n"
    ))?;
    let t = Instant::now();
    let bed = grainpress_packing::deposit(&cfg)?;
    let n = bed.centers.len();
    println!(
        "{n} spheres deposited in {:.1} s",
        t.elapsed().as_secs_f64()
    );

    // The gap that gives Z, by bisection.
    let mut search = grainpress_geom::NeighbourSearch::new();
    let (mut lo, mut hi) = (0.0, RADIUS);
    let mut pairs = Vec::new();
    for _ in 0..30 {
        let gap = 0.5 * (lo + hi);
        pairs = search.sphere_pairs(&bed.centers, &bed.radii, gap);
        if 2.0 * pairs.len() as Real / (n as Real) < z_target {
            lo = gap;
        } else {
            hi = gap;
        }
    }
    let z = 2.0 * pairs.len() as Real / n as Real;
    println!("Z = {z:.2}: pairs closer than {:.3} radii", hi / RADIUS);

    let mut blocks = std::collections::HashMap::<(usize, usize), Mat3>::new();
    for i in 0..n {
        blocks.insert((i, i), Mat3::identity() * 1e-3);
    }
    for &[a, b] in &pairs {
        let (i, j) = (a.max(b) as usize, a.min(b) as usize);
        let d = (bed.centers[i] - bed.centers[j]).normalize();
        let k = d * d.transpose();
        for key in [(i, i), (j, j)] {
            *blocks.entry(key).or_insert_with(Mat3::zeros) += k;
        }
        *blocks.entry((i, j)).or_insert_with(Mat3::zeros) -= k;
    }
    // Lower triangle, as Newton hands it over.
    let lower = |(bi, bj): (usize, usize)| {
        (0..3).flat_map(move |r| {
            (0..3)
                .map(move |c| (3 * bi + r, 3 * bj + c))
                .filter(|(r, c)| r >= c)
        })
    };
    let entries: Vec<_> = blocks.keys().flat_map(|&b| lower(b)).collect();
    let pattern = CscPattern::from_entries(3 * n, entries);
    let mut values = vec![0.0; pattern.nnz()];
    for (&(bi, bj), b) in &blocks {
        for (r, c) in lower((bi, bj)) {
            values[pattern.find(r, c).expect("entry")] = b[(r - 3 * bi, c - 3 * bj)];
        }
    }
    println!(
        "{} unknowns, {} entries in the lower triangle",
        pattern.n(),
        pattern.nnz()
    );

    let geometric = pattern.clone().with_geometry(Arc::new(NodeGeometry {
        block: 3,
        points: bed.centers.clone(),
    }));
    for (name, p) in [("minimum degree", &pattern), ("with centres", &geometric)] {
        let mut chol = FaerCholesky::default();
        let t = Instant::now();
        chol.analyze(p)?;
        let symbolic = t.elapsed().as_secs_f64();
        let t = Instant::now();
        chol.factor(&values)?;
        let numeric = t.elapsed().as_secs_f64();
        let ordering = if chol.counters().dissected > 0 {
            "nested dissection"
        } else {
            "minimum degree"
        };
        println!(
            "{name}: {ordering}, symbolic {symbolic:.2} s, numeric {numeric:.2} s, \
             factor {} entries ({:.2} GB)",
            chol.factor_entries(),
            chol.factor_entries() as Real * 8e-9
        );
    }
    Ok(())
}
