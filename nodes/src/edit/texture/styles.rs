//! Several styles in one texture edit: which entries of a (merged) assignment belong to the
//! style one `texture_reformer` holds, and the texture names that keep styles apart. Reformers
//! are chained once per style; each takes its own style's entries and passes the rest on.

use anyhow::{Result, bail};

use crate::edit::matching::{Assignment, Entry};

/// The style an entry came from: its `source` (merge_assignments sets it), else the assignment's.
pub fn style_of<'a>(assignment: &'a Assignment, entry: &'a Entry) -> &'a str {
    entry.source.as_deref().unwrap_or(&assignment.style)
}

/// The name in `textures` of part `part` of style `style`: unique across the styles of a chain,
/// and `style_part_K` for a single style under sam_segment's default name.
pub fn texture_name(style: &str, part: u32) -> String {
    format!("{style}_part_{part}")
}

/// Per entry, whether it belongs to style `own` (the reformer's). With no entry carrying a
/// `source` (one style, unmerged) every entry does, whatever the names. Otherwise an entry
/// belongs to `own` when its style is `own`, is left alone when its style is in `others`, and any
/// other style is an error naming it: no style image of it is linked anywhere in the chain.
pub fn own_entries(assignment: &Assignment, own: &str, others: &[String]) -> Result<Vec<bool>> {
    if others.iter().any(|o| o == own) {
        bail!("style '{own}' is this reformer's own style (its `style_labels` map's name) and also in `other_styles`");
    }
    if assignment.entries.iter().all(|e| e.source.is_none()) {
        return Ok(vec![true; assignment.entries.len()]);
    }
    let mut unknown: Vec<String> = Vec::new();
    let mut first: Option<&Entry> = None;
    let owned = assignment
        .entries
        .iter()
        .map(|e| {
            let s = style_of(assignment, e);
            if s != own && !others.iter().any(|o| o == s) && !unknown.iter().any(|u| u == s) {
                unknown.push(s.to_string());
                first.get_or_insert(e);
            }
            s == own
        })
        .collect();
    if let Some(e) = first {
        let listed = if others.is_empty() { "is empty".to_string() } else { format!("lists {}", others.join(", ")) };
        bail!(
            "assignment entries come from style{} {} with no style linked: e.g. part {} ({}) comes from '{}', but this \
texture_reformer's style is '{own}' (its `style_labels` map's name) and `other_styles` {listed}; chain a \
texture_reformer with that style's image and labels, and name it in `other_styles` here to pass its entries on",
            if unknown.len() > 1 { "s" } else { "" },
            unknown.iter().map(|u| format!("'{u}'")).collect::<Vec<_>>().join(", "),
            e.part,
            e.view.as_deref().map_or("every view".to_string(), |v| format!("view '{v}'")),
            style_of(assignment, e),
        );
    }
    Ok(owned)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(part: u32, source: Option<&str>) -> Entry {
        Entry {
            view: None,
            part,
            style_part: 0,
            cost: 0.0,
            hue: 0.0,
            saturation: 0.0,
            source: source.map(Into::into),
            texture: None,
        }
    }

    #[test]
    fn entries_belong_to_their_source_style_and_unknown_sources_are_named() {
        let single =
            Assignment { style: "photo".into(), entries: vec![entry(0, None), entry(1, None)], warnings: vec![] };
        assert_eq!(own_entries(&single, "style", &[]).unwrap(), vec![true, true]);
        let merged = Assignment {
            style: "a+b".into(),
            entries: vec![entry(0, Some("a")), entry(1, Some("b")), entry(2, Some("a"))],
            warnings: vec![],
        };
        assert_eq!(own_entries(&merged, "b", &["a".into()]).unwrap(), vec![false, true, false]);
        assert_eq!(own_entries(&merged, "a", &["b".into()]).unwrap(), vec![true, false, true]);
        let err = own_entries(&merged, "a", &[]).unwrap_err().to_string();
        assert!(err.contains("style 'b' with no style linked") && err.contains("part 1 (every view)"), "{err}");
        let err = own_entries(&merged, "c", &[]).unwrap_err().to_string();
        assert!(err.contains("styles 'a', 'b'"), "{err}");
        assert!(own_entries(&merged, "a", &["a".into()]).is_err());
        assert_eq!(texture_name("style", 3), "style_part_3");
    }
}
