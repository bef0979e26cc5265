//! A spinning team of threads for one CPU frame's chain of short parallel regions.
//!
//! The bf16 encoder runs ~60 parallel regions a frame, 50–400 µs each. On rayon alone a worker
//! that finds no work goes to sleep and is woken for the next region; on the 2-vCPU VM this
//! was measured on, waking an idle vCPU took long enough that two threads encoded no faster
//! than one (21.6 vs 21.5 ms a frame). [`with_team`] instead keeps helper threads spinning for
//! the length of one frame (what OpenMP's active wait policy does): a region is handed out
//! through two atomics and every thread takes tasks from a shared counter.
//!
//! The helpers are the process's own threads (one fewer than rayon's pool, started on first
//! use, parked between frames), not rayon jobs: a spinning rayon job could be picked up by a
//! thread that the owner waits on. One owner at a time: a second concurrent [`with_team`] (say,
//! episodes evaluated in parallel) runs without a team, on rayon. [`par_tasks`] uses the current
//! thread's team if it owns one, else rayon, so the ops built on it are parallel either way.

use std::cell::Cell;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicUsize, Ordering::SeqCst};
use std::sync::{Condvar, Mutex, OnceLock};

use rayon::prelude::*;

/// A wait that spins, then yields: after `SPINS` spins the thread waited on may be off its
/// core (a 2-vCPU VM), and yielding hands the core back instead of spinning against it.
struct Backoff(u32);

impl Backoff {
    const SPINS: u32 = 20_000;

    fn new() -> Self {
        Self(0)
    }

    /// One step of the wait.
    fn wait(&mut self) {
        self.0 = self.0.saturating_add(1);
        if self.0 > Self::SPINS {
            std::thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
    }
}

/// One region: `n` tasks of `f`, claimed through `next`, counted done in `done`.
struct Job<'a> {
    f: &'a (dyn Fn(usize) + Sync),
    n: usize,
    next: AtomicUsize,
    done: AtomicUsize,
    panicked: AtomicBool,
}

impl Job<'_> {
    /// Claims and runs tasks until none are left. A panic is caught (the job's owner waits for
    /// every task to be counted, then re-raises it).
    fn work(&self) {
        loop {
            let i = self.next.fetch_add(1, SeqCst);
            if i >= self.n {
                return;
            }
            if catch_unwind(AssertUnwindSafe(|| (self.f)(i))).is_err() {
                self.panicked.store(true, SeqCst);
            }
            self.done.fetch_add(1, SeqCst);
        }
    }
}

/// The team: its helpers, the region being handed out, and the frame's on/off switch.
struct Team {
    /// The region being handed out (a `Job` on the owner's stack), or null.
    current: AtomicPtr<Job<'static>>,
    /// Helpers between reading `current` and letting go of the job it pointed at: the owner
    /// waits for zero before its job goes out of scope.
    busy: AtomicUsize,
    /// Set while an owner holds the team.
    owned: AtomicBool,
    /// Frame counter (helpers wake when it moves) and its condition variable.
    frame: Mutex<u64>,
    wake: Condvar,
    /// Helpers inside a frame's spin loop.
    spinning: AtomicUsize,
}

/// Open [`without_team`] scopes (process-wide).
static DISABLED: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// The team, while this thread owns it ([`with_team`]).
    static OWNER: Cell<bool> = const { Cell::new(false) };
}

/// The process's team, its helpers started on first use (none for a one-thread pool).
fn team() -> &'static Team {
    static TEAM: OnceLock<&'static Team> = OnceLock::new();
    TEAM.get_or_init(|| {
        let team: &'static Team = Box::leak(Box::new(Team {
            current: AtomicPtr::new(std::ptr::null_mut()),
            busy: AtomicUsize::new(0),
            owned: AtomicBool::new(false),
            frame: Mutex::new(0),
            wake: Condvar::new(),
            spinning: AtomicUsize::new(0),
        }));
        for i in 1..rayon::current_num_threads() {
            let spawned = std::thread::Builder::new()
                .name(format!("tinynav-team-{i}"))
                .spawn(move || helper(team));
            // Without the thread the team is smaller; the work is the same.
            drop(spawned);
        }
        team
    })
}

/// A helper thread: parked until a frame starts, then spinning on the team's regions until the
/// owner lets go.
fn helper(team: &'static Team) {
    let mut seen = 0u64;
    loop {
        {
            let mut frame = team.frame.lock().unwrap_or_else(|e| e.into_inner());
            while *frame == seen {
                frame = team.wake.wait(frame).unwrap_or_else(|e| e.into_inner());
            }
            seen = *frame;
        }
        team.spinning.fetch_add(1, SeqCst);
        // A long serial stretch of the owner's lets the OS run something else.
        let mut idle = Backoff::new();
        while team.owned.load(SeqCst) {
            if team.current.load(SeqCst).is_null() {
                idle.wait();
                continue;
            }
            team.busy.fetch_add(1, SeqCst);
            let job = team.current.load(SeqCst);
            if !job.is_null() {
                // SAFETY: the owner clears `current`, then waits for `busy` to reach zero
                // before the job leaves its stack; `busy` was raised before this load (both
                // SeqCst), so the job is alive until the decrement below.
                let job = unsafe { &*job };
                if job.next.load(SeqCst) < job.n {
                    job.work();
                    idle = Backoff::new();
                }
            }
            team.busy.fetch_sub(1, SeqCst);
        }
        team.spinning.fetch_sub(1, SeqCst);
    }
}

/// Runs `f` with the process's helper threads spinning beside this one as a team, so the
/// [`par_tasks`] regions inside start at once on every thread. Inside another `with_team` it is
/// just `f()`; without helpers (a one-thread pool) or while another thread owns the team, `f`
/// runs on a rayon pool thread ([`crate::nn::in_pool`]) and the regions on rayon.
pub fn with_team<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if OWNER.get() {
        return f();
    }
    if rayon::current_num_threads() < 2 || DISABLED.load(SeqCst) > 0 {
        return crate::nn::in_pool(f);
    }
    let team = team();
    if team
        .owned
        .compare_exchange(false, true, SeqCst, SeqCst)
        .is_err()
    {
        return crate::nn::in_pool(f);
    }
    {
        let mut frame = team.frame.lock().unwrap_or_else(|e| e.into_inner());
        *frame += 1;
        team.wake.notify_all();
    }
    // Lets the helpers go and hands the team back even if `f` panics.
    struct Release(&'static Team);
    impl Drop for Release {
        fn drop(&mut self) {
            OWNER.set(false);
            self.0.owned.store(false, SeqCst);
            // The next owner starts from helpers that left this frame's loop (one that is off
            // its core gets the core back rather than a spinning owner).
            let mut backoff = Backoff::new();
            while self.0.spinning.load(SeqCst) != 0 {
                backoff.wait();
            }
        }
    }
    let _release = Release(team);
    OWNER.set(true);
    f()
}

/// Runs `f` with [`with_team`] turned off process-wide (each call runs on rayon instead): for
/// work that already keeps every pool thread busy — episodes evaluated in parallel — where
/// helpers spinning beside one of them would only take cores from the others.
pub fn without_team<R>(f: impl FnOnce() -> R) -> R {
    struct Enable;
    impl Drop for Enable {
        fn drop(&mut self) {
            DISABLED.fetch_sub(1, SeqCst);
        }
    }
    DISABLED.fetch_add(1, SeqCst);
    let _enable = Enable;
    f()
}

/// Whether this thread owns a team now: its regions start in about a microsecond, so work too
/// small for a rayon region (a row-wise pass over a 145×384 activation) is still worth sharing.
pub fn active() -> bool {
    OWNER.get()
}

/// `f(0) … f(n − 1)` in parallel: on this thread's team ([`with_team`]) if it has one, else on
/// rayon. Returns when every task has run; a task's panic is re-raised here.
pub fn par_tasks(n: usize, f: impl Fn(usize) + Sync) {
    if n <= 1 || !OWNER.get() {
        if n == 1 {
            f(0);
        } else {
            (0..n).into_par_iter().for_each(&f);
        }
        return;
    }
    let team = team();
    let job = Job {
        f: &f,
        n,
        next: AtomicUsize::new(0),
        done: AtomicUsize::new(0),
        panicked: AtomicBool::new(false),
    };
    // SAFETY (lifetime erased): the job is unpublished and no helper holds it (busy = 0) before
    // this function returns or unwinds past it (`work` catches panics, so nothing unwinds
    // between publishing and the wait below).
    let ptr = &job as *const Job<'_> as *mut Job<'static>;
    team.current.store(ptr, SeqCst);
    job.work();
    // A helper still on a task; if it stays long, it may be waiting for a core.
    let mut backoff = Backoff::new();
    while job.done.load(SeqCst) < n {
        backoff.wait();
    }
    team.current.store(std::ptr::null_mut(), SeqCst);
    while team.busy.load(SeqCst) != 0 {
        std::hint::spin_loop();
    }
    if job.panicked.load(SeqCst) {
        resume_unwind(Box::new("a par_tasks task panicked"));
    }
}

/// `f(i, chunk)` for the consecutive `chunk`-value chunks of `data` (the last may be shorter),
/// in parallel as [`par_tasks`].
pub fn par_chunks<T: Send>(data: &mut [T], chunk: usize, f: impl Fn(usize, &mut [T]) + Sync) {
    assert!(chunk > 0, "par_chunks: zero chunk");
    let (len, n) = (data.len(), data.len().div_ceil(chunk));
    struct Base<T>(*mut T);
    // SAFETY: tasks touch disjoint chunks of the slice.
    unsafe impl<T: Send> Sync for Base<T> {}
    let base = Base(data.as_mut_ptr());
    par_tasks(n, |i| {
        let base = &base;
        let (lo, hi) = (i * chunk, ((i + 1) * chunk).min(len));
        // SAFETY: chunk i is in bounds and no other task takes it.
        f(i, unsafe {
            std::slice::from_raw_parts_mut(base.0.add(lo), hi - lo)
        })
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every task runs exactly once, inside and outside a team, for many short regions; a panic
    /// in a task reaches the caller and leaves the team usable.
    #[test]
    fn tasks_run_once_and_panics_propagate() {
        let check = || {
            for n in [0usize, 1, 2, 7, 64, 1000] {
                let hits: Vec<AtomicUsize> = (0..n).map(|_| AtomicUsize::new(0)).collect();
                par_tasks(n, |i| {
                    hits[i].fetch_add(1, SeqCst);
                });
                assert!(hits.iter().all(|h| h.load(SeqCst) == 1), "n = {n}");
            }
            let mut v: Vec<usize> = vec![0; 1003];
            par_chunks(&mut v, 10, |i, c| c.iter_mut().for_each(|x| *x += i + 1));
            assert!(v.iter().enumerate().all(|(j, &x)| x == j / 10 + 1));
        };
        check();
        with_team(|| {
            for _ in 0..200 {
                check();
            }
            let r = catch_unwind(|| {
                par_tasks(16, |i| {
                    if i == 5 {
                        panic!("task 5");
                    }
                })
            });
            assert!(r.is_err(), "the panic reached the caller");
            check();
        });
        assert!(!OWNER.get());
        without_team(|| {
            with_team(|| assert!(!active(), "without_team turns the team off"));
            check();
        });
        with_team(|| {
            assert!(active() || rayon::current_num_threads() < 2 || DISABLED.load(SeqCst) > 0)
        });
    }
}
