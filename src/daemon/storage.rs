//! The state directory's filesystem as the daemon sees it: free space (`statvfs`), for the
//! nightly job's start condition and `phagent status`.

use std::path::Path;

/// Space available to an unprivileged writer on the filesystem holding `dir`, MiB.
pub fn free_mib(dir: &Path) -> std::io::Result<f64> {
    let stat = rustix::fs::statvfs(dir)?;
    Ok(stat.f_bavail as f64 * stat.f_frsize as f64 / (1024.0 * 1024.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_free_space_of_a_directory_is_positive_and_a_missing_one_an_error() {
        let dir = tempfile::tempdir().unwrap();
        assert!(free_mib(dir.path()).unwrap() > 0.0);
        assert!(free_mib(&dir.path().join("absent")).is_err());
    }
}
