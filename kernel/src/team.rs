//! A team of threads that stay awake between the passes of a step (issue 17).
//!
//! Rayon puts an idle worker to sleep within microseconds, and a step of the CPU backend
//! is four parallel passes with short serial parts between them: at two threads the
//! helper slept at the end of nearly every pass and woke late for the next (measured on
//! the 2-vCPU VM: about 150 µs a step lost, whatever the scene's size — 1.07× from one
//! to two threads on a 459-monomer ball, 1.16× on 2,123). A team's helpers spin between
//! passes instead (up to `SPIN`, then they park until the next pass), and a pass hands
//! out its chunks one at a time to whichever thread asks (the caller too), so a slow
//! share is shared. Results go to the chunk's slot: sums are taken in chunk order, the
//! same bits as with rayon and at any thread count.
//!
//! Opt-in (`dedicate_threads`): spinning threads suit a process that runs one
//! simulation on the whole machine (`collide`, `simulate`, `bench kernel`, a worker),
//! not many at once (tests, map benches), where they would take cores from rayon's
//! workers. At most one team exists per process; a simulation that finds it taken uses
//! rayon.

use std::any::Any;
use std::marker::PhantomData;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering::*};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// How long a helper spins for the next pass before it parks.
pub const SPIN: Duration = Duration::from_millis(1);

static DEDICATED: AtomicBool = AtomicBool::new(false);
static TAKEN: AtomicBool = AtomicBool::new(false);

/// Let CPU simulations made from now on step with a team of their own (`Team`) instead
/// of rayon's pool, of as many threads as the rayon pool they first run in.
pub fn dedicate_threads(on: bool) {
    DEDICATED.store(on, SeqCst);
}

/// Whether `dedicate_threads` is on.
pub fn dedicated() -> bool {
    DEDICATED.load(SeqCst)
}

/// Set in `inside` while the caller writes the next pass.
const LOCK: usize = usize::MAX / 2;

type Job<'a> = &'a (dyn Fn(usize) + Sync);

struct Shared {
    /// Bumped for every pass.
    generation: AtomicUsize,
    /// Helpers between reading the pass and leaving it (`LOCK` added while it is written).
    inside: AtomicUsize,
    /// Per thread, the chunks of its share not yet taken: front << 32 | end. A thread
    /// takes its own from the front, then the others' from the back.
    shares: Vec<AtomicU64>,
    finished: AtomicUsize,
    /// The pass: a pointer to the caller's `Job`, valid while the pass runs.
    job: AtomicPtr<()>,
    sleepers: AtomicUsize,
    quit: AtomicBool,
    /// The first panic of a pass's chunk, raised again by `run` once every chunk is done
    /// (a helper that died would leave the pass waiting, a caller that unwound early
    /// would leave the helpers with a dangling job).
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

/// The threads of a team (the caller of `run` is one more).
pub struct Team {
    shared: Arc<Shared>,
    helpers: Vec<std::thread::JoinHandle<()>>,
}

impl Team {
    /// A team of `threads` threads in all (the caller and `threads − 1` helpers), or None
    /// where one thread is asked for or the process's team is in use.
    pub fn take(threads: usize) -> Option<Team> {
        if threads < 2 || TAKEN.swap(true, SeqCst) {
            return None;
        }
        let shared = Arc::new(Shared {
            generation: AtomicUsize::new(0),
            inside: AtomicUsize::new(0),
            shares: (0..threads).map(|_| AtomicU64::new(0)).collect(),
            finished: AtomicUsize::new(0),
            job: AtomicPtr::new(std::ptr::null_mut()),
            sleepers: AtomicUsize::new(0),
            quit: AtomicBool::new(false),
            panic: Mutex::new(None),
        });
        let helpers = (1..threads)
            .map(|k| {
                let s = shared.clone();
                std::thread::Builder::new()
                    .name(format!("bouncemap-team-{k}"))
                    .spawn(move || helper(&s, k))
                    .expect("a team thread")
            })
            .collect();
        Some(Team { shared, helpers })
    }

    /// Threads in the team, the caller included.
    pub fn threads(&self) -> usize {
        self.helpers.len() + 1
    }

    /// `f(i)` for every i in 0..count, on the team's threads and the caller's; returns
    /// when every call has returned.
    pub fn run(&self, count: usize, f: &(dyn Fn(usize) + Sync)) {
        let s = &*self.shared;
        let job: Job = f;
        // Wait for the helpers still leaving the last pass, then write this one.
        while s.inside.compare_exchange_weak(0, LOCK, Acquire, Relaxed).is_err() {
            std::hint::spin_loop();
        }
        s.job.store(&job as *const Job as *mut (), Relaxed);
        let t = s.shares.len();
        for (k, share) in s.shares.iter().enumerate() {
            share.store(((k * count / t) as u64) << 32 | ((k + 1) * count / t) as u64, Relaxed);
        }
        s.finished.store(0, Relaxed);
        s.generation.fetch_add(1, SeqCst);
        s.inside.fetch_sub(LOCK, Release);
        if s.sleepers.load(SeqCst) > 0 {
            for h in &self.helpers {
                h.thread().unpark();
            }
        }
        take_chunks(s, 0, &mut |i| f(i));
        // No pass returns before its last call (the helpers hold `job` until then).
        while s.finished.load(Acquire) < count {
            std::hint::spin_loop();
        }
        if let Some(p) = s.panic.lock().unwrap_or_else(|e| e.into_inner()).take() {
            resume_unwind(p);
        }
    }

    /// `f(i)` for every i in 0..count, the results in index order.
    pub fn map<R: Send + Sync>(&self, count: usize, f: impl Fn(usize) -> R + Sync) -> Vec<R> {
        let slots: Vec<OnceLock<R>> = (0..count).map(|_| OnceLock::new()).collect();
        self.run(count, &|i| {
            let _ = slots[i].set(f(i));
        });
        slots.into_iter().map(|s| s.into_inner().expect("every chunk ran")).collect()
    }
}

/// Thread `me` runs the chunks of its share from the front, then takes what is left of
/// the others' from the back: with the same shares in every pass a thread works on the
/// same particles and contacts pass after pass (their lines stay in its cache, not the
/// other core's), and a slow share is still shared.
fn take_chunks(s: &Shared, me: usize, run: &mut dyn FnMut(usize)) {
    let t = s.shares.len();
    for k in (0..t).map(|k| (me + k) % t) {
        let share = &s.shares[k];
        loop {
            let v = share.load(Acquire);
            let (front, end) = (v >> 32, v & 0xffff_ffff);
            if front >= end {
                break;
            }
            let (next, i) = if k == me { ((front + 1) << 32 | end, front) } else { (front << 32 | (end - 1), end - 1) };
            if share.compare_exchange_weak(v, next, AcqRel, Acquire).is_ok() {
                if let Err(p) = catch_unwind(AssertUnwindSafe(|| run(i as usize))) {
                    s.panic.lock().unwrap_or_else(|e| e.into_inner()).get_or_insert(p);
                }
                s.finished.fetch_add(1, Release);
            }
        }
    }
}

fn helper(s: &Shared, me: usize) {
    let mut seen = 0;
    loop {
        // Wait for a new pass: spin for SPIN, then park until one comes.
        let mut since = Instant::now();
        let mut spins = 0u32;
        loop {
            if s.quit.load(Acquire) {
                return;
            }
            if s.generation.load(SeqCst) != seen {
                break;
            }
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(256) || since.elapsed() < SPIN {
                std::hint::spin_loop();
                continue;
            }
            s.sleepers.fetch_add(1, SeqCst);
            if s.generation.load(SeqCst) == seen && !s.quit.load(SeqCst) {
                std::thread::park();
            }
            s.sleepers.fetch_sub(1, SeqCst);
            since = Instant::now();
        }
        if s.inside.fetch_add(1, Acquire) >= LOCK {
            // The caller is writing the pass: come back when it is written.
            s.inside.fetch_sub(1, Relaxed);
            std::hint::spin_loop();
            continue;
        }
        let generation = s.generation.load(SeqCst);
        let job = s.job.load(Relaxed) as *const Job;
        // SAFETY: a chunk is taken only before the pass has finished, so the caller is
        // still in `run` and its `Job` alive (it returns only when every taken chunk has
        // run); `inside` keeps it from writing another pass meanwhile.
        take_chunks(s, me, &mut |i| unsafe { (*job)(i) });
        s.inside.fetch_sub(1, Release);
        seen = generation;
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        self.shared.quit.store(true, SeqCst);
        for h in self.helpers.drain(..) {
            h.thread().unpark();
            let _ = h.join();
        }
        TAKEN.store(false, SeqCst);
    }
}

/// A mutable slice handed out in chunks of `size` by index to the threads of a pass.
pub struct Chunks<'a, T> {
    ptr: *mut T,
    len: usize,
    size: usize,
    _slice: PhantomData<&'a mut [T]>,
}

// SAFETY: the chunks are disjoint; `get` requires each index to be taken once per pass.
unsafe impl<T: Send> Send for Chunks<'_, T> {}
unsafe impl<T: Send> Sync for Chunks<'_, T> {}

impl<'a, T> Chunks<'a, T> {
    pub fn new(slice: &'a mut [T], size: usize) -> Self {
        Chunks { ptr: slice.as_mut_ptr(), len: slice.len(), size, _slice: PhantomData }
    }

    /// How many chunks (the last may be shorter).
    pub fn count(&self) -> usize {
        self.len.div_ceil(self.size)
    }

    /// Chunk `i`.
    ///
    /// # Safety
    /// No other reference to chunk `i` may be alive (each index once per pass).
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn get(&self, i: usize) -> &'a mut [T] {
        let start = i * self.size;
        assert!(start < self.len, "chunk {i} of {}", self.count());
        let end = (start + self.size).min(self.len);
        std::slice::from_raw_parts_mut(self.ptr.add(start), end - start)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every index runs once per pass, across many passes back to back (the helpers
    /// spinning) and after a pause long enough for them to park.
    #[test]
    fn every_chunk_runs_once_per_pass() {
        let team = Team::take(3).expect("the process's team");
        assert!(Team::take(2).is_none(), "one team per process");
        let hits: Vec<AtomicUsize> = (0..97).map(|_| AtomicUsize::new(0)).collect();
        for pass in 0..2000 {
            if pass == 1000 {
                std::thread::sleep(SPIN * 3);
            }
            team.run(hits.len(), &|i| {
                hits[i].fetch_add(1, Relaxed);
            });
            assert!(hits.iter().all(|h| h.load(Relaxed) == pass + 1), "pass {pass}");
        }
        let squares = team.map(1000, |i| i * i);
        assert_eq!(squares, (0..1000).map(|i| i * i).collect::<Vec<_>>());
        let mut data: Vec<u32> = (0..1000).collect();
        let chunks = Chunks::new(&mut data, 64);
        team.run(chunks.count(), &|i| {
            // SAFETY: each index once.
            for x in unsafe { chunks.get(i) } {
                *x += 1;
            }
        });
        assert_eq!(data, (1..1001).collect::<Vec<_>>());
        // A chunk that panics (on whichever thread) fails the pass on the caller, after
        // every other chunk ran; the team goes on.
        let ran = AtomicUsize::new(0);
        let r = catch_unwind(AssertUnwindSafe(|| {
            team.run(50, &|i| {
                ran.fetch_add(1, Relaxed);
                assert!(i != 7, "chunk 7");
            })
        }));
        assert!(r.is_err(), "the panic reached the caller");
        assert_eq!(ran.load(Relaxed), 50);
        assert_eq!(team.map(10, |i| i + 1), (1..11).collect::<Vec<_>>());
        drop(team);
        assert!(Team::take(2).is_some(), "given back on drop");
    }
}
