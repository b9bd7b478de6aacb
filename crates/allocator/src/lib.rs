//! The memory allocator of NIRF's binaries.
//!
//! Training and rendering on the CPU allocate and free tensors of several megabytes for
//! every operation. glibc's malloc hands blocks that large back to the system when they are
//! freed and faults fresh pages in for the next one: page faults, page clearing and
//! unmapping were a fifth of a training step's profile on flex. mimalloc keeps freed memory for reuse, and
//! [`configure`] makes it wait a second, not its default 10 ms, before handing unused memory
//! back: long enough to span a step, short enough that an idle worker shrinks. Fold4, 2048
//! rays of 64 samples (`nirf bench train`): 744 ms a step with glibc's malloc, 538 ms with
//! mimalloc's defaults, 419 ms with this delay.
//!
//! Layout (one module):
//! - [`Allocator`]: the allocator, for `#[global_allocator]` in each binary;
//! - [`configure`]: its settings, set once at start-up;
//! - [`purge_delay_ms`]: the delay in force.

/// The allocator type; each binary declares
/// `#[global_allocator] static ALLOCATOR: nirf_allocator::Allocator = nirf_allocator::Allocator;`.
pub use mimalloc::MiMalloc as Allocator;

/// How long freed memory stays with the process before it is handed back, milliseconds.
pub const PURGE_DELAY_MS: i64 = 1000;

/// The environment variable with which an operator sets the delay instead (mimalloc's own).
pub const PURGE_DELAY_ENV: &str = "MIMALLOC_PURGE_DELAY";

/// mimalloc 2's `mi_option_purge_delay`, which `libmimalloc-sys` does not name: the option
/// after `mi_option_eager_commit_delay` (14) and before `mi_option_use_numa_nodes` (16) in
/// `mimalloc.h`'s `mi_option_e`.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Sets the allocator's purge delay to [`PURGE_DELAY_MS`], unless the operator has set
/// [`PURGE_DELAY_ENV`]. Call it first thing in `main`.
pub fn configure() {
    if std::env::var_os(PURGE_DELAY_ENV).is_none() {
        // SAFETY: `mi_option_set` writes one option's value; mimalloc reads it at each purge,
        // and any thread may set it at any time.
        #[allow(unsafe_code)]
        unsafe {
            libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, PURGE_DELAY_MS as _);
        }
    }
}

/// The purge delay in force, milliseconds (-1: never).
pub fn purge_delay_ms() -> i64 {
    // SAFETY: `mi_option_get` reads one option's value.
    #[allow(unsafe_code)]
    let value = unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) };
    // `c_long` is `i64` here and `i32` on other targets.
    #[allow(clippy::useless_conversion)]
    i64::from(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configure_sets_the_purge_delay_unless_the_operator_did() {
        // Before: mimalloc's own default of 10 ms, or what the environment says.
        let from_env: Option<i64> = std::env::var(PURGE_DELAY_ENV)
            .ok()
            .and_then(|v| v.parse().ok());
        assert_eq!(purge_delay_ms(), from_env.unwrap_or(10));
        configure();
        assert_eq!(purge_delay_ms(), from_env.unwrap_or(PURGE_DELAY_MS));
    }
}
