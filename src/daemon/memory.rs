//! glibc's allocator set for a process that runs for months, and for one that trains and exits.
//!
//! Each night the daemon reads the replay buffer back, the twin's records and a day's report,
//! and runs two check days: tens of MiB of buffers, allocated and freed on short-lived threads.
//! With glibc's defaults the freed memory stays with the process: every thread that allocates
//! gets an arena of its own (up to eight per core), the threshold above which a block is mapped
//! on its own (and unmapped on free) rises to the largest block freed so far, up to 32 MiB, and
//! an arena's top is returned only above twice that. [`limit_retention`] holds the arenas and
//! both thresholds; what is freed between live blocks stays even so, and [`release_free`] gives
//! it back after each night's report. The 30-day soak's figures before and after are in
//! `docs/operations.md` (Performance). A process that trains and exits wants the opposite:
//! [`favour_reuse`] keeps what it frees.
//!
//! These functions are the one place of the crate with `unsafe` code: libc calls without a
//! memory-safety precondition.
#![allow(unsafe_code)]

/// Arenas at most: the control loop's and the nightly threads' allocations share them.
pub const ARENA_MAX: i32 = 2;
/// Blocks from this size on are mapped on their own and unmapped when freed, bytes (glibc's
/// initial value, held: glibc no longer raises it).
pub const MMAP_THRESHOLD_BYTES: i32 = 128 * 1024;
/// Free memory at an arena's top above this is returned to the system, bytes.
pub const TRIM_THRESHOLD_BYTES: i32 = 128 * 1024;

/// `mallopt(parameter, value)`: whether glibc took the setting.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn set(parameter: libc::c_int, value: libc::c_int) -> bool {
    // SAFETY: `mallopt` changes allocator parameters under glibc's own locks; it reads and
    // writes no memory of the caller, and any value is accepted or refused (0).
    unsafe { libc::mallopt(parameter, value) == 1 }
}

/// Sets glibc's allocator to [`ARENA_MAX`], [`MMAP_THRESHOLD_BYTES`] and
/// [`TRIM_THRESHOLD_BYTES`]; call it first thing, before threads start. Returns whether every
/// setting took (always false where the C library is not glibc: nothing to set there).
pub fn limit_retention() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let arenas = set(libc::M_ARENA_MAX, ARENA_MAX);
        let mmap = set(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES);
        let trim = set(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES);
        arenas && mmap && trim
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

/// Blocks below this size come from an arena, never from a mapping of their own, in a process
/// that trains (glibc's largest threshold on 64-bit).
pub const TRAINING_MMAP_THRESHOLD_BYTES: i32 = 32 * 1024 * 1024;
/// Free memory at an arena's top is kept up to this in a process that trains, bytes.
pub const TRAINING_TRIM_THRESHOLD_BYTES: i32 = 256 * 1024 * 1024;

/// Sets glibc's allocator for a process that trains and exits (`study`, `train`, `finetune`):
/// a gradient step allocates and frees the same blocks of up to a few hundred kB every step,
/// and with glibc's defaults (a mapping threshold that rises only when a mapped block is freed,
/// an arena top returned above twice it) the freed ones were given back and faulted in again
/// at the next step: 539 290 minor page faults in `examples/train_step_bench 800` against 23 814
/// with these settings. Freed memory then stays with the process until it exits, at most its
/// peak. Call it first thing, before threads start; returns whether both settings took.
pub fn favour_reuse() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let mmap = set(libc::M_MMAP_THRESHOLD, TRAINING_MMAP_THRESHOLD_BYTES);
        let trim = set(libc::M_TRIM_THRESHOLD, TRAINING_TRIM_THRESHOLD_BYTES);
        mmap && trim
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

/// Gives the free pages of every arena back to the system now (`malloc_trim`), those between
/// live blocks too; whether any were. For the end of a night's work, once its buffers are gone.
pub fn release_free() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: `malloc_trim` returns glibc's own free pages under its locks; it reads and
        // writes no memory of the caller.
        unsafe { libc::malloc_trim(0) == 1 }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    fn glibc_takes_every_setting_and_trims() {
        assert!(limit_retention(), "mallopt refused a setting");
        // Small blocks (below the mmap threshold) in one arena, every other one freed: the
        // holes are free pages inside the arena, which only a trim gives back.
        let mut blocks: Vec<Vec<u8>> = (0..1024).map(|_| vec![1u8; 16 * 1024]).collect();
        let kept: Vec<Vec<u8>> = blocks.drain(..).step_by(2).collect();
        assert!(release_free(), "nothing was trimmed");
        drop(kept);
    }

    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    fn glibc_takes_the_training_settings() {
        assert!(favour_reuse(), "mallopt refused a setting");
        // Restore the daemon's, which the other test of this process expects.
        assert!(limit_retention());
    }
}
