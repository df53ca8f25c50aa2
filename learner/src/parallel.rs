//! Two independent pieces of an update at once, one on this thread and one on a
//! second. The learner shares its machine with the actors, so libtorch's own
//! intra-op threads (a barrier per op, spinning between them) cost the actors
//! more than they gain; whole networks per thread synchronise a few times per
//! update instead. Each op still runs on one thread, so the results are bit for
//! bit those of running the two pieces one after the other.

/// Runs `here` on this thread and `there` on a pool thread; returns both results.
/// With `parallel` false, runs them one after the other (`here` first).
///
/// The second thread is a long-lived one from rayon's pool: a thread spawned per
/// call cost more than it saved, since libtorch's OpenMP builds a thread team
/// for every new thread that runs an op (measured: 21 vs 109 updates/s).
pub fn join<A, B: Send>(
    parallel: bool,
    here: impl FnOnce() -> A,
    there: impl FnOnce() -> B + Send,
) -> (A, B) {
    if !parallel {
        let a = here();
        return (a, there());
    }
    let mut there_result = None;
    let here_result = rayon::in_place_scope(|scope| {
        scope.spawn(|_| there_result = Some(there()));
        here()
    });
    // The scope returns only once the spawned piece has finished (a panic in it
    // is re-raised by the scope), so the result is there.
    (
        here_result,
        there_result.expect("the scope waits for its jobs"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_pieces_run_and_return_in_order() {
        for parallel in [false, true] {
            let mut left = Vec::new();
            let mut right = Vec::new();
            let (a, b) = join(
                parallel,
                || {
                    left.push(1);
                    "here"
                },
                || {
                    right.push(2);
                    "there"
                },
            );
            assert_eq!((a, b, left, right), ("here", "there", vec![1], vec![2]));
        }
    }

    #[test]
    #[should_panic(expected = "second piece failed")]
    fn a_panic_on_the_second_thread_reaches_the_caller() {
        join(true, || (), || panic!("second piece failed"));
    }
}
