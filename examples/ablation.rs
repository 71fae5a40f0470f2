//! Runs the ablation of docs/method.md §6 with the library alone: every variant at k = 1 and 2
//! with squared anchor distances, and 3D proj, each trained one epoch, evaluated beside the
//! baselines, and the findings checked.
//!
//! `cargo run --release --example ablation [DATA OUT]`: DATA is a dataset in KITTI layout with
//! `ImageSets/train.txt` and `ImageSets/val.txt`, OUT the output folder. Without them, a tiny
//! synthetic dataset and the output are made under the system's temporary directory (a
//! minute or so), and removed at the end.

use anchordist::anchors::DistanceFormat;
use anchordist::data::dataset::DEFAULT_MAX_BAD_FRAMES;
use anchordist::data::synth::{write_dataset, DatasetSpec};
use anchordist::eval::ablation::{self, AblationEvent, AblationOptions, BaseNetwork};
use anchordist::Threads;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let threads = Threads::new(None)?;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let scratch = std::env::temp_dir().join(format!("anchordist-ablation-{}", std::process::id()));
    let (data, out) = match &args[..] {
        [data, out] => (data.into(), out.into()),
        [] => {
            let spec = DatasetSpec {
                seed: 1,
                ..DatasetSpec::clean(16, 416, 128)
            };
            write_dataset(&scratch.join("data"), &spec, &threads, &|| {})?;
            (scratch.join("data"), scratch.join("out"))
        }
        _ => return Err("give DATA OUT, or nothing for a synthetic dataset".into()),
    };

    let options = AblationOptions {
        data,
        out,
        ks: vec![1, 2],
        formats: vec![DistanceFormat::Squared],
        network: BaseNetwork::default(),
        epochs_per_model: 1,
        time_per_model: None,
        seed: 0,
        batch: 4,
        learning_rate: 1e-3,
        cache_mb: 256,
        max_bad_frames: DEFAULT_MAX_BAD_FRAMES,
    };
    let result = ablation::run(&options, &threads, &mut |event| {
        if let AblationEvent::Evaluated(o) = event {
            let rmse = o.report.association.rmse;
            println!("{} k={}: RMSE {rmse:.2} m", o.variant.method(), o.variant.k);
        }
    })?;
    println!("\n{}\n{}", result.tables.ablation, result.tables.findings);
    if args.is_empty() {
        std::fs::remove_dir_all(&scratch)?;
    }
    Ok(())
}
