//! End-to-end die compactions through the driver library: a small deposited bed compacted
//! past jamming, every step checked against the acceptance criteria, and the exact checks of
//! physics.md 3.3 and 4 on continuations of its jammed state.
//!
//! The comparisons start from the jammed bed written by a first run (`final.csv`): below
//! jamming the equilibrium is any overlap-free arrangement, so two runs that differ only by
//! round-off may rearrange differently there; a jammed bed has a unique equilibrium (up to
//! rattlers, which carry no force).

use std::path::{Path, PathBuf};

use grainpress_driver::config::{RunConfig, parse};
use grainpress_driver::run::{RunResult, run};

/// Die radius of the test bed: the small die scaled to 300 spheres, 1.842 mm (300/2000)^(1/3).
const DIE_RADIUS: f64 = 9.791e-4;

fn run_text(text: &str, out: &Path) -> RunResult {
    let cfg: RunConfig = parse(text, "test config").expect("valid config");
    let res = run(&cfg, "test config", out, out, Default::default()).expect("run");
    for f in [
        "steps.csv",
        "summary.json",
        "final.csv",
        "contacts.csv",
        "distributions.csv",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    res
}

/// Deposits 300 spheres and compacts them with Hertz to rho 0.7 in 20 steps (the bed jams on
/// the way); returns the run and the folder holding its final.csv.
fn jammed_bed() -> (RunResult, tempfile::TempDir) {
    let dir = tempfile::tempdir().expect("temp dir");
    let text = format!(
        r#"
[packing]
count = 300
die_radius = {DIE_RADIUS}
seed = 7
radius = {{ distribution = "monodisperse", value = 1.25e-4 }}

[material]
young_modulus = 7.0e9
poisson_ratio = 0.35

[law.hertz]

[protocol.die]
steps = 20
rho_end = 0.7
"#
    );
    let res = run_text(&text, dir.path());
    (res, dir)
}

/// Continues from `bed` (a final.csv) with `law`, `nu`, `steps` steps to `rho_end`.
fn continue_from(bed: &Path, law: &str, nu: f64, steps: usize, rho_end: f64) -> RunResult {
    let dir = tempfile::tempdir().expect("temp dir");
    let file: PathBuf = bed.join("final.csv");
    let text = format!(
        r#"
packing = {{ file = "{}", die_radius = {DIE_RADIUS} }}

[material]
young_modulus = 7.0e9
poisson_ratio = {nu}

{law}

[protocol.die]
steps = {steps}
rho_end = {rho_end}
"#,
        file.display()
    );
    run_text(&text, dir.path())
}

/// Steps whose punch carries a load far above round-off (newtons).
const LOADED_N: f64 = 1e-3;

#[test]
fn hertz_die_run_converges_every_step_with_punch_equal_to_bottom() {
    let (res, _dir) = jammed_bed();
    assert_eq!(res.summary.steps_done, 20, "{:?}", res.summary.stopped);
    assert!(res.rows.iter().all(|r| r.converged));
    let jammed: Vec<_> = res
        .rows
        .iter()
        .filter(|r| r.punch_force_n > LOADED_N)
        .collect();
    assert!(jammed.len() >= 3, "the bed should jam before rho 0.7");
    for r in jammed {
        assert!(
            r.max_imbalance_rel <= 1e-8,
            "step {}: imbalance {}",
            r.step,
            r.max_imbalance_rel
        );
        assert!(
            r.punch_bottom_mismatch_rel <= 1e-6,
            "step {}: punch {} bottom {}",
            r.step,
            r.punch_force_n,
            r.bottom_force_n
        );
        assert!(
            r.z_nonrattler > 4.0,
            "step {}: Z' = {}",
            r.step,
            r.z_nonrattler
        );
    }
    let last = res.rows.last().unwrap();
    assert!((last.rho - 0.7).abs() < 1e-12);
    assert!(last.die_wall_pressure_pa > 0.0);
}

/// physics.md 3.3: a monodisperse Hertz bed has the same equilibrium at any nu; forces scale
/// with E/(1 - nu^2), pressures by 1.10031 from nu = 0.35 to 0.45.
#[test]
fn hertz_is_independent_of_poisson_ratio_up_to_the_modulus_factor() {
    let (_, bed) = jammed_bed();
    let a = continue_from(bed.path(), "[law.hertz]", 0.35, 5, 0.75);
    let b = continue_from(bed.path(), "[law.hertz]", 0.45, 5, 0.75);
    let ratio = (1.0 - 0.35f64.powi(2)) / (1.0 - 0.45f64.powi(2));
    assert!((ratio - 1.10031).abs() < 1e-5);
    assert_eq!(a.rows.len(), b.rows.len());
    let mut compared = 0;
    for (x, y) in a.rows.iter().zip(&b.rows) {
        assert_eq!(x.n_contacts_pp, y.n_contacts_pp, "step {}", x.step);
        assert_eq!(x.z_nonrattler, y.z_nonrattler, "step {}", x.step);
        if x.punch_force_n > LOADED_N {
            let r = y.punch_pressure_pa / x.punch_pressure_pa;
            assert!((r / ratio - 1.0).abs() < 1e-6, "step {}: ratio {r}", x.step);
            let w = y.die_wall_pressure_pa / x.die_wall_pressure_pa;
            assert!(
                (w / ratio - 1.0).abs() < 1e-6,
                "step {}: die-wall ratio {w}",
                x.step
            );
            compared += 1;
        }
    }
    assert!(compared >= 4);
}

/// The nonlocal law with its nonlocal terms scaled to zero is Hertz (physics.md 2).
/// (The same check on a boxed cell passes in crates/model/tests/nonlocal.rs.)
#[test]
fn nonlocal_at_zero_scale_reproduces_hertz_on_a_die_run() {
    let (_, bed) = jammed_bed();
    let h = continue_from(bed.path(), "[law.hertz]", 0.35, 3, 0.72);
    let n = continue_from(bed.path(), "[law.nonlocal]\nscale = 0.0", 0.35, 3, 0.72);
    assert_eq!(h.rows.len(), n.rows.len());
    let mut compared = 0;
    for (x, y) in h.rows.iter().zip(&n.rows) {
        assert_eq!(x.n_contacts_pp, y.n_contacts_pp, "step {}", x.step);
        if x.punch_force_n > LOADED_N {
            // Both are balanced to the relative tolerance (1e-8 of the mean contact force),
            // by relaxations that check their balance in different ways (the nonlocal one
            // through its coupled residual): equal to that tolerance, not bit for bit.
            let d = (x.punch_force_n - y.punch_force_n).abs() / x.punch_force_n;
            assert!(d < 1e-8, "step {}: relative difference {d}", x.step);
            compared += 1;
        }
    }
    assert!(compared >= 2);
}

/// Newton with conjugate gradients (block-Jacobi, inexact steps) reaches the equilibrium
/// Newton with Cholesky reaches, to the force tolerance.
#[test]
fn conjugate_gradients_reach_the_equilibrium_of_cholesky() {
    let (_, bed) = jammed_bed();
    // FIRE hands over, so that Newton has steps to solve.
    let law = "[law.hertz]\n[solver.relax]\nhandover = 1e-5";
    let direct = continue_from(bed.path(), law, 0.35, 5, 0.75);
    let cg = continue_from(
        bed.path(),
        &format!("{law}\n[solver]\nlinear = \"cg\""),
        0.35,
        5,
        0.75,
    );
    assert!(cg.linear_solver.contains("CG"), "{}", cg.linear_solver);
    assert!(
        cg.linear.iterations > 0 && cg.linear.unconverged == 0,
        "{:?}",
        cg.linear
    );
    assert_same_equilibria(&direct, &cg);
}

/// Newton with the Cholesky factor reused across its iterations as a CG preconditioner
/// (forced on a small bed, where `auto` factorises every time) reaches the equilibrium of
/// Newton with a factorisation per iteration, with fewer factorisations.
#[test]
fn a_reused_cholesky_factor_reaches_the_equilibrium_of_one_factorisation_per_iteration() {
    let (_, bed) = jammed_bed();
    // FIRE hands over early, so that Newton takes more than one iteration per step and the
    // factor has iterations to be reused in.
    let law = "[law.hertz]\n[solver.relax]\nhandover = 1e-3";
    let direct = continue_from(bed.path(), law, 0.35, 5, 0.75);
    let reused = continue_from(
        bed.path(),
        &format!("{law}\n[solver.reuse]\nmin_unknowns = 0"),
        0.35,
        5,
        0.75,
    );
    assert_eq!(direct.linear.reused, 0);
    assert!(
        reused.linear.reused > 0 && reused.linear.iterations > 0,
        "{:?}",
        reused.linear
    );
    assert!(
        reused.linear_solver.contains("reused"),
        "{}",
        reused.linear_solver
    );
    assert!(
        reused.linear.numeric < direct.linear.numeric,
        "{} against {} factorisations",
        reused.linear.numeric,
        direct.linear.numeric
    );
    assert_same_equilibria(&direct, &reused);
}

/// The nonlocal law's coupled Newton with GMRES (preconditioned by the Cholesky factor of the
/// position block, inexact steps) reaches the equilibrium of the coupled Newton with LU.
#[test]
fn gmres_reaches_the_nonlocal_equilibrium_of_lu() {
    let (_, bed) = jammed_bed();
    // FIRE hands over, so that the coupled Newton has steps to solve.
    let law = "[law.nonlocal]\n[solver.relax]\nhandover = 1e-5\n[solver]\nlinear =";
    let lu = continue_from(bed.path(), &format!("{law} \"lu\""), 0.35, 5, 0.75);
    let gmres = continue_from(bed.path(), &format!("{law} \"gmres\""), 0.35, 5, 0.75);
    assert!(
        lu.linear.numeric > 0 && lu.linear.iterations == 0,
        "{:?}",
        lu.linear
    );
    assert!(
        gmres.linear_solver.contains("GMRES"),
        "{}",
        gmres.linear_solver
    );
    assert!(
        gmres.linear.iterations > 0 && gmres.linear.unconverged == 0,
        "{:?}",
        gmres.linear
    );
    assert_same_equilibria(&lu, &gmres);
}

/// Every step of `other` converged to the contacts, Z and punch force (to 1e-7) of the same
/// step of `direct`, at least four of them loaded.
fn assert_same_equilibria(direct: &RunResult, other: &RunResult) {
    assert_eq!(direct.rows.len(), other.rows.len());
    let mut compared = 0;
    for (x, y) in direct.rows.iter().zip(&other.rows) {
        assert!(y.converged, "step {}", y.step);
        assert_eq!(x.n_contacts_pp, y.n_contacts_pp, "step {}", x.step);
        assert_eq!(x.z_nonrattler, y.z_nonrattler, "step {}", x.step);
        if x.punch_force_n > LOADED_N {
            assert!(y.max_imbalance_rel <= 1e-8, "step {}", y.step);
            let d = (x.punch_force_n - y.punch_force_n).abs() / x.punch_force_n;
            assert!(d < 1e-7, "step {}: relative difference {d}", x.step);
            compared += 1;
        }
    }
    assert!(compared >= 4);
}

/// A law pushed past its solution (the nonlocal terms scaled up fourfold, nu = 0.45) stops
/// the run with a divergence, keeps the last converged state and writes no non-finite value.
#[test]
fn a_run_away_nonlocal_law_stops_with_a_divergence_and_finite_outputs() {
    let (_, bed) = jammed_bed();
    let dir = tempfile::tempdir().expect("temp dir");
    let text = format!(
        r#"
packing = {{ file = "{}", die_radius = {DIE_RADIUS} }}

[material]
young_modulus = 7.0e9
poisson_ratio = 0.45

[law.nonlocal]
scale = 4.0

[protocol.die]
steps = 5
rho_end = 0.85
"#,
        bed.path().join("final.csv").display()
    );
    let res = run_text(&text, dir.path());
    let stop = res.summary.stopped.as_ref().expect("the run must stop");
    assert_eq!(stop.status, grainpress_solver::Status::Diverged, "{stop:?}");
    assert!(res.summary.steps_done < 5);
    assert_eq!(stop.particles.len(), 5);
    for f in ["steps.csv", "summary.json", "final.csv", "contacts.csv"] {
        let text = std::fs::read_to_string(dir.path().join(f)).unwrap();
        assert!(
            !text.to_ascii_lowercase().contains("nan") && !text.contains("inf,"),
            "{f} holds a non-finite value"
        );
    }
}
