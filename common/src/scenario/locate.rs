//! Finds the line of a dotted key path in TOML text, for error messages.

use toml::de::{DeTable, DeValue};

/// One step of a key path: a table key or an array index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Seg {
    Key(&'static str),
    Index(usize),
}

/// Renders `agents[2].offset[0]`.
#[must_use]
pub fn dotted(path: &[Seg]) -> String {
    let mut out = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !out.is_empty() {
                    out.push('.');
                }
                out.push_str(k);
            }
            Seg::Index(i) => out.push_str(&format!("[{i}]")),
        }
    }
    out
}

/// 1-based line of the value at `path`, or of its nearest existing ancestor.
#[must_use]
pub fn line_of(text: &str, path: &[Seg]) -> Option<usize> {
    let root = DeTable::parse(text).ok()?;
    let mut best = None;
    let mut table: Option<&DeTable<'_>> = Some(root.get_ref());
    let mut array: Option<&[toml::Spanned<DeValue<'_>>]> = None;
    for seg in path {
        let value = match (seg, table, array) {
            (Seg::Key(k), Some(t), _) => t.get(*k),
            (Seg::Index(i), _, Some(a)) => a.get(*i),
            _ => None,
        };
        let Some(value) = value else { break };
        best = Some(value.span().start);
        table = None;
        array = None;
        match value.get_ref() {
            DeValue::Table(t) => table = Some(t),
            DeValue::Array(a) => array = Some(a.as_ref()),
            _ => {}
        }
    }
    best.map(|offset| line_at(text, offset))
}

/// 1-based line of a byte offset.
#[must_use]
pub fn line_at(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_nested_keys_and_array_items() {
        let text = "name = \"x\"\n[graph]\nkind = \"edges\"\n\n[[agents]]\nid = 1\n\n[[agents]]\nid = 2\noffset = [1.0, nan]\n";
        assert_eq!(
            line_of(text, &[Seg::Key("graph"), Seg::Key("kind")]),
            Some(3)
        );
        assert_eq!(
            line_of(text, &[Seg::Key("agents"), Seg::Index(1), Seg::Key("id")]),
            Some(9)
        );
        assert_eq!(
            line_of(
                text,
                &[
                    Seg::Key("agents"),
                    Seg::Index(1),
                    Seg::Key("offset"),
                    Seg::Index(1)
                ]
            ),
            Some(10)
        );
        // A missing leaf falls back to its parent.
        let parent = line_of(text, &[Seg::Key("agents"), Seg::Index(0)]);
        assert!(parent.is_some());
        assert_eq!(
            line_of(
                text,
                &[Seg::Key("agents"), Seg::Index(0), Seg::Key("offset")]
            ),
            parent
        );
        assert_eq!(
            dotted(&[
                Seg::Key("agents"),
                Seg::Index(1),
                Seg::Key("offset"),
                Seg::Index(1)
            ]),
            "agents[1].offset[1]"
        );
    }
}
