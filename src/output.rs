//! Output files of the commands: never one of the command's inputs, and written whole or not
//! at all.
//!
//! - [`check_not_an_input`] compares an output path with every input path as files (device and
//!   inode, symbolic links followed) before anything is opened for writing. An SQLite input
//!   counts with its `-wal` and `-shm` files ([`with_sqlite_sidecars`]): overwriting either
//!   corrupts the database as surely as overwriting the file itself.
//! - [`OutputFile`] writes into a temporary file beside the output and renames it into place
//!   on [`OutputFile::commit`]; dropped without a commit (an error half-way), it removes the
//!   temporary, so an existing file at the output path is never truncated by a failed run.

use std::ffi::OsString;
use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
#[cfg(unix)]
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Why an output could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The output path names one of the command's inputs.
    #[error(
        "output {output}: it is the input {input} (the same file): refused before writing anything"
    )]
    IsAnInput {
        /// The output path, as given.
        output: PathBuf,
        /// The input it names, as given.
        input: PathBuf,
    },
    /// The output path is a directory.
    #[error("output {0}: is a directory, not a file")]
    IsADirectory(PathBuf),
    /// Creating, writing or renaming failed.
    #[error("output {path}: {cause}")]
    Io {
        /// The file concerned (the output or its temporary).
        path: PathBuf,
        /// The cause.
        #[source]
        cause: std::io::Error,
    },
}

/// `db` with the `-wal` and `-shm` files SQLite keeps beside it.
pub fn with_sqlite_sidecars(db: &Path) -> Vec<PathBuf> {
    let mut paths = vec![db.to_owned()];
    for suffix in ["-wal", "-shm"] {
        let mut name: OsString = db.as_os_str().to_owned();
        name.push(suffix);
        paths.push(PathBuf::from(name));
    }
    paths
}

/// The identity of an existing file (symbolic links followed): device and inode on unix, the
/// canonical path elsewhere.
#[derive(PartialEq, Eq)]
enum FileId {
    #[cfg(unix)]
    Inode(u64, u64),
    #[cfg(not(unix))]
    Path(PathBuf),
}

fn file_id(path: &Path) -> Option<FileId> {
    #[cfg(unix)]
    {
        fs::metadata(path)
            .ok()
            .map(|m| FileId::Inode(m.dev(), m.ino()))
    }
    #[cfg(not(unix))]
    {
        path.canonicalize().ok().map(FileId::Path)
    }
}

/// `path` with its directory resolved (links, `.` and `..`), for paths that may not exist yet.
fn resolved(path: &Path) -> Option<PathBuf> {
    let name = path.file_name()?;
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    Some(parent.canonicalize().ok()?.join(name))
}

/// Refuses an `output` that is one of `inputs` as a file (device and inode, links followed),
/// or names one that does not exist yet (an SQLite `-wal` a reader would create), or is a
/// directory.
pub fn check_not_an_input(output: &Path, inputs: &[&Path]) -> Result<(), OutputError> {
    if output.is_dir() {
        return Err(OutputError::IsADirectory(output.to_owned()));
    }
    let refuse = |input: &Path| OutputError::IsAnInput {
        output: output.to_owned(),
        input: input.to_owned(),
    };
    if let Some(output_id) = file_id(output) {
        if let Some(input) = inputs
            .iter()
            .find(|i| file_id(i).as_ref() == Some(&output_id))
        {
            return Err(refuse(input));
        }
    }
    let output_path = resolved(output);
    match inputs
        .iter()
        .find(|i| output_path.is_some() && resolved(i) == output_path)
    {
        Some(input) => Err(refuse(input)),
        None => Ok(()),
    }
}

/// An output file being written: a temporary beside the destination until [`commit`].
///
/// [`commit`]: OutputFile::commit
#[derive(Debug)]
pub struct OutputFile {
    destination: PathBuf,
    temporary: PathBuf,
    writer: Option<BufWriter<File>>,
}

impl OutputFile {
    /// Checks `output` against `inputs` ([`check_not_an_input`]), then creates the temporary
    /// file beside it. A symbolic link at `output` is written through: its target is replaced.
    pub fn create(output: &Path, inputs: &[&Path]) -> Result<OutputFile, OutputError> {
        check_not_an_input(output, inputs)?;
        let destination = match fs::symlink_metadata(output) {
            Ok(m) if m.file_type().is_symlink() => {
                output.canonicalize().map_err(|cause| OutputError::Io {
                    path: output.to_owned(),
                    cause,
                })?
            }
            _ => output.to_owned(),
        };
        let name = destination
            .file_name()
            .ok_or_else(|| OutputError::Io {
                path: output.to_owned(),
                cause: std::io::Error::new(std::io::ErrorKind::InvalidInput, "no file name"),
            })?
            .to_owned();
        let mut temporary_name = OsString::from(".");
        temporary_name.push(&name);
        temporary_name.push(format!(".partial-{}", std::process::id()));
        let temporary = destination.with_file_name(temporary_name);
        let file = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(&temporary)
            .map_err(|cause| OutputError::Io {
                path: temporary.clone(),
                cause,
            })?;
        Ok(OutputFile {
            destination,
            temporary,
            writer: Some(BufWriter::new(file)),
        })
    }

    /// Flushes and syncs the temporary and renames it over the destination.
    pub fn commit(mut self) -> Result<PathBuf, OutputError> {
        let io = |path: &Path| {
            let path = path.to_owned();
            move |cause| OutputError::Io { path, cause }
        };
        let writer = self.writer.take().ok_or_else(|| OutputError::Io {
            path: self.temporary.clone(),
            cause: std::io::Error::other("already committed"),
        })?;
        let file = writer
            .into_inner()
            .map_err(|e| io(&self.temporary)(e.into_error()))?;
        file.sync_all().map_err(io(&self.temporary))?;
        fs::rename(&self.temporary, &self.destination).map_err(io(&self.destination))?;
        Ok(self.destination.clone())
    }

    fn writer(&mut self) -> std::io::Result<&mut BufWriter<File>> {
        self.writer
            .as_mut()
            .ok_or_else(|| std::io::Error::other("output already committed"))
    }
}

impl Write for OutputFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.writer()?.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.writer()?.flush()
    }
}

impl Drop for OutputFile {
    fn drop(&mut self) {
        if self.writer.take().is_some() {
            // Not committed: the destination keeps what it had; the partial file goes.
            let _ = fs::remove_file(&self.temporary);
        }
    }
}

/// Writes `bytes` to `output` whole or not at all, after checking it against `inputs`.
pub fn write_whole(output: &Path, inputs: &[&Path], bytes: &[u8]) -> Result<(), OutputError> {
    let mut file = OutputFile::create(output, inputs)?;
    file.write_all(bytes).map_err(|cause| OutputError::Io {
        path: output.to_owned(),
        cause,
    })?;
    file.commit().map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_file_is_refused_by_identity_not_by_spelling() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.csv");
        fs::write(&input, "data").unwrap();
        let spelled_otherwise = dir.path().join(".").join("in.csv");
        let link = dir.path().join("link.csv");
        std::os::unix::fs::symlink(&input, &link).unwrap();
        let hard = dir.path().join("hard.csv");
        fs::hard_link(&input, &hard).unwrap();
        for output in [&input, &spelled_otherwise, &link, &hard] {
            let e = OutputFile::create(output, &[&input]).unwrap_err();
            assert!(
                matches!(e, OutputError::IsAnInput { .. }),
                "{output:?}: {e}"
            );
        }
        assert_eq!(fs::read_to_string(&input).unwrap(), "data");
        let other = dir.path().join("out.csv");
        assert!(check_not_an_input(&other, &[&input]).is_ok());
        let e = check_not_an_input(dir.path(), &[&input]).unwrap_err();
        assert!(e.to_string().contains("is a directory"), "{e}");
    }

    #[test]
    fn sqlite_sidecars_count_as_inputs() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("h.sqlite");
        fs::write(&db, "db").unwrap();
        fs::write(dir.path().join("h.sqlite-wal"), "wal").unwrap();
        let sidecars = with_sqlite_sidecars(&db);
        let inputs: Vec<&Path> = sidecars.iter().map(PathBuf::as_path).collect();
        let e = check_not_an_input(&dir.path().join("h.sqlite-wal"), &inputs).unwrap_err();
        assert!(e.to_string().contains("h.sqlite-wal"), "{e}");
        // The -shm file does not exist yet: a reader would create it. Refused by its name.
        let e = check_not_an_input(&dir.path().join("./h.sqlite-shm"), &inputs).unwrap_err();
        assert!(e.to_string().contains("h.sqlite-shm"), "{e}");
    }

    #[test]
    fn an_uncommitted_output_leaves_the_existing_file_and_no_partial_file() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("report.json");
        fs::write(&out, "old").unwrap();
        {
            let mut file = OutputFile::create(&out, &[]).unwrap();
            file.write_all(b"half of the new").unwrap();
            // Dropped: an error half-way.
        }
        assert_eq!(fs::read_to_string(&out).unwrap(), "old");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
        let mut file = OutputFile::create(&out, &[]).unwrap();
        file.write_all(b"new").unwrap();
        file.commit().unwrap();
        assert_eq!(fs::read_to_string(&out).unwrap(), "new");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_symbolic_link_is_written_through() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("target.csv");
        fs::write(&target, "old").unwrap();
        let link = dir.path().join("link.csv");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        write_whole(&link, &[], b"new").unwrap();
        assert!(fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(fs::read_to_string(&target).unwrap(), "new");
    }
}
