//! The persistent worker threads that score one decision on `node.threads`
//! threads (docs/decision-node.md, "One decision").
//!
//! An [`crate::decide::Engine`] starts `threads - 1` workers once, when it
//! is built, and keeps them until it is dropped; every decision hands its
//! blocks to them over one channel per worker and waits for one completion
//! per block on a shared channel ([`Pool::run`]). Before this, each decision
//! started and joined fresh scoped threads. Which block runs on which thread
//! is fixed (block 0 on the calling thread, block i on worker i - 1), and
//! the caller reduces the blocks' results in block order after
//! [`Pool::run`] returns, so nothing a decision computes depends on the pool.
//!
//! A panic in a block is caught on the worker, the worker stays alive, and
//! [`Pool::run`] re-raises the first panic (in block order) on the calling
//! thread after every block has finished.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;

/// One block to run: its closure, borrowed for the duration of one
/// [`Pool::run`], with the lifetime erased.
struct Job {
    index: usize,
    task: *mut (dyn FnMut() + Send + 'static),
}

// SAFETY: the closure behind `task` is `Send`; `Pool::run` does not return
// (nor unwind) before the worker has reported that it finished with it.
unsafe impl Send for Job {}

type Done = (usize, Result<(), Box<dyn Any + Send>>);

struct Inner {
    jobs: Vec<Sender<Job>>,
    done: Receiver<Done>,
}

/// `threads - 1` persistent worker threads (none for one thread).
pub struct Pool {
    inner: Mutex<Inner>,
    handles: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool").field("workers", &self.handles.len()).finish()
    }
}

/// A shared handle to a pool (an engine's clones share its workers; [`Pool::run`]
/// serialises concurrent callers).
pub type SharedPool = Arc<Pool>;

impl Pool {
    /// Starts `workers` threads (`ob-score-1`, ...). A worker that cannot be
    /// started is left out; its blocks then run on the calling thread.
    pub fn new(workers: usize) -> Self {
        let (done_tx, done) = channel::<Done>();
        let mut jobs = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        for i in 0..workers {
            let (tx, rx) = channel::<Job>();
            let done_tx = done_tx.clone();
            let spawned = std::thread::Builder::new().name(format!("ob-score-{}", i + 1)).spawn(move || {
                while let Ok(job) = rx.recv() {
                    // SAFETY: `Pool::run` keeps the closure alive and borrowed
                    // for this worker alone until it receives the completion below.
                    let r = catch_unwind(AssertUnwindSafe(|| unsafe { (*job.task)() }));
                    if done_tx.send((job.index, r)).is_err() {
                        break;
                    }
                }
            });
            if let Ok(h) = spawned {
                jobs.push(tx);
                handles.push(h);
            }
        }
        Self { inner: Mutex::new(Inner { jobs, done }), handles }
    }

    /// Worker threads running.
    pub fn workers(&self) -> usize {
        self.handles.len()
    }

    /// [`Pool::run`] over closures of one type (the per-block closures of a
    /// decision): `tasks[0]` here, `tasks[i]` on worker i - 1.
    pub fn run_each<F: FnMut() + Send>(&self, tasks: &mut [F]) {
        let mut dyns: Vec<&mut (dyn FnMut() + Send)> =
            tasks.iter_mut().map(|t| t as &mut (dyn FnMut() + Send)).collect();
        self.run(&mut dyns);
    }

    /// Runs `tasks[0]` on the calling thread and `tasks[i]` on worker i - 1
    /// (on the calling thread, after `tasks[0]`, where there is no such
    /// worker), and returns when all have finished. A panic in any task is
    /// re-raised here after all have finished (the first in task order).
    pub fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        let Some((first, rest)) = tasks.split_first_mut() else { return };
        let inner = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        let mut waiting = Waiting { done: &inner.done, left: 0, panics: Vec::new() };
        let mut inline = Vec::new();
        for (i, task) in rest.iter_mut().enumerate() {
            let sent = inner.jobs.get(i).is_some_and(|tx| {
                let ptr: *mut (dyn FnMut() + Send + '_) = &mut **task;
                // SAFETY: only the lifetime is erased; `waiting` blocks (on
                // return and on unwind) until the worker has finished with it.
                let task = unsafe {
                    std::mem::transmute::<*mut (dyn FnMut() + Send + '_), *mut (dyn FnMut() + Send + 'static)>(ptr)
                };
                tx.send(Job { index: i + 1, task }).is_ok()
            });
            if sent {
                waiting.left += 1;
            } else {
                inline.push(i + 1);
            }
        }
        let mut panics = Vec::new();
        if let Err(p) = catch_unwind(AssertUnwindSafe(&mut **first)) {
            panics.push((0, p));
        }
        for i in inline {
            if let Err(p) = catch_unwind(AssertUnwindSafe(&mut *rest[i - 1])) {
                panics.push((i, p));
            }
        }
        waiting.wait();
        panics.append(&mut waiting.panics);
        drop(waiting);
        drop(inner);
        if let Some((_, p)) = panics.into_iter().min_by_key(|(i, _)| *i) {
            resume_unwind(p);
        }
    }
}

/// Completions still owed to one [`Pool::run`]; waits for them when dropped.
struct Waiting<'a> {
    done: &'a Receiver<Done>,
    left: usize,
    panics: Vec<(usize, Box<dyn Any + Send>)>,
}

impl Waiting<'_> {
    fn wait(&mut self) {
        while self.left > 0 {
            match self.done.recv() {
                Ok((index, r)) => {
                    self.left -= 1;
                    if let Err(p) = r {
                        self.panics.push((index, p));
                    }
                }
                // Every worker is gone: none can still hold a task.
                Err(_) => self.left = 0,
            }
        }
    }
}

impl Drop for Waiting<'_> {
    fn drop(&mut self) {
        self.wait();
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        self.inner.get_mut().unwrap_or_else(PoisonError::into_inner).jobs.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_task_runs_once_on_its_thread() {
        let pool = Pool::new(2);
        assert_eq!(pool.workers(), 2);
        for round in 0..100_u64 {
            let mut out = [0_u64; 4];
            let mut names = [const { None::<String> }; 4];
            let mut tasks: Vec<_> = out
                .iter_mut()
                .zip(&mut names)
                .enumerate()
                .map(|(i, (o, n))| {
                    move || {
                        *o = round * 10 + i as u64;
                        *n = std::thread::current().name().map(str::to_owned);
                    }
                })
                .collect();
            pool.run_each(&mut tasks);
            drop(tasks);
            assert_eq!(out, [round * 10, round * 10 + 1, round * 10 + 2, round * 10 + 3]);
            assert_eq!(names[1].as_deref(), Some("ob-score-1"));
            assert_eq!(names[2].as_deref(), Some("ob-score-2"));
            // No third worker: block 3 runs on the calling thread, like block 0.
            assert_eq!(names[3], names[0]);
        }
    }

    #[test]
    fn a_panicking_task_is_reraised_after_all_finish_and_the_pool_survives() {
        let pool = Pool::new(1);
        let mut finished = false;
        let r = catch_unwind(AssertUnwindSafe(|| {
            let mut a = || {};
            let mut b = || {
                std::thread::sleep(std::time::Duration::from_millis(20));
                finished = true;
                panic!("block 1");
            };
            pool.run(&mut [&mut a, &mut b]);
        }));
        assert!(r.is_err());
        assert!(finished);
        let mut hit = 0;
        let mut a = || {};
        let mut b = || hit += 1;
        pool.run(&mut [&mut a, &mut b]);
        assert_eq!(hit, 1);
    }
}
