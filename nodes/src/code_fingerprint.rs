//! Which source files a node kind's output depends on, and their fingerprint.
//! Compiled twice: by `build.rs` (through `#[path]`), which writes the table of
//! kind -> fingerprint the cache keys use, and into the crate's unit tests.
//! Plain std + blake3 so a build script can carry it.
//!
//! The walk is textual: from a kind's file it follows every `crate::`, `super::`
//! and `self::` path (and bare `child::` paths into child modules) to the module files
//! they name, transitively, adding each module's parents (`mod.rs`, `lib.rs`,
//! which hold shared items such as traits and constants). `include_str!` and
//! `include_bytes!` files count too. `mod x;` lines are not hashed: they carry
//! no code, and skipping them keeps a new kind from changing the others.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::io;
use std::path::{Path, PathBuf};

/// One kind's fingerprint and the files it was made of (relative to the crate's `src`).
pub struct KindFingerprint {
    /// Module path below `kinds`, e.g. `render_views`.
    pub module: String,
    pub hex: String,
    pub files: Vec<PathBuf>,
}

/// Fingerprints of every kind file under `src/kinds/` (one per module; `mod.rs`
/// is the list, not a kind). `extra` (e.g. Cargo.lock) is hashed into each.
pub fn kind_fingerprints(src: &Path, extra: &[u8]) -> io::Result<Vec<KindFingerprint>> {
    let mut out = Vec::new();
    for module in kind_modules(src)? {
        let mut segs = vec!["kinds".to_string()];
        segs.extend(module.split("::").map(str::to_string));
        let files = reached_files(src, &segs)?;
        let mut h = blake3::Hasher::new();
        field(&mut h, b"iceg-code-v1");
        field(&mut h, extra);
        for f in &files {
            field(&mut h, f.to_string_lossy().replace('\\', "/").as_bytes());
            field(&mut h, &hashed_text(&src.join(f))?);
        }
        out.push(KindFingerprint { module, hex: h.finalize().to_hex().to_string(), files });
    }
    Ok(out)
}

fn field(h: &mut blake3::Hasher, bytes: &[u8]) {
    h.update(&(bytes.len() as u64).to_le_bytes());
    h.update(bytes);
}

/// Module paths (`a`, `a::b`) of the files under `src/kinds`, sorted.
fn kind_modules(src: &Path) -> io::Result<Vec<String>> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<String>) -> io::Result<()> {
        let mut entries: Vec<_> = fs::read_dir(dir)?.collect::<io::Result<_>>()?;
        entries.sort_by_key(|e| e.file_name());
        for e in entries {
            let name = e.file_name().to_string_lossy().into_owned();
            let path = e.path();
            if path.is_dir() {
                walk(&path, &format!("{prefix}{name}::"), out)?;
            } else if let Some(stem) = name.strip_suffix(".rs") {
                if stem == "mod" {
                    if let Some(parent) = prefix.strip_suffix("::")
                        && !parent.is_empty()
                    {
                        out.push(parent.to_string());
                    }
                } else {
                    out.push(format!("{prefix}{stem}"));
                }
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    let dir = src.join("kinds");
    if dir.is_dir() {
        walk(&dir, "", &mut out)?;
    }
    out.sort();
    Ok(out)
}

/// The file of module `segs` (`[]` is `lib.rs`), if it exists.
fn module_file(src: &Path, segs: &[String]) -> Option<PathBuf> {
    if segs.is_empty() {
        return Some(PathBuf::from("lib.rs")).filter(|p| src.join(p).is_file());
    }
    let base: PathBuf = segs.iter().collect();
    let flat = base.with_extension("rs");
    let nested = base.join("mod.rs");
    [flat, nested].into_iter().find(|p| src.join(p).is_file())
}

/// Every file module `start`'s code reaches, relative to `src`, sorted.
pub fn reached_files(src: &Path, start: &[String]) -> io::Result<Vec<PathBuf>> {
    let mut files: BTreeMap<PathBuf, ()> = BTreeMap::new();
    let mut seen_modules: BTreeSet<Vec<String>> = BTreeSet::new();
    let mut todo: Vec<Vec<String>> = vec![start.to_vec()];
    while let Some(module) = todo.pop() {
        // A module brings its parents (their items are in scope of paths through them).
        for depth in 0..=module.len() {
            let m = module[..depth].to_vec();
            if !seen_modules.insert(m.clone()) {
                continue;
            }
            let Some(file) = module_file(src, &m) else { continue };
            let text = fs::read_to_string(src.join(&file))?;
            let dir = file.parent().map(Path::to_path_buf).unwrap_or_default();
            for inc in included_files(&text) {
                files.insert(normalise(&dir.join(inc)), ());
            }
            for path in referenced_paths(&text, &m) {
                todo.push(longest_module(src, &path));
            }
            files.insert(file, ());
        }
    }
    Ok(files.into_keys().collect())
}

/// The longest prefix of `path` that is a module with a file.
fn longest_module(src: &Path, path: &[String]) -> Vec<String> {
    let mut best = Vec::new();
    for depth in 1..=path.len() {
        if module_file(src, &path[..depth]).is_some() {
            best = path[..depth].to_vec();
        } else {
            break;
        }
    }
    best
}

/// `a/./b/../c` -> `a/c`, without touching the file system.
fn normalise(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                // Past the start, `..` piles up (popping a `..` would climb back down).
                let above_start = out.components().next_back().is_none_or(|l| l == std::path::Component::ParentDir);
                if above_start {
                    out.push("..");
                } else {
                    out.pop();
                }
            }
            other => out.push(other),
        }
    }
    out
}

/// A file's bytes as hashed: without `mod x;` declaration lines.
fn hashed_text(path: &Path) -> io::Result<Vec<u8>> {
    let bytes = fs::read(path)?;
    if path.extension().is_none_or(|e| e != "rs") {
        return Ok(bytes);
    }
    let text = String::from_utf8_lossy(&bytes);
    let kept: Vec<&str> = text.lines().filter(|l| !is_mod_declaration(l)).collect();
    Ok(kept.join("\n").into_bytes())
}

fn is_mod_declaration(line: &str) -> bool {
    let l = line.trim();
    let l = l.strip_prefix("pub(crate) ").or_else(|| l.strip_prefix("pub ")).unwrap_or(l);
    l.strip_prefix("mod ")
        .and_then(|rest| rest.strip_suffix(';'))
        .is_some_and(|name| name.chars().all(|c| c.is_alphanumeric() || c == '_'))
}

/// Paths given to `include_str!` / `include_bytes!` literally.
fn included_files(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for mac in ["include_str!(\"", "include_bytes!(\""] {
        let mut rest = text;
        while let Some(i) = rest.find(mac) {
            rest = &rest[i + mac.len()..];
            if let Some(end) = rest.find('"') {
                out.push(rest[..end].to_string());
            }
        }
    }
    out
}

/// Absolute module paths (segments from the crate root) named in `text`, the
/// source of module `module`.
fn referenced_paths(text: &str, module: &[String]) -> Vec<Vec<String>> {
    let bytes = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let at_boundary = i == 0 || !is_ident_byte(bytes[i - 1]) && bytes[i - 1] != b':';
        if !at_boundary || !is_ident_start(bytes[i]) {
            i += 1;
            continue;
        }
        let word_end = i + bytes[i..].iter().take_while(|b| is_ident_byte(**b)).count();
        let word = &text[i..word_end];
        let mut cursor = Cursor { text, pos: word_end };
        match word {
            "crate" | "self" | "super" if cursor.eat("::") => {
                let mut base: Vec<String> = match word {
                    "crate" => Vec::new(),
                    "self" => module.to_vec(),
                    _ => module[..module.len().saturating_sub(1)].to_vec(),
                };
                while word == "super" && cursor.eat_word("super") {
                    cursor.eat("::");
                    base.pop();
                }
                out.extend(cursor.tree(base));
            }
            "use" => {
                // `use child::x` names a child module; an external crate's path
                // resolves to no file and drops out.
                cursor.skip_ws();
                let next = &text[cursor.pos..];
                let qualified = ["crate::", "self::", "super::", "::", "{"].iter().any(|p| next.starts_with(p));
                if !qualified {
                    out.extend(cursor.tree(module.to_vec()));
                }
            }
            // `child::item` in an expression: a child module is in scope by its bare name.
            _ if cursor.eat("::") => {
                let mut base = module.to_vec();
                base.push(word.to_string());
                out.extend(cursor.tree(base));
            }
            _ => {}
        }
        i = word_end.max(cursor.pos.min(bytes.len())).max(i + 1);
    }
    out
}

fn is_ident_start(b: u8) -> bool {
    b.is_ascii_alphabetic() || b == b'_'
}

fn is_ident_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

struct Cursor<'a> {
    text: &'a str,
    pos: usize,
}

impl Cursor<'_> {
    fn skip_ws(&mut self) {
        self.pos += self.text[self.pos..].bytes().take_while(u8::is_ascii_whitespace).count();
    }

    fn eat(&mut self, s: &str) -> bool {
        self.skip_ws();
        if self.text[self.pos..].starts_with(s) {
            self.pos += s.len();
            true
        } else {
            false
        }
    }

    fn eat_word(&mut self, w: &str) -> bool {
        let save = self.pos;
        if self.eat(w) && !self.text.as_bytes().get(self.pos).copied().is_some_and(is_ident_byte) {
            return true;
        }
        self.pos = save;
        false
    }

    fn ident(&mut self) -> Option<String> {
        self.skip_ws();
        let rest = &self.text.as_bytes()[self.pos..];
        if !rest.first().copied().is_some_and(is_ident_start) {
            return None;
        }
        let n = rest.iter().take_while(|b| is_ident_byte(**b)).count();
        let id = self.text[self.pos..self.pos + n].to_string();
        self.pos += n;
        Some(id)
    }

    /// A use tree after `prefix::`: `a::b`, `a::{b, c::d}`, `*`; every leaf path.
    fn tree(&mut self, mut prefix: Vec<String>) -> Vec<Vec<String>> {
        loop {
            if self.eat("{") {
                let mut out = Vec::new();
                loop {
                    if self.eat("}") {
                        return out;
                    }
                    let before = self.pos;
                    out.extend(self.tree(prefix.clone()));
                    // Skip `as name` and anything else up to the separator.
                    self.skip_ws();
                    while self.pos < self.text.len() && !self.text[self.pos..].starts_with([',', '}']) {
                        self.pos += self.text[self.pos..].chars().next().map_or(1, char::len_utf8);
                    }
                    self.eat(",");
                    if self.pos == before {
                        return out;
                    }
                }
            }
            if self.eat("*") {
                return vec![prefix];
            }
            match self.ident() {
                Some(id) if id == "self" => {}
                Some(id) => prefix.push(id),
                None => return vec![prefix],
            }
            if !self.eat("::") {
                return vec![prefix];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tree(files: &[(&str, &str)]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for (path, text) in files {
            let p = dir.path().join(path);
            fs::create_dir_all(p.parent().unwrap()).unwrap();
            fs::write(p, text).unwrap();
        }
        dir
    }

    fn base() -> Vec<(&'static str, &'static str)> {
        vec![
            // A parent's references count for every child: lib.rs re-exports only what all kinds use.
            ("lib.rs", "pub mod kinds;\npub mod math;\npub mod other;\n"),
            ("kinds/mod.rs", "pub mod blur;\npub mod copy;\n"),
            ("kinds/blur.rs", "use crate::math::{kernel::{self, gauss}, Thing};\nfn f() { crate::math::exp(1.0) }\n"),
            ("kinds/copy.rs", "use crate::other::copy_bytes;\n"),
            (
                "math/mod.rs",
                "pub mod consts;\npub mod kernel;\npub mod exp;\npub struct Thing;\npub fn exp(x: f64) -> f64 { exp::fast(x) }\n",
            ),
            ("math/kernel.rs", "use super::consts::PI;\npub fn gauss() {}\n"),
            ("math/consts.rs", "pub const PI: f64 = 3.14;\n"),
            ("math/exp.rs", "pub fn fast(x: f64) -> f64 { x }\n"),
            ("other.rs", "pub fn copy_bytes() {}\n"),
        ]
    }

    fn fingerprints(files: &[(&str, &str)]) -> BTreeMap<String, String> {
        let dir = tree(files);
        kind_fingerprints(dir.path(), b"lock").unwrap().into_iter().map(|k| (k.module, k.hex)).collect()
    }

    fn with(
        files: &[(&'static str, &'static str)],
        path: &str,
        text: &'static str,
    ) -> Vec<(&'static str, &'static str)> {
        let mut out: Vec<_> = files.iter().filter(|(p, _)| *p != path).copied().collect();
        let leaked: &'static str = Box::leak(path.to_string().into_boxed_str());
        out.push((leaked, text));
        out
    }

    #[test]
    fn walk_follows_crate_super_and_use_trees_to_module_files() {
        let dir = tree(&base());
        let files = reached_files(dir.path(), &["kinds".into(), "blur".into()]).unwrap();
        let names: Vec<String> = files.iter().map(|p| p.to_string_lossy().replace('\\', "/")).collect();
        // mod.rs from the `use` tree, kernel.rs through braces, consts.rs through kernel's `super::`,
        // exp.rs through mod.rs's bare `exp::fast`, lib.rs and kinds/mod.rs as parents.
        let want = [
            "kinds/blur.rs",
            "kinds/mod.rs",
            "lib.rs",
            "math/consts.rs",
            "math/exp.rs",
            "math/kernel.rs",
            "math/mod.rs",
        ];
        assert_eq!(names, want);
        let copy = reached_files(dir.path(), &["kinds".into(), "copy".into()]).unwrap();
        assert!(copy.contains(&PathBuf::from("other.rs")) && !copy.contains(&PathBuf::from("math/exp.rs")));
    }

    #[test]
    fn a_dependent_module_edit_misses_and_an_unrelated_one_hits() {
        let before = fingerprints(&base());
        assert_eq!(before.keys().collect::<Vec<_>>(), ["blur", "copy"]);
        assert_ne!(before["blur"], before["copy"]);

        // Two levels down (kinds/blur -> math/mod.rs -> math/exp): blur misses, copy hits.
        let deep = fingerprints(&with(&base(), "math/exp.rs", "pub fn fast(x: f64) -> f64 { x * 1.0 }\n"));
        assert_ne!(deep["blur"], before["blur"]);
        assert_eq!(deep["copy"], before["copy"]);

        // A module blur never names: blur hits, copy misses.
        let other = fingerprints(&with(&base(), "other.rs", "pub fn copy_bytes() { let _ = 1; }\n"));
        assert_eq!(other["blur"], before["blur"]);
        assert_ne!(other["copy"], before["copy"]);

        // Dependency versions count for every kind.
        let dir = tree(&base());
        let relocked: BTreeMap<String, String> =
            kind_fingerprints(dir.path(), b"lock2").unwrap().into_iter().map(|k| (k.module, k.hex)).collect();
        assert!(relocked.iter().all(|(m, h)| *h != before[m]));
    }

    #[test]
    fn render_views_reaches_the_rasteriser_exp_and_load_image_does_not() {
        // The bug that started this: a change to the rasteriser's exp kept render_views' key.
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
        let render = reached_files(&src, &["kinds".into(), "render_views".into()]).unwrap();
        assert!(render.contains(&PathBuf::from("raster/fastmath.rs")), "{render:?}");
        let load = reached_files(&src, &["kinds".into(), "load_image".into()]).unwrap();
        assert!(!load.iter().any(|f| f.starts_with("raster")), "{load:?}");
        // registry.rs gains a line per new kind: no kind may reach it.
        assert!(!load.contains(&PathBuf::from("registry.rs")) && !render.contains(&PathBuf::from("registry.rs")));
    }

    #[test]
    fn a_new_kind_leaves_the_others_alone() {
        let before = fingerprints(&base());
        let mut files = with(&base(), "kinds/mod.rs", "pub mod blur;\npub mod copy;\npub mod fresh;\n");
        files.push(("kinds/fresh.rs", "use crate::other::copy_bytes;\n"));
        let after = fingerprints(&files);
        assert_eq!(after["blur"], before["blur"]);
        assert_eq!(after["copy"], before["copy"]);
        assert!(after.contains_key("fresh"));
    }

    #[test]
    fn parent_steps_past_the_start_pile_up() {
        assert_eq!(
            normalise(Path::new("raster/gpu/../../../../shaders/a.wgsl")),
            PathBuf::from("../../shaders/a.wgsl")
        );
        assert_eq!(normalise(Path::new("a/./b/../c")), PathBuf::from("a/c"));
    }

    #[test]
    fn included_files_count() {
        let mut files =
            with(&base(), "other.rs", "pub fn copy_bytes() { let _ = include_str!(\"../shaders/a.wgsl\"); }\n");
        files.push(("../shaders/a.wgsl", "fn a() {}"));
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("src");
        for (path, text) in &files {
            let p = src.join(path);
            fs::create_dir_all(p.parent().unwrap()).unwrap();
            fs::write(p, text).unwrap();
        }
        let fp = |src: &Path| kind_fingerprints(src, b"").unwrap().into_iter().find(|k| k.module == "copy").unwrap();
        let first = fp(&src);
        assert!(first.files.contains(&PathBuf::from("../shaders/a.wgsl")));
        fs::write(dir.path().join("shaders/a.wgsl"), "fn b() {}").unwrap();
        assert_ne!(fp(&src).hex, first.hex);
    }
}
