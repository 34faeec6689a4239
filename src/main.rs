//! The `phagent` command line: parse, run the command (`phagent::cli`), exit with the code its
//! error gives (2: input the command cannot use; 1: a failure while running).

use std::process::ExitCode;

use clap::Parser;
use phagent::cli::{self, Cli};

fn main() -> ExitCode {
    match cli::run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", e.report());
            ExitCode::from(e.exit_code())
        }
    }
}
