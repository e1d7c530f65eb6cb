//! Does the frame autoencoder keep where the small objects are? Records swap-place expert
//! episodes in `orig` (whose cubes keep their colours), and writes every 5th camera frame next
//! to its reconstruction (`decode(encode(frame))`) as raw RGB, with the cubes' and hands' world
//! positions, for an offline comparison of where the red and blue pixels are, and each frame's
//! latent (little-endian f32, `[g, g, c]`), for a probe of what the WAM can read from it.
//!
//! `cargo run --release -p wam-core --example ae_probe -- assets/ae.safetensors OUT_DIR`, then
//! `python3 scripts/ae-probe.py OUT_DIR`.

use std::io::Write;
use wam_core::model::ae::{images_to_tensor, tensor_to_images, TrainedAe};
use wam_core::model::candle_core::Device;
use wam_core::sim::expert::{robot_episode, RecordOptions};
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [ae, out] = args.as_slice() else { return Err("usage: ae_probe AE.safetensors OUT_DIR".into()) };
    let (ae, out) = (std::path::Path::new(ae), std::path::Path::new(out));
    std::fs::create_dir_all(out)?;
    let dev = Device::Cpu;
    let ae = TrainedAe::load(ae, &dev)?;
    let mut pixels = std::io::BufWriter::new(std::fs::File::create(out.join("frames.u8"))?);
    let mut meta = std::io::BufWriter::new(std::fs::File::create(out.join("frames.jsonl"))?);
    let mut latents = std::io::BufWriter::new(std::fs::File::create(out.join("latents.f32"))?);
    for seed in 0..8u64 {
        for variant in 0..2 {
            let spec = SceneSpec::new(Task::SwapPlace, Setting::Orig, Embodiment::Robot, 250_000 + seed);
            let ep = robot_episode(spec, variant, RecordOptions::default())?;
            for (t, s) in ep.steps.iter().enumerate().step_by(5) {
                let img = s.image.as_ref().ok_or("no image")?;
                let x = images_to_tensor(&[img], ae.ae.cfg.resolution, &dev)?;
                let z = ae.ae.encode(&x)?;
                let rec = &tensor_to_images(&ae.ae.decode(&z)?)?[0];
                for v in z.flatten_all()?.to_vec1::<f32>()? {
                    latents.write_all(&v.to_le_bytes())?;
                }
                pixels.write_all(&img.rgb)?;
                pixels.write_all(&rec.rgb)?;
                let objects: Vec<[f64; 3]> = s.frame.objects.iter().map(|p| p.pos).collect();
                writeln!(meta, "{}", serde_json::json!({"seed": 250_000 + seed, "variant": variant, "step": t, "size": img.width, "ee": s.frame.ee, "objects": objects}))?;
            }
        }
    }
    Ok(())
}
