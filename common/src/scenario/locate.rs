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

/// The dotted key of the innermost value (or key) whose span holds byte `offset`, e.g. the
/// value a TOML type error points at; `None` outside every key and value.
#[must_use]
pub fn key_at(text: &str, offset: usize) -> Option<String> {
    let root = DeTable::parse(text).ok()?;
    let mut best: Option<(usize, String)> = None;
    visit_table(root.get_ref(), "", offset, &mut best);
    best.map(|(_, key)| key)
}

/// Records in `best` the narrowest span around `offset` (ties: the deeper, later key).
fn consider(
    span: std::ops::Range<usize>,
    key: &str,
    offset: usize,
    best: &mut Option<(usize, String)>,
) {
    let holds = span.start <= offset && offset < span.end.max(span.start + 1);
    if holds && best.as_ref().is_none_or(|(len, _)| span.len() <= *len) {
        *best = Some((span.len(), key.to_string()));
    }
}

fn visit_table(t: &DeTable<'_>, prefix: &str, offset: usize, best: &mut Option<(usize, String)>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.get_ref().to_string()
        } else {
            format!("{prefix}.{}", k.get_ref())
        };
        consider(k.span(), &key, offset, best);
        visit_value(v, &key, offset, best);
    }
}

fn visit_value(
    v: &toml::Spanned<DeValue<'_>>,
    key: &str,
    offset: usize,
    best: &mut Option<(usize, String)>,
) {
    consider(v.span(), key, offset, best);
    match v.get_ref() {
        DeValue::Table(t) => visit_table(t, key, offset, best),
        DeValue::Array(a) => {
            for (i, item) in a.iter().enumerate() {
                visit_value(item, &format!("{key}[{i}]"), offset, best);
            }
        }
        _ => {}
    }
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
        let at = |needle: &str| text.find(needle).expect("needle");
        assert_eq!(key_at(text, at("\"edges\"")), Some("graph.kind".into()));
        assert_eq!(key_at(text, at("nan")), Some("agents[1].offset[1]".into()));
        assert_eq!(key_at(text, at("id = 2")), Some("agents[1].id".into()));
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
