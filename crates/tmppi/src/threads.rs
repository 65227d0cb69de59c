//! Where the planning step's parallel sections run ([`crate::MppiConfig::threads`]).
//!
//! A section is a list of independent parts (chunks of samples, blocks of the weighted
//! sum) that write disjoint buffers, so the plans never depend on which thread ran
//! which part, nor on how many there were. The parts are split in halves recursively
//! and the halves joined, on one of:
//!
//! - the calling thread alone (`Some(1)`);
//! - the rayon pool the planner is called on (`None`): `rayon::join`, down to single
//!   parts, for the pool's threads to steal, so a planner inside a rayon pool's work
//!   (episodes in parallel) shares that pool's threads;
//! - the planner's own pool (`Some(t)`, t ≥ 2): t − 1 helper threads of a `micropool`
//!   pool, started once, and the calling thread, which works on the section too instead
//!   of sleeping until the helpers are done. The parts are split into t runs of
//!   consecutive parts, one per thread, at the same shares in every section (to a
//!   chunk of the rollouts and a block of the sum: at the default `chunk_size` of 64
//!   to a lane block or two), so the weighted sum mostly reads the samples from the
//!   cache of the core that drew them (split down to single parts, the threads took
//!   parts by chance and the sum on two threads took longer than on one). A helper that runs out of work spins about a
//!   millisecond before it sleeps, so that steps in a control loop find it awake:
//!   handing a section to a sleeping thread and back costs a wake-up of each side,
//!   which on a virtual machine can take longer than a small step.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use crate::ConfigError;

/// Work that splits into independent parts, in order.
pub(crate) trait Parts: Send + Sized {
    /// How many parts.
    fn count(&self) -> usize;
    /// The first `mid` parts, and the rest.
    fn split(self, mid: usize) -> (Self, Self);
}

/// How long a helper of the planner's own pool spins for more work before it sleeps.
/// Waking a sleeping helper takes 0.05–0.25 ms on a virtual machine, longer than a small
/// section, and a helper that wakes to find its work done by the caller sleeps again
/// at once (the pool spins only after it found work), so it would miss every section
/// until one outlasts its wake-up.
const IDLE_SPIN: Duration = Duration::from_millis(1);

/// [`IDLE_SPIN`] in pause instructions (the pool counts its spin in them), timed once
/// per process: a pause takes 7 ns on one Xeon and 70 ns on another.
fn idle_spin_pauses() -> usize {
    static PAUSES: OnceLock<usize> = OnceLock::new();
    *PAUSES.get_or_init(|| {
        const PROBE: u32 = 1000;
        // The fastest of three, so that an interrupt does not lengthen the estimate.
        let fastest = (0..3)
            .map(|_| {
                let started = Instant::now();
                for _ in 0..PROBE {
                    std::hint::spin_loop();
                }
                started.elapsed()
            })
            .min()
            .unwrap_or_default();
        let probe_ns = fastest.as_nanos().max(1);
        (IDLE_SPIN.as_nanos() * u128::from(PROBE) / probe_ns).clamp(1_000, 10_000_000) as usize
    })
}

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
                .idle_spin_cycles(idle_spin_pauses())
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
            Self::Rayon => {
                let n = parts.count();
                split_join(Joiner::Rayon, parts, work, n)
            }
            Self::Own(pool) => {
                let panicked: Mutex<Option<Box<dyn Any + Send>>> = Mutex::new(None);
                let guarded = |part: P| {
                    if let Err(payload) = catch_unwind(AssertUnwindSafe(|| work(part))) {
                        let mut first = panicked.lock().unwrap_or_else(|e| e.into_inner());
                        first.get_or_insert(payload);
                    }
                };
                split_join(Joiner::Own(pool), parts, &guarded, pool.num_threads() + 1);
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

/// Splits `parts` into `ways` runs of consecutive parts (shares of the count as equal
/// as whole parts allow), in halves, the halves joined by `joiner`.
fn split_join<P: Parts>(joiner: Joiner<'_>, parts: P, work: &(impl Fn(P) + Sync), ways: usize) {
    let n = parts.count();
    if n <= 1 || ways <= 1 {
        return work(parts);
    }
    let first_ways = ways / 2;
    let mid = (n * first_ways / ways).max(1);
    let (first, rest) = parts.split(mid);
    let first = move || split_join(joiner, first, work, first_ways);
    let rest = move || split_join(joiner, rest, work, ways - first_ways);
    match joiner {
        Joiner::Rayon => _ = rayon::join(first, rest),
        Joiner::Own(pool) => _ = pool.join(first, rest),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ops::Range;

    /// Parts `start..end`, one per index.
    struct Span(Range<usize>);

    impl Parts for Span {
        fn count(&self) -> usize {
            self.0.len()
        }
        fn split(self, mid: usize) -> (Self, Self) {
            let at = self.0.start + mid;
            (Self(self.0.start..at), Self(at..self.0.end))
        }
    }

    /// The runs `threads` hands to `work` for `n` parts, in order.
    fn runs(threads: &Threads, n: usize) -> Vec<Range<usize>> {
        let seen = Mutex::new(Vec::new());
        threads.run(Span(0..n), &|s: Span| seen.lock().unwrap().push(s.0));
        let mut runs = seen.into_inner().unwrap();
        runs.sort_by_key(|r| r.start);
        runs
    }

    #[test]
    fn a_section_splits_into_one_run_per_thread_covering_every_part_once() {
        for t in 2..6 {
            let own = Threads::new(Some(t)).unwrap();
            for n in 1..40 {
                let runs = runs(&own, n);
                assert_eq!(runs.len(), n.min(t), "n {n} threads {t}: {runs:?}");
                assert_eq!(runs[0].start, 0);
                assert_eq!(runs.last().unwrap().end, n);
                assert!(runs.windows(2).all(|w| w[0].end == w[1].start), "{runs:?}");
                let (short, long) = (
                    runs.iter().map(|r| r.len()).min().unwrap(),
                    runs.iter().map(|r| r.len()).max().unwrap(),
                );
                assert!(
                    short >= 1 && long - short <= 1,
                    "n {n} threads {t}: {runs:?}"
                );
            }
        }
        // On rayon: down to single parts, for its threads to steal.
        assert_eq!(
            runs(&Threads::Rayon, 9),
            (0..9).map(|i| i..i + 1).collect::<Vec<_>>()
        );
        assert_eq!(runs(&Threads::Calling, 9), vec![Range { start: 0, end: 9 }]);
    }
}
