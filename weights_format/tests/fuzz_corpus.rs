//! The fuzzing entry points on stable: every committed seed, proptest mutations of the seeds
//! (truncations, bit flips, huge length fields, inserted and deleted bytes), and each input
//! that a fuzzer run found, as a named regression test.

mod common;

use std::path::{Path, PathBuf};

use anchordist_weights::checkpoint::{optim_name, TrainState};
use anchordist_weights::{darknet, fuzz, safetensors, DType, DarknetHeader, Tensor, WeightFile};
use proptest::prelude::*;

fn corpus_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target)
}

/// The committed seeds of a target (files named `seed-*`), sorted by name.
fn seeds(target: &str) -> Vec<Vec<u8>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(corpus_dir(target))
        .expect("the seed corpus is committed")
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("seed-")
        })
        .collect();
    paths.sort();
    paths.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

/// What the seed files hold; `regenerate_seed_corpora` writes them.
fn seed_files() -> Vec<(&'static str, &'static str, Vec<u8>)> {
    let mut out = Vec::new();
    out.push((
        "adw",
        "seed-small",
        common::small_file().to_bytes().unwrap(),
    ));
    let mut ck = WeightFile::new("[net]\n[convolutional]\nfilters=2\n");
    ck.tensors
        .push(Tensor::from_f32_as("w", vec![2, 1], &[1.0, 2.0], DType::BF16).unwrap());
    ck.tensors
        .push(Tensor::from_f32(optim_name("adam_m", "w"), vec![2, 1], &[0.0, 0.5]).unwrap());
    ck.tensors
        .push(Tensor::from_f32("empty", vec![0], &[]).unwrap());
    TrainState {
        step: 10,
        epoch: 1,
        rng_state: vec![9; 16],
        learning_rate: 0.01,
    }
    .store(&mut ck);
    out.push(("adw", "seed-checkpoint", ck.to_bytes().unwrap()));
    out.push((
        "adw",
        "seed-empty-model",
        WeightFile::new("").to_bytes().unwrap(),
    ));

    let conv: Vec<f32> = (0..24).map(|i| i as f32 * 0.5).collect();
    for (name, major, minor) in [
        ("seed-v0.1", 0, 1),
        ("seed-v0.2", 0, 2),
        ("seed-v1.0", 1, 0),
    ] {
        let h = DarknetHeader {
            major,
            minor,
            revision: 0,
            seen: 12800,
        };
        out.push(("darknet", name, darknet::to_bytes(&h, &conv).unwrap()));
    }

    let ts: Vec<Tensor> = vec![
        Tensor::from_f32("backbone.0.conv.weight", vec![2, 1, 1, 1], &[1.0, 2.0]).unwrap(),
        Tensor::from_f32_as(
            "backbone.0.bn.running_var",
            vec![2],
            &[1.0, 0.5],
            DType::F16,
        )
        .unwrap(),
        Tensor::new(
            "backbone.0.bn.num_batches_tracked",
            DType::I64,
            vec![],
            3i64.to_le_bytes().to_vec(),
        )
        .unwrap(),
    ];
    let views: Vec<_> = ts.iter().map(|t| t.view()).collect();
    let meta = [("format".to_string(), "pt".to_string())].into();
    out.push((
        "safetensors",
        "seed-model",
        safetensors::to_bytes(&views, &meta).unwrap(),
    ));
    out.push((
        "safetensors",
        "seed-empty",
        safetensors::to_bytes(&[], &Default::default()).unwrap(),
    ));
    out
}

/// Rewrites the seed files from `seed_files` (run with `--ignored` after a format change).
#[test]
#[ignore]
fn regenerate_seed_corpora() {
    for (target, name, bytes) in seed_files() {
        std::fs::create_dir_all(corpus_dir(target)).unwrap();
        std::fs::write(corpus_dir(target).join(name), bytes).unwrap();
    }
}

#[test]
fn committed_seeds_are_current_and_pass() {
    for (target, name, bytes) in seed_files() {
        let path = corpus_dir(target).join(name);
        let committed = std::fs::read(&path).unwrap_or_default();
        assert!(
            committed == bytes,
            "{} differs from what the writer gives: run \
             `cargo test -p anchordist-weights --test fuzz_corpus -- --ignored`",
            path.display()
        );
    }
    for (target, run) in TARGETS {
        let all = seeds(target);
        assert!(!all.is_empty(), "no seeds for {target}");
        all.iter().for_each(|s| run(s));
    }
}

type Entry = fn(&[u8]);
const TARGETS: [(&str, Entry); 3] = [
    ("adw", fuzz::adw),
    ("darknet", fuzz::darknet),
    ("safetensors", fuzz::safetensors),
];

#[derive(Debug, Clone)]
enum Mutation {
    Truncate(usize),
    FlipBit(usize),
    /// Overwrite 4 or 8 bytes with a value chosen to break length fields.
    Huge {
        at: usize,
        wide: bool,
        value: u64,
    },
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    SetByte(usize, u8),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let huge = prop_oneof![
        Just(u64::MAX),
        Just(u64::from(u32::MAX)),
        Just(1u64 << 31),
        Just(1u64 << 40),
        Just(0u64),
        any::<u64>(),
    ];
    prop_oneof![
        any::<usize>().prop_map(Mutation::Truncate),
        any::<usize>().prop_map(Mutation::FlipBit),
        (any::<usize>(), any::<bool>(), huge).prop_map(|(at, wide, value)| Mutation::Huge {
            at,
            wide,
            value
        }),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(at, b)| Mutation::Insert(at, b)),
        (any::<usize>(), 1usize..64).prop_map(|(at, n)| Mutation::Delete(at, n)),
        (any::<usize>(), any::<u8>()).prop_map(|(at, b)| Mutation::SetByte(at, b)),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let len = bytes.len();
    let at = |i: usize| if len == 0 { 0 } else { i % len };
    match m {
        Mutation::Truncate(n) => bytes.truncate(at(*n)),
        Mutation::FlipBit(i) if len > 0 => bytes[at(i / 8)] ^= 1 << (i % 8),
        Mutation::Huge { at: i, wide, value } => {
            let w = if *wide { 8 } else { 4 };
            if len >= w {
                let p = i % (len - w + 1);
                bytes[p..p + w].copy_from_slice(&value.to_le_bytes()[..w]);
            }
        }
        Mutation::Insert(i, b) => {
            let p = if len == 0 { 0 } else { i % (len + 1) };
            bytes.splice(p..p, b.iter().copied());
        }
        Mutation::Delete(i, n) if len > 0 => {
            let p = at(*i);
            bytes.drain(p..(p + n).min(len));
        }
        Mutation::SetByte(i, b) if len > 0 => bytes[at(*i)] = *b,
        _ => {}
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn mutated_seeds_never_panic(
        target in 0usize..3,
        seed in any::<prop::sample::Index>(),
        mutations in prop::collection::vec(mutation(), 1..6),
    ) {
        let (name, run) = TARGETS[target];
        let all = seeds(name);
        let mut bytes = seed.get(&all).clone();
        for m in &mutations {
            apply(&mut bytes, m);
        }
        run(&bytes);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        for (_, run) in TARGETS {
            run(&bytes);
        }
    }
}
