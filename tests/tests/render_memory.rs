//! Issue 15 item 6: building, rendering and dropping scenes one after another — every rollout,
//! scene preview and replay builds its own `World`, and the workstation runs each job on a thread
//! of its own — must not grow the process. Its own test binary, so that no other test's
//! allocations share the process while it measures.
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task, World};

fn rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let kb: f64 = status.lines().find_map(|l| l.strip_prefix("VmRSS:")).unwrap().trim().trim_end_matches("kB").trim().parse().unwrap();
    kb / 1024.0
}

fn render(seed: u64) {
    let setting = if seed.is_multiple_of(2) { Setting::Orig } else { Setting::New };
    let mut w = World::new(SceneSpec::new(Task::ALL[seed as usize % Task::ALL.len()], setting, Embodiment::Robot, seed)).unwrap();
    w.render().unwrap();
}

#[test]
fn scenes_built_rendered_and_dropped_do_not_grow_the_process() {
    // Warm up: the first scenes load Mesa, compile its shaders and fill the allocator's pools.
    for seed in 0..4 {
        render(seed);
    }
    let before = rss_mb();
    for seed in 4..24 {
        render(seed);
    }
    let one_thread = rss_mb();
    // As the workstation's jobs do: each scene on a thread that then ends.
    for seed in 24..44 {
        std::thread::spawn(move || render(seed)).join().unwrap();
    }
    let threads = rss_mb();
    eprintln!("20 scenes on one thread: {before:.1} -> {one_thread:.1} MB; 20 more, each on its own thread: -> {threads:.1} MB");
    // Before the fix each thread left its renderer's context behind, ~8 MB: 20 grew by ~160 MB.
    assert!(one_thread - before < 25.0, "20 scenes on one thread grew the process by {:.1} MB", one_thread - before);
    assert!(threads - one_thread < 25.0, "20 scenes, each on its own thread, grew the process by {:.1} MB", threads - one_thread);
}
