//! The exit code of a failed `sim-plant` command, by the convention `phagent` follows too: 2 for
//! bad input (a settings file, a parameter out of its range, an unknown scenario, a data file
//! that cannot be used, an option, an output that names an input or cannot be placed), 1 for a
//! failure of the run itself (writing an output, a thread that died, anything untyped), and
//! `serve`'s own codes (2 config, 3 port in use, 4 PKI: [`ServerError::exit_code`]).

use std::error::Error;

use crate::assimilate::AssimilateError;
use crate::calibrate::CalibrateError;
use crate::config_file::ConfigFileError;
use crate::estimate::EstimateError;
use crate::model::ModelError;
use crate::output::OutputError;
use crate::params::ParamsError;
use crate::plc::PlcError;
use crate::scenario::ScenarioError;
use crate::server::ServerError;
use crate::sim::SimError;
use crate::summary::RunError;
use crate::validation::ReplayRunError;
use crate::weather::replay::ReplayError;

/// Bad input.
pub const BAD_INPUT: u8 = 2;
/// The run failed.
pub const FAILURE: u8 = 1;

/// The exit code of `error`: the first cause in its chain that is one of sim-plant's errors
/// decides; none: [`FAILURE`].
pub fn exit_code(error: &anyhow::Error) -> u8 {
    error.chain().find_map(code_of).unwrap_or(FAILURE)
}

/// The code `cause` decides, if it is one of sim-plant's errors (a wrapper whose own cause
/// decides, such as a day of a calibration, lets the chain go on).
fn code_of(cause: &(dyn Error + 'static)) -> Option<u8> {
    if let Some(e) = cause.downcast_ref::<ServerError>() {
        return Some(e.exit_code());
    }
    if let Some(e) = cause.downcast_ref::<OutputError>() {
        return Some(match e {
            OutputError::SameFile { .. } | OutputError::Resolve { .. } => BAD_INPUT,
            OutputError::Io { .. } => FAILURE,
        });
    }
    if let Some(e) = cause.downcast_ref::<RunError>() {
        return Some(match e {
            RunError::Io { .. } => FAILURE,
            RunError::Scenario(_) | RunError::Sim(_) | RunError::Option { .. } => BAD_INPUT,
        });
    }
    if let Some(e) = cause.downcast_ref::<ReplayRunError>() {
        return Some(match e {
            ReplayRunError::Trajectory(_) => FAILURE,
            _ => BAD_INPUT,
        });
    }
    if let Some(e) = cause.downcast_ref::<CalibrateError>() {
        return match e {
            CalibrateError::Replay { .. } => None,
            CalibrateError::Thread => Some(FAILURE),
            CalibrateError::Params(_) | CalibrateError::TooFewDays { .. } => Some(BAD_INPUT),
        };
    }
    // Every variant of these comes from what the command was given.
    let input = cause.is::<ConfigFileError>()
        || cause.is::<ParamsError>()
        || cause.is::<ScenarioError>()
        || cause.is::<ReplayError>()
        || cause.is::<SimError>()
        || cause.is::<ModelError>()
        || cause.is::<PlcError>()
        || cause.is::<EstimateError>()
        || cause.is::<AssimilateError>();
    input.then_some(BAD_INPUT)
}

#[cfg(test)]
mod tests {
    use anyhow::Context;

    use super::*;

    #[test]
    fn bad_input_is_2_and_a_failed_run_or_an_untyped_cause_1() {
        match crate::scenario::Scenario::by_name("mars") {
            Err(e) => assert_eq!(exit_code(&anyhow::Error::from(e)), BAD_INPUT),
            Ok(_) => panic!("scenario mars exists"),
        }
        let same = OutputError::SameFile {
            output: "a.csv".into(),
            role: "input",
            other: "a.csv".into(),
        };
        assert_eq!(
            exit_code(&anyhow::Error::from(same).context("simulate")),
            BAD_INPUT
        );
        let io = OutputError::Io {
            path: "a.csv".into(),
            message: "disk full".into(),
        };
        assert_eq!(exit_code(&anyhow::Error::from(io)), FAILURE);
        let data = ReplayRunError::Data(ReplayError::Empty);
        let day = CalibrateError::Replay {
            day: 2,
            source: data,
        };
        assert_eq!(exit_code(&anyhow::Error::from(day)), BAD_INPUT);
        let written = ReplayRunError::Trajectory("disk full".into());
        assert_eq!(exit_code(&anyhow::Error::from(written)), FAILURE);
        let stdout: Result<(), std::io::Error> = Err(std::io::ErrorKind::BrokenPipe.into());
        let untyped = stdout.context("writing the summary").err();
        assert_eq!(
            untyped.map(|e| exit_code(&e)),
            Some(FAILURE),
            "an untyped cause is a failed run"
        );
    }
}
