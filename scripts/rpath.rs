//! Build script shared by the crates that produce executables (the app, test binaries):
//! it records where the MuJoCo shared library lives, so `wam` and the tests run without
//! LD_LIBRARY_PATH. `.cargo/config.toml` sets MUJOCO_DYNAMIC_LINK_DIR to `.deps/mujoco/lib`.
//!
//! The clone's own folder comes first; then a copy beside the binaries
//! (`<target>/<profile>/mujoco-lib`, put there by scripts/setup.sh), so that a build directory
//! shared by several clones keeps working when the clone that last linked it is gone.
fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    println!("cargo:rustc-link-arg=-Wl,-rpath,$ORIGIN/mujoco-lib:$ORIGIN/../mujoco-lib");
}
