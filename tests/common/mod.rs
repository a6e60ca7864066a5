//! Shared by the integration tests that run the `armpilot` binary.
#![allow(dead_code)]

use std::process::Command;

/// The built `armpilot` binary as a command. Where the tests run under emulation (the
/// aarch64 CI pass), `ARMPILOT_RUNNER` names the runner, e.g.
/// `qemu-aarch64 -L /usr/aarch64-linux-gnu`, and the binary is started through it.
pub fn armpilot() -> Command {
    let bin = env!("CARGO_BIN_EXE_armpilot");
    match std::env::var("ARMPILOT_RUNNER")
        .ok()
        .filter(|r| !r.trim().is_empty())
    {
        Some(runner) => {
            let mut parts = runner.split_whitespace();
            let mut c = Command::new(parts.next().unwrap_or("env"));
            c.args(parts).arg(bin);
            c
        }
        None => Command::new(bin),
    }
}

/// True where the tests run under an emulator (some system services, e.g. sshd
/// pointing at the binary, are then skipped).
pub fn emulated() -> bool {
    std::env::var("ARMPILOT_RUNNER").is_ok_and(|r| !r.trim().is_empty())
}
