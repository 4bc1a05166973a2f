//! The `sdfest` command line: parsing and printing only; every command calls the library (`cli/` holds
//! the options and one module per command).

mod cli;

use anyhow::Result;
use clap::Parser;

use cli::args::{Cli, Command};

/// glibc returns freed blocks above 128 KiB (adaptively up to 32 MiB) to the kernel and trims the heap
/// top, so every training step's multi-megabyte activations were page-faulted in again: 28 % of a step in
/// the kernel. Keeping them in the heap made `train init` steps 1.6× faster (measured 199 → 126 ms).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    /// Largest mmap threshold glibc accepts on 64-bit (HEAP_MAX_SIZE / 2).
    const MMAP_THRESHOLD: i32 = 32 << 20;
    /// Free memory at the heap top kept before trimming.
    const TRIM_THRESHOLD: i32 = 1 << 30;
    // SAFETY: mallopt only changes allocator tunables; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
        libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}

/// parry3d's convex hull and VHACD panic on some degenerate inputs. The export catches those panics and
/// falls back to the convex hull with a warning in `scene.json`, so their message and backtrace are noise
/// in the user's terminal. Every other panic is reported as before.
fn quiet_caught_geometry_panics() {
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !sdfest::export::physics::panic_is_caught() {
            default_hook(info);
        }
    }));
}

fn main() -> std::process::ExitCode {
    keep_freed_memory();
    quiet_caught_geometry_panics();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        // A closed stdout (`sdfest inspect … | head`) is not an error of the command.
        Err(e)
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) =>
        {
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Map(args) => cli::map::run_map(args),
        Command::Eval(args) => cli::eval::run_eval(args),
        Command::Synth(command) => cli::synth::run(command),
        Command::Train(command) => cli::train::run(command),
        Command::Sdf(args) => cli::synth::run_sdf(args),
        Command::Inspect { path, json, input } => {
            let options = input.read_options()?;
            let bar = cli::progress_bar(0, "frames");
            let report = sdfest::io::inspect::inspect(&path, &options, |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })?;
            bar.finish_and_clear();
            let text = if json {
                format!("{}\n", serde_json::to_string_pretty(&report)?)
            } else {
                report.to_string()
            };
            cli::emit(&text)
        }
    }
}
