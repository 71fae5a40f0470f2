//! Memory: whatever the lengths and counts in a file claim, a reader allocates at most a small
//! multiple of the input's size. A counting allocator measures the peak of live bytes while
//! each reader parses seeds, mutations of them with huge length fields, and crafted headers.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use anchordist_weights::{AdwReader, DarknetWeights, SafetensorsReader};
use proptest::prelude::*;

struct Counting;

thread_local! {
    // Per thread, so that tests running in parallel do not count each other's allocations.
    // `const` initialisation keeps these from allocating themselves.
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let live = LIVE.get() + layout.size() as isize;
        LIVE.set(live);
        PEAK.set(PEAK.get().max(live));
        System.alloc(layout)
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.set(LIVE.get() - layout.size() as isize);
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The most bytes live at once (above those live before) while `f` runs.
fn peak_during(f: impl FnOnce()) -> usize {
    let base = LIVE.get();
    PEAK.set(base);
    f();
    (PEAK.get() - base) as usize
}

/// The bound checked: 24 times the input, plus 4 KiB for error messages. The largest factor
/// (about 17) is a safetensors shape of zeros: each 2-byte `0,` becomes an 8-byte `u64` in
/// serde's vector (up to twice that while it grows) and then an 8-byte `usize`.
fn assert_bounded(input: &[u8]) {
    let peak = peak_during(|| {
        let _ = AdwReader::parse(input);
        let _ = SafetensorsReader::parse(input);
        let _ = DarknetWeights::parse(input).map(|mut w| w.take(usize::MAX));
    });
    assert!(
        peak <= 24 * input.len() + 4096,
        "{peak} bytes allocated for a {}-byte input",
        input.len()
    );
}

fn seed(name: &str) -> Vec<u8> {
    std::fs::read(format!("{}/fuzz/corpus/{name}", env!("CARGO_MANIFEST_DIR"))).unwrap()
}

#[test]
fn crafted_huge_claims_allocate_little() {
    // An .adw header claiming 2^32 - 1 tensors, with a valid checksum.
    let mut b = seed("adw/seed-small");
    let mut sealed = b.clone();
    assert!(anchordist_weights::fuzz::reseal_adw(&mut sealed));
    assert_bounded(&sealed);
    b[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    assert_bounded(&b);
    // safetensors: a 100 MB header claim, a long shape, many tiny tensors.
    let mut st = 100_000_000u64.to_le_bytes().to_vec();
    st.extend_from_slice(b"{}");
    assert_bounded(&st);
    let shape = vec!["0"; 5000].join(",");
    let json = format!(r#"{{"a":{{"dtype":"F32","shape":[{shape}],"data_offsets":[0,0]}}}}"#);
    let mut st = (json.len() as u64).to_le_bytes().to_vec();
    st.extend_from_slice(json.as_bytes());
    assert_bounded(&st);
    let many: Vec<String> = (0..2000)
        .map(|i| format!(r#""{i}":{{"dtype":"U8","shape":[0],"data_offsets":[0,0]}}"#))
        .collect();
    let json = format!("{{{}}}", many.join(","));
    let mut st = (json.len() as u64).to_le_bytes().to_vec();
    st.extend_from_slice(json.as_bytes());
    assert!(SafetensorsReader::parse(&st).is_ok());
    assert_bounded(&st);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 500, ..ProptestConfig::default() })]

    #[test]
    fn mutated_seeds_allocate_little(
        which in 0usize..4,
        at in any::<usize>(),
        value in prop_oneof![Just(u64::MAX), Just(u64::from(u32::MAX)), any::<u64>()],
        wide in any::<bool>(),
    ) {
        let name = ["adw/seed-small", "adw/seed-checkpoint", "safetensors/seed-model", "darknet/seed-v0.2"][which];
        let mut b = seed(name);
        let w = if wide { 8 } else { 4 };
        let p = at % (b.len() - w + 1);
        b[p..p + w].copy_from_slice(&value.to_le_bytes()[..w]);
        anchordist_weights::fuzz::reseal_adw(&mut b);
        assert_bounded(&b);
    }
}
