//! The commands of the `sdfest` binary: each turns its options into library settings, calls the
//! library and prints a summary. Shared here: progress bars, output to stdout, small option parsers.

pub mod args;
pub mod eval;
pub mod map;
pub mod synth;
pub mod train;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

pub fn parse_pair(s: &str, what: &str) -> Result<(f64, f64)> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{what} '{s}': expected two numbers"))?;
    match v[..] {
        [a, b] if a > 0.0 && b > 0.0 => Ok((a, b)),
        _ => bail!("{what} '{s}': expected two positive numbers separated by a comma"),
    }
}

pub fn parse_family(name: &str) -> Result<sdfest::synth::ShapeFamily> {
    sdfest::synth::ShapeFamily::from_name(name).with_context(|| {
        let names: Vec<&str> = sdfest::synth::ShapeFamily::ALL
            .iter()
            .map(|f| f.name())
            .collect();
        format!(
            "unknown category '{name}': procedural families are {}",
            names.join(", ")
        )
    })
}

/// Writes to stdout, returning write errors (a closed pipe) instead of panicking like `print!`.
pub fn emit(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())?;
    out.flush()?;
    Ok(())
}

pub fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:>10} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}
