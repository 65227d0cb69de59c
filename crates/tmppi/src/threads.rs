//! Where the planning step's parallel sections run ([`crate::MppiConfig::threads`]).
//!
//! A section is a list of independent parts (chunks of samples, each rolled out and
//! weighed) that write disjoint buffers, so the plans never depend on which thread ran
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
//!   consecutive parts, one per thread (to a lane block), so that a section is handed
//!   out once and back once. A helper that runs out of work spins about a
//!   millisecond before it sleeps, so that steps in a control loop find it awake:
//!   handing a section to a sleeping thread and back costs a wake-up of each side,
//!   which on a virtual machine can take longer than a small step.
//!
//! On Linux the helpers are kept off the CPU the calling thread runs on (their affinity
//! is the calling thread's CPUs less that one, followed when the caller moves:
//! `sched_getcpu` before each section; the caller's CPUs read again and a
//! `sched_setaffinity` per helper only when it changed). Without it a helper woken from
//! its sleep could be put on the caller's own CPU, where it ran only when the caller
//! was preempted (a kernel may pack lightly loaded threads onto busy CPUs), and two
//! threads gave no speed-up. Where the other CPUs are
//! fewer than the helpers, the helpers may run on all of the caller's CPUs (crowded
//! onto fewer, they would wait on each other in every section); a refused call leaves
//! them where they were, until the caller next moves (the plans do not depend on it). A
//! section of a single part runs on the caller and is not counted.
//!
//! **After a fork** only the forking thread exists in the child: an own pool started
//! before the fork, and rayon's global pool if this process's planners started it
//! before the fork, have no threads there, and a section handed to them would wait
//! forever. So a planner notices the fork (the process id differs from the one its
//! pool was started in) and runs its sections on the calling thread: the same plans,
//! bit for bit, on one thread. A planner made in the child, or called inside a rayon
//! pool built in the child, runs in parallel as usual.

use std::any::Any;
use std::cell::Cell;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use crate::ConfigError;

/// Work that splits into independent parts, in order.
pub(crate) trait Parts: Send + Sized {
    /// How many parts.
    fn count(&self) -> usize;
    /// The first `mid` parts, and the rest.
    fn split(self, mid: usize) -> (Self, Self);
}

thread_local! {
    /// Whether this thread is a helper of a planner's own pool.
    static ON_HELPER: Cell<bool> = const { Cell::new(false) };
}

/// How long a helper of the planner's own pool spins for more work before it sleeps.
/// Waking a sleeping helper can take longer than a small section (on a virtual machine
/// above all), and a helper that wakes to find its work done by the caller sleeps again
/// at once (the pool spins only after it found work), so it would miss every section
/// until one outlasts its wake-up.
const IDLE_SPIN: Duration = Duration::from_millis(1);

/// [`IDLE_SPIN`] in pause instructions (the pool counts its spin in them), timed once
/// per process: a pause's length differs tenfold between CPUs.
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
    Own {
        /// Always there; taken only when the pool is left undropped in a forked child
        /// ([`Threads`]'s `Drop`).
        pool: Option<micropool::ThreadPool>,
        placement: Arc<Placement>,
        /// The process the pool was started in (see the module's note on forks).
        process: u32,
    },
}

/// The process in which a planner first handed a section to rayon's global pool (0:
/// none yet): that pool's threads exist only there, not in a forked child.
static GLOBAL_POOL_PROCESS: AtomicU32 = AtomicU32::new(0);

/// Whether a section may go to rayon: inside a rayon pool's work (whose threads run
/// this one), or to the global pool if it was not started in another process (before
/// a fork). Outside any pool, this process's use of the global pool is noted.
fn rayon_usable() -> bool {
    if rayon::current_thread_index().is_some() {
        return true;
    }
    let me = std::process::id();
    match GLOBAL_POOL_PROCESS.compare_exchange(0, me, Ordering::Relaxed, Ordering::Relaxed) {
        Ok(_) => true,
        Err(first) => first == me,
    }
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
        let placement = Arc::new(Placement::new(t - 1));
        let build = || {
            let placement = placement.clone();
            micropool::ThreadPoolBuilder::default()
                .num_threads(t - 1)
                .idle_spin_cycles(idle_spin_pauses())
                .spawn_handler(move |i, run| {
                    let placement = placement.clone();
                    std::thread::Builder::new()
                        .name(format!("tmppi-planner-{i}"))
                        .spawn(move || {
                            ON_HELPER.set(true);
                            placement.register_helper();
                            run()
                        })
                        .expect("the operating system refused to start a planner thread")
                })
                .build()
        };
        // The pool's builder takes no error from the spawn handler, so the refusal comes
        // back as a panic.
        catch_unwind(build)
            .map(|pool| Self::Own {
                pool: Some(pool),
                placement,
                process: std::process::id(),
            })
            .map_err(|_| ConfigError::Invalid {
                field: "threads".into(),
                reason: format!("cannot start {t} threads"),
            })
    }

    /// Runs `work` on runs of consecutive parts of `parts` that together cover them once,
    /// in parallel where there are threads for it. Returns, for a section handed to the
    /// own pool in more than one run, whether a helper ran one of them; `None` for a
    /// section of one part and on the other two. A panic in `work` reaches the caller
    /// once every part has finished or panicked (the own pool would abort the process
    /// if it reached the pool).
    pub(crate) fn run<P: Parts>(&self, parts: P, work: &(impl Fn(P) + Sync)) -> Option<bool> {
        match self {
            Self::Calling => {
                work(parts);
                None
            }
            Self::Rayon if rayon_usable() => {
                let n = parts.count();
                split_join(Joiner::Rayon, parts, work, n);
                None
            }
            // rayon's global pool was started before a fork: the calling thread alone.
            Self::Rayon | Self::Own { pool: None, .. } => {
                work(parts);
                None
            }
            Self::Own { process, .. } if parts.count() <= 1 || *process != std::process::id() => {
                work(parts);
                None
            }
            Self::Own {
                pool: Some(pool),
                placement,
                ..
            } => {
                placement.follow_caller();
                let helped = AtomicBool::new(false);
                let panicked: Mutex<Option<Box<dyn Any + Send>>> = Mutex::new(None);
                let guarded = |part: P| {
                    if ON_HELPER.get() {
                        helped.store(true, Ordering::Relaxed);
                    }
                    if let Err(payload) = catch_unwind(AssertUnwindSafe(|| work(part))) {
                        let mut first = panicked.lock().unwrap_or_else(|e| e.into_inner());
                        first.get_or_insert(payload);
                    }
                };
                split_join(Joiner::Own(pool), parts, &guarded, pool.num_threads() + 1);
                if let Some(payload) = panicked.into_inner().unwrap_or_else(|e| e.into_inner()) {
                    resume_unwind(payload);
                }
                Some(helped.into_inner())
            }
        }
    }
}

/// The own pool is joined (its helpers stopped) in the process that started it; in a
/// forked child its helpers do not exist, and joining them would wait forever, so it is
/// left as it is.
impl Drop for Threads {
    fn drop(&mut self) {
        if let Self::Own { pool, process, .. } = self
            && *process != std::process::id()
        {
            std::mem::forget(pool.take());
        }
    }
}

/// Where the own pool's helpers may run: the calling thread's CPUs less the one it is on.
#[cfg(target_os = "linux")]
mod placement {
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

    use nix::sched::{CpuSet, sched_getaffinity, sched_getcpu, sched_setaffinity};
    use nix::unistd::{Pid, gettid};

    pub(crate) struct Placement {
        /// How many helpers the pool has.
        helper_count: usize,
        /// The CPU the caller was last seen on ([`usize::MAX`]: none yet).
        pub(super) avoided: AtomicUsize,
        /// The helpers' thread ids (each added as its thread starts) and the CPUs the
        /// caller may run on, read when it was last seen on another CPU (empty if
        /// unknown).
        pub(super) state: Mutex<State>,
    }

    pub(crate) struct State {
        pub(super) helpers: Vec<Pid>,
        pub(super) allowed: CpuSet,
    }

    impl Placement {
        pub(super) fn new(helper_count: usize) -> Self {
            let placement = Self {
                helper_count,
                avoided: AtomicUsize::new(usize::MAX),
                state: Mutex::new(State {
                    helpers: Vec::new(),
                    allowed: CpuSet::new(),
                }),
            };
            placement.follow_caller();
            placement
        }

        /// Called by each helper as it starts: placed from its first section.
        pub(super) fn register_helper(&self) {
            let tid = gettid();
            let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
            state.helpers.push(tid);
            let set = self.helper_cpus(&state.allowed, self.avoided.load(Relaxed));
            place(tid, &set);
        }

        /// Called by the calling thread before each section: if it has moved to another
        /// CPU since the last, its CPUs are read again and the helpers placed anew.
        pub(super) fn follow_caller(&self) {
            let Ok(cpu) = sched_getcpu() else {
                return;
            };
            if self.avoided.load(Relaxed) == cpu {
                return;
            }
            let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
            state.allowed = sched_getaffinity(Pid::from_raw(0)).unwrap_or_default();
            self.avoided.store(cpu, Relaxed);
            let set = self.helper_cpus(&state.allowed, cpu);
            for &tid in &state.helpers {
                place(tid, &set);
            }
        }

        /// The helpers' CPUs: `allowed` less `cpu` where that leaves one for each helper,
        /// else all of `allowed` (helpers crowded onto fewer CPUs would wait on each
        /// other in every section).
        fn helper_cpus(&self, allowed: &CpuSet, cpu: usize) -> CpuSet {
            let mut spare = *allowed;
            if spare.unset(cpu).is_err() || count(&spare) < self.helper_count {
                return *allowed;
            }
            spare
        }
    }

    /// The number of CPUs in `set`.
    fn count(set: &CpuSet) -> usize {
        (0..CpuSet::count())
            .filter(|&c| set.is_set(c) == Ok(true))
            .count()
    }

    /// Restricts thread `tid` to `set`, unless it is empty (the CPUs are unknown). A
    /// refusal (the CPUs changed meanwhile, say) leaves the helper where it was, until
    /// the caller next moves.
    fn place(tid: Pid, set: &CpuSet) {
        if count(set) > 0 {
            _ = sched_setaffinity(tid, set);
        }
    }
}

/// Elsewhere the helpers run where the scheduler puts them.
#[cfg(not(target_os = "linux"))]
mod placement {
    pub(crate) struct Placement;

    impl Placement {
        pub(super) fn new(_helper_count: usize) -> Self {
            Self
        }
        pub(super) fn register_helper(&self) {}
        pub(super) fn follow_caller(&self) {}
    }
}

use placement::Placement;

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
    use std::sync::atomic::AtomicUsize;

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
        _ = threads.run(Span(0..n), &|s: Span| seen.lock().unwrap().push(s.0));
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

    #[test]
    fn only_the_own_pool_reports_a_helper() {
        // Nothing to report on the calling thread, on rayon, or for a single part.
        for threads in [Threads::Calling, Threads::Rayon] {
            assert_eq!(threads.run(Span(0..8), &|_: Span| ()), None);
        }
        let own = Threads::new(Some(2)).unwrap();
        assert_eq!(own.run(Span(0..1), &|_: Span| ()), None);
        // Two parts that wait for each other: while the caller waits in one, a helper
        // must run the other (on one CPU too), so the section reports it.
        let arrived = AtomicUsize::new(0);
        let meet = |_: Span| {
            arrived.fetch_add(1, Ordering::SeqCst);
            let started = Instant::now();
            while arrived.load(Ordering::SeqCst) < 2 {
                assert!(
                    started.elapsed() < Duration::from_secs(20),
                    "no helper came"
                );
                std::thread::yield_now();
            }
        };
        assert_eq!(own.run(Span(0..2), &meet), Some(true));
        assert!(!ON_HELPER.get(), "the test thread is no helper");
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn the_helpers_are_kept_off_the_callers_cpu_where_each_has_another() {
        use nix::sched::{CpuSet, sched_getaffinity, sched_getcpu, sched_setaffinity};
        use nix::unistd::Pid;
        let me = Pid::from_raw(0);
        let mine = sched_getaffinity(me).unwrap();
        if sched_getcpu().is_err() || sched_setaffinity(me, &mine).is_err() {
            eprintln!("skipped: this sandbox refuses to read or set CPU affinity");
            return;
        }
        let cpus = |set: &CpuSet| -> Vec<usize> {
            (0..CpuSet::count())
                .filter(|&c| set.is_set(c) == Ok(true))
                .collect()
        };
        let allowed = cpus(&mine);
        for t in [2, 3] {
            let own = Threads::new(Some(t)).unwrap();
            let Threads::Own { placement, .. } = &own else {
                panic!("{t} threads are an own pool")
            };
            // The helpers register as their threads start.
            let started = Instant::now();
            while placement.state.lock().unwrap().helpers.len() < t - 1 {
                assert!(
                    started.elapsed() < Duration::from_secs(10),
                    "helpers never started"
                );
                std::thread::yield_now();
            }
            _ = own.run(Span(0..t), &|_: Span| ());
            let avoided = placement.avoided.load(Ordering::Relaxed);
            assert!(allowed.contains(&avoided), "{avoided} not in {allowed:?}");
            let expected: Vec<usize> = if allowed.len() > t - 1 {
                allowed.iter().copied().filter(|&c| c != avoided).collect()
            } else {
                allowed.clone()
            };
            for &tid in &placement.state.lock().unwrap().helpers {
                assert_eq!(
                    cpus(&sched_getaffinity(tid).unwrap()),
                    expected,
                    "{t} threads, helper {tid}"
                );
            }
        }
    }
}
