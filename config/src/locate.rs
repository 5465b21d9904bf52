//! Where a key sits in a TOML document: every key path (`slms[1].monitor`) mapped to the byte
//! spans of its key and value, so that errors found after parsing (ranges, cross-checks) name
//! the same file, line and column as the parser's own.

use std::collections::BTreeMap;
use std::ops::Range;
use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// One error in a rig file, located.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Located {
    /// The file, as given.
    pub file: String,
    /// Line, 1-based.
    pub line: usize,
    /// Column, 1-based, in characters.
    pub column: usize,
    /// The key path, e.g. `slms[1].monitor` (empty for a syntax error outside any key).
    pub key: String,
    /// What is wrong, with the allowed values where there is a fixed set.
    pub message: String,
}

impl std::fmt::Display for Located {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}:{}: ", self.file, self.line, self.column)?;
        if !self.key.is_empty() {
            write!(f, "{}: ", self.key)?;
        }
        f.write_str(&self.message)
    }
}

impl std::error::Error for Located {}

/// Every error found in a rig file, in document order.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub struct ConfigErrors(pub Vec<Located>);

impl std::fmt::Display for ConfigErrors {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str("\n")?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

/// The spans of one key path.
#[derive(Clone, Debug)]
struct Entry {
    /// The key itself (none for array elements).
    key: Option<Range<usize>>,
    /// The value.
    value: Range<usize>,
}

/// Key paths of a document and their spans, with the text for line and column.
#[derive(Clone, Debug, Default)]
pub struct Locator {
    file: String,
    text: String,
    entries: BTreeMap<String, Entry>,
}

impl Locator {
    /// Index a parsed document; `file` names it in errors.
    pub fn new(file: &str, text: &str, root: &Spanned<DeTable<'_>>) -> Self {
        let mut entries = BTreeMap::new();
        walk_table("", root.get_ref(), &mut entries);
        Self {
            file: file.to_string(),
            text: text.to_string(),
            entries,
        }
    }

    /// A locator that knows no keys (for a document that did not parse).
    pub fn empty(file: &str, text: &str) -> Self {
        Self {
            file: file.to_string(),
            text: text.to_string(),
            entries: BTreeMap::new(),
        }
    }

    /// Whether the document sets `path`.
    pub fn has(&self, path: &str) -> bool {
        self.entries.contains_key(path)
    }

    /// An error at byte `offset`.
    pub fn at_offset(&self, offset: usize, key: &str, message: String) -> Located {
        let offset = offset.min(self.text.len());
        let before = &self.text[..offset];
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        Located {
            file: self.file.clone(),
            line: before.matches('\n').count() + 1,
            column: before[line_start..].chars().count() + 1,
            key: key.to_string(),
            message,
        }
    }

    /// An error about the value of `path`: at the value when the document sets it, else at the
    /// nearest enclosing key it sets (a default broke a rule), else at the start of the file.
    pub fn at_value(&self, path: &str, message: String) -> Located {
        let offset = self.nearest(path).map_or(0, |e| e.value.start);
        self.at_offset(offset, path, message)
    }

    /// An error about key `path` itself (an unknown or misplaced key): at the key.
    pub fn at_key(&self, path: &str, message: String) -> Located {
        let offset = self
            .nearest(path)
            .map_or(0, |e| e.key.as_ref().unwrap_or(&e.value).start);
        self.at_offset(offset, path, message)
    }

    /// A parser error: located at its span, named by the deepest key whose key or value holds
    /// the span's start (`prefix` when none does).
    pub fn from_toml(&self, e: &toml::de::Error, prefix: &str) -> Located {
        let start = e.span().map_or(0, |s| s.start);
        let mut best: Option<(&String, usize)> = None;
        for (path, entry) in &self.entries {
            let in_key = entry.key.as_ref().is_some_and(|k| k.contains(&start));
            let in_value = entry.value.contains(&start);
            if !(in_key || in_value) {
                continue;
            }
            // The key's own span is the tightest fit for a key error (an unknown field).
            let size = if in_key {
                0
            } else {
                entry.value.end - entry.value.start
            };
            // Ties go to the later, deeper path (`cameras[0]` over `cameras`: an array of
            // tables and its element share a span).
            if best.is_none_or(|(_, s)| size <= s) {
                best = Some((path, size));
            }
        }
        let key = best.map_or(prefix, |(p, _)| p.as_str());
        self.at_offset(start, key, reword(e.message().trim_end()))
    }

    /// The entry of `path` or of its nearest ancestor in the document.
    fn nearest(&self, path: &str) -> Option<&Entry> {
        let mut p = path;
        loop {
            if let Some(e) = self.entries.get(p) {
                return Some(e);
            }
            // Drop the last `.key` or `[i]`.
            let cut = p.rfind(['.', '['])?;
            p = &p[..cut];
        }
    }
}

fn walk_table(prefix: &str, table: &DeTable<'_>, out: &mut BTreeMap<String, Entry>) {
    for (k, v) in table {
        let path = if prefix.is_empty() {
            k.get_ref().to_string()
        } else {
            format!("{prefix}.{}", k.get_ref())
        };
        out.insert(
            path.clone(),
            Entry {
                key: Some(k.span()),
                value: v.span(),
            },
        );
        walk_value(&path, v.get_ref(), out);
    }
}

fn walk_value(path: &str, v: &DeValue<'_>, out: &mut BTreeMap<String, Entry>) {
    match v {
        DeValue::Table(t) => walk_table(path, t, out),
        DeValue::Array(a) => {
            for (i, e) in a.iter().enumerate() {
                let p = format!("{path}[{i}]");
                out.insert(
                    p.clone(),
                    Entry {
                        key: None,
                        value: e.span(),
                    },
                );
                walk_value(&p, e.get_ref(), out);
            }
        }
        _ => {}
    }
}

/// serde's wording for the two commonest mistakes, in the rig file's terms: "unknown variant
/// `x`, expected one of `a`, `b`" becomes `"x": allowed values are "a", "b"`, and the same for
/// fields as keys.
fn reword(message: &str) -> String {
    for (from, what, allowed) in [
        ("unknown variant `", "", "allowed values are"),
        ("unknown field `", "unknown key ", "allowed keys are"),
    ] {
        if let Some(rest) = message.strip_prefix(from)
            && let Some((name, list)) = rest.split_once("`, expected one of ")
        {
            let list = list.replace('`', "\"");
            return format!("{what}\"{name}\": {allowed} {list}");
        }
    }
    message.to_string()
}
