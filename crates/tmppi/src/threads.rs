//! Where the planning step's parallel sections run ([`crate::MppiConfig::threads`]).
//!
//! A section is a list of independent parts (chunks of samples, blocks of the weighted
//! sum) that write disjoint buffers, so the plans never depend on which thread ran
//! which part, nor on how many there were. The parts are split in halves recursively
//! and the halves joined, on one of:
//!
//! - the calling thread alone (`Some(1)`);
//! - the rayon pool the planner is called on (`None`): `rayon::join`, so a planner
//!   inside a rayon pool's work (episodes in parallel) shares that pool's threads;
//! - the planner's own pool (`Some(t)`, t ≥ 2): t − 1 helper threads of a `micropool`
//!   pool, started once, and the calling thread, which works on the section too instead
//!   of sleeping until the helpers are done. A helper that runs out of work spins a
//!   while before it sleeps, so that steps in a control loop find it awake: handing a
//!   section to a sleeping thread and back costs a wake-up of each side, which on a
//!   virtual machine can take longer than a small step.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::Mutex;

use crate::ConfigError;

/// Work that splits into independent parts, in order.
pub(crate) trait Parts: Send + Sized {
    /// How many parts.
    fn count(&self) -> usize;
    /// The first `mid` parts, and the rest.
    fn split(self, mid: usize) -> (Self, Self);
}

/// How long (pause instructions) a helper of the planner's own pool spins for more work
/// before it sleeps: about 1 ms at the 140 cycles of a pause on recent Intel cores.
const IDLE_SPIN: usize = 15_000;

/// The threads of the planning step's parallel sections.
pub(crate) enum Threads {
    /// The calling thread alone.
    Calling,
    /// The rayon pool the planner is called on.
    Rayon,
    /// The planner's own pool: helpers and the calling thread.
    Own(micropool::ThreadPool),
}

impl Threads {
    /// The threads of [`crate::MppiConfig::threads`] (validated: 1 to 1024, or `None`);
    /// an error if the operating system refuses to start a helper.
    pub(crate) fn new(threads: Option<usize>) -> Result<Self, ConfigError> {
        let t = match threads {
            None => return Ok(Self::Rayon),
            Some(1) => return Ok(Self::Calling),
            Some(t) => t,
        };
        let build = || {
            micropool::ThreadPoolBuilder::default()
                .num_threads(t - 1)
                .idle_spin_cycles(IDLE_SPIN)
                .spawn_handler(|i, run| {
                    std::thread::Builder::new()
                        .name(format!("tmppi-planner-{i}"))
                        .spawn(run)
                        .expect("the operating system refused to start a planner thread")
                })
                .build()
        };
        // The pool's builder takes no error from the spawn handler, so the refusal comes
        // back as a panic.
        catch_unwind(build)
            .map(Self::Own)
            .map_err(|_| ConfigError::Invalid {
                field: "threads".into(),
                reason: format!("cannot start {t} threads"),
            })
    }

    /// Runs `work` on runs of consecutive parts of `parts` that together cover them once,
    /// in parallel where there are threads for it. A panic in `work` reaches the caller
    /// once every part has finished or panicked (the own pool would abort the process
    /// if it reached the pool).
    pub(crate) fn run<P: Parts>(&self, parts: P, work: &(impl Fn(P) + Sync)) {
        match self {
            Self::Calling => work(parts),
            Self::Rayon => split_join(Joiner::Rayon, parts, work),
            Self::Own(pool) => {
                let panicked: Mutex<Option<Box<dyn Any + Send>>> = Mutex::new(None);
                let guarded = |part: P| {
                    if let Err(payload) = catch_unwind(AssertUnwindSafe(|| work(part))) {
                        let mut first = panicked.lock().unwrap_or_else(|e| e.into_inner());
                        first.get_or_insert(payload);
                    }
                };
                split_join(Joiner::Own(pool), parts, &guarded);
                if let Some(payload) = panicked.into_inner().unwrap_or_else(|e| e.into_inner()) {
                    resume_unwind(payload);
                }
            }
        }
    }
}

/// What joins two halves of a section.
#[derive(Clone, Copy)]
enum Joiner<'a> {
    Rayon,
    Own(&'a micropool::ThreadPool),
}

/// Splits `parts` in halves down to single parts, the halves joined by `joiner`.
fn split_join<P: Parts>(joiner: Joiner<'_>, parts: P, work: &(impl Fn(P) + Sync)) {
    let n = parts.count();
    if n <= 1 {
        return work(parts);
    }
    let (first, rest) = parts.split(n / 2);
    let first = move || split_join(joiner, first, work);
    let rest = move || split_join(joiner, rest, work);
    match joiner {
        Joiner::Rayon => _ = rayon::join(first, rest),
        Joiner::Own(pool) => _ = pool.join(first, rest),
    }
}
