//! The one parallel map the crates' batch calls use: scoped threads inside the call, contiguous blocks, results
//! in index order (so they do not depend on the thread count).

/// `f(i)` for `i` in `0..n`, in order, on up to `threads` scoped threads in contiguous blocks (on the calling
/// thread where one is enough).
///
/// # Panics
/// Where `f` panics.
pub fn par_map<T: Send>(n: usize, threads: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let threads = threads.clamp(1, n.max(1));
    if threads == 1 {
        return (0..n).map(f).collect();
    }
    let block = n.div_ceil(threads);
    let f = &f;
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..n)
            .step_by(block)
            .map(|start| scope.spawn(move || (start..(start + block).min(n)).map(f).collect::<Vec<T>>()))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use super::par_map;

    #[test]
    fn results_are_in_index_order_whatever_the_threads() {
        let one = par_map(1001, 1, |i| i * i);
        for threads in [2, 3, 7, 2000] {
            assert_eq!(par_map(1001, threads, |i| i * i), one);
        }
        assert!(par_map(0, 4, |i| i).is_empty());
    }
}
