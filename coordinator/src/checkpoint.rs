//! When a run writes its checkpoint: the policy file at `--out` and its report.
//!
//! Writing is not free. A hard-move(16) policy file is 37 MB of JSON; encoding and
//! writing it after each of its 15 iterations was most of the coordinator's CPU once the
//! crosses ran on the workers. So a [`Checkpointer`] writes after an iteration only when
//! both hold:
//! - `every` seconds have passed since the last write (`--checkpoint-every`, default
//!   [`DEFAULT_EVERY_SECONDS`]);
//! - at least [`COST_FACTOR`] times the last write's own duration has passed, so writing
//!   takes at most about 1/COST_FACTOR of the run whatever the file's size.
//!
//! `every = 0` writes after every iteration, whatever a write costs.
//!
//! The final state is always written. A SIGINT or SIGTERM (Ctrl-C, `systemctl stop`)
//! writes the last completed iteration of every active run before the process exits
//! with 128 + the signal number ([`flush_on_signal`]); so an interrupted run loses only
//! the iteration in progress, and a crash (SIGKILL, power loss) at most `every` seconds.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock, Weak};
use std::time::{Duration, Instant};

use crate::policy_file::PolicyFile;
use crate::run::{Run, RunReport};
use crate::ttpi::TrainState;

/// Default of `--checkpoint-every`, seconds.
pub const DEFAULT_EVERY_SECONDS: f64 = 10.0;

/// A write waits at least this many times the previous write's duration.
pub const COST_FACTOR: u32 = 20;

/// `--checkpoint-every`, shared by `ttpi train` and `ttpi sweep`.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct CheckpointArgs {
    /// Seconds between checkpoints (the policy file at --out and its report, rewritten
    /// after an iteration once this long has passed, and at least 20 times the last
    /// write's own time; always at the end; on SIGINT / SIGTERM the last completed
    /// iteration is written before exiting). 0: after every iteration
    #[arg(long, value_name = "SECONDS", default_value_t = DEFAULT_EVERY_SECONDS)]
    pub checkpoint_every: f64,
}

impl CheckpointArgs {
    /// The interval, checked: a command refuses a bad one at startup, before any job.
    pub fn every(&self) -> Result<Duration, String> {
        interval(self.checkpoint_every)
    }
}

/// `seconds` as an interval; a negative or non-finite one is an error naming the flag.
fn interval(seconds: f64) -> Result<Duration, String> {
    if seconds.is_finite() && seconds >= 0.0 {
        Ok(Duration::from_secs_f64(seconds))
    } else {
        Err(format!(
            "--checkpoint-every {seconds} is not a number of seconds >= 0"
        ))
    }
}

/// The part of a run a checkpoint needs besides the state (a copy, so that the signal
/// thread can write without the run).
struct Header {
    system: String,
    params: std::collections::BTreeMap<String, String>,
    cfg: crate::config::TtpiConfig,
}

struct Progress {
    /// The last completed iteration's state and the run's seconds then.
    latest: Option<(Arc<TrainState>, f64)>,
    /// Iterations in the checkpoint on disk (None: none written by this run).
    written: Option<usize>,
    /// When the last write ended, and how long it took.
    last_write: Option<(Instant, Duration)>,
}

/// Writes one run's checkpoints (see the module doc). `Sync`: the signal thread writes
/// through the same lock, so a file is never written twice at once.
pub struct Checkpointer {
    out: PathBuf,
    every: Duration,
    started: Instant,
    header: Header,
    progress: Mutex<Progress>,
}

impl Checkpointer {
    /// A checkpointer of `run` writing to `out` at most every `every_seconds` (0: after
    /// every iteration), registered for [`flush_on_signal`]. A negative or non-finite
    /// interval is an error.
    pub fn new(run: &Run, out: &Path, every_seconds: f64) -> Result<Arc<Self>, String> {
        let c = Arc::new(Checkpointer {
            out: out.to_path_buf(),
            every: interval(every_seconds)?,
            started: Instant::now(),
            header: Header {
                system: run.system.clone(),
                params: run.params.clone(),
                cfg: run.cfg.clone(),
            },
            progress: Mutex::new(Progress {
                latest: None,
                written: None,
                last_write: None,
            }),
        });
        let mut active = registry().lock().map_err(|_| "checkpoint registry poisoned")?;
        active.retain(|w| w.strong_count() > 0);
        active.push(Arc::downgrade(&c));
        Ok(c)
    }

    /// After an iteration: records `st` (all sessions' `seconds` so far) and writes it
    /// if a write is due. O(1), plus the write when due.
    pub fn iteration(&self, st: &Arc<TrainState>, seconds: f64) -> Result<(), String> {
        let mut p = self.progress.lock().map_err(|_| "checkpoint state poisoned")?;
        p.latest = Some((st.clone(), seconds));
        let since = p.last_write.map_or(self.started.elapsed(), |(t, _)| t.elapsed());
        // 0 asks for every iteration, whatever a write costs.
        let cost = match p.last_write {
            Some((_, d)) if !self.every.is_zero() => d * COST_FACTOR,
            _ => Duration::ZERO,
        };
        if since >= self.every && since >= cost {
            self.write(&mut p)?;
        }
        Ok(())
    }

    /// At the end of the run: writes the final state (the report always, the policy
    /// file unless it holds this state already).
    pub fn finish(&self, st: &Arc<TrainState>, seconds: f64) -> Result<(), String> {
        let mut p = self.progress.lock().map_err(|_| "checkpoint state poisoned")?;
        p.latest = Some((st.clone(), seconds));
        if p.written == Some(st.history.len()) {
            return self.report(st, seconds).save(&RunReport::path_for(&self.out));
        }
        self.write(&mut p)
    }

    /// Writes the last completed iteration unless it is on disk; returns the lock (held,
    /// so that no other write starts before the signal thread's exit) and the
    /// iterations the checkpoint holds (None: no iteration completed).
    fn flush(&self) -> (Option<MutexGuard<'_, Progress>>, Result<Option<usize>, String>) {
        let Ok(mut p) = self.progress.lock() else {
            return (None, Err("checkpoint state poisoned".into()));
        };
        let done = p.latest.as_ref().map(|(s, _)| s.history.len());
        let res = if done.is_some() && p.written != done {
            self.write(&mut p).map(|()| done)
        } else {
            Ok(done)
        };
        (Some(p), res)
    }

    fn write(&self, p: &mut Progress) -> Result<(), String> {
        let Some((st, seconds)) = p.latest.clone() else {
            return Ok(());
        };
        let t0 = Instant::now();
        PolicyFile::save_state(
            &self.header.system,
            &self.header.params,
            &self.header.cfg,
            &st,
            &self.out,
        )?;
        self.report(&st, seconds).save(&RunReport::path_for(&self.out))?;
        p.written = Some(st.history.len());
        p.last_write = Some((Instant::now(), t0.elapsed()));
        Ok(())
    }

    fn report(&self, st: &TrainState, seconds: f64) -> RunReport {
        RunReport {
            system: self.header.system.clone(),
            params: self.header.params.clone(),
            config: self.header.cfg.clone(),
            stop: st.stop,
            train_seconds: seconds,
            iterations: st.history.clone(),
        }
    }
}

fn registry() -> &'static Mutex<Vec<Weak<Checkpointer>>> {
    static ACTIVE: OnceLock<Mutex<Vec<Weak<Checkpointer>>>> = OnceLock::new();
    ACTIVE.get_or_init(|| Mutex::new(Vec::new()))
}

/// From now on, a SIGINT or SIGTERM writes every active run's last completed iteration
/// (each [`Checkpointer`] alive), says so on stderr, and exits with 128 + the signal
/// number. Call it before this process starts any other thread: the signals are blocked
/// here and in every thread started later, and one thread waits for them (a thread
/// started earlier would still take the default action: exit at once, as before).
/// A second signal while the checkpoints are written exits at once. Idempotent.
#[cfg(unix)]
pub fn flush_on_signal() {
    static INSTALLED: OnceLock<()> = OnceLock::new();
    INSTALLED.get_or_init(|| {
        // SAFETY: plain signal-set calls on a set we own; pthread_sigmask only changes
        // this thread's mask (inherited by the threads it starts).
        let set = unsafe {
            let mut set: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            libc::sigaddset(&mut set, libc::SIGINT);
            libc::sigaddset(&mut set, libc::SIGTERM);
            libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            set
        };
        let spawned = std::thread::Builder::new()
            .name("checkpoint-on-signal".into())
            .spawn(move || {
                let mut sig = 0;
                // SAFETY: sigwait on the set blocked above, into a local.
                while unsafe { libc::sigwait(&set, &mut sig) } != 0 {}
                // A second signal now reaches this thread, whose mask lets it through,
                // and takes its default action (exit).
                // SAFETY: as above; unblocks the set in this thread only.
                unsafe {
                    libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
                }
                let active: Vec<Arc<Checkpointer>> = registry()
                    .lock()
                    .map(|a| a.iter().filter_map(Weak::upgrade).collect())
                    .unwrap_or_default();
                let mut guards = Vec::new();
                for c in &active {
                    let (guard, res) = c.flush();
                    let out = c.out.display();
                    match res {
                        Ok(Some(n)) => eprintln!(
                            "interrupted: checkpoint of {n} iterations in {out}; continue with --resume {out}"
                        ),
                        Ok(None) => eprintln!("interrupted before the first iteration of {out}"),
                        Err(e) => eprintln!("interrupted: the checkpoint {out} was not written: {e}"),
                    }
                    guards.push(guard);
                }
                std::process::exit(128 + sig);
            });
        if let Err(e) = spawned {
            tracing::warn!("no checkpoint on SIGINT / SIGTERM: cannot start its thread: {e}");
            // SAFETY: as above: the default action again.
            unsafe {
                libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
            }
        }
    });
}

/// Without unix signals: nothing (the default action ends the process).
#[cfg(not(unix))]
pub fn flush_on_signal() {}

#[cfg(test)]
mod tests {
    use super::*;

    fn iterations_on_disk(path: &Path) -> Option<usize> {
        PolicyFile::load(path).ok().map(|f| f.state.history.len())
    }

    #[test]
    fn zero_writes_every_iteration_and_a_long_interval_only_the_end() {
        let mut run = crate::run::small_test_run(3);
        let mut states = Vec::new();
        run.train(&mut |_, st, secs| {
            states.push((st.clone(), secs));
            Ok(())
        })
        .unwrap();
        assert_eq!(states.len(), 3);
        let dir = std::env::temp_dir().join(format!("ttpi-checkpoint-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (every, end) = (dir.join("every.json"), dir.join("end.json"));
        let each = Checkpointer::new(&run, &every, 0.0).unwrap();
        let rare = Checkpointer::new(&run, &end, 3600.0).unwrap();
        for (k, (st, secs)) in states.iter().enumerate() {
            each.iteration(st, *secs).unwrap();
            rare.iteration(st, *secs).unwrap();
            assert_eq!(iterations_on_disk(&every), Some(k + 1));
            assert_eq!(iterations_on_disk(&end), None, "written before the interval");
        }
        let (last, secs) = states.last().unwrap();
        rare.finish(last, *secs).unwrap();
        assert_eq!(iterations_on_disk(&end), Some(3));
        // The same final state twice: the files are equal.
        each.finish(last, *secs).unwrap();
        assert_eq!(std::fs::read(&every).unwrap(), std::fs::read(&end).unwrap());
        assert!(Checkpointer::new(&run, &end, f64::NAN).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
