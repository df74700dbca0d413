//! CPU time and memory of this process, for stage timings and run figures.

/// CPU time of the calling thread, in seconds. Stage times are CPU time, not wall time:
/// on a busy machine a preempted thread's wall clock keeps running, and the writer's waits
/// for the disk would count as work.
pub fn thread_cpu_s() -> f64 {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime only writes the timespec it is given, which we own.
        if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            return ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9;
        }
    }
    0.0
}

/// Measures the calling thread's CPU time from `start()`.
#[derive(Clone, Copy)]
pub struct CpuTimer(f64);

impl CpuTimer {
    pub fn start() -> CpuTimer {
        CpuTimer(thread_cpu_s())
    }

    /// CPU seconds since `start()`.
    pub fn secs(&self) -> f64 {
        (thread_cpu_s() - self.0).max(0.0)
    }
}

/// User and system CPU seconds of this whole process so far (all threads, the kernel's
/// share of writes and page faults included).
pub fn process_cpu_s() -> (f64, f64) {
    #[cfg(unix)]
    {
        // SAFETY: getrusage only writes the rusage it is given, which we own.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) } == 0 {
            let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
            return (s(ru.ru_utime), s(ru.ru_stime));
        }
    }
    (0.0, 0.0)
}

/// Peak resident memory of this process (VmHWM), in MB.
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_timer_counts_work_not_sleep() {
        let t = CpuTimer::start();
        std::thread::sleep(std::time::Duration::from_millis(60));
        let slept = t.secs();
        // Work until the timer shows 30 ms (bounded by 10 s of wall time): on a loaded
        // machine the thread gets less of the wall clock, but its CPU time still grows.
        let t = CpuTimer::start();
        let mut x = 0u64;
        let wall = std::time::Instant::now();
        while t.secs() < 0.03 && wall.elapsed().as_secs() < 10 {
            for _ in 0..10_000 {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
        }
        let busy = t.secs();
        assert!(slept < 0.02, "sleeping counted {slept} s of CPU");
        assert!(busy >= 0.03, "10 s of busy work counted only {busy} s");
    }
}
