//! The skill memory library: every operation, its errors, and crash safety under kill -9.
use std::path::Path;
use wam_core::memory::library::{validate_name, Entry, Filter, SortBy};
use wam_core::memory::{blend, Library, Memory, MemoryError};
use wam_core::model::candle_core::{Device, Tensor};
use wam_tests::seeded_memory as mem;

fn names(lib: &Library) -> Vec<String> {
    lib.list(&Filter::default(), SortBy::Name).unwrap().iter().map(|e| e.name().to_string()).collect()
}

fn w1(m: &Memory) -> Vec<f32> {
    m.fast[0].w1.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn every_library_operation_works_and_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let lib = Library::open(dir.path()).unwrap();
    let a = mem("fpA", "deliver-drink", 1, 64);
    lib.save("drink-left", &a, false).unwrap();
    lib.save("stamp", &mem("fpA", "stamp-paper", 2, 64), false).unwrap();
    let back = lib.load("drink-left", "fpA").unwrap();
    assert_eq!(w1(&back), w1(&a));
    assert_eq!(back.meta.name, "drink-left");
    assert_eq!(back.thumbnail, a.thumbnail);
    assert_eq!(back.meta.loss_after, Some(1.5));

    // Sorting and filtering.
    assert_eq!(names(&lib), ["drink-left", "stamp"]);
    let by_created: Vec<_> = lib.list(&Filter::default(), SortBy::Created).unwrap().iter().map(|e| e.name().to_string()).collect();
    assert_eq!(by_created, ["stamp", "drink-left"], "newest first");
    let only = lib.list(&Filter { task: Some("stamp-paper".into()), ..Default::default() }, SortBy::Name).unwrap();
    assert_eq!(only.len(), 1);
    assert_eq!(lib.list(&Filter { text: Some("DELIVER".into()), ..Default::default() }, SortBy::Name).unwrap().len(), 1);

    // Tags and notes.
    lib.tag("stamp", &["good".into(), "kitchen".into()], &[]).unwrap();
    let m = lib.tag("stamp", &[], &["kitchen".into()]).unwrap();
    assert_eq!(m.tags, ["good"]);
    lib.update("stamp", |m| m.notes = "three demos".into()).unwrap();
    assert_eq!(lib.list(&Filter { tags: vec!["good".into()], ..Default::default() }, SortBy::Name).unwrap().len(), 1);
    assert_eq!(lib.read("stamp").unwrap().meta.notes, "three demos");
    assert!(lib.tag("stamp", &["has space".into()], &[]).is_err());

    // Rename (never clobbering), delete to the trash, restore.
    assert!(matches!(lib.rename("stamp", "drink-left", false), Err(MemoryError::Exists(_))));
    lib.rename("stamp", "stamp-good", false).unwrap();
    assert_eq!(names(&lib), ["drink-left", "stamp-good"]);
    let t = lib.delete("stamp-good").unwrap();
    assert!(t.path.exists());
    assert_eq!(names(&lib), ["drink-left"]);
    assert_eq!(lib.trash()[0].name, "stamp-good");
    lib.restore("stamp-good", false).unwrap();
    assert_eq!(lib.read("stamp-good").unwrap().meta.tags, ["good"]);
    assert!(lib.trash().is_empty());
    assert!(matches!(lib.restore("stamp-good", false), Err(MemoryError::NotFound(..))));

    // Export, import under another name, and from another model.
    let file = dir.path().join("out/shared.safetensors");
    lib.export("drink-left", &file, false).unwrap();
    assert!(matches!(lib.export("drink-left", &file, false), Err(MemoryError::FileExists(_))));
    let imported = lib.import(&file, Some("copy"), Some("fpA"), false).unwrap();
    assert_eq!(imported.name, "copy");
    assert_eq!(w1(&lib.read("copy").unwrap()), w1(&a));
    let e = lib.import(&file, Some("copy2"), Some("fpB"), false).unwrap_err();
    assert!(matches!(e, MemoryError::OtherModel { .. }));
    let msg = e.to_string();
    assert!(msg.contains("fpA") && msg.contains("fpB"), "{msg}");
    assert!(!names(&lib).contains(&"copy2".to_string()));

    // Blend: weight by weight, and only within one model.
    let b = mem("fpA", "deliver-drink", 3, 64);
    let mix = blend(&a, &b, 0.25, "mix").unwrap();
    let (wa, wb, wm) = (w1(&a), w1(&b), w1(&mix));
    for i in 0..wa.len() {
        assert!((wm[i] - (0.25 * wa[i] + 0.75 * wb[i])).abs() < 1e-6);
    }
    assert!(mix.meta.lineage[0].starts_with("blend 0.25"));
    lib.save("mix", &mix, false).unwrap();
    assert!(lib.read("mix").unwrap().meta.loss_after.is_none());
    assert!(matches!(blend(&a, &mem("fpB", "x", 1, 64), 0.5, "m"), Err(MemoryError::Incompatible(_))));
    assert!(matches!(blend(&a, &mem("fpA", "x", 1, 128), 0.5, "m"), Err(MemoryError::Incompatible(_))));
    assert!(blend(&a, &b, 1.5, "m").is_err());
    // Replacing needs force.
    assert!(matches!(lib.save("mix", &a, false), Err(MemoryError::Exists(_))));
    lib.save("mix", &a, true).unwrap();
    assert_eq!(w1(&lib.read("mix").unwrap()), w1(&a));
}

#[test]
fn bad_files_and_names_are_reported_never_loaded() {
    let dir = tempfile::tempdir().unwrap();
    let lib = Library::open(dir.path()).unwrap();
    lib.save("good", &mem("fpA", "t", 1, 256), false).unwrap();
    let bytes = std::fs::read(lib.path_of("good").unwrap()).unwrap();
    std::fs::write(dir.path().join("truncated.safetensors"), &bytes[..bytes.len() - 100]).unwrap();
    std::fs::write(dir.path().join("garbage.safetensors"), b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all}").unwrap();
    // A flipped byte in the weights: the fingerprint no longer matches.
    let mut flipped = bytes.clone();
    let k = flipped.len() - 10;
    flipped[k] ^= 0x40;
    std::fs::write(dir.path().join("flipped.safetensors"), &flipped).unwrap();
    std::fs::write(dir.path().join("empty.safetensors"), b"").unwrap();
    std::fs::write(dir.path().join("notes.txt"), b"not a memory, not listed").unwrap();

    let entries = lib.list(&Filter::default(), SortBy::Name).unwrap();
    let ok: Vec<_> = entries.iter().filter(|e| matches!(e, Entry::Ok { .. })).map(|e| e.name()).collect();
    let bad: Vec<_> = entries.iter().filter(|e| matches!(e, Entry::Corrupt { .. })).map(|e| e.name()).collect();
    assert_eq!(ok, ["good"]);
    assert_eq!(bad, ["empty", "flipped", "garbage", "truncated"], "corrupt files listed last, by name");
    for name in bad {
        let e = lib.read(name).unwrap_err();
        assert!(matches!(e, MemoryError::Corrupt(..)), "{name}: {e}");
        assert!(e.to_string().contains("corrupt memory file"), "{e}");
    }
    // The model fingerprint check names both models.
    let e = lib.load("good", "fpOther").unwrap_err().to_string();
    assert!(e.contains("fpA") && e.contains("fpOther") && e.contains("adapt it again"), "{e}");

    // Names: no paths, hidden files, options, odd characters, or empty/too long.
    for bad in ["", "../up", "a/b", ".hidden", "-rf", "with space", "x".repeat(65).as_str(), "a\u{0}b", "naïve"] {
        assert!(matches!(validate_name(bad), Err(MemoryError::BadName(..))), "{bad:?}");
        assert!(lib.save(bad, &mem("fpA", "t", 1, 16), false).is_err());
    }
    for good in ["a", "drink-right_v2.1", "X9"] {
        validate_name(good).unwrap();
    }
    assert!(!dir.path().parent().unwrap().join("up.safetensors").exists());
}

const CHILD_ENV: &str = "WAM_LIBRARY_CRASH_CHILD";

/// The writer the crash test kills: saves new memories and rewrites earlier ones, forever.
#[test]
#[ignore = "run by crash_safety_under_kill_at_random_moments as a child process"]
fn crash_child_writes_forever() {
    let Some(dir) = std::env::var_os(CHILD_ENV) else { return };
    let lib = Library::open(Path::new(&dir)).unwrap();
    let pid = std::process::id();
    let mut written = names(&lib);
    for i in 0.. {
        // ~0.5 MB each, so a kill often lands in the middle of a write.
        let name = format!("m{pid}-{i}");
        lib.save(&name, &mem("fpA", "t", i, 1 << 17), false).unwrap();
        written.push(name);
        let victim = &written[(i as usize * 7) % written.len()];
        lib.tag(victim, &[format!("r{i}")], &[]).unwrap();
    }
}

#[test]
fn crash_safety_under_kill_at_random_moments() {
    use rand::{Rng, SeedableRng};
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let exe = std::env::current_exe().unwrap();
    let mut seen: Vec<String> = Vec::new();
    let mut interrupted = 0;
    // Rounds until several kills have landed mid-write (at least 30, at most 200).
    for round in 0..200 {
        if round >= 30 && interrupted >= 3 {
            break;
        }
        let mut child = std::process::Command::new(&exe)
            .args(["--exact", "crash_child_writes_forever", "--ignored", "--test-threads", "1"])
            .env(CHILD_ENV, dir.path())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(rng.gen_range(10..250)));
        child.kill().unwrap(); // SIGKILL: no destructor, no flush
        child.wait().unwrap();
        let temps = |d: &Path| std::fs::read_dir(d).unwrap().flatten().filter(|e| e.file_name().to_string_lossy().contains(".tmp-")).count();
        interrupted += temps(dir.path());
        let lib = Library::open(dir.path()).unwrap();
        let entries = lib.list(&Filter::default(), SortBy::Name).unwrap();
        for e in &entries {
            assert!(matches!(e, Entry::Ok { .. }), "round {round}: {e:?}");
        }
        let now: Vec<String> = entries.iter().map(|e| e.name().to_string()).collect();
        for n in &seen {
            assert!(now.contains(n), "round {round}: {n} was lost");
            lib.read(n).unwrap();
        }
        seen = now;
        // Temporary files of the dead writer were swept on open.
        assert_eq!(temps(dir.path()), 0, "round {round}");
    }
    assert!(seen.len() >= 10, "the writer wrote {} memories", seen.len());
    assert!(interrupted > 0, "no kill landed in the middle of a write: the test proved nothing");
    eprintln!("{} memories, {interrupted} writes interrupted by a kill", seen.len());
}

#[test]
fn crafted_memory_files_are_refused_with_the_field_named_and_hide_nothing() {
    use std::collections::{BTreeMap, HashMap};
    let dir = tempfile::tempdir().unwrap();
    let lib = Library::open(dir.path()).unwrap();
    lib.save("good", &mem("fpA", "t", 1, 64), false).unwrap();
    let good = lib.read("good").unwrap();
    // Files with valid fingerprints whose contents lie: written through the checkpoint writer.
    let craft = |name: &str, layers: &str, tensors: HashMap<String, Tensor>| {
        let meta = serde_json::to_string(&good.meta).unwrap();
        let mut extra = BTreeMap::new();
        extra.insert("memory".to_string(), meta);
        extra.insert("model_fingerprint".to_string(), "fpA".to_string());
        extra.insert("layers".to_string(), layers.to_string());
        let p = dir.path().join(format!("{name}.safetensors"));
        wam_core::model::checkpoint::save(&p, wam_core::memory::KIND, "{}", &tensors, &extra).unwrap();
    };
    let t = |dims: &[usize], v: f32| Tensor::full(v, dims, &Device::Cpu).unwrap();
    let one = |w1: Tensor| HashMap::from([("ttt0.w1".to_string(), w1)]);
    craft("huge-count", "100000000000", one(t(&[1, 1, 4, 4], 0.1)));
    craft("zero-layers", "0", HashMap::new());
    craft("rank1", "1", one(t(&[16], 0.1)));
    craft("scalar", "1", one(Tensor::new(0.5f32, &Device::Cpu).unwrap()));
    craft("empty", "1", one(t(&[1, 1, 0, 4], 0.1)));
    craft("batch2", "1", one(t(&[2, 1, 4, 4], 0.1)));
    craft("nan", "1", one(t(&[1, 1, 4, 4], f32::NAN)));
    craft("inf", "1", one(t(&[1, 1, 4, 4], f32::INFINITY)));
    craft("huge-weight", "1", one(t(&[1, 1, 4, 4], 3e38)));
    craft("w2-mismatch", "1", HashMap::from([("ttt0.w1".to_string(), t(&[1, 1, 4, 6], 0.1)), ("ttt0.w2".to_string(), t(&[1, 1, 4, 6], 0.1))]));
    craft("w2-missing", "2", HashMap::from([("ttt0.w1".to_string(), t(&[1, 1, 4, 6], 0.1)), ("ttt0.w2".to_string(), t(&[1, 1, 6, 4], 0.1)), ("ttt1.w1".to_string(), t(&[1, 1, 4, 6], 0.1))]));
    let mut zero_thumb = one(t(&[1, 1, 4, 4], 0.1));
    zero_thumb.insert("thumbnail".to_string(), t(&[0, 0, 3], 0.0));
    craft("zero-thumbnail", "1", zero_thumb);
    let expect = [
        ("huge-count", "TTT layers"),
        ("zero-layers", "TTT layers"),
        ("rank1", "ttt0.w1"),
        ("scalar", "ttt0.w1"),
        ("empty", "ttt0.w1"),
        ("batch2", "ttt0.w1"),
        ("nan", "ttt0.w1"),
        ("inf", "ttt0.w1"),
        ("huge-weight", "ttt0.w1"),
        ("w2-mismatch", "ttt0.w2"),
        ("w2-missing", "ttt1"),
        ("zero-thumbnail", "thumbnail"),
    ];
    for (name, field) in expect {
        let e = lib.read(name).unwrap_err();
        assert!(matches!(e, MemoryError::Corrupt(..)), "{name}: {e}");
        assert!(e.to_string().contains(field) && e.to_string().contains(name), "{name}: {e}");
    }
    // Listing shows the good memory and every crafted one as corrupt.
    let entries = lib.list(&Filter::default(), SortBy::Name).unwrap();
    assert_eq!(entries.iter().filter(|e| matches!(e, Entry::Ok { .. })).map(|e| e.name()).collect::<Vec<_>>(), ["good"]);
    assert_eq!(entries.iter().filter(|e| matches!(e, Entry::Corrupt { .. })).count(), expect.len());
}

#[test]
fn the_fingerprint_covers_the_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let lib = Library::open(dir.path()).unwrap();
    lib.save("m", &mem("fpA", "t", 1, 64), false).unwrap();
    let path = lib.path_of("m").unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + header_len]).unwrap();
    // Flip one bit in every copy of λ (0.04), of the instruction and of the loss after.
    let mut flips = 0;
    for needle in ["0.04", "do t", "1.5"] {
        for (at, _) in header.match_indices(needle) {
            let mut b = bytes.clone();
            b[8 + at] ^= 0x01;
            std::fs::write(&path, &b).unwrap();
            let e = lib.read("m").unwrap_err();
            assert!(matches!(e, MemoryError::Corrupt(..)), "{needle} at {at}: {e}");
            flips += 1;
        }
    }
    assert!(flips >= 6, "each value is in the header twice: {flips}");
}

#[test]
fn concurrent_tag_edits_all_land() {
    let dir = tempfile::tempdir().unwrap();
    Library::open(dir.path()).unwrap().save("m", &mem("fpA", "t", 1, 64), false).unwrap();
    let threads: Vec<_> = (0..16)
        .map(|i| {
            let d = dir.path().to_path_buf();
            std::thread::spawn(move || Library::open(&d).unwrap().tag("m", &[format!("t{i}")], &[]).unwrap())
        })
        .collect();
    for t in threads {
        t.join().unwrap();
    }
    let tags = Library::open(dir.path()).unwrap().read("m").unwrap().meta.tags;
    assert_eq!(tags.len(), 16, "{tags:?}");
}

#[test]
fn a_killed_export_leaves_nothing_behind_and_names_are_never_file_names() {
    let dir = tempfile::tempdir().unwrap();
    let lib = Library::open(&dir.path().join("lib")).unwrap();
    lib.save("drink", &mem("fpA", "deliver-drink", 1, 16), false).unwrap();
    // What `memory export` killed mid-write leaves beside its target (a writer pid that cannot
    // exist), one of a live writer (this process), and a dead writer's of another file.
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let dead = out.join(".shared.safetensors.tmp-999999999-0");
    let live = out.join(format!(".shared.safetensors.tmp-{}-77", std::process::id()));
    let other = out.join(".other.safetensors.tmp-999999999-0");
    for p in [&dead, &live, &other] {
        std::fs::write(p, b"partial").unwrap();
    }
    lib.export("drink", &out.join("shared.safetensors"), false).unwrap();
    assert!(!dead.exists(), "the killed export's temporary file was not swept");
    assert!(live.exists() && other.exists(), "only a dead writer's temporaries of this file are removed");
    // A name ending in the file extension would be stored as x.safetensors.safetensors.
    for n in ["x.safetensors", "X.SafeTensors"] {
        assert!(matches!(validate_name(n), Err(MemoryError::BadName(..))), "{n}");
        assert!(matches!(lib.save(n, &mem("fpA", "deliver-drink", 2, 16), false), Err(MemoryError::BadName(..))), "{n}");
    }
    assert!(validate_name("x.safetensors-v2").is_ok());
}

/// Whether two safetensors files say the same: equal header JSON, equal tensor bytes.
fn same_meaning(a: &[u8], b: &[u8]) -> bool {
    let split = |f: &[u8]| -> Option<(serde_json::Value, Vec<u8>)> {
        let n = u64::from_le_bytes(f.get(..8)?.try_into().ok()?) as usize;
        let end = 8usize.checked_add(n)?;
        Some((serde_json::from_slice(f.get(8..end)?).ok()?, f[end..].to_vec()))
    };
    matches!((split(a), split(b)), (Some(x), Some(y)) if x == y)
}

/// Issue 15: thousands of mutated memory files — bit flips and random bytes in the header,
/// a random header length, truncations, spliced garbage — each read, imported and listed: none
/// panics, every one either reads as a memory that passes the checks or is refused, and the
/// memories already in the library stay listed and read back unchanged.
#[test]
fn mutated_memory_files_never_panic_and_lose_nothing() {
    use rand::{Rng, SeedableRng};
    let dir = tempfile::tempdir().unwrap();
    let lib = Library::open(&dir.path().join("lib")).unwrap();
    lib.save("keep", &mem("fpA", "t", 1, 64), false).unwrap();
    lib.save("also-kept", &mem("fpA", "t", 2, 64), false).unwrap();
    let original = lib.read("keep").unwrap();
    let kept = [w1(&original), w1(&lib.read("also-kept").unwrap())];
    let bytes = std::fs::read(lib.path_of("keep").unwrap()).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(15);
    let (mut refused, mut accepted) = (0, 0);
    for i in 0..3000 {
        let mut b = bytes.clone();
        match i % 6 {
            // One bit of the header (length prefix included).
            0 => {
                let at = rng.gen_range(0..8 + header_len);
                b[at] ^= 1 << rng.gen_range(0..8);
            }
            // A few random bytes anywhere in the header.
            1 => {
                for _ in 0..rng.gen_range(1..8) {
                    let at = rng.gen_range(8..8 + header_len);
                    b[at] = rng.gen();
                }
            }
            // A header length that lies.
            2 => {
                let n: u64 = match rng.gen_range(0..3) {
                    0 => rng.gen(),
                    1 => rng.gen_range(0..b.len() as u64 * 2),
                    _ => header_len as u64 + rng.gen_range(1..64),
                };
                b[..8].copy_from_slice(&n.to_le_bytes());
            }
            // Truncated anywhere.
            3 => b.truncate(rng.gen_range(0..b.len())),
            // Garbage spliced into the header, the length prefix kept consistent.
            4 => {
                let at = rng.gen_range(8..8 + header_len);
                let junk: Vec<u8> = (0..rng.gen_range(1..32)).map(|_| rng.gen()).collect();
                b.splice(at..at, junk.iter().copied());
                b[..8].copy_from_slice(&((header_len + junk.len()) as u64).to_le_bytes());
            }
            // Bit flips in the tensor data.
            _ => {
                for _ in 0..rng.gen_range(1..4) {
                    let at = rng.gen_range(8 + header_len..b.len());
                    b[at] ^= 1 << rng.gen_range(0..8);
                }
            }
        }
        let path = dir.path().join("mutated.safetensors");
        std::fs::write(&path, &b).unwrap();
        let read = Memory::read(&path);
        let imported = lib.import(&path, Some("mutated"), Some("fpA"), true);
        assert_eq!(read.is_ok(), imported.is_ok(), "mutation {i}: read and import disagree ({:?} / {:?})", read.err(), imported.err());
        // The header's claim (README, item 9): a changed bit anywhere is refused, unless the
        // change means nothing (the same header JSON over the same tensor bytes).
        assert_eq!(read.is_ok(), same_meaning(&bytes, &b), "mutation {i} (kind {}): {:?}", i % 6, read.as_ref().err());
        match read {
            Ok(m) => {
                accepted += 1;
                let mut m = m;
                m.meta.name = original.meta.name.clone();
                assert_eq!((w1(&m), &m.meta), (w1(&original), &original.meta), "mutation {i} read as another memory");
            }
            Err(e) => {
                refused += 1;
                assert!(e.to_string().contains("mutated"), "mutation {i}: the error names no file: {e}");
            }
        }
        if i % 100 == 0 {
            let listed = names(&lib);
            assert!(listed.contains(&"keep".to_string()) && listed.contains(&"also-kept".to_string()), "mutation {i}: {listed:?}");
        }
    }
    eprintln!("3000 mutated memory files: {refused} refused, {accepted} accepted");
    assert!(refused > 2900, "{refused} refused, {accepted} accepted");
    assert_eq!([w1(&lib.read("keep").unwrap()), w1(&lib.read("also-kept").unwrap())], kept);
}
