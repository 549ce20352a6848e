//! Inertial relaxation (FIRE), run before Newton.
//!
//! Below and near jamming the bed is floppy: the Jacobian has zero and near-zero modes, the
//! damped Newton step is dominated by them and must be cut to the trust region as a whole,
//! and a load step costs hundreds of factorisations. FIRE (the fast inertial relaxation
//! engine of Bitzek et al., Phys. Rev. Lett. 97 (2006) 170201) minimises the same energy
//! with damped dynamics that only ever need the forces: it reaches the tolerance of most
//! load steps by itself, jammed or not, at the cost of a force evaluation per iteration,
//! and hands the others, with the large rearrangements done, to Newton. Each particle's
//! mass is the summed normal stiffness of its contacts, so one time unit is about a period
//! of its stiffest vibration whatever the load.
//!
//! A law that couples all contacts of a particle has no energy, but FIRE needs none: its
//! forces act on the overlaps raised by the gammas, which follow the contact forces at every
//! iteration through the weights of (2b) ([`crate::nonlocal::GammaWeights`]), retaken with
//! an exact update at every convergence check.

use grainpress_contact::{ContactLaw, NormalForce, hertz_form_force};
use grainpress_core::parallel::both;
use grainpress_core::{Real, Vec3};
use serde::{Deserialize, Serialize};

use crate::contacts::{Contact, ContactList, Halves, Other};
use crate::nonlocal::GammaWeights;
use crate::pairwise::shift_of;
use crate::scene::Scene;

/// Settings of the relaxation run before each Newton solve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RelaxConfig {
    /// Largest number of FIRE iterations per solve (0 disables relaxation).
    pub max_iterations: usize,
    /// Newton takes over once the error has not fallen below `min_reduction` times its
    /// value `window` iterations earlier (the relaxation has stopped paying).
    pub window: usize,
    /// See `window`.
    pub min_reduction: Real,
    /// FIRE hands over to Newton when the largest force imbalance is at most this fraction
    /// of the mean contact force. 0, the default, relaxes to the tolerance: Newton then
    /// finishes only the solves where FIRE stalls (at the jamming onset) or spends its
    /// iterations. From a balanced network Newton converges quadratically, in 1-5
    /// iterations, but each of them assembles and factorises the stiffness, and on a jammed
    /// bed that costs more than the FIRE iterations that take the imbalance from 1e-5 of the
    /// mean contact force (the old default) down to the tolerance (ARCHITECTURE.md, "FIRE to
    /// the tolerance"). In a floppy bed the forces vanish instead of balancing (the ratio
    /// stays of order one), and FIRE relaxes it to the tolerance whatever this is.
    pub handover: Real,
    /// When FIRE stalls while the largest imbalance is still above this fraction of the mean
    /// contact force (a network far from balance, as at the jamming onset, where Newton's
    /// steps only make it worse), it restarts from rest instead of handing over, until
    /// `max_iterations`. Under a per-particle law the same level decides whether Newton
    /// first solves the positions with the gammas held (above it) or the coupled equations
    /// at once (below).
    pub restart_ratio: Real,
    /// Whether Newton follows a relaxation that spent its iterations with the bed still far
    /// from balance (its largest imbalance above `restart_ratio` of the mean contact force).
    /// True, the default, always hands an unconverged bed to Newton. False ends such a solve
    /// unconverged in the state FIRE left, without a Newton iteration, and gives Newton its
    /// iterations only for a bed left nearer balance, where they converge in a few: on the
    /// 40,000-sphere beds past the jamming onset each Newton iteration from far off takes
    /// 7-15 s and almost nothing off the error (docs/results/reference-study.md, "The
    /// budget to FIRE" and "Newton only near balance"). Not the default because in a strict
    /// run Newton from far off is what finishes a stalled onset step (the default scene
    /// stops at step 57 without it). Pairwise laws only: a per-particle law's solve starts
    /// there with Newton on the positions at held gammas, part of how it moves on, so a
    /// system of such a law warns and ignores it (`SystemConfig::conflict`).
    pub newton_far: bool,
}

impl Default for RelaxConfig {
    fn default() -> Self {
        Self {
            max_iterations: 50_000,
            window: 2_000,
            min_reduction: 1.0,
            handover: 0.0,
            restart_ratio: 1e-3,
            newton_far: true,
        }
    }
}

/// Iterations between two progress reports in the log (info level, with the load step).
const PROGRESS_EVERY: usize = 10_000;

/// Iterations between two evaluations of the convergence measure.
pub(crate) const CHECK_EVERY: usize = 10;

/// Iterations between two checks for a law that couples all contacts of a particle. Each
/// check also moves the gammas to the right-hand side of (2b); between checks they lag the
/// positions, and a lag of 10 iterations (several periods of the stiffest vibration) feeds
/// the motion back out of phase: measured on 500 spheres to rho 1, the relaxation then
/// diverges at rho 0.81, while every 3 iterations completes all 125 steps without a cut.
pub(crate) const COUPLED_CHECK_EVERY: usize = 3;

// FIRE parameters of Bitzek et al. (2006), with the time step in units of sqrt(m/k) of each
// particle. With m the summed contact stiffness, explicit integration is stable below about
// 1.4; measured on the 1,000-sphere default scene: DT_MAX 0.5 takes 40.9 s, 1.0 20.3 s, 1.4
// 19.8 s, and 2.0 diverges (the run stops at step 63).
const DT_START: Real = 0.1;
const DT_MAX: Real = 1.0;
const N_MIN: usize = 5;
const F_INC: Real = 1.1;
const F_DEC: Real = 0.5;
const ALPHA_START: Real = 0.1;
const F_ALPHA: Real = 0.99;

/// The solver's view of a relaxation state (centres, gammas, gamma weights): the convergence
/// measure, the largest imbalance over the mean contact force, and the energy if the law has
/// one.
pub(crate) type Measure<'a> =
    dyn FnMut(&[Vec3], &mut [Real], &mut GammaWeights) -> (Real, Real, Option<Real>) + 'a;

/// Whether the check after `iterations` reports progress in the log (it then takes the
/// solver's full measure, with the energy): the first of the regular checks, every
/// `check_every` iterations, in each `PROGRESS_EVERY` iterations. `check_every` need not
/// divide `PROGRESS_EVERY`: a coupled relaxation checks every 3 iterations, and reports at
/// 10,002, 20,001, 30,000 and so on (it used to report only at multiples of 30,000, past the
/// budget of a bounded step). Where it divides, the reports fall on the multiples of
/// `PROGRESS_EVERY`, as before.
fn reports_progress(iterations: usize, check_every: usize) -> bool {
    iterations.is_multiple_of(check_every) && iterations % PROGRESS_EVERY < check_every
}

/// FIRE's state, kept across neighbour-list rebuilds within one solve.
#[derive(Clone, Debug)]
pub(crate) struct Fire {
    velocity: Vec<Vec3>,
    force: Vec<Vec3>,
    stiffness: Vec<Real>,
    /// Normal force of each candidate contact (per-particle laws).
    contact_force: Vec<Real>,
    dt: Real,
    alpha: Real,
    positive: usize,
    /// Iterations made.
    pub iterations: usize,
    /// Iterations where the power turned negative and the velocities were zeroed.
    pub uphill: usize,
    /// Restarts from rest after a window without progress.
    pub restarts: usize,
    /// The convergence measure at each check.
    pub errors: Vec<Real>,
    /// The energy at the last check, for a law that has one (a stalled relaxation whose
    /// energy still falls is rearranging the bed; one whose energy is flat is not).
    energy: Option<Real>,
    /// Index in `errors` where the current progress window opened (the last restart).
    window_start: usize,
    /// `force` and `stiffness` hold the forces at the current positions (a check took them),
    /// and the next iteration starts from them instead of evaluating them again.
    fresh: bool,
}

/// Why a relaxation run stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Stop {
    /// The error reached the hand-over level.
    Converged,
    /// No progress over the window, or the iteration budget spent: Newton's turn.
    Stalled,
    /// The particles moved far enough for the neighbour list to go stale: rebuild, resume.
    Stale,
    /// The forces or positions are no longer finite (a run-away law): stop, and leave the
    /// report to Newton, whose first evaluation sees the same.
    NonFinite,
    /// The run's time budget ran out.
    TimeLimit,
}

impl Fire {
    pub(crate) fn new(n: usize) -> Self {
        Self {
            velocity: vec![Vec3::zeros(); n],
            force: vec![Vec3::zeros(); n],
            stiffness: vec![0.0; n],
            contact_force: Vec::new(),
            dt: DT_START,
            alpha: ALPHA_START,
            positive: 0,
            iterations: 0,
            uphill: 0,
            restarts: 0,
            errors: Vec::new(),
            energy: None,
            window_start: 0,
            fresh: false,
        }
    }

    /// Iterates on `centers` (in place) until [`Stop`]. `error(centers)` is the solver's
    /// convergence measure, the largest imbalance over the mean contact force and the energy
    /// (if the law has one),
    /// `stale(centers)` tells when the list no longer covers the positions; no particle
    /// moves more than `trust` per iteration; the measure is taken every `check_every`
    /// iterations. `shift[c]`, if not empty, raises the overlap of candidate `c`: the gammas
    /// of a per-particle law, which `error` may update and which follow the forces through
    /// `weights` at every iteration (`error` retakes them; empty for a pairwise law). Past
    /// `deadline`, the next check stops.
    ///
    /// A pairwise problem (`weights` empty) can pass `accepted`, which gives the mean contact
    /// force and the accepted imbalance from the summed force and the count of the closed
    /// contacts (the tolerance of `error`): its checks then take the measure from the forces
    /// of the next iteration, evaluated at once and kept for it, instead of a residual of
    /// their own. `error` still takes it at the progress reports, for the energy.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn run(
        &mut self,
        scene: &Scene,
        law: &dyn ContactLaw,
        list: &ContactList,
        shift: &mut [Real],
        centers: &mut [Vec3],
        cfg: &RelaxConfig,
        trust: Real,
        check_every: usize,
        weights: &mut GammaWeights,
        error: &mut Measure<'_>,
        accepted: Option<&dyn Fn(Real, usize) -> (Real, Real)>,
        stale: &dyn Fn(&[Vec3]) -> bool,
        deadline: Option<std::time::Instant>,
    ) -> Stop {
        debug_assert!(accepted.is_none() || weights.is_empty());
        // Records the measure; returns whether FIRE is done and the imbalance ratio.
        let mut check =
            |fire: &mut Self, centers: &[Vec3], shift: &mut [Real], weights: &mut GammaWeights| {
                let (e, ratio, energy) = match accepted {
                    Some(accepted) if !reports_progress(fire.iterations, check_every) => {
                        let (force_sum, closed) = forces(
                            scene,
                            law,
                            list,
                            shift,
                            centers,
                            &mut fire.force,
                            &mut fire.stiffness,
                            None,
                        );
                        fire.fresh = true;
                        let largest = fire.force.iter().map(|f| f.norm()).fold(0.0, Real::max);
                        let (mean, tol) = accepted(force_sum, closed);
                        let ratio = if mean > 0.0 {
                            largest / mean
                        } else {
                            Real::INFINITY
                        };
                        (largest / tol, ratio, fire.energy)
                    }
                    _ => error(centers, shift, weights),
                };
                fire.errors.push(e);
                fire.energy = energy;
                (e <= 1.0 || ratio <= cfg.handover, ratio)
            };
        let window = (cfg.window / check_every).max(1);
        // A new list (or a first run): the forces are taken afresh.
        self.fresh = false;
        if check(self, centers, shift, weights).0 {
            return Stop::Converged;
        }
        loop {
            if self.iterations >= cfg.max_iterations {
                return Stop::Stalled;
            }
            self.step(scene, law, list, shift, weights, centers, trust);
            if self.iterations.is_multiple_of(check_every) {
                let (done, ratio) = check(self, centers, shift, weights);
                if done {
                    return Stop::Converged;
                }
                if !self.errors[self.errors.len() - 1].is_finite() {
                    return Stop::NonFinite;
                }
                let m = self.errors.len() - 1;
                let progressed = m < self.window_start + window
                    || self.errors[m] < cfg.min_reduction * self.errors[m - window];
                if reports_progress(self.iterations, check_every) {
                    // At the level of the run log: a step at the onset of a large bed takes
                    // hours, and this is its sign of progress.
                    tracing::info!(
                        iteration = self.iterations,
                        error = self.errors[m],
                        ratio,
                        energy = self.energy,
                        dt = self.dt,
                        uphill = self.uphill,
                        restarts = self.restarts,
                        "relaxation under way"
                    );
                }
                if !progressed && ratio > cfg.restart_ratio {
                    self.restart();
                } else if !progressed {
                    return Stop::Stalled;
                }
                if stale(centers) {
                    return Stop::Stale;
                }
                if deadline.is_some_and(|d| std::time::Instant::now() >= d) {
                    return Stop::TimeLimit;
                }
            }
        }
    }

    /// Starts the dynamics afresh from rest, with a fresh progress window.
    fn restart(&mut self) {
        self.restarts += 1;
        self.velocity.iter_mut().for_each(|v| *v = Vec3::zeros());
        self.dt = DT_START;
        self.alpha = ALPHA_START;
        self.positive = 0;
        self.window_start = self.errors.len() - 1;
    }

    /// One FIRE iteration: mix the velocity towards the force, or stop and restart when
    /// the power turns negative; then a semi-implicit Euler step.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        scene: &Scene,
        law: &dyn ContactLaw,
        list: &ContactList,
        shift: &mut [Real],
        weights: &GammaWeights,
        centers: &mut [Vec3],
        trust: Real,
    ) {
        let per_contact = !weights.is_empty();
        if per_contact {
            self.contact_force.resize(list.len(), 0.0);
        }
        if !std::mem::take(&mut self.fresh) {
            forces(
                scene,
                law,
                list,
                shift,
                centers,
                &mut self.force,
                &mut self.stiffness,
                per_contact.then_some(&mut self.contact_force[..]),
            );
        }
        if per_contact {
            weights.apply(&self.contact_force, shift);
        }
        self.iterations += 1;
        // The largest stiffness, the power and both norms in one pass over the particles
        // (each sum in particle order, as separate passes would take it); for a list in
        // halves, over the halves' particles at the same time, then added.
        let n = centers.len();
        let split = list.halves.map(|h| h.particle);
        let (force, stiffness) = (&self.force, &self.stiffness);
        let velocity = &self.velocity;
        let totals = |r: std::ops::Range<usize>| {
            let (mut kmax, mut power, mut vv, mut ff) = (0.0, 0.0, 0.0, 0.0);
            let particles = force[r.clone()].iter().zip(&velocity[r.clone()]);
            for ((f, v), &k) in particles.zip(&stiffness[r]) {
                kmax = Real::max(kmax, k);
                power += f.dot(v);
                vv += v.norm_squared();
                ff += f.norm_squared();
            }
            (kmax, power, vv, ff)
        };
        let (kmax, power, vv, ff) = match split {
            None => totals(0..n),
            Some(p) => {
                let (a, b) = both(|| totals(0..p), || totals(p..n));
                (Real::max(a.0, b.0), a.1 + b.1, a.2 + b.2, a.3 + b.3)
            }
        };
        if kmax == 0.0 {
            return;
        }
        // Particles without closed contacts feel no force; their mass only needs to be
        // positive.
        let kmin = 1e-6 * kmax;
        // The velocity mixed towards the force (kept and force factors), or stopped.
        let mixing = if power > 0.0 {
            let mix = self.alpha * vv.sqrt() / ff.sqrt().max(Real::MIN_POSITIVE);
            let keep = 1.0 - self.alpha;
            self.positive += 1;
            if self.positive > N_MIN {
                self.dt = (self.dt * F_INC).min(DT_MAX);
                self.alpha *= F_ALPHA;
            }
            Some((keep, mix))
        } else {
            self.uphill += 1;
            self.dt *= F_DEC;
            self.alpha = ALPHA_START;
            self.positive = 0;
            None
        };
        let dt = self.dt;
        // The mixing and the semi-implicit Euler step in one pass.
        let update = |x: &mut [Vec3], v: &mut [Vec3], f: &[Vec3], k: &[Real]| {
            for ((x, v), (f, k)) in x.iter_mut().zip(v).zip(f.iter().zip(k)) {
                *v = match mixing {
                    Some((keep, mix)) => *v * keep + f * mix,
                    None => Vec3::zeros(),
                };
                if *k == 0.0 {
                    // No closed contact: no force, and no coasting either (a rattler flying
                    // round its cage only makes the neighbour list go stale).
                    *v = Vec3::zeros();
                    continue;
                }
                *v += f * (dt / k.max(kmin));
                let mut dx = *v * dt;
                // The square root only for a move to cut (most are not): it is what the
                // loop would otherwise wait on.
                let len2 = dx.norm_squared();
                if len2 > trust * trust {
                    let len = len2.sqrt();
                    dx *= trust / len;
                    *v *= trust / len;
                }
                *x += dx;
            }
        };
        let (v, f, k) = (&mut self.velocity, &self.force, &self.stiffness);
        match split {
            None => update(centers, v, f, k),
            Some(p) => {
                let ((x0, x1), (v0, v1)) = (centers.split_at_mut(p), v.split_at_mut(p));
                let ((f0, f1), (k0, k1)) = (f.split_at(p), k.split_at(p));
                both(|| update(x0, v0, f0, k0), || update(x1, v1, f1, k1));
            }
        }
    }
}

/// Relaxation's force pass, the work of one FIRE iteration: the net contact force on each
/// particle of `scene` at `centers` under `law`, overlaps raised by `shift` (one per candidate
/// of `list`, or none), into `force`; the summed normal stiffness of its contacts into
/// `stiffness`; and, if asked, each candidate's normal force into `contact_force`. Returns
/// the summed normal force of the closed contacts and their count. Public for the benchmark
/// of the force loop (`cargo bench -p grainpress-model`).
#[allow(clippy::too_many_arguments)]
pub fn forces(
    scene: &Scene,
    law: &dyn ContactLaw,
    list: &ContactList,
    shift: &[Real],
    centers: &[Vec3],
    force: &mut [Vec3],
    stiffness: &mut [Real],
    mut contact_force: Option<&mut [Real]>,
) -> (Real, usize) {
    if let Some(p) = contact_force.as_deref_mut() {
        p.iter_mut().for_each(|p| *p = 0.0);
    }
    let pairs = Pairs {
        scene,
        law,
        list,
        shift,
        centers,
    };
    // A long list in two halves on two threads, the walls of each half's particles with it.
    if let Some(halves) = list.halves {
        return pairs.sum_in_halves(halves, force, stiffness, contact_force);
    }
    force.iter_mut().for_each(|f| *f = Vec3::zeros());
    stiffness.iter_mut().for_each(|k| *k = 0.0);
    let (mut force_sum, mut closed) = pairs.sum(force, stiffness, contact_force.as_deref_mut());
    pairs.add_walls(0..list.walls().len(), 0, force, stiffness, |k, f| {
        if let Some(p) = contact_force.as_deref_mut() {
            p[list.n_pairs + k] = f;
        }
        force_sum += f;
        closed += 1;
    });
    (force_sum, closed)
}

/// What the candidates' forces are taken from.
struct Pairs<'a> {
    scene: &'a Scene,
    law: &'a dyn ContactLaw,
    list: &'a ContactList,
    shift: &'a [Real],
    centers: &'a [Vec3],
}

/// Where a range of candidates sums its forces: on particle `p` below `split` into
/// `force[p - base]` and `stiffness[p - base]`, from `split` on into the spill arrays at
/// `p - split`; the normal force of candidate `c` (if asked) into `contact_force[c - first]`,
/// `first` the range's first candidate.
struct Sums<'a> {
    base: usize,
    split: usize,
    force: &'a mut [Vec3],
    stiffness: &'a mut [Real],
    spill_force: &'a mut [Vec3],
    spill_stiffness: &'a mut [Real],
    contact_force: Option<&'a mut [Real]>,
}

impl Pairs<'_> {
    /// [`forces`] in two halves at the same time: each half's particle-pair candidates into
    /// its own particles, and then the walls of the particles only it has touched; the first
    /// half's sums on the second half's particles (`spill`) are added after the second half's
    /// own, and then the walls of those particles. Every particle's sum, and the summed normal
    /// force (the pairs' halves, then the walls in their order), is added in the order of
    /// one pass.
    fn sum_in_halves(
        &self,
        halves: Halves,
        force: &mut [Vec3],
        stiffness: &mut [Real],
        contact_force: Option<&mut [Real]>,
    ) -> (Real, usize) {
        let (n, at, p) = (force.len(), halves.at, halves.particle);
        let n_pairs = self.list.n_pairs;
        // The wall candidates, sorted by particle: those of the first half's particles, of
        // the particles it spills into, and of the rest.
        let walls = self.list.walls();
        debug_assert!(
            walls.is_sorted_by_key(|c| c.i),
            "wall candidates sorted by particle"
        );
        let lo_end = walls.partition_point(|c| (c.i as usize) < p);
        let mid_end = walls.partition_point(|c| (c.i as usize) < halves.spill_end);
        let mut wall_force: Vec<Option<Real>> = vec![None; walls.len()];
        let (wall_lo, rest) = wall_force.split_at_mut(lo_end);
        let (wall_mid, wall_hi) = rest.split_at_mut(mid_end - lo_end);
        let (force_lo, force_hi) = force.split_at_mut(p);
        let (stiffness_lo, stiffness_hi) = stiffness.split_at_mut(p);
        let (contact_lo, contact_hi, mut contact_walls) = match contact_force {
            Some(c) => {
                let (pairs, walls) = c.split_at_mut(n_pairs);
                let (lo, hi) = pairs.split_at_mut(at);
                (Some(lo), Some(hi), Some(walls))
            }
            None => (None, None, None),
        };
        let spill = halves.spill_end - p;
        let (mut spill_force, mut spill_stiffness) = (vec![Vec3::zeros(); spill], vec![0.0; spill]);
        let (lo, hi) = both(
            || {
                force_lo.fill(Vec3::zeros());
                stiffness_lo.fill(0.0);
                let first = Sums {
                    base: 0,
                    split: p,
                    force: &mut *force_lo,
                    stiffness: &mut *stiffness_lo,
                    spill_force: &mut spill_force,
                    spill_stiffness: &mut spill_stiffness,
                    contact_force: contact_lo,
                };
                let total = self.sum_half(0..at, first);
                self.add_walls(0..lo_end, 0, force_lo, stiffness_lo, |k, f| {
                    wall_lo[k] = Some(f)
                });
                total
            },
            || {
                force_hi.fill(Vec3::zeros());
                stiffness_hi.fill(0.0);
                let second = Sums {
                    base: p,
                    split: n,
                    force: &mut *force_hi,
                    stiffness: &mut *stiffness_hi,
                    spill_force: &mut [],
                    spill_stiffness: &mut [],
                    contact_force: contact_hi,
                };
                let total = self.sum_half(at..n_pairs, second);
                let note = |k: usize, f| wall_hi[k - mid_end] = Some(f);
                self.add_walls(mid_end..walls.len(), p, force_hi, stiffness_hi, note);
                total
            },
        );
        for (q, (f, k)) in spill_force.iter().zip(&spill_stiffness).enumerate() {
            force[p + q] += f;
            stiffness[p + q] += k;
        }
        self.add_walls(lo_end..mid_end, 0, force, stiffness, |k, f| {
            wall_mid[k - lo_end] = Some(f)
        });
        let (mut force_sum, mut closed) = (lo.0 + hi.0, lo.1 + hi.1);
        for (k, f) in wall_force.iter().enumerate() {
            if let Some(f) = *f {
                if let Some(c) = contact_walls.as_deref_mut() {
                    c[k] = f;
                }
                force_sum += f;
                closed += 1;
            }
        }
        (force_sum, closed)
    }

    /// Particle-wall candidate `ci` (record `c`) if it is closed: its particle, the force on
    /// it and the normal force.
    #[inline(always)]
    fn wall(&self, ci: usize, c: &Contact) -> Option<(usize, Vec3, NormalForce)> {
        let i = c.i as usize;
        let xi = self.centers[i];
        let Other::Wall(w) = c.other else {
            unreachable!("walls come after the particle pairs")
        };
        let wall = &self.scene.walls[w as usize];
        let h = self.scene.radii[i] - wall.signed_distance(&xi) + shift_of(self.shift, ci);
        if h <= 0.0 {
            return None;
        }
        let nf = self.law.normal_force(&c.pair, h);
        Some((i, wall.normal_at(&xi) * nf.force, nf))
    }

    /// Adds the forces of the closed wall candidates `range` (indices into the list's walls)
    /// to their particles, `force[i - base]` and `stiffness[i - base]`, in the list's order,
    /// and hands each one's index and normal force to `closed`.
    fn add_walls(
        &self,
        range: std::ops::Range<usize>,
        base: usize,
        force: &mut [Vec3],
        stiffness: &mut [Real],
        mut closed: impl FnMut(usize, Real),
    ) {
        let walls = &self.list.walls()[range.clone()];
        for (k, c) in range.zip(walls) {
            if let Some((i, f, nf)) = self.wall(self.list.n_pairs + k, c) {
                closed(k, nf.force);
                force[i - base] += f;
                stiffness[i - base] += nf.stiffness;
            }
        }
    }

    /// The candidate `ci` if it is closed: its particles, the force on the first and the
    /// normal force. Most candidates are open, and are rejected on the squared distance
    /// without a square root or a look at the contact record. `form` is the list's Hertz
    /// coefficients, if any.
    #[inline(always)]
    fn closed(
        &self,
        ci: usize,
        form: Option<&[Real]>,
    ) -> Option<(usize, usize, Vec3, NormalForce)> {
        let (i, j, reach) = self.list.reach[ci];
        let (i, j) = (i as usize, j as usize);
        let d = self.centers[i] - self.centers[j];
        let dist2 = d.norm_squared();
        let s = shift_of(self.shift, ci);
        if dist2 > closing_bound(reach, s) {
            return None;
        }
        let dist = dist2.sqrt();
        let h = reach - dist + s;
        if h <= 0.0 || dist == 0.0 {
            return None;
        }
        // A law of Hertz's form from the list's coefficients, without a call through the
        // trait object or a read of the contact record; any other through the record.
        let nf = match form {
            Some(form) => hertz_form_force(form[ci], h),
            None => self.law.normal_force(&self.list.contacts()[ci].pair, h),
        };
        Some((i, j, d * (nf.force / dist), nf))
    }

    /// The Hertz coefficients of the list, if it has them.
    fn form(&self) -> Option<&[Real]> {
        (!self.list.hertz_form.is_empty()).then_some(&self.list.hertz_form[..])
    }

    /// Adds the forces of all particle-pair candidates in one pass; returns the summed
    /// normal force of the closed ones and their count.
    fn sum(
        &self,
        force: &mut [Vec3],
        stiffness: &mut [Real],
        mut contact_force: Option<&mut [Real]>,
    ) -> (Real, usize) {
        let form = self.form();
        if form.is_some() && self.list.n_pairs >= BLOCKS_FROM {
            let all = Sums {
                base: 0,
                split: force.len(),
                force,
                stiffness,
                spill_force: &mut [],
                spill_stiffness: &mut [],
                contact_force,
            };
            return self.sum_half(0..self.list.n_pairs, all);
        }
        // A short list, in a loop kept to what it needs: a branch it adds costs the
        // processor's prediction of the candidates' distances (the halves' loop, which tells
        // the spill apart, measured 10-40 % slower on 5,040 and 10,260 candidates).
        let (mut force_sum, mut closed) = (0.0, 0);
        for ci in 0..self.list.n_pairs {
            let Some((i, j, f, nf)) = self.closed(ci, form) else {
                continue;
            };
            if let Some(p) = contact_force.as_deref_mut() {
                p[ci] = nf.force;
            }
            force_sum += nf.force;
            closed += 1;
            force[i] += f;
            force[j] -= f;
            stiffness[i] += nf.stiffness;
            stiffness[j] += nf.stiffness;
        }
        (force_sum, closed)
    }

    /// [`Pairs::sum`] of the candidates `range` (one half, or all) into `out`. A law of
    /// Hertz's form on a list of [`BLOCKS_FROM`] candidates or more goes by blocks
    /// ([`Pairs::sum_blocks`]), on the widest vector instructions the processor has; a
    /// shorter list, or another law, one candidate at a time.
    fn sum_half(&self, range: std::ops::Range<usize>, mut out: Sums<'_>) -> (Real, usize) {
        let mut total = Total {
            force_sum: 0.0,
            closed: 0,
            first: range.start,
        };
        match self.form() {
            Some(form) if self.list.n_pairs >= BLOCKS_FROM => pulp::Arch::new().dispatch(
                #[inline(always)]
                || self.sum_blocks(range, form, &mut out, &mut total),
            ),
            form => {
                for ci in range {
                    if let Some((i, j, f, nf)) = self.closed(ci, form) {
                        out.add(&mut total, ci, i, j, f, nf);
                    }
                }
            }
        }
        (total.force_sum, total.closed)
    }

    /// The candidates `range` of a law of Hertz's form (coefficients `form`), [`BLOCK`] at
    /// a time: the candidates near enough to be closed are kept ([`Pairs::keep_near`]),
    /// their forces computed in one loop without branches ([`Block::evaluate`]: its square
    /// roots and divisions are what a candidate costs, and in a loop over arrays they take
    /// two or four contacts per instruction), and only then the closed ones' forces added
    /// to their particles. Each contact's arithmetic and the order of the sums are those of
    /// one candidate at a time, so the results are the same bits on every processor.
    #[inline(always)]
    fn sum_blocks(
        &self,
        range: std::ops::Range<usize>,
        form: &[Real],
        out: &mut Sums<'_>,
        total: &mut Total,
    ) {
        let mut block = Block::default();
        let mut at = range.start;
        while at < range.end {
            let end = (at + BLOCK).min(range.end);
            self.keep_near(at..end, form, &mut block);
            block.evaluate();
            for k in 0..block.len {
                let (h, dist) = (block.h[k], block.dist[k]);
                if h <= 0.0 || dist == 0.0 {
                    continue;
                }
                let ci = block.ci[k];
                let (i, j, _) = self.list.reach[ci];
                let (i, j) = (i as usize, j as usize);
                let d = self.centers[i] - self.centers[j];
                let nf = NormalForce {
                    force: block.force[k],
                    stiffness: block.stiffness[k],
                };
                out.add(total, ci, i, j, d * block.per_metre[k], nf);
            }
            at = end;
        }
    }

    /// Fills `block` with the candidates of `range` (at most [`BLOCK`]) whose squared
    /// distance is within [`closing_bound`], and what their forces are computed from.
    /// Every candidate is written and only the kept ones advance the count: a branch here
    /// would be mispredicted about as often as not.
    #[inline(always)]
    #[expect(
        clippy::neg_cmp_op_on_partial_ord,
        reason = "a NaN distance is kept, as the test one candidate at a time keeps it"
    )]
    fn keep_near(&self, range: std::ops::Range<usize>, form: &[Real], block: &mut Block) {
        let mut n = 0;
        for ci in range {
            let (i, j, reach) = self.list.reach[ci];
            let d = self.centers[i as usize] - self.centers[j as usize];
            let dist2 = d.norm_squared();
            let s = shift_of(self.shift, ci);
            block.ci[n] = ci;
            block.dist2[n] = dist2;
            block.reach[n] = reach;
            block.shift[n] = s;
            block.coefficient[n] = form[ci];
            n += usize::from(!(dist2 > closing_bound(reach, s)));
        }
        block.len = n;
    }
}

/// The square of a distance a little above the closing distance `reach + s`, so that the
/// exact test after it (`h <= 0`, the same arithmetic as the contact record's) decides every
/// contact it lets through.
#[inline(always)]
fn closing_bound(reach: Real, s: Real) -> Real {
    let bound = (reach + s).max(0.0) * (1.0 + 1e-12);
    bound * bound
}

/// Candidates the relaxation's force loop takes at a time ([`Pairs::sum_blocks`]); 32 and 256
/// measured the same.
const BLOCK: usize = 64;

/// The list length from which a law of Hertz's form is summed by blocks. One candidate at a
/// time, the branch on each candidate's distance is predicted well on a short list, whose
/// pattern of open and closed pairs the processor learns from one pass to the next, and
/// badly on a long one; by blocks it costs the same per candidate at any length. Measured
/// (the force loop alone, jittered face-centred beds, half the candidates closed, one
/// thread, ns per candidate one at a time against by blocks): 7.5 against 9.1 on 5,040
/// candidates, 8.0 against 9.0 on 10,260, 10.3 against 9.1 on 15,906, 14.0 against 9.2 on
/// 28,220 and 15.1 against 9.3 on 228,930.
const BLOCKS_FROM: usize = 12_000;

/// The candidates of one block near enough to be closed: what their forces are computed
/// from and, after [`Block::evaluate`], their distances, overlaps and forces, in separate
/// arrays so that the evaluation is a loop over arrays.
struct Block {
    len: usize,
    ci: [usize; BLOCK],
    dist2: [Real; BLOCK],
    reach: [Real; BLOCK],
    /// The shift of the overlap (the nonlocal gammas; zero for Hertz).
    shift: [Real; BLOCK],
    /// The Hertz coefficient.
    coefficient: [Real; BLOCK],
    dist: [Real; BLOCK],
    h: [Real; BLOCK],
    force: [Real; BLOCK],
    stiffness: [Real; BLOCK],
    /// The force over the distance: the force vector is the centres' difference times it.
    per_metre: [Real; BLOCK],
}

impl Default for Block {
    fn default() -> Self {
        Block {
            len: 0,
            ci: [0; BLOCK],
            dist2: [0.0; BLOCK],
            reach: [0.0; BLOCK],
            shift: [0.0; BLOCK],
            coefficient: [0.0; BLOCK],
            dist: [0.0; BLOCK],
            h: [0.0; BLOCK],
            force: [0.0; BLOCK],
            stiffness: [0.0; BLOCK],
            per_metre: [0.0; BLOCK],
        }
    }
}

impl Block {
    /// Distance, overlap, force and stiffness ([`hertz_form_force`]) of every kept
    /// candidate, and its force over the distance. No branch: a candidate that turns out
    /// open (h <= 0) gets a zero force, one at zero distance a value never read.
    #[inline(always)]
    fn evaluate(&mut self) {
        for k in 0..self.len {
            let dist = self.dist2[k].sqrt();
            let h = self.reach[k] - dist + self.shift[k];
            let nf = hertz_form_force(self.coefficient[k], h);
            self.dist[k] = dist;
            self.h[k] = h;
            self.force[k] = nf.force;
            self.stiffness[k] = nf.stiffness;
            self.per_metre[k] = nf.force / dist;
        }
    }
}

/// What a pass over candidates sums besides the particles' forces: the closed contacts'
/// normal forces and their count; and the range's first candidate.
struct Total {
    force_sum: Real,
    closed: usize,
    first: usize,
}

impl Sums<'_> {
    /// Adds closed candidate `ci`'s force `f` on `i` (and `-f` on `j`) and its normal force.
    #[inline(always)]
    fn add(&mut self, total: &mut Total, ci: usize, i: usize, j: usize, f: Vec3, nf: NormalForce) {
        if let Some(p) = self.contact_force.as_deref_mut() {
            p[ci - total.first] = nf.force;
        }
        total.force_sum += nf.force;
        total.closed += 1;
        self.force[i - self.base] += f;
        self.stiffness[i - self.base] += nf.stiffness;
        if j < self.split {
            self.force[j - self.base] -= f;
            self.stiffness[j - self.base] += nf.stiffness;
        } else {
            self.spill_force[j - self.split] -= f;
            self.spill_stiffness[j - self.split] += nf.stiffness;
        }
    }
}

#[cfg(test)]
mod tests {
    use grainpress_core::Material;
    use grainpress_geom::{NeighbourSearch, Wall};
    use grainpress_law_hertz::Hertz;

    use super::*;

    /// One progress report in every `PROGRESS_EVERY` iterations, at a regular check, for
    /// any check cadence: a coupled relaxation (checks every 3) reports within a bounded
    /// step's 20,000 iterations, and the pairwise one (every 10) on the multiples, as before.
    #[test]
    fn progress_is_reported_once_per_window_whatever_the_check_cadence() {
        for every in [1, 3, 7, 10, COUPLED_CHECK_EVERY, CHECK_EVERY] {
            let reports: Vec<usize> = (1..3 * PROGRESS_EVERY + every)
                .filter(|&i| i.is_multiple_of(every) && reports_progress(i, every))
                .collect();
            assert_eq!(reports.len(), 3, "checks every {every}: {reports:?}");
            for (w, &i) in reports.iter().enumerate() {
                assert!(
                    (w + 1) * PROGRESS_EVERY <= i && i < (w + 1) * PROGRESS_EVERY + every,
                    "checks every {every}: report {w} at {i}"
                );
            }
        }
        assert_eq!(
            (1..=2 * PROGRESS_EVERY + 2)
                .filter(|&i| reports_progress(i, 3))
                .collect::<Vec<_>>(),
            [10_002, 20_001]
        );
        // A check off the cadence (the first after a list rebuild) never reports.
        assert!(!reports_progress(10_001, 3) && !reports_progress(10_005, 10));
        for i in (0..5 * PROGRESS_EVERY).step_by(10) {
            assert_eq!(
                reports_progress(i, 10),
                i.is_multiple_of(PROGRESS_EVERY),
                "{i}"
            );
        }
    }

    /// The force loop with every candidate read from its full record, as the residual reads
    /// it: the compact loop must give the same bits.
    fn forces_from_records(scene: &Scene, list: &ContactList, shift: &[Real]) -> Vec<Vec3> {
        let mut f = vec![Vec3::zeros(); scene.len()];
        for (ci, c) in list.contacts().iter().enumerate() {
            let i = c.i as usize;
            match c.other {
                Other::Particle(j) => {
                    let j = j as usize;
                    let d = scene.centers[i] - scene.centers[j];
                    let dist = d.norm();
                    let h = scene.radii[i] + scene.radii[j] - dist + shift_of(shift, ci);
                    if h > 0.0 {
                        let p = d * (Hertz.normal_force(&c.pair, h).force / dist);
                        f[i] += p;
                        f[j] -= p;
                    }
                }
                Other::Wall(w) => {
                    let wall = &scene.walls[w as usize];
                    let x = scene.centers[i];
                    let h = scene.radii[i] - wall.signed_distance(&x) + shift_of(shift, ci);
                    if h > 0.0 {
                        f[i] += wall.normal_at(&x) * Hertz.normal_force(&c.pair, h).force;
                    }
                }
            }
        }
        f
    }

    /// What [`forces`] gives for `list` under Hertz at the scene's centres: the forces, the
    /// stiffnesses, each candidate's normal force, and the closed ones' summed force and count.
    fn all_forces(
        scene: &Scene,
        list: &ContactList,
        shift: &[Real],
    ) -> (Vec<Vec3>, Vec<Real>, Vec<Real>, (Real, usize)) {
        let n = scene.len();
        let (mut f, mut k, mut p) = (vec![Vec3::zeros(); n], vec![0.0; n], vec![0.0; list.len()]);
        let sums = forces(
            scene,
            &Hertz,
            list,
            shift,
            &scene.centers,
            &mut f,
            &mut k,
            Some(&mut p),
        );
        (f, k, p, sums)
    }

    /// A jittered face-centred cubic bed on a floor, every sphere touching or near its
    /// twelve neighbours: a list long enough to be split.
    fn lattice_bed(cells: [usize; 3]) -> Scene {
        let r = 1.25e-4;
        let mut seed = 12345u64;
        let mut jitter = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            0.01 * r * ((seed >> 11) as Real / (1u64 << 53) as Real - 0.5)
        };
        let a = 2.0 * r * Real::sqrt(2.0) * 0.999;
        let mut centers = Vec::new();
        for z in 0..cells[2] {
            for y in 0..cells[1] {
                for x in 0..cells[0] {
                    for b in [
                        [0.0, 0.0, 0.0],
                        [0.5, 0.5, 0.0],
                        [0.5, 0.0, 0.5],
                        [0.0, 0.5, 0.5],
                    ] {
                        centers.push(Vec3::new(
                            (x as Real + b[0]) * a + jitter(),
                            (y as Real + b[1]) * a + jitter(),
                            (z as Real + b[2]) * a + r + jitter(),
                        ));
                    }
                }
            }
        }
        let n = centers.len();
        let mat = Material {
            young_modulus: 7e9,
            poisson_ratio: 0.35,
        };
        Scene {
            materials: vec![mat; n],
            centers,
            radii: vec![r; n],
            walls: vec![Wall::plane("floor", Vec3::zeros(), Vec3::z())],
        }
    }

    #[test]
    fn a_list_in_two_halves_sums_as_one_pass_and_the_same_on_one_thread_as_on_two() {
        let mut scene = lattice_bed([9, 9, 16]);
        // Walls touching particles of both halves and of the spill: a side plane through
        // every layer and a lid on the top one, each just overlapping some spheres.
        let r = 1.25e-4;
        let top = scene.centers.iter().map(|c| c.z).fold(0.0, Real::max);
        scene.walls.push(Wall::plane(
            "side",
            Vec3::new(-0.999 * r, 0.0, 0.0),
            Vec3::x(),
        ));
        scene.walls.push(Wall::plane(
            "lid",
            Vec3::new(0.0, 0.0, top + 0.999 * r),
            -Vec3::z(),
        ));
        let mut list = ContactList::build(&scene, &mut NeighbourSearch::new(), 0.15 * r);
        list.take_hertz_form(&Hertz);
        let halves = list
            .halves
            .expect("a list of more than 20,000 pairs is split");
        assert!(halves.spill_end > halves.particle, "{halves:?}");
        let groups = [
            0..halves.particle,
            halves.particle..halves.spill_end,
            halves.spill_end..scene.len(),
        ];
        let (_, _, p, _) = all_forces(&scene, &list, &[]);
        for g in &groups {
            let closed = (list.n_pairs..list.len())
                .filter(|&ci| {
                    g.contains(&(list.walls()[ci - list.n_pairs].i as usize)) && p[ci] > 0.0
                })
                .count();
            assert!(closed > 0, "closed wall contacts on the particles {g:?}");
        }
        let mut whole = list.clone();
        whole.halves = None;
        let eval = |list: &ContactList| all_forces(&scene, list, &[]);
        let one_thread = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let two_threads = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let split = two_threads.install(|| eval(&list));
        assert_eq!(
            split,
            one_thread.install(|| eval(&list)),
            "one thread against two"
        );
        let (f, k, p, (force_sum, closed)) = one_thread.install(|| eval(&whole));
        // Each candidate's force is the same; a particle's sums are the same bits unless
        // both halves add to it, and the same to round-off there.
        assert_eq!((&split.2, split.3.1), (&p, closed));
        assert!((split.3.0 - force_sum).abs() <= 1e-12 * force_sum);
        let spilled = halves.particle..halves.spill_end;
        let mut rounded = 0;
        for q in 0..scene.len() {
            if spilled.contains(&q) {
                assert!((split.0[q] - f[q]).norm() <= 1e-12 * f[q].norm().max(k[q] * 1e-9));
                assert!((split.1[q] - k[q]).abs() <= 1e-12 * k[q]);
                rounded += usize::from(split.0[q] != f[q] || split.1[q] != k[q]);
            } else {
                assert_eq!((split.0[q], split.1[q]), (f[q], k[q]), "particle {q}");
            }
        }
        // The round-off does show in the spill, so the comparison there is not vacuous.
        assert!(rounded > 0);
        // A particle's walls come after all its pair forces, the spill's too: the split sums
        // are those of the same list without walls plus each closed wall's force in the
        // list's order, bit for bit on every particle.
        let mut bare = scene.clone();
        bare.walls.clear();
        let mut bare_list = ContactList::build(&bare, &mut NeighbourSearch::new(), 0.15 * r);
        bare_list.take_hertz_form(&Hertz);
        assert_eq!(bare_list.halves, list.halves);
        let (mut want_f, mut want_k, ..) =
            two_threads.install(|| all_forces(&bare, &bare_list, &[]));
        for c in list.walls() {
            let (i, Other::Wall(w)) = (c.i as usize, c.other) else {
                unreachable!()
            };
            let (wall, x) = (&scene.walls[w as usize], scene.centers[i]);
            let h = scene.radii[i] - wall.signed_distance(&x);
            if h > 0.0 {
                let nf = Hertz.normal_force(&c.pair, h);
                want_f[i] += wall.normal_at(&x) * nf.force;
                want_k[i] += nf.stiffness;
            }
        }
        assert_eq!((&split.0, &split.1), (&want_f, &want_k));
    }

    #[test]
    fn by_blocks_the_force_loop_gives_the_bits_of_one_candidate_at_a_time() {
        // Long lists, summed by blocks under the Hertz form, against the same lists without
        // it, summed one candidate at a time through the contact records: in one pass and in
        // halves, every block full but the last, about as many candidates open as closed
        // (each overlap raised or lowered by its own shift, so that no run of blocks is all
        // of one kind), and without shifts.
        for (cells, halves) in [([6, 6, 21], false), ([9, 9, 16], true)] {
            let scene = lattice_bed(cells);
            let plain = ContactList::build(&scene, &mut NeighbourSearch::new(), 0.15 * 1.25e-4);
            assert!(plain.n_pairs >= BLOCKS_FROM && !plain.n_pairs.is_multiple_of(BLOCK));
            assert_eq!(plain.halves.is_some(), halves);
            let mut formed = plain.clone();
            formed.take_hertz_form(&Hertz);
            let mixed: Vec<Real> = (0..plain.len())
                .map(|c| 2e-6 * ((c * 7919 % 13) as Real - 6.0) / 6.0)
                .collect();
            for shift in [mixed, vec![]] {
                let by_blocks = all_forces(&scene, &formed, &shift);
                assert_eq!(by_blocks, all_forces(&scene, &plain, &shift));
                let closed = by_blocks.3.1;
                if !shift.is_empty() {
                    let open = plain.len() - closed;
                    assert!(
                        open > plain.len() / 5 && closed > plain.len() / 5,
                        "{open} open"
                    );
                }
            }
        }
    }

    #[test]
    fn the_force_loop_matches_the_contact_records_with_and_without_the_hertz_form() {
        let mat = Material {
            young_modulus: 7e9,
            poisson_ratio: 0.35,
        };
        // A chain of spheres, two pairs overlapping and one at a gap inside the margin, a pair
        // exactly touching (h = 0, no force), and a floor under all of them.
        let radii = [1.0e-4, 1.3e-4, 0.9e-4, 1.1e-4];
        let gaps = [-2e-6, -5e-7, 3e-6];
        let mut centers = vec![Vec3::new(0.0, 0.0, 0.99e-4)];
        for k in 0..gaps.len() {
            let (y, z) = (1e-6 * k as Real, radii[k + 1] - 1e-6);
            let (dy, dz) = (y - centers[k].y, z - centers[k].z);
            let reach = radii[k] + radii[k + 1] + gaps[k];
            let x = centers[k].x + (reach * reach - dy * dy - dz * dz).sqrt();
            centers.push(Vec3::new(x, y, z));
        }
        // Two equal spheres at exactly the sum of their radii: h = 0 in floating point too.
        let r = 1.2e-4;
        let mut radii = radii.to_vec();
        radii.extend([r, r]);
        centers.extend([Vec3::new(0.0, 1e-3, r), Vec3::new(r + r, 1e-3, r)]);
        let scene = Scene {
            materials: vec![mat; radii.len()],
            centers,
            radii,
            walls: vec![Wall::plane("floor", Vec3::zeros(), Vec3::z())],
        };
        let list = ContactList::build(&scene, &mut NeighbourSearch::new(), 1e-5);
        assert_eq!(list.reach.len(), list.n_pairs);
        for (&(i, j, r), c) in list.reach.iter().zip(list.contacts()) {
            assert_eq!((Other::Particle(j), i), (c.other, c.i));
            assert_eq!(r, scene.radii[i as usize] + scene.radii[j as usize]);
        }
        // The same list with the law's Hertz coefficients: the loop then takes the force
        // from them, and must give the same bits again.
        let mut formed = list.clone();
        formed.take_hertz_form(&Hertz);
        assert_eq!(formed.hertz_form.len(), list.n_pairs);
        let n = scene.len();
        for (list, shift) in [&list, &formed].into_iter().flat_map(|list| {
            [
                vec![],
                vec![1e-7; list.len()],
                vec![4e-6; list.len()],
                vec![-4e-6; list.len()],
            ]
            .map(|shift| (list, shift))
        }) {
            let (mut f, mut k) = (vec![Vec3::zeros(); n], vec![0.0; n]);
            let mut per_contact = vec![0.0; list.len()];
            let c = Some(&mut per_contact[..]);
            let (force_sum, closed) = forces(
                &scene,
                &Hertz,
                list,
                &shift,
                &scene.centers,
                &mut f,
                &mut k,
                c,
            );
            let want = forces_from_records(&scene, list, &shift);
            assert_eq!(f, want, "shift {:?}", shift.first());
            // The totals a check takes its tolerance from: every closed contact, walls too.
            let loaded: Vec<Real> = per_contact.iter().copied().filter(|p| *p > 0.0).collect();
            assert_eq!(closed, loaded.len(), "shift {:?}", shift.first());
            assert_eq!(force_sum, loaded.iter().sum::<Real>());
            if shift.is_empty() {
                // Only the two overlapping pairs carry force, not the touching one nor the
                // one at a gap.
                let closed = per_contact[..list.n_pairs].iter().filter(|p| **p > 0.0);
                assert_eq!((list.n_pairs, closed.count()), (4, 2));
            }
        }
    }
}
