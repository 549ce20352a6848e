//! Two halves of one pass on the two threads of a small machine.
//!
//! The relaxation's force pass and its updates, and the neighbour list's rebuilds, split
//! their work in two halves of a few hundred microseconds to a few milliseconds each, many
//! thousand times a second: [`both`] runs them at the same time with a hand-off of a few
//! microseconds. Each half writes its own part of the output, and the caller combines them
//! in the order of one pass, so that a result does not depend on the thread count.

/// `a()` on this thread and `b()` on the helper thread, at the same time, when
/// rayon's pool has more than one thread (`RAYON_NUM_THREADS`); otherwise, or if the helper
/// could not be had, `b()` here after `a()`.
///
/// The helper is a rayon pool of one thread of its own, not the global pool:
/// from outside it, `rayon::join` runs both closures on its workers, whose spinning for work
/// then takes a core from the caller's serial part (measured: a 40,000-sphere FIRE
/// iteration 25 % slower than on one thread). This thread waits for `b` by spinning first:
/// `a` and `b` are meant to be the two halves of one pass and end within microseconds of each other,
/// which a sleep and a wake-up would cost several times over; but only briefly, for on a
/// busy machine the helper may wait for a core, and a spinning thread would hold one.
pub fn both<A, B: Send>(a: impl FnOnce() -> A, b: impl FnOnce() -> B + Send) -> (A, B) {
    use std::sync::atomic::{AtomicBool, Ordering};
    let Some(pool) = (rayon::current_num_threads() > 1).then(helper).flatten() else {
        return in_turn(a, b);
    };
    let done = AtomicBool::new(false);
    let mut out = None;
    let a = pool.in_place_scope(|scope| {
        scope.spawn(|_| {
            out = Some(b());
            done.store(true, Ordering::Release);
        });
        let a = a();
        // A short spin (tens of microseconds); past it the helper has no core to itself (the
        // machine is busy), and the scope's end waits for it asleep instead.
        for _ in 0..SPINS {
            if done.load(Ordering::Acquire) {
                break;
            }
            std::hint::spin_loop();
        }
        a
    });
    (a, out.expect("b ran, or its panic was resumed"))
}

/// Spins of [`both`]'s wait for the helper before it sleeps.
const SPINS: u32 = 4_096;

/// The helper thread: a rayon pool of one thread, made at the first call; `None`
/// if it could not be made.
fn helper() -> Option<&'static rayon::ThreadPool> {
    static HELPER: std::sync::OnceLock<Option<rayon::ThreadPool>> = std::sync::OnceLock::new();
    HELPER
        .get_or_init(|| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .thread_name(|_| "grainpress-helper".into())
                .build()
                .ok()
        })
        .as_ref()
}

/// [`both`] if `split`, otherwise `a()` then `b()` here: for work that pays for the hand-off
/// only from some size on.
pub fn both_if<A, B: Send>(
    split: bool,
    a: impl FnOnce() -> A,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    if split { both(a, b) } else { in_turn(a, b) }
}

/// `a()` then `b()`, on this thread.
fn in_turn<A, B>(a: impl FnOnce() -> A, b: impl FnOnce() -> B) -> (A, B) {
    let a = a();
    (a, b())
}
