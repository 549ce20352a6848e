//! Neighbour-search benchmark: sphere pairs of a random 40,000-sphere bed (R = 1.25e-4 m,
//! packing fraction about 0.55, margin 0.2 R), the size of the reference study.

#![allow(missing_docs)] // criterion_group! generates undocumented items

use criterion::{Criterion, criterion_group, criterion_main};
use grainpress_core::{Real, Vec3};
use grainpress_geom::{NeighbourSearch, Wall};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Random, overlapping spheres in a cylinder at the density of a deposited bed.
fn bed(n: usize) -> (Vec<Vec3>, Vec<Real>, Real) {
    let r: Real = 1.25e-4;
    let rd = 40.0 * r;
    let h = n as Real * 4.0 / 3.0 * r.powi(3) / (0.55 * rd * rd);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut centers = Vec::with_capacity(n);
    while centers.len() < n {
        let (x, y) = (rng.random_range(-rd..rd), rng.random_range(-rd..rd));
        if x.hypot(y) < rd - r {
            centers.push(Vec3::new(x, y, rng.random_range(r..h)));
        }
    }
    (centers, vec![r; n], rd)
}

fn neighbour(c: &mut Criterion) {
    let mut g = c.benchmark_group("neighbour_search");
    g.sample_size(20);
    for n in [2_000, 40_000] {
        let (centers, radii, rd) = bed(n);
        let walls = vec![
            Wall::plane("bottom", Vec3::zeros(), Vec3::z()),
            Wall::cylinder_inside("die", rd),
        ];
        let mut search = NeighbourSearch::new();
        g.bench_function(format!("sphere_pairs_{n}"), |b| {
            b.iter(|| search.sphere_pairs(&centers, &radii, 0.2 * 1.25e-4))
        });
        g.bench_function(format!("wall_pairs_{n}"), |b| {
            b.iter(|| search.wall_pairs(&centers, &radii, &walls, 0.2 * 1.25e-4))
        });
    }
    g.finish();
}

criterion_group!(benches, neighbour);
criterion_main!(benches);
