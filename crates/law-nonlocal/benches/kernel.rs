//! Cost of the nonlocal kernel pieces: one evaluation of k(theta) and of s(a/R), and the
//! one-off builds of both tables (per material).

// criterion_group! defines an undocumented public function.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use grainpress_law_nonlocal::kernel::CrossKernel;
use grainpress_law_nonlocal::self_term::SelfTerm;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let kernel = CrossKernel::new(0.35);
    let self_term = SelfTerm::new(0.35);
    // 1024 angles over the whole range, so the branch and panel lookups are not predictable
    // from one call to the next.
    let cosines: Vec<f64> = (0..1024u32)
        .map(|i| {
            (f64::from((i * 617) % 1024) / 1023.0 * 177.0 + 3.0)
                .to_radians()
                .cos()
        })
        .collect();
    let radii: Vec<f64> = (0..1024u32)
        .map(|i| 0.01 + 0.59 * f64::from((i * 617) % 1024) / 1023.0)
        .collect();

    let mut group = c.benchmark_group("nonlocal_eval");
    group.throughput(criterion::Throughput::Elements(cosines.len() as u64));
    group.bench_function("cross_kernel_eval_x1024", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for &x in black_box(&cosines) {
                let v = kernel.eval(x);
                acc += v.k + v.dk_dcos;
            }
            acc
        })
    });
    group.bench_function("cross_kernel_value_x1024", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for &x in black_box(&cosines) {
                acc += kernel.value(x).0;
            }
            acc
        })
    });
    group.bench_function("self_term_eval_x1024", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for &a in black_box(&radii) {
                let v = self_term.eval(a);
                acc += v.s + v.ds_da;
            }
            acc
        })
    });
    group.finish();

    let mut group = c.benchmark_group("nonlocal_build");
    group.sample_size(20);
    group.bench_function("cross_kernel_new", |b| {
        b.iter(|| CrossKernel::new(black_box(0.35)))
    });
    group.bench_function("self_term_new", |b| {
        b.iter(|| SelfTerm::new(black_box(0.35)))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
