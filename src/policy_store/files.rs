//! File operations of the store that must survive a crash at any point: a file replaced by
//! rename of a synced temporary, a directory synced after the entries in it change, and a
//! version copied into a hidden temporary directory before it is renamed into place.

use std::fs::{self, File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use super::StoreError;

/// How long a change of the store waits for another process's change to finish.
pub const LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(10);

/// An exclusive advisory lock (`flock`) on the store's `lock` file, held until dropped. Every
/// change of the store (add, promote, rollback, reject) holds it, so that two processes (the
/// daemon's nightly swap, an operator's command) never interleave their pointer and history
/// writes. Readers take none: the pointer is replaced atomically.
#[derive(Debug)]
pub struct StoreLock {
    _file: File,
}

impl StoreLock {
    /// Takes the lock of the store at `root`, waiting at most [`LOCK_WAIT`].
    pub fn take(root: &Path) -> Result<StoreLock, StoreError> {
        let path = root.join("lock");
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io(&path))?;
        let deadline = std::time::Instant::now() + LOCK_WAIT;
        loop {
            match rustix::fs::flock(&file, rustix::fs::FlockOperation::NonBlockingLockExclusive) {
                Ok(()) => return Ok(StoreLock { _file: file }),
                Err(e) if e == rustix::io::Errno::WOULDBLOCK || e == rustix::io::Errno::INTR => {
                    if std::time::Instant::now() >= deadline {
                        return Err(StoreError::Locked {
                            root: root.to_owned(),
                            waited_s: LOCK_WAIT.as_secs_f64(),
                        });
                    }
                    std::thread::sleep(std::time::Duration::from_millis(5));
                }
                Err(e) => return Err(io(&path)(e.into())),
            }
        }
    }
}

/// The error of an I/O operation on `path`.
pub fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_owned(),
        cause: source,
    }
}

/// Makes the entries of `dir` (creations, renames) durable.
pub fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir).and_then(|d| d.sync_all()).map_err(io(dir))
}

/// Writes `bytes` to a new file `path` (which must not exist) and syncs it.
pub fn write_new(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let mut file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .map_err(io(path))?;
    file.write_all(bytes).map_err(io(path))?;
    file.sync_all().map_err(io(path))
}

/// Replaces `path` with `bytes` atomically: a synced temporary beside it, renamed over it,
/// then the directory synced. A reader sees the old contents or the new, never a mix.
pub fn replace_atomically(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut temporary = path.as_os_str().to_owned();
    temporary.push(format!(".tmp-{}", std::process::id()));
    let temporary = PathBuf::from(temporary);
    if temporary.exists() {
        fs::remove_file(&temporary).map_err(io(&temporary))?;
    }
    write_new(&temporary, bytes)?;
    fs::rename(&temporary, path).map_err(io(path))?;
    sync_dir(dir)
}

/// Appends one line to `path` (created if absent) and syncs it. A last line left without its
/// newline by a crash is ended first, so the new line stands on its own.
pub fn append_line(path: &Path, line: &str) -> Result<(), StoreError> {
    let existed = path.exists();
    let mut file = OpenOptions::new()
        .read(true)
        .append(true)
        .create(true)
        .open(path)
        .map_err(io(path))?;
    let length = file.metadata().map_err(io(path))?.len();
    let mut text = String::new();
    if length > 0 {
        let mut last = [0u8; 1];
        file.seek(SeekFrom::Start(length - 1)).map_err(io(path))?;
        file.read_exact(&mut last).map_err(io(path))?;
        if last[0] != b'\n' {
            text.push('\n');
        }
    }
    text.push_str(line);
    text.push('\n');
    file.write_all(text.as_bytes()).map_err(io(path))?;
    file.sync_all().map_err(io(path))?;
    if !existed {
        sync_dir(path.parent().unwrap_or(Path::new(".")))?;
    }
    Ok(())
}

/// Creates the directory `dir` if absent and syncs its parent when it was created.
pub fn ensure_dir(dir: &Path) -> Result<(), StoreError> {
    match fs::create_dir(dir) {
        Ok(()) => sync_dir(dir.parent().unwrap_or(Path::new("."))),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && dir.is_dir() => Ok(()),
        Err(e) => Err(io(dir)(e)),
    }
}
