//! End-to-end checks of deposited beds: overlap-free, every sphere stable (checked here by
//! an independent criterion: the vertical through the centre crosses the triangle of three
//! contact points), reproducible, and with the expected packing fractions.

use std::sync::OnceLock;

use grainpress_core::{Real, Vec3};
use grainpress_packing::{DepositionConfig, Packing, RadiusDistribution, RadiusSpec, deposit};

const R: Real = 1.25e-4;

fn config_file(name: &str) -> DepositionConfig {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        packing: DepositionConfig,
    }
    let path = format!("{}/../../configs/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    toml::from_str::<File>(&text)
        .unwrap_or_else(|e| panic!("{path}: {e}"))
        .packing
}

/// The 2,000-sphere bed of configs/packing-small.toml, deposited once for all tests.
fn small_bed() -> &'static Packing {
    static BED: OnceLock<Packing> = OnceLock::new();
    BED.get_or_init(|| deposit(&config_file("packing-small.toml")).unwrap())
}

fn polydisperse(dist: RadiusDistribution, count: usize, seed: u64) -> Packing {
    let cfg = DepositionConfig {
        radius: RadiusSpec::from(dist),
        ..DepositionConfig::monodisperse(count, R, 1.4e-3, seed)
    };
    deposit(&cfg).unwrap()
}

fn lognormal_bed() -> &'static Packing {
    static BED: OnceLock<Packing> = OnceLock::new();
    BED.get_or_init(|| {
        let d = RadiusDistribution::Lognormal {
            median: R,
            sigma: 0.25,
            min: 0.6 * R,
            max: 1.8 * R,
        };
        polydisperse(d, 700, 3)
    })
}

fn uniform_bed() -> &'static Packing {
    static BED: OnceLock<Packing> = OnceLock::new();
    BED.get_or_init(|| {
        polydisperse(
            RadiusDistribution::Uniform {
                min: 0.7 * R,
                max: 1.3 * R,
            },
            700,
            4,
        )
    })
}

/// Smallest gap of any sphere pair and of any sphere to floor and die, in units of R.
fn worst_gaps(bed: &Packing) -> (Real, Real) {
    let (c, r) = (&bed.centers, &bed.radii);
    let mut pair = Real::INFINITY;
    for i in 0..c.len() {
        for j in i + 1..c.len() {
            pair = pair.min((c[i] - c[j]).norm() - r[i] - r[j]);
        }
    }
    let mut wall = Real::INFINITY;
    for (x, &ri) in c.iter().zip(r) {
        wall = wall.min(x.z - ri).min(bed.die_radius - x.x.hypot(x.y) - ri);
    }
    (pair / R, wall / R)
}

/// Whether the xy projection of `p` lies in the triangle `a b c` (xy), with tolerance.
fn in_triangle(p: &Vec3, a: &Vec3, b: &Vec3, c: &Vec3) -> bool {
    let cross =
        |o: &Vec3, u: &Vec3, v: &Vec3| (u.x - o.x) * (v.y - o.y) - (u.y - o.y) * (v.x - o.x);
    let area = cross(a, b, c);
    if area.abs() < 1e-30 {
        return false;
    }
    let l = [
        cross(p, b, c) / area,
        cross(a, p, c) / area,
        cross(a, b, p) / area,
    ];
    l.iter().all(|&x| x >= -1e-9)
}

/// Counts spheres that are not stable on the bodies present when they were frozen.
fn unstable_spheres(bed: &Packing) -> Vec<usize> {
    let tol = 1e-9 * R;
    let (c, r) = (&bed.centers, &bed.radii);
    let mut bad = Vec::new();
    for i in 0..c.len() {
        if c[i].z - r[i] < tol {
            continue;
        }
        let mut points = Vec::new();
        for k in 0..i {
            let e = c[i] - c[k];
            if e.norm() - r[i] - r[k] < tol {
                points.push(c[k] + e.normalize() * r[k]);
            }
        }
        let rho = c[i].x.hypot(c[i].y);
        if bed.die_radius - rho - r[i] < tol {
            points.push(c[i] + Vec3::new(c[i].x, c[i].y, 0.0) / rho * r[i]);
        }
        let n = points.len();
        let mut stable = false;
        'outer: for a in 0..n {
            for b in a + 1..n {
                for d in b + 1..n {
                    if in_triangle(&c[i], &points[a], &points[b], &points[d]) {
                        stable = true;
                        break 'outer;
                    }
                }
            }
        }
        if !stable {
            bad.push(i);
        }
    }
    bad
}

fn check_bed(bed: &Packing, name: &str) {
    let s = &bed.stats;
    assert_eq!((s.capped, s.stuck), (0, 0), "{name}: {s:?}");
    assert_eq!(
        s.on_floor + s.on_supports,
        bed.centers.len(),
        "{name}: {s:?}"
    );
    let (pair, wall) = worst_gaps(bed);
    assert!(pair >= -1e-9, "{name}: sphere overlap {pair:e} R");
    assert!(wall >= -1e-9, "{name}: wall overlap {wall:e} R");
    let bad = unstable_spheres(bed);
    assert!(bad.is_empty(), "{name}: unstable spheres {bad:?}");
}

#[test]
fn small_monodisperse_bed_is_overlap_free_and_stable() {
    let bed = small_bed();
    assert_eq!(bed.centers.len(), 2_000);
    check_bed(bed, "small");
    assert!(bed.stats.wall_supported > 0);
}

#[test]
fn small_bed_bulk_fraction_is_that_of_ballistic_deposition() {
    let bed = small_bed();
    let phi = bed.bulk_packing_fraction().unwrap();
    assert!((0.55..=0.61).contains(&phi), "bulk packing fraction {phi}");
    // Looser against the wall than in the bulk.
    let profile = bed.radial_profile(0.5 * R, 6.0 * R).unwrap();
    assert!(profile[0].packing_fraction < 0.35, "{profile:?}");
    let rho = bed.relative_density();
    assert!(rho > 0.4 && rho < phi, "relative density {rho}");
    assert!(bed.height() > 15.0 * R);
}

#[test]
fn lognormal_bed_is_overlap_free_and_stable() {
    let bed = lognormal_bed();
    check_bed(bed, "lognormal");
    let (lo, hi) = bed
        .radii
        .iter()
        .fold((Real::MAX, 0.0_f64), |(a, b), &r| (a.min(r), b.max(r)));
    assert!(lo >= 0.6 * R && hi <= 1.8 * R && hi / lo > 1.5);
}

#[test]
fn uniform_bed_is_overlap_free_and_stable() {
    check_bed(uniform_bed(), "uniform");
}

#[test]
fn wide_lognormal_beds_with_small_spheres_in_crevices_never_cap() {
    // sigma = 0.5 over a 12x size range: small spheres reach wall corners and narrow pockets,
    // the corner cases of rolling (grazing wall contacts, supports smaller than the mover).
    for seed in [5, 6] {
        let d = RadiusDistribution::Lognormal {
            median: R,
            sigma: 0.5,
            min: 0.25 * R,
            max: 3.0 * R,
        };
        let bed = polydisperse(d, 1_500, seed);
        check_bed(&bed, &format!("wide lognormal, seed {seed}"));
    }
}

#[test]
fn monodisperse_beds_for_other_seeds_are_overlap_free_and_stable() {
    for seed in [2, 3] {
        let cfg = DepositionConfig {
            seed,
            ..config_file("packing-small.toml")
        };
        let bed = deposit(&cfg).unwrap();
        check_bed(&bed, &format!("small, seed {seed}"));
        let phi = bed.bulk_packing_fraction().unwrap();
        assert!(
            (0.55..=0.61).contains(&phi),
            "seed {seed}: bulk packing fraction {phi}"
        );
    }
}

#[test]
fn event_cap_is_reported_not_a_panic_and_keeps_the_bed_overlap_free() {
    let cfg = DepositionConfig {
        max_rolling_events: 2,
        ..DepositionConfig::monodisperse(300, R, 1.0e-3, 9)
    };
    let bed = deposit(&cfg).unwrap();
    assert!(bed.stats.capped > 0, "{:?}", bed.stats);
    assert_eq!(bed.stats.max_rolling_events, 2);
    let (pair, wall) = worst_gaps(&bed);
    assert!(pair >= -1e-9 && wall >= -1e-9, "{pair:e} {wall:e}");
}

#[test]
fn same_seed_gives_a_bitwise_identical_bed_and_another_seed_does_not() {
    let cfg = DepositionConfig::monodisperse(300, R, 1.0e-3, 42);
    let a = deposit(&cfg).unwrap();
    let b = deposit(&cfg).unwrap();
    let bits = |p: &Packing| -> Vec<u64> {
        p.centers
            .iter()
            .flat_map(|c| c.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.stats, b.stats);
    let c = deposit(&DepositionConfig { seed: 43, ..cfg }).unwrap();
    assert_ne!(bits(&a), bits(&c));
}

#[test]
fn config_files_describe_the_reference_and_small_beds() {
    let reference = config_file("packing-reference.toml");
    assert_eq!(reference.count, 40_000);
    assert_eq!(reference.die_radius, 5.0e-3);
    assert_eq!(reference.seed, 1);
    assert_eq!(
        reference.validate().unwrap(),
        RadiusDistribution::Monodisperse(R)
    );
    let small = config_file("packing-small.toml");
    assert_eq!(small.count, 2_000);
    let scaled = 5.0e-3 * (2_000.0_f64 / 40_000.0).cbrt();
    assert!(
        (small.die_radius / scaled - 1.0).abs() < 1e-12,
        "{}",
        small.die_radius
    );
    assert_eq!(
        small.validate().unwrap(),
        RadiusDistribution::Monodisperse(R)
    );
}

#[test]
fn bad_config_is_an_error_not_a_panic() {
    let cfg = DepositionConfig::monodisperse(10, -1.0, 1.0e-3, 1);
    let err = deposit(&cfg).unwrap_err().to_string();
    assert!(err.contains("packing.radius.value = -1"), "{err}");
}

/// The acceptance check of the reference bed (40,000 spheres, 10 mm die): no overlap, every
/// sphere stable, bulk fraction 0.56-0.60. Quadratic checks; run it in release:
/// `cargo test --release -p grainpress-packing --test deposition -- --ignored`.
#[test]
#[ignore = "40,000 spheres with O(N^2) checks: run in release on demand"]
fn reference_bed_is_overlap_free_stable_and_in_the_expected_fraction() {
    let bed = deposit(&config_file("packing-reference.toml")).unwrap();
    assert_eq!(bed.centers.len(), 40_000);
    check_bed(&bed, "reference");
    let phi = bed.bulk_packing_fraction().unwrap();
    assert!((0.56..=0.60).contains(&phi), "bulk fraction {phi}");
}
