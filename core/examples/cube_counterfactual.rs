//! Does the policy act on where swap-place's cubes are? Each scene is built twice, both arms at
//! home: as sampled (A at its spot: the start, where the expert fetches A), and with A already on
//! the buffer (what the scene looks like once A is staged, where the expert's other hand fetches
//! B). The policy's first action chunk is sampled in each, and each hand's motion over the chunk
//! is projected on the direction to its next object: A's hand towards A's original spot, B's hand
//! towards B. A policy that reads the cubes moves A's hand in the first scene and B's hand in the
//! second; one that does not moves the same hand in both.
//!
//! `cargo run --release -p wam-core --example cube_counterfactual -- MODEL.safetensors AE.safetensors [SEED0] [SCENES]`

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use wam_core::model::ae::TrainedAe;
use wam_core::model::candle_core::Device;
use wam_core::model::policy::{Combine, Policy};
use wam_core::model::samples::goal_index;
use wam_core::model::stages::TrainedWam;
use wam_core::sim::scene::Layout;
use wam_core::sim::{Embodiment, Hand, SceneSpec, Setting, Task, World};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        return Err("usage: cube_counterfactual MODEL.safetensors AE.safetensors [SEED0] [SCENES]".into());
    }
    let dev = Device::Cpu;
    let wam = TrainedWam::load(std::path::Path::new(&args[0]), &dev)?.frozen()?;
    let ae = TrainedAe::load(std::path::Path::new(&args[1]), &dev)?.frozen(&dev)?;
    let seed0: u64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(210_000);
    let scenes: u64 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(10);
    const DRAWS: u64 = 4;
    println!("scene variant  | A on its spot: A's hand, B's hand (cm towards their object) | A on the buffer: A's hand, B's hand");
    let mut sums = [[0.0f64; 2]; 2];
    for seed in seed0..seed0 + scenes {
        for variant in 0..2usize {
            let (a, b) = if variant == 0 { (0, 1) } else { (1, 0) }; // objects: [red, blue]
            let start = Layout::sample(Task::SwapPlace, Setting::Orig, seed);
            let mut staged = start.clone();
            let buf = &start.fixtures[0];
            staged.objects[a].pos = [buf.pos[0], buf.pos[1], buf.top() + start.objects[a].shape.rest_height()];
            // The hand on each object's side, as the expert's plan picks it.
            let (ha, hb) = (Hand::for_x(start.objects[a].pos[0]).idx(), Hand::for_x(start.objects[b].pos[0]).idx());
            let policy = Policy {
                wam: &wam.wam,
                ae: &ae,
                fast: None,
                context: None,
                stride: wam.wam.cfg.frame_stride,
                ode_steps: 8,
                goal: goal_index(&wam.wam.cfg, "swap-place", variant),
                samples: 1,
                combine: Combine::Mean,
                temperature: 1.0,
                guidance: 1.0,
            };
            let mut row = Vec::new();
            for (c, layout) in [start.clone(), staged].into_iter().enumerate() {
                let spec = SceneSpec::new(Task::SwapPlace, Setting::Orig, Embodiment::Robot, seed);
                let mut world = World::with_layout(spec, layout)?;
                let img = world.render()?;
                let history = vec![policy.encode(&img)?];
                let p = world.proprio();
                let (mut ma, mut mb) = (0.0, 0.0);
                for d in 0..DRAWS {
                    let mut rng = ChaCha8Rng::seed_from_u64(seed * 10 + d);
                    let (chunk, _) = policy.act(&history, &[p.to_vec()], start.table_h, &mut rng)?;
                    let towards = |hand: usize, target: [f64; 3]| {
                        let o = 5 * hand;
                        let (dx, dy): (f64, f64) = chunk.iter().fold((0.0, 0.0), |(x, y), a| (x + a[o], y + a[o + 1]));
                        let (tx, ty) = (target[0] - p[o] as f64, target[1] - p[o + 1] as f64);
                        (dx * tx + dy * ty) / (tx * tx + ty * ty).sqrt()
                    };
                    ma += towards(ha, start.objects[a].pos) / DRAWS as f64;
                    mb += towards(hb, start.objects[b].pos) / DRAWS as f64;
                }
                sums[c][0] += ma;
                sums[c][1] += mb;
                row.push(format!("{:+6.1} {:+6.1}", 100.0 * ma, 100.0 * mb));
            }
            println!("{seed} {:<10} | {:>27} | {:>27}", Task::SwapPlace.variants()[variant], row[0], row[1]);
        }
    }
    let n = (2 * scenes) as f64;
    println!(
        "mean over {n} scenes: A on its spot: A's hand {:+.1} cm, B's hand {:+.1} cm | A on the buffer: A's hand {:+.1} cm, B's hand {:+.1} cm",
        100.0 * sums[0][0] / n,
        100.0 * sums[0][1] / n,
        100.0 * sums[1][0] / n,
        100.0 * sums[1][1] / n
    );
    Ok(())
}
