//! Cost of one Newton linear solve on a contact stiffness matrix: faer's sparse Cholesky
//! (symbolic analysis, numeric factorisation, solve) against block-Jacobi conjugate gradients
//! (block inversion, iterations to a relative residual of 1e-6).
//!
//! The matrix is that of a jammed bed in miniature: particles on a jittered cubic lattice,
//! each joined to its six neighbours by a normal contact stiffness k n n^T with k spread over
//! a decade, the bottom layer held by a floor, plus the small Levenberg-Marquardt shift Newton
//! adds; stored as its lower triangle, as the solver receives it.

// criterion_group! defines an undocumented public function.
#![allow(missing_docs)]

use std::sync::Arc;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use grainpress_core::{Mat3, Real, Vec3};
use grainpress_solver::{BlockJacobiCg, CscPattern, FaerCholesky, LinearSolver};

/// The lattice matrix of `m`^3 particles: pattern and values.
fn lattice(m: usize) -> (Arc<CscPattern>, Vec<Real>) {
    let id = |x: usize, y: usize, z: usize| (z * m + y) * m + x;
    let n = m * m * m;
    // A deterministic jitter in [-0.5, 0.5).
    let jitter = |i: usize, a: usize| {
        let v = ((i * 7919 + a * 104_729) % 1000) as Real / 1000.0;
        v - 0.5
    };
    let pos: Vec<Vec3> = (0..n)
        .map(|i| {
            let (x, y, z) = (i % m, (i / m) % m, i / (m * m));
            Vec3::new(x as Real, y as Real, z as Real)
                + 0.15 * Vec3::new(jitter(i, 0), jitter(i, 1), jitter(i, 2))
        })
        .collect();
    let mut blocks: std::collections::BTreeMap<(usize, usize), Mat3> = Default::default();
    let mut add = |r: usize, c: usize, b: Mat3| *blocks.entry((r, c)).or_insert(Mat3::zeros()) += b;
    for z in 0..m {
        for y in 0..m {
            for x in 0..m {
                let i = id(x, y, z);
                let mut spring = |j: usize| {
                    let d = pos[j] - pos[i];
                    let nrm = d / d.norm();
                    let k = 1.0 + 9.0 * (jitter(i + j, 3) + 0.5);
                    let kb = nrm * nrm.transpose() * k;
                    add(i, i, kb);
                    add(j, j, kb);
                    add(i.max(j), i.min(j), -kb);
                };
                if x + 1 < m {
                    spring(id(x + 1, y, z));
                }
                if y + 1 < m {
                    spring(id(x, y + 1, z));
                }
                if z + 1 < m {
                    spring(id(x, y, z + 1));
                }
                // Floor and LM shift.
                let floor = if z == 0 { 5.0 } else { 0.0 };
                add(
                    i,
                    i,
                    Mat3::identity() * (1e-6 + floor * 0.1)
                        + Vec3::z() * Vec3::z().transpose() * floor,
                );
            }
        }
    }
    let mut entries = Vec::new();
    for &(bi, bj) in blocks.keys() {
        for a in 0..3 {
            for b in 0..3 {
                let (r, c) = (3 * bi + a, 3 * bj + b);
                if r >= c {
                    entries.push((r, c));
                }
            }
        }
    }
    let pattern = CscPattern::from_entries(3 * n, entries);
    let mut values = vec![0.0; pattern.nnz()];
    for (&(bi, bj), blk) in &blocks {
        for a in 0..3 {
            for b in 0..3 {
                let (r, c) = (3 * bi + a, 3 * bj + b);
                if r >= c {
                    values[pattern.find(r, c).unwrap()] = blk[(a, b)];
                }
            }
        }
    }
    (pattern, values)
}

/// One solve from scratch: analysis, factorisation (or preconditioner), solve.
fn solve_once(
    s: &mut dyn LinearSolver,
    pattern: &Arc<CscPattern>,
    values: &[Real],
    rhs: &[Real],
) -> Vec<Real> {
    s.analyze(pattern).unwrap();
    s.factor(values).unwrap();
    let mut x = rhs.to_vec();
    s.solve(&mut x).unwrap();
    x
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("linear_solve");
    group.sample_size(10);
    for m in [12usize, 24] {
        let (pattern, values) = lattice(m);
        let rhs: Vec<Real> = (0..pattern.n())
            .map(|i| ((i * 31) % 17) as Real - 8.0)
            .collect();
        let n = pattern.n();
        group.bench_with_input(BenchmarkId::new("cholesky", n), &m, |b, _| {
            b.iter(|| solve_once(&mut FaerCholesky::default(), &pattern, &values, &rhs))
        });
        group.bench_with_input(BenchmarkId::new("block_jacobi_cg", n), &m, |b, _| {
            b.iter(|| solve_once(&mut BlockJacobiCg::default(), &pattern, &values, &rhs))
        });
        let mut s = BlockJacobiCg::default();
        solve_once(&mut s, &pattern, &values, &rhs);
        eprintln!(
            "{n} unknowns, {} stored entries: {} CG iterations per solve",
            pattern.nnz(),
            s.counters().iterations
        );
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
