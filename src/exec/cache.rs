//! The content-addressed store beside a graph (default `.iceg/`):
//!
//! ```text
//! lock                      shared while a run uses the cache, exclusive for gc / clean
//! objects/ab/cdef…          artifacts by content hash (Artifact::encode bytes)
//! entries/ab/<key>.json     node results: output port -> object, output file -> hash
//! files/ab/<path hash>.json memoised content hashes of input and output files
//! runs/<graph hash>.json    last run of each graph, so `plan` can say why a node runs
//! tmp/                      temp files (renamed into place) and node scratch folders
//! ```
//!
//! Every file is written to `tmp/`, fsynced, then renamed into place, and an
//! entry is written only after its objects, so `kill -9` at any moment leaves
//! either the old state or the new one. An entry whose object is missing or
//! of the wrong size is a miss, never an error.

use std::collections::{BTreeMap, HashSet};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use anyhow::{Context, Result, ensure};
use iceg_nodes::Artifact;
use serde::{Deserialize, Serialize};

/// A stored artifact: content hash and encoded size.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObjectRef {
    pub hash: String,
    pub size: u64,
}

/// What one node run produced, stored under its cache key.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Entry {
    pub kind: String,
    pub node: String,
    pub outputs: BTreeMap<String, ObjectRef>,
    /// Output file path -> content hash after the run.
    pub output_files: BTreeMap<String, String>,
    /// Unix seconds.
    pub created: u64,
    pub seconds: f64,
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum LockMode {
    /// Runs, plans: many processes at once.
    Shared,
    /// gc and clean: nobody else may be using the cache.
    Exclusive,
}

pub struct Cache {
    dir: PathBuf,
    _lock: File,
}

/// One entry as `cache ls` shows it.
pub struct EntryInfo {
    pub key: String,
    pub entry: Entry,
    pub last_use: SystemTime,
    /// Bytes of the objects it references.
    pub size: u64,
}

#[derive(Default, Debug)]
pub struct GcReport {
    pub entries_removed: usize,
    pub objects_removed: usize,
    pub bytes_freed: u64,
    pub tmp_removed: usize,
    pub bytes_kept: u64,
}

const SUBDIRS: [&str; 5] = ["objects", "entries", "files", "runs", "tmp"];

impl Cache {
    /// Open (creating if needed) the cache at `dir`, holding its lock in `mode`
    /// until the `Cache` is dropped. Waits for a conflicting lock.
    pub fn open(dir: &Path, mode: LockMode) -> Result<Cache> {
        for sub in SUBDIRS {
            let p = dir.join(sub);
            fs::create_dir_all(&p).with_context(|| format!("cannot create cache folder {}", p.display()))?;
        }
        let lock_path = dir.join("lock");
        let lock = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .with_context(|| format!("cannot open cache lock {}", lock_path.display()))?;
        match mode {
            LockMode::Shared => lock.lock_shared(),
            LockMode::Exclusive => lock.lock(),
        }
        .with_context(|| format!("cannot lock {}", lock_path.display()))?;
        let dir = fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
        Ok(Cache { dir, _lock: lock })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn tmp_dir(&self) -> PathBuf {
        self.dir.join("tmp")
    }

    pub fn files_dir(&self) -> PathBuf {
        self.dir.join("files")
    }

    pub fn runs_dir(&self) -> PathBuf {
        self.dir.join("runs")
    }

    fn fanout(&self, sub: &str, name: &str, suffix: &str) -> PathBuf {
        let split = name.len().min(2);
        self.dir.join(sub).join(&name[..split]).join(format!("{}{suffix}", &name[split..]))
    }

    pub fn object_path(&self, hash: &str) -> PathBuf {
        self.fanout("objects", hash, "")
    }

    pub fn entry_path(&self, key: &str) -> PathBuf {
        let split = key.len().min(2);
        self.dir.join("entries").join(&key[..split]).join(format!("{key}.json"))
    }

    /// Write `bytes` to `dest` via a synced temp file and a rename.
    pub fn write_atomic(&self, dest: &Path, bytes: &[u8]) -> Result<()> {
        write_atomic_in(&self.tmp_dir(), dest, bytes)
    }

    /// Store an artifact; a no-op when an object of that hash and size exists.
    pub fn put_object(&self, artifact: &Artifact) -> Result<ObjectRef> {
        let bytes = artifact.to_bytes();
        let hash = blake3::hash(&bytes).to_hex().to_string();
        let r = ObjectRef { hash, size: bytes.len() as u64 };
        if !self.object_ok(&r) {
            self.write_atomic(&self.object_path(&r.hash), &bytes)?;
        }
        Ok(r)
    }

    /// Store an artifact even if an object of that name exists (it was corrupt).
    pub fn replace_object(&self, artifact: &Artifact) -> Result<ObjectRef> {
        let bytes = artifact.to_bytes();
        let r = ObjectRef { hash: blake3::hash(&bytes).to_hex().to_string(), size: bytes.len() as u64 };
        self.write_atomic(&self.object_path(&r.hash), &bytes)?;
        Ok(r)
    }

    /// Cheap check (one stat): present with the recorded size.
    pub fn object_ok(&self, r: &ObjectRef) -> bool {
        fs::metadata(self.object_path(&r.hash)).is_ok_and(|m| m.is_file() && m.len() == r.size)
    }

    /// Read, verify and decode an object. Fails on a missing or corrupt one.
    pub fn load_object(&self, hash: &str) -> Result<Artifact> {
        let path = self.object_path(hash);
        let bytes = fs::read(&path).with_context(|| format!("cannot read cache object {}", path.display()))?;
        let actual = blake3::hash(&bytes).to_hex();
        ensure!(actual.as_str() == hash, "cache object {} is corrupt (content hash {actual})", path.display());
        Artifact::decode(&bytes).with_context(|| format!("cannot decode cache object {}", path.display()))
    }

    /// The entry under `key`, or None when absent or unreadable (a miss).
    pub fn read_entry(&self, key: &str) -> Option<Entry> {
        let bytes = fs::read(self.entry_path(key)).ok()?;
        serde_json::from_slice(&bytes).ok()
    }

    pub fn write_entry(&self, key: &str, entry: &Entry) -> Result<()> {
        let bytes = serde_json::to_vec_pretty(entry)?;
        self.write_atomic(&self.entry_path(key), &bytes)
    }

    /// Record a use of the entry for LRU (its mtime is the last use).
    pub fn touch_entry(&self, key: &str) {
        if let Ok(f) = File::options().write(true).open(self.entry_path(key)) {
            let _ = f.set_modified(SystemTime::now());
        }
    }

    /// Every readable entry, most recently used first.
    pub fn list_entries(&self) -> Result<Vec<EntryInfo>> {
        let mut out = Vec::new();
        for path in files_under(&self.dir.join("entries"))? {
            let Some(key) = path.file_stem().and_then(|s| s.to_str()).map(str::to_string) else {
                continue;
            };
            let Some(entry) = fs::read(&path).ok().and_then(|b| serde_json::from_slice::<Entry>(&b).ok()) else {
                continue;
            };
            let last_use = fs::metadata(&path).and_then(|m| m.modified()).unwrap_or(SystemTime::UNIX_EPOCH);
            let size = entry.outputs.values().map(|o| o.size).sum();
            out.push(EntryInfo { key, entry, last_use, size });
        }
        out.sort_by(|a, b| b.last_use.cmp(&a.last_use).then_with(|| a.key.cmp(&b.key)));
        Ok(out)
    }

    /// Total bytes of stored objects.
    pub fn objects_size(&self) -> Result<u64> {
        Ok(files_under(&self.dir.join("objects"))?.iter().filter_map(|p| fs::metadata(p).ok()).map(|m| m.len()).sum())
    }

    /// Keep the most recently used entries whose objects fit in `max_bytes`,
    /// drop the rest, then delete unreferenced objects and leftover temp files.
    /// Needs the exclusive lock, so no run is writing meanwhile.
    pub fn gc(&self, max_bytes: u64) -> Result<GcReport> {
        let mut report = GcReport::default();
        let mut kept: HashSet<String> = HashSet::new();
        let mut kept_bytes = 0u64;
        // Least recently used go first: walking newest first, once an entry
        // does not fit, it and every older one go, but for those that only
        // share kept objects (or have none), which cost nothing.
        let mut full = false;
        for info in self.list_entries()? {
            let new: Vec<&ObjectRef> = info.entry.outputs.values().filter(|o| !kept.contains(&o.hash)).collect();
            let extra: u64 = new.iter().map(|o| o.size).sum();
            full |= kept_bytes + extra > max_bytes;
            if !full || extra == 0 {
                kept_bytes += extra;
                kept.extend(new.into_iter().map(|o| o.hash.clone()));
            } else {
                fs::remove_file(self.entry_path(&info.key))
                    .with_context(|| format!("cannot remove cache entry {}", info.key))?;
                report.entries_removed += 1;
            }
        }
        for path in files_under(&self.dir.join("objects"))? {
            let name = object_hash_of(&path);
            if name.as_deref().is_some_and(|h| kept.contains(h)) {
                continue;
            }
            let len = fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            fs::remove_file(&path).with_context(|| format!("cannot remove {}", path.display()))?;
            report.objects_removed += 1;
            report.bytes_freed += len;
        }
        report.tmp_removed = clear_dir(&self.tmp_dir())?;
        report.bytes_kept = kept_bytes;
        remove_empty_fanout(&self.dir.join("objects"));
        remove_empty_fanout(&self.dir.join("entries"));
        Ok(report)
    }

    /// Remove everything but the lock file.
    pub fn clean(&self) -> Result<()> {
        for sub in SUBDIRS {
            let p = self.dir.join(sub);
            if p.exists() {
                fs::remove_dir_all(&p).with_context(|| format!("cannot remove {}", p.display()))?;
            }
            fs::create_dir_all(&p).with_context(|| format!("cannot create {}", p.display()))?;
        }
        Ok(())
    }
}

/// Write `dest` atomically using a temp file in `tmp_dir` (same file system).
pub fn write_atomic_in(tmp_dir: &Path, dest: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = dest.parent() {
        fs::create_dir_all(parent).with_context(|| format!("cannot create folder {}", parent.display()))?;
    }
    let mut tmp = tempfile::Builder::new()
        .prefix("w-")
        .tempfile_in(tmp_dir)
        .with_context(|| format!("cannot create a temp file in {}", tmp_dir.display()))?;
    tmp.write_all(bytes).with_context(|| format!("cannot write {}", tmp.path().display()))?;
    tmp.as_file().sync_all()?;
    tmp.persist(dest).with_context(|| format!("cannot rename into {}", dest.display()))?;
    Ok(())
}

fn object_hash_of(path: &Path) -> Option<String> {
    let fan = path.parent()?.file_name()?.to_str()?;
    let rest = path.file_name()?.to_str()?;
    Some(format!("{fan}{rest}"))
}

/// Plain files two levels down (`sub/ab/name`), sorted.
fn files_under(root: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let Ok(fans) = fs::read_dir(root) else {
        return Ok(out);
    };
    for fan in fans.flatten() {
        if !fan.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        for f in fs::read_dir(fan.path()).with_context(|| format!("cannot list {}", fan.path().display()))?.flatten() {
            if f.file_type().is_ok_and(|t| t.is_file()) {
                out.push(f.path());
            }
        }
    }
    out.sort();
    Ok(out)
}

fn clear_dir(dir: &Path) -> Result<usize> {
    let mut n = 0;
    let Ok(items) = fs::read_dir(dir) else {
        return Ok(0);
    };
    for item in items.flatten() {
        let p = item.path();
        let r = if item.file_type().is_ok_and(|t| t.is_dir()) { fs::remove_dir_all(&p) } else { fs::remove_file(&p) };
        r.with_context(|| format!("cannot remove {}", p.display()))?;
        n += 1;
    }
    Ok(n)
}

fn remove_empty_fanout(root: &Path) {
    if let Ok(fans) = fs::read_dir(root) {
        for fan in fans.flatten() {
            let _ = fs::remove_dir(fan.path()); // fails (kept) unless empty
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceg_nodes::artifact::Image;

    fn image(v: f32) -> Artifact {
        let mut img = Image::new(2, 2, 3);
        img.data.fill(v);
        Artifact::Image(img)
    }

    fn entry(node: &str, obj: ObjectRef) -> Entry {
        Entry {
            kind: "k".into(),
            node: node.into(),
            outputs: BTreeMap::from([("image".to_string(), obj)]),
            output_files: BTreeMap::new(),
            created: 0,
            seconds: 0.0,
        }
    }

    #[test]
    fn objects_round_trip_and_corruption_is_detected() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path(), LockMode::Shared).unwrap();
        let a = image(0.5);
        let r = cache.put_object(&a).unwrap();
        assert_eq!(r.hash, a.content_hash());
        assert!(cache.object_ok(&r));
        assert_eq!(cache.load_object(&r.hash).unwrap(), a);
        // Flip one byte: same size (stat check passes) but loading must fail.
        let path = cache.object_path(&r.hash);
        let mut bytes = fs::read(&path).unwrap();
        *bytes.last_mut().unwrap() ^= 1;
        fs::write(&path, &bytes).unwrap();
        assert!(cache.load_object(&r.hash).unwrap_err().to_string().contains("corrupt"));
        fs::remove_file(&path).unwrap();
        assert!(!cache.object_ok(&r));
    }

    #[test]
    fn unreadable_entry_is_a_miss() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path(), LockMode::Shared).unwrap();
        let r = cache.put_object(&image(0.1)).unwrap();
        cache.write_entry("abcdef", &entry("n", r)).unwrap();
        assert!(cache.read_entry("abcdef").is_some());
        fs::write(cache.entry_path("abcdef"), b"{ truncated").unwrap();
        assert!(cache.read_entry("abcdef").is_none());
        assert!(cache.read_entry("ffff").is_none());
    }

    #[test]
    fn gc_keeps_most_recent_entries_within_budget_and_drops_orphans() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path(), LockMode::Exclusive).unwrap();
        let old = cache.put_object(&image(0.1)).unwrap();
        let new = cache.put_object(&image(0.2)).unwrap();
        let orphan = cache.put_object(&image(0.3)).unwrap();
        cache.write_entry("aa01", &entry("old", old.clone())).unwrap();
        cache.write_entry("bb02", &entry("new", new.clone())).unwrap();
        let past = SystemTime::now() - std::time::Duration::from_secs(3600);
        File::options().write(true).open(cache.entry_path("aa01")).unwrap().set_modified(past).unwrap();
        fs::write(cache.tmp_dir().join("stale"), b"x").unwrap();

        let report = cache.gc(new.size).unwrap();
        assert_eq!(report.entries_removed, 1);
        assert_eq!(report.objects_removed, 2);
        assert_eq!(report.tmp_removed, 1);
        assert!(cache.read_entry("bb02").is_some() && cache.read_entry("aa01").is_none());
        assert!(cache.object_ok(&new) && !cache.object_ok(&old) && !cache.object_ok(&orphan));

        cache.clean().unwrap();
        assert!(cache.list_entries().unwrap().is_empty());
        assert_eq!(cache.objects_size().unwrap(), 0);
    }

    #[test]
    fn a_run_holds_the_lock_shared_and_gc_needs_it_alone() {
        let dir = tempfile::tempdir().unwrap();
        let run_a = Cache::open(dir.path(), LockMode::Shared).unwrap();
        let _run_b = Cache::open(dir.path(), LockMode::Shared).unwrap();
        let probe = File::options().write(true).open(dir.path().join("lock")).unwrap();
        assert!(probe.try_lock().is_err(), "exclusive lock must wait while runs hold it");
        assert!(probe.try_lock_shared().is_ok());
        probe.unlock().unwrap();
        drop(run_a);
        drop(_run_b);
        assert!(probe.try_lock().is_ok(), "free once the runs are gone");
    }
}
