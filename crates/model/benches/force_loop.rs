//! Relaxation's force pass (`relax::forces`, the work of one FIRE iteration) under
//! Hertz on jittered simple cubic beds of 1,000, 4,913 and 42,875 spheres (R = 0.125 mm, E =
//! 7 GPa, nu = 0.35, a floor), each sphere's six nearest neighbours its candidates and about
//! half of them closed in no pattern: 2,700, 13,872 and 124,950 particle-pair candidates,
//! that is one candidate at a time, by blocks in one pass, and by blocks in two halves
//! (ARCHITECTURE.md, "A long list's forces by blocks").
//!
//! `cargo bench -p grainpress-model --bench force_loop`; the medians are recorded in
//! docs/benchmarks/README.md.

#![allow(missing_docs)] // criterion_group! generates undocumented items

use criterion::{Criterion, criterion_group, criterion_main};
use grainpress_core::{Material, Real, Vec3};
use grainpress_geom::{NeighbourSearch, Wall};
use grainpress_law_hertz::Hertz;
use grainpress_model::{ContactList, Scene, relax};

/// A cube of `side`^3 spheres on a floor, spaced at touching and jittered
/// by a deterministic sequence, so that about half the neighbour pairs overlap.
fn cubic_bed(side: usize) -> Scene {
    let r: Real = 1.25e-4;
    let a = 2.0 * r;
    let mut seed = 7u64;
    let mut jitter = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        2e-3 * r * ((seed >> 11) as Real / (1u64 << 53) as Real - 0.5)
    };
    let mut centers = Vec::with_capacity(side * side * side);
    for z in 0..side {
        for y in 0..side {
            for x in 0..side {
                let at = Vec3::new(x as Real, y as Real, z as Real) * a;
                centers.push(at + Vec3::new(jitter(), jitter(), r + jitter()));
            }
        }
    }
    let n = centers.len();
    let material = Material {
        young_modulus: 7e9,
        poisson_ratio: 0.35,
    };
    Scene {
        materials: vec![material; n],
        centers,
        radii: vec![r; n],
        walls: vec![Wall::plane("floor", Vec3::zeros(), Vec3::z())],
    }
}

fn force_loop(c: &mut Criterion) {
    let mut g = c.benchmark_group("relax_forces");
    for side in [10, 17, 35] {
        let scene = cubic_bed(side);
        let mut list = ContactList::build(&scene, &mut NeighbourSearch::new(), 0.15 * 1.25e-4);
        list.take_hertz_form(&Hertz);
        let n = scene.len();
        let (mut force, mut stiffness) = (vec![Vec3::zeros(); n], vec![0.0; n]);
        let mut pass = || {
            relax::forces(
                &scene,
                &Hertz,
                &list,
                &[],
                &scene.centers,
                &mut force,
                &mut stiffness,
                None,
            )
        };
        let (_, closed) = pass();
        eprintln!(
            "{n} spheres: {} pair candidates, {closed} contacts closed, halves: {}",
            list.n_pairs,
            list.halves.is_some()
        );
        g.bench_function(format!("spheres_{n}"), |b| b.iter(&mut pass));
    }
    g.finish();
}

criterion_group!(benches, force_loop);
criterion_main!(benches);
