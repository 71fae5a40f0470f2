//! A model file whose embedded configuration is arbitrary: `Model::from_bytes` and
//! `Model::load` (the header read and checked before the body) must return `Ok` or `Err`,
//! never panic, abort or allocate for what an unchecked configuration declares (run with
//! `-malloc_limit_mb=2048`).
//!
//! The input is one flag byte and the configuration text. The harness wraps the text in a
//! valid container whose tensors are the ones the configuration declares (when they are few
//! enough to write), so that the fuzzer reaches the config-to-network step behind the CRCs;
//! the flags drop a tensor, change a shape, store a NaN or halve the dtype, and choose whether
//! the file is also loaded from disk. A model that loads runs one forward pass when it is
//! small.

#![no_main]

use anchordist::config::ModelConfig;
use anchordist::layers::Mode;
use anchordist::model::Model;
use anchordist::tensor::Tensor;
use anchordist::threads::Threads;
use anchordist_weights::{DType, Tensor as FileTensor, WeightFile};
use libfuzzer_sys::fuzz_target;

/// The most values the harness writes (4 MiB of f32): larger declared models get no
/// tensors, which the library must refuse without building them.
const MAX_WRITTEN_VALUES: u64 = 1 << 20;
/// The most inference memory of a model that is run once.
const MAX_RUN_BYTES: u64 = 32 << 20;

fuzz_target!(|data: &[u8]| {
    let Some((&flags, cfg)) = data.split_first() else {
        return;
    };
    let text = String::from_utf8_lossy(cfg).into_owned();
    let mut file = WeightFile::new(text.clone());
    let declared = ModelConfig::from_cfg(&text)
        .ok()
        .and_then(|c| c.network.declared_tensors().ok())
        .unwrap_or_default();
    let total = declared.iter().fold(0u64, |n, t| n.saturating_add(t.len()));
    if total <= MAX_WRITTEN_VALUES {
        let dtype = if flags & 8 != 0 {
            DType::F16
        } else {
            DType::F32
        };
        for (i, t) in declared.iter().enumerate() {
            let mut shape = t.shape.clone();
            if flags & 2 != 0 && i == 0 {
                if let Some(d) = shape.first_mut() {
                    *d += 1;
                }
            }
            let len: usize = shape.iter().product();
            let mut values = vec![0.01f32; len];
            if flags & 4 != 0 && i == 0 {
                if let Some(v) = values.first_mut() {
                    *v = f32::NAN;
                }
            }
            file.tensors
                .push(FileTensor::from_f32_as(t.name.clone(), shape, &values, dtype).unwrap());
        }
        if flags & 1 != 0 {
            file.tensors.pop();
        }
    }
    let Ok(bytes) = file.to_bytes() else {
        return;
    };
    let loaded = Model::from_bytes(&bytes);
    if flags & 16 != 0 {
        let path = std::env::temp_dir().join(format!("fuzz-model-cfg-{}.adw", std::process::id()));
        std::fs::write(&path, &bytes).unwrap();
        let from_disk = Model::load(&path);
        std::fs::remove_file(&path).unwrap();
        assert_eq!(
            from_disk.is_ok(),
            loaded.is_ok(),
            "the file and its bytes load alike: {:?} / {:?}",
            from_disk.as_ref().err().map(|e| e.to_string()),
            loaded.as_ref().err().map(|e| e.to_string())
        );
    }
    let Ok(mut model) = loaded else {
        return;
    };
    let input = model.config.input_shape();
    let small = model
        .config
        .network
        .inference_memory(input)
        .is_ok_and(|m| m.total() <= MAX_RUN_BYTES);
    if small && model.network.reserve_inference(input).is_ok() {
        let x = Tensor::zeros(input);
        let _ = model
            .network
            .forward(&Threads::single(), &x, Mode::Inference);
    }
});
