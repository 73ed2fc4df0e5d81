use std::path::PathBuf;
use std::time::SystemTime;

use clap::{Args, Subcommand};
use serde_json::json;

use super::run::default_cache_dir;
use crate::exec::{Cache, LockMode};

/// Which cache: `--cache DIR`, else `.iceg/` beside GRAPH, else `./.iceg`.
#[derive(Args, Debug)]
pub struct CacheLocation {
    /// A graph file; its cache is `.iceg/` in the same folder [default: ./.iceg].
    pub graph: Option<PathBuf>,
    /// The cache folder itself (wins over GRAPH).
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
}

impl CacheLocation {
    fn dir(&self) -> PathBuf {
        match (&self.cache, &self.graph) {
            (Some(dir), _) => dir.clone(),
            (None, Some(g)) => default_cache_dir(g),
            (None, None) => PathBuf::from(".iceg"),
        }
    }
}

#[derive(Subcommand, Debug)]
pub enum CacheCommand {
    /// List cache entries (most recently used first) with sizes and last use.
    Ls {
        #[command(flatten)]
        at: CacheLocation,
        /// One JSON object per entry on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Drop least recently used entries until the objects fit in --max-size; also
    /// delete unreferenced objects and leftover temp files. Waits until no run uses the cache.
    Gc {
        #[command(flatten)]
        at: CacheLocation,
        /// Size budget, e.g. 2G, 500M, 64K or bytes (binary units).
        #[arg(long, value_name = "SIZE", value_parser = parse_size)]
        max_size: u64,
    },
    /// Delete everything in the cache. Waits until no run uses the cache.
    Clean {
        #[command(flatten)]
        at: CacheLocation,
    },
}

pub fn run(cmd: CacheCommand) -> i32 {
    let (at, mode) = match &cmd {
        CacheCommand::Ls { at, .. } => (at, LockMode::Shared),
        CacheCommand::Gc { at, .. } | CacheCommand::Clean { at } => (at, LockMode::Exclusive),
    };
    let dir = at.dir();
    if !dir.is_dir() {
        eprintln!("error: no cache at {} (run a graph first, or give --cache DIR)", dir.display());
        return 2;
    }
    let cache = match Cache::open(&dir, mode) {
        Ok(c) => c,
        Err(e) => {
            super::report(&e);
            return 1;
        }
    };
    let result = match cmd {
        CacheCommand::Ls { json, .. } => ls(&cache, json),
        CacheCommand::Gc { max_size, .. } => cache.gc(max_size).map(|r| {
            println!(
                "removed {} entries, {} objects ({}), {} temp files; {} kept",
                r.entries_removed,
                r.objects_removed,
                human_size(r.bytes_freed),
                r.tmp_removed,
                human_size(r.bytes_kept)
            );
        }),
        CacheCommand::Clean { .. } => cache.clean().map(|()| println!("cleaned {}", cache.dir().display())),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            super::report(&e);
            1
        }
    }
}

fn ls(cache: &Cache, json: bool) -> anyhow::Result<()> {
    let entries = cache.list_entries()?;
    let now = SystemTime::now();
    for e in &entries {
        let age = now.duration_since(e.last_use).map(|d| d.as_secs()).unwrap_or(0);
        if json {
            let last_use = e.last_use.duration_since(SystemTime::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
            println!(
                "{}",
                json!({"key": e.key, "node": e.entry.node, "kind": e.entry.kind, "size": e.size, "last_use": last_use, "seconds": e.entry.seconds})
            );
        } else {
            println!(
                "{}  {:>9}  {:>8}  {} ({})",
                &e.key[..12.min(e.key.len())],
                human_size(e.size),
                human_age(age),
                e.entry.node,
                e.entry.kind
            );
        }
    }
    if !json {
        println!("{} entries, {} of objects", entries.len(), human_size(cache.objects_size()?));
    }
    Ok(())
}

pub fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let lower = t.to_ascii_lowercase();
    let digits = lower.trim_end_matches(|c: char| c.is_ascii_alphabetic());
    let unit = &lower[digits.len()..];
    let mult: u64 = match unit {
        "" | "b" => 1,
        "k" | "kb" | "kib" => 1 << 10,
        "m" | "mb" | "mib" => 1 << 20,
        "g" | "gb" | "gib" => 1 << 30,
        "t" | "tb" | "tib" => 1 << 40,
        _ => {
            return Err(format!("unknown size unit `{unit}` in `{s}` (use K, M, G or T)"));
        }
    };
    let n: f64 = digits.trim().parse().map_err(|_| format!("`{s}` is not a size like 2G, 500M or 1024"))?;
    if !(n.is_finite() && n >= 0.0) {
        return Err(format!("`{s}` is not a size"));
    }
    Ok((n * mult as f64) as u64)
}

fn human_size(b: u64) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1024.0 && u < UNITS.len() - 1 {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 { format!("{b} B") } else { format!("{v:.1} {}", UNITS[u]) }
}

fn human_age(secs: u64) -> String {
    match secs {
        0..60 => format!("{secs}s ago"),
        60..3600 => format!("{}m ago", secs / 60),
        3600..86400 => format!("{}h ago", secs / 3600),
        _ => format!("{}d ago", secs / 86400),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_binary_units() {
        assert_eq!(parse_size("2G"), Ok(2 << 30));
        assert_eq!(parse_size("1.5k"), Ok(1536));
        assert_eq!(parse_size("500MB"), Ok(500 << 20));
        assert_eq!(parse_size("123"), Ok(123));
        assert!(parse_size("12Q").unwrap_err().contains("unit"));
        assert!(parse_size("G").is_err());
        assert!(parse_size("-1G").is_err());
    }
}
