//! The `equirl` binary: everything lives in [`equirl_cli::run`] so tests share the real entry point.

fn main() {
    std::process::exit(equirl_cli::main_impl());
}
