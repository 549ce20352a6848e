//! Settling one sphere: vertical fall, then rolling by steepest descent until a stable rest.
//!
//! Everything is expressed for the centre `c` of the moving sphere (radius `r`): a frozen
//! sphere `k` is the ball of radius `rho_k = r + r_k` around `x_k`, the floor is the plane
//! `z = r`, the die is the cylinder of radius `R_d - r`. The centre stays outside every ball,
//! above the plane and inside the cylinder; the bodies it touches (gap below
//! [`TOL_CONTACT`] r) are its contacts, each with a unit normal `n` pointing towards `c`.
//!
//! **Motion.** Gravity is `-e_z`. The instantaneous motion is the steepest-descent direction
//! allowed by the contacts: the projection `d` of `-e_z` onto the cone `{d : d.n_i >= 0}`,
//! computed by enumerating active sets (at most three contacts; the multipliers are the
//! support reactions and must be >= 0). Its active set fixes the path:
//! - none (or the die wall alone, whose reaction is zero): vertical fall, to the first body;
//! - one sphere `j`: the great circle of `j` in the vertical plane through `c`, downwards,
//!   until another body is touched or the centre reaches the equator of `j` (its reaction
//!   vanishes and the sphere falls again);
//! - two spheres `j, k`: the circle on which both stay in contact, downwards, until a third
//!   body is touched or one reaction vanishes (that support is released; rolling goes on over
//!   the other one);
//! - a sphere and the die wall: the space curve where the sphere rolls down along the wall,
//!   followed numerically (predictor step, Newton projection on both constraints) until a
//!   body is touched or a reaction vanishes;
//! - three contacts with `d = 0`: `-e_z` lies in the cone of the normals, i.e. the vertical
//!   through the centre crosses the triangle of the contact points (wall contacts use their
//!   contact point): stable. Touching the floor is stable too.
//!
//! **Events.** Along a circle `c(t) = m + rho (u cos t + v sin t)` the squared distance to a
//! sphere centre and the height are sinusoids in `t`, so sphere and floor contacts are found
//! in closed form. The die wall on a circle, and every body along the sphere-wall curve, are
//! found by recursive bisection of chords with a rigorous bound: the curve deviates from a
//! chord by at most its sagitta, so a chord whose gap exceeds that bound cannot hide a
//! contact. Either way the sphere stops at the first contact, with a gap of at most 1e-13 r,
//! never a negative one beyond rounding: the bed is overlap-free by construction.
//!
//! **Robustness.** A support that has just been released is not re-activated by round-off
//! (the next active set is chosen without it when that is consistent); a body the path only
//! grazes (overlap below [`GRAZE`] r) is not an event; unstable equilibria (a centre exactly
//! above a support) are left in a fixed horizontal direction; and the number of events per
//! sphere is capped, the sphere being frozen where it is (overlap-free) and counted.

use std::f64::consts::TAU;

use grainpress_core::{Real, Vec3};
use grainpress_geom::{Body, FrozenSpheres};

/// A body is a contact when its gap is below this fraction of the moving radius.
pub(crate) const TOL_CONTACT: Real = 1e-10;
/// A path that would overlap a body by less than this fraction of the radius only grazes it.
pub(crate) const GRAZE: Real = 1e-12;
/// Recursive chord bisection stops at chords shorter than this fraction of the radius.
const LEN_TOL: Real = 1e-13;
/// Tolerance on multipliers and on `d . n` in the active-set search.
const EPS_DIR: Real = 1e-12;
/// Looser tolerance on `d . n` for the support released by the previous event.
const EPS_RELEASED: Real = 1e-9;
/// Below this length of `d` the sphere is in equilibrium.
const EPS_STILL: Real = 1e-9;
/// Step cap of one sphere-wall rolling path.
const MAX_WALL_STEPS: usize = 20_000;

/// A body that can support the moving sphere (the floor ends the motion).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Support {
    /// A frozen sphere.
    Sphere(u32),
    /// The die wall.
    Die,
}

#[derive(Clone, Copy, Debug)]
struct Contact {
    body: Support,
    n: Vec3,
}

/// How a sphere came to rest.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Rest {
    /// On the floor.
    Floor,
    /// On three (or more) supports; `wall` if the die wall is one of them.
    Supports {
        /// Whether the die wall is a support.
        wall: bool,
    },
    /// The event cap was reached.
    Capped,
    /// No descent direction and no valid support set (degenerate contact set).
    Stuck,
}

/// Result of settling one sphere.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Settled {
    pub center: Vec3,
    pub rest: Rest,
    pub events: usize,
    pub perturbed: usize,
}

/// End of one path.
enum Step {
    /// Stopped at a new contact or at the release of a support.
    Moved { c: Vec3, released: Option<Support> },
    /// Reached the floor.
    Floor(Vec3),
}

/// A circle `m + rho (u cos t + v sin t)`.
#[derive(Clone, Copy, Debug)]
struct Circle {
    m: Vec3,
    rho: Real,
    u: Vec3,
    v: Vec3,
}

impl Circle {
    fn at(&self, t: Real) -> Vec3 {
        let (s, c) = t.sin_cos();
        self.m + (self.u * c + self.v * s) * self.rho
    }

    /// Largest distance between the arc over `[ta, tb]` and its chord (the sagitta).
    fn sagitta(&self, ta: Real, tb: Real) -> Real {
        let h = 0.25 * (tb - ta);
        2.0 * self.rho * h.sin().powi(2)
    }
}

/// The moving-sphere solver, with buffers reused from one sphere to the next.
pub(crate) struct Roller {
    die_radius: Real,
    max_events: usize,
    near: Vec<u32>,
    cand: Vec<u32>,
    contacts: Vec<Contact>,
    /// Number of degenerate sphere-wall paths cut short (diagnostic).
    pub(crate) degenerate_paths: usize,
}

/// Per-sphere constants.
#[derive(Clone, Copy)]
struct Moving {
    r: Real,
    /// Radius of the cylinder the centre stays in.
    rc: Real,
    tol: Real,
}

impl Roller {
    pub(crate) fn new(die_radius: Real, max_events: usize) -> Self {
        Self {
            die_radius,
            max_events,
            near: Vec::new(),
            cand: Vec::new(),
            contacts: Vec::new(),
            degenerate_paths: 0,
        }
    }

    /// Drops a sphere of radius `r` at `(x, y)` above the bed and lets it settle.
    pub(crate) fn settle(&mut self, frozen: &FrozenSpheres, x: Real, y: Real, r: Real) -> Settled {
        let mv = Moving {
            r,
            rc: self.die_radius - r,
            tol: TOL_CONTACT * r,
        };
        let top = if frozen.is_empty() {
            0.0
        } else {
            frozen.top().max(0.0)
        };
        let mut c = Vec3::new(x, y, top + 1.5 * r);
        let mut released: Option<Support> = None;
        let mut perturbed = 0;
        for events in 0..self.max_events {
            let on_floor = self.find_contacts(frozen, &mv, &c);
            if on_floor {
                return Settled {
                    center: c,
                    rest: Rest::Floor,
                    events,
                    perturbed,
                };
            }
            let Some((active, mut d)) = project(&self.contacts, released) else {
                return Settled {
                    center: c,
                    rest: Rest::Stuck,
                    events,
                    perturbed,
                };
            };
            let bodies: Vec<Support> = active.iter().map(|&i| self.contacts[i].body).collect();
            if d.norm() < EPS_STILL {
                if bodies.len() >= 3 {
                    let wall = bodies.contains(&Support::Die);
                    return Settled {
                        center: c,
                        rest: Rest::Supports { wall },
                        events,
                        perturbed,
                    };
                }
                // Unstable equilibrium (centre right above a support): leave it along a fixed
                // horizontal direction, projected on the tangent of the active constraints.
                match nudge(
                    &active
                        .iter()
                        .map(|&i| self.contacts[i].n)
                        .collect::<Vec<_>>(),
                ) {
                    Some(dir) => d = dir,
                    None => {
                        return Settled {
                            center: c,
                            rest: Rest::Stuck,
                            events,
                            perturbed,
                        };
                    }
                }
                perturbed += 1;
            }
            let step = match bodies.as_slice() {
                [] | [Support::Die] => self.fall(frozen, &mv, &c),
                [Support::Sphere(j)] => self.roll_one(frozen, &mv, &c, *j, &d),
                [Support::Sphere(j), Support::Sphere(k)] => {
                    self.roll_two(frozen, &mv, &c, *j, *k, &d)
                }
                [Support::Sphere(j), Support::Die] | [Support::Die, Support::Sphere(j)] => {
                    self.roll_wall(frozen, &mv, &c, *j, &d)
                }
                _ => {
                    return Settled {
                        center: c,
                        rest: Rest::Stuck,
                        events,
                        perturbed,
                    };
                }
            };
            match step {
                Step::Floor(p) => {
                    return Settled {
                        center: p,
                        rest: Rest::Floor,
                        events: events + 1,
                        perturbed,
                    };
                }
                Step::Moved {
                    c: p,
                    released: rel,
                } => {
                    c = p;
                    released = rel;
                }
            }
        }
        Settled {
            center: c,
            rest: Rest::Capped,
            events: self.max_events,
            perturbed,
        }
    }

    /// Fills `self.contacts`; returns whether the sphere touches the floor.
    fn find_contacts(&mut self, frozen: &FrozenSpheres, mv: &Moving, c: &Vec3) -> bool {
        self.contacts.clear();
        self.near.clear();
        frozen.spheres_within(c, mv.r + mv.tol, &mut self.near);
        let (xs, rs) = (frozen.centers(), frozen.radii());
        for &k in &self.near {
            let e = c - xs[k as usize];
            let dist = e.norm();
            if dist - mv.r - rs[k as usize] < mv.tol {
                self.contacts.push(Contact {
                    body: Support::Sphere(k),
                    n: e / dist,
                });
            }
        }
        let rho = c.x.hypot(c.y);
        if mv.rc - rho < mv.tol && rho > 0.0 {
            self.contacts.push(Contact {
                body: Support::Die,
                n: Vec3::new(-c.x, -c.y, 0.0) / rho,
            });
        }
        c.z - mv.r < mv.tol
    }

    /// Vertical fall to the first body.
    fn fall(&self, frozen: &FrozenSpheres, mv: &Moving, c: &Vec3) -> Step {
        let down = -Vec3::z();
        match frozen.first_hit(c, mv.r, &down, (c.z - mv.r).max(0.0)) {
            Some(hit) => {
                let p = c + down * hit.distance;
                match hit.body {
                    Body::Sphere(_) => Step::Moved {
                        c: p,
                        released: None,
                    },
                    Body::Wall(_) => Step::Floor(Vec3::new(p.x, p.y, mv.r)),
                }
            }
            None => Step::Floor(Vec3::new(c.x, c.y, mv.r)),
        }
    }

    /// Rolling over one sphere `j` along the great circle down the gradient.
    fn roll_one(
        &mut self,
        frozen: &FrozenSpheres,
        mv: &Moving,
        c: &Vec3,
        j: u32,
        d: &Vec3,
    ) -> Step {
        let xj = frozen.centers()[j as usize];
        let rho = mv.r + frozen.radii()[j as usize];
        let u = (c - xj).normalize();
        let v = (d - u * d.dot(&u)).normalize();
        let circle = Circle { m: xj, rho, u, v };
        // The reaction of j is n_z: it vanishes at the equator of j.
        let t_end = u.z.max(0.0).atan2(-v.z);
        self.cand.clear();
        frozen.spheres_within(&xj, rho + mv.r + mv.tol, &mut self.cand);
        let skip = [j, j];
        match self.first_event_on_circle(frozen, mv, &circle, t_end, &skip, c) {
            Some((t, floor)) => finish(&circle, t, floor, mv),
            None => Step::Moved {
                c: circle.at(t_end),
                released: Some(Support::Sphere(j)),
            },
        }
    }

    /// Rolling over two spheres `j, k` along their common circle.
    fn roll_two(
        &mut self,
        frozen: &FrozenSpheres,
        mv: &Moving,
        c: &Vec3,
        j: u32,
        k: u32,
        d: &Vec3,
    ) -> Step {
        let (xj, xk) = (frozen.centers()[j as usize], frozen.centers()[k as usize]);
        let rj = mv.r + frozen.radii()[j as usize];
        let rk = mv.r + frozen.radii()[k as usize];
        let axis = xk - xj;
        let len = axis.norm();
        let w = axis / len;
        let a = (len * len + rj * rj - rk * rk) / (2.0 * len);
        let rho = (rj * rj - a * a).max(0.0).sqrt();
        let m = xj + w * a;
        let e = c - m;
        let u = (e - w * e.dot(&w)).normalize();
        let mut v = w.cross(&u);
        if v.dot(d) < 0.0 {
            v = -v;
        }
        let circle = Circle { m, rho, u, v };
        // Lowest point of the circle ahead.
        let t_low = {
            let t = (v.z.atan2(u.z) + std::f64::consts::PI).rem_euclid(TAU);
            if t <= 0.0 { TAU } else { t }
        };
        // Reactions along the circle; each is linear in the height, hence monotone on
        // [0, t_low]: bisection finds where the first one vanishes.
        let reactions = |t: Real| -> (Real, Real) {
            let p = circle.at(t);
            let nj = (p - xj) / rj;
            let nk = (p - xk) / rk;
            let gg = nj.dot(&nk);
            let den = 1.0 - gg * gg;
            ((nj.z - gg * nk.z) / den, (nk.z - gg * nj.z) / den)
        };
        let (lj, lk) = reactions(t_low);
        let mut t_end = t_low;
        let mut released = None;
        for (which, low_value) in [(0, lj), (1, lk)] {
            if low_value > 0.0 {
                continue;
            }
            let pick = |t: Real| {
                if which == 0 {
                    reactions(t).0
                } else {
                    reactions(t).1
                }
            };
            let (mut lo, mut hi) = (0.0, t_low);
            if pick(0.0) <= 0.0 {
                hi = 0.0;
            }
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if mid <= lo || mid >= hi {
                    break;
                }
                if pick(mid) > 0.0 { lo = mid } else { hi = mid }
            }
            if hi < t_end {
                t_end = hi;
                released = Some(Support::Sphere(if which == 0 { j } else { k }));
            }
        }
        self.cand.clear();
        frozen.spheres_within(&m, rho + mv.r + mv.tol, &mut self.cand);
        let skip = [j, k];
        match self.first_event_on_circle(frozen, mv, &circle, t_end, &skip, c) {
            Some((t, floor)) => finish(&circle, t, floor, mv),
            None => Step::Moved {
                c: circle.at(t_end),
                released,
            },
        }
    }

    /// First contact along `circle` over `[0, t_end]` with the candidate spheres (except
    /// `skip`), the floor and the die wall. Returns the parameter and whether it is the floor.
    fn first_event_on_circle(
        &self,
        frozen: &FrozenSpheres,
        mv: &Moving,
        circle: &Circle,
        t_end: Real,
        skip: &[u32; 2],
        c0: &Vec3,
    ) -> Option<(Real, bool)> {
        let (xs, rs) = (frozen.centers(), frozen.radii());
        let mut best: Option<(Real, bool)> = None;
        let mut limit = t_end;
        let rho = circle.rho;
        for &k in &self.cand {
            if k == skip[0] || k == skip[1] {
                continue;
            }
            let xk = xs[k as usize];
            let rk = mv.r + rs[k as usize];
            let e = circle.m - xk;
            // |c(t) - x_k|^2 - rk^2 = K + A cos t + B sin t
            let kk = e.norm_squared() + rho * rho - rk * rk;
            let aa = 2.0 * rho * e.dot(&circle.u);
            let bb = 2.0 * rho * e.dot(&circle.v);
            let graze = 2.0 * rk * GRAZE * mv.r;
            let touch = 2.0 * rk * mv.tol;
            if let Some(t) = first_entry(kk, aa, bb, limit, graze, touch)
                && best.is_none_or(|(bt, _)| t < bt)
            {
                best = Some((t, false));
                limit = t;
            }
        }
        // Floor: c_z(t) - r.
        let kk = circle.m.z - mv.r;
        if let Some(t) = first_entry(
            kk,
            rho * circle.u.z,
            rho * circle.v.z,
            limit,
            GRAZE * mv.r,
            mv.tol,
        ) && best.is_none_or(|(bt, _)| t <= bt)
        {
            best = Some((t, true));
            limit = t;
        }
        // Die wall: chord bisection, only when the circle can come near it.
        let m_rho = circle.m.x.hypot(circle.m.y);
        if m_rho + rho > mv.rc - mv.tol {
            let touching = mv.rc - c0.x.hypot(c0.y) < mv.tol;
            if let Some(t) = die_on_circle(circle, limit, mv, touching)
                && best.is_none_or(|(bt, _)| t < bt)
            {
                best = Some((t, false));
            }
        }
        best
    }

    /// Rolling over sphere `j` while touching the die wall.
    fn roll_wall(
        &mut self,
        frozen: &FrozenSpheres,
        mv: &Moving,
        c0: &Vec3,
        j: u32,
        d: &Vec3,
    ) -> Step {
        let xj = frozen.centers()[j as usize];
        let rj = mv.r + frozen.radii()[j as usize];
        let curve = WallCurve { xj, rj, rc: mv.rc };
        let Some(mut c) = curve.project(c0) else {
            self.degenerate_paths += 1;
            return Step::Moved {
                c: *c0,
                released: None,
            };
        };
        self.cand.clear();
        frozen.spheres_within(&xj, rj + mv.r + mv.tol, &mut self.cand);
        self.cand.retain(|&k| k != j);
        let (xs, rs) = (frozen.centers(), frozen.radii());
        let gap = |p: &Vec3, k: u32| (p - xs[k as usize]).norm() - mv.r - rs[k as usize];
        let touching0: Vec<bool> = self.cand.iter().map(|&k| gap(&c, k) < mv.tol).collect();
        let Some(mut tau) = curve.tangent(&c) else {
            self.degenerate_paths += 1;
            return Step::Moved { c, released: None };
        };
        if tau.dot(d) < 0.0 {
            tau = -tau;
        }
        for step in 0..MAX_WALL_STEPS {
            let sa = curve.sin_angle(&c);
            if sa < 1e-6 {
                self.degenerate_paths += 1;
                return Step::Moved { c, released: None };
            }
            let kappa0 = (1.0 / rj + 1.0 / mv.rc) / sa;
            let h = (0.02 * rj).min(0.05 / kappa0);
            let Some(c1) = curve.project(&(c + tau * h)) else {
                self.degenerate_paths += 1;
                return Step::Moved { c, released: None };
            };
            let Some(mut tau1) = curve.tangent(&c1) else {
                self.degenerate_paths += 1;
                return Step::Moved { c, released: None };
            };
            if tau1.dot(&tau) < 0.0 {
                tau1 = -tau1;
            }
            let sa1 = curve.sin_angle(&c1);
            let kappa = 1.5 * (1.0 / rj + 1.0 / mv.rc) / sa.min(sa1).max(1e-6);
            // End of the path in this step: a reaction vanishes or the curve stops descending.
            let (e1, _) = curve.end_value(&c1, &tau1);
            let (seg_end, ended) = if e1 <= 0.0 {
                (curve.bisect_end(&c, &tau, &c1), true)
            } else {
                (c1, false)
            };
            // First contact on [c, seg_end].
            let mut best: Option<(Vec3, bool)> = None;
            let mut best_dist = Real::INFINITY;
            let mut offer = |p: Vec3, floor: bool, best: &mut Option<(Vec3, bool)>| {
                let dist = (p - c).norm();
                if dist < best_dist {
                    best_dist = dist;
                    *best = Some((p, floor));
                }
            };
            for (idx, &k) in self.cand.iter().enumerate() {
                let xk = xs[k as usize];
                let rk = mv.r + rs[k as usize];
                let lb = |a: &Vec3, b: &Vec3| segment_distance(&xk, a, b) - rk;
                let mut start = c;
                if step == 0 && touching0[idx] {
                    // Touching at the start, moving away at rate sigma (arc length) with the
                    // gap's second derivative below kappa + 1/rk: clear up to sigma / B.
                    let sigma = tau.dot(&(c - xk).normalize());
                    let skip = sigma / (kappa + 2.0 / rk);
                    if sigma <= 0.0 {
                        offer(c, false, &mut best);
                        continue;
                    }
                    if skip >= (seg_end - c).norm() {
                        continue;
                    }
                    match curve.project(&(c + tau * skip)) {
                        Some(p) => start = p,
                        None => continue,
                    }
                }
                if let Some(p) = curve.first_uncertified(&start, &seg_end, kappa, &lb, mv.r, 0) {
                    offer(
                        if step == 0 && touching0[idx] && p == start {
                            c
                        } else {
                            p
                        },
                        false,
                        &mut best,
                    );
                }
            }
            let lb_floor = |a: &Vec3, b: &Vec3| a.z.min(b.z) - mv.r;
            if let Some(p) = curve.first_uncertified(&c, &seg_end, kappa, &lb_floor, mv.r, 0) {
                offer(p, true, &mut best);
            }
            if let Some((p, floor)) = best {
                return if floor {
                    Step::Floor(Vec3::new(p.x, p.y, p.z.max(mv.r)))
                } else {
                    Step::Moved {
                        c: p,
                        released: None,
                    }
                };
            }
            if ended {
                let (_, which) = curve.end_value(&seg_end, &tau1);
                let released = match which {
                    EndReason::SphereReaction => Some(Support::Sphere(j)),
                    EndReason::WallReaction => Some(Support::Die),
                    EndReason::Lowest => None,
                };
                return Step::Moved {
                    c: seg_end,
                    released,
                };
            }
            c = c1;
            tau = tau1;
        }
        self.degenerate_paths += 1;
        Step::Moved { c, released: None }
    }
}

/// Ends a circle path at parameter `t`.
fn finish(circle: &Circle, t: Real, floor: bool, mv: &Moving) -> Step {
    let p = circle.at(t);
    if floor {
        Step::Floor(Vec3::new(p.x, p.y, p.z.max(mv.r)))
    } else {
        Step::Moved {
            c: p,
            released: None,
        }
    }
}

/// First `t` in `[0, t_max]` where `f(t) = k + a cos t + b sin t` becomes negative.
///
/// `graze`: an excursion below zero shallower than this is ignored. `touch`: `|f(0)|` below
/// this means the body touches now; it then blocks only if the motion goes into it.
fn first_entry(k: Real, a: Real, b: Real, t_max: Real, graze: Real, touch: Real) -> Option<Real> {
    let m = a.hypot(b);
    if k - m >= -graze {
        return None;
    }
    let f0 = k + a;
    if f0 < -touch {
        return Some(0.0);
    }
    if f0 <= touch && b < 0.0 {
        return Some(0.0);
    }
    let q = -k / m;
    if q >= 1.0 {
        return Some(0.0);
    }
    let t_in = (b.atan2(a) + q.acos()).rem_euclid(TAU);
    (t_in <= t_max).then_some(t_in)
}

/// First contact with the die wall along `circle` over `[0, t_max]`.
///
/// When the sphere touches the wall at the start (and the active-set choice says it moves
/// away), the gap grows at rate `sigma = rho v . n` and its second derivative is at most
/// `B = rho + rho^2 / rc`, so the gap is positive on `(0, 2 sigma / B)`: the search starts at
/// `sigma / B`, where the gap is at least `sigma^2 / 2B`.
fn die_on_circle(circle: &Circle, t_max: Real, mv: &Moving, touching: bool) -> Option<Real> {
    if t_max <= 0.0 {
        return None;
    }
    let lb = |a: &Vec3, b: &Vec3| mv.rc - a.x.hypot(a.y).max(b.x.hypot(b.y));
    let mut t0 = 0.0;
    if touching {
        let c0 = circle.at(0.0);
        let rho0 = c0.x.hypot(c0.y);
        let inward = Vec3::new(-c0.x / rho0, -c0.y / rho0, 0.0);
        let sigma = circle.rho * circle.v.dot(&inward);
        let bound = circle.rho + circle.rho * circle.rho / (0.5 * mv.rc);
        if sigma <= 0.0 {
            return Some(0.0);
        }
        t0 = sigma / bound;
        if t0 >= t_max {
            return None;
        }
    }
    let pieces = (((t_max - t0) / 0.05).ceil() as usize).max(1);
    let dt = (t_max - t0) / pieces as Real;
    let mut ta = t0;
    let mut ca = circle.at(t0);
    for i in 0..pieces {
        let tb = if i + 1 == pieces {
            t_max
        } else {
            t0 + (i + 1) as Real * dt
        };
        let cb = circle.at(tb);
        if let Some(t) = first_uncertified_on_circle(circle, ta, tb, &ca, &cb, &lb, mv.r, 0) {
            return Some(if t <= t0 { 0.0 } else { t });
        }
        ta = tb;
        ca = cb;
    }
    None
}

/// Leftmost parameter of `[ta, tb]` where the gap bound `lb` minus the sagitta is not
/// positive, to a chord length of `LEN_TOL * r`.
#[allow(clippy::too_many_arguments)]
fn first_uncertified_on_circle(
    circle: &Circle,
    ta: Real,
    tb: Real,
    ca: &Vec3,
    cb: &Vec3,
    lb: &dyn Fn(&Vec3, &Vec3) -> Real,
    r: Real,
    depth: u32,
) -> Option<Real> {
    if lb(ca, cb) - circle.sagitta(ta, tb) > 0.0 {
        return None;
    }
    if depth >= 80 || (tb - ta) * circle.rho < LEN_TOL * r {
        return Some(ta);
    }
    let tm = 0.5 * (ta + tb);
    let cm = circle.at(tm);
    first_uncertified_on_circle(circle, ta, tm, ca, &cm, lb, r, depth + 1)
        .or_else(|| first_uncertified_on_circle(circle, tm, tb, &cm, cb, lb, r, depth + 1))
}

/// Distance from `x` to the segment `[a, b]`.
fn segment_distance(x: &Vec3, a: &Vec3, b: &Vec3) -> Real {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let t = if l2 > 0.0 {
        ((x - a).dot(&ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - x).norm()
}

/// Why a sphere-wall path ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum EndReason {
    SphereReaction,
    WallReaction,
    Lowest,
}

/// The curve on which the centre touches both the ball `(xj, rj)` and the cylinder `rc`.
struct WallCurve {
    xj: Vec3,
    rj: Real,
    rc: Real,
}

impl WallCurve {
    fn normals(&self, p: &Vec3) -> (Vec3, Vec3) {
        let nj = (p - self.xj).normalize();
        let rho = p.x.hypot(p.y);
        (nj, Vec3::new(-p.x / rho, -p.y / rho, 0.0))
    }

    fn sin_angle(&self, p: &Vec3) -> Real {
        let (nj, nw) = self.normals(p);
        nj.cross(&nw).norm()
    }

    fn tangent(&self, p: &Vec3) -> Option<Vec3> {
        let (nj, nw) = self.normals(p);
        let t = nj.cross(&nw);
        let n = t.norm();
        (n > 1e-9).then(|| t / n)
    }

    /// Newton projection of `p` on both constraints (minimum-norm corrections).
    fn project(&self, p: &Vec3) -> Option<Vec3> {
        let mut q = *p;
        let scale = self.rc.max(self.rj);
        for _ in 0..30 {
            let e = q - self.xj;
            let dist = e.norm();
            let rho = q.x.hypot(q.y);
            if dist == 0.0 || rho == 0.0 {
                return None;
            }
            let g1 = dist - self.rj;
            let g2 = rho - self.rc;
            let n1 = e / dist;
            let n2 = Vec3::new(q.x / rho, q.y / rho, 0.0);
            let gg = n1.dot(&n2);
            let den = 1.0 - gg * gg;
            if den < 1e-12 {
                return None;
            }
            let l1 = (g1 - gg * g2) / den;
            let l2 = (g2 - gg * g1) / den;
            q -= n1 * l1 + n2 * l2;
            if g1.abs().max(g2.abs()) < 1e-15 * scale {
                break;
            }
        }
        let e = (q - self.xj).norm() - self.rj;
        let w = q.x.hypot(q.y) - self.rc;
        (e.abs().max(w.abs()) < 1e-12 * scale).then_some(q)
    }

    /// Smallest of (sphere reaction, wall reaction, descent rate): the path ends where it
    /// reaches zero.
    fn end_value(&self, p: &Vec3, tau: &Vec3) -> (Real, EndReason) {
        let (nj, nw) = self.normals(p);
        let g = nj.dot(&nw);
        let den = 1.0 - g * g;
        let mj = (nj.z - g * nw.z) / den;
        let mw = (nw.z - g * nj.z) / den;
        let descent = -tau.z;
        let mut out = (mj, EndReason::SphereReaction);
        if mw < out.0 {
            out = (mw, EndReason::WallReaction);
        }
        if descent < out.0 {
            out = (descent, EndReason::Lowest);
        }
        out
    }

    /// Point between `a` (path goes on) and `b` (path has ended) where the path ends.
    fn bisect_end(&self, a: &Vec3, tau_a: &Vec3, b: &Vec3) -> Vec3 {
        let (mut lo, mut hi) = (*a, *b);
        for _ in 0..60 {
            let Some(mid) = self.project(&(0.5 * (lo + hi))) else {
                break;
            };
            let Some(mut t) = self.tangent(&mid) else {
                break;
            };
            if t.dot(tau_a) < 0.0 {
                t = -t;
            }
            if self.end_value(&mid, &t).0 > 0.0 {
                lo = mid
            } else {
                hi = mid
            }
            if (hi - lo).norm() < 1e-15 * self.rj {
                break;
            }
        }
        lo
    }

    /// Leftmost point of the curve between `a` and `b` where `lb` minus the chord deviation
    /// bound `kappa l^2 / 4` is not positive.
    #[allow(clippy::too_many_arguments)]
    fn first_uncertified(
        &self,
        a: &Vec3,
        b: &Vec3,
        kappa: Real,
        lb: &dyn Fn(&Vec3, &Vec3) -> Real,
        r: Real,
        depth: u32,
    ) -> Option<Vec3> {
        let l = (b - a).norm();
        if lb(a, b) - 0.25 * kappa * l * l > 0.0 {
            return None;
        }
        if depth >= 80 || l < LEN_TOL * r {
            return Some(*a);
        }
        let m = self.project(&(0.5 * (a + b)))?;
        self.first_uncertified(a, &m, kappa, lb, r, depth + 1)
            .or_else(|| self.first_uncertified(&m, b, kappa, lb, r, depth + 1))
    }
}

/// Steepest descent under the contacts: the projection of `-e_z` onto the cone
/// `{d : d . n_i >= 0}`. Returns the active contacts (indices into `contacts`) and `d`.
/// The smallest consistent active set is chosen, first without the just `released` support.
fn project(contacts: &[Contact], released: Option<Support>) -> Option<(Vec<usize>, Vec3)> {
    let n = contacts.len().min(10);
    let g = -Vec3::z();
    let rel_index = released.and_then(|r| contacts[..n].iter().position(|c| c.body == r));
    let subsets = |size: usize| -> Vec<Vec<usize>> {
        let mut out = Vec::new();
        match size {
            0 => out.push(vec![]),
            1 => (0..n).for_each(|i| out.push(vec![i])),
            2 => (0..n).for_each(|i| (i + 1..n).for_each(|j| out.push(vec![i, j]))),
            _ => (0..n).for_each(|i| {
                (i + 1..n).for_each(|j| (j + 1..n).for_each(|k| out.push(vec![i, j, k])))
            }),
        }
        out
    };
    for pass in 0..2 {
        if pass == 1 && rel_index.is_none() {
            break;
        }
        for size in 0..=n.min(3) {
            for set in subsets(size) {
                if pass == 0 && rel_index.is_some_and(|r| set.contains(&r)) {
                    continue;
                }
                let Some(mu) = multipliers(contacts, &set) else {
                    continue;
                };
                if mu.iter().any(|&m| m < -EPS_DIR) {
                    continue;
                }
                let mut d = g;
                for (&i, &m) in set.iter().zip(&mu) {
                    d += contacts[i].n * m;
                }
                let ok = (0..n).filter(|i| !set.contains(i)).all(|i| {
                    let eps = if Some(i) == rel_index {
                        EPS_RELEASED
                    } else {
                        EPS_DIR
                    };
                    d.dot(&contacts[i].n) >= -eps
                });
                if ok {
                    return Some((set, d));
                }
            }
        }
    }
    None
}

/// Multipliers `mu` with `Gram mu = (n_i . e_z)`, i.e. `d . n_i = 0` on the set.
fn multipliers(contacts: &[Contact], set: &[usize]) -> Option<Vec<Real>> {
    let ns: Vec<Vec3> = set.iter().map(|&i| contacts[i].n).collect();
    match ns.len() {
        0 => Some(vec![]),
        1 => Some(vec![ns[0].z]),
        2 => {
            let g = ns[0].dot(&ns[1]);
            let den = 1.0 - g * g;
            if den < 1e-10 {
                return None;
            }
            Some(vec![
                (ns[0].z - g * ns[1].z) / den,
                (ns[1].z - g * ns[0].z) / den,
            ])
        }
        _ => {
            // -e_z + sum mu_i n_i = 0 on three independent normals: mu = N^{-T} e_z.
            let m = grainpress_core::Mat3::from_columns(&[ns[0], ns[1], ns[2]]);
            if m.determinant().abs() < 1e-10 {
                return None;
            }
            let mu = m.try_inverse()? * Vec3::z();
            Some(vec![mu.x, mu.y, mu.z])
        }
    }
}

/// A fixed horizontal direction projected on the tangent space of the active normals, used
/// to leave an unstable equilibrium.
fn nudge(normals: &[Vec3]) -> Option<Vec3> {
    for p in [
        Vec3::new(0.8, 0.6, 0.0),
        Vec3::new(-0.6, 0.8, 0.0),
        Vec3::new(0.0, 0.0, -1.0),
    ] {
        let mut q = p;
        // Gram-Schmidt on the normals, then remove their span from p.
        let mut basis: Vec<Vec3> = Vec::new();
        for n in normals {
            let mut b = *n;
            for e in &basis {
                b -= e * e.dot(&b);
            }
            if b.norm() > 1e-9 {
                basis.push(b.normalize());
            }
        }
        for e in &basis {
            q -= e * e.dot(&q);
        }
        if q.norm() > 1e-6 {
            return Some(q.normalize());
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use grainpress_geom::Wall;

    fn frozen(spheres: &[(Vec3, Real)], rd: Real) -> FrozenSpheres {
        let mut f = FrozenSpheres::new(vec![
            Wall::plane("floor", Vec3::zeros(), Vec3::z()),
            Wall::cylinder_inside("die", rd),
        ]);
        for &(c, r) in spheres {
            f.insert(c, r).unwrap();
        }
        f
    }

    #[test]
    fn first_entry_finds_the_entering_root() {
        // f = cos t - 0.5 (negative on (pi/3, 5pi/3)): k = -0.5, a = 1, b = 0.
        let t = first_entry(-0.5, 1.0, 0.0, 3.0, 1e-14, 1e-14).unwrap();
        assert!((t - std::f64::consts::FRAC_PI_3).abs() < 1e-14);
        assert!(first_entry(-0.5, 1.0, 0.0, 1.0, 1e-14, 1e-14).is_none());
        // Never negative.
        assert!(first_entry(2.0, 1.0, 1.0, 6.0, 1e-14, 1e-14).is_none());
        // Touching at t = 0 and leaving (f = 1 - cos t + sin t ... grazes at 0): f(0)=0, f'(0)>0.
        let t = first_entry(-0.5, 0.5, 1.0, 6.0, 1e-14, 1e-14).unwrap();
        assert!(t > 1.0, "{t}");
        // Touching and entering.
        assert_eq!(first_entry(-0.5, 0.5, -1.0, 6.0, 1e-14, 1e-14), Some(0.0));
    }

    #[test]
    fn sphere_dropped_into_a_pocket_of_three_rests_on_them() {
        // Three unit spheres on the floor forming a triangle with small gaps.
        let s = 2.2;
        let pts: Vec<(Vec3, Real)> = (0..3)
            .map(|i| {
                let a = i as Real * TAU / 3.0;
                (
                    Vec3::new(s / 3f64.sqrt() * a.cos(), s / 3f64.sqrt() * a.sin(), 1.0),
                    1.0,
                )
            })
            .collect();
        let f = frozen(&pts, 50.0);
        let mut roller = Roller::new(50.0, 100);
        let out = roller.settle(&f, 0.3, 0.1, 1.0);
        assert_eq!(out.rest, Rest::Supports { wall: false }, "{out:?}");
        for (x, r) in &pts {
            assert!(((out.center - x).norm() - 1.0 - r).abs() < 1e-9);
        }
        // Centre above the centroid by symmetry.
        assert!(out.center.xy().norm() < 1e-9, "{:?}", out.center);
        assert!(out.events >= 3);
    }

    #[test]
    fn sphere_on_a_lone_sphere_rolls_off_to_the_floor() {
        let f = frozen(&[(Vec3::new(0.0, 0.0, 1.0), 1.0)], 50.0);
        let out = Roller::new(50.0, 100).settle(&f, 0.5, 0.0, 1.0);
        assert_eq!(out.rest, Rest::Floor);
        assert!((out.center.z - 1.0).abs() < 1e-12);
        assert!(out.center.x >= 2.0 - 1e-9);
        // Exactly on top: nudged, then off to the floor.
        let out = Roller::new(50.0, 100).settle(&f, 0.0, 0.0, 1.0);
        assert_eq!(out.rest, Rest::Floor);
        assert_eq!(out.perturbed, 1);
    }

    #[test]
    fn grazing_die_contact_while_rolling_does_not_loop() {
        // A big sphere lands on a small one, touching the die wall, and rolls off almost
        // tangentially to the wall, slightly inwards. The wall test used to report the
        // starting contact as a new event forever (capped in polydisperse beds).
        let (rd, r, rj) = (10.0, 1.0, 0.5);
        let n = Vec3::new(-2e-5, 0.07, 1.0).normalize();
        let c = Vec3::new(rd - r, 0.0, rj + (r + rj) * n.z);
        let xj = c - n * (r + rj);
        assert!(xj.xy().norm() < rd - rj);
        let f = frozen(&[(xj, rj)], rd);
        let out = Roller::new(rd, 100).settle(&f, rd - r, 0.0, r);
        assert_eq!(out.rest, Rest::Floor, "{out:?}");
        assert!(out.events < 20, "{out:?}");
        assert!(out.center.xy().norm() <= rd - r + 1e-12);
    }

    #[test]
    fn sphere_rolls_along_the_die_wall_into_a_wall_pocket() {
        // Two spheres against the die wall; the dropped one rolls down into the wall pocket.
        let rd = 10.0;
        let p = |t: Real| {
            (
                Vec3::new((rd - 1.0) * t.cos(), (rd - 1.0) * t.sin(), 1.0),
                1.0,
            )
        };
        let f = frozen(&[p(-0.13), p(0.13)], rd);
        let out = Roller::new(rd, 100).settle(&f, 8.98, 0.05, 1.0);
        assert!(matches!(out.rest, Rest::Supports { wall: true }), "{out:?}");
        assert!((out.center.xy().norm() - (rd - 1.0)).abs() < 1e-9);
    }
}
