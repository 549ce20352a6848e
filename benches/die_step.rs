//! What one load step of a die compaction costs, piece by piece, on the jammed 1,000-sphere
//! bed of `configs/die-1000-hertz.toml` (Hertz, nu = 0.35) balanced at step 80 (rho 0.653, Z 6.8):
//!
//! - `hertz/normal_force_x4096`: the law alone, 4,096 overlaps;
//! - `residual`: the net force on every sphere (what relaxation checks and Newton's line
//!   search evaluate);
//! - `residual_jacobian`: the same with the stiffness matrix (one Newton iteration's
//!   assembly);
//! - `load_step_81`: the whole next load step from the balanced bed, as the protocol takes
//!   it: predictor, FIRE relaxation, Newton with line search, statistics hook empty.
//!
//! `cargo bench --bench die_step`. The medians are recorded in docs/benchmarks/README.md.
//!
//! The bed is read from `benches/data/die-1000-hertz-step80.json` (a checkpoint of that run,
//! its history left out; see the README there), not made by the code under test: a change
//! that moves the run onto another branch of its history leaves the benchmark's input as it
//! is, so the medians of two versions compare the same work.

// criterion_group! defines an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use grainpress_contact::{ContactLaw, ContactPair, Counterpart, Particle};
use grainpress_core::Material;
use grainpress_driver::config::{Protocol, RunConfig, parse};
use grainpress_driver::run::Checkpoint;
use grainpress_law_hertz::Hertz;
use grainpress_loading::die::{self, Leg};
use grainpress_model::System;
use grainpress_solver::Problem;

/// The load step the bed is balanced at; the one after it is benchmarked.
const BALANCED: usize = 80;

/// The config and the checkpoint of its step [`BALANCED`].
fn jammed_bed() -> (RunConfig, Checkpoint) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("configs/die-1000-hertz.toml"))
        .expect("configs/die-1000-hertz.toml");
    let cfg = parse(&text, "die-1000-hertz.toml").expect("valid config");
    let ck = Checkpoint::read(
        &root.join("benches/data/die-1000-hertz-step80.json"),
        &cfg,
        "die-1000-hertz.toml",
    )
    .expect("the bed's checkpoint");
    (cfg, ck)
}

/// The system of `cfg` restored from `ck`.
fn system(cfg: &RunConfig, ck: &Checkpoint) -> System {
    ck.system(cfg).expect("system")
}

fn bench(c: &mut Criterion) {
    let m = Material {
        young_modulus: 7e9,
        poisson_ratio: 0.35,
    };
    let sphere = Particle {
        radius: 1.25e-4,
        material: m,
    };
    let pair = ContactPair::new(sphere, Counterpart::Particle(sphere));
    let overlaps: Vec<f64> = (0..4096).map(|k| 1e-9 * (1 + k % 1000) as f64).collect();
    c.bench_function("hertz/normal_force_x4096", |b| {
        b.iter(|| {
            overlaps
                .iter()
                .map(|&h| Hertz.normal_force(&pair, black_box(h)).force)
                .sum::<f64>()
        })
    });

    // Read on first use: a run of one benchmark alone skips it unless that benchmark needs it.
    let bed = std::cell::OnceCell::new();
    let bed = || bed.get_or_init(jammed_bed);
    let mut group = c.benchmark_group("die_1000_hertz");
    for (name, with_jacobian) in [("residual", false), ("residual_jacobian", true)] {
        group.bench_function(name, |b| {
            let (cfg, ck) = bed();
            let system = system(cfg, ck);
            let mut problem = system.problem();
            let u = system.unknowns();
            let mut r = vec![0.0; u.len()];
            let mut jac = vec![0.0; problem.pattern().nnz()];
            b.iter(|| {
                let jac = with_jacobian.then_some(&mut jac[..]);
                problem.evaluate(black_box(&u), &mut r, jac).error
            })
        });
    }
    group.sample_size(10);
    group.measurement_time(std::time::Duration::from_secs(8));
    group.bench_function("load_step_81", |b| {
        let (cfg, ck) = bed();
        let Protocol::Die(protocol) = &cfg.protocol;
        let mut system = system(cfg, ck);
        let newton = cfg.solver.newton(system.law().coupling());
        let mut linear = cfg.solver.linear_solvers();
        b.iter(|| {
            system.restore_state(&ck.state);
            let leg = Leg {
                resume: Some(ck.resume.clone()),
                last_step: Some(BALANCED + 1),
            };
            let summary = die::run(protocol, &mut system, &newton, &mut linear, leg, |_, _| {
                Ok(())
            })
            .expect("step 81");
            assert_eq!(summary.steps_done, BALANCED + 1, "{:?}", summary.stopped);
            summary.relax_iters_total
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
