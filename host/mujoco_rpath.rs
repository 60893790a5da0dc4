//! Bakes libmujoco's folder in as an rpath of the binaries, tests and
//! benches of the crates that link it (their Cargo.toml `build` names this file).
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
