//! three.js comes from npm (web/package.json + lock), installed by scripts/setup.sh, and is
//! embedded into the binary here: fail early, saying what to run, when it is missing.
fn main() {
    // Read at run time, not with env!(): clones sharing one target dir share this script's
    // binary, and a path baked in at its compile time would point into another clone.
    let dir = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into()));
    for f in ["node_modules/three/build/three.module.min.js", "node_modules/three/examples/jsm/controls/OrbitControls.js"] {
        let p = dir.join(f);
        println!("cargo:rerun-if-changed={}", p.display());
        if !p.exists() {
            panic!("{} is missing: run `npm ci` in web/ (scripts/setup.sh does it)", p.display());
        }
    }
    println!("cargo:rerun-if-changed=static");
}
