//! A panic inside a decoding library on corrupt input (the laz crate asserts on an arithmetic decoder that has
//! run off its stream, and divides by what a corrupt stream says) is turned into our error, without the panic's
//! message: bad input never panics and never prints a backtrace at the user.

use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Once;

thread_local! {
    static GUARDED: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f`; a panic inside it is `Err` with its message, and is not reported by the panic hook. The hook is
/// wrapped once per process; elsewhere it reports as before.
pub(crate) fn guarded<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    static HOOK: Once = Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !GUARDED.with(Cell::get) {
                previous(info);
            }
        }));
    });
    let was = GUARDED.with(|g| g.replace(true));
    let result = catch_unwind(AssertUnwindSafe(f));
    GUARDED.with(|g| g.set(was));
    result.map_err(|payload| {
        payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic without a message".into())
    })
}

#[cfg(test)]
mod tests {
    use super::guarded;

    #[test]
    fn a_panic_becomes_its_message_and_a_value_passes() {
        assert_eq!(guarded(|| 3), Ok(3));
        let e = guarded(|| -> u8 { panic!("stream ended") }).unwrap_err();
        assert_eq!(e, "stream ended");
        let r: Vec<u8> = Vec::new();
        assert!(guarded(|| r[2]).unwrap_err().contains("index out of bounds"));
    }
}
