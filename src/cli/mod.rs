//! Subcommands of the `anchordist` binary, one file each.

/// `print!` to stdout through [`write_stdout`]: a closed stdout ends the program quietly.
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::cli::write_stdout(format_args!($($arg)*))
    };
}

/// `println!` to stdout through [`write_stdout`]: a closed stdout ends the program quietly.
macro_rules! outln {
    () => {
        $crate::cli::write_stdout(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::cli::write_stdout(format_args!("{}\n", format_args!($($arg)*)))
    };
}

pub mod adapt;
pub mod anchors;
pub mod baseline;
pub mod bench;
pub mod calibrate;
pub mod config;
pub mod curves;
pub mod data_args;
pub mod dataset;
pub mod debug;
pub mod demo;
pub mod detect;
pub mod eval;
pub mod export;
pub mod import;
pub mod repro;
pub mod synth;
pub mod train;
pub mod values;

/// The arguments of a command that is a choice of subcommands (`dataset stats`, `export
/// onnx`, ...): the one given, with its own arguments.
#[derive(clap::Args)]
pub struct Subcommands<T: clap::Subcommand> {
    #[command(subcommand)]
    pub command: T,
}

/// For clap's `mut_args`: gives the argument `id` its command's own `help`, for an argument
/// of a struct shared by several commands. In place, where `mut_arg` would move the argument
/// to the end of the usage line.
pub fn help_of(id: &'static str, help: &'static str) -> impl FnMut(clap::Arg) -> clap::Arg {
    move |arg| {
        if arg.get_id() == id {
            arg.help(help)
        } else {
            arg
        }
    }
}

/// Writes `image` as a PNG atomically, the error naming the file.
pub fn save_png(image: &image::RgbImage, path: &std::path::Path) -> anyhow::Result<()> {
    use anyhow::Context;
    anchordist::files::write_png_atomic(path, image)
        .with_context(|| format!("writing {}", path.display()))
}

/// Warns on stderr of the frames `loader` skipped as bad (the first few, with their reasons,
/// and a count), saying which `what` (e.g. `training`) they were missing from.
pub fn report_bad_frames(what: &str, loader: &anchordist::data::loader::Loader) {
    warn_bad_frames(what, &loader.bad_frames(), loader.frames_per_epoch());
}

/// Warns on stderr of `bad`, the frames of `frames` that `what` left out, if any.
pub fn warn_bad_frames(what: &str, bad: &anchordist::data::dataset::BadFrames, frames: usize) {
    if bad.is_empty() {
        return;
    }
    eprintln!(
        "warning: {} of {frames} {what} frames were bad and left out:",
        bad.len()
    );
    for line in bad.warnings(5) {
        eprintln!("{line}");
    }
}

/// The exit status of a command whose stdout was closed before it finished (`| head`): the
/// shell's status of a process ended by SIGPIPE, without dying of the signal.
pub const CLOSED_STDOUT_STATUS: i32 = 141;

/// Writes to stdout, the one way every command prints its results. A closed stdout (the
/// reader of a pipe gone) ends the program at once, quietly, with [`CLOSED_STDOUT_STATUS`]:
/// nobody reads what is left; another write error ends it with a message and status 1.
pub fn write_stdout(text: std::fmt::Arguments) {
    use std::io::Write;
    if let Err(e) = std::io::stdout().lock().write_fmt(text) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(CLOSED_STDOUT_STATUS);
        }
        eprintln!("error: writing to stdout: {e}");
        std::process::exit(1);
    }
}

/// Each of `classes`' mean dimensions over the labels of `dataset` (a 3D-box head's
/// reference, [`anchordist::head::Box3d`]), warning of the frames left out as bad.
pub fn mean_dimensions(
    dataset: &anchordist::data::dataset::Dataset,
    classes: &[String],
) -> anyhow::Result<anchordist::head::Box3d> {
    let (frames, bad) = dataset.all_labels()?;
    for w in bad.warnings(10) {
        eprintln!("{w}");
    }
    let objects = frames
        .iter()
        .flat_map(|(_, labels)| labels.objects.iter())
        .map(|o| (o.class.as_str(), o.dimensions));
    Ok(anchordist::head::projection::mean_dimensions(
        objects, classes,
    )?)
}

#[cfg(test)]
mod tests {
    #[test]
    fn help_of_changes_the_named_argument_only_and_keeps_the_order() {
        let cmd = clap::Command::new("c")
            .arg(clap::Arg::new("a").long("a").help("old a"))
            .arg(clap::Arg::new("b").long("b").help("old b"))
            .mut_args(super::help_of("a", "new a"));
        let helps: Vec<(String, String)> = cmd
            .get_arguments()
            .map(|a| (a.get_id().to_string(), a.get_help().unwrap().to_string()))
            .collect();
        assert_eq!(
            helps,
            [("a".into(), "new a".into()), ("b".into(), "old b".into())]
        );
    }
}
