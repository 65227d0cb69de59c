//! The `tmppi` command-line tool; its commands live in the `tmppi_cli` library.

fn main() -> std::process::ExitCode {
    tmppi_cli::main()
}
