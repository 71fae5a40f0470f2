//! Gives the shared library the soname `libanchordist_c.so.<AD_ABI_VERSION>` on ELF targets, so
//! that a program linked against it runs only with a library of the same ABI. The number is
//! read from `src/lib.rs`'s `AD_ABI_VERSION`, the one definition of it (cbindgen writes it into
//! the header as a macro).

fn main() {
    println!("cargo:rerun-if-changed=src/lib.rs");
    let source = std::fs::read_to_string("src/lib.rs").expect("reading capi/src/lib.rs");
    let abi: u32 = source
        .lines()
        .find_map(|l| l.strip_prefix("pub const AD_ABI_VERSION: u32 = "))
        .and_then(|rest| rest.strip_suffix(';'))
        .and_then(|n| n.parse().ok())
        .expect("capi/src/lib.rs defines `pub const AD_ABI_VERSION: u32 = N;` on one line");
    let os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    match os.as_str() {
        "macos" | "ios" => {
            println!(
                "cargo:rustc-cdylib-link-arg=-Wl,-install_name,@rpath/libanchordist_c.{abi}.dylib"
            )
        }
        "windows" => {}
        _ => println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,libanchordist_c.so.{abi}"),
    }
}
