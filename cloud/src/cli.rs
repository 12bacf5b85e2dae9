//! What both cloud binaries (`semlink-cloud`, `semlink-cloud-tools`) do on start and
//! when they print a report.

/// libtorch's OpenMP workers spin on a core after each parallel region unless told not
/// to, and OpenMP reads that only when it is loaded, before `main`: so the process re-runs
/// itself once with `OMP_WAIT_POLICY=PASSIVE`, unless the caller chose a policy. Measured
/// on `map`: the tracker's median time per frame 71 ms with spinning, 40 ms without.
pub fn omp_passive() {
    use std::os::unix::process::CommandExt;
    if std::env::var_os("OMP_WAIT_POLICY").is_some() {
        return;
    }
    if let Ok(exe) = std::env::current_exe() {
        let err = std::process::Command::new(exe)
            .args(std::env::args_os().skip(1))
            .env("OMP_WAIT_POLICY", "PASSIVE")
            .exec();
        // Only returns on failure: go on spinning rather than not at all.
        eprintln!("warning: could not re-run with OMP_WAIT_POLICY=PASSIVE: {err}");
    }
}

/// Logs to stderr, `RUST_LOG` or `info`; no colour codes in the journal or a log file.
pub fn init_tracing() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

/// One JSON object with `--json`, the table otherwise.
pub fn print_report<T: serde::Serialize>(
    json: bool,
    report: &T,
    table: impl Fn(&T) -> String,
) -> Result<(), serde_json::Error> {
    if json {
        println!("{}", serde_json::to_string(report)?);
    } else {
        print!("{}", table(report));
    }
    Ok(())
}
