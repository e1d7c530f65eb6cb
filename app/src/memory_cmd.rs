//! `wam memory …`: the skill memory library from a shell.

use crate::use_cmd::{LibraryArgs, ModelArgs};
use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use wam_core::memory::library::{Entry, Filter, SortBy};
use wam_core::memory::{self, Library, Memory};
use wam_core::model::checkpoint;

/// The skill memory library: list, inspect, rename, tag, delete/restore, export/import, blend.
///
/// Memories are saved by `wam adapt --save NAME` (or the workstation) and applied by
/// `wam rollout --memory NAME`. The library is a folder of single-file memories
/// (`--library`, `$WAM_LIBRARY`, default ~/.local/share/wam-ttt/memories).
#[derive(Subcommand, Debug)]
pub enum MemoryCommand {
    /// List memories (corrupt files are listed as such, never loaded).
    ///
    /// Example: `wam memory list --task deliver-drink --sort created`
    List {
        #[command(flatten)]
        library: LibraryArgs,
        /// Only this task.
        #[arg(long)]
        task: Option<String>,
        /// Only memories with this tag (repeat for several).
        #[arg(long)]
        tag: Vec<String>,
        /// Only names, instructions or notes containing this text.
        #[arg(long)]
        search: Option<String>,
        /// name, created (newest first), task, or loss (lowest first).
        #[arg(long, default_value = "name")]
        sort: SortBy,
        /// Show the trash instead.
        #[arg(long)]
        trash: bool,
        /// One JSON object per line.
        #[arg(long)]
        json: bool,
    },
    /// Everything a memory records.
    ///
    /// Example: `wam memory show drink-right --thumbnail thumb.png`
    Show {
        #[command(flatten)]
        library: LibraryArgs,
        #[command(flatten)]
        model: ModelArgs,
        /// The memory.
        name: String,
        /// Write its thumbnail to this PNG.
        #[arg(long)]
        thumbnail: Option<PathBuf>,
    },
    /// Rename a memory.
    Rename {
        #[command(flatten)]
        library: LibraryArgs,
        /// Its name.
        from: String,
        /// The new name.
        to: String,
        /// Replace a memory that has the new name.
        #[arg(long)]
        force: bool,
    },
    /// Add or remove tags, or set the notes.
    ///
    /// Example: `wam memory tag drink-right --add good --remove draft --notes "3 demos, kitchen"`
    Tag {
        #[command(flatten)]
        library: LibraryArgs,
        /// The memory.
        name: String,
        /// Tags to add.
        #[arg(long)]
        add: Vec<String>,
        /// Tags to remove.
        #[arg(long)]
        remove: Vec<String>,
        /// Replace the notes.
        #[arg(long)]
        notes: Option<String>,
    },
    /// Move a memory to the trash (see `restore`).
    Delete {
        #[command(flatten)]
        library: LibraryArgs,
        /// The memory.
        name: String,
    },
    /// Bring back the last deleted memory of that name.
    Restore {
        #[command(flatten)]
        library: LibraryArgs,
        /// The memory.
        name: String,
        /// Replace a memory that has that name now.
        #[arg(long)]
        force: bool,
    },
    /// Write a memory to a single file.
    Export {
        #[command(flatten)]
        library: LibraryArgs,
        /// The memory.
        name: String,
        /// The file.
        to: PathBuf,
        /// Replace the file.
        #[arg(long)]
        force: bool,
    },
    /// Add a memory file to the library (refused if it was adapted in another model).
    Import {
        #[command(flatten)]
        library: LibraryArgs,
        #[command(flatten)]
        model: ModelArgs,
        /// The file.
        from: PathBuf,
        /// Its name in the library [default: the file's stem].
        #[arg(long)]
        name: Option<String>,
        /// Replace a memory of that name.
        #[arg(long)]
        force: bool,
    },
    /// Blend two memories weight by weight: w·A + (1−w)·B.
    ///
    /// Example: `wam memory blend drink-left drink-right --weight 0.5 --name drink-mix`
    Blend(BlendArgs),
}

/// Arguments of `wam memory blend`.
#[derive(Args, Debug)]
pub struct BlendArgs {
    #[command(flatten)]
    library: LibraryArgs,
    /// Memory A.
    a: String,
    /// Memory B.
    b: String,
    /// Weight w of A.
    #[arg(long, default_value_t = 0.5)]
    weight: f64,
    /// Name of the blend.
    #[arg(long)]
    name: String,
    /// Replace a memory of that name.
    #[arg(long)]
    force: bool,
}

fn open(l: &LibraryArgs) -> Result<Library> {
    Ok(Library::open(&l.dir())?)
}

/// The model's fingerprint, from its checkpoint header (no weights loaded).
fn model_fingerprint(m: &ModelArgs) -> Result<String> {
    let p = m.model_path();
    Ok(checkpoint::read_header(&p).map_err(|e| anyhow::anyhow!("reading the model {}: {e}", p.display()))?.fingerprint)
}

fn loss(l: Option<f64>) -> String {
    l.map(|l| format!("{l:.4}")).unwrap_or_else(|| "-".into())
}

pub fn run(c: MemoryCommand) -> Result<()> {
    match c {
        MemoryCommand::List { library, task, tag, search, sort, trash, json } => {
            let lib = open(&library)?;
            if trash {
                let t = lib.trash();
                for e in &t {
                    println!("{:<32} deleted {}", e.name, memory::utc(e.deleted));
                }
                if t.is_empty() {
                    println!("the trash of {} is empty", lib.dir().display());
                }
                return Ok(());
            }
            let entries = lib.list(&Filter { task, tags: tag, text: search }, sort)?;
            if json {
                for e in &entries {
                    let v = match e {
                        Entry::Ok { meta, bytes, .. } => serde_json::json!({ "ok": true, "bytes": bytes, "memory": meta }),
                        Entry::Corrupt { name, error } => serde_json::json!({ "ok": false, "name": name, "error": error }),
                    };
                    println!("{v}");
                }
                return Ok(());
            }
            if entries.is_empty() {
                println!("no memories in {} (save one with `wam adapt … --save NAME`)", lib.dir().display());
                return Ok(());
            }
            println!("{:<24} {:<16} {:<11} {:>9} {:<17} tags", "name", "task", "variant", "L_after", "created");
            for e in &entries {
                match e {
                    Entry::Ok { meta: m, .. } => {
                        println!("{:<24} {:<16} {:<11} {:>9} {:<17} {}", m.name, m.task, m.variant.as_deref().unwrap_or("?"), loss(m.loss_after), memory::utc(m.created), m.tags.join(","))
                    }
                    Entry::Corrupt { name, error } => println!("{name:<24} CORRUPT: {error}"),
                }
            }
            Ok(())
        }
        MemoryCommand::Show { library, model, name, thumbnail } => {
            let lib = open(&library)?;
            let path = lib.path_of(&name)?;
            let m = lib.read(&name)?;
            let ours = model_fingerprint(&model).ok();
            let meta = &m.meta;
            println!("memory       {}", meta.name);
            println!("file         {} ({} bytes)", path.display(), std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0));
            println!("task         {} — {}", meta.task, meta.instruction);
            println!("variant      {}", meta.variant.as_deref().unwrap_or("not recorded"));
            let fits = match &ours {
                Some(fp) if fp == &meta.model_fingerprint => "matches the loaded model".to_string(),
                Some(fp) => format!("NOT the model {} ({fp}): adapt again with it", model.model_path().display()),
                None => "model not readable".into(),
            };
            println!("model        {} ({fits})", meta.model_fingerprint);
            println!("TTT          N = {}, η = {}, λ = {}, seed {}", meta.ttt.steps, meta.ttt.eta, meta.ttt.lambda, meta.ttt.seed);
            println!("L_adapt      {} → {}", loss(meta.loss_before), loss(meta.loss_after));
            println!("created      {}", memory::utc(meta.created));
            println!("tags         {}", if meta.tags.is_empty() { "-".into() } else { meta.tags.join(", ") });
            println!("notes        {}", if meta.notes.is_empty() { "-" } else { &meta.notes });
            for l in &meta.lineage {
                println!("lineage      {l}");
            }
            println!("layers       {} TTT blocks: {}", m.fast.len(), m.fast.iter().map(|f| format!("{:?}", f.w1.dims())).collect::<Vec<_>>().join(" "));
            for s in &meta.sources {
                println!("source       {} sha256 {} frames {}..{} at {:.1} fps", s.path, if s.sha256.is_empty() { "-" } else { &s.sha256 }, s.frames.0, s.frames.1, s.fps);
            }
            if let Some(t) = thumbnail {
                match &m.thumbnail {
                    Some(img) => {
                        wam_core::video::write_png(&t, img)?;
                        println!("thumbnail    {}", t.display());
                    }
                    None => bail!("memory {name} has no thumbnail"),
                }
            }
            Ok(())
        }
        MemoryCommand::Rename { library, from, to, force } => {
            open(&library)?.rename(&from, &to, force)?;
            println!("renamed {from} → {to}");
            Ok(())
        }
        MemoryCommand::Tag { library, name, add, remove, notes } => {
            let lib = open(&library)?;
            let mut m = lib.tag(&name, &add, &remove)?;
            if let Some(n) = notes {
                m = lib.update(&name, |m| m.notes = n)?;
            }
            println!("{name}: tags [{}], notes {:?}", m.tags.join(", "), m.notes);
            Ok(())
        }
        MemoryCommand::Delete { library, name } => {
            let t = open(&library)?.delete(&name)?;
            println!("moved {name} to the trash ({}); `wam memory restore {name}` brings it back", t.path.display());
            Ok(())
        }
        MemoryCommand::Restore { library, name, force } => {
            let p = open(&library)?.restore(&name, force)?;
            println!("restored {name} ({})", p.display());
            Ok(())
        }
        MemoryCommand::Export { library, name, to, force } => {
            open(&library)?.export(&name, &to, force)?;
            println!("exported {name} to {}", to.display());
            Ok(())
        }
        MemoryCommand::Import { library, model, from, name, force } => {
            let fp = model_fingerprint(&model)?;
            let m = open(&library)?.import(&from, name.as_deref(), Some(&fp), force)?;
            println!("imported {} as {} (task {}, model {})", from.display(), m.name, m.task, m.model_fingerprint);
            Ok(())
        }
        MemoryCommand::Blend(b) => {
            let lib = open(&b.library)?;
            let (ma, mb): (Memory, Memory) = (lib.read(&b.a)?, lib.read(&b.b)?);
            let m = memory::blend(&ma, &mb, b.weight, &b.name)?;
            lib.save(&b.name, &m, b.force)?;
            println!("saved {} = {:.2}·{} + {:.2}·{}", b.name, b.weight, b.a, 1.0 - b.weight, b.b);
            Ok(())
        }
    }
}
