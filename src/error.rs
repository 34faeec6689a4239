//! The crate's one error type for its commands: every module's error that a command can end
//! with, and the exit code it gives ([`Error::exit_code`]): 2 for input the command cannot use
//! (a bad config, a policy artifact that does not verify, an output naming an input, bad
//! arguments), 1 for a failure while running.

use std::path::PathBuf;

/// Exit code of input the command cannot use (as clap's own usage errors).
pub const EXIT_BAD_INPUT: u8 = 2;

/// Exit code of a failure while running.
pub const EXIT_FAILURE: u8 = 1;

/// What a command can end with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The daemon's config file.
    #[error(transparent)]
    Config(#[from] crate::daemon::ConfigError),
    /// The daemon could not start.
    #[error(transparent)]
    Daemon(#[from] crate::daemon::DaemonError),
    /// The logs could not be set up.
    #[error(transparent)]
    Audit(#[from] crate::daemon::audit::AuditError),
    /// The daemon's status file.
    #[error(transparent)]
    Status(#[from] crate::daemon::status::StatusError),
    /// The policy store.
    #[error(transparent)]
    Store(#[from] crate::policy_store::StoreError),
    /// An output file.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    /// `train` / `finetune`.
    #[error(transparent)]
    Training(#[from] crate::training::TrainingError),
    /// A training configuration (a preset name, an override).
    #[error(transparent)]
    TrainConfig(#[from] crate::agent::ConfigError),
    /// A plant CSV that cannot be imported.
    #[error("plant csv {}", file.display())]
    PlantImport {
        /// The file.
        file: PathBuf,
        /// Why.
        #[source]
        source: crate::dataset::plant_import::PlantImportError,
    },
    /// The historian.
    #[error(transparent)]
    Historian(#[from] crate::historian::HistorianError),
    /// `study`, `tune`, `dataset generate`.
    #[error(transparent)]
    Study(#[from] crate::study::StudyError),
    /// The study's plots.
    #[error(transparent)]
    Plot(#[from] crate::study::plots::PlotError),
    /// `demo`.
    #[error(transparent)]
    Demo(#[from] crate::demo::DemoError),
    /// `report`.
    #[error(transparent)]
    Report(#[from] crate::day_report::ReportError),
    /// A report that cannot be serialised.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// A file or runtime the command needs.
    #[error("{what}")]
    Io {
        /// What was being done (`open FILE`, …).
        what: String,
        /// Why it failed.
        #[source]
        source: std::io::Error,
    },
    /// Arguments the command cannot use (found after parsing).
    #[error("{0}")]
    Usage(String),
    /// A check that ran and failed (`field check`), with what failed.
    #[error("{0}")]
    CheckFailed(String),
}

impl Error {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> u8 {
        use crate::dataset::plant_import::PlantImportError;
        use crate::output::OutputError;
        use crate::policy_store::StoreError;
        use crate::training::TrainingError;
        let bad_input = match self {
            Error::Config(_)
            | Error::Usage(_)
            | Error::CheckFailed(_)
            | Error::Daemon(crate::daemon::DaemonError::Config(_)) => true,
            // A policy artifact that does not verify is bad input too.
            Error::Store(e) => matches!(e, StoreError::Artifact { .. }),
            // An output naming an input (or a directory) is refused before anything is written.
            Error::Output(e) => {
                matches!(
                    e,
                    OutputError::IsAnInput { .. } | OutputError::IsADirectory(_)
                )
            }
            // A training output naming a file or its parent.
            Error::Training(e) => matches!(
                e,
                TrainingError::OutputNotADirectory { .. }
                    | TrainingError::OutputIsParent { .. }
                    | TrainingError::Config(_)
            ),
            // A training config file or preset that cannot be used.
            Error::TrainConfig(_) => true,
            // A day the historian has no tick of.
            Error::Report(e) => matches!(e, crate::day_report::ReportError::NoTicks(_)),
            // A study the protocol refuses, an unknown plant, scenario or row.
            Error::Study(e) => e.is_bad_input(),
            // A plant file that cannot be imported (not a failure writing the transitions).
            Error::PlantImport { source, .. } => !matches!(source, PlantImportError::Dataset(_)),
            _ => false,
        };
        if bad_input {
            EXIT_BAD_INPUT
        } else {
            EXIT_FAILURE
        }
    }

    /// The error and its causes, outermost first, joined by `: ` (what an operator reads).
    pub fn report(&self) -> String {
        let mut text = self.to_string();
        let mut cause = std::error::Error::source(self);
        while let Some(c) = cause {
            text.push_str(": ");
            text.push_str(&c.to_string());
            cause = c.source();
        }
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_input_exits_2_and_a_failure_1_and_the_report_walks_the_causes() {
        assert_eq!(Error::Usage("--days: value 0".into()).exit_code(), 2);
        let io = Error::Io {
            what: "open plant.csv".into(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        };
        assert_eq!(io.exit_code(), 1);
        assert_eq!(io.report(), "open plant.csv: no such file");
        let refused = Error::Output(crate::output::OutputError::IsADirectory(PathBuf::from("d")));
        assert_eq!(refused.exit_code(), 2);
    }
}
