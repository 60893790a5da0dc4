//! Puts `memory.x` on the linker path and embeds the model blob named by
//! `VRB_BLOB` (`make firmware` copies the committed trained tiny blob there),
//! and the self-test's expectation named by `VRB_EXPECT` (`vrb-host expect`).

use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("OUT_DIR"));
    std::fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-env-changed=VRB_BLOB");
    let blob = std::env::var_os("VRB_BLOB").map(PathBuf::from);
    let dst = out.join("model.vrbq");
    match blob {
        Some(p) => {
            println!("cargo:rerun-if-changed={}", p.display());
            std::fs::copy(&p, &dst).unwrap_or_else(|e| panic!("VRB_BLOB={}: {e}", p.display()));
        }
        // No model given: embed an empty blob; the check then reports that and fails.
        None => std::fs::write(&dst, []).expect("write empty blob"),
    }
    println!("cargo:rerun-if-env-changed=VRB_EXPECT");
    let dst = out.join("expect.bin");
    match std::env::var_os("VRB_EXPECT").map(PathBuf::from) {
        Some(p) => {
            println!("cargo:rerun-if-changed={}", p.display());
            std::fs::copy(&p, &dst).unwrap_or_else(|e| panic!("VRB_EXPECT={}: {e}", p.display()));
        }
        None => std::fs::write(&dst, []).expect("write empty expectation"),
    }
}
