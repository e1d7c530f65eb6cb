//! three.js comes from npm (web/package.json + lock), installed by scripts/setup.sh, and is
//! embedded into the binary here: fail early, saying what to run, when it is missing.
fn main() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for f in ["node_modules/three/build/three.module.min.js", "node_modules/three/examples/jsm/controls/OrbitControls.js"] {
        let p = dir.join(f);
        println!("cargo:rerun-if-changed={}", p.display());
        if !p.exists() {
            panic!("{} is missing: run `npm ci` in web/ (scripts/setup.sh does it)", p.display());
        }
    }
    println!("cargo:rerun-if-changed=static");
}
