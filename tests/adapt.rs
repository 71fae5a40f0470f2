//! `anchordist adapt` through the binary: the committed model's batch-norm statistics
//! measured on three shared real frames, written as a model that loads and differs from the
//! input only in those statistics; and the input is never the output.

use anchordist::model::Model;

#[path = "support/binary.rs"]
mod binary;

fn adapt(args: &[&str]) -> (bool, String) {
    let run = binary::run(std::iter::once(&"adapt").chain(args));
    (run.ok(), run.text())
}

#[test]
fn adapts_the_statistics_and_never_overwrites_its_input() {
    let model = "models/synth-car-k5-mult0.25-416x128.adw";
    if !std::path::Path::new("../shared/data/kitti/training/image_2/000000.png").exists() {
        eprintln!("skipped: ../shared/data/kitti is absent");
        return;
    }
    let dir = std::env::temp_dir().join(format!("anchordist-adapt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let split = dir.join("three.txt");
    std::fs::write(&split, "000001\n000002\n000003\n").unwrap();
    let out = dir.join("adapted.adw");
    let common = [
        "--data",
        "../shared/data/kitti",
        "--split",
        split.to_str().unwrap(),
    ];
    let (ok, text) = adapt(
        &[
            &["--weights", model, "--out", out.to_str().unwrap()][..],
            &common,
        ]
        .concat(),
    );
    assert!(ok, "{text}");
    assert!(text.contains("on 3 frames"), "{text}");
    let (before, after) = (
        Model::load(model.as_ref()).unwrap(),
        Model::load(&out).unwrap(),
    );
    let tensors = |m: &Model| {
        m.network
            .named_tensors()
            .iter()
            .map(|t| (t.name.clone(), t.values.to_vec()))
            .collect::<Vec<_>>()
    };
    let mut changed = 0;
    for ((name, a), (other, b)) in tensors(&before).into_iter().zip(tensors(&after)) {
        assert_eq!(name, other);
        if a != b {
            assert!(name.contains("running"), "{name} changed");
            changed += 1;
        }
    }
    assert!(changed > 0, "no statistics moved");
    let copy = dir.join("model.adw");
    std::fs::copy(model, &copy).unwrap();
    let (ok, text) = adapt(
        &[
            &[
                "--weights",
                copy.to_str().unwrap(),
                "--out",
                copy.to_str().unwrap(),
            ][..],
            &common,
        ]
        .concat(),
    );
    let untouched = std::fs::read(&copy).unwrap() == std::fs::read(model).unwrap();
    assert!(!ok && text.contains("is the same as --weights"), "{text}");
    assert!(untouched, "the input was overwritten");

    // A frame without an image: skipped and reported, and the command fails unless the
    // fraction of bad frames allowed covers it.
    let gappy = dir.join("gappy.txt");
    std::fs::write(
        &gappy,
        "000001
999999
000003
",
    )
    .unwrap();
    let with_gap = |extra: &[&str]| {
        let out = dir.join("gappy.adw");
        let mut args = vec![
            "--weights",
            model,
            "--out",
            out.to_str().unwrap(),
            "--data",
            "../shared/data/kitti",
            "--split",
            gappy.to_str().unwrap(),
        ];
        args.extend(extra);
        adapt(&args)
    };
    let (ok, text) = with_gap(&[]);
    assert!(!ok && text.contains("999999"), "{text}");
    let (ok, text) = with_gap(&["--max-bad-frames", "0.5"]);
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(ok, "{text}");
    assert!(
        text.contains("skipped frame 999999") && text.contains("on 2 frames"),
        "{text}"
    );
}
