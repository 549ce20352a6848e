//! Whole-deposition benchmarks: a 2,000-sphere bed (configs/packing-small.toml) and the
//! 40,000-sphere reference bed (configs/packing-reference.toml, sample size 10).

#![allow(missing_docs)] // criterion_group! generates undocumented items

use criterion::{Criterion, criterion_group, criterion_main};
use grainpress_packing::{DepositionConfig, deposit};

const R: f64 = 1.25e-4;

fn small() -> DepositionConfig {
    DepositionConfig::monodisperse(2_000, R, 5.0e-3 * (2_000.0f64 / 40_000.0).cbrt(), 1)
}

fn reference() -> DepositionConfig {
    DepositionConfig::monodisperse(40_000, R, 5.0e-3, 1)
}

fn deposition(c: &mut Criterion) {
    let mut g = c.benchmark_group("deposition");
    let cfg = small();
    g.bench_function("small_2000", |b| {
        b.iter(|| deposit(&cfg).expect("valid config"))
    });
    g.finish();

    let mut g = c.benchmark_group("deposition_reference");
    g.sample_size(10);
    let cfg = reference();
    g.bench_function("reference_40000", |b| {
        b.iter(|| deposit(&cfg).expect("valid config"))
    });
    g.finish();
}

criterion_group!(benches, deposition);
criterion_main!(benches);
