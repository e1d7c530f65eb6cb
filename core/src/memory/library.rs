//! The skill memory library: a folder of memory files, `<name>.safetensors`, and a `.trash/`
//! beside them. The folder *is* the index — there is no second file to fall out of step or be
//! corrupted by concurrent writers; every write is one atomic rename or link of a complete file.
//! Listing reads (and checks) every file: a corrupt one is reported, never loaded.

use super::{now, Memory, MemoryError, MemoryMeta, EXT};
use std::path::{Path, PathBuf};

/// A library folder.
#[derive(Debug, Clone)]
pub struct Library {
    dir: PathBuf,
}

/// One file of a listing.
#[derive(Debug, Clone)]
pub enum Entry {
    /// A memory that reads and checks.
    Ok {
        /// Its metadata (name included).
        meta: Box<MemoryMeta>,
        /// File size in bytes.
        bytes: u64,
        /// Its thumbnail, if it has one.
        thumbnail: Option<crate::sim::world::Image>,
    },
    /// A file that does not: why.
    Corrupt {
        /// The file's stem.
        name: String,
        /// What is wrong.
        error: String,
    },
}

impl Entry {
    /// The memory's name.
    pub fn name(&self) -> &str {
        match self {
            Entry::Ok { meta, .. } => &meta.name,
            Entry::Corrupt { name, .. } => name,
        }
    }
}

/// A deleted memory waiting in the trash.
#[derive(Debug, Clone, PartialEq)]
pub struct Trashed {
    /// The memory's name.
    pub name: String,
    /// When it was deleted (seconds since the epoch).
    pub deleted: u64,
    /// The file in the trash.
    pub path: PathBuf,
}

/// How a listing is ordered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SortBy {
    /// By name.
    #[default]
    Name,
    /// Newest first.
    Created,
    /// By task, then name.
    Task,
    /// Lowest loss after adaptation first.
    Loss,
}

impl std::str::FromStr for SortBy {
    type Err = String;
    fn from_str(s: &str) -> Result<SortBy, String> {
        match s {
            "name" => Ok(SortBy::Name),
            "created" => Ok(SortBy::Created),
            "task" => Ok(SortBy::Task),
            "loss" => Ok(SortBy::Loss),
            _ => Err(format!("unknown sort key {s:?}: use name, created, task or loss")),
        }
    }
}

/// Which memories a listing keeps (all conditions must hold; empty means any).
#[derive(Debug, Clone, Default)]
pub struct Filter {
    /// Task name.
    pub task: Option<String>,
    /// Every one of these tags.
    pub tags: Vec<String>,
    /// A substring of the name, instruction or notes (case-insensitive).
    pub text: Option<String>,
}

impl Filter {
    fn keeps(&self, m: &MemoryMeta) -> bool {
        let text = self.text.as_ref().map(|t| t.to_lowercase());
        self.task.as_ref().is_none_or(|t| &m.task == t)
            && self.tags.iter().all(|t| m.tags.contains(t))
            && text.is_none_or(|t| [&m.name, &m.instruction, &m.notes].iter().any(|s| s.to_lowercase().contains(&t)))
    }
}

/// Checks a memory name: 1–64 characters of letters, digits, `-`, `_`, `.`; not starting with
/// `.` or `-` (so never a path, a hidden file, or an option).
pub fn validate_name(name: &str) -> Result<(), MemoryError> {
    let bad = |why: &str| Err(MemoryError::BadName(name.into(), why.into()));
    if name.is_empty() || name.len() > 64 {
        return bad("use 1 to 64 characters");
    }
    if name.starts_with('.') || name.starts_with('-') {
        return bad("it may not start with '.' or '-'");
    }
    if let Some(c) = name.chars().find(|c| !(c.is_ascii_alphanumeric() || "-_.".contains(*c))) {
        return bad(&format!("{c:?} is not allowed (letters, digits, '-', '_', '.' only)"));
    }
    // A name like a file name would be stored as `x.safetensors.safetensors`, and read back as
    // a path wherever a name or a file is accepted.
    if name.to_ascii_lowercase().ends_with(&format!(".{EXT}")) {
        return bad(&format!("leave out the .{EXT} extension"));
    }
    Ok(())
}

impl Library {
    /// The default folder: `$WAM_LIBRARY`, else `$XDG_DATA_HOME/wam-ttt/memories`, else
    /// `~/.local/share/wam-ttt/memories`.
    pub fn default_dir() -> PathBuf {
        if let Some(d) = std::env::var_os("WAM_LIBRARY").filter(|d| !d.is_empty()) {
            return d.into();
        }
        let data = std::env::var_os("XDG_DATA_HOME")
            .filter(|d| !d.is_empty())
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")))
            .unwrap_or_else(|| PathBuf::from("."));
        data.join("wam-ttt").join("memories")
    }

    /// Opens (creating) a library folder, and removes temporary files that writers killed
    /// mid-write left behind (only those whose process is gone).
    pub fn open(dir: &Path) -> Result<Library, MemoryError> {
        let lib = Library { dir: dir.into() };
        for d in [lib.dir.clone(), lib.trash_dir()] {
            std::fs::create_dir_all(&d).map_err(|e| MemoryError::Io(d.clone(), e))?;
            crate::model::checkpoint::sweep_temporaries(&d, None);
        }
        Ok(lib)
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn trash_dir(&self) -> PathBuf {
        self.dir.join(".trash")
    }

    /// The file of a memory name (whether or not it exists).
    pub fn path_of(&self, name: &str) -> Result<PathBuf, MemoryError> {
        validate_name(name)?;
        Ok(self.dir.join(format!("{name}.{EXT}")))
    }

    fn existing(&self, name: &str) -> Result<PathBuf, MemoryError> {
        let p = self.path_of(name)?;
        if !p.is_file() {
            return Err(MemoryError::NotFound(name.into(), self.dir.clone()));
        }
        Ok(p)
    }

    /// Every memory file, read and checked, in `sort` order, kept by `filter` (corrupt files
    /// are always listed, last, so they are seen).
    pub fn list(&self, filter: &Filter, sort: SortBy) -> Result<Vec<Entry>, MemoryError> {
        let rd = std::fs::read_dir(&self.dir).map_err(|e| MemoryError::Io(self.dir.clone(), e))?;
        let mut ok = Vec::new();
        let mut bad = Vec::new();
        for e in rd.flatten() {
            let p = e.path();
            let fname = e.file_name().to_string_lossy().to_string();
            if fname.starts_with('.') || p.extension().and_then(|x| x.to_str()) != Some(EXT) || !p.is_file() {
                continue;
            }
            let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or_default().to_string();
            match Memory::read(&p) {
                Ok(m) if filter.keeps(&m.meta) => ok.push((m.meta, e.metadata().map(|m| m.len()).unwrap_or(0), m.thumbnail)),
                Ok(_) => {}
                Err(err) => bad.push(Entry::Corrupt { name: stem, error: err.to_string() }),
            }
        }
        ok.sort_by(|(a, ..), (b, ..)| match sort {
            SortBy::Name => a.name.cmp(&b.name),
            SortBy::Created => b.created.cmp(&a.created).then(a.name.cmp(&b.name)),
            SortBy::Task => a.task.cmp(&b.task).then(a.name.cmp(&b.name)),
            SortBy::Loss => a.loss_after.unwrap_or(f64::INFINITY).total_cmp(&b.loss_after.unwrap_or(f64::INFINITY)).then(a.name.cmp(&b.name)),
        });
        bad.sort_by(|a, b| a.name().cmp(b.name()));
        let mut out: Vec<Entry> = ok.into_iter().map(|(meta, bytes, thumbnail)| Entry::Ok { meta: Box::new(meta), bytes, thumbnail }).collect();
        out.extend(bad);
        Ok(out)
    }

    /// Reads a memory by name (integrity checked, any model).
    pub fn read(&self, name: &str) -> Result<Memory, MemoryError> {
        Memory::read(&self.existing(name)?)
    }

    /// Reads a memory by name for the model `model_fingerprint` (refused for another model).
    pub fn load(&self, name: &str, model_fingerprint: &str) -> Result<Memory, MemoryError> {
        Memory::load(&self.existing(name)?, model_fingerprint)
    }

    /// Saves `memory` as `name` (its metadata's name becomes `name`); an existing memory of
    /// that name is replaced only with `force`.
    pub fn save(&self, name: &str, memory: &Memory, force: bool) -> Result<PathBuf, MemoryError> {
        let p = self.path_of(name)?;
        let mut m = memory.clone();
        m.meta.name = name.into();
        m.write(&p, force)?;
        Ok(p)
    }

    /// Renames a memory (without `force`, never onto an existing one).
    pub fn rename(&self, from: &str, to: &str, force: bool) -> Result<(), MemoryError> {
        let src = self.existing(from)?;
        let dst = self.path_of(to)?;
        if src == dst {
            return Ok(());
        }
        self.move_file(&src, &dst, to, force)
    }

    /// Moves a memory file to `dst` (named `name`). Without `force` it links then unlinks: the
    /// link fails if `dst` exists (no check-then-move race), and a crash in between leaves two
    /// names for one memory, never none.
    fn move_file(&self, src: &Path, dst: &Path, name: &str, force: bool) -> Result<(), MemoryError> {
        let io = |e: std::io::Error| if e.kind() == std::io::ErrorKind::AlreadyExists { MemoryError::Exists(name.into()) } else { MemoryError::Io(dst.into(), e) };
        if force {
            std::fs::rename(src, dst).map_err(io)?;
        } else {
            std::fs::hard_link(src, dst).map_err(io)?;
            std::fs::remove_file(src).map_err(|e| MemoryError::Io(src.into(), e))?;
        }
        self.sync();
        Ok(())
    }

    /// Rewrites a memory's metadata (atomically): `edit` changes it.
    pub fn update(&self, name: &str, edit: impl FnOnce(&mut MemoryMeta)) -> Result<MemoryMeta, MemoryError> {
        // Read-modify-write under the library's lock: two concurrent edits (two `wam memory
        // tag` runs, the TUI and a CLI) both land, one after the other.
        let lock_path = self.dir().join(".lock");
        let lock = std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(&lock_path).map_err(|e| MemoryError::Io(lock_path.clone(), e))?;
        lock.lock().map_err(|e| MemoryError::Io(lock_path.clone(), e))?;
        let p = self.existing(name)?;
        let mut m = Memory::read(&p)?;
        edit(&mut m.meta);
        m.meta.name = name.into();
        m.write(&p, true)?;
        Ok(m.meta)
    }

    /// Adds and removes tags.
    pub fn tag(&self, name: &str, add: &[String], remove: &[String]) -> Result<MemoryMeta, MemoryError> {
        for t in add {
            if t.is_empty() || t.len() > 32 || t.chars().any(|c| c.is_whitespace() || c == ',') {
                return Err(MemoryError::BadName(t.clone(), "a tag is 1 to 32 characters without spaces or commas".into()));
            }
        }
        self.update(name, |m| {
            m.tags.retain(|t| !remove.contains(t));
            for t in add {
                if !m.tags.contains(t) {
                    m.tags.push(t.clone());
                }
            }
        })
    }

    /// Moves a memory to the trash; returns the trashed file.
    pub fn delete(&self, name: &str) -> Result<Trashed, MemoryError> {
        let src = self.existing(name)?;
        let deleted = now();
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
        let path = self.trash_dir().join(format!("{name}@{deleted}.{nanos:09}.{EXT}"));
        std::fs::create_dir_all(self.trash_dir()).map_err(|e| MemoryError::Io(self.trash_dir(), e))?;
        std::fs::rename(&src, &path).map_err(|e| MemoryError::Io(src.clone(), e))?;
        self.sync();
        Ok(Trashed { name: name.into(), deleted, path })
    }

    /// What the trash holds, newest first.
    pub fn trash(&self) -> Vec<Trashed> {
        let mut out: Vec<Trashed> = std::fs::read_dir(self.trash_dir())
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| {
                let f = e.file_name().to_string_lossy().to_string();
                let stem = f.strip_suffix(&format!(".{EXT}"))?;
                let (name, when) = stem.rsplit_once('@')?;
                let deleted = when.split('.').next()?.parse().ok()?;
                Some(Trashed { name: name.into(), deleted, path: e.path() })
            })
            .collect();
        out.sort_by(|a, b| b.deleted.cmp(&a.deleted).then(b.path.cmp(&a.path)));
        out
    }

    /// Restores the most recently deleted memory called `name` (without `force`, never onto
    /// an existing one).
    pub fn restore(&self, name: &str, force: bool) -> Result<PathBuf, MemoryError> {
        let t = self.trash().into_iter().find(|t| t.name == name).ok_or_else(|| MemoryError::NotFound(name.into(), self.trash_dir()))?;
        let dst = self.path_of(name)?;
        self.move_file(&t.path, &dst, name, force)?;
        Ok(dst)
    }

    /// Writes a memory to a single file elsewhere (checked first; atomic; no clobbering
    /// without `force`).
    pub fn export(&self, name: &str, to: &Path, force: bool) -> Result<(), MemoryError> {
        let m = self.read(name)?;
        m.write(to, force).map_err(|e| match e {
            MemoryError::Exists(_) => MemoryError::FileExists(to.into()),
            e => e,
        })
    }

    /// Imports a memory file: it must read, check, and (given a fingerprint) belong to that
    /// model. Saved as `name`, or the file's stem.
    pub fn import(&self, from: &Path, name: Option<&str>, model_fingerprint: Option<&str>, force: bool) -> Result<MemoryMeta, MemoryError> {
        let m = Memory::read(from)?;
        if let Some(fp) = model_fingerprint {
            m.check_model(from, fp)?;
        }
        let name = name.map(str::to_string).unwrap_or_else(|| m.meta.name.clone());
        self.save(&name, &m, force)?;
        let mut meta = m.meta;
        meta.name = name;
        Ok(meta)
    }

    fn sync(&self) {
        if let Ok(d) = std::fs::File::open(&self.dir) {
            let _ = d.sync_all();
        }
    }
}
