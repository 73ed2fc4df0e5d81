//! A graph file's text, and line:column positions from byte offsets.

use std::path::PathBuf;
use std::sync::Arc;

#[derive(Debug)]
pub struct SourceFile {
    /// The path as the user (or the including file) spelled it.
    pub path: PathBuf,
    pub text: Arc<str>,
    line_starts: Vec<usize>,
}

impl SourceFile {
    pub fn new(path: PathBuf, text: String) -> SourceFile {
        let line_starts = std::iter::once(0).chain(text.match_indices('\n').map(|(i, _)| i + 1)).collect();
        SourceFile { path, text: text.into(), line_starts }
    }

    /// 1-based line and column (column counted in characters) of a byte offset.
    pub fn line_col(&self, offset: usize) -> (usize, usize) {
        let offset = offset.min(self.text.len());
        let line = self.line_starts.partition_point(|&s| s <= offset) - 1;
        let start = self.line_starts[line];
        let col = self.text.get(start..offset).map_or(offset - start, |s| s.chars().count());
        (line + 1, col + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_and_column_are_one_based_and_count_characters() {
        let f = SourceFile::new("g.ron".into(), "ab\nçé x\n\nz".into());
        assert_eq!(f.line_col(0), (1, 1));
        assert_eq!(f.line_col(2), (1, 3));
        assert_eq!(f.line_col(3), (2, 1));
        // "çé " is 5 bytes but 3 characters.
        assert_eq!(f.line_col(3 + 5), (2, 4));
        assert_eq!(f.line_col(f.text.len()), (4, 2));
        assert_eq!(f.line_col(usize::MAX), (4, 2));
    }
}
