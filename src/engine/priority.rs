//! Background threads run at a lower scheduling priority than the threads that answer requests.
//!
//! The learner's metric refreshes (a 1280² Cholesky factorisation, its inverse and every node re-whitened, a few
//! hundred milliseconds of one core) would otherwise take a core from the inference runtime's threads while a
//! robot waits for an answer; on a 2-core machine that doubles the classify latency for as long as they run.
//! At nice 10 the kernel's fair scheduler gives the learner about a tenth of a core's weight against a request
//! thread, and all of the idle time. (The held-out model's refits stay at normal priority: answers are only
//! calibrated once a refit has caught up with the learner.)

/// How much lower than the request threads (the nice value added to the calling thread).
const BACKGROUND_NICENESS: i32 = 10;

/// Lowers the calling thread's scheduling priority; logs and carries on where the system refuses.
pub fn run_in_background() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: gettid has no preconditions; setpriority on the calling thread's id changes only that
        // thread's niceness (on Linux, PRIO_PROCESS with a thread id addresses one thread).
        let result = unsafe {
            let tid = libc::gettid();
            libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, BACKGROUND_NICENESS)
        };
        if result != 0 {
            tracing::debug!(
                error = %std::io::Error::last_os_error(),
                "cannot lower the priority of a background thread"
            );
        }
    }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    #[test]
    fn a_background_thread_runs_nicer_than_its_parent() {
        // SAFETY: as above; getpriority reads the calling thread's niceness.
        let niceness =
            || unsafe { libc::getpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t) };
        let parent = niceness();
        let child = std::thread::spawn(move || {
            super::run_in_background();
            niceness()
        })
        .join()
        .unwrap();
        assert_eq!(child, (parent + super::BACKGROUND_NICENESS).min(19));
        assert_eq!(niceness(), parent, "only the calling thread changes");
    }
}
