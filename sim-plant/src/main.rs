//! The `sim-plant` command line.

fn main() {}
