//! Registry errors that name the file, line, column and dotted key of a bad value.

use std::ops::Range;
use std::path::Path;

use crate::error::Error;

pub(super) fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rfind('\n').map_or(offset, |i| offset - i - 1) + 1;
    (line, col)
}

/// Builds a registry error at `span`, naming the dotted key found there.
pub(super) fn registry_error(path: &Path, text: &str, span: Range<usize>, message: &str) -> Error {
    let (line, column) = line_col(text, span.start);
    Error::Registry {
        path: path.to_path_buf(),
        line,
        column,
        key: key_at(text, line),
        message: message.to_string(),
    }
}

/// The dotted key of `line` (1-based): the enclosing `[table]` plus the line's own key.
fn key_at(text: &str, line: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    let own = lines
        .get(line.saturating_sub(1))
        .copied()
        .unwrap_or("")
        .trim();
    let header = |l: &str| {
        let l = l.trim();
        (l.starts_with('[') && l.contains(']'))
            .then(|| l.trim_matches(|c| c == '[' || c == ']').trim().to_string())
    };
    if let Some(h) = header(own) {
        return h;
    }
    let table = lines[..line.saturating_sub(1).min(lines.len())]
        .iter()
        .rev()
        .find_map(|l| header(l));
    let key = own.split_once('=').map(|(k, _)| k.trim().to_string());
    match (table, key) {
        (Some(t), Some(k)) => format!("{t}.{k}"),
        (Some(t), None) => t,
        (None, Some(k)) => k,
        (None, None) => "(top level)".into(),
    }
}
