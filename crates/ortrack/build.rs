//! Build-time check of what OpenH264's bundled build will use.
//!
//! `openh264-sys2` assembles OpenH264's x86 SIMD kernels only when `nasm` is
//! found (`$NASM`, else `nasm` on the `PATH`); without it, it falls back to the
//! C++ paths without a word, and H.264 decoding is 1.5-3x slower. This script
//! looks the same way, warns when nasm is missing, and records what it found
//! as `ORTRACK_BUILD_NASM` (`yes` / `no`) for the video benchmark to print.

use std::process::Command;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=NASM");
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    if arch != "x86_64" && arch != "x86" {
        println!("cargo:rustc-env=ORTRACK_BUILD_NASM=not-x86");
        return;
    }
    let nasm = std::env::var("NASM").unwrap_or_else(|_| "nasm".to_string());
    let found = Command::new(&nasm)
        .arg("-v")
        .output()
        .is_ok_and(|o| o.status.success());
    println!(
        "cargo:rustc-env=ORTRACK_BUILD_NASM={}",
        if found { "yes" } else { "no" }
    );
    if !found {
        println!(
            "cargo:warning=nasm not found: OpenH264 is built without its SIMD kernels and \
             H.264 decoding is 1.5-3x slower; `apt-get install nasm`, then \
             `cargo clean -p openh264-sys2` and rebuild"
        );
    }
}
