//! One pool of worker threads for the commands that run many independent jobs (`hil
//! compare`'s runs, `hil fit`'s cells of one evaluation).
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

/// Runs `job` on every item with up to `n_jobs` threads (at least one, at most one per item)
/// and returns the results in the order of `items`, whatever order the jobs finished in.
///
/// The items are handed out in their order, one at a time, to whichever thread is free.
/// Once `stop` is set no further item is started (those running finish); the items never
/// started have `None`. Without a stop flag every result is `Some`.
pub fn run_jobs<T: Sync, R: Send>(
    n_jobs: usize,
    items: &[T],
    stop: Option<&AtomicBool>,
    job: impl Fn(&T) -> R + Sync,
) -> Vec<Option<R>> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<R>>> = Mutex::new(items.iter().map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..n_jobs.min(items.len()).max(1) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                if i >= items.len() || stop.is_some_and(|s| s.load(Ordering::SeqCst)) {
                    break;
                }
                let r = job(&items[i]);
                results.lock().unwrap_or_else(|p| p.into_inner())[i] = Some(r);
            });
        }
    });
    results.into_inner().unwrap_or_else(|p| p.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_in_input_order() {
        let items: Vec<u64> = (0..50).collect();
        // later items finish first
        let out = run_jobs(4, &items, None, |&i| {
            std::thread::sleep(std::time::Duration::from_micros((50 - i) * 100));
            i * i
        });
        assert_eq!(out, items.iter().map(|i| Some(i * i)).collect::<Vec<_>>());
        assert_eq!(run_jobs(8, &[] as &[u8], None, |&x| x), Vec::<Option<u8>>::new());
        assert_eq!(run_jobs(0, &[3], None, |&x| x + 1), vec![Some(4)]);
    }

    #[test]
    fn a_stop_starts_no_further_item() {
        let stop = AtomicBool::new(false);
        let out = run_jobs(1, &[1, 2, 3], Some(&stop), |&x| {
            if x == 2 {
                stop.store(true, Ordering::SeqCst);
            }
            x
        });
        assert_eq!(out, vec![Some(1), Some(2), None]);
    }
}
