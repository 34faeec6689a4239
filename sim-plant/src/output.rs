//! Output files of the command line: an output that names an input is refused before anything
//! is opened for writing, and every output is written to a temporary file in its own directory
//! and renamed into place only when complete, so a failed run never leaves a truncated file (nor
//! truncates an input).
//!
//! Two paths name the same file when their canonical forms are equal, or when both exist and
//! have the same device and inode (hard links, bind mounts). An output that does not exist yet is
//! compared through its canonical parent directory joined with its file name.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Errors of output files.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// An output path names an input file (or another output).
    #[error("output file {output}: it is the same file as {role} {other}; refused before writing")]
    SameFile {
        /// The output path as given.
        output: String,
        /// `input` or `output`.
        role: &'static str,
        /// The other path as given.
        other: String,
    },
    /// A path could not be resolved (e.g. its directory does not exist).
    #[error("output file {path}: {message}")]
    Resolve {
        /// The path as given.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// Writing, syncing or renaming failed.
    #[error("output file {path}: {message}")]
    Io {
        /// The target path.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// Identity of a path: canonical path, and device and inode when the file exists.
#[derive(Debug, PartialEq)]
struct Identity {
    canonical: PathBuf,
    device_inode: Option<(u64, u64)>,
}

fn device_inode(path: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
}

fn identity(path: &Path) -> Result<Identity, OutputError> {
    let resolve = |message: String| OutputError::Resolve {
        path: path.display().to_string(),
        message,
    };
    if let Ok(canonical) = std::fs::canonicalize(path) {
        return Ok(Identity {
            device_inode: device_inode(&canonical),
            canonical,
        });
    }
    let name = path
        .file_name()
        .ok_or_else(|| resolve("has no file name".to_string()))?;
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let parent = std::fs::canonicalize(parent)
        .map_err(|e| resolve(format!("directory {}: {e}", parent.display())))?;
    Ok(Identity {
        canonical: parent.join(name),
        device_inode: None,
    })
}

fn same(a: &Identity, b: &Identity) -> bool {
    a.canonical == b.canonical
        || matches!((a.device_inode, b.device_inode), (Some(x), Some(y)) if x == y)
}

/// Refuses any output that is the same file as an input or as another output.
pub fn check_outputs(outputs: &[&Path], inputs: &[&Path]) -> Result<(), OutputError> {
    let inputs: Vec<(&Path, Identity)> = inputs
        .iter()
        .map(|p| identity(p).map(|id| (*p, id)))
        .collect::<Result<_, _>>()?;
    let mut seen: Vec<(&Path, Identity)> = Vec::new();
    for output in outputs {
        let id = identity(output)?;
        let clash = |role: &'static str, list: &[(&Path, Identity)]| {
            list.iter()
                .find(|(_, other)| same(&id, other))
                .map(|(other, _)| OutputError::SameFile {
                    output: output.display().to_string(),
                    role,
                    other: other.display().to_string(),
                })
        };
        if let Some(e) = clash("input", &inputs).or_else(|| clash("output", &seen)) {
            return Err(e);
        }
        seen.push((output, id));
    }
    Ok(())
}

/// A file written under a temporary name in the target's directory, renamed onto the target by
/// [`OutputFile::commit`]; dropped uncommitted, the temporary file is removed.
#[derive(Debug)]
pub struct OutputFile {
    target: PathBuf,
    temporary: PathBuf,
    writer: Option<BufWriter<File>>,
}

impl OutputFile {
    /// Creates the temporary file beside `target` (`.<name>.tmp-<pid>`).
    pub fn create(target: &Path) -> Result<OutputFile, OutputError> {
        let io = |message: String| OutputError::Io {
            path: target.display().to_string(),
            message,
        };
        let name = target
            .file_name()
            .ok_or_else(|| io("has no file name".to_string()))?;
        let mut temporary_name = std::ffi::OsString::from(".");
        temporary_name.push(name);
        temporary_name.push(format!(".tmp-{}", std::process::id()));
        let temporary = target.with_file_name(temporary_name);
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&temporary)
            .map_err(|e| io(format!("creating {}: {e}", temporary.display())))?;
        Ok(OutputFile {
            target: target.to_path_buf(),
            temporary,
            writer: Some(BufWriter::new(file)),
        })
    }

    /// Flushes, syncs and renames the file into place.
    pub fn commit(mut self) -> Result<(), OutputError> {
        let io = |message: String| OutputError::Io {
            path: self.target.display().to_string(),
            message,
        };
        let Some(writer) = self.writer.take() else {
            return Err(io("already committed".to_string()));
        };
        let file = writer
            .into_inner()
            .map_err(|e| io(format!("flushing: {}", e.error())))?;
        file.sync_all().map_err(|e| io(format!("syncing: {e}")))?;
        std::fs::rename(&self.temporary, &self.target)
            .map_err(|e| io(format!("renaming {}: {e}", self.temporary.display())))
    }
}

impl Write for OutputFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self.writer.as_mut() {
            Some(w) => w.write(buf),
            None => Err(std::io::Error::other("output file already committed")),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        match self.writer.as_mut() {
            Some(w) => w.flush(),
            None => Ok(()),
        }
    }
}

impl Drop for OutputFile {
    fn drop(&mut self) {
        if self.writer.take().is_some() {
            // Uncommitted: the run failed; leave no partial file behind.
            let _ = std::fs::remove_file(&self.temporary);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("sim-plant-output-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn an_output_naming_an_input_is_refused_by_any_spelling() {
        let dir = temp_dir("same");
        let input = dir.join("data.csv");
        std::fs::write(&input, "keep me").unwrap();
        let link = dir.join("link.csv");
        std::fs::hard_link(&input, &link).unwrap();
        let dotted = dir.join(".").join("data.csv");
        for output in [&input, &dotted, &link] {
            let err = check_outputs(&[output.as_path()], &[input.as_path()]).unwrap_err();
            assert!(
                matches!(err, OutputError::SameFile { role: "input", .. }),
                "{err}"
            );
            assert!(err.to_string().contains("refused"), "{err}");
        }
        // A new file in the same directory is fine; two outputs naming one new file are not.
        let fresh = dir.join("sub").join("..").join("new.csv");
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        check_outputs(&[fresh.as_path()], &[input.as_path()]).unwrap();
        let again = dir.join("new.csv");
        assert!(matches!(
            check_outputs(&[fresh.as_path(), again.as_path()], &[input.as_path()]),
            Err(OutputError::SameFile { role: "output", .. })
        ));
        assert_eq!(std::fs::read_to_string(&input).unwrap(), "keep me");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn an_output_in_a_missing_directory_is_an_error_naming_it() {
        let dir = temp_dir("missing");
        let output = dir.join("nope").join("out.csv");
        let err = check_outputs(&[output.as_path()], &[]).unwrap_err();
        assert!(matches!(err, OutputError::Resolve { .. }), "{err}");
        assert!(err.to_string().contains("nope"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_target_appears_only_on_commit_and_a_dropped_file_leaves_nothing() {
        let dir = temp_dir("commit");
        let target = dir.join("out.csv");
        std::fs::write(&target, "old").unwrap();
        let mut out = OutputFile::create(&target).unwrap();
        out.write_all(b"new contents").unwrap();
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "old");
        out.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "new contents");
        let mut dropped = OutputFile::create(&target).unwrap();
        dropped.write_all(b"partial").unwrap();
        drop(dropped);
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "new contents");
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(left.len(), 1, "{left:?}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
