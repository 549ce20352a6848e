//! Single-sphere protocols against Hertz's closed forms, and the nonlocal law's limit point
//! in a closing cube (physics.md 4.4, 5.2).

use grainpress_contact::NonlocalForm;
use grainpress_core::Real;
use grainpress_law_hertz::Hertz;
use grainpress_law_nonlocal::Nonlocal;
use grainpress_loading::plates::{Enclosure, run};
use grainpress_model::SystemConfig;
use grainpress_solver::{LinearSolvers, Newton};

fn cfg() -> SystemConfig {
    let tolerance = grainpress_model::Tolerance {
        relative: 1e-12,
        absolute: 1e-15,
    };
    SystemConfig {
        neighbour_margin: 0.5,
        tolerance,
        ..Default::default()
    }
}

#[test]
fn hertz_plates_box_and_stacked_pair_follow_closed_forms() {
    let nu: Real = 0.35;
    let nh_plane = 4.0 / 3.0 / (1.0 - nu * nu);
    let nh_pair = 4.0 / 3.0 / (2.0 * (1.0 - nu * nu)) * 0.5f64.sqrt();
    for enc in [Enclosure::TwoPlates, Enclosure::Box, Enclosure::StackedPair] {
        let res = run(
            Box::new(Hertz),
            nu,
            enc,
            0.1,
            10,
            cfg(),
            &Newton::default(),
            &mut LinearSolvers::default(),
        );
        assert!(res.stopped.is_none());
        assert_eq!(res.records.len(), 10);
        for r in &res.records {
            let d = r.d_over_r;
            let expect = match enc {
                // Each plate moves by d; three contacts in series share the approach 2 d.
                Enclosure::StackedPair => (2.0 * d
                    / (2.0 * nh_plane.powf(-2.0 / 3.0) + nh_pair.powf(-2.0 / 3.0)))
                .powf(1.5),
                _ => nh_plane * d.powf(1.5),
            };
            assert!(
                (r.force_over_er2 - expect).abs() <= 1e-9 * expect,
                "{enc:?} d {d}: {} vs {expect}",
                r.force_over_er2
            );
        }
    }
}

#[test]
fn nonlocal_sphere_in_a_closing_cube_loses_its_equilibrium() {
    // physics.md 4.4: no equilibrium beyond about d/R = 0.15 for nu = 0.45.
    let law = Box::new(Nonlocal::new(NonlocalForm::SelfTerm, 1.0));
    let res = run(
        law,
        0.45,
        Enclosure::Box,
        0.3,
        30,
        cfg(),
        &Newton::default(),
        &mut LinearSolvers::default(),
    );
    let (d_stop, _status) = res.stopped.expect("the law must lose its solution");
    let last = res
        .records
        .last()
        .expect("some increments converge")
        .d_over_r;
    assert!((0.1..0.2).contains(&last), "last converged d/R {last}");
    assert!(d_stop > last && d_stop < 0.2, "stopped at {d_stop}");
    // Forces grow monotonically up to the limit point.
    assert!(
        res.records
            .windows(2)
            .all(|w| w[1].force_over_er2 > w[0].force_over_er2)
    );
}
