//! One module per subcommand; each turns parsed arguments into library calls.
pub mod analyze;
pub mod bench;
pub mod collect;
pub mod data;
pub mod eval;
pub mod nets;
pub mod nn;
pub mod quickstart;
pub mod report;
pub mod sim;
pub mod sweep;
pub mod train;
