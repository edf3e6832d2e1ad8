//! The one parallel map the crates' batch calls use: scoped threads inside the call, contiguous blocks, results
//! in index order (so they do not depend on the thread count).

/// `f(i)` for `i` in `0..n`, in order, on up to `threads` scoped threads in contiguous blocks (on the calling
/// thread where one is enough).
///
/// # Panics
/// Where `f` panics.
pub fn par_map<T: Send>(n: usize, threads: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    par_map_with(n, threads, || (), |_, i| f(i))
}

/// [`par_map`] where each block's calls share a scratch state `init` makes (the buffers of a query loop):
/// `f(&mut state, i)`. `f`'s results must not depend on what the state held before.
///
/// # Panics
/// Where `init` or `f` panics.
pub fn par_map_with<S, T: Send>(
    n: usize,
    threads: usize,
    init: impl Fn() -> S + Sync,
    f: impl Fn(&mut S, usize) -> T + Sync,
) -> Vec<T> {
    let threads = threads.clamp(1, n.max(1));
    if threads == 1 {
        let mut state = init();
        return (0..n).map(|i| f(&mut state, i)).collect();
    }
    let block = n.div_ceil(threads);
    let (f, init) = (&f, &init);
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..n)
            .step_by(block)
            .map(|start| {
                scope.spawn(move || {
                    let mut state = init();
                    (start..(start + block).min(n))
                        .map(|i| f(&mut state, i))
                        .collect::<Vec<T>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use super::{par_map, par_map_with};

    #[test]
    fn results_are_in_index_order_whatever_the_threads() {
        let one = par_map(1001, 1, |i| i * i);
        for threads in [2, 3, 7, 2000] {
            assert_eq!(par_map(1001, threads, |i| i * i), one);
        }
        assert!(par_map(0, 4, |i| i).is_empty());
    }

    #[test]
    fn each_thread_gets_its_own_state_and_results_stay_in_index_order() {
        // The state is a buffer the calls reuse; each block's calls see only their own block's earlier ones.
        let run = |threads| {
            par_map_with(1001, threads, Vec::new, |seen: &mut Vec<usize>, i| {
                assert!(seen.iter().all(|&j| j < i), "another block's call in this state");
                seen.push(i);
                i * 3
            })
        };
        let one = run(1);
        assert_eq!(one, (0..1001).map(|i| i * 3).collect::<Vec<_>>());
        for threads in [2, 3, 7, 2000] {
            assert_eq!(run(threads), one);
        }
    }
}
