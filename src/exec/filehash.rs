//! Content hashes of files and folders the graph reads or writes, memoised
//! in the cache by (path, size, mtime_ns, inode) so big inputs are hashed once.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};

use super::cache::write_atomic_in;

/// A file modified this recently may change again within the same mtime tick
/// unnoticed (the "racy git" problem), so its hash is not memoised yet.
const RACY_WINDOW: Duration = Duration::from_secs(2);
/// Folder recursion limit (guards symlink loops).
const MAX_DEPTH: usize = 64;

#[derive(Serialize, Deserialize, PartialEq, Eq)]
struct Stamp {
    size: u64,
    mtime_ns: u128,
    inode: u64,
}

#[derive(Serialize, Deserialize)]
struct Memo {
    path: String,
    stamp: Stamp,
    hash: String,
}

pub struct FileHasher {
    memo_dir: PathBuf,
    tmp_dir: PathBuf,
}

impl FileHasher {
    pub fn new(memo_dir: PathBuf, tmp_dir: PathBuf) -> Self {
        FileHasher { memo_dir, tmp_dir }
    }

    /// Hash of a file, or of a folder (sorted relative names + file hashes).
    /// None when the path does not exist. Other I/O problems yield a marker
    /// string so the key still changes and the node itself reports the error.
    pub fn hash_path(&self, path: &Path) -> Option<String> {
        match fs::metadata(path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => Some(format!("unreadable: {e}")),
            Ok(m) if m.is_dir() => Some(self.hash_dir(path)),
            Ok(m) => Some(self.hash_file(path, &m).unwrap_or_else(|e| format!("unreadable: {e}"))),
        }
    }

    fn hash_dir(&self, root: &Path) -> String {
        let mut h = blake3::Hasher::new();
        h.update(b"iceg-dir-v1");
        let mut stack = vec![(root.to_path_buf(), 0usize)];
        let mut files = Vec::new();
        while let Some((dir, depth)) = stack.pop() {
            let Ok(items) = fs::read_dir(&dir) else {
                files.push((dir, None));
                continue;
            };
            for item in items.flatten() {
                let p = item.path();
                match fs::metadata(&p) {
                    Ok(m) if m.is_dir() && depth < MAX_DEPTH => stack.push((p, depth + 1)),
                    Ok(m) if m.is_file() => files.push((p, Some(m))),
                    _ => {}
                }
            }
        }
        files.sort_by(|a, b| a.0.cmp(&b.0));
        for (p, meta) in files {
            let rel = p.strip_prefix(root).unwrap_or(&p).to_string_lossy().into_owned();
            let hash = match meta {
                Some(m) => self.hash_file(&p, &m).unwrap_or_else(|e| format!("unreadable: {e}")),
                None => "unlistable".to_string(),
            };
            for part in [rel.as_bytes(), hash.as_bytes()] {
                h.update(&(part.len() as u64).to_le_bytes());
                h.update(part);
            }
        }
        h.finalize().to_hex().to_string()
    }

    fn memo_path(&self, path: &Path) -> PathBuf {
        let id = blake3::hash(path.as_os_str().as_encoded_bytes()).to_hex();
        self.memo_dir.join(&id[..2]).join(format!("{}.json", &id[2..]))
    }

    fn hash_file(&self, path: &Path, meta: &fs::Metadata) -> std::io::Result<String> {
        let stamp = stamp(meta);
        let memo_path = self.memo_path(path);
        let path_str = path.to_string_lossy();
        if let Some(stamp) = &stamp
            && let Some(memo) = fs::read(&memo_path).ok().and_then(|b| serde_json::from_slice::<Memo>(&b).ok())
            && memo.path == path_str
            && memo.stamp == *stamp
        {
            return Ok(memo.hash);
        }
        let hash = hash_contents(path)?;
        if let Some(stamp) = stamp
            && meta.modified().is_ok_and(|t| SystemTime::now().duration_since(t).is_ok_and(|age| age > RACY_WINDOW))
        {
            let memo = Memo { path: path_str.into_owned(), stamp, hash: hash.clone() };
            if let Ok(bytes) = serde_json::to_vec(&memo) {
                // A lost memo only costs a re-hash next time.
                let _ = write_atomic_in(&self.tmp_dir, &memo_path, &bytes);
            }
        }
        Ok(hash)
    }
}

fn stamp(meta: &fs::Metadata) -> Option<Stamp> {
    let mtime_ns = meta.modified().ok()?.duration_since(SystemTime::UNIX_EPOCH).ok()?.as_nanos();
    #[cfg(unix)]
    let inode = std::os::unix::fs::MetadataExt::ino(meta);
    #[cfg(not(unix))]
    let inode = 0;
    Some(Stamp { size: meta.len(), mtime_ns, inode })
}

/// blake3 of a file's bytes, streamed.
pub fn hash_contents(path: &Path) -> std::io::Result<String> {
    let mut f = fs::File::open(path)?;
    let mut h = blake3::Hasher::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().to_hex().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hasher(dir: &Path) -> FileHasher {
        fs::create_dir_all(dir.join("tmp")).unwrap();
        FileHasher::new(dir.join("files"), dir.join("tmp"))
    }

    fn age(path: &Path) {
        let past = SystemTime::now() - Duration::from_secs(60);
        fs::File::options().write(true).open(path).unwrap().set_modified(past).unwrap();
    }

    #[test]
    fn file_hash_is_memoised_and_tracks_changes() {
        let dir = tempfile::tempdir().unwrap();
        let h = hasher(dir.path());
        let f = dir.path().join("a.bin");
        assert_eq!(h.hash_path(&f), None);
        fs::write(&f, b"hello").unwrap();
        age(&f);
        let first = h.hash_path(&f).unwrap();
        assert_eq!(first, blake3::hash(b"hello").to_hex().as_str());
        assert!(h.memo_path(&f).exists(), "old file's hash is memoised");
        // A memo whose stamp matches is trusted: prove it by faking its hash.
        let mut memo: Memo = serde_json::from_slice(&fs::read(h.memo_path(&f)).unwrap()).unwrap();
        memo.hash = "memo".into();
        fs::write(h.memo_path(&f), serde_json::to_vec(&memo).unwrap()).unwrap();
        assert_eq!(h.hash_path(&f).unwrap(), "memo");
        // Any change of content (and so of mtime) is noticed.
        fs::write(&f, b"world").unwrap();
        assert_eq!(h.hash_path(&f).unwrap(), blake3::hash(b"world").to_hex().as_str());
    }

    #[test]
    fn fresh_files_are_not_memoised() {
        let dir = tempfile::tempdir().unwrap();
        let h = hasher(dir.path());
        let f = dir.path().join("a.bin");
        fs::write(&f, b"x").unwrap();
        h.hash_path(&f).unwrap();
        assert!(!h.memo_path(&f).exists());
    }

    #[test]
    fn folder_hash_covers_names_and_contents() {
        let dir = tempfile::tempdir().unwrap();
        let h = hasher(dir.path());
        let d = dir.path().join("d");
        fs::create_dir_all(d.join("sub")).unwrap();
        fs::write(d.join("a"), b"1").unwrap();
        fs::write(d.join("sub/b"), b"2").unwrap();
        let base = h.hash_path(&d).unwrap();
        assert_eq!(base, h.hash_path(&d).unwrap());
        fs::write(d.join("sub/b"), b"3").unwrap();
        let changed = h.hash_path(&d).unwrap();
        assert_ne!(base, changed);
        fs::rename(d.join("sub/b"), d.join("sub/c")).unwrap();
        assert_ne!(changed, h.hash_path(&d).unwrap());
    }
}
