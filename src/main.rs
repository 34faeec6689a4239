//! The `phagent` command line: parses arguments and calls the library.

use clap::Parser;

/// pH control daemon for an open raceway photobioreactor.
#[derive(Parser)]
#[command(version, about)]
struct Cli {}

fn main() {
    let Cli {} = Cli::parse();
}
