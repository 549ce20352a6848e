//! Deposits a bed and reports timing and measures: `cargo run --release -p
//! grainpress-packing --example deposit_bed -- [count] [seed]` (die radius scaled to keep the
//! reference bed's aspect ratio). Examples may print; the library does not.

#![allow(clippy::print_stdout)]

use std::time::Instant;

use grainpress_packing::{DepositionConfig, deposit};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let count: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(2_000);
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(1);
    let r = 1.25e-4;
    let die_radius = 5.0e-3 * (count as f64 / 40_000.0).cbrt();
    let cfg = DepositionConfig::monodisperse(count, r, die_radius, seed);
    let t = Instant::now();
    let bed = deposit(&cfg)?;
    let secs = t.elapsed().as_secs_f64();
    println!("count {count}, die radius {die_radius:e} m, seed {seed}: {secs:.3} s");
    println!("stats {:?}", bed.stats);
    println!(
        "H0 {:.4e} m = {:.2} R, relative density {:.4}",
        bed.height(),
        bed.height() / r,
        bed.relative_density()
    );
    println!("bulk packing fraction {:.4}", bed.bulk_packing_fraction()?);
    println!("near-wall profile (distance from wall in R: fraction)");
    for b in bed.radial_profile(0.5 * r, 8.0 * r)? {
        println!(
            "  {:4.1}-{:4.1}: {:.3}",
            b.distance_min / r,
            b.distance_max / r,
            b.packing_fraction
        );
    }
    Ok(())
}
