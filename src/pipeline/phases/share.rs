//! Which share of a multi-machine build this process runs (flags, Slurm arrays, Kubernetes
//! Indexed Jobs).

use crate::error::{Error, Result};

/// Which share of a multi-machine build this process runs: explicit flags win, then Slurm job
/// arrays (`SLURM_ARRAY_TASK_ID` / `_COUNT` / `_MIN` / `_MAX`), then Kubernetes Indexed Jobs
/// (`JOB_COMPLETION_INDEX`, with the count in `OXS_WORKERS`). `None` = the whole build.
pub fn worker_share(
    worker: Option<usize>,
    workers: Option<usize>,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<Option<(usize, usize)>> {
    let num = |k: &str| -> Result<Option<usize>> {
        env(k)
            .map(|v| {
                v.trim()
                    .parse::<usize>()
                    .map_err(|_| Error::Invalid(format!("{k}={v:?} is not a number")))
            })
            .transpose()
    };
    let share = match (worker, workers) {
        (Some(i), Some(n)) => Some((i, n)),
        (None, None) => {
            if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
                // With OXS_WORKERS set, the task id is the worker index: a single failed task
                // can be resubmitted (`--array=5`) and keep its share.
                if let Some(n) = num("OXS_WORKERS")? {
                    return check_share(Some((id, n)));
                }
                let count = num("SLURM_ARRAY_TASK_COUNT")?.ok_or_else(|| {
                    Error::Invalid(
                        "SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not".into(),
                    )
                })?;
                let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
                let max = num("SLURM_ARRAY_TASK_MAX")?.unwrap_or(min + count.saturating_sub(1));
                // Worker index = task id - min, which is only a dense 0..N-1 share for a dense array.
                if max + 1 - min != count {
                    return Err(Error::Invalid(format!(
                        "the Slurm array is not dense (ids {min}..={max}, {count} tasks); submit it as --array=0-{}",
                        count.saturating_sub(1)
                    )));
                }
                Some((id - min, count))
            } else if let Some(i) = num("JOB_COMPLETION_INDEX")? {
                let n = num("OXS_WORKERS")?.ok_or_else(|| Error::Invalid("JOB_COMPLETION_INDEX is set but OXS_WORKERS (the job's completions) is not".into()))?;
                Some((i, n))
            } else {
                None
            }
        }
        _ => return Err(Error::Invalid("--worker and --workers go together".into())),
    };
    check_share(share)
}

/// Refuses a share whose index is not below its count.
pub(super) fn check_share(share: Option<(usize, usize)>) -> Result<Option<(usize, usize)>> {
    if let Some((i, n)) = share {
        if n == 0 || i >= n {
            return Err(Error::Invalid(format!(
                "worker {i} of {n} is not a valid share"
            )));
        }
    }
    Ok(share)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            pairs
                .iter()
                .find(|(a, _)| *a == k)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn worker_share_from_flags_slurm_and_kubernetes() {
        assert_eq!(
            worker_share(Some(1), Some(3), &env(&[])).unwrap(),
            Some((1, 3))
        );
        assert_eq!(worker_share(None, None, &env(&[])).unwrap(), None);
        let slurm = [
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "2"),
        ];
        assert_eq!(
            worker_share(None, None, &env(&slurm)).unwrap(),
            Some((2, 3))
        );
        let offset = [
            ("SLURM_ARRAY_TASK_ID", "11"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "10"),
            ("SLURM_ARRAY_TASK_MAX", "12"),
        ];
        assert_eq!(
            worker_share(None, None, &env(&offset)).unwrap(),
            Some((1, 3))
        );
        let sparse = [
            ("SLURM_ARRAY_TASK_ID", "7"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "3"),
            ("SLURM_ARRAY_TASK_MAX", "10"),
        ];
        assert!(worker_share(None, None, &env(&sparse))
            .unwrap_err()
            .to_string()
            .contains("not dense"));
        let rerun = [
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "1"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "1"),
            ("OXS_WORKERS", "3"),
        ];
        assert_eq!(
            worker_share(None, None, &env(&rerun)).unwrap(),
            Some((1, 3))
        );
        let k8s = [("JOB_COMPLETION_INDEX", "4"), ("OXS_WORKERS", "5")];
        assert_eq!(worker_share(None, None, &env(&k8s)).unwrap(), Some((4, 5)));
        assert!(worker_share(None, None, &env(&[("JOB_COMPLETION_INDEX", "4")])).is_err());
        assert!(worker_share(Some(3), Some(3), &env(&[])).is_err());
        assert!(worker_share(Some(1), None, &env(&[])).is_err());
    }
}
